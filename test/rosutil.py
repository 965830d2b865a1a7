"""Helpers for multi-process ROS tests: own domain, real nodes, cleanup by PID."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

BIN = Path(sys.executable).parent


def domain_id() -> int:
    """A ROS_DOMAIN_ID for this test run (1..100), unless the caller set one."""
    return int(os.environ.get("EHYDRAULIC_TEST_DOMAIN", 1 + os.getpid() % 100))


def ros_env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["AMENT_PREFIX_PATH"] = sys.prefix
    env["PYTHONUNBUFFERED"] = "1"
    return env


class NodeProcess:
    """A node started from the venv's console scripts, stopped by PID."""

    def __init__(self, executable: str, *args: str, domain: int, log_dir: Path) -> None:
        self.name = executable
        self.log_path = log_dir / f"{executable}-{time.monotonic_ns()}.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen([str(BIN / executable), *args], env=ros_env(domain),
                                     stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, sig)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL after ``timeout``; returns the exit code."""
        self.signal(signal.SIGINT)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGKILL)
            self.proc.wait(5)
        self._log.close()
        return self.proc.returncode

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text()


def spin_until(executor, condition: Callable[[], bool], timeout: float) -> bool:
    """Spin ``executor`` until ``condition()`` or ``timeout`` seconds (bounded poll)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        executor.spin_once(timeout_sec=0.02)
    return condition()


def call(executor, future, timeout: float = 20.0):
    """Wait for an rclpy future by spinning; fail loudly on timeout."""
    if not spin_until(executor, future.done, timeout):
        raise TimeoutError("no answer from the service")
    return future.result()


def set_params(node, executor, target: str, params, atomically: bool = False):
    """Set parameters on ``target`` through its parameter services (what ros2 param set does)."""
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, target)
    if not spin_until(executor, lambda: client.services_are_ready(), 30.0):
        raise TimeoutError(f"{target} parameter services not ready")
    if atomically:
        return [call(executor, client.set_parameters_atomically(params)).result]
    return call(executor, client.set_parameters(params)).results


def trigger(node, executor, service: str):
    """Call a std_srvs/Trigger service; returns the response."""
    from std_srvs.srv import Trigger

    client = node.create_client(Trigger, service)
    if not client.wait_for_service(timeout_sec=20.0):
        raise TimeoutError(f"{service} not available")
    return call(executor, client.call_async(Trigger.Request()))
