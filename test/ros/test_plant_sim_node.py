"""plant_sim node: real-time rate, live faults, bad commands, watchdog, diagnostics."""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from rosutil import in_process, set_params, spin_until, trigger
from sensor_msgs.msg import JointState

from ehydraulic_control.ros.io import joint_state


def _watch(node):
    seen = {"joints": [], "pressures": [], "diag": {}}

    def on_joints(msg):
        seen["joints"].append((time.monotonic(), msg.position[0]))

    def on_pressures(msg):
        seen["pressures"].append((time.monotonic(), list(msg.effort)))

    def on_diag(msg):
        for status in msg.status:
            seen["diag"][status.name] = status

    node.create_subscription(JointState, "/ehydraulic/joint_states", on_joints, 5000)
    node.create_subscription(JointState, "/ehydraulic/pressures", on_pressures, 5000)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    return seen


def _values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_realtime_rate_faults_and_bad_commands(ros, launch):
    node, executor = ros
    seen = _watch(node)
    sim = launch("plant_sim", "--ros-args", "-p", "diagnostics_period_s:=0.5",
                 "-p", "command_timeout_s:=0.2")
    assert spin_until(executor, lambda: len(seen["joints"]) > 100, 60.0), sim.log()

    # Realtime mode flows (the rate it holds is measured in benchmarks/sim_rate.py).
    start = len(seen["joints"])
    assert spin_until(executor, lambda: len(seen["joints"]) > start + 200, 30.0)

    # No command at all: the watchdog holds the valve at zero and says so.
    assert spin_until(executor, lambda: "plant_sim" in seen["diag"] and _values(
        seen["diag"]["plant_sim"]).get("watchdog_tripped") == "True", 10.0)
    # Its publication gaps, per report and over the run, in ms (their size under load is
    # benchmarks/sim_gaps.py's): a 1 kHz grid gives a median gap of a period or more
    gaps = _values(seen["diag"]["plant_sim"])
    assert 0.5 <= float(gaps["publish_gap_ms_p50"]) <= float(gaps["publish_gap_ms_p99"]) \
        <= float(gaps["publish_gap_ms_max"]) <= float(gaps["publish_gap_ms_max_run"]), gaps

    # Each bad command is refused, one count each, with its reason; a good one is not.
    pub = node.create_publisher(JointState, "/ehydraulic/servovalve_current", 10)

    def refused() -> int:
        return int(_values(seen["diag"]["plant_sim"])["refused_commands"])

    def send(value: float) -> None:
        pub.publish(joint_state(node.get_clock().now().to_msg(), ("servovalve",),
                                effort=(value,)))

    assert refused() == 0
    # plant_sim's command reader is best effort (ros.io.loop_qos): a command sent before
    # the match, or lost on a loaded machine, is gone, so each is sent until counted
    assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 10.0)
    for n, (value, words) in enumerate(((math.nan, "non-finite command nan A"),
                                        (5.0, "command 5 A beyond the hard bound")), 1):
        for _ in range(20):
            send(value)
            if spin_until(executor, lambda n=n: refused() >= n, 2.0):  # diagnostics: 0.5 s
                break
        assert refused() == n, refused()  # one count each
        status = seen["diag"]["plant_sim"]
        assert status.level == DiagnosticStatus.ERROR and words in status.message, status.message

    def good_command_applied() -> bool:  # within the bound: applied, the watchdog lets go
        send(1e-3)
        return _values(seen["diag"]["plant_sim"]).get("watchdog_tripped") == "False"

    assert spin_until(executor, good_command_applied, 10.0)
    assert refused() == 2
    assert sim.proc.poll() is None  # still running

    # Position dropout: joint_states stop while pressures go on.
    results = set_params(node, executor, "/plant_sim",
                         [Parameter("fault.position", value="dropout")])
    assert results[0].successful
    # what was in flight when the fault came has arrived once 200 pressures in a row
    # come without a joint state (a loaded executor may still drain a backlog)
    for _ in range(30):
        n_joints, n_press = len(seen["joints"]), len(seen["pressures"])
        assert spin_until(executor, lambda n=n_press: len(seen["pressures"]) > n + 200, 10.0)
        if len(seen["joints"]) == n_joints:
            break
    n_joints, n_press = len(seen["joints"]), len(seen["pressures"])
    assert spin_until(executor, lambda: len(seen["pressures"]) > n_press + 500, 10.0)
    assert len(seen["joints"]) == n_joints

    # Stuck sensor: the same value over and over.
    set_params(node, executor, "/plant_sim", [Parameter("fault.position", value="stuck")])
    spin_until(executor, lambda: len(seen["joints"]) > n_joints + 300, 5.0)
    tail = [x for _, x in seen["joints"][-200:]]
    assert len(set(tail)) == 1

    # Pressure sensor failure: NaN readings; diagnostics list the active faults.
    set_params(node, executor, "/plant_sim", [Parameter("fault.pressure", value="fail")])
    spin_until(executor, lambda: False, 0.3)
    assert all(math.isnan(v) for v in seen["pressures"][-1][1][:2])
    seen["diag"].clear()
    assert spin_until(executor, lambda: "plant_sim" in seen["diag"], 5.0)
    faults = _values(seen["diag"]["plant_sim"])["active_faults"]
    assert "position_stuck" in faults and "pressure_fail" in faults

    # A bad value is refused with a reason; the fault stays as it was.
    bad = set_params(node, executor, "/plant_sim",
                     [Parameter("fault.position", value="wobbly")])
    assert not bad[0].successful and "must be one of" in bad[0].reason
    bad = set_params(node, executor, "/plant_sim",
                     [Parameter("plant.supply_scale", value=3.0)])
    assert not bad[0].successful and "supply_scale" in bad[0].reason

    # Reset returns to rest at the initial position.
    set_params(node, executor, "/plant_sim", [Parameter("fault.position", value="none"),
                                              Parameter("fault.pressure", value="none")])
    before = seen["joints"][-1][1]
    response = trigger(node, executor, "/plant_sim/reset")
    t_reset = time.monotonic()
    assert response.success and "reset" in response.message
    # back at x = 0 (the piston then drifts slowly: leakage, valve at zero current); the
    # samples queued before the reset may still arrive after it on a loaded machine, so
    # wait for the first at rest rather than look at a fixed number of them
    assert 2e-5 < abs(before)
    assert spin_until(executor, lambda: any(abs(x) < 2e-5 for t, x in seen["joints"]
                                            if t > t_reset), 10.0), seen["joints"][-3:]
    assert sim.proc.poll() is None


