"""Helpers for multi-process ROS tests: own domain, real nodes, cleanup by PID."""

from __future__ import annotations

import itertools
import os
from contextlib import contextmanager
from pathlib import Path

from ehydraulic_control.tools.processes import NodeProcess, ros_env, spin_until

__all__ = ["NodeProcess", "break_bus", "bus_spy", "call", "domain_id", "ros_env",
           "set_params", "spin_until", "trigger", "udp_can_rig"]


_DOMAINS = itertools.count()


def domain_id() -> int:
    """A ROS_DOMAIN_ID of its own for each test (1..100, from the run's PID on), unless the
    caller set one: a test's nodes never meet the last test's, which may still be going
    away (Fast DDS's shared-memory transport does not stop at a network namespace)."""
    fixed = os.environ.get("EHYDRAULIC_TEST_DOMAIN")
    if fixed is not None:
        return int(fixed)
    return 1 + (os.getpid() + next(_DOMAINS)) % 100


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


def udp_can_rig(prefix: str) -> tuple[Path, list[str]]:
    """A log folder and the ``--ros-args`` of the simulated devices' UDP CAN bus: the
    packaged device file with 1 s heartbeat timeouts, for processes in one netns."""
    import tempfile

    from ehydraulic_control.tools.can_demo import GROUP, simulated_device_file

    logs = Path(tempfile.mkdtemp(prefix=prefix))
    config = Path(__file__).resolve().parent.parent / "config"
    device_file = simulated_device_file(logs, 1.0, config / "can_devices.yaml")
    return logs, ["-p", "interface:=udp_multicast", "-p", f"channel:={GROUP}", "-p",
                  f"device_file:={device_file}"]



@contextmanager
def bus_spy(cob_id: int, keep: int = 1000):
    """A listener on the simulated devices' UDP CAN bus (inside their netns): yields the
    list of (monotonic time, data as hex) of the frames with ``cob_id``, the last
    ``keep`` of them, filled by a thread until the block ends."""
    import threading
    import time

    import can

    from ehydraulic_control.tools.can_demo import GROUP

    spy = can.Bus(interface="udp_multicast", channel=GROUP, receive_own_messages=False)
    frames: list[tuple[float, str]] = []
    stop = threading.Event()

    def listen() -> None:
        while not stop.is_set():
            msg = spy.recv(0.05)
            if msg is not None and msg.arbitration_id == cob_id:
                frames.append((time.monotonic(), bytes(msg.data).hex()))
                del frames[:-keep]

    reader = threading.Thread(target=listen, daemon=True)
    reader.start()
    try:
        yield frames
    finally:
        stop.set()
        reader.join(1.0)
        spy.shutdown()


def break_bus(bridge, failed_opens: int = 2) -> dict[str, int]:
    """A CanBridge's bus breaks: every send raises ENOBUFS, and the next ``failed_opens``
    reopens fail as an adapter that is gone. Returns {"left": reopens still to fail}."""
    import errno

    failures = {"left": failed_opens}
    real_open = bridge.open

    def enobufs(*args, **kwargs):
        raise OSError(errno.ENOBUFS, "No buffer space available")

    def flaky_open():
        if failures["left"] > 0:
            failures["left"] -= 1
            raise ConnectionError("cannot open CAN bus: (test) adapter gone")
        real_open()

    bridge.network.send_message = enobufs
    bridge.open = flaky_open
    return failures
