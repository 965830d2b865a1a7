"""The controller's state machine and every interlock: trigger, action, latch, first cause, reset.

Synthetic measurements, no plant: each test names the sample at which an
interlock must trip and checks the action sample by sample. The rate is
1024 Hz so that every time and limit is exact in binary (an off-by-one
comparison cannot hide behind rounding).
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from ehydraulic_control.controller.settings import (
    ControllerSettings,
    InterlockLimits,
    ReferenceSettings,
    make_law,
)
from ehydraulic_control.controller.supervisor import (
    CAUSE_CODES,
    FAULT_CAUSES,
    STATE_CODES,
    ControllerCore,
)
from ehydraulic_control.core.laws import CascadeGains, Measurement, ReferenceSample, SettingsError
from ehydraulic_control.core.model import static_equilibrium
from ehydraulic_control.core.rig import default_rig

RIG = default_rig()
RATE = 1024.0
DT = 1.0 / RATE
P_B, P_T, I_EQ = static_equilibrium(RIG)
GAINS = CascadeGains(250.0, 6.95e5, 5560.0)


def _fresh(value):
    """A string as a ROS parameter delivers it: equal to the literal, not the same object."""
    return "".join(value) if isinstance(value, str) else value


def _settings(structure: str = "io_linearizing", start_time: float = 0.0,
              **limits) -> ControllerSettings:
    limits = {k: _fresh(v) for k, v in limits.items()}
    return ControllerSettings(structure=_fresh(structure), gains=GAINS, control_rate=RATE,
                              limits=InterlockLimits(**limits),
                              reference=ReferenceSettings(type="tanh_step", amplitude=0.004,
                                                          start_time=start_time,
                                                          rise_time=0.05))


class Rig:
    """A core fed by hand: time advances one period per sample."""

    def __init__(self, structure: str = "io_linearizing", start_time: float = 0.0,
                 **limits) -> None:
        self.core = ControllerCore(RIG, _settings(structure, start_time, **limits))
        self.k = 0

    def step(self, x: float = 0.0, p_b: float = P_B, p_t: float = P_T, v: float = 0.0):
        r = self.core.step(self.k * DT, x, v, p_b, p_t)
        self.k += 1
        return r

    def enable(self) -> None:
        self.step()
        assert self.core.enable(self.k * DT)[0]
        assert self.core.state == "HOLD"

    def run(self) -> None:
        self.enable()
        self.step()
        assert self.core.start()[0]
        assert self.core.state == "RUN"


def _hold_current(x_hold: float, x: float, v: float = 0.0) -> float:
    """The io law's current holding ``x_hold`` from a fresh law (an independent instance)."""
    law = make_law(RIG, _settings())
    out = law.update(ReferenceSample(x_hold, 0.0, 0.0, 0.0),
                     Measurement(x, v, P_B, P_T, RIG.p_S, RIG.p_R))
    return out.i_v


def _assert_latched(rig: Rig, cause: str, action: str, x_hold: float | None = None,
                    samples: int = 30) -> None:
    """Good samples do not clear FAULT; the action holds sample by sample."""
    core = rig.core
    assert core.state == "FAULT" and core.fault_cause == cause
    assert core.fault_action == action
    for n in range(samples):
        x = 0.0005 * math.sin(n)  # good data, inside every limit
        r = rig.step(x)
        assert core.state == "FAULT" and core.fault_cause == cause
        assert r.values["state"] == STATE_CODES["FAULT"]
        if action == "disable":
            assert r.i_v == 0.0 and math.isnan(r.values["F_pd"])
            if not core.force_mode:  # no reference while the current is zero
                assert r.values["x_d"] == x and r.values["e"] == 0.0
        else:
            assert r.values["x_d"] == x_hold
            assert r.i_v == pytest.approx(_hold_current(x_hold, x), rel=1e-12, abs=1e-15)
    for command in (core.enable, core.start, core.hold, core.disable):
        ok, message = command()
        assert not ok and core.state == "FAULT", (command.__name__, message)
    assert "reset first" in core.disable()[1]


