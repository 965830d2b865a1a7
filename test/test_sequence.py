"""Test files: read and refused with the key and the rule; laid out; their command and
its derivatives; counted cycles; detectors and their actions; the offline run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from ehydraulic_control.controller.parameters import settings_from_values
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.sequence.cycles import Reversals, full_cycle, rainflow_count
from ehydraulic_control.sequence.definition import TestFileError, load_test, parse_test
from ehydraulic_control.sequence.program import RigLimits, layout
from ehydraulic_control.sequence.run import run_test

RIG = default_rig()
SETTINGS = settings_from_values({}, RIG)  # the node's: the PID, one sample of delay
LIMITS = RigLimits.of(RIG, SETTINGS)
EXAMPLES = Path(__file__).resolve().parent.parent / "config" / "tests"


def program(steps, start: float = 0.0, **test):
    return layout(parse_test({"test": {"steps": steps, **test}}), start, LIMITS)


def cyclic(**kw):
    return {"cyclic": {"amplitude": 0.004, "frequency": 5.0, "count": 10} | kw}


# ------------------------------------------------------------------ refused at load


@pytest.mark.parametrize(("steps", "says"), [
    ([{"ramp": {"to": 0.09, "time": 1.0}}], "test.steps[0]: reaches 0.09 m, beyond the soft"),
    ([cyclic(mean=0.0, amplitude=0.08)], "beyond the soft limits"),
    ([cyclic(frequency=600.0, amplitude=1e-5)], "test.steps[0]: 600 Hz reaches Nyquist"),
    ([{"sweep": {"amplitude": 1e-5, "f_start": 1, "f_end": 500, "time": 1}}],
     "500 Hz reaches Nyquist"),
    ([cyclic(frequency=40.0, amplitude=0.004)], "beyond the valve's 0.5581 m/s"),
    ([{"ramp": {"to": 0.01, "time": 0.01}}], "needs 2.188 m/s, beyond the valve's"),
    ([{"repeat": {"count": 0, "steps": [cyclic()]}}],
     "test.steps[0].repeat.count = 0: must be a whole number ≥ 1"),
    ([{"repeat": {"count": -2, "steps": [cyclic()]}}], "repeat.count = -2"),
    ([cyclic(count=0)], "test.steps[0].cyclic.count = 0"),
    ([cyclic(waveform="sawtooth")], "waveform = 'sawtooth': must be one of sine"),
    ([{"dwell": {"time": 1.0}, "detectors": [{"signal": "temperature", "max": 1}]}],
     "test.steps[0].detectors[0].signal = 'temperature': must be one of position"),
    ([{"dwell": {"time": 1.0}, "detectors": [{"signal": "position"}]}],
     "needs min, max, band or error"),
    ([{"dwell": {"time": 1.0}, "detectors": [{"signal": "force", "error": 10.0}]}],
     "a command exists for position only"),
    ([{"dwell": {"time": 1.0}, "detectors": [{"signal": "position", "max": 1,
                                               "action": "explode"}]}],
     "action = 'explode': must be one of indicate, hold, stop, interlock"),
    ([{"dwell": {"time": 1.0}, "gains": {"pid.q": 1.0}}], "gains.pid.q: not a controller"),
    ([{"dwell": {"time": 1.0}, "gains": {"pid.p": -1.0}}], "pid.p = -1: must be in"),
    ([{"dwell": {"time": 1.0}, "gains": {"structure": 1.0}}], "only numbers may change"),
    ([{"ramp": {"to": 0.01}}], "needs a rate [m/s] or a time [s], one"),
    ([{"ramp": {"to": 0.01, "by": 0.01, "time": 1}}], "needs to (an absolute level) or by"),
    ([{"dwell": {"time": 1.0, "rate": 2}}], "test.steps[0].dwell.rate: unknown key"),
    ([{"wiggle": {}}], "test.steps[0]: must name one kind of step"),
    ([{"profile": {"points": [[0, 0.0], [0.5, 0.01], [0.5, 0.0]]}}],
     "points[2]: time 0.5 s does not increase"),
    ([{"profile": {"points": [[0, 0.005], [1, 0.0]]}}],
     "test.steps[0]: starts at 0.005 m where the step before ends at 0 m"),
    ([cyclic(mean=0.003)], "starts at 0.003 m where the step before ends at 0 m"),
    ([cyclic(count=4, ramp_in=3, ramp_out=2)], "ramp_in + ramp_out = 5 cycles, more than"),
    ([cyclic(waveform="square", frequency=20.0, amplitude=1e-4)],
     "the square's rounding takes 0.05 of a cycle, 2.5 samples"),
    ([], "test.steps: must be a list of at least one step"),
])
def test_a_bad_test_file_is_refused_naming_the_key_and_the_rule(steps, says):
    with pytest.raises(TestFileError) as caught:
        program(steps)
    assert says in str(caught.value), str(caught.value)
    assert "\n" not in str(caught.value)


def test_a_time_history_is_refused_for_nan_order_units_rate_and_topic(tmp_path):
    def history(text: str, **spec) -> str:
        path = tmp_path / "h.csv"
        path.write_text(text)
        with pytest.raises(TestFileError) as caught:
            program([{"time_history": {"file": str(path)} | spec}])
        return str(caught.value)

    assert "sample 1 of" in history("time_s,position_m\n0,0\n0.001,nan\n0.002,0\n")
    assert "the time of sample 2" in history("time_s,position_m\n0,0\n0.001,0\n0.001,0\n")
    assert "is in mm; the position loop's unit is m" in history(
        "time_s,position_mm\n0,0\n0.001,0\n0.002,0\n")
    assert "first column 'when'" in history("when,position_m\n0,0\n0.001,0\n0.002,0\n")
    assert "rate_hz = 500 Hz, but" in history(
        "time_s,position_m\n0,0\n0.001,0\n0.002,0\n", rate_hz=500)
    assert "faster than the control rate 1000 Hz" in history(
        "time [s],position [m]\n" + "".join(f"{k * 2e-4},0\n" for k in range(50)))
    assert "only an MCAP file has topics" in history(
        "time_s,position_m\n0,0\n0.001,0\n0.002,0\n", topic="/x")
    with pytest.raises(TestFileError, match="does not exist"):
        program([{"time_history": {"file": str(tmp_path / "none.csv")}}])


def test_a_time_history_from_a_bag_missing_its_topic_is_refused(tmp_path):
    from ehydraulic_control.data.bag import BagWriter

    bag = tmp_path / "empty.mcap"
    BagWriter(bag).close()
    with pytest.raises(TestFileError, match=r"topic: '/ehydraulic/joint_states' has no"):
        program([{"time_history": {"file": str(bag), "topic": "/ehydraulic/joint_states"}}])


def test_a_file_that_is_no_yaml_is_one_line(tmp_path):
    path = tmp_path / "t.yaml"
    path.write_text("test: {steps: [\n")
    with pytest.raises(TestFileError, match=r"t.yaml: not YAML \(line"):
        load_test(path)


# ------------------------------------------------------------------ the command


@pytest.mark.parametrize("waveform", ["sine", "triangle", "square", "haversine"])
def test_the_commands_derivatives_are_those_of_its_level(waveform):
    """Inside every segment ẋ, ẍ, x⃛ are the central differences of x, ẋ, ẍ."""
    p = program([cyclic(waveform=waveform, frequency=0.5 if waveform == "square" else 3.0,
                        count=3, ramp_in=1, ramp_out=1),
                 {"sweep": {"amplitude": 0.002, "f_start": 1, "f_end": 20, "time": 2}},
                 {"ramp": {"to": 0.0, "rate": 0.01}},
                 {"profile": {"points": [[0, 0.0], [0.5, 0.01], [1, 0.0]]}}])
    for seg in p.segments:
        t = np.linspace(seg.t0 + 1e-4, seg.t1 - 1e-4, 5001)
        h = 1e-7
        rows = p.command(t)[0]
        numeric = (p.command(t + h)[0] - p.command(t - h)[0]) / (2 * h)
        for n in range(3):
            scale = max(np.max(np.abs(rows[:, n + 1])), 1e-12)
            assert np.max(np.abs(numeric[:, n] - rows[:, n + 1])) < 1e-6 * scale, \
                (seg.path, n)


@pytest.mark.parametrize("waveform", ["sine", "triangle", "square", "haversine"])
def test_a_cycle_spans_its_amplitude_and_joins_the_next_step(waveform):
    f = 0.5 if waveform == "square" else 2.0
    p = program([cyclic(waveform=waveform, frequency=f, amplitude=0.003, count=4),
                 {"dwell": {"time": 0.5}}], start=0.001)
    t = np.arange(p.samples) / 1000.0
    x = p.command(t)[0][:, 0]
    low, high = (0.001, 0.007) if waveform == "haversine" else (-0.002, 0.004)
    assert x.min() == pytest.approx(low, abs=1e-8)
    assert x.max() == pytest.approx(high, abs=1e-8)
    v_max = np.max(np.abs(p.command(t)[0][:, 1]))
    assert np.max(np.abs(np.diff(x))) <= 1.001 * v_max * 1e-3  # no jump: at most its speed
    assert x[-1] == pytest.approx(0.001, abs=1e-12)


def test_repeats_nest_and_the_count_is_the_sum_of_their_cycles():
    p = program([{"repeat": {"count": 3, "steps": [
        cyclic(count=7), {"repeat": {"count": 2, "steps": [cyclic(count=5), {"dwell": {
            "time": 0.1}}]}}]}}])
    assert p.cycles == 3 * (7 + 2 * 5)
    assert len(p.segments) == 3 * (1 + 2 * 2)
    assert p.segments[3].path == "steps[0].repeat[0].steps[1].repeat[1].steps[0]"
    t = np.arange(p.samples) / 1000.0
    assert p.command(t)[2][-1] == p.cycles


def test_a_time_history_is_replayed_within_a_microsecond_of_its_source(tmp_path):
    """60 s of a band-limited history at 200 Hz, resampled to 1 kHz: against the signal it
    was sampled from (an independent evaluation), the error as time, |e| / max |ẋ|,
    stays within 1 µs; at the source's own samples it is exact."""
    rate, seconds = 200.0, 60.0
    tones = [(0.002, 0.5, 0.3), (0.001, 1.3, 1.1), (0.0005, 3.7, 2.0)]

    def source(t):
        return sum(a * np.sin(2 * np.pi * f * t + ph) for a, f, ph in tones) \
            - sum(a * np.sin(ph) for a, f, ph in tones)

    t_file = np.arange(round(seconds * rate) + 1) / rate
    path = tmp_path / "road.csv"
    path.write_text("time_s,position_m\n" + "".join(
        f"{t:.6f},{x:.12e}\n" for t, x in zip(t_file, source(t_file), strict=True)))
    p = program([{"time_history": {"file": str(path), "rate_hz": 200}}])
    assert p.duration == pytest.approx(seconds)
    t = np.arange(p.samples) / 1000.0
    rows = p.command(t)[0]
    v_max = sum(a * 2 * np.pi * f for a, f, _ in tones)
    inner = (t > 0.5) & (t < seconds - 0.5)  # the spline's ends have no data beyond
    time_error = np.max(np.abs(rows[inner, 0] - source(t[inner]))) / v_max
    assert time_error < 1e-6, time_error
    on_source = np.arange(0, p.samples, 5)
    np.testing.assert_allclose(rows[on_source, 0], source(t_file), atol=1e-12)


