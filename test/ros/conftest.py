"""Fixtures for the multi-process ROS tests: rclpy on the run's own domain."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rosutil import NodeProcess, domain_id

from ehydraulic_control.ros.io import clear_stale_segments
from ehydraulic_control.tools.processes import ros_probe


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """The nodes' kernels compiled into the tests' numba cache before any node starts
    (tools.warm, on both cores, as ``make venv`` does for the installed copy; the nodes here run the
    working tree, whose cache is its own). On a cold cache (a fresh clone, or any edit:
    source_cache.py) a node compiles its own, and its start-up spends its timeouts on
    the compiler: the rig cycle's kernel takes tens of seconds, and can_demo waits 30 s for
    the activation that compiles it."""
    from ehydraulic_control.tools.warm import warm_in_parallel

    warm_in_parallel()


@pytest.fixture
def ros_domain() -> int:
    """Each test's own ROS_DOMAIN_ID, on a machine cleared of the shared-memory files a
    killed node left empty (they hang the next participant on that port: ros.io)."""
    clear_stale_segments()
    return domain_id()


@pytest.fixture
def ros(ros_domain):
    """An initialised rclpy context and a probe node on the test's domain."""
    with ros_probe(ros_domain, "test_probe") as probe:
        yield probe


@pytest.fixture
def launch(ros_domain, tmp_path):
    """Start nodes; every one is stopped (by PID) when the test ends."""
    started: list[NodeProcess] = []

    def start(executable: str, *args: str, **kw) -> NodeProcess:
        proc = NodeProcess(executable, *args, domain=ros_domain, log_dir=tmp_path, **kw)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        proc.stop()