def _assert_reset_clears(rig: Rig) -> None:
    core = rig.core
    ok, message = core.reset()
    assert ok and core.state == "DISABLED" and core.fault_cause == "" and core.fault_action == ""
    assert "fault cleared" in message
    r = rig.step()
    assert r.i_v == 0.0 and r.values["state"] == STATE_CODES["DISABLED"]
    assert not core.reset()[0]  # nothing left to reset


# ------------------------------------------------------------------ states


def test_states_and_their_commands():
    rig = Rig()
    core = rig.core
    assert core.state == "DISABLED"
    assert not core.enable()[0]  # no measurement yet
    assert not core.start()[0] and not core.hold()[0] and not core.reset()[0]
    r = rig.step(0.001)
    assert r.i_v == 0.0 and r.values["i_unsat"] == 0.0 and math.isnan(r.values["F_pd"])
    assert r.values["x_d"] == 0.001 and r.values["e"] == 0.0
    assert r.values["dx_d"] == r.values["ddx_d"] == r.values["dddx_d"] == 0.0
    ok, message = core.enable(rig.k * DT)
    assert ok and core.state == "HOLD" and "0.001000" in message
    assert not core.enable()[0]  # only from DISABLED
    r = rig.step(0.001)
    assert r.values["x_d"] == 0.001 and r.i_v == pytest.approx(_hold_current(0.001, 0.001))
    r = rig.step(0.0015)  # pushed up: the hold pulls it down
    assert r.values["x_d"] == 0.001 and r.i_v < _hold_current(0.001, 0.001)
    r = rig.step(0.0005)
    assert r.values["x_d"] == 0.001 and r.i_v > _hold_current(0.001, 0.001)
    assert not core.reset()[0] and core.state == "HOLD"  # nothing to reset
    assert core.start()[0] and core.state == "RUN"
    assert not core.start()[0]  # only from HOLD
    assert not core.reset()[0] and core.state == "RUN"
    assert core.hold()[0] and core.state == "HOLD"
    r = rig.step(0.002)
    assert r.values["x_d"] == 0.0005  # held where it was when hold came
    assert core.disable()[0] and core.state == "DISABLED"
    assert rig.step(0.002).i_v == 0.0
    assert not core.hold()[0]
    assert core.disable()[0] and core.state == "DISABLED"  # disable is always allowed


def test_enable_needs_fresh_data():
    rig = Rig(stale_periods=4)
    rig.step()
    limit = 4 * DT
    assert rig.core.enable((rig.k - 1) * DT + limit)[0]
    rig.core.disable()
    ok, message = rig.core.enable((rig.k - 1) * DT + limit + DT)
    assert not ok and "fresh" in message and rig.core.state == "DISABLED"


def test_run_tracks_the_reference_from_the_present_position():
    rig = Rig()
    rig.step(0.002)
    rig.core.enable(rig.k * DT)
    rig.step(0.002)
    t_start = (rig.k - 1) * DT
    ok, message = rig.core.start()
    assert ok and "0.002000" in message
    s = rig.core.settings.reference.build(0.002)
    for _ in range(20):
        t = rig.k * DT
        r = rig.step(0.002)
        ref = s(t - t_start)
        assert r.values["x_d"] == pytest.approx(ref.x, abs=0, rel=1e-15)
        assert r.values["e"] == pytest.approx(0.002 - ref.x, rel=1e-12, abs=1e-18)
        assert r.values["F_p"] == pytest.approx(RIG.A_b * P_B - RIG.A_t * P_T, rel=1e-15)
        assert r.values["state"] == STATE_CODES["RUN"]


