"""The loop's transport delay: per-period delays offline, the delay monitor, the covered
range, and the shipped configurations run at delays 0, 1, 2 and with jitter."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from ehydraulic_control.controller.checks import (
    HOLD_DAMPING,
    covered_delays,
    followed_delays,
    following,
    gain_check,
    settings_poles,
)
from ehydraulic_control.controller.delay import (
    FOLLOW_MAX,
    FOLLOW_NEEDED,
    DelayFollower,
    DelayMonitor,
    delay_in_samples,
)
from ehydraulic_control.controller.parameters import settings_from_values
from ehydraulic_control.controller.settings import ControllerSettings, ReferenceSettings, make_law
from ehydraulic_control.core.laws import SettingsError
from ehydraulic_control.core.rig import default_rig
from ehydraulic_sim.runner import applied_commands, run_closed_loop
from ehydraulic_sim.sensors import SensorOptions

RIG = default_rig()
CONFIG = Path(__file__).resolve().parents[1] / "config" / "controller.yaml"
N = 1001  # one second at 1 kHz


def shipped(name: str) -> ControllerSettings:
    """The settings each shipped path gives its controller."""
    if name == "controller.yaml":  # the quick start, rig.launch.py, sim.launch.py realtime
        values = yaml.safe_load(CONFIG.read_text())["controller"]["ros__parameters"]
        return settings_from_values(values, RIG)
    if name == "make demo":  # lockstep: tools/ros_demo.py sets near-IO, delay_samples 0
        return settings_from_values({"structure": "io_linearizing", "delay_samples": 0},
                                    RIG)
    if name == "make demo-can":  # tools/can_demo.py: the PID, one sample
        return settings_from_values({"structure": "pid", "delay_samples": 1}, RIG)
    raise KeyError(name)


def jitter(kind: str, delay: int, n: int = N) -> np.ndarray:
    """Deterministic per-period delays around ``delay``."""
    d = np.full(n, delay)
    if kind == "1_in_100":
        d[50::100] = delay + 1
    elif kind == "burst_30ms":  # 30 periods in a row one sample late, while moving
        d[300:330] = delay + 1
    elif kind == "stall_30ms":  # nothing arrives for 30 ms, then the backlog at once
        d[300:330] = delay + 30 - np.arange(30)
    return d


def run(settings: ControllerSettings, reference: str, command_delay, sensor_delay: int = 0):
    s = replace(settings, reference=ReferenceSettings(type=reference))
    result = run_closed_loop(make_law(RIG, s), s.reference.build(0.0), RIG, duration=1.0,
                             control_rate=s.control_rate, command_delay=command_delay,
                             sensor_options=SensorOptions(delay_samples=sensor_delay))
    return float(np.max(np.abs(result.error))), float(np.max(result.p_t)), result.error


# ------------------------------------------------------------- per-period delays offline

def test_applied_commands_hold_the_newest_arrived_in_order():
    # command j arrives at j + d[j]; one held up holds up those behind it
    d = np.array([1, 1, 3, 1, 1, 1, 0])
    assert applied_commands(d).tolist() == [-1, 0, 1, 1, 1, 4, 6]
    assert applied_commands(np.zeros(4, int)).tolist() == [0, 1, 2, 3]


def test_a_constant_sequence_is_the_integer_delay_bit_for_bit():
    s = shipped("controller.yaml")
    law = replace(s, reference=ReferenceSettings(type="sine"))
    runs = [run_closed_loop(make_law(RIG, law), law.reference.build(0.0), RIG, duration=0.2,
                            control_rate=1e3, command_delay=d).i_v
            for d in (1, np.full(201, 1))]
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("bad, words", [
    (np.full(10, 1), "one integer per period"),
    (np.full(201, 1.0), "one integer per period"),
    (np.r_[np.full(200, 1), -1], "0..1000"),
])
def test_bad_delay_sequences_are_refused(bad, words):
    with pytest.raises(ValueError, match=words):
        run_closed_loop(make_law(RIG, ControllerSettings()), ReferenceSettings().build(0.0),
                        RIG, duration=0.2, control_rate=1e3, command_delay=bad)


# ------------------------------------------------------------- the monitor

def test_delay_in_samples_rounds_and_refuses_what_is_no_delay():
    assert delay_in_samples(0.00099, 1000.0) == 1
    assert delay_in_samples(0.0, 1000.0) == 0
    for bad in (float("nan"), -0.002, float("inf")):
        with pytest.raises(ValueError, match="not a delay"):
            delay_in_samples(bad, 1000.0)


def test_the_monitor_reports_percentiles_and_trips_only_on_a_lasting_delay():
    monitor = DelayMonitor(periods=50)
    assert monitor.stats()["delay_p50"] == "none" and monitor.percentile(50) is None
    for k in range(1000):  # 1 in 100 late: jitter
        assert monitor.report(2 if k % 100 == 50 else 1, (0, 1)) == ""
    assert monitor.stats() == {"delay_p50": 1, "delay_p99": 2, "delay_max": 2,
                               "delay_reports": 1000}
    for _ in range(100):
        monitor.report(1, (0, 1))
    for _ in range(50):  # a burst of 50 outside: at the limit, no trip
        assert monitor.report(3, (0, 1)) == ""
    reason = monitor.report(3, (0, 1))  # the 51st of the last 100
    assert reason.startswith("transport delay: 51 of the last 100 commands applied outside "
                             "the 0..1 sample(s) the law covers (last 3; limit 50)"), reason
    monitor.restart()  # enable: a fresh count, the measured delays stay
    assert monitor.report(3, (0, 1)) == "" and monitor.stats()["delay_max"] == 3


# ------------------------------------------------------------- what the settings cover

def test_the_covered_range_is_where_every_mode_decays():
    near_io = ControllerSettings(delay_samples=1)
    assert covered_delays(RIG, near_io) == (0, 1)
    assert covered_delays(RIG, replace(near_io, delay_samples=0)) == (0, 0)
    # the PID's oil column at 2 samples has damping 0.031 (the gain check's 0.05 refuses
    # it as a design, the range takes it); at 6 a pole decays at 0.17 rad/s
    assert covered_delays(RIG, replace(near_io, structure="pid")) == (0, 5)
    # and near-IO set for 0 at one sample: at rest ζ 0.007 (moving it diverges)
    at_one = settings_poles(RIG, replace(near_io, delay_samples=0), 1, min_damping=HOLD_DAMPING)
    assert "has damping 0.007" in at_one.problem and "(at rest)" in at_one.problem
    # the gain check at a measured delay the settings do not predict names both
    problem = gain_check(RIG, replace(near_io, delay_samples=0), delay=1)
    assert "with 1 sample(s) of delay (measured; the law predicts 0)" in problem, problem
    assert gain_check(RIG, near_io, delay=1) == ""


def test_settings_from_a_params_file_refuse_an_unknown_name():
    with pytest.raises(SettingsError, match="not controller settings"):
        settings_from_values({"delay_sample": 1}, RIG)


# ------------------------------------------------------------- the shipped configurations

SHIPPED = ("controller.yaml", "make demo", "make demo-can")


@pytest.mark.parametrize("name", SHIPPED)
@pytest.mark.parametrize("reference", ["tanh_step", "sine"])
def test_each_shipped_configuration_holds_at_the_delays_it_covers(name, reference):
    """At every delay the covered range holds, by the command or by the sensor, the loop
    tracks; outside it, with the delay lasting, the loop is lost: the range is true."""
    s = shipped(name)
    low, high = covered_delays(RIG, s)
    assert low <= s.delay_samples <= high
    for delay in range(0, high + 2):
        e_command, p_command, _ = run(s, reference, delay)
        if low <= delay <= high:
            e_sensor, _, _ = run(s, reference, 0, sensor_delay=delay)
            assert e_command < 1.5e-3 and p_command < 23e6, (delay, e_command, p_command)
            assert e_sensor < 1.5e-3, (delay, e_sensor)
        elif s.structure != "pid":  # the PID's 2 only fails the damping bound
            assert e_command > 5e-3 or p_command > 23e6, (delay, e_command, p_command)


@pytest.mark.parametrize("name", SHIPPED)
@pytest.mark.parametrize("kind", ["1_in_100", "burst_30ms", "stall_30ms"])
def test_each_shipped_configuration_rides_out_jitter(name, kind):
    """Late commands at the configured delay (one in a hundred, 30 in a row, a 30 ms stall)
    on the sine (moving: the hardest case for the laws): nothing grows. The late
    commands cost at most 3x max |e| while they last (a 30 ms stall holds one
    current while the piston moves), and 0.4 s after them the error is back within
    10 % of the steady run's."""
    s = shipped(name)
    steady, _, e_steady = run(s, "sine", s.delay_samples)
    jittered, p_t, e = run(s, "sine", jitter(kind, s.delay_samples))
    assert jittered < 3.0 * steady and p_t < 23e6, (steady, jittered, p_t)
    tail, tail_steady = np.max(np.abs(e[-400:])), np.max(np.abs(e_steady[-400:]))
    assert tail < 1.1 * tail_steady, (tail_steady, tail)


