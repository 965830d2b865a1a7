"""ControllerCore offline against the plant: the force structure and its safe FAULT."""

from __future__ import annotations

import numpy as np
import pytest

from ehydraulic_control.controller.checks import gain_check
from ehydraulic_control.controller.settings import (
    ControllerSettings,
    InterlockLimits,
    ReferenceSettings,
)
from ehydraulic_control.controller.supervisor import ControllerCore
from ehydraulic_control.core.laws import CascadeGains, SettingsError
from ehydraulic_control.core.rig import default_rig
from ehydraulic_sim.simulator import PlantSimulator

RATE = 1000.0


def _loop(core: ControllerCore, sim: PlantSimulator, n: int) -> list[dict[str, float]]:
    rows = []
    for _ in range(n):
        r = sim.read()
        result = core.step(sim.time, r.x_p, r.v_p, r.p_b, r.p_t)
        rows.append({**result.values, "t": sim.time, "i_v": result.i_v})
        sim.step(result.i_v)
    return rows


def _force_settings(amplitude: float, **limits) -> ControllerSettings:
    return ControllerSettings(
        structure="force", gains=CascadeGains(250.0, 6.95e5, 5560.0), control_rate=RATE,
        reference=ReferenceSettings(type="tanh_step", start_time=0.05, rise_time=0.05,
                                    force_amplitude=amplitude),
        limits=InterlockLimits(**limits))


def test_force_structure_holds_then_tracks_a_force_step():
    rig = default_rig()
    core = ControllerCore(rig, _force_settings(-80.0))
    sim = PlantSimulator(rig, 1.0 / RATE)
    _loop(core, sim, 5)
    assert core.enable()[0]
    hold = _loop(core, sim, 100)
    target = hold[0]["F_pd"]  # F_p when enabled (it drifted while DISABLED, at zero current)
    assert all(r["F_pd"] == target for r in hold)
    assert abs(hold[-1]["F_p"] - target) < 0.5  # e_F decays as exp(-k_o t), Eq. (21)
    ok, message = core.start()
    assert ok and "F_p" in message
    run = _loop(core, sim, 150)
    e_F = np.array([r["e_F"] for r in run])
    F_pd = np.array([r["F_pd"] for r in run])
    # Down by 80 N: the net force stays below stiction, so this is the force loop alone.
    assert F_pd[-1] - F_pd[0] == pytest.approx(-80.0, rel=0.02)
    assert np.max(np.abs(e_F[20:])) < 0.05 * 80.0  # within 5 % of the step at 1 kHz
    assert all(np.isnan(r["x_d"]) for r in run)


def test_force_fault_zeroes_the_current_even_with_hold_action():
    rig = default_rig()
    core = ControllerCore(rig, _force_settings(2000.0, position_max=0.01,
                                               position_action="hold"))
    sim = PlantSimulator(rig, 1.0 / RATE)
    _loop(core, sim, 5)
    core.enable()
    core.start()
    rows = _loop(core, sim, 400)  # 2 kN net lifts the free piston past the 10 mm limit
    assert core.state == "FAULT" and "soft limits" in core.fault_cause
    assert core.fault_action == "disable"
    after = [r for r in rows if r["state"] == 3.0]
    assert after and all(r["i_v"] == 0.0 for r in after)


def test_force_gain_check_judges_the_sampled_pole():
    rig = default_rig()
    assert gain_check(rig, _force_settings(100.0)) == ""
    fast = ControllerSettings(structure="force", gains=CascadeGains(900.0, 6.95e5, 5560.0),
                              control_rate=RATE)
    assert "k_o <= 500" in gain_check(rig, fast)


def test_a_reference_beyond_the_soft_limits_is_refused_where_it_would_start():
    """The command line's reach check (core.reference.reach_problem), on the controller:
    settings refuse a move wider than the limits; start refuses one that would leave them
    from where the piston is, and stays in HOLD with the valve held."""
    with pytest.raises(SettingsError, match=r"x_d moves over 0\.2 m, more than the soft limits"):
        ControllerSettings(reference=ReferenceSettings(amplitude=0.2))
    with pytest.raises(SettingsError, match=r"moves over 0\.16 m"):  # a sine: 2 |A|
        ControllerSettings(reference=ReferenceSettings(type="sine", amplitude=0.08))
    ControllerSettings(structure="force", reference=ReferenceSettings(amplitude=0.2))  # N
    rig = default_rig()
    settings = ControllerSettings(reference=ReferenceSettings(amplitude=0.05))
    core = ControllerCore(rig, settings)
    sim = PlantSimulator(rig, 1.0 / RATE, initial_position=0.03)
    _loop(core, sim, 2)
    assert core.enable()[0]
    ok, message = core.start()  # 0.03 + 0.05 m > 0.07 m
    assert not ok and "start refused from x_p = 0.03" in message, message
    assert "x_d reaches 0.08" in message and "beyond the soft limits [-0.07, 0.07] m" in message
    assert core.state == "HOLD"
    core.apply(ControllerSettings(reference=ReferenceSettings(amplitude=-0.05)))
    ok, message = core.start()  # 0.03 − 0.05 m: inside
    assert ok and core.state == "RUN", message


def test_a_given_reference_runs_from_hold_with_its_own_time():
    """start_with: only from HOLD and in position control; RUN tracks the reference at
    the time since its start sample, which run_time gives; the last position and the
    reference tracked are the core's own."""
    from ehydraulic_control.core.laws import ReferenceSample

    rig = default_rig()
    seen: list[float] = []

    def reference(t: float) -> ReferenceSample:
        seen.append(t)
        return ReferenceSample(0.001 * t, 0.001, 0.0, 0.0)

    core = ControllerCore(rig, ControllerSettings(structure="pid", control_rate=RATE))
    assert core.last_position is None and core.run_time() is None
    ok, why = core.start_with(reference, "test 'x'")
    assert not ok and why == "start needs HOLD, state is DISABLED"
    core.step(0.0, 0.0005, 0.0, 5e6, 5e6)
    assert core.last_position == 0.0005
    assert core.enable()[0]
    core.step(0.001, 0.0005, 0.0, 5e6, 5e6)
    ok, why = core.start_with(reference, "test 'x'")
    assert ok and why == "RUN test 'x' from x_p = 0.000500 m" and core.state == "RUN"
    assert core.reference is reference and core.run_time() == 0.0
    assert not core.start_with(reference, "again")[0]  # RUN is no HOLD
    result = core.step(0.0035, 0.0006, 0.0, 5e6, 5e6)
    assert seen[-1] == pytest.approx(0.0025) and core.run_time() == pytest.approx(0.0025)
    assert result.values["x_d"] == pytest.approx(0.0000025)
    assert core.hold()[0] and core.run_time() is None and core.reference is not reference
    force = ControllerCore(rig, _force_settings(100.0))
    force.step(0.0, 0.0, 0.0, 5e6, 5e6)
    assert force.enable()[0]
    ok, why = force.start_with(reference, "test")
    assert not ok and why == "a test runs in position control, not structure force"