def test_velocity_measured_or_estimated():
    rig = Rig()
    r = rig.step(0.0, v=0.25)
    assert r.values["v_p"] == 0.25
    r = rig.core.step(rig.k * DT, 0.001, None, P_B, P_T)
    assert r.values["v_p"] > 0.0  # estimated from the position's rise


# ------------------------------------------------------------------ interlocks


@pytest.mark.parametrize("side", ["above", "below"])
@pytest.mark.parametrize("action", ["hold", "disable"])
def test_position_limit_trips_latches_and_keeps_its_action(side, action):
    rig = Rig(position_min=-0.01, position_max=0.01, position_action=action)
    rig.run()
    edge = 0.01 if side == "above" else -0.01
    rig.core.hold()
    rig.step(edge)  # on the limit: inside
    assert rig.core.state == "HOLD"
    beyond = math.nextafter(edge, math.copysign(math.inf, edge))
    r = rig.step(beyond)
    assert rig.core.state == "FAULT" and "soft limits" in rig.core.fault_cause
    assert r.values["state"] == STATE_CODES["FAULT"]
    if action == "disable":
        assert r.i_v == 0.0
    else:
        assert r.values["x_d"] == beyond
    _assert_latched(rig, rig.core.fault_cause, action, beyond)
    _assert_reset_clears(rig)


@pytest.mark.parametrize(("name", "low"), [("p_b", True), ("p_b", False), ("p_t", True),
                                           ("p_t", False)])
def test_pressure_limit_trips_on_either_chamber_and_either_side(name, low):
    rig = Rig(pressure_min=1.0e6, pressure_max=20.0e6)
    rig.enable()
    edge = 1.0e6 if low else 20.0e6
    rig.step(**{name: edge})
    assert rig.core.state == "HOLD"  # on the limit: inside
    beyond = math.nextafter(edge, -math.inf if low else math.inf)
    r = rig.step(**{name: beyond})
    assert rig.core.state == "FAULT" and r.i_v == 0.0  # default action: disable
    assert f"pressure {name}" in rig.core.fault_cause
    _assert_latched(rig, rig.core.fault_cause, "disable")
    _assert_reset_clears(rig)


def test_tracking_error_trips_in_run_only_and_holds_where_it_tripped():
    limit, x0 = 2.0**-9, 2.0**-8  # exact in binary: |x - x_d| == limit exactly
    rig = Rig(tracking_error_max=limit, start_time=10.0,  # x_d rests at x0 until 10 s
              tracking_action="hold")
    rig.enable()
    rig.step(x0)  # HOLD: the tracking interlock is not armed
    assert rig.core.state == "HOLD"
    rig.core.hold()  # re-hold at x0, then run from there
    rig.step(x0)
    rig.core.start()
    assert rig.step(x0).values["x_d"] == x0
    r = rig.step(x0 + limit)  # on the limit: no trip
    assert rig.core.state == "RUN" and r.values["e"] == limit
    rig.step(x0 - limit)
    assert rig.core.state == "RUN"
    bad = math.nextafter(x0 + limit, 1.0)
    r = rig.step(bad)
    assert rig.core.state == "FAULT" and "tracking error" in rig.core.fault_cause
    assert r.values["x_d"] == bad  # the hold action starts on this very sample
    _assert_latched(rig, rig.core.fault_cause, "hold", bad)
    _assert_reset_clears(rig)


def test_tracking_error_below_the_reference_trips_too():
    limit, x0 = 2.0**-9, 2.0**-8
    rig = Rig(tracking_error_max=limit, tracking_action="disable", start_time=10.0)
    rig.step(x0)
    rig.core.enable(rig.k * DT)
    rig.step(x0)
    rig.core.start()
    r = rig.step(x0 - 1.0001 * limit)
    assert rig.core.state == "FAULT" and r.i_v == 0.0


