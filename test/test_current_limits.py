"""The current limits at every place a current is bounded: the law, the CAN codec, plant_sim.

Both signs, on and just past the limit, NaN and ±inf: a sign-flipped clamp
or a NaN passed through fails here.
"""

from __future__ import annotations

import math

import pytest

from ehydraulic_control.canopen.devices import (
    CW_ACTIVE,
    CW_DISABLED,
    CW_FAULT_RESET,
    CW_HOLD,
    FULL_SCALE,
    Channel,
    ValveStateMachine,
    current_to_setpoint,
    setpoint_to_current,
    state_of_status,
)
from ehydraulic_control.core.limits import saturate
from ehydraulic_control.core.rig import default_rig
from ehydraulic_sim.simulator import PlantSimulator

RIG = default_rig()
I_MAX = 0.01
BEYOND = math.nextafter(I_MAX, 1.0)


# ------------------------------------------------------------------ the law's clamp


@pytest.mark.parametrize(("i_v", "expected"), [
    (0.0, 0.0), (0.004, 0.004), (-0.004, -0.004),
    (I_MAX, I_MAX), (-I_MAX, -I_MAX),
    (BEYOND, I_MAX), (-BEYOND, -I_MAX),
    (5.0, I_MAX), (-5.0, -I_MAX),
    (math.inf, I_MAX), (-math.inf, -I_MAX),
])
def test_saturate_clamps_both_signs(i_v, expected):
    assert saturate(i_v, I_MAX) == expected
    assert getattr(saturate, "py_func", saturate)(i_v, I_MAX) == expected  # outside numba


def test_saturate_turns_nan_into_zero():
    assert saturate(math.nan, I_MAX) == 0.0
    assert saturate(-math.nan, I_MAX) == 0.0
    assert getattr(saturate, "py_func", saturate)(math.nan, I_MAX) == 0.0


def test_the_laws_clamp_negative_and_positive_demands():
    """A law asked for far more than i_rated either way answers ±i_rated, keeping i_unsat."""
    from ehydraulic_control.core.law_registry import default_pid_gains, make_position_law
    from ehydraulic_control.core.laws import Measurement, ReferenceSample
    from ehydraulic_control.core.model import static_equilibrium
    from ehydraulic_control.core.tuning import cascade_gains

    p_b, p_t, _ = static_equilibrium(RIG)
    m = Measurement(0.0, 0.0, p_b, p_t, RIG.p_S, RIG.p_R)
    for structure in ("io_linearizing", "cascade", "pid"):
        law = make_position_law(structure, RIG, 1e-3, cascade=cascade_gains(250.0, RIG.m_p),
                                pid=default_pid_gains(RIG))
        signs = set()
        for sign in (1.0, -1.0):
            law.reset()
            if structure == "pid":  # 50 mm of error
                out = law.update(ReferenceSample(sign * 0.05, 0.0, 0.0, 0.0), m)
            else:  # 2 m/s through the reference: far beyond the valve
                out = law.update(ReferenceSample(0.0, 0.0, 0.0, 0.0), m._replace(v_p=2 * sign))
            assert abs(out.i_unsat) > RIG.i_rated, (structure, sign, out)
            assert out.i_v == math.copysign(RIG.i_rated, out.i_unsat), (structure, sign, out)
            signs.add(math.copysign(1.0, out.i_v))
        assert signs == {1.0, -1.0}, structure


# ------------------------------------------------------------------ the CAN codec