# ------------------------------------------------------------------ counting


def test_a_full_cycle_is_every_nth_or_log_spaced():
    assert [n for n in range(1, 60) if full_cycle(n, every=20)] == [1, 20, 40]
    assert [n for n in range(1, 1001) if full_cycle(n, per_decade=2)] == \
        [1, 3, 10, 32, 100, 316, 1000]
    assert not full_cycle(0, every=1)


def test_the_rainflow_count_of_a_sine_is_its_cycles():
    x = 0.004 * np.sin(2 * np.pi * np.arange(10_001) / 1000.0)  # 10 cycles
    rev = Reversals(gate=1e-5)
    for chunk in np.array_split(x, 7):  # across chunks as a run feeds it
        rev.feed(chunk)
    counts = rainflow_count(rev.finish(), 0.008 / 50)
    # 9.5 full-range cycles, and the half cycles from the first sample (0) to the first
    # peak and from the last valley to the last sample (0): two halves of 4 mm
    assert sum(c for r, c in counts if r > 0.0079) == pytest.approx(9.5)
    assert [(round(r, 4), c) for r, c in counts if r < 0.0079 and c] == [(0.004, 1.0)]


# ------------------------------------------------------------------ running it


def test_a_sine_test_runs_its_exact_count_with_peaks_on_the_command():
    """The nominal rig at 1 kHz, the node's PID: every commanded cycle is counted once;
    after the ramp-in each peak is within 1 % of the command's (0.49 % measured), each
    valley within 1.3 % (1.24 %: the PID's one feedforward 1/K_q is the extending side's,
    and the rod side's smaller area moves faster per ampere; docs/tests.md)."""
    p = program([cyclic(count=60, ramp_in=5, ramp_out=5)],
                acquisition={"level_crossings": [0.002], "full_cycles": {"every": 25}})
    run = run_test(p, RIG, SETTINGS, chunk_seconds=1.7)  # chunks cut cycles anywhere
    assert run.end == "complete" and run.cycles == 60
    assert run.peaks[:, 0].tolist() == list(range(1, 61))
    full = run.peaks[5:-5]
    assert np.max(np.abs(full[:, 2] - full[:, 3])) < 0.01 * 0.004
    assert np.max(np.abs(full[:, 5] - full[:, 6])) < 0.013 * 0.004
    assert set(np.unique(run.full[:, 1])) == {1.0, 25.0, 50.0}
    up = run.crossings[run.crossings[:, 2] > 0]
    assert len(up) == len(run.crossings) - len(up)  # each up-crossing has its down
    assert 50 <= len(up) <= 60