def test_saturation_time_trips_after_its_limit_not_before():
    limit = 8 * DT
    rig = Rig(saturation_time_max=limit)
    rig.enable()
    x_hold = rig.core._hold_position
    fast = 2.0  # m/s through the hold position: the law asks for more than i_rated
    first = rig.step(x_hold, v=fast)
    assert first.values["i_unsat"] >= RIG.i_rated and first.i_v == RIG.i_rated
    for _ in range(8):
        rig.step(x_hold, v=fast)
    assert rig.core.state == "HOLD"  # saturated for exactly the limit: still fine
    r = rig.step(x_hold, v=fast)
    assert rig.core.state == "FAULT" and "saturated" in rig.core.fault_cause
    assert r.values["x_d"] == x_hold  # hold (the default) where it tripped
    _assert_latched(rig, rig.core.fault_cause, "hold", x_hold)
    _assert_reset_clears(rig)


def test_saturation_timer_restarts_when_the_current_comes_back():
    rig = Rig(saturation_time_max=8 * DT)
    rig.enable()
    x_hold = rig.core._hold_position
    for _ in range(6):
        assert rig.step(x_hold, v=-2.0).values["i_unsat"] <= -RIG.i_rated
    assert abs(rig.step(x_hold).values["i_unsat"]) < RIG.i_rated  # the timer stops
    for _ in range(9):
        rig.step(x_hold, v=-2.0)
    assert rig.core.state == "HOLD"  # 8 periods again: not beyond
    rig.step(x_hold, v=-2.0)
    assert rig.core.state == "FAULT"


def test_saturation_timer_is_cleared_by_reset():
    rig = Rig(saturation_time_max=8 * DT, saturation_action="disable")
    rig.enable()
    for _ in range(10):
        rig.step(rig.core._hold_position, v=2.0)
    assert rig.core.state == "FAULT"
    rig.core.reset()
    rig.step()
    rig.core.enable(rig.k * DT)
    for _ in range(9):
        rig.step(rig.core._hold_position, v=2.0)
    assert rig.core.state == "HOLD"  # a fresh timer: 8 periods are not beyond


@pytest.mark.parametrize("action", ["hold", "disable"])
def test_stale_data_trips_beyond_its_limit(action):
    rig = Rig(stale_periods=5, stale_action=action)
    rig.run()
    last = (rig.k - 1) * DT
    rig.core.check_stale(last + 3 * DT)
    rig.core.check_stale(last + 5 * DT)
    assert rig.core.state == "RUN"
    rig.core.check_stale(last + 6 * DT)
    assert rig.core.state == "FAULT" and "stale sensor data" in rig.core.fault_cause
    x_last = rig.core._last_x
    _assert_latched(rig, rig.core.fault_cause, action, x_last)
    _assert_reset_clears(rig)


def test_stale_check_is_off_while_disabled():
    rig = Rig(stale_periods=5)
    rig.step()
    rig.core.check_stale(100.0)
    assert rig.core.state == "DISABLED"
    fresh = Rig()
    fresh.core.check_stale(100.0)  # never measured: nothing to be stale
    assert fresh.core.state == "DISABLED"


def test_bad_input_trips_with_zero_current():
    rig = Rig()
    rig.run()
    assert rig.core.bad_input("piston: cable break") == 0.0
    assert rig.core.state == "FAULT"
    assert rig.core.fault_cause == "bad input: piston: cable break"
    _assert_latched(rig, rig.core.fault_cause, "disable")
    idle = Rig()
    assert idle.core.bad_input("x") == 0.0 and idle.core.state == "DISABLED"


def test_the_first_cause_is_kept():
    rig = Rig(position_max=0.01, position_action="hold")
    rig.run()
    rig.step(0.011)
    first = rig.core.fault_cause
    assert "soft limits" in first
    rig.step(0.0, p_b=30e6)  # a second interlock would trip now
    rig.core.bad_input("later")
    rig.core.trip("later still", "disable")
    assert rig.core.fault_cause == first and rig.core.fault_action == "hold"
    _assert_latched(rig, first, "hold", 0.011)