@pytest.mark.parametrize(("i_v", "expected"), [
    (0.0, (0, False)),
    (0.005, (FULL_SCALE // 2, False)), (-0.005, (-FULL_SCALE // 2, False)),
    (I_MAX, (FULL_SCALE, False)), (-I_MAX, (-FULL_SCALE, False)),
    (I_MAX * (1 + 1e-5), (FULL_SCALE, False)),  # rounds onto full scale
    (I_MAX * 1.001, (FULL_SCALE, True)), (-I_MAX * 1.001, (-FULL_SCALE, True)),
    (0.5, (FULL_SCALE, True)), (-0.5, (-FULL_SCALE, True)),
    (1e-7, (0, False)), (-1e-7, (0, False)),
    (0.6e-6, (1, False)), (-0.6e-6, (-1, False)),
    (I_MAX * 16385 / 16384, (FULL_SCALE, True)), (-I_MAX * 16385 / 16384, (-FULL_SCALE, True)),
])
def test_current_to_setpoint_scales_and_clamps_both_signs(i_v, expected):
    assert current_to_setpoint(i_v, I_MAX) == expected


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_current_to_setpoint_sends_zero_for_nonfinite(bad):
    assert current_to_setpoint(bad, I_MAX) == (0, True)


def test_setpoint_to_current_inverts_the_codec():
    assert FULL_SCALE == 16384
    for counts in (-FULL_SCALE, -1, 0, 1, 4096, FULL_SCALE):
        i_v = setpoint_to_current(counts, I_MAX)
        assert i_v == counts * I_MAX / 16384
        assert current_to_setpoint(i_v, I_MAX) == (counts, False)


def _channel(**kw) -> Channel:
    spec = {"name": "p_b", "index": 0x6401, "subindex": 2, "scale": 1000.0, "offset": 5.0,
            "low": -1.0e6, "high": 2.0e7} | kw
    return Channel(**spec)


def test_channel_scaling_and_its_range():
    c = _channel()
    assert c.to_si(0) == (5.0, "")
    assert c.to_si(1000) == (1_000_005.0, "")
    assert c.to_si(-1000) == (-999_995.0, "")
    assert c.to_si(19_999) == (19_999_005.0, "")
    value, problem = c.to_si(20_000)  # 20.000005 MPa: beyond high
    assert math.isnan(value) and problem == "p_b: 2e+07 outside [-1e+06, 2e+07]"
    value, problem = c.to_si(-1001)
    assert math.isnan(value) and "outside" in problem
    edge = _channel(offset=0.0)
    assert edge.to_si(20_000) == (2.0e7, "") and edge.to_si(-1000) == (-1.0e6, "")


@pytest.mark.parametrize("raw", [0x7FFF, -0x8000])
def test_channel_cable_break_codes(raw):
    value, problem = _channel(low=-1e12, high=1e12).to_si(raw)
    assert math.isnan(value) and problem == f"p_b: cable break (raw {raw:#06x})"
    wide = _channel(low=-1e12, high=1e12, bits=32)  # a 32-bit channel has no such codes
    assert wide.to_si(raw) == (5.0 + 1000.0 * raw, "")
    assert _channel(low=-1e12, high=1e12).to_si(0x7FFE)[1] == ""
    assert _channel(low=-1e12, high=1e12).to_si(-0x7FFF)[1] == ""


def test_channel_to_raw_rounds_and_stays_off_the_break_codes():
    c = _channel()
    assert c.to_raw(1_000_005.0) == 1000
    assert c.to_raw(1_000_505.0) == 1000  # round half to even
    assert c.to_raw(1_000_506.0) == 1001
    assert c.to_raw(-999_995.0) == -1000
    assert c.to_raw(1e12) == 0x7FFE and c.to_raw(-1e12) == -0x7FFE
    assert c.to_raw(5.0 + 1000.0 * 0x7FFE) == 0x7FFE
    assert _channel(bits=32).to_raw(1e15) == (1 << 31) - 2
    assert _channel(bits=32).to_raw(-1e15) == -(1 << 31) + 2


# ------------------------------------------------------------------ valve states


def test_valve_state_machine_words_and_fail_safe():
    sm = ValveStateMachine()
    assert sm.state == "DISABLED" and sm.status_word == CW_DISABLED and sm.fault_code == 0
    fresh = ValveStateMachine()
    fresh.fault(7)
    fresh.control(CW_FAULT_RESET)  # the first R a fresh device sees is a rising edge
    assert fresh.state == "DISABLED"
    fresh.fault(7)
    fresh.control(0)
    fresh.control(0x10)  # bit 4 is no fault reset
    assert fresh.state == "FAULT"
    assert sm.spool_command(FULL_SCALE, I_MAX) == 0.0
    sm.control(CW_HOLD)
    assert sm.state == "HOLD" and sm.status_word == CW_HOLD
    assert sm.spool_command(FULL_SCALE, I_MAX) == 0.0
    sm.control(CW_ACTIVE)
    assert sm.state == "ACTIVE" and sm.status_word == CW_ACTIVE
    assert sm.spool_command(-FULL_SCALE // 2, I_MAX) == -I_MAX / 2
    sm.control(CW_DISABLED)
    assert sm.state == "DISABLED"
    sm.control(0)
    assert sm.state == "DISABLED"
    sm.control(CW_ACTIVE)
    sm.fault(0x5030)
    assert sm.state == "FAULT" and sm.fault_code == 0x5030
    assert sm.spool_command(FULL_SCALE, I_MAX) == 0.0
    sm.control(CW_ACTIVE)  # only a fault reset leaves FAULT
    assert sm.state == "FAULT"
    sm.control(CW_FAULT_RESET)
    assert sm.state == "DISABLED" and sm.fault_code == 0
    sm.fault(1)
    sm.control(CW_FAULT_RESET | CW_ACTIVE)  # R still high from before: no rising edge
    assert sm.state == "FAULT"
    sm.control(0)
    sm.control(CW_FAULT_RESET | CW_ACTIVE)  # the edge: to DISABLED, not ACTIVE
    assert sm.state == "DISABLED"
    sm.control(CW_FAULT_RESET | CW_ACTIVE)
    assert sm.state == "ACTIVE"


def test_status_words_decode():
    assert state_of_status(CW_DISABLED) == "DISABLED"
    assert state_of_status(CW_HOLD) == "HOLD"
    assert state_of_status(CW_ACTIVE) == "ACTIVE"
    assert state_of_status(0) == "DISABLED"
    assert state_of_status(0x8) == "FAULT"
    assert state_of_status(0x8 | CW_ACTIVE) == "FAULT"
    assert state_of_status(0x4) == "DISABLED"  # M without D and H
    assert state_of_status(0x2 | 0x4) == "DISABLED"
    assert state_of_status(0x10) == "DISABLED"  # bit 4 is no fault bit


# ------------------------------------------------------------------ plant_sim screening


@pytest.mark.parametrize("policy", ["hold_last", "zero"])
def test_plant_sim_screens_commands_by_its_policy(policy):
    policy = "".join(policy)  # a new string, as from a ROS parameter: not interned
    sim = PlantSimulator(RIG, 1e-3, command_limit=0.02, command_policy=policy)
    last = 0.003
    sim.step(last)
    for good in (0.0, 0.02, -0.02, 0.01, -0.019, 0):
        check = sim.screen(good)
        assert check.applied == good and check.problem == ""
        assert isinstance(check.applied, float)
    fallback = last if policy == "hold_last" else 0.0
    for bad, words in ((math.nextafter(0.02, 1.0), "beyond the hard bound ±0.02 A"),
                       (-math.nextafter(0.02, 1.0), "beyond the hard bound"),
                       (5.0, "command 5 A beyond"), (-5.0, "command -5 A beyond"),
                       (math.nan, "non-finite command nan A"),
                       (math.inf, "non-finite command inf A"),
                       (-math.inf, "non-finite command -inf A"),
                       ("0.001", "non-finite command '0.001' A"), (None, "non-finite")):
        check = sim.screen(bad)
        assert check.applied == fallback and words in check.problem, (bad, check.problem)


def test_plant_sim_default_bound_is_twice_the_rated_current():
    sim = PlantSimulator(RIG, 1e-3)
    assert sim.screen(2 * RIG.i_rated).problem == ""
    assert sim.screen(-2 * RIG.i_rated).problem == ""
    assert sim.screen(math.nextafter(2 * RIG.i_rated, 1.0)).problem
    assert sim.screen(-math.nextafter(2 * RIG.i_rated, 1.0)).problem
