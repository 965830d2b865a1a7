"""The current limits at every place a current is bounded: the law, the CAN codec, plant_sim.

Both signs, on and just past the limit, NaN and ±inf: a sign-flipped clamp
or a NaN passed through fails here.
"""

from __future__ import annotations

import math

import pytest

from ehydraulic_control.canopen.devices import Channel
from ehydraulic_control.canopen.profiles.cia408 import DEFAULT_FULL_SCALE as FULL_SCALE
from ehydraulic_control.canopen.profiles.cia408 import current_to_setpoint, setpoint_to_current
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


def test_full_scale_codes_are_readings():
    """CiA 401: 0x7FFF and -0x8000 are readings (over- and under-range), not a break."""
    wide = _channel(low=-1e12, high=1e12)
    assert wide.to_si(0x7FFF) == (5.0 + 1000.0 * 0x7FFF, "")
    assert wide.to_si(-0x8000) == (5.0 - 1000.0 * 0x8000, "")


def test_live_range_flags_a_broken_line_at_both_ends():
    c = _channel(low=-1e12, high=1e12, live=(-819, 32767))
    assert c.to_si(-819) == (5.0 - 819_000.0, "") and c.to_si(32767)[1] == ""
    for raw in (-820, -8192, -0x8000):
        value, problem = c.to_si(raw)
        assert math.isnan(value)
        assert problem == f"p_b: cable break (raw {raw} outside the live range -819..32767)"
    high = _channel(low=-1e12, high=1e12, live=(0, 30000))
    assert high.to_si(30001)[1].startswith("p_b: cable break (raw 30001")
    assert high.to_si(30000)[1] == "" and high.to_si(0)[1] == ""


def test_a_break_is_told_before_the_range():
    """A broken line reads far out of range too: it is named as a break."""
    c = _channel(live=(0, 20000))
    assert c.to_si(-1)[1].startswith("p_b: cable break")


def test_current_to_setpoint_follows_the_reference_value():
    """0x6311.1 other than 16384: 100 % is that many counts, both ways."""
    assert current_to_setpoint(I_MAX / 2, I_MAX, 10000) == (5000, False)
    assert current_to_setpoint(-I_MAX, I_MAX, 10000) == (-10000, False)
    assert current_to_setpoint(2 * I_MAX, I_MAX, 10000) == (10000, True)
    assert current_to_setpoint(-2 * I_MAX, I_MAX, 10000) == (-10000, True)
    assert setpoint_to_current(2500, I_MAX, 10000) == I_MAX / 4


def test_channel_to_raw_rounds_and_stays_in_the_live_range():
    c = _channel()
    assert c.to_raw(1_000_005.0) == 1000
    assert c.to_raw(1_000_505.0) == 1000  # round half to even
    assert c.to_raw(1_000_506.0) == 1001
    assert c.to_raw(-999_995.0) == -1000
    assert c.to_raw(1e12) == 0x7FFF and c.to_raw(-1e12) == -0x7FFF
    assert _channel(bits=32).to_raw(1e15) == (1 << 31) - 1
    assert _channel(bits=32).to_raw(-1e15) == -(1 << 31) + 1
    live = _channel(live=(-819, 32767))
    assert live.to_raw(-1e12) == -819 and live.to_raw(1e12) == 32767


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
