"""The can_bridge node's reconnection with back-off, on python-can's virtual bus."""

from __future__ import annotations

import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from rosutil import break_bus

from ehydraulic_control.canopen.devices import load_devices
from ehydraulic_control.canopen.master import BusSettings
from ehydraulic_control.core.rig import default_rig
from ehydraulic_sim.simulator import PlantSimulator
from ehydraulic_sim.virtual_devices import VirtualDevices

CONFIG = Path(__file__).resolve().parent.parent.parent / "config"


@contextmanager
def _bridge_node(domain: int, *extra: str, edit=None):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from ehydraulic_control.ros.can_bridge_node import CanBridgeNode
    from ehydraulic_control.tools.can_demo import simulated_device_file

    # 1 s heartbeat timeouts: the virtual devices' threads share a loaded 2-core machine
    folder = Path(tempfile.mkdtemp(prefix="ehydraulic-can-node-"))
    device_file = simulated_device_file(folder, 1.0, CONFIG / "can_devices.yaml")
    devices = load_devices(device_file)
    if edit is not None:  # the bridge reads an edited file, the devices stay as they are
        import yaml

        data = yaml.safe_load(device_file.read_text())
        edit(data)
        device_file = folder / "edited.yaml"
        device_file.write_text(yaml.safe_dump(data))
    virtual = VirtualDevices(devices, BusSettings(interface="virtual", channel="nodebus"),
                     PlantSimulator(default_rig(), 1e-3))
    virtual.open()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain, args=[
        "--ros-args", "-p", "interface:=virtual", "-p", "channel:=nodebus",
        "-p", f"device_file:={device_file}", *extra])
    node = CanBridgeNode(context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor, virtual
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        virtual.close()
        shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def node_on_virtual_bus(ros_domain):
    with _bridge_node(ros_domain) as made:
        yield made


def _spin(executor, condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        executor.spin_once(timeout_sec=0.01)
    return condition()


def test_bus_error_reopens_with_back_off(node_on_virtual_bus):
    node, executor, _ = node_on_virtual_bus
    node.trigger_configure()
    node.trigger_activate()
    bridge = node.bridge
    assert bridge is not None and bridge.running
    assert _spin(executor, lambda: bridge.counters.samples > 20, 5.0), (bridge.fault,
                                                                        bridge.counters)

    failures = break_bus(bridge, failed_opens=2)
    backoffs = []
    assert _spin(executor, lambda: (backoffs.append(node._backoff) or False)
                 or (failures["left"] == 0 and node._backoff == 0.1
                     and bridge.running and not bridge.last_bus_error), 10.0)
    assert 0.2 in backoffs and 0.4 in backoffs  # doubled after each failed reopen
    # the SYNC stopped for the outage: the valve went to its fault reaction, and the
    # restarted bridge asks for a reset instead of driving it again by itself
    assert _spin(executor, lambda: "FAULT_DISABLED" in bridge.fault, 5.0), bridge.fault
    assert bridge.fault.endswith("reset it") and bridge.counters.samples == 0
    from std_srvs.srv import Trigger

    response = node._on_reset(Trigger.Request(), Trigger.Response())
    assert response.success, response.message
    assert response.message.endswith("(FAULT_DISABLED → DISABLED → HOLD → DEVICE_MODE_ACTIVE)")
    assert _spin(executor, lambda: bridge.counters.samples > 20, 5.0)  # flowing again


def test_lockstep_publishes_the_sample_clock_and_a_bad_mode_fails_configure(ros_domain):
    from rclpy.lifecycle import TransitionCallbackReturn
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    with _bridge_node(ros_domain, "-p", "sync_mode:=free") as (node, _, _):
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert "sync_mode = 'free' must be one of" in node.problem
    with _bridge_node(ros_domain, "-p", "sync_mode:=lockstep", "-p",
                      "lockstep_timeout_s:=0.02") as (node, executor, _):
        clocks = []
        node.create_subscription(Clock, "/clock", lambda m: clocks.append(
            m.clock.sec * 10**9 + m.clock.nanosec), 100)
        node.trigger_configure()
        node.trigger_activate()
        bridge = node.bridge
        # no controller yet (a subscriber of both measurements, a publisher of commands):
        # no SYNC
        node.create_subscription(JointState, "/ehydraulic/joint_states", lambda m: None, 10)
        node.create_subscription(JointState, "/ehydraulic/pressures", lambda m: None, 10)
        # the devices' heartbeats prove the bus ran 0.3 s: still no SYNC
        t_active = bridge.clock()
        assert _spin(executor, lambda: min(bridge.heartbeat.values()) > t_active + 0.3, 10.0)
        assert bridge.running and bridge.counters.sync == 0 and not clocks
        node.create_publisher(JointState, "/ehydraulic/servovalve_current", 10)
        # nobody answers: each SYNC waits its lockstep timeout, and the clock steps 1 ms
        assert _spin(executor, lambda: len(clocks) >= 10, 10.0)
        assert _spin(executor, lambda: bridge.counters.lockstep_misses >= 9, 5.0)
        # the SYNCs that did not wait: the valve's start sequence (three steps, one per
        # SYNC in lockstep), and the one in flight
        c = bridge.counters
        assert c.sync - c.lockstep_misses <= 3 + 3, vars(c)
        steps = np.diff(clocks[:10])  # ns
        assert np.all(np.abs(steps - 1_000_000) <= 1), steps


def test_lockstep_sends_an_unanswered_sample_again_with_its_stamp(ros_domain):
    """A lost first answer (a writer not yet matched) must not cost lockstep_timeout_s."""
    from sensor_msgs.msg import JointState

    with _bridge_node(ros_domain, "-p", "sync_mode:=lockstep", "-p",
                      "lockstep_timeout_s:=30.0") as (node, executor, _):
        stamps: list[int] = []
        node.create_subscription(JointState, "/ehydraulic/joint_states", lambda m: stamps.append(
            m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), 100)
        node.create_subscription(JointState, "/ehydraulic/pressures", lambda m: None, 10)
        answer = node.create_publisher(JointState, "/ehydraulic/servovalve_current", 10)
        node.trigger_configure()
        node.trigger_activate()
        bridge = node.bridge
        assert _spin(executor, lambda: len(stamps) >= 1, 10.0)
        t_first = time.monotonic()
        # unanswered: the same sample again after 0.5 s, and again; no new SYNC
        assert _spin(executor, lambda: len(stamps) >= 3, 5.0), stamps
        assert time.monotonic() - t_first >= 0.9
        assert len(set(stamps)) == 1 and node.resent >= 2 and bridge.counters.samples == 1
        assert bridge.counters.lockstep_misses == 0
        from ehydraulic_control.ros.io import joint_state, time_from_ns

        answer.publish(joint_state(time_from_ns(stamps[0]), ("servovalve",), effort=(0.0,)))
        # answered: the next SYNC's sample follows at once, one period on
        assert _spin(executor, lambda: len(set(stamps)) >= 2, 5.0), stamps
        assert sorted(set(stamps))[1] - stamps[0] == 1_000_000
        assert bridge.counters.lockstep_misses == 0


def test_a_wrong_identity_fails_configure_naming_the_node(ros_domain):
    from rclpy.lifecycle import TransitionCallbackReturn

    def edit(data):
        data["io"]["identity"] = {"product_code": 0x406}

    with _bridge_node(ros_domain, edit=edit) as (node, _, _):
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert node.problem == ("configure failed: io (node 2) is not the device of the "
                                "device file: product code 0x00000401, the device file "
                                "expects 0x00000406")
        assert node.bridge is None and not node._retry  # a mismatch is not retried


def test_a_sample_whose_wake_is_lost_is_published_by_the_check(ros_domain):
    """A sample the CAN thread queued but whose guard-condition wake never came (a CI
    run: lockstep then waited its 60 s) goes out within a few check periods, counted."""
    from sensor_msgs.msg import JointState

    from ehydraulic_control.ros.io import joint_state

    with _bridge_node(ros_domain, "-p", "sync_mode:=lockstep", "-p",
                      "lockstep_timeout_s:=30.0") as (node, executor, _):
        stamps: list[int] = []
        answer = node.create_publisher(JointState, "/ehydraulic/servovalve_current", 10)

        def on_joints(m):  # the controller: answer each sample with its stamp
            stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)
            answer.publish(joint_state(m.header.stamp, ("servovalve",), effort=(0.0,)))

        node.create_subscription(JointState, "/ehydraulic/joint_states", on_joints, 100)
        node.create_subscription(JointState, "/ehydraulic/pressures", lambda m: None, 10)
        node._wake.trigger = lambda: None  # every wake lost
        node.trigger_configure()
        node.trigger_activate()
        bridge = node.bridge
        assert _spin(executor, lambda: len(stamps) >= 20, 20.0), (stamps, vars(bridge.counters))
        # each published by the check, in order, one period apart; no resend, no miss
        assert node.wakes_missed >= 20 and node.resent == 0
        assert np.all(np.diff(stamps) == 1_000_000), np.diff(stamps)
        assert bridge.counters.lockstep_misses == 0
