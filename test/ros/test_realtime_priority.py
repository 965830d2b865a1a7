"""A loop on topics in real time, started as the quick start starts it, runs its two
processes at SCHED_FIFO (``fifo_priority``): every thread of plant_sim and of the
controller, also those made after the node (plant_sim's boundaries); refused without the
privilege, said, and the nodes run on; off where there is no deadline (lockstep,
use_sim_time) and by the nodes' own default."""

from __future__ import annotations

import os

import pytest
from diagnostic_msgs.msg import DiagnosticArray

from ehydraulic_control.core.defaults import LOOP_FIFO_PRIORITY
from ehydraulic_control.tools.processes import spin_until

# the bounding set without CAP_SYS_NICE: root's rtprio limit is 0, so SCHED_FIFO is refused
REFUSING = ("setpriv", "--bounding-set=-sys_nice", "--")
FIFO = ("--ros-args", "-p", f"fifo_priority:={LOOP_FIFO_PRIORITY}")  # the quick start's


def _policies(pid: int) -> dict[int, tuple[int, int]]:
    """Each thread of ``pid``: (policy, priority)."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out[int(tid)] = (os.sched_getscheduler(int(tid)),
                             os.sched_getparam(int(tid)).sched_priority)
        except (ProcessLookupError, FileNotFoundError):
            pass
    return out


def _reports(node) -> dict[str, tuple[bytes, str, dict[str, str]]]:
    reports: dict[str, tuple[bytes, str, dict[str, str]]] = {}
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: reports.update(
        {s.name: (s.level, s.message, {kv.key: kv.value for kv in s.values})
         for s in m.status}), 50)
    return reports


def test_the_realtime_loop_runs_every_thread_at_sched_fifo(ros, launch):
    node, executor = ros
    reports = _reports(node)
    procs = {"plant_sim": launch("plant_sim", *FIFO), "controller": launch("controller", *FIFO)}
    assert spin_until(executor, lambda: {"plant_sim", "controller"} <= set(reports)
                      and int(reports["plant_sim"][2]["steps"]) > 100, 60.0), \
        {n: p.log() for n, p in procs.items()}
    for name, proc in procs.items():
        _, message, values = reports[name]
        assert values["fifo"] == f"SCHED_FIFO priority {LOOP_FIFO_PRIORITY}", values
        assert "SCHED_FIFO" not in message, message  # (the watchdog may still WARN)
        policies = _policies(proc.pid)
        assert len(policies) > 3, policies  # the executor's, the DDS transport's, …
        assert set(policies.values()) == {(os.SCHED_FIFO, LOOP_FIFO_PRIORITY)}, \
            (name, policies)


def test_a_refused_priority_is_said_and_the_loop_runs_on(ros, launch):
    node, executor = ros
    reports = _reports(node)
    procs = {"plant_sim": launch("plant_sim", *FIFO, prefix=REFUSING),
             "controller": launch("controller", *FIFO, prefix=REFUSING)}
    assert spin_until(executor, lambda: {"plant_sim", "controller"} <= set(reports)
                      and int(reports["plant_sim"][2]["steps"]) > 100
                      and int(reports["controller"][2]["cycles"]) > 100, 60.0), \
        {n: p.log() for n, p in procs.items()}
    for name, proc in procs.items():
        level, message, values = reports[name]
        assert values["fifo"].startswith("refused: SCHED_FIFO priority 40 needs "
                                         "CAP_SYS_NICE"), values["fifo"]
        assert level == b"\x01" and "SCHED_FIFO refused" in message, (level, message)
        assert "fifo_priority: refused" in proc.log(), proc.log()
        assert {p for p, _ in _policies(proc.pid).values()} == {os.SCHED_OTHER}


def test_a_refused_priority_is_said_beside_another_problem(ros, launch):
    """plant_sim alone: its command watchdog WARNs (no controller), and the refusal is
    still named in the same message, not hidden behind it."""
    node, executor = ros
    reports = _reports(node)
    sim = launch("plant_sim", *FIFO, prefix=REFUSING)
    assert spin_until(executor, lambda: "plant_sim" in reports
                      and "command watchdog" in reports["plant_sim"][1], 60.0), sim.log()
    level, message, _ = reports["plant_sim"]
    assert level == b"\x01" and "SCHED_FIFO refused" in message, (level, message)


@pytest.mark.parametrize("case", ["lockstep", "the nodes' default"])
def test_no_deadline_or_the_default_leaves_the_ordinary_policy(ros, launch, case):
    node, executor = ros
    reports = _reports(node)
    if case == "lockstep":
        procs = {"plant_sim": launch("plant_sim", *FIFO, "-p", "mode:=lockstep"),
                 "controller": launch("controller", *FIFO, "-p", "use_sim_time:=true")}
        said = {"plant_sim": "off (lockstep)", "controller": "off (use_sim_time)"}
    else:
        procs = {name: launch(name) for name in ("plant_sim", "controller")}
        said = {"plant_sim": "off", "controller": "off"}
    assert spin_until(executor, lambda: all(
        reports.get(name, (0, "", {}))[2].get("fifo") is not None for name in procs)
        or not all(p.running() for p in procs.values()), 60.0), \
        {n: p.log() for n, p in procs.items()}
    for name, proc in procs.items():
        assert reports[name][2]["fifo"] == said[name], reports[name]
        assert {p for p, _ in _policies(proc.pid).values()} == {os.SCHED_OTHER}


def test_a_node_made_inside_another_process_leaves_its_threads_alone(ros_domain):
    """Only a node that is its process's own (``run_node``) takes SCHED_FIFO: one made in
    a test's process would put the test, and every process it starts after, at it."""
    import rclpy

    from ehydraulic_control.ros.controller_node import ControllerNode
    from ehydraulic_sim.ros.sim_node import PlantSimNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    made: list = []
    try:
        made.append(ControllerNode(context=context))
        # plant_sim takes the process's default context: its own, here
        rclpy.init(domain_id=ros_domain)
        made.append(PlantSimNode())
        for node in made:
            assert node.fifo == "off (not its own process)", node.fifo
        assert {p for p, _ in _policies(os.getpid()).values()} == {os.SCHED_OTHER}
    finally:
        for node in made:
            node.destroy_node()
        rclpy.try_shutdown()
        rclpy.shutdown(context=context)