def _p_b_for(F_p: float) -> float:
    """The bottom pressure that makes F_p with p_t at equilibrium."""
    return (F_p + RIG.A_t * P_T) / RIG.A_b


def test_force_mode_fault_always_zeroes():
    rig = Rig("force", start_time=10.0, force_error_max=100.0, tracking_action="hold")
    rig.run()
    r = rig.step()
    F_pd = r.values["F_pd"]
    assert math.isnan(r.values["x_d"]) and r.values["e_F"] == pytest.approx(
        r.values["F_p"] - F_pd, abs=1e-9)
    r = rig.step(p_b=_p_b_for(F_pd - 101.0))
    assert rig.core.state == "FAULT" and "force error" in rig.core.fault_cause
    assert rig.core.fault_action == "disable" and r.i_v == 0.0
    _assert_latched(rig, rig.core.fault_cause, "disable")


def test_the_force_error_is_judged_in_run_only():
    rig = Rig("force", start_time=10.0, force_error_max=100.0)
    rig.enable()
    F_pd = rig.step().values["F_pd"]
    rig.step(p_b=_p_b_for(F_pd + 500.0))
    assert rig.core.state == "HOLD"


def test_a_force_error_exactly_at_its_limit_does_not_trip():
    F0 = RIG.A_b * P_B - RIG.A_t * P_T  # the force reference rests here until 10 s
    p_b = _p_b_for(F0 + 100.0)
    limit = abs(RIG.A_b * p_b - RIG.A_t * P_T - F0)  # the error as the supervisor computes it
    rig = Rig("force", start_time=10.0, force_error_max=limit)
    rig.run()
    assert rig.step().values["F_pd"] == F0
    rig.step(p_b=p_b)
    assert rig.core.state == "RUN"
    rig.step(p_b=math.nextafter(p_b, math.inf) * (1 + 1e-9))
    assert rig.core.state == "FAULT"


def test_force_error_on_the_limit_does_not_trip():
    rig = Rig("force", start_time=10.0, force_error_max=100.0)
    rig.run()
    F_pd = rig.step().values["F_pd"]
    r = rig.step(p_b=_p_b_for(F_pd - 99.0))
    assert r.values["e_F"] == pytest.approx(-99.0, abs=1e-6)
    rig.step(p_b=_p_b_for(F_pd + 99.0))
    assert rig.core.state == "RUN"
    rig.step(p_b=_p_b_for(F_pd + 101.0))  # above it, too
    assert rig.core.state == "FAULT"


def test_current_never_leaves_the_rated_range_in_either_direction():
    rig = Rig(saturation_time_max=1.0)
    rig.enable()
    x_hold = rig.core._hold_position
    signs = set()
    for v in (2.0, -2.0):
        r = rig.step(x_hold, v=v)
        assert abs(r.values["i_unsat"]) > RIG.i_rated and r.values["i_v"] == r.i_v
        assert r.i_v == math.copysign(RIG.i_rated, r.values["i_unsat"])
        signs.add(math.copysign(1.0, r.i_v))
    assert signs == {1.0, -1.0}


# ------------------------------------------------------------------ settings


@pytest.mark.parametrize(("field", "value", "message"), [
    ("position_action", "stop", "position_action"),
    ("pressure_action", "", "pressure_action"),
    ("tracking_action", "zero", "tracking_action"),
    ("stale_action", "HOLD", "stale_action"),
    ("input_action", None, "input_action"),
    ("saturation_action", "off", "saturation_action"),
    ("position_min", 0.07, "position_min"),
    ("position_min", 0.1, "position_min"),
    ("pressure_min", 23.0e6, "pressure_min"),
    ("pressure_min", 30.0e6, "pressure_min"),
    ("tracking_error_max", 0.0, "tracking_error_max"),
    ("tracking_error_max", -0.001, "tracking_error_max"),
    ("saturation_time_max", -1.0, "saturation_time_max"),
    ("stale_periods", 0, "stale_periods"),
    ("stale_periods", 2.0, "stale_periods"),
    ("delay_periods", 0, "delay_periods"),
    ("delay_periods", -1, "delay_periods"),
    ("delay_periods", 2.0, "delay_periods"),
    ("saturation_time_max", 0.0, "saturation_time_max"),
])
def test_interlock_limits_refuse_bad_values(field, value, message):
    with pytest.raises(SettingsError, match=message):
        InterlockLimits(**{field: value})


