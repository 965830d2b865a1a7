"""Every node stops quietly, as launch (SIGINT) and systemd (SIGTERM) stop it: exit 0, no
ERROR line and no traceback, whether it runs or is still starting (plant_sim's own race:
test_plant_sim_node.py)."""

from __future__ import annotations

import signal

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Log
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy

from ehydraulic_control.tools.processes import spin_until

NODES = ("controller", "recorder", "station")


def _quiet(name: str, code: int, log: str) -> None:
    assert code == 0, (name, code, log)
    assert "[ERROR]" not in log and "Traceback" not in log, (name, log)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_each_node_stops_quietly_with_exit_0(ros, launch, tmp_path, sig):
    node, executor = ros
    args = {"controller": (), "recorder": ("--ros-args", "-p",
                                           f"output:={tmp_path / 'stop.mcap'}"),
            "station": ("--ros-args", "-p", "port:=0")}
    # stopped while it starts: the node is in the graph, its constructor still working
    # (compiling, checking the gains); the stop is taken once it is made
    starting = launch("controller")
    assert spin_until(executor, lambda: "controller" in node.get_node_names(), 60.0, 0.02)
    _quiet("controller (starting)", starting.stop(timeout=60.0, sig=sig), starting.log())
    # stopped while it runs: each has spun (its first diagnostics, or in the graph)
    procs = {name: launch(name, *args[name]) for name in NODES}
    reported: set[str] = set()
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: reported.update(
        s.name for s in m.status), 50)

    def up() -> bool:
        for name, proc in procs.items():
            if not proc.running():
                raise AssertionError(f"{name} ended: {proc.log()}")
        return {"controller", "recorder"} <= reported and "station" in node.get_node_names()

    assert spin_until(executor, up, 60.0, 0.1), {n: p.log() for n, p in procs.items()}
    # what a node says as it closes reaches /rosout: its context lives until the node
    # has closed (rclpy's own handlers shut it down first, and the line failed as ERROR)
    said: list[str] = []
    node.create_subscription(Log, "/rosout", lambda m: said.append(f"{m.name}: {m.msg}"),
                             QoSProfile(depth=100, reliability=QoSReliabilityPolicy.RELIABLE,
                                        durability=QoSDurabilityPolicy.TRANSIENT_LOCAL))
    for name, proc in procs.items():
        _quiet(name, proc.stop(sig=sig), proc.log())
    assert spin_until(executor, lambda: any(
        line.startswith("recorder: closed ") for line in said), 10.0, 0.05), said