# ------------------------------------------------------------- a predictor that follows

def test_the_follower_moves_on_a_lasting_delay_and_never_on_jitter():
    """FOLLOW_NEEDED of the last FOLLOW_WINDOW reports at another allowed delay move it,
    on the last of them; the measured realtime path's jitter (6 % late by 1..5), one late
    in a hundred, 30 in a row and a 30 ms stall never do; a delay it may not take is the
    interlock's."""
    rng = np.random.default_rng(3)
    follower = DelayFollower(1, (1, 2, 3, 4))
    for d in np.where(rng.random(5000) < 0.94, 1, 1 + rng.integers(1, 6, 5000)):
        assert follower.report(int(d)) is None
    for kind in ("1_in_100", "burst_30ms", "stall_30ms"):  # ridden out as they are
        for d in jitter(kind, 1, 2000):
            assert follower.report(int(d)) is None, kind
    moves = [follower.report(2) for _ in range(FOLLOW_NEEDED)]
    assert moves == [None] * (FOLLOW_NEEDED - 1) + [2] and follower.delay == 2
    assert all(follower.report(FOLLOW_MAX + 1) is None for _ in range(100))
    assert follower.delay == 2 and follower.moves == 1


def test_a_predictor_moved_keeps_the_newest_commands_in_flight():
    """set_delay: a shorter delay keeps the newest commands, a longer one repeats the
    oldest kept; the integral and the rest of the state stay."""
    s = replace(shipped("controller.yaml"), structure="io_linearizing", delay_samples=3,
                k_i=1e5)
    law = make_law(RIG, s)
    law.state[6:9] = (1e-3, 2e-3, 3e-3)  # the commands in flight, oldest first
    law.state[0] = 0.5  # the integral
    law.set_delay(2)
    assert law.delay == 2 and list(law.state[6:8]) == [2e-3, 3e-3] and law.state[0] == 0.5
    law.set_delay(4)
    assert list(law.state[6:10]) == [2e-3, 2e-3, 2e-3, 3e-3]
    assert len(law.state) == len(make_law(RIG, replace(s, delay_samples=4)).state)
    with pytest.raises(SettingsError, match="delay = 51"):
        law.set_delay(51)


