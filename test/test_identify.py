"""Identification against hidden truth: random true rigs, an excitation run recorded as
a rig engineer would (PID, sensor noise, 16-bit inputs, sensor delay), then
``identify`` from what the bag holds. And the command's bad input, each one line."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from bagutil import JS, SHARE, joint_state_cdr

from ehydraulic_control.core.identification import FREE, Recording, identify
from ehydraulic_control.core.rig import default_rig, load_rig
from ehydraulic_control.data.bag import BagWriter, message_definition
from ehydraulic_control.tools.cli import main as cli_main
from ehydraulic_sim.commissioning import draw_rig, record_excitation

NOMINAL = default_rig()
# the accuracy, relative
WITHIN = {"beta_e": 0.03, "C_v1": 0.03, "C_v2": 0.03, "C_v3": 0.03, "C_v4": 0.03,
          "F_c": 0.10, "F_s": 0.10, "sigma": 0.10, "valve_bandwidth_hz": 0.10}
# absolute: the spool's lap and play [share of i_rated], the transducers' offsets [Pa]
WITHIN_ABS = {"valve_lap_ratio": 1e-3, "valve_hysteresis_ratio": 1e-3,
              "pressure_offset_b": 2e4, "pressure_offset_t": 2e4}
# what the paper's valve and sensors lack, on draw 101 (docs/plant.md's typical values)
REAL_VALVE = {"valve_lap_ratio": 0.015, "valve_hysteresis_ratio": 0.012}
REAL_SENSORS = {"pressure_offset_b": 8e4, "pressure_offset_t": -6e4}


# two draws: one with a lapped spool, its play and offset transducers, which identifies
# well, and the stick-slip one whose standard errors under-cover (below), on the paper's
# valve; benchmarks/identify.py counts the shares over 20 (docs/commissioning.md)
@pytest.fixture(scope="module", params=[101, 102])
def draw(request):
    true = draw_rig(NOMINAL, request.param)
    real = request.param == 101
    plant, sensors = (REAL_VALVE, REAL_SENSORS) if real else ({}, {})
    rec, _ = record_excitation(true, NOMINAL, seed=request.param, plant=plant,
                               sensors=sensors)
    return true, rec, true.truth(plant, sensors), identify(rec, NOMINAL)


def test_the_identified_rig_is_the_true_one(draw):
    true, _, truth, found = draw
    assert found.delay_samples == true.delay_samples, found.cost_by_delay
    for name, share in WITHIN.items():
        e = found.estimates[name]
        assert e.identified, name
        assert abs(e.value - truth[name]) <= share * truth[name], \
            (name, e.value, truth[name])
    for name, within in WITHIN_ABS.items():
        e = found.estimates[name]
        assert e.identified and abs(e.value - truth[name]) <= within, \
            (name, e.value, truth[name])
    if truth["valve_lap_ratio"] == 0.0:
        # the test's ramps (2.5, 10, 40 mm/s) have one speed below 2 v_s: v_s is kept, named
        assert [w[:10] for w in found.warnings] == ["v_s kept: "], found.warnings
        assert found.estimates["v_s"].value == NOMINAL.v_s
    else:  # the lapped spool's PID ramps at two speeds below 2 v_s: v_s is seen
        assert found.warnings == [] and found.estimates["v_s"].identified
        assert abs(found.estimates["v_s"].value / truth["v_s"] - 1.0) <= 0.10


def test_the_standard_errors_cover_the_error(draw, request):
    """|error| ≤ 3 σ for every estimate (the benchmark counts the share over 20 draws).

    Draw 102 has F_s twice F_c: the slow ramps stick and slip, the cost has local minima
    there, and the standard errors of β_e, F_s, σ and the valve's damping are 2-3 times
    too small (measured: z = −4.2, −10.6, −3.4, −3.5); docs/commissioning.md."""
    if "102" in request.node.name:
        request.applymarker(pytest.mark.xfail(strict=True, reason="stick-slip: the "
                                              "standard errors under-cover"))
    _, _, truth, found = draw
    # an estimate the run identified has a finite standard error: a NaN is a miss
    misses = {name: (e.value - truth[name]) / e.std_error for name, e in
              found.estimates.items() if name != "i_v_off" and e.identified
              and not abs(e.value - truth[name]) <= 3.0 * e.std_error}
    assert len(misses) <= 1, misses  # of 15: about 90 % or more covered in each draw
    off = found.estimates["i_v_off"]
    assert abs(off.value) <= max(3.0 * off.std_error, 1e-6)  # the truth is 0 A


def _bag(path: Path, rec: Recording, pressures: bool = True, keep=None) -> Path:
    """The run as the recorder writes it: the status (x_p measured, i_v) and pressures."""
    bag = BagWriter(path)
    topics = ["/controller/status"] + (["/ehydraulic/pressures"] if pressures else [])
    for topic in topics:
        bag.add_topic(topic, JS, message_definition(JS, SHARE))
    for k in range(len(rec.x_p)):
        if keep is not None and not keep[k]:
            continue
        t = 1000.0 + k * rec.dt
        status = (0.0, rec.x_p[k], rec.i_v[k], 2.0)
        bag.write("/controller/status",
                  joint_state_cdr(t, ("x_d", "x_p", "i_v", "state"), status), k)
        if pressures:
            bag.write("/ehydraulic/pressures",
                      joint_state_cdr(t, ("p_b", "p_t"), (rec.p_b[k], rec.p_t[k]), "effort"), k)
        if k % 2000 == 1999:
            bag.flush()
    bag.close()
    return path


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    true = draw_rig(NOMINAL, 7)
    rec, _ = record_excitation(true, NOMINAL, seed=7)
    return true, rec, tmp_path_factory.mktemp("identify")


def test_identify_from_a_bag_writes_a_rig_every_command_loads(recorded, capsys):
    """NaN samples (a cable glitch) and lost cycles are skipped and counted; the YAML is
    config/rig.yaml's layout with the valve, the delay and the uncertainties beside it."""
    true, rec, folder = recorded
    x = rec.x_p.copy()
    x[5000:5005] = math.nan  # five NaN samples
    keep = np.ones(len(x), dtype=bool)
    keep[9000:9003] = False  # three cycles the recorder never got
    glitchy = Recording(rec.dt, x, rec.p_b, rec.p_t, rec.i_v)
    bag = _bag(folder / "run.mcap", glitchy, keep=keep)
    out, plot = folder / "identified.yaml", folder / "fit.png"
    code = cli_main(["identify", str(bag), "--out", str(out), "--plot", str(plot)])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    # the lost cycles named as missing, the sensor's NaN as skipped; 3 is no warning
    assert f"3 of {len(x)} cycles missing from the bag" in printed.out, printed.out
    assert "5 samples with NaN skipped" in printed.out, printed.out
    assert "missing from the bag:" not in printed.out
    rig = load_rig(out)  # what --rig and rig_file read
    assert abs(rig.beta_e / true.rig.beta_e - 1.0) < 0.03
    assert abs(rig.F_c / true.rig.F_c - 1.0) < 0.10
    extra = yaml.safe_load(out.read_text())["/**"]["ros__parameters"]["identification"]
    assert extra["delay_samples"] == true.delay_samples
    assert abs(extra["valve_bandwidth_hz"] / true.valve_bandwidth_hz - 1.0) < 0.10
    assert set(extra["std_error"]) == set(FREE) and extra["skipped_samples"] == 8
    assert plot.stat().st_size > 20_000
    # the identified rig runs the rest of the tool chain
    assert cli_main(["simulate", "--rig", str(out), "--structure", "pid"]) == 0