def _answer_and_watch_applied(node):
    """Answer every measurement with a current of its own stamp; collect the reports."""
    from ehydraulic_control.data.topics import APPLIED_NAMES, APPLIED_TOPIC

    sent: dict[int, float] = {}
    applied: list[tuple[int, dict[str, float]]] = []
    pub = node.create_publisher(JointState, "/ehydraulic/servovalve_current", 1000)

    def on_joints(msg):
        ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        sent[ns] = 1e-6 * (ns // 1_000_000 % 7)  # a value that tells the answers apart
        pub.publish(joint_state(msg.header.stamp, ("servovalve",), effort=(sent[ns],)))

    def on_applied(msg):
        applied.append((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                        dict(zip(msg.name, msg.position, strict=True))))
        assert tuple(msg.name) == APPLIED_NAMES

    node.create_subscription(JointState, "/ehydraulic/joint_states", on_joints, 1000)
    # lockstep starts once the pressures have a reader too
    node.create_subscription(JointState, "/ehydraulic/pressures", lambda m: None, 1000)
    node.create_subscription(JointState, APPLIED_TOPIC, on_applied, 1000)
    return sent, applied


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_each_command_is_held_from_a_stated_boundary_and_reported(ros, launch, mode):
    """Realtime: a command is latched at the first period boundary after it arrives, so a
    report's delay is a whole number of periods, at least one; lockstep applies each
    from its own sample (0). Every report names the command held: its stamp, its value."""
    node, executor = ros
    sent, applied = _answer_and_watch_applied(node)
    # each status with the time it was published at (the clock the test's node reads)
    statuses: list[tuple[int, dict[str, str]]] = []
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: statuses.extend(
        (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, _values(s))
        for s in m.status if s.name == "plant_sim"), 10)
    sim = launch("plant_sim", "--ros-args", "-p", f"mode:={mode}",
                 "-p", "diagnostics_period_s:=0.2")
    assert spin_until(executor, lambda: len(applied) > 1500, 60.0), sim.log()
    taken = list(applied)
    delays = np.array([v["delay_s"] for _, v in taken]) * 1e3  # [samples] at 1 kHz
    np.testing.assert_allclose(delays, np.round(delays), atol=1e-6)
    for stamp, values in taken:
        assert values["i_v"] == sent[stamp]
    if mode == "lockstep":
        assert delays.max() == 0.0
    else:
        assert delays.min() >= 1.0
        # the late ones (held two periods or more after their sample) are counted
        first = {}
        for (stamp, _), d in zip(taken, delays, strict=True):
            first.setdefault(stamp, d)
        late = sum(d >= 2 for d in first.values())
        # every command counted was latched before its report reached us, so before now;
        # a status made after one stamped now or later counts them all
        now = node.get_clock().now().nanoseconds

        def after() -> list[dict[str, str]]:
            return [v for t, v in statuses if t >= now][1:]
        assert spin_until(executor, lambda: bool(after()), 30.0), sim.log()[-3000:]
        assert int(after()[0]["late_commands"]) >= late


def test_realtime_takes_the_commands_no_event_announced(ros_domain):
    """A command that sits in plant_sim's reader with no event for the executor (as
    rmw_fastrtps leaves some under load) is taken at the next boundary all the same:
    here plant_sim is never spun (its first spin's one-shot starts the thread, called
    by hand), so only the boundaries' thread can latch it."""
    import rclpy

    from ehydraulic_control.data.topics import SERVOVALVE_TOPIC
    from ehydraulic_control.ros.io import time_from_ns
    from ehydraulic_sim.ros.sim_node import PlantSimNode

    with in_process(ros_domain) as (peer, made):
        sim = PlantSimNode()
        made.append(sim)
        sim._start_boundaries()
        commander = rclpy.create_node("commander", context=peer)
        made.append(commander)
        pub = commander.create_publisher(JointState, SERVOVALVE_TOPIC, 10)
        ns = 1_000_000_000
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and sim.command_stamp_ns != ns:
            pub.publish(joint_state(time_from_ns(ns), ("servovalve",), effort=(1e-3,)))
            time.sleep(0.005)
        assert sim.command_stamp_ns == ns and sim.command == 1e-3
        assert sim.counters["polled_commands"] >= 1


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_realtime_plant_sim_stops_quietly(launch, sig):
    """Stopped as launch and systemd stop it: exit 0, and no ERROR line (the boundaries'
    thread meets the context shut down under it: it ends, it does not complain). The race
    is the thread's publish against the signal's shutdown, so three stops each."""
    for _ in range(3):
        sim = launch("plant_sim")
        deadline = time.monotonic() + 60.0
        while "plant_sim: realtime" not in sim.log() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "plant_sim: realtime" in sim.log(), sim.log()
        time.sleep(0.3)  # the boundaries run
        assert sim.stop(sig=sig) == 0, sim.log()
        assert "[ERROR]" not in sim.log() and "Traceback" not in sim.log(), sim.log()
