"""Helpers for multi-process ROS tests: own domain, real nodes, cleanup by PID."""

from __future__ import annotations

import itertools
import os
import time
import weakref
from contextlib import contextmanager
from pathlib import Path

from ehydraulic_control.tools.processes import NodeProcess, ros_env, spin_until

__all__ = ["NodeProcess", "break_bus", "bus_spy", "call", "command_until", "domain_id", "ros_env",
           "set_params", "spin_until", "trigger", "trigger_clients", "udp_can_rig"]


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


# One client per (test node, service), made once: a client made for each call is one
# more DDS match to wait for, and Fast DDS drops a service's answer when the server has
# not matched the client's reply reader within 100 ms of the request (rmw_fastrtps's
# send_response), which a loaded machine exceeds.
_CLIENTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _client(node, key: tuple, make):
    clients = _CLIENTS.setdefault(node, {})
    if key not in clients:
        clients[key] = make()
    return clients[key]


def set_params(node, executor, target: str, params, atomically: bool = False,
               timeout: float = 20.0, answer_timeout: float = 5.0):
    """Set parameters on ``target`` through its parameter services (what ros2 param set
    does). Setting the same values twice is harmless, so a call whose answer was lost is
    sent again (every ``answer_timeout`` s, within ``timeout``)."""
    from rclpy.parameter_client import AsyncParameterClient

    client = _client(node, ("params", target), lambda: AsyncParameterClient(node, target))
    if not spin_until(executor, lambda: client.services_are_ready(), 30.0):
        raise TimeoutError(f"{target} parameter services not ready")
    deadline = time.monotonic() + timeout
    while True:
        future = (client.set_parameters_atomically(params) if atomically
                  else client.set_parameters(params))
        wait = min(answer_timeout, max(0.0, deadline - time.monotonic()))
        if spin_until(executor, future.done, wait):
            result = future.result()
            return [result.result] if atomically else result.results
        if time.monotonic() >= deadline:
            raise TimeoutError(f"no answer from {target}'s set_parameters")


def _trigger_client(node, service: str):
    from std_srvs.srv import Trigger

    client = _client(node, ("trigger", service), lambda: node.create_client(Trigger, service))
    if not client.wait_for_service(timeout_sec=60.0):  # a loaded machine discovers slowly
        raise TimeoutError(f"{service} not available")
    return client


def trigger_clients(node, *services: str) -> None:
    """Make (and wait for) the Trigger clients a test will call later, while the machine
    is calm: a fresh client's discovery under full load took more than 60 s once."""
    for service in services:
        _trigger_client(node, service)


def trigger(node, executor, service: str, timeout: float = 20.0):
    """Call a std_srvs/Trigger service once; returns the response."""
    from std_srvs.srv import Trigger

    client = _trigger_client(node, service)
    return call(executor, client.call_async(Trigger.Request()), timeout)


def command_until(node, executor, service: str, reached, timeout: float = 30.0,
                  answer_timeout: float = 3.0) -> bool:
    """Call the Trigger ``service`` until ``reached()`` (the state the caller watches,
    e.g. on a status topic) holds; True once it does, False at ``timeout``. A refusal
    (the node is not ready for it yet) or a lost answer is followed by another call:
    the state, not the answer, says whether the command took effect, so a command
    that worked but whose answer was lost is not sent twice once the state shows it."""
    from std_srvs.srv import Trigger

    client = _trigger_client(node, service)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if reached():
            return True
        future = client.call_async(Trigger.Request())
        spin_until(executor, lambda future=future: future.done() or reached(),
                   min(answer_timeout, max(0.0, deadline - time.monotonic())))
        if not reached():  # refused, or the answer lost: let the state settle, then again
            spin_until(executor, reached, min(0.2, max(0.0, deadline - time.monotonic())))
    return reached()


def udp_can_rig(prefix: str, interface: str = "udp_multicast") -> tuple[Path, list[str]]:
    """A log folder and the ``--ros-args`` of the simulated devices' UDP CAN bus
    (``interface``: udp_multicast, or udp_frames for the compiled cycle): the packaged
    device file with 1 s heartbeat timeouts, for processes in one netns."""
    import tempfile

    from ehydraulic_control.tools.can_demo import bus_channel, simulated_device_file

    logs = Path(tempfile.mkdtemp(prefix=prefix))
    config = Path(__file__).resolve().parent.parent / "config"
    device_file = simulated_device_file(logs, 1.0, config / "can_devices.yaml")
    return logs, ["-p", f"interface:={interface}", "-p",
                  f"channel:={bus_channel(interface)}", "-p", f"device_file:={device_file}"]



@contextmanager
def bus_spy(cob_id: int, keep: int = 1000, interface: str = "udp_multicast"):
    """A listener on the simulated devices' UDP CAN bus (inside their netns): yields the
    list of (monotonic time, data as hex) of the frames with ``cob_id``, the last
    ``keep`` of them, filled by a thread until the block ends."""
    import threading
    import time

    import can

    from ehydraulic_control.tools.can_demo import bus_channel

    options = {"receive_own_messages": False} if interface == "udp_multicast" else {}
    spy = can.Bus(interface=interface, channel=bus_channel(interface), **options)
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


@contextmanager
def in_process(domain: int, args: list[str] | None = None):
    """rclpy's default context (a node class under test takes it, with ``args``) and a
    peer context beside it, both on ``domain``; yields (peer, made): the nodes put in
    ``made`` are destroyed and both contexts shut down afterwards."""
    import rclpy

    peer = rclpy.Context()
    rclpy.init(context=peer, domain_id=domain)
    made: list = []
    try:
        rclpy.init(domain_id=domain, args=args)
        yield peer, made
    finally:
        for node in made:
            node.destroy_node()
        rclpy.try_shutdown()
        rclpy.try_shutdown(context=peer)