def _one_line_error(args, capsys, match: str) -> None:
    code = cli_main(["identify", *args])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and match in err, err


def test_bad_input_is_one_line_and_exit_2(recorded, capsys):
    _, rec, folder = recorded
    out = str(folder / "never.yaml")
    no_pressure = _bag(folder / "nopressure.mcap", rec, pressures=False)
    _one_line_error([str(no_pressure), "--out", out], capsys, "no /ehydraulic/pressures")
    n = round(1.5 / rec.dt)
    short = Recording(rec.dt, rec.x_p[:n], rec.p_b[:n], rec.p_t[:n], rec.i_v[:n])
    _one_line_error([str(_bag(folder / "short.mcap", short)), "--out", out], capsys,
                    "at least 2 s")
    still = Recording(rec.dt, np.full(4000, 1e-3), rec.p_b[:4000], rec.p_t[:4000],
                      np.zeros(4000))
    _one_line_error([str(_bag(folder / "still.mcap", still)), "--out", out], capsys,
                    "no motion")
    pinned = Recording(rec.dt, rec.x_p[:6000], rec.p_b[:6000], rec.p_t[:6000],
                       np.where(np.arange(6000) % 3, NOMINAL.i_rated, -NOMINAL.i_rated))
    _one_line_error([str(_bag(folder / "pinned.mcap", pinned)), "--out", out], capsys,
                    "at its limit")
    bad_rig = folder / "bad_rig.yaml"
    bad_rig.write_text((Path(__file__).resolve().parent.parent / "config" / "rig.yaml")
                       .read_text().replace("beta_e: 1.0e9", "beta_e: -1.0e9"))
    _one_line_error([str(no_pressure), "--rig", str(bad_rig), "--out", out], capsys,
                    "beta_e")
    _one_line_error([str(no_pressure), "--fix", "beta", "--out", out], capsys,
                    "--fix beta: not a parameter")
    _one_line_error([str(folder), "--out", out], capsys, "directory")
    assert not Path(out).exists()