def test_interlock_limits_accept_their_edges():
    InterlockLimits(stale_periods=1, tracking_error_max=1e-9, saturation_time_max=1e-9,
                    position_min=-1e-9, position_max=0.0, delay_periods=1)
    InterlockLimits(delay_periods=2)


def test_the_delay_watch_judges_the_last_50_reports_by_default():
    # docs/nodes.md: "the delay ... (last 4; limit 50)"
    assert InterlockLimits().delay_periods == 50


def test_live_gain_change_keeps_the_state_and_a_structure_change_builds_a_new_law():
    rig = Rig()
    rig.run()
    law = rig.core.law
    faster = replace(rig.core.settings, gains=CascadeGains(300.0, 9.0e5, 6000.0))
    rig.core.apply(faster)
    assert rig.core.law is law and rig.core.state == "RUN"
    from ehydraulic_control.core.tuning import io_gains

    assert law.gains == io_gains(faster.gains, RIG.m_p)
    assert rig.core.settings is faster
    rig.core.apply(replace(faster, structure=_fresh("cascade")))
    assert rig.core.law is not law and type(rig.core.law).__name__ == "CascadeController"
    cascade = rig.core.law
    rig.core.apply(replace(rig.core.settings, gains=GAINS))
    assert rig.core.law is cascade and cascade.gains == GAINS
    estimator = rig.core.velocity
    rig.core.apply(replace(rig.core.settings, velocity_estimator="observer"))
    assert rig.core.velocity is not estimator and rig.core.law is cascade


def test_a_trip_while_disabled_latches_too():
    rig = Rig()
    rig.step()
    rig.core.trip("node: cannot publish", "hold")
    assert rig.core.state == "FAULT" and rig.core.fault_cause == "node: cannot publish"
    assert not rig.core.enable(rig.k * DT)[0]


def test_a_current_exactly_at_the_rating_counts_as_saturated():
    """|i_unsat| ≥ i_rated is saturated: a law answering exactly i_rated trips in time."""
    from ehydraulic_control.core.laws import ControlOutput

    class AtTheRating:
        def update(self, ref, m):
            return ControlOutput(RIG.i_rated, -RIG.i_rated, 0.0, math.nan, math.nan, 1.0)

        def reset(self) -> None:
            pass

    rig = Rig(saturation_time_max=8 * DT)
    rig.enable()
    rig.core.law = AtTheRating()
    for _ in range(9):
        rig.step(rig.core._hold_position)
    assert rig.core.state == "HOLD"
    rig.step(rig.core._hold_position)
    assert rig.core.state == "FAULT" and "saturated" in rig.core.fault_cause


def test_setpoints_run_through_the_prefilter_from_the_present_position():
    from ehydraulic_control.core.reference import SetpointPrefilter

    rig = Rig()
    rig.core.set_setpoint(0.005)  # not in RUN: ignored
    rig.enable()
    held = rig.core._hold_position
    rig.core.set_setpoint(0.005)  # HOLD holds
    assert rig.step(held).values["x_d"] == held
    rig.core.disable()
    rig.run()
    rig.step(0.001)
    rig.core.set_setpoint(0.004)
    expected = SetpointPrefilter(rig.core.settings.setpoint_bandwidth_hz, DT, 0.001)
    for _ in range(50):
        want = expected.step(0.004)
        r = rig.step(0.001)
        assert r.values["x_d"] == pytest.approx(want.x, rel=1e-12, abs=1e-15)
        assert r.values["dx_d"] == pytest.approx(want.dx, rel=1e-12, abs=1e-15)
    assert 0.001 < r.values["x_d"] < 0.004
    rig.core.set_setpoint(0.002)  # the same prefilter takes the new target
    want = expected.step(0.002)
    assert rig.step(0.001).values["x_d"] == pytest.approx(want.x, rel=1e-12)
    force = Rig("force")
    force.run()
    ref = force.core._ref
    force.core.set_setpoint(0.004)  # the force structure has no position setpoint
    assert force.core._ref is ref


