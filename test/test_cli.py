"""The ehydraulic command line: tune and simulate, good and bad input."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from ehydraulic_control.tools.cli import main


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_tune_pole_json(capsys):
    code, out, _ = _run(capsys, "tune", "--pole", "250", "--mass", "11.12", "--json")
    assert code == 0
    data = json.loads(out)
    assert data["k_o"] == 250.0
    assert data["k_p"] == pytest.approx(6.95e5)
    assert data["k_v"] == pytest.approx(5560.0)
    assert data["k1"] == pytest.approx(250.0**3)
    assert data["k2"] == pytest.approx(3 * 250.0**2)
    assert data["k3"] == pytest.approx(750.0)


def test_tune_three_poles_lists_decompositions(capsys):
    code, out, _ = _run(capsys, "tune", "--poles", "100", "200", "300", "--mass", "11.12",
                        "--json")
    assert code == 0
    data = json.loads(out)
    assert [round(d["k_o"]) for d in data] == [300, 200, 100]
    code, out, _ = _run(capsys, "tune", "--poles", "100", "200", "300", "--mass", "11.12")
    assert "3 cascade decomposition(s)" in out


def test_tune_inverse_and_forward(capsys):
    code, out, _ = _run(capsys, "tune", "--k1", "15625000", "--k2", "187500", "--k3", "750",
                        "--mass", "11.12", "--json")
    data = json.loads(out)
    assert data["k_o"] == pytest.approx(250.0, rel=1e-9)
    assert data["k_p"] == pytest.approx(6.95e5, rel=1e-9)
    code, out, _ = _run(capsys, "tune", "--k-o", "300", "--k-p", "6.95e5", "--k-v", "5560",
                        "--mass", "11.12", "--json")
    data = json.loads(out)
    # (35): k1 = k_o k_p / m, k2 = (k_p + k_o k_v) / m, k3 = k_o + k_v / m
    assert code == 0
    assert data["k1"] == pytest.approx(300 * 6.95e5 / 11.12, rel=1e-12)
    assert data["k2"] == pytest.approx((6.95e5 + 300 * 5560) / 11.12, rel=1e-12)
    assert data["k3"] == pytest.approx(300 + 5560 / 11.12, rel=1e-12)


@pytest.mark.parametrize(("argv", "message"), [
    (["tune", "--pole", "-250", "--mass", "11.12"],
     "'-250' must be > 0 and <= 100000 rad/s (the poles are at -A: give the magnitude, 250)"),
    (["compare", "--plot", "/nonexistent/x.png"], "argument --plot: no folder /nonexistent"),
    (["analyze", "x.mcap", "--plot", "/nonexistent/x.png"], "argument --plot: no folder"),
    (["tune", "--pole", "0", "--mass", "11.12"], "'0' must be > 0"),
    (["tune", "--pole", "abc", "--mass", "11.12"], "'abc' is not a number"),
    (["tune", "--mass", "11.12"], "give exactly one of"),
    (["tune", "--k1", "1", "--k2", "1", "--mass", "2"], "--k1, --k2 and --k3 go together"),
    (["tune", "--k1", "1e9", "--k2", "1", "--k3", "1", "--mass", "2"], "unstable"),
    (["simulate", "--control-rate", "-5"], "'-5' must be >= 10 and <= 20000 Hz"),
    (["simulate", "--control-rate=-5"], "'-5' must be >= 10 and <= 20000 Hz"),
    (["simulate", "--rig", "/nonexistent/rig.yaml"], "cannot read"),
    (["simulate", "--structure", "fuzzy"], "invalid choice: 'fuzzy'"),
])
def test_bad_input_is_one_line_exit_2(capsys, argv, message):
    code, _, err = _run(capsys, *argv)
    assert code == 2
    assert message in err
    assert err.count("\n") == 1 and err.startswith(f"ehydraulic {argv[0]}: error:")


def test_simulate_writes_csv(capsys, tmp_path):
    path = tmp_path / "run.csv"
    code, out, _ = _run(capsys, "simulate", "--structure", "cascade", "--pole", "250",
                        "--duration", "0.3", "--control-rate", "1000", "--out", str(path),
                        "--initial-position", "0.001")
    assert code == 0
    assert "max|e|" in out and "RMS e" in out
    with open(path) as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 301
    for column in ("t", "x_d", "x_p", "v_p", "p_b", "p_t", "F_p", "i_v"):
        assert column in rows[0]
    assert float(rows[0]["x_p"]) == pytest.approx(0.001)


def test_simulate_says_when_the_node_would_refuse_the_settings(capsys):
    """The PID without ΔP stabilisation fails the node's gain check at 5 kHz (the oil
    column); simulate still runs it, and says so in one line."""
    code, out, err = _run(capsys, "simulate", "--structure", "pid", "--control-rate", "5000",
                          "--duration", "0.05")
    assert code == 0 and "max|e|" in out
    assert err.startswith("note: the controller node refuses these pid settings: unstable")
    assert len(err.splitlines()) == 1
    code, out, err = _run(capsys, "simulate", "--structure", "pid", "--control-rate", "5000",
                          "--pid-dp", "1e-6", "--duration", "0.05")
    assert code == 0 and err == ""


def test_console_script_exit_code():
    """The installed entry point: a bad value exits 2 with one line."""
    proc = subprocess.run([sys.executable, "-m", "ehydraulic_control.tools.cli", "tune", "--pole",
                           "x", "--mass", "1"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().endswith("'x' is not a number")


def test_tune_at_a_rate_and_delay(capsys):
    code, out, _ = _run(capsys, "tune", "--pole", "250", "--mass", "11.12", "--rate", "1000",
                        "--delay", "1", "--no-predictor", "--json")
    assert code == 0
    d = json.loads(out)["discrete"]
    assert d["problem"] and "500.0 Hz" in d["problem"]  # the paper's law with a delay
    assert d["largest_stable_a"] == 0.0
    code, out, _ = _run(capsys, "tune", "--pole", "250", "--mass", "11.12", "--rate", "1000",
                        "--delay", "1", "--structure", "cascade", "--sampled")
    assert code == 0
    assert "accepted by the controller" in out and "largest stable a" in out
    code, _, err = _run(capsys, "tune", "--pole", "250", "--mass", "11.12", "--rate", "1000",
                        "--delay", "-3")
    assert code == 2 and "--delay" in err


def test_tune_checks_the_valve_aware_law_through_its_valve(capsys):
    """The one-step loop through the 150 Hz valve is refused, the horizon accepted; a
    valve above Nyquist and a horizon without --rate are refused in one line."""
    common = ("tune", "--pole", "400", "--rate", "1000", "--delay", "1", "--sampled",
              "--valve-hz", "150", "--friction-slope-max", "2000", "--json")
    code, out, _ = _run(capsys, *common)
    assert code == 0 and json.loads(out)["discrete"]["problem"].startswith("unstable")
    code, out, _ = _run(capsys, *common, "--horizon", "4", "--rate-penalty", "0.1")
    d = json.loads(out)["discrete"]
    assert code == 0 and d["problem"] == "" and "horizon 4 in 4 moves" in d["law"], d
    code, _, err = _run(capsys, "tune", "--pole", "250", "--rate", "1000", "--valve-hz", "600")
    assert code != 0 and "Nyquist 500 Hz" in err and len(err.strip().splitlines()) == 1
    code, _, err = _run(capsys, "tune", "--pole", "250", "--horizon", "4")
    assert code != 0 and "--horizon only acts with --rate" in err


def test_tune_takes_the_packaged_rigs_mass_as_its_help_says(capsys):
    code, out, _ = _run(capsys, "tune", "--pole", "250")
    assert code == 0 and out.startswith("m_p = 11.12 kg")
    _, helptext, _ = _run_help(capsys, "tune")
    assert "the rig file's" in helptext and "config/rig.yaml" in helptext


def _run_help(capsys, *argv):
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--help"])
    out, err = capsys.readouterr()
    return exit_info.value.code, out, err


# the bad input of a first contact (issue: first contact): each one line, exit 2, and
# the line names the option, the value and the rule
@pytest.mark.parametrize(("argv", "message"), [
    (["sweep", "--pole", "abc"], "argument --pole: 'abc' is not a number"),
    (["sweep", "--pole", "0"], "argument --pole: '0' must be positive"),
    (["sweep", "--pole=-250"], "argument --pole: '-250' must be positive"),
    (["sweep", "--vary", "k_o", "--factors", "abc"], "argument --factors: 'abc' is not a"),
    (["sweep", "--pole", "-100:200:50"], "goes after '=': --pole=-100:200:50"),
    (["sweep", "--pole=-100:200:50"], "'-100:200:50' needs 0 < START <= STOP"),
    (["sweep", "--vary", "k_o", "--pole", "100:200:50"], "not a range (3 poles)"),
    (["sweep", "--factors", "1:2:1"], "--factors only acts with --vary"),
    (["sweep", "--pole", "1:1e9:1"], "at most 1001"),
    (["demo", "--domain", "500"], "--domain 500 is outside 0..232"),
    (["demo", "--domain", "x"], "--domain 'x' is not an integer"),
    (["demo", "--plant-param", "plant.valve_bandwidth_hz:=150"],
     "--plant-rig and --plant-param go with --excitation"),
    (["demo", "--excitation", "--pole", "100"], "the excitation run uses the PID"),
    (["demo", "--excitation", "--plant-param", "k_p:=1"],
     "is not a plant_sim plant.* or sensors.* parameter"),
    (["demo", "--excitation", "--plant-param", "plant.load_mass:=-5"],
     "argument --plant-param: plant.load_mass = -5 must lie in [0, 1000] kg"),
    (["demo", "--excitation", "--plant-param", "sensors.adc_bits:=1.5"],
     "argument --plant-param: sensors.adc_bits = 1.5 must be an integer in 0..32"),
    (["identify", "run.mcap", "--fix", "beta"], "--fix beta: not a parameter"),
    (["simulate", "--amplitude", "10"], "x_d reaches 10 m, beyond the soft limits [-0.07, "
     "0.07] m; positions are in metres (10 mm is 0.01 m)"),
    (["simulate", "--offset", "0.2"], "--offset 0.2): x_d reaches 0.21 m, beyond the soft"),
    (["simulate", "--reference", "sine", "--amplitude", "-0.08"], "x_d reaches 0.08 m"),
    (["simulate", "--initial-position", "0.5"], "--initial-position 0.5 m is outside"),
    (["simulate", "--reference", "segments"], "needs --segments TARGET:DURATION"),
    (["simulate", "--reference", "segments", "--segments", "0.01"], "must be TARGET:DURATION"),
    (["simulate", "--reference", "segments", "--segments", "0.1:0.2"], "x_d reaches 0.1 m"),
    (["simulate", "--frequency", "3"], "--frequency does not act on --reference tanh_step"),
    (["simulate", "--reference", "sine", "--frequency", "600"], "below half the control"),
    (["simulate", "--reference", "chirp", "--rise-time", "0.1"], "--rise-time does not act"),
    (["simulate", "--structure", "pid", "--pole", "100"], "--pole sets the model-based laws"),
    (["simulate", "--pid-p", "3"], "--pid-p only acts with --structure pid"),
    (["simulate", "--structure", "cascade", "--cutoff-hz", "50"], "only acts with "
     "--derivative numerical"),
    (["simulate", "--derivative", "numerical"], "only acts with --structure cascade"),
    (["simulate", "--duration", "1e9"], "'1e9' must be > 0 and <= 60 s"),
    (["simulate", "--dur", "1"], "unrecognized arguments: --dur"),  # no abbreviations
    (["tune", "--pole", "250", "--delay", "1"], "--delay only acts with --rate"),
    (["tune", "--pole", "250", "--sampled"], "--sampled only acts with --rate"),
    (["tune", "--pole", "250", "--rate", "1e9"], "'1e9' must be >= 10 and <= 20000 Hz"),
    (["tune", "--pole", "250", "--rate", "1000", "--delay", "30"], "'30' must be 0..20"),
    (["paper", "--rate", "1e6"], "must be >= 1000 and <= 20000 Hz"),
    (["param", "set", "/controller", "k_p"], "param set takes NODE NAME VALUE"),
    (["param", "list", "/controller", "k_p"], "param list takes NODE only"),
    (["param", "get", "/controller", "k_p", "--domain", "999"], "--domain 999 is outside"),
    (["param", "set", "/controller", "k_p", "{a: 1}"], "is a mapping"),
])
def test_first_contact_mistakes_are_one_line_exit_2(capsys, argv, message):
    code, _, err = _run(capsys, *argv)
    assert code == 2, err
    assert message in err, err
    assert err.count("\n") == 1 and err.startswith(f"ehydraulic {argv[0]}: error:"), err


def test_version_bare_command_and_help(capsys):
    import re
    from pathlib import Path

    # the one version string, package.xml's: setup.py installs it, the package reports it
    xml = (Path(__file__).resolve().parents[1] / "package.xml").read_text()
    version = re.search(r"<version>([^<]+)</version>", xml).group(1)
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"ehydraulic {version}"
    code, out, err = _run(capsys)  # bare: the help, not an error
    assert code == 0 and err == "" and out.startswith("usage: ehydraulic")
    from ehydraulic_control.tools.cli import build_parser

    names = next(a for a in build_parser()._actions if a.dest == "command").choices
    assert set(names) == {"tune", "simulate", "compare", "demo", "analyze", "paper", "sweep",
                          "montecarlo", "identify", "recover", "param", "call", "test"}
    for name in names:  # every subcommand listed with its help line, each help works
        assert f"    {name}" in out, name
        code, text, _ = _run_help(capsys, name)
        assert code == 0 and text.startswith(f"usage: ehydraulic {name}")
    _, text, _ = _run_help(capsys, "simulate")
    assert "--control-rate CONTROL_RATE" in text and "(default: 1000.0)" in text
    assert "(default: tanh_step)" in text and "(default: None)" not in text


def test_files_are_named_for_what_they_are(capsys, tmp_path):
    from mcap.writer import Writer

    text = tmp_path / "notes.txt"
    text.write_text("hello\n")
    yaml_file = tmp_path / "rig.yaml"
    yaml_file.write_text("m_p: 11.12\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    json_bag = tmp_path / "json.mcap"
    with open(json_bag, "wb") as f:  # an MCAP file, but not ROS 2's
        w = Writer(f)
        w.start()
        schema = w.register_schema("s", "jsonschema", b"{}")
        channel = w.register_channel("/x", "json", schema)
        w.add_message(channel, 1, b"{}", 1)
        w.finish()
    cases = [(tmp_path, "is a directory: give one .mcap file"),
             (text, "is not an MCAP bag: it is a text file"),
             (yaml_file, "is not an MCAP bag: it is a YAML file"),
             (empty, "is not an MCAP bag: it is an empty file"),
             (json_bag, "is an MCAP file with no ROS 2 channels (message encodings: json")]
    for path, message in cases:
        code, _, err = _run(capsys, "analyze", str(path))
        assert code == 2 and message in err and err.count("\n") == 1, (path, err)
    out = tmp_path / "recovered.mcap"
    for path in (text, yaml_file, tmp_path):
        code, _, err = _run(capsys, "recover", str(path), "-o", str(out))
        assert code == 2 and ("MCAP" in err or "directory" in err), err
        assert not out.exists()  # nothing written


def test_compare_plot_overlays_the_structures(capsys, tmp_path):
    png = tmp_path / "compare.png"
    code, out, _ = _run(capsys, "compare", "--duration", "0.05", "--out-dir", str(tmp_path),
                        "--plot", str(png))
    assert code == 0 and f"plot: {png}" in out
    assert png.stat().st_size > 20_000


def test_param_value_is_read_as_ros2_param_set_reads_it():
    from rclpy.parameter import Parameter

    from ehydraulic_control.tools.param import parameter_from_text

    cases = {"0.5": (Parameter.Type.DOUBLE, 0.5), "3": (Parameter.Type.INTEGER, 3),
             "1e5": (Parameter.Type.DOUBLE, 1e5), "true": (Parameter.Type.BOOL, True),
             "io_linearizing": (Parameter.Type.STRING, "io_linearizing"),
             "[1, 2.5]": (Parameter.Type.DOUBLE_ARRAY, [1.0, 2.5])}
    for text, (kind, value) in cases.items():
        p = parameter_from_text("x", text)
        assert p.type_ == kind and p.value == value, text
    for bad in ("[1, a]", "{a: 1}", ""):
        with pytest.raises(ValueError):
            parameter_from_text("x", bad)


def test_a_text_file_as_rig_is_one_line_naming_where(capsys):
    """A YAML error (here the README given as --rig) in one line, with its place."""
    readme = str(Path(__file__).resolve().parent.parent / "README.md")
    code, _, err = _run(capsys, "simulate", "--rig", readme)
    assert code == 2 and err.count("\n") == 1, err
    assert "not valid YAML at line" in err, err


def test_plant_rig_runs_the_laws_on_another_plant(capsys):
    """--plant-rig: the law from --rig, the plant from this file (what compare needs to show
    what an identified rig gains); a bad file is refused before anything runs."""
    other = str(Path(__file__).resolve().parent.parent / "docs" / "commissioning_true_rig.yaml")
    code, same, _ = _run(capsys, "simulate", "--structure", "pid")
    assert code == 0
    code, mismatched, _ = _run(capsys, "simulate", "--structure", "pid", "--plant-rig", other)
    assert code == 0 and mismatched != same, (same, mismatched)
    code, out, _ = _run(capsys, "simulate", "--structure", "pid", "--rig", other,
                        "--plant-rig", other)
    assert code == 0 and out != mismatched
    readme = str(Path(__file__).resolve().parent.parent / "README.md")
    code, _, err = _run(capsys, "compare", "--plant-rig", readme)
    assert code == 2 and "not valid YAML" in err and err.count("\n") == 1, err


@pytest.mark.parametrize("argv", [
    ["simulate", "--rig"], ["tune", "--pole", "250", "--rig"], ["compare", "--plant-rig"],
    ["demo", "--excitation", "--plant-rig"], ["identify", "x.mcap", "--rig"],
])
def test_a_binary_file_as_rig_names_the_option_and_the_file(capsys, tmp_path, argv):
    """A PNG given where a rig file goes: one line naming the option and the file,
    refused while the options are read (nothing starts)."""
    png = tmp_path / "run.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    code, _, err = _run(capsys, *argv, str(png))
    assert code == 2 and err.count("\n") == 1, err
    assert f"argument {argv[-1]}: {png}: not a text file" in err, err


def test_the_domain_range_is_the_same_everywhere(capsys):
    from ehydraulic_control.tools.processes import DOMAIN_MAX

    for command in ("demo", "param"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        out = capsys.readouterr().out
        assert f"0..{DOMAIN_MAX}" in " ".join(out.split()), out


def test_a_reader_gone_early_is_no_error():
    """``ehydraulic … | head``: the reader gone before the first line, every write meets a
    closed pipe; no traceback, no error line, exit 0."""
    proc = subprocess.Popen([sys.executable, "-m", "ehydraulic_control.tools.cli", "tune",
                             "--pole", "250", "--mass", "11.12"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.stdout.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0 and err == "", err


@pytest.mark.parametrize(("option", "value"), [("--pole", "5000"), ("--k-p-factor", "100")])
def test_demo_gains_the_controller_would_refuse_are_refused_before_anything_starts(
        capsys, tmp_path, option, value):
    runs = tmp_path / "runs"
    code, _, err = _run(capsys, "demo", option, value, "--out-dir", str(runs))
    assert code == 2 and err.count("\n") == 1, err
    assert f"{option} {value}: the controller's gain check refuses it: " in err, err
    assert not runs.exists()  # no process started, nothing on disk


def test_a_taken_station_port_is_seen_before_the_station_starts():
    """The demo says at once that its station's port is another's (it used to print
    ws://127.0.0.1:8765 for a port another demo's station held)."""
    import socket

    from ehydraulic_control.tools.ros_demo import port_free

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert not port_free(port)
    assert port_free(port)  # closed: free again
