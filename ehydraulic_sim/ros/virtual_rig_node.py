"""The ``virtual_rig`` executable: the simulated rig as CANopen devices on a python-can bus.

A CiA 408 valve amplifier and a CiA 401 input module (:class:`virtual_devices.VirtualDevices`)
with the plant behind them, so that controller ↔ can_bridge ↔ CAN ↔ virtual_rig
runs with no hardware. It publishes no measurement topics (the bridge does);
its parameters inject faults live and /diagnostics reports its state.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from ehydraulic_control.canopen.devices import ConfigError, default_device_file, load_devices
from ehydraulic_control.canopen.master import BusSettings
from ehydraulic_control.core.defaults import DEFAULT_RATE_HZ
from ehydraulic_control.core.rig import RigParameterError, rig_or_default
from ehydraulic_control.ros.io import diagnostic_array, diagnostic_status, run_node
from ehydraulic_control.ros.params import declare, install_int_to_double
from ehydraulic_sim.ros.realism import declare_realism, plant_options, sensor_options
from ehydraulic_sim.simulator import PlantSimulator
from ehydraulic_sim.virtual_devices import VirtualDevices

__all__ = ["VirtualRigNode", "main"]

CHANNELS = ("none", "piston", "p_b", "p_t")
DEVICES = ("none", "valve", "io", "encoder")


class VirtualRigNode(Node):
    """Simulated CANopen rig (module docstring)."""

    def __init__(self) -> None:
        super().__init__("virtual_rig")
        install_int_to_double(self)
        interface = declare(self, "interface", "udp_multicast", "python-can interface.",
                            read_only=True)
        channel = declare(self, "channel", "239.74.163.2", "python-can channel.",
                          read_only=True)
        device_file = declare(self, "device_file", "", "Device file; empty = packaged.",
                              read_only=True)
        rig_file = declare(self, "rig_file", "", "Rig params file; empty = packaged.",
                           read_only=True)
        rate = declare(self, "control_rate_hz", DEFAULT_RATE_HZ,
                       "SYNC rate the plant steps at [Hz].", low=1.0, high=10000.0,
                       read_only=True)
        fifo = declare(self, "answer_fifo_priority", 0, "SCHED_FIFO priority of the compiled "
                       "SYNC answer's thread (udp_frames), 1–98; 0: off.", low=0, high=98,
                       read_only=True)
        sync_loss = declare(self, "sync_loss_periods", 10.0, "The valve's fault reaction "
                            "after no SYNC for this many periods of 0x1006 [1].", low=1.0,
                            high=1e6, read_only=True)
        declare(self, "fault.heartbeat_stop", False, "The valve stops its heartbeat.")
        declare(self, "fault.emcy_code", 0, "Nonzero: the valve sends this EMCY code and "
                "starts its fault reaction.", low=0, high=0xFFFF)
        declare(self, "fault.cable_break", "none", "A sensor line broken (an analogue "
                "channel reads 0 mA).", choices=CHANNELS)
        declare(self, "fault.device_reset", "none", "This device resets now: it forgets "
                "its set-up and boots again.", choices=DEVICES)
        declare(self, "fault.garbage", False, "Unknown and wrong-length frames every SYNC.")
        # the plant's and sensors' realism, set at start: the compiled SYNC answer holds
        # the plant's arrays from its first SYNC on
        declare_realism(self, read_only=True)
        try:
            devices = load_devices(device_file or default_device_file())
            rig = rig_or_default(rig_file)
            value = lambda name: self.get_parameter(name).value  # noqa: E731
            sim = PlantSimulator(rig, 1.0 / rate, options=plant_options(value),
                                 sensor_options=sensor_options(value))
        except (ConfigError, RigParameterError, ValueError) as exc:
            raise SystemExit(f"virtual_rig: {exc}") from None
        self.devices = VirtualDevices(devices, BusSettings(interface=interface,
                                                           channel=channel),
                                      sim, sync_loss, fifo_priority=fifo)
        try:
            self.devices.open()
        except Exception as exc:
            raise SystemExit(f"virtual_rig: cannot open {interface}:{channel}: {exc}") \
                from None
        self.add_on_set_parameters_callback(self._on_parameters)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(f"virtual_rig on {interface}:{channel}: valve node "
                               f"{devices.valve.node_id}, io node {devices.io.node_id}")

    def _on_parameters(self, parameters) -> SetParametersResult:
        for p in parameters:
            if p.name == "fault.heartbeat_stop":
                self.devices.stop_heartbeat(bool(p.value))
            elif p.name == "fault.emcy_code" and p.value:
                self.devices.emcy(int(p.value))
            elif p.name == "fault.cable_break":
                if p.value not in CHANNELS:
                    return SetParametersResult(successful=False,
                                               reason=f"fault.cable_break must be one of "
                                                      f"{CHANNELS}")
                self.devices.cable_break = set() if p.value == "none" else {p.value}
            elif p.name == "fault.device_reset" and p.value != "none":
                try:
                    self.devices.reset_device(str(p.value))
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
            elif p.name == "fault.garbage":
                self.devices.garbage = bool(p.value)
        return SetParametersResult(successful=True)

    def _publish_diagnostics(self) -> None:
        r = self.devices
        faults = [n for n, on in (("heartbeat_stop", r.heartbeat_stopped),
                                  ("garbage", r.garbage)) if on] + \
            [f"cable_break {c}" for c in sorted(r.cable_break)]
        values = {"compiled_answer": str(r.compiled), "answer_fifo": r.fifo,
                  "valve_state": r.valve_sm.state, "setpoint": r.setpoint,
                  "spool_command_A": r.command, "x_p": float(r.sim.state[0]), **r.counters,
                  "master_loss": r.master_loss or "none", "faults": ", ".join(faults) or "none"}
        level = "WARN" if faults or r.valve_sm.state.startswith("FAULT") else "OK"
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), [
            diagnostic_status("virtual_rig", level, f"valve {r.valve_sm.state}", values)]))

    def destroy_node(self) -> None:
        self.devices.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run ehydraulic_control virtual_rig``."""
    run_node(VirtualRigNode, args, executor="single")  # its work is on the CAN thread


if __name__ == "__main__":
    main()
