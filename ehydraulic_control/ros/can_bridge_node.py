"""The ``can_bridge`` node: the real rig over CANopen, behind the same topics as plant_sim.

A managed (rclpy.lifecycle) node. configure: load and check the device file
(its errors fail the transition, naming the entry), open the python-can bus
and check each device's identity (0x1000, 0x1018; a mismatch fails the
transition, naming the node). activate: SDO set-up, PDO mappings, NMT
start, the bridge's heartbeat, SYNC at the control rate, and the valve
DISABLED → HOLD → ACTIVE, each step confirmed (:class:`canopen.master.CanBridge`).
deactivate and shutdown: set-point 0 and DISABLED on the bus before the
SYNC stops and the bus closes. ``sync_mode: lockstep`` (a simulated rig
only) waits for each sample's answer before the next SYNC and publishes
/clock with the sample stamps (run the controller with use_sim_time).
``~/reset`` (std_srvs/Trigger) takes the valve out of its fault state
and back to ACTIVE, and answers once the valve has confirmed it (or why
not); a device that was reset needs deactivate and activate instead. Bus errors are
reported and the bus reopened with back-off (0.1 s doubling to 5 s).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ehydraulic_control.canopen.devices import ConfigError, default_device_file, load_devices
from ehydraulic_control.canopen.master import SYNC_MODES, BusSettings, CanBridge
from ehydraulic_control.canopen.process_data import Sample
from ehydraulic_control.core.defaults import DEFAULT_RATE_HZ
from ehydraulic_control.data.topics import (
    APPLIED,
    APPLIED_NAMES,
    JOINT_STATES,
    PRESSURES,
    SERVOVALVE,
)
from ehydraulic_control.ros.io import (
    CYCLE_HISTORY,
    JointStateBytes,
    MessageError,
    diagnostic_array,
    diagnostic_status,
    durations_ms,
    parse_current,
    run_node,
    stamp_to_ns,
    time_from_ns,
)
from ehydraulic_control.ros.params import declare, install_int_to_double

__all__ = ["CanBridgeNode", "main"]

RESEND_S = 0.5  # lockstep: a sample unanswered this long is published again [s]
STRANDED_S = 0.05  # a sample queued this long missed its wake: the check publishes it [s]


class CanBridgeNode(LifecycleNode):
    """CANopen master node (module docstring)."""

    def __init__(self, loop_bind: Callable[[CanBridge], None] | None = None,
                 thread_setup: Callable[[str], object] | None = None,
                 **node_kwargs) -> None:
        """``loop_bind``: rig_controller's loop (:class:`cycle.loops.RigLoopPort` ``.bind``),
        given each new bridge before its bus opens: it takes the samples in the CAN thread
        (or runs the compiled cycle) instead of this node's executor; the measurements
        are then published through :meth:`publish_sample` or by its monitoring process.
        ``thread_setup``: run by the SYNC thread as it starts (the loop's priority, CPUs)."""
        super().__init__("can_bridge", **node_kwargs)  # e.g. context= in tests
        self._loop_bind = loop_bind
        self._thread_setup = thread_setup
        # False when another process publishes the measurements (rig_controller's
        # monitoring process): no publishers of them here
        self.publish_measurements = True
        install_int_to_double(self)
        bus = BusSettings()  # the defaults of the settings the parameters make
        declare(self, "interface", bus.interface, "python-can interface (socketcan on a rig, "
                "udp_multicast or virtual without hardware).", read_only=True)
        declare(self, "channel", bus.channel, "python-can channel (can0; a multicast group for "
                "udp_multicast).", read_only=True)
        declare(self, "bitrate", bus.bitrate, "Bit rate for interfaces that take one [bit/s].",
                low=10_000, high=8_000_000, read_only=True)
        declare(self, "device_file", "", "Device file (YAML + EDS); empty = packaged "
                "config/can_devices.yaml.", read_only=True)
        declare(self, "control_rate_hz", DEFAULT_RATE_HZ, "SYNC rate [Hz].", low=1.0, high=10000.0,
                read_only=True)
        declare(self, "command_timeout_s", bus.command_timeout_s, "No command for this "
                "long: set-point 0 and HOLD [s].", low=0.001, high=60.0, read_only=True)
        declare(self, "sync_mode", bus.sync_mode, "periodic: SYNC every period (a rig); "
                "lockstep: the next SYNC once the last sample is answered (a simulated rig "
                "locked to the SYNC, virtual_rig).", choices=SYNC_MODES, read_only=True)
        declare(self, "lockstep_timeout_s", bus.lockstep_timeout_s, "lockstep: longest "
                "wait for the answering command before the next SYNC [s].", low=0.001,
                high=60.0, read_only=True)
        declare(self, "lockstep_min_subscribers", 1, "lockstep: subscribers of joint_states "
                "to wait for before the first SYNC (2 = controller and recorder).", low=0,
                high=100, read_only=True)
        declare(self, "sdo_timeout_s", 0.5, "SDO answer timeout at configure and activate "
                "[s].", low=0.01, high=10.0, read_only=True)
        declare(self, "state_timeout_s", bus.state_timeout_s, "Longest wait for the "
                "valve to confirm a requested state in its status word [s].", low=0.005, high=10.0,
                read_only=True)
        self.bridge: CanBridge | None = None
        self._retry = False  # the last configure failed for a device that did not answer
        self.problem = ""
        self._backoff = 0.1
        self._reopen_at = math.inf
        self._resume = False
        self._pub_joints = self._pub_press = self._pub_clock = None
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._pub_applied = self.create_publisher(JointState, APPLIED, CYCLE_HISTORY)
        self._samples: deque[tuple[Sample, float]] = deque(maxlen=100)  # and when queued
        self._pressures_bytes = JointStateBytes(("p_b", "p_t"), "effort")
        self._joints_bytes = JointStateBytes(("piston",), "position")
        self._applied_bytes = JointStateBytes(APPLIED_NAMES)
        # lockstep: the last sample published, when; how often one went out again
        self._last_sample: tuple[Sample, float] | None = None
        self.resent = 0
        self.wakes_missed = 0  # samples the check published: their wake did not come
        self._wake = self.create_guard_condition(self._publish_samples)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_timer(1.0, self._publish_diagnostics)
        if declare(self, "autostart", False, "Configure and activate at start (without a "
                   "lifecycle manager).", read_only=True):
            self._autostart = self.create_timer(0.2, self._on_autostart)

    def _on_autostart(self) -> None:
        """Configure, then activate; devices that boot after the master: retry each second."""
        if self.bridge is None:
            self.trigger_configure()
        if self.bridge is None:
            if self._retry:  # the devices did not answer yet: they may boot after us
                self.get_logger().warning("autostart: configure failed, retrying in 1 s")
                self._autostart.timer_period_ns = 1_000_000_000
            else:  # a configuration error: no retry
                self.destroy_timer(self._autostart)
            return
        self.trigger_activate()
        if self.bridge.running:
            self.destroy_timer(self._autostart)
        else:
            self.get_logger().warning("autostart: activate failed, retrying in 1 s")
            self._autostart.timer_period_ns = 1_000_000_000

    # ------------------------------------------------------------ lifecycle

    def _failed(self, what: str, exc: Exception) -> TransitionCallbackReturn:
        self.problem = f"{what} failed: {exc}"
        self.get_logger().error(self.problem)
        return TransitionCallbackReturn.FAILURE

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            devices = load_devices(self.get_parameter("device_file").value
                                   or default_device_file())
            bus = self._bus_settings()
            # refuses a cycle whose frames would overrun the bus, with the load
            bridge = CanBridge(devices, bus, self._on_sample)
            if self._loop_bind is not None:
                self._loop_bind(bridge)
        except ValueError as exc:  # a ConfigError, or a bad bus setting
            return self._failed("configure", exc)
        self.bridge = bridge
        self.bridge.thread_setup = self._thread_setup
        self._retry = False
        try:
            self.bridge.open()
            self.bridge.identify(self.get_parameter("sdo_timeout_s").value)
        except (ConnectionError, ConfigError) as exc:
            self._retry = isinstance(exc, ConnectionError)
            self.bridge.close()
            self.bridge = None
            return self._failed("configure", exc)
        if self.publish_measurements:
            self._pub_joints = self.create_publisher(JointState, JOINT_STATES, CYCLE_HISTORY)
            self._pub_press = self.create_publisher(JointState, PRESSURES, CYCLE_HISTORY)
        if bus.sync_mode == "lockstep":  # simulated time, as plant_sim in lockstep
            self._pub_clock = self.create_publisher(Clock, "/clock", 10)
            wanted = self.get_parameter("lockstep_min_subscribers").value
            joints, pressures = self._pub_joints, self._pub_press
            if joints is None:  # published elsewhere: the graph's count
                def subscribers(topic: str) -> int:
                    return self.count_subscribers(topic)
            else:  # matched to our own publishers
                def subscribers(topic: str) -> int:
                    return (joints if topic == JOINT_STATES else
                            pressures).get_subscription_count()
            # the first SYNC once the controller hears both topics and the bridge hears it
            # (as plant_sim's lockstep): the controller answers the run's first sample
            self.bridge.ready = lambda: (
                subscribers(JOINT_STATES) >= wanted
                and subscribers(PRESSURES) >= min(wanted, 1)
                and self.count_publishers(SERVOVALVE) >= min(wanted, 1))
        if self._loop_bind is None:  # rig_controller: the loop commands, not a topic
            self._sub = self.create_subscription(JointState, SERVOVALVE,
                                                 self._on_command, 10)
            self._command_topic = self._sub.topic_name  # resolved once, for messages
        self._timer = self.create_timer(0.01, self._on_check)
        self.problem = ""
        self.get_logger().info(f"configured: {bus.interface}:{bus.channel}, valve node "
                               f"{devices.valve.node_id}, io node {devices.io.node_id}")
        return TransitionCallbackReturn.SUCCESS

    def _bus_settings(self) -> BusSettings:
        return BusSettings(
            interface=self.get_parameter("interface").value,
            channel=self.get_parameter("channel").value,
            bitrate=self.get_parameter("bitrate").value,
            sync_period_s=1.0 / self.get_parameter("control_rate_hz").value,
            command_timeout_s=self.get_parameter("command_timeout_s").value,
            sync_mode=self.get_parameter("sync_mode").value,
            lockstep_timeout_s=self.get_parameter("lockstep_timeout_s").value,
            state_timeout_s=self.get_parameter("state_timeout_s").value)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.bridge.start(self.get_parameter("sdo_timeout_s").value)
        except (ConnectionError, ConfigError) as exc:
            return self._failed("activate", exc)
        self.get_logger().info(f"active: SYNC running ({self.bridge.bus_settings.sync_mode});"
                               f" the valve goes DISABLED → HOLD → ACTIVE, each confirmed")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.bridge is not None:
            self.bridge.stop()
        self.get_logger().info("inactive: set-point 0, valve DISABLED, SYNC stopped")
        return super().on_deactivate(state)

    def _teardown(self) -> None:
        if self.bridge is not None:
            self.bridge.stop()
            self.bridge.close()
            self.bridge = None
        for name in ("_sub", "_timer"):
            entity = getattr(self, name, None)
            if entity is not None:
                (self.destroy_subscription if name == "_sub" else self.destroy_timer)(entity)
                setattr(self, name, None)
        for pub in (self._pub_joints, self._pub_press, self._pub_clock):
            if pub is not None:
                self.destroy_publisher(pub)
        self._pub_joints = self._pub_press = self._pub_clock = None

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self) -> None:
        self._teardown()  # SIGINT/SIGTERM: zero and disable before the bus closes
        super().destroy_node()

    # ------------------------------------------------------------ data

    def _on_sample(self, sample: Sample) -> None:
        """From the CAN thread: hand the sample to the executor (a guard condition)."""
        self._samples.append((sample, time.monotonic()))
        self._wake.trigger()

    def _publish_samples(self) -> None:
        """In the executor: publish what the CAN thread received (invalid channels NaN)."""
        for _ in range(len(self._samples)):  # what is there now: services get their turn
            sample, _ = self._samples.popleft()
            self.publish_sample(sample.stamp_ns, sample.x_p, sample.p_b, sample.p_t)
            self._last_sample = (sample, time.monotonic())
            if sample.problems:
                self.problem = "; ".join(sample.problems)

    def bind_loop(self, loop_bind: Callable[[CanBridge], None],
                  thread_setup: Callable[[str], object] | None = None) -> None:
        """rig_controller's loop takes each bridge configured from now (``loop_bind``;
        ``thread_setup`` as the constructor's)."""
        self._loop_bind = loop_bind
        self._thread_setup = thread_setup

    @property
    def lockstep(self) -> bool:
        """Configured in lockstep: each sample's stamp goes out on /clock."""
        return self._pub_clock is not None

    def publish_sample(self, stamp_ns: int, x_p: float, p_b: float, p_t: float) -> None:
        """The measurement topics (and /clock in lockstep) of one sample."""
        if self._pub_clock is not None:
            self._pub_clock.publish(Clock(clock=time_from_ns(stamp_ns)))
        if self._pub_joints is None:
            return
        self._pub_press.publish(self._pressures_bytes(stamp_ns, (p_b, p_t)))
        self._pub_joints.publish(self._joints_bytes(stamp_ns, (x_p,)))

    def _on_command(self, msg: JointState) -> None:
        if self.bridge is None or not self.bridge.running:
            return
        try:
            i_v = parse_current(msg, self._command_topic)
        except MessageError as exc:
            self.problem = str(exc)
            return
        if not math.isfinite(i_v):
            self.problem = f"non-finite command {i_v}: set-point 0"
            i_v = 0.0
        # the controller copies the stamp of the sample it answers
        if self.bridge.command(i_v, stamp_to_ns(msg.header.stamp)) and \
                (delay := self.bridge.applied_delay) is not None:
            # which SYNC takes it: the controller measures its loop's delay from this
            self._pub_applied.publish(self._applied_bytes(
                stamp_to_ns(msg.header.stamp),
                (i_v, delay * self.bridge.bus_settings.sync_period_s)))

    def _on_check(self) -> None:
        bridge = self.bridge
        if bridge is None:
            return
        for event in bridge.check():
            self.get_logger().error(event)
        self._publish_stranded()
        self._resend_unanswered(bridge)
        if bridge.last_bus_error and self._reopen_at == math.inf:
            self.get_logger().error(f"bus error: {bridge.last_bus_error}; reopening in "
                                    f"{self._backoff:.1f} s")
            self._reopen_at = time.monotonic() + self._backoff
            self._resume = bridge.running  # running again once the bus is back
        if time.monotonic() >= self._reopen_at:
            self._reopen(bridge)

    def _publish_stranded(self) -> None:
        """Samples queued longer than STRANDED_S: their guard-condition wake did not bring
        them out, so the check (every 10 ms) publishes them, and counts them.

        A guard condition's wake can be lost under load: the sample is formed (counted,
        both TPDOs in) and never published, while the check's timer resends the last
        sample, answered already, and a lockstep chain would wait for ever
        (docs/testing.md).
        """
        if self._samples and time.monotonic() - self._samples[0][1] > STRANDED_S:
            self.wakes_missed += len(self._samples)
            self._publish_samples()

    def _resend_unanswered(self, bridge: CanBridge) -> None:
        """Lockstep: a sample unanswered for RESEND_S goes out again, with its stamp.

        A message published before the controller's writer has matched this
        node's reader is lost (volatile durability), and so is a measurement the
        controller's reader had not matched yet: the chain would wait out
        ``lockstep_timeout_s``. The controller answers a stamp it has answered
        already with the same command, so that a sample that did arrive is not
        stepped twice.
        """
        last = self._last_sample
        if bridge.bus_settings.sync_mode != "lockstep" or last is None or \
                not bridge.unanswered or time.monotonic() - last[1] < RESEND_S:
            return
        sample = last[0]
        if sample.stamp_ns < bridge.start_ns:  # the last run's: this one's is on its way
            return
        self.publish_sample(sample.stamp_ns, sample.x_p, sample.p_b, sample.p_t)
        self._last_sample = (sample, time.monotonic())
        self.resent += 1

    def _reopen(self, bridge: CanBridge) -> None:
        bridge.stop()
        bridge.close()
        try:
            bridge.open()
            if self._resume:
                bridge.start(self.get_parameter("sdo_timeout_s").value)
            bridge.last_bus_error = ""
            self._backoff = 0.1
            self._reopen_at = math.inf
            self.get_logger().info("bus reopened")
        except (ConnectionError, ConfigError) as exc:
            self._backoff = min(5.0, self._backoff * 2.0)
            self._reopen_at = time.monotonic() + self._backoff
            self.problem = f"reconnect failed: {exc}; next try in {self._backoff:.1f} s"
            self.get_logger().error(self.problem)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        if self.bridge is None:
            response.success, response.message = False, "not configured"
        else:
            ok, message = self.bridge.reset()
            if ok:  # the valve confirms each step at a SYNC: a few periods
                steps = message
                timeout = 4 * self.bridge.bus_settings.state_timeout_s
                if not self.bridge.wait_sequence(timeout):
                    ok, message = False, f"reset ({steps}) not done within {timeout:.1f} s"
                else:
                    ok = not self.bridge.fault
                    message = f"{self.bridge.last_sequence} ({steps})" if ok else \
                        self.bridge.last_sequence
            # one call site per severity: rclpy refuses a second severity at the same line
            if ok:
                self.get_logger().info(f"reset: {message}")
            else:
                self.get_logger().error(f"reset: {message}")
            response.success, response.message = ok, message
        return response

    def _publish_diagnostics(self) -> None:
        bridge = self.bridge
        if bridge is None:
            level = "ERROR" if self.problem else "OK"
            message = self.problem or "unconfigured"
            values: dict[str, object] = {}
        else:
            counts = bridge.counter_values()
            values = {"valve_state": bridge.valve_state, "running": bridge.running,
                      "valve_active": bridge.active, "status_word": f"{bridge.status_word:#06x}",
                      "full_scale": bridge.full_scale,
                      "setpoint": bridge.setpoint, "spool_actual_A": bridge.spool_actual,
                      **counts, "resent": self.resent, "wakes_missed": self.wakes_missed,
                      "last_miss": bridge.last_miss,
                      # the cycle's frames, worst case, on the configured bitrate
                      "bus_load": f"{bridge.bus_load.load:.3f}",
                      "bus_ceiling_hz": f"{bridge.bus_load.ceiling_hz:.0f}"}
            if bridge.fault:
                level, message = "ERROR", bridge.fault
            elif bridge.last_bus_error:
                level, message = "ERROR", f"bus error: {bridge.last_bus_error}"
            elif self.problem or counts["clamped"]:
                level = "WARN"
                message = self.problem or f"{counts['clamped']} set-points clamped to ±100 %"
            else:
                level, message = "OK", "running" if bridge.running else "inactive"
            # sample passed on → the command answering it, since the last report
            values |= durations_ms("round_trip", bridge.round_trips)
            if counts["unknown_frames"] or counts["wrong_length"]:
                values["ignored_frames"] = counts["unknown_frames"] + counts["wrong_length"]
        self._pub_diag.publish(diagnostic_array(
            self.get_clock().now().to_msg(), [diagnostic_status("can_bridge", level, message,
                                                                values)]))
        self.problem = ""


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run ehydraulic_control can_bridge``."""
    # The CAN thread wakes the executor through a guard condition, which the
    # EventsExecutor of Jazzy does not support: the bridge keeps the standard one.
    run_node(CanBridgeNode, args, executor="single")


if __name__ == "__main__":
    main()