def test_a_stop_detector_tapers_to_the_safe_level_and_names_itself():
    p = program([cyclic(count=40)], detectors=[
        {"name": "count limit", "signal": "cycles", "max": 12, "action": "stop"}],
        safe_level=-0.001, taper_time=0.3)
    run = run_test(p, RIG, SETTINGS)
    assert run.end == "stopped"
    (trip,) = run.trips
    assert trip.detector.name == "count limit" and trip.cycle == 13
    assert "tripped at" in trip.line() and "cycle 13" in trip.line()
    assert run.duration == pytest.approx(trip.t + 0.3 + 0.2, abs=2e-3)
    # the taper's 0.3 s still cycles, fading: 1.5 cycles more at 5 Hz, counted
    assert run.cycles == 15 and len(run.peaks) == 16 and run.peaks[-1, 2] < 0.002
    assert run.final_command == pytest.approx(-0.001, abs=1e-12)  # at the safe level
    assert run.final_position == pytest.approx(-0.001, abs=1e-4)


def test_a_hold_detector_holds_the_level_and_an_interlock_trips_the_supervisor():
    """A persistence that is not met trips nothing; one that is, does."""
    band = {"signal": "position", "band": [-0.0035, 0.0035]}
    quiet = run_test(program([cyclic(count=6)], detectors=[
        band | {"persistence": 0.5, "action": "hold"}]), RIG, SETTINGS)
    assert quiet.end == "complete" and not quiet.trips
    held = run_test(program([cyclic(count=6)], detectors=[
        band | {"persistence": 0.005, "action": "hold"}]), RIG, SETTINGS)
    assert held.end == "held" and held.trips[0].value > 0.0035
    assert 0.0035 < held.final_command < 0.004  # held where the command was at the trip
    tripped = run_test(program([cyclic(count=6)], detectors=[
        band | {"persistence": 0.005, "action": "interlock"}]), RIG, SETTINGS)
    assert tripped.end == "interlock" and "FAULT" in tripped.notes[-1]