def test_a_core_moves_its_predictor_in_place_or_starts_one_from_the_current_held():
    """ControllerCore.follow_delay: the continuous law (delay 0) gives way to the predictor,
    its commands in flight the current last sent; a predictor moves in place; the PID,
    and a move to 0 or to where it is, change nothing."""
    from ehydraulic_control.controller.supervisor import ControllerCore
    from ehydraulic_control.core.model import static_equilibrium

    p_b, p_t, _ = static_equilibrium(RIG)
    s = replace(shipped("controller.yaml"), structure="io_linearizing", delay_samples=0,
                reference=ReferenceSettings(type="sine"))
    core = ControllerCore(RIG, s)
    core.step(0.0, 0.0, 0.0, p_b, p_t)
    core.enable()
    core.start()
    sent = [core.step(k / 1000, 0.0, 0.0, p_b, p_t).i_v for k in range(1, 30)][-1]
    assert sent != 0.0 and not hasattr(core.law, "set_delay")
    assert core.follow_delay(2) and core.settings.delay_samples == 2
    assert core.law.delay == 2 and list(core.law.state[6:8]) == [sent, sent]
    assert core.law.last_command == sent
    law = core.law
    assert core.follow_delay(3) and core.law is law and law.delay == 3
    assert not core.follow_delay(3) and not core.follow_delay(0)
    assert core.follow_delay(1) and law.delay == 1  # down too, to one sample
    # a core that has sent no current yet starts its predictor with none in flight
    fresh = ControllerCore(RIG, s)
    assert fresh.follow_delay(2) and list(fresh.law.state[6:8]) == [0.0, 0.0]
    pid = ControllerCore(RIG, shipped("controller.yaml"))
    assert not pid.follow_delay(2) and pid.settings.delay_samples == 1


