"""rig_controller's monitoring process: every cycle handed to it is published once, with
its stamp and values, on the names the parent resolved; it outlives a Ctrl-C to publish
the last cycles, ends when the parent goes, and a lost one is reported."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

from rosutil import spin_until

from ehydraulic_control.controller.rig_loop import Cycle
from ehydraulic_control.ros.monitor_process import MonitorProcess


def _cycles(first: int, n: int, names=("x_d", "e", "state")) -> list[Cycle]:
    return [Cycle(10**9 + k * 10**6, 1e-4 * k, 5e6 + k, 4e6 - k, -1e-3 * k,
                  {name: float(100 * k + j) for j, name in enumerate(names)})
            for k in range(first, first + n)]


def _listen(node, topics: dict[str, str]) -> dict[str, list]:
    from sensor_msgs.msg import JointState

    got: dict[str, list] = {key: [] for key in topics}
    for key, name in topics.items():
        node.create_subscription(JointState, name, got[key].append, 1000)
    return got


def test_every_cycle_is_published_once_with_its_stamp_and_names(ros, ros_domain):
    node, executor = ros
    topics = {"joints": "/t/joints", "pressures": "/t/pressures", "current": "/t/current",
              "status": "/t/status"}
    got = _listen(node, topics)
    monitor = MonitorProcess(topics, ros_domain)
    try:
        assert spin_until(executor, lambda: node.count_publishers("/t/status") == 1, 20.0)
        # matched both ways (volatile: what goes out before is not kept): a cycle of its
        # own names until each topic has one, then the 500 counted
        warm = _cycles(10_000, 1, names=("warm",))
        assert spin_until(executor, lambda: monitor.write(warm, {}) or all(
            got.values()), 20.0, 0.05), {k: len(v) for k, v in got.items()}
        spin_until(executor, lambda: False, 0.5)  # the last warm-ups in flight
        for v in got.values():
            v.clear()
        cycles = _cycles(0, 300) + _cycles(300, 200, names=("x_d", "e", "e_F", "state"))
        for k in range(0, len(cycles), 50):  # as the node's 100 Hz timer hands them over
            monitor.write(cycles[k:k + 50], {"k_p": 7.5})
            executor.spin_once(timeout_sec=0.01)
        # every cycle leaves the ring (the bag's completeness end to end is
        # test_can_chain's); this probe, in a busy test process, may miss some under load
        assert spin_until(executor, lambda: monitor.ring.published == monitor.handed, 20.0)
        spin_until(executor, lambda: len(got["status"]) == 500, 10.0)
        by_stamp = {c.stamp_ns: c for c in cycles}
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                  for m in got["status"]]
        assert len(stamps) >= 100 and stamps == sorted(set(stamps)), len(stamps)
        assert set(stamps) <= set(by_stamp)  # each once, in order, none made up
        for m in got["status"]:
            c = by_stamp[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec]
            assert list(m.name) == [*c.status, "k_p"]
            assert list(m.position) == [*c.status.values(), 7.5]
        for key in ("joints", "pressures", "current"):
            for m in got[key]:
                c = by_stamp[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec]
                value = {"joints": m.position, "pressures": m.effort,
                         "current": m.effort}[key]
                assert list(value) == {"joints": [c.x_p], "pressures": [c.p_b, c.p_t],
                                       "current": [c.i_v]}[key]
        assert monitor.ring.published == monitor.handed and monitor.ring.dropped == 0
    finally:
        monitor.close()
    assert monitor.process.exitcode == 0
    assert not os.path.exists(monitor.ring.path)


def test_the_last_cycles_are_published_after_a_ctrl_c(ros, ros_domain):
    """SIGINT to the child too (a Ctrl-C reaches the process group): it stays, and the
    cycles written after it, up to the parent's close, still go out."""
    node, executor = ros
    topics = {k: f"/u/{k}" for k in ("joints", "pressures", "current", "status")}
    got = _listen(node, topics)
    monitor = MonitorProcess(topics, ros_domain)
    try:
        assert spin_until(executor, lambda: node.count_publishers("/u/status") == 1, 20.0)
        time.sleep(0.5)
        os.kill(monitor.process.pid, signal.SIGINT)
        time.sleep(0.2)
        assert monitor.alive
        monitor.write(_cycles(0, 40), {})
    finally:
        monitor.close()
    assert spin_until(executor, lambda: len(got["status"]) == 40, 10.0), len(got["status"])
    assert monitor.process.exitcode == 0


def test_the_child_ends_when_its_parent_is_killed(ros_domain, tmp_path):
    script = textwrap.dedent(f"""
        import time
        from ehydraulic_control.ros.monitor_process import MonitorProcess
        m = MonitorProcess({{k: "/v/" + k for k in ("joints", "pressures", "current",
                                                   "status")}}, {ros_domain})
        print(m.process.pid, m.ring.path, flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                              text=True)
    try:
        child, path = parent.stdout.readline().split()
        assert not os.path.exists(path)  # unlinked once the child had it
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and os.path.exists(f"/proc/{child}"):
            time.sleep(0.05)
        alive = os.path.exists(f"/proc/{child}") and \
            "Z" not in open(f"/proc/{child}/stat").read().rsplit(")", 1)[1].split()[0]
        assert not alive, f"the monitoring process {child} outlived its parent"
    finally:
        parent.kill()
        parent.wait(10)