def test_an_indicate_detector_is_named_and_the_test_goes_on():
    p = program([cyclic(count=8)], detectors=[
        {"name": "soft", "signal": "position", "max": 0.003, "action": "indicate"}])
    run = run_test(p, RIG, SETTINGS)
    assert run.end == "complete" and run.cycles == 8
    assert [t.detector.name for t in run.trips] == ["soft"]  # once, not every cycle


def test_a_steps_own_gains_and_detectors_hold_in_that_step_only():
    p = program([cyclic(count=4), {"dwell": {"time": 0.3}, "gains": {"pid.p": 0.5},
                                   "detectors": [{"signal": "position", "max": 0.0005,
                                                  "action": "indicate"}]}])
    run = run_test(p, RIG, SETTINGS)
    assert run.end == "complete"
    assert run.trips == []  # the cycles reached 4 mm, but not in the dwell


@pytest.mark.parametrize("name", ["block_loading.yaml", "road_load.yaml", "sine_sweep.yaml"])
def test_the_example_tests_load_and_lay_out(name):
    test = load_test(EXAMPLES / name)
    p = layout(test, 0.0, LIMITS)
    assert p.duration > 0 and p.segments
    data = yaml.safe_load((EXAMPLES / name).read_text())
    assert data["test"]["name"] == test.name