def test_what_may_be_followed():
    """Every delay 1..FOLLOW_MAX the near-IO settings pass the gain check at, each with
    its covered range; nothing for the PID, a law without the predictor, or off."""
    s = replace(shipped("controller.yaml"), structure="io_linearizing")
    followed = followed_delays(RIG, s)
    assert followed == {1: (0, 1), 2: (2, 2), 3: (3, 3), 4: (4, 4)}
    assert followed_delays(RIG, shipped("controller.yaml")) == {}  # the PID
    assert followed_delays(RIG, replace(s, delay_follow=False)) == {}
    # from the continuous law (the lockstep demo's) it may move on, never back
    assert followed_delays(RIG, replace(s, delay_samples=0)) == {0: (0, 0)} | followed


@pytest.mark.parametrize(("start", "extra"), [(1, 1), (1, 2), (0, 1)])
def test_a_following_predictor_holds_a_delay_that_grows_for_good(start, extra):
    """Near-IO set for ``start`` (1: config/controller.yaml after commissioning; 0: the
    lockstep demo's continuous law), on the sine, with ``extra`` samples more from 0.5 s
    on, for good: following, the error stays within 10 % of the run at its own delay;
    set where it is, the loop is lost."""
    s = replace(shipped("controller.yaml"), structure="io_linearizing", delay_samples=start,
                reference=ReferenceSettings(type="sine"))
    delays = np.full(2001, start)
    delays[500:] = start + extra

    def max_e(settings, command_delay) -> float:
        law, on_applied = following(RIG, settings)
        r = run_closed_loop(law, settings.reference.build(0.0), RIG, duration=2.0,
                            control_rate=settings.control_rate, command_delay=command_delay,
                            on_applied=on_applied)
        return float(np.max(np.abs(r.error)))

    own = max_e(s, start)
    assert max_e(s, delays) < 1.1 * own < 1.5e-3, own
    assert max_e(replace(s, delay_follow=False), delays) > 5e-3


def test_the_recorder_takes_the_delay_reports_only_when_named():
    """The valve side's per-period reports match /ehydraulic/* but are recorded only when
    the topics name them (their statistics are on /diagnostics)."""
    from types import SimpleNamespace

    from ehydraulic_control.data.topics import APPLIED, APPLIED_TOPIC, absolute
    from ehydraulic_control.ros.recorder_node import DEFAULT_TOPICS, RecorderNode

    def wanted(patterns, topic, namespace="/"):  # as the node resolves them
        return RecorderNode._wanted(SimpleNamespace(
            patterns=[absolute(p, namespace) for p in patterns],
            _unless_named=(absolute(APPLIED, namespace),)), topic)

    assert not wanted(DEFAULT_TOPICS, APPLIED_TOPIC)
    assert wanted(DEFAULT_TOPICS, "/ehydraulic/joint_states")
    assert wanted([*DEFAULT_TOPICS, APPLIED_TOPIC], APPLIED_TOPIC)
    # under a namespace: its own rig, not the root's
    assert wanted(DEFAULT_TOPICS, "/ch1/ehydraulic/joint_states", "/ch1")
    assert not wanted(DEFAULT_TOPICS, "/ehydraulic/joint_states", "/ch1")
    assert not wanted(DEFAULT_TOPICS, "/ch1/ehydraulic/servovalve_applied", "/ch1")
    assert wanted(DEFAULT_TOPICS, "/diagnostics", "/ch1")