def test_a_fixed_key_keeps_its_start_value_and_no_ramps_are_named(recorded):
    true, rec, _ = recorded
    start = NOMINAL.replace(C_L=7e-13)
    n = round(8.0 / rec.dt)  # the multisine only: no ramps
    part = Recording(rec.dt, rec.x_p[:n], rec.p_b[:n], rec.p_t[:n], rec.i_v[:n])
    # at the true delay only: the search over delays is the draws' test, and each delay
    # is a fit of its own (a quarter of the time)
    found = identify(part, start, fix=["C_L"], delays=[true.delay_samples])
    assert found.estimates["C_L"].value == 7e-13 and math.isnan(
        found.estimates["C_L"].std_error)
    assert found.rig.C_L == 7e-13
    assert any("friction not identified" in w for w in found.warnings), found.warnings
    assert not found.estimates["F_c"].identified and found.rig.F_c == start.F_c


def test_cycles_missing_beyond_a_share_are_a_warning():
    from ehydraulic_control.tools.identify import MISSING_WARN_SHARE, missing_warning

    assert missing_warning(0, 20000) == ""
    assert missing_warning(int(MISSING_WARN_SHARE * 20000), 20000) == ""
    warning = missing_warning(586, 20000)
    assert warning.startswith("586 of 20000 cycles (2.9%) are missing from the bag: the "
                              "recorder lost them"), warning


def test_every_stage_one_parameter_is_bounded_within_a_factor_of_100(monkeypatch):
    """A rig with dynamics the model lacks (a load mode) once drove a log parameter of the
    pressure fit past exp's range, and identify raised OverflowError: each log parameter
    is bounded within a factor of 100 of its start (LOG_SPAN), the others as before."""
    import ehydraulic_control.core.identification as ident

    class SeenError(Exception):
        pass

    seen = []

    def capture(fun, x0, bounds, **kwargs):
        seen.append((np.asarray(x0), bounds))
        raise SeenError

    monkeypatch.setattr(ident, "least_squares", capture)
    rec, _ = record_excitation(draw_rig(NOMINAL, 101), NOMINAL, seed=101)
    with pytest.raises(SeenError):
        identify(rec, NOMINAL)
    x0, (lo, hi) = seen[0]
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)), (lo, hi)
    assert np.all(lo < x0) and np.all(x0 < hi)
    logs = np.array([name in ident._LOG for name in ident._PRESSURE])
    assert len(x0) == len(logs) and logs.sum() == 7
    assert np.all((hi - lo)[logs] <= 2 * math.log(100.0) + 1e-9), (lo, hi)
