"""rig_controller's two nodes in one process on python-can's virtual bus: the loop in the
CAN thread, the executor stalled, the bus broken, the interlocks from inside the loop."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
from rosutil import break_bus, spin_until

from ehydraulic_control.canopen.devices import load_devices
from ehydraulic_control.canopen.master import BusSettings
from ehydraulic_control.controller.supervisor import CAUSE_CODES
from ehydraulic_control.core.rig import default_rig
from ehydraulic_sim.simulator import PlantSimulator
from ehydraulic_sim.virtual_devices import VirtualDevices

CONFIG = Path(__file__).resolve().parent.parent.parent / "config"


@contextmanager
def _rig(domain: int, *extra: str, sync_loss_periods: float = 1000.0):
    """virtual devices + /can_bridge and /controller of rig_controller, one executor."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from ehydraulic_control.ros.rig_node import make_nodes
    from ehydraulic_control.tools.can_demo import simulated_device_file

    folder = Path(tempfile.mkdtemp(prefix="ehydraulic-rig-node-"))
    device_file = simulated_device_file(folder, 1.0, CONFIG / "can_devices.yaml")
    channel = f"rigbus{domain}"
    # the valve's SYNC watch at 1 s: a loaded 2-core machine stalls threads for longer
    virtual = VirtualDevices(load_devices(device_file),
                             BusSettings(interface="virtual", channel=channel),
                             PlantSimulator(default_rig(), 1e-3),
                             sync_loss_periods=sync_loss_periods)
    virtual.open()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain, args=[
        "--ros-args", "-p", "interface:=virtual", "-p", f"channel:={channel}",
        "-p", f"device_file:={device_file}", "-p", "autostart:=true",
        "-p", "state_timeout_s:=5.0", "-p", "structure:=pid",
        # late answers on a loaded machine make the tanh step lag, by how much depends on
        # the load: the tracking interlock has its own test, which sets its own limit
        "-p", "limits.tracking_error_max:=0.05", *extra])
    bridge, controller = make_nodes(context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(bridge)
    executor.add_node(controller)
    try:
        yield bridge, controller, executor, virtual
    finally:
        executor.shutdown()
        bridge.destroy_node()
        controller.destroy_node()
        rclpy.shutdown(context=context)
        virtual.close()
        shutil.rmtree(folder, ignore_errors=True)


def _running(bridge, controller, executor) -> None:
    assert spin_until(executor, lambda: controller.core.state == "RUN"
                 and controller.loop.cycles > 100, 30.0), (controller.core.state,
                                                           controller.core.fault_cause,
                                                           bridge.problem)


@pytest.mark.parametrize("monitor", ["process", "thread"])
def test_an_executor_stall_leaves_the_loop_cycling_and_loses_no_cycle(ros_domain, monitor):
    """200 ms without the executor (a callback that holds the interpreter): the loop goes
    on in the CAN thread, and every cycle is published afterwards or counted as dropped,
    by the monitoring process or by the executor's thread (``loop_monitor``)."""
    with _rig(ros_domain, "-p", f"loop_monitor:={monitor}") as (
            bridge, controller, executor, _):
        _running(bridge, controller, executor)
        loop = controller.loop
        before = loop.cycles
        t_end = time.perf_counter() + 0.2
        while time.perf_counter() < t_end:  # busy in Python: the GIL is contended
            sum(range(1000))
        during = loop.cycles - before
        # the loop did not wait for us: it cycled while the executor was stalled (how
        # many of the ~200 depends on the GIL's switches and the machine's load, which
        # benchmarks/rig_loop.py measures; a loaded run here got 9)
        assert during > 0, during
        assert controller.core.state == "RUN", controller.core.fault_cause
        bridge.bridge.stop()  # no more cycles: what was buffered is published
        assert spin_until(executor, lambda: not loop._buffer, 5.0)
        assert controller.counters["cycles"] + loop.dropped == loop.cycles, (
            controller.counters, loop.dropped, loop.cycles)
        if monitor == "thread":
            assert controller.monitor is None
            return
        # and the monitoring process published every one handed to it, or counted it
        ring = controller.monitor.ring
        assert controller.monitor.handed == controller.counters["cycles"]
        assert spin_until(executor, lambda: ring.published + ring.dropped
                          == controller.monitor.handed, 10.0), (
            ring.published, ring.dropped, controller.monitor.handed)
        assert ring.published > 0


def test_a_lost_monitoring_process_is_reported_and_the_loop_runs_on(ros_domain):
    """The process that publishes the cycles is killed: the loop keeps its cycle,
    /diagnostics turns WARN naming it, and the cycles it will not publish count as
    dropped."""
    import signal

    from diagnostic_msgs.msg import DiagnosticArray

    with _rig(ros_domain) as (bridge, controller, executor, _):
        reports: list = []
        bridge.create_subscription(DiagnosticArray, "/diagnostics", lambda m: reports.extend(
            s for s in m.status if s.name == "controller"), 10)
        _running(bridge, controller, executor)
        monitor = controller.monitor
        os.kill(monitor.process.pid, signal.SIGKILL)
        assert spin_until(executor, lambda: not monitor.alive, 5.0)
        cycles = controller.loop.cycles
        assert spin_until(executor, lambda: controller.loop.cycles > cycles + 300, 10.0)
        assert controller.core.state == "RUN", controller.core.fault_cause
        reports.clear()
        assert spin_until(executor, lambda: bool(reports), 5.0)
        report = reports[-1]
        values = {kv.key: kv.value for kv in report.values}
        assert report.level == b"\x01" and "monitoring process ended" in report.message, \
            report.message
        assert "exit code -9" in report.message
        # the report was made a moment ago: it counts at most what has been handed since
        # the kill, and the cycles handed before it are counted
        lost = int(values["monitoring_dropped"])
        assert 300 < lost <= monitor.handed - monitor.ring.published - monitor.ring.dropped


def test_interlocks_trip_from_inside_the_loop(ros_domain):
    """A broken pressure line (NaN), then on a new run a tracking error, trip in the loop;
    the valve gets zero current on the trip's own cycle."""
    # a stall of the loaded machine must not trip stale data first (its own tests)
    with _rig(ros_domain, "-p", "limits.stale_periods:=1000") as (
            bridge, controller, executor, virtual):
        _running(bridge, controller, executor)
        virtual.cable_break.add("p_b")
        assert spin_until(executor, lambda: controller.core.state == "FAULT", 5.0)
        assert "p_b" in controller.core.fault_cause, controller.core.fault_cause
        assert controller.core.status_values()["cause"] == CAUSE_CODES["bad_input"]
        assert spin_until(executor, lambda: bridge.bridge.setpoint == 0, 1.0), \
            bridge.bridge.setpoint
    with _rig(ros_domain, "-p", "limits.tracking_error_max:=1e-6") as (
            bridge, controller, executor, _):
        assert spin_until(executor, lambda: controller.core.state == "FAULT", 30.0)
        assert controller.core.status_values()["cause"] == CAUSE_CODES["tracking_error"], \
            controller.core.fault_cause
        assert spin_until(executor, lambda: bridge.bridge.setpoint == 0, 1.0)


def test_sensors_that_stop_trip_the_loop_as_stale_data(ros_domain):
    """The devices stop answering the SYNC (their thread blocked): no sample reaches the
    loop, and the controller's stale check trips it from the executor."""
    from sensor_msgs.msg import JointState

    from ehydraulic_control.controller.supervisor import STATE_CODES

    # the bridge's own command timeout far off: the zero set-point is the trip's
    with _rig(ros_domain, "-p", "command_timeout_s:=30.0") as (
            bridge, controller, executor, virtual):
        events: list[dict[str, float]] = []  # statuses between cycles (no x_d)
        bridge.create_subscription(JointState, "/controller/status", lambda m: (
            None if "x_d" in m.name else events.append(dict(zip(m.name, m.position,
                                                                strict=True)))), 100)
        _running(bridge, controller, executor)
        with virtual._lock:  # the devices' SYNC handler waits: no TPDO goes out
            can = bridge.bridge  # a set-point that is not zero: no cycle overwrites it now
            assert can.command(can.devices.valve.rated_current / 2) and can.setpoint != 0
            assert spin_until(executor, lambda: controller.core.state == "FAULT", 5.0)
            # announced at once: the valve gets 0 A from the controller, not a watchdog
            assert spin_until(executor, lambda: bridge.bridge.setpoint == 0, 1.0), \
                bridge.bridge.setpoint
            assert not bridge.bridge.timed_out
        assert controller.core.status_values()["cause"] == CAUSE_CODES["stale_data"], \
            controller.core.fault_cause
        # and announced on /controller/status, with the cause, as the node does off the loop
        assert spin_until(executor, lambda: any(
            e["state"] == STATE_CODES["FAULT"] and e["cause"] == CAUSE_CODES["stale_data"]
            and e["i_v"] == 0.0 for e in events), 5.0), events[-3:]


def test_a_bus_error_reopens_the_bus_under_the_loop(ros_domain):
    """ENOBUFS on every send: the bridge reopens with back-off; the loop's samples stop,
    the controller trips as stale, and after the valve's reset the samples flow again."""
    from std_srvs.srv import Trigger

    # the valve's SYNC watch at 100 ms: the outage (two failed reopens) is longer
    with _rig(ros_domain, sync_loss_periods=100.0) as (bridge, controller, executor, _):
        _running(bridge, controller, executor)
        can_bridge = bridge.bridge
        break_bus(can_bridge, failed_opens=2)
        assert spin_until(executor, lambda: can_bridge.last_bus_error != "", 2.0)
        assert spin_until(executor, lambda: controller.core.state == "FAULT", 5.0)
        assert controller.core.status_values()["cause"] == CAUSE_CODES["stale_data"]
        assert spin_until(executor, lambda: "FAULT_DISABLED" in can_bridge.fault, 10.0), \
            can_bridge.fault
        response = bridge._on_reset(Trigger.Request(), Trigger.Response())
        assert response.success, response.message
        samples = can_bridge.counters.samples
        assert spin_until(executor, lambda: can_bridge.counters.samples > samples + 20, 5.0)
        cycles = controller.loop.cycles
        assert spin_until(executor, lambda: controller.loop.cycles > cycles + 20, 5.0)


@pytest.mark.parametrize(("params", "refused"), [
    (("-p", "loop_cpus:=[63]"), "cpus_loop"),
])
def test_an_os_refusal_is_reported_and_the_loop_runs_on(ros_domain, params, refused):
    """A CPU that is not there: /diagnostics names the refusal (WARN), the loop runs."""
    with _rig(ros_domain, *params) as (bridge, controller, executor, _):
        _running(bridge, controller, executor)
        assert controller.timing.refused.get(refused, "").startswith("refused:"), \
            controller.timing.report
        cycles = controller.loop.cycles
        assert spin_until(executor, lambda: controller.loop.cycles > cycles + 100, 5.0)


def test_loop_kernel_auto_names_why_a_bus_runs_the_python_loop(ros_domain):
    """python-can's virtual bus has no socket the kernel can speak: auto runs the Python
    loop and says why; compiled asked for there refuses to start, in one line."""
    import rclpy

    from ehydraulic_control.ros.rig_node import make_nodes

    with _rig(ros_domain) as (_, controller, _, _):
        assert controller.loop.kind == "python"
        assert "not interface virtual" in controller.loop_note, controller.loop_note
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain, args=[
        "--ros-args", "-p", "interface:=virtual", "-p", "loop_kernel:=compiled",
        "-p", "structure:=pid"])
    try:
        with pytest.raises(SystemExit) as stop:
            make_nodes(context=context)
        assert str(stop.value) == ("controller: loop_kernel = compiled: the compiled rig "
                                   "cycle speaks socketcan or udp_frames, not interface "
                                   "virtual"), stop.value
    finally:
        rclpy.shutdown(context=context)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain, args=[
        "--ros-args", "-p", "interface:=virtual", "-p", "loop_front_action:=stop"])
    try:  # checked whichever loop would run
        with pytest.raises(SystemExit) as stop:
            make_nodes(context=context)
        assert str(stop.value) == ("controller: loop_front_action = 'stop' must be one of "
                                   "('hold', 'disable')"), stop.value
    finally:
        rclpy.shutdown(context=context)


def test_the_sync_period_owns_the_cycle_rate(ros_domain):
    """A controller rate other than the bridge's SYNC: configure fails naming both, and a
    live set of another rate is refused once the loop is bound."""
    from rclpy.parameter import Parameter

    with _rig(ros_domain, "-p", "controller:control_rate_hz:=500.0") as (
            bridge, controller, executor, _):
        assert spin_until(executor, lambda: "differs from the bridge's SYNC" in
                          bridge.problem, 10.0), bridge.problem
        assert "control_rate_hz = 500 Hz differs from the bridge's SYNC at 1000 Hz" in \
            bridge.problem
    with _rig(ros_domain) as (bridge, controller, executor, _):
        _running(bridge, controller, executor)
        result = controller.set_parameters([Parameter("control_rate_hz", value=2000.0)])[0]
        assert not result.successful and "differs from the bridge's SYNC" in result.reason