# ------------------------------------------------------------------ the command line


def test_test_check_and_run_from_the_command_line(tmp_path, capsys):
    from ehydraulic_control.tools.cli import main

    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump({"test": {"name": "cli", "steps": [
        cyclic(count=6), {"dwell": {"time": 0.2}}], "detectors": [
        {"signal": "cycles", "max": 3, "action": "stop"}]}}))
    plot = tmp_path / "cmd.png"
    assert main(["test", "check", str(path), "--plot", str(plot)]) == 0
    out = capsys.readouterr().out
    assert "test 'cli': 2 steps once unrolled" in out and "6 counted cycles" in out
    assert plot.stat().st_size > 1000
    folder = tmp_path / "out"
    assert main(["simulate", "--test", str(path), "--out-dir", str(folder)]) == 3  # stopped
    out = capsys.readouterr().out
    assert "stopped: " in out and "detector 'cycles'" in out
    for name in ("summary.json", "peaks.csv", "crossings.csv", "rainflow.csv",
                 "full_cycles.csv"):
        assert (folder / name).is_file(), name
    assert yaml.safe_load((folder / "summary.json").read_text())["end"] == "stopped"


@pytest.mark.parametrize(("argv", "says"), [
    (["test", "check", "none.yaml"], "no test file none.yaml"),
    (["test", "check", "{bad}"], "repeat.count = 0: must be a whole number"),
    (["simulate", "--test", "{good}", "--amplitude", "0.1"],
     "--amplitude does not apply with --test"),
    (["simulate", "--params-file", "x.yaml"], "--params-file applies with --test only"),
    (["test", "run", "{good}", "--params-file", "{good}"], "no controller's ros__parameters"),
    (["test", "run", "{good}", "--start", "0.09"], "starts at 0.09 m, outside the soft"),
])
def test_bad_input_to_the_test_commands_is_one_line_and_exit_2(tmp_path, capsys, argv,
                                                                says):
    from ehydraulic_control.tools.cli import main

    good, bad = tmp_path / "good.yaml", tmp_path / "bad.yaml"
    good.write_text(yaml.safe_dump({"test": {"steps": [cyclic()]}}))
    bad.write_text(yaml.safe_dump({"test": {"steps": [{"repeat": {"count": 0, "steps": [
        cyclic()]}}]}}))
    argv = [a.format(good=good, bad=bad) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1, err


# ------------------------------------------------------------------ playing it


def _play(player, t0: float, t1: float, dt: float = 1e-3):
    """The command at each sample, the test moved on at each (as a node's samples do)."""
    t = np.arange(round(t0 / dt), round(t1 / dt)) * dt
    rows = []
    for tk in t:
        rows.append(tuple(player(tk)))
        player.advance(tk)
    return t, np.array(rows)


def test_a_played_test_holds_and_resumes_without_a_jump_and_counts_once():
    from ehydraulic_control.sequence.player import BLEND_S, TestPlayer

    p = program([cyclic(count=10, ramp_in=1, ramp_out=1)])  # 2 s at 5 Hz
    player = TestPlayer(p, RIG.A_b, RIG.A_t)
    player(10.0)  # a reference table filled ahead asks early: the test does not end
    assert player.state == "running"
    _, before = _play(player, 0.0, 0.512)
    ok, _ = player.hold(0.512)
    assert ok and player.state == "held"
    held_count = player.cycles(0.512)
    _, during = _play(player, 0.512, 1.5)
    assert np.all(during[round(BLEND_S / 1e-3) + 1:, 0] == during[-1, 0])  # held still
    assert player.cycles(1.4) == held_count == 2
    ok, _ = player.resume(1.5)
    t_r, after = _play(player, 1.5, 4.0)
    x = np.concatenate([before[:, 0], during[:, 0], after[:, 0]])
    v = np.concatenate([before[:, 1], during[:, 1], after[:, 1]])
    a = np.concatenate([before[:, 2], during[:, 2], after[:, 2]])
    # no jump in the command or its velocity: each step within its derivative's bound
    assert np.max(np.abs(np.diff(x))) <= 1.01 * np.max(np.abs(v)) * 1e-3
    assert np.max(np.abs(np.diff(v))) <= 1.01 * np.max(np.abs(a)) * 1e-3
    # the program went on from where it was held: it ends 1.5 − 0.512 s later
    assert player.state == "complete" and player.cycles(4.0) == 10
    assert after[-1, 0] == pytest.approx(0.0, abs=1e-12)
    late = (t_r > 1.5 + BLEND_S) & (t_r < 2.5)  # past the resume's blend: the program
    expected = p.command(t_r[late] - (1.5 - 0.512))[0]
    scale = np.max(np.abs(expected), axis=0)  # each derivative to its own size's rounding
    assert np.all(np.abs(after[late] - expected) <= 1e-10 * scale)
    assert player.program_time(1.6) == pytest.approx(0.612)
    assert not player.resume(4.0)[0] and not player.hold(4.0)[0]


def test_a_played_test_stops_on_its_detector_with_a_taper():
    from ehydraulic_control.sequence.player import TestPlayer

    p = program([cyclic(count=20)], safe_level=0.001, taper_time=0.4, detectors=[
        {"name": "drift", "signal": "tracking_error", "max": 0.0005, "persistence": 0.003,
         "action": "stop"}])
    player = TestPlayer(p, RIG.A_b, RIG.A_t, batch=10)
    trips = []
    for k in range(1500):
        t = k * 1e-3
        x_d = player(t).x
        drift = 0.001 if t > 0.7 else 0.0  # the position runs away from 0.7 s on
        trips += player.observe(t, x_d + drift, x_d, 1e6, 1e6, 0.0)
    (trip,) = trips
    assert trip.detector.name == "drift" and 0.703 <= trip.t <= 0.704
    assert player.state == "stopped"
    assert player(1.5).x == pytest.approx(0.001, abs=1e-12)
    # the rainflow count of what was measured: 3.5 cycles of 8 mm, drifting at the end
    counts = player.rainflow()
    assert sum(c for r, c in counts if r > 0.0075) == pytest.approx(3.5, abs=0.5), counts
    status = player.status(1.5)
    assert status["rainflow_largest_range_m"] > 0.0075
    assert player.status(1.5)["state"] == "stopped" and "drift" in player.status(1.5)["trips"][0]


def test_an_interlock_detector_is_left_to_the_supervisor():
    from ehydraulic_control.sequence.player import TestPlayer

    p = program([cyclic(count=4)], detectors=[
        {"signal": "pressure_b", "max": 2e7, "action": "interlock"}])
    player = TestPlayer(p, RIG.A_b, RIG.A_t, batch=5)
    found = []
    for k in range(20):
        found += player.observe(k * 1e-3, 0.0, 0.0, 2.5e7 if k == 7 else 1e6, 1e6, 0.0)
    assert [t.detector.action for t in found] == ["interlock"]
    assert player.state == "tripped"


def test_analyze_reports_a_bags_test_peaks_over_the_count(tmp_path, capsys):
    """A recorded run with controller/test/peaks (as the controller publishes them):
    analyze names the cycles and the largest peak and valley errors, and plots them."""
    from bagutil import JS, SHARE, joint_state_cdr

    from ehydraulic_control.data.bag import BagWriter, message_definition
    from ehydraulic_control.data.topics import STATUS_TOPIC, TEST_PEAK_NAMES, TEST_PEAKS_TOPIC
    from ehydraulic_control.tools.cli import main

    path = tmp_path / "run.mcap"
    bag = BagWriter(path)
    for topic in (STATUS_TOPIC, TEST_PEAKS_TOPIC):
        bag.add_topic(topic, JS, message_definition(JS, SHARE))
    for k in range(400):
        t = 100.0 + k * 1e-3
        bag.write(STATUS_TOPIC, joint_state_cdr(
            t, ("x_d", "dx_d", "x_p", "v_p", "e", "F_p", "F_pd", "i_unsat", "i_v", "state",
                "cause"), (0.0, 0.0, 1e-5, 0.0, 1e-5, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0)),
            round(t * 1e9))
    for n in range(1, 4):
        row = (n, 0.1 * n, 0.004 + 1e-5 * n, 0.004, 0.1 * n + 0.05, -0.004 - 3e-5, -0.004)
        bag.write(TEST_PEAKS_TOPIC, joint_state_cdr(100.0 + 0.1 * n, TEST_PEAK_NAMES, row),
                  round((100.0 + 0.1 * n) * 1e9))
    bag.close()
    plot = tmp_path / "run.png"
    assert main(["analyze", str(path), "--plot", str(plot)]) == 0
    out = capsys.readouterr().out
    assert "test: 3 cycles: peak − command max 0.0300 mm" in out, out
    assert "valley − command max 0.0300 mm" in out
    assert (tmp_path / "run-peaks.png").stat().st_size > 1000


def test_a_time_history_is_read_from_a_bags_joint_states(tmp_path):
    """An MCAP's JointState topic (a recorded run's positions), by their stamps."""
    from bagutil import JS, SHARE, joint_state_cdr

    from ehydraulic_control.data.bag import BagWriter, message_definition

    path = tmp_path / "run.mcap"
    bag = BagWriter(path)
    bag.add_topic("/ehydraulic/joint_states", JS, message_definition(JS, SHARE))
    t = 50.0 + np.arange(501) * 2e-3  # 1 s at 500 Hz, stamped from 50 s
    x = 0.002 * np.sin(2 * np.pi * (t - t[0])) ** 2
    for tk, xk in zip(t, x, strict=True):
        bag.write("/ehydraulic/joint_states", joint_state_cdr(tk, ("piston",), (xk,)),
                  round(tk * 1e9))
    bag.close()
    p = program([{"time_history": {"file": str(path), "topic": "/ehydraulic/joint_states",
                                   "rate_hz": 500}}])
    assert p.duration == pytest.approx(1.0)
    rows = p.command(t[::50] - t[0])[0]
    np.testing.assert_allclose(rows[:, 0], x[::50], atol=1e-12)


def test_a_sweeps_partial_last_cycle_is_not_counted_nor_captured():
    """1 to 7 Hz over 1.5 s, log: 4.6 cycles of phase, 4 counted, 4 peak rows."""
    from ehydraulic_control.sequence.player import TestPlayer

    p = program([{"sweep": {"amplitude": 0.001, "f_start": 1, "f_end": 7, "time": 1.5}}])
    assert p.cycles == 4
    run = run_test(p, RIG, SETTINGS)
    assert run.cycles == 4 and run.peaks[:, 0].tolist() == [1, 2, 3, 4]
    player = TestPlayer(p, RIG.A_b, RIG.A_t)
    for k in range(1700):
        t = k * 1e-3
        x = player(t).x
        player.observe(t, x, x, 1e6, 1e6, 0.0)
    peaks, _ = player.take_captures(final=True)
    assert peaks[:, 0].tolist() == [1, 2, 3, 4]
