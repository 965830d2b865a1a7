"""Fixtures for the multi-process ROS tests: rclpy on the run's own domain."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rosutil import NodeProcess, domain_id


@pytest.fixture(scope="session")
def ros_domain() -> int:
    return domain_id()


@pytest.fixture
def ros(ros_domain):
    """An initialised rclpy context and a probe node on the test's domain."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    node = rclpy.create_node("test_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    yield node, executor
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)


@pytest.fixture
def launch(ros_domain, tmp_path):
    """Start nodes; every one is stopped (by PID) when the test ends."""
    started: list[NodeProcess] = []

    def start(executable: str, *args: str) -> NodeProcess:
        proc = NodeProcess(executable, *args, domain=ros_domain, log_dir=tmp_path)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        proc.stop()