def test_every_velocity_estimator_change_takes_effect():
    rig = Rig()
    rig.run()
    w = 2 * math.pi
    for change, attribute, want in (
            ({"velocity_estimator": "observer"}, "mode", "observer"),
            ({"velocity_estimator": "difference"}, "mode", "difference"),
            ({"velocity_cutoff_hz": 100.0}, "tau", 1 / (w * 100.0)),
            ({"velocity_cutoff_hz": 300.0}, "tau", 1 / (w * 300.0)),
            ({"velocity_observer_hz": 50.0}, "omega", w * 50.0),
            ({"velocity_observer_hz": 400.0}, "omega", w * 400.0)):
        before = rig.core.velocity
        rig.core.apply(replace(rig.core.settings, **change))
        assert rig.core.velocity is not before, change
        assert getattr(rig.core.velocity, attribute) == pytest.approx(want), change
    same = rig.core.velocity
    rig.core.apply(replace(rig.core.settings, gains=GAINS))
    assert rig.core.velocity is same


def test_a_disable_trip_on_a_moving_reference_reports_the_reference_of_its_sample():
    rig = Rig(tracking_error_max=0.002, tracking_action="disable")  # the step starts at once
    rig.run()
    for _ in range(20):
        rig.step(rig.core._ref(rig.k * DT - rig.core._ref_t0).x)
    x_d = rig.core._ref(rig.k * DT - rig.core._ref_t0).x
    assert x_d != rig.core._ref(0.0).x  # it has moved
    r = rig.step(x_d + 0.0021)
    assert rig.core.state == "FAULT" and r.i_v == 0.0
    assert r.values["x_d"] == pytest.approx(x_d, rel=1e-15)


def test_live_gains_of_the_force_and_pid_structures():
    from ehydraulic_control.core.laws import PIDGains

    force = Rig("force", start_time=10.0)
    force.run()
    law = force.core.law
    force.core.apply(replace(force.core.settings, gains=CascadeGains(300.0, 6.95e5, 5560.0)))
    assert force.core.law is law and law.k_o == 300.0
    pid = Rig("pid")
    pid.run()
    law = pid.core.law
    gains = PIDGains(p=2.0, i=10.0, ff=0.01)
    pid.core.apply(replace(pid.core.settings, pid=gains,
                           gains=CascadeGains(300.0, 6.95e5, 5560.0)))
    assert pid.core.law is law and law.gains == gains


def test_the_cascade_is_a_position_structure():
    rig = Rig("cascade")
    rig.run()
    r = rig.step(0.0)
    assert not rig.core.force_mode and math.isfinite(r.values["x_d"])


def test_equal_velocity_settings_keep_the_estimator():
    rig = Rig()
    rig.run()
    same = rig.core.velocity
    s = rig.core.settings
    rig.core.apply(replace(s, velocity_cutoff_hz=float(str(s.velocity_cutoff_hz)),
                           velocity_observer_hz=float(str(s.velocity_observer_hz)),
                           velocity_estimator=_fresh(s.velocity_estimator)))
    assert rig.core.velocity is same  # equal values, new objects: nothing changed


