"""The ehydraulic command line: tune and simulate, good and bad input."""

import csv
import json
import subprocess
import sys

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
    (["tune", "--pole", "-250", "--mass", "11.12"], "'-250' must be positive"),
    (["tune", "--pole", "0", "--mass", "11.12"], "'0' must be positive"),
    (["tune", "--pole", "abc", "--mass", "11.12"], "'abc' is not a number"),
    (["tune", "--pole", "250"], "missing --mass"),
    (["tune", "--mass", "11.12"], "give exactly one of"),
    (["tune", "--k1", "1", "--k2", "1", "--mass", "2"], "--k1, --k2 and --k3 go together"),
    (["tune", "--k1", "1e9", "--k2", "1", "--k3", "1", "--mass", "2"], "unstable"),
    (["simulate", "--control-rate", "-5"], "'-5' must be positive"),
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