def test_interlock_limits_are_frozen_and_their_defaults_are_the_documented_ones():
    """docs/nodes.md lists these defaults (config/controller.yaml: test_config.py)."""
    import dataclasses

    limits = InterlockLimits()
    with pytest.raises(dataclasses.FrozenInstanceError):
        limits.tracking_error_max = 1.0  # type: ignore[misc]
    assert (limits.position_min, limits.position_max) == (-0.07, 0.07)
    assert (limits.pressure_min, limits.pressure_max) == (0.0, 23.0e6)
    assert limits.tracking_error_max == 0.005 and limits.force_error_max == 2.0e4
    assert limits.stale_periods == 20 and limits.saturation_time_max == 0.5
    assert (limits.position_action, limits.pressure_action, limits.tracking_action,
            limits.stale_action, limits.input_action, limits.saturation_action) == (
        "hold", "disable", "hold", "disable", "disable", "hold")


def test_live_gains_of_the_sample_rate_law_keep_its_state():
    core = ControllerCore(RIG, replace(_settings("cascade"), delay_samples=1))
    law = core.law
    gains = CascadeGains(300.0, 9.0e5, 6000.0)
    core.apply(replace(core.settings, gains=gains))
    assert core.law is law and law.gains == gains
    core.apply(replace(core.settings, delay_samples=2))
    assert core.law is not law


def test_every_interlock_names_its_cause_code():
    """/controller/status carries the cause as a code: FAULT_CAUSES' index."""
    assert FAULT_CAUSES[0] == "none" and len(set(FAULT_CAUSES)) == len(FAULT_CAUSES)
    cases = {
        "position": lambda r: r.step(0.2),
        "pressure": lambda r: r.step(p_b=30e6),
        "stale_data": lambda r: r.core.check_stale(r.k * DT + 1.0),
        "bad_input": lambda r: r.core.bad_input("x"),
        "external": lambda r: r.core.trip("operator", "disable"),
        "overrun": lambda r: r.core.trip("late", "disable", "overrun"),
        "tracking_error": lambda r: r.step(r.core._ref(r.k * DT - r.core._ref_t0).x + 0.006),
    }
    for kind, make_trip in cases.items():
        rig = Rig()
        rig.run()
        assert rig.step().values["cause"] == 0.0 and rig.core.fault_code == 0
        make_trip(rig)
        assert rig.core.state == "FAULT" and rig.core.fault_code == CAUSE_CODES[kind], kind
        assert rig.step().values["cause"] == CAUSE_CODES[kind]
        assert rig.core.status_values()["cause"] == CAUSE_CODES[kind]
        rig.core.reset()
        assert rig.core.fault_code == 0 and rig.step().values["cause"] == 0.0
    sat = Rig(saturation_time_max=2 * DT)
    sat.enable()
    for _ in range(4):
        sat.step(sat.core._hold_position, v=2.0)
    assert sat.core.fault_code == CAUSE_CODES["saturation"]
    force = Rig("force", start_time=10.0, force_error_max=10.0)
    force.run()
    F_pd = force.step().values["F_pd"]
    force.step(p_b=_p_b_for(F_pd + 50.0))
    assert force.core.fault_code == CAUSE_CODES["force_error"]


def test_status_between_cycles():
    rig = Rig()
    v = rig.core.status_values()
    assert v["state"] == STATE_CODES["DISABLED"] and math.isnan(v["x_p"]) and v["i_v"] == 0.0
    rig.step(0.002)
    assert rig.core.status_values()["x_p"] == 0.002
    rig.core.enable(rig.k * DT)
    v = rig.core.status_values()
    assert v["state"] == STATE_CODES["HOLD"] and math.isnan(v["i_v"])  # held by the next cycle
    rig.core.start()
    assert math.isnan(rig.core.status_values()["i_v"])
    rig.core.trip("operator", "hold")
    v = rig.core.status_values()
    assert v["state"] == STATE_CODES["FAULT"] and v["i_v"] == 0.0
    assert v["cause"] == CAUSE_CODES["external"]
