"""The ``plant_sim`` node: the simulated rig behind the topic contract.

Publishes /ehydraulic/pressures and /ehydraulic/joint_states every period,
applies /ehydraulic/servovalve_current by zero-order hold, and says on
/ehydraulic/servovalve_applied, every period, which command it held from
that period's start and how long after its measurement.

``mode: realtime`` follows the wall clock, its stamps on the period grid. At
each period boundary, as a device at a SYNC, it publishes the measurement and
latches the newest command that has arrived: that command is held from this
boundary to the next, as a synchronous RPDO is. The boundaries run in a thread of
their own, which sleeps to each one and takes the commands from a reader no
executor spins (on a hidden node, ``_plant_sim_commands``): the executor serves the
services, parameters and /diagnostics only, so that nothing it does at a node's
joining or leaving can delay a boundary. A controller that answers
within the period has exactly one sample of delay; one answered later is a
late command (counted on /diagnostics), and the previous one is held
meanwhile. ``mode: lockstep`` drives simulated time (and /clock): it
advances one period only when the command answering the last measurement
(same header.stamp) has arrived, or after ``lockstep_timeout_s``, and
applies it from that measurement's instant: no delay.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import replace

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ehydraulic_control.core.defaults import DEFAULT_FIFO_PRIORITY, DEFAULT_RATE_HZ
from ehydraulic_control.core.integrator import INTEGRATORS, PlantOptions
from ehydraulic_control.core.rig import RigParameterError, rig_or_default
from ehydraulic_control.data.topics import (
    APPLIED,
    APPLIED_NAMES,
    JOINT_STATES,
    PRESSURES,
    SERVOVALVE,
)
from ehydraulic_control.ros.io import (
    CYCLE_HISTORY,
    LOOP_EXECUTOR,
    JointStateBytes,
    MessageError,
    diagnostic_array,
    diagnostic_status,
    durations_ms,
    joint_state,
    loop_qos,
    parse_current,
    realtime_process,
    run_node,
    stamp_to_ns,
    take_waiting,
    time_from_ns,
)
from ehydraulic_control.ros.params import declare, install_int_to_double
from ehydraulic_sim.ros.realism import (
    PLANT_PREFIX,
    SENSOR_PREFIX,
    check_one,
    declare_realism,
    plant_options,
    sensor_options,
)
from ehydraulic_sim.sensors import POSITION_FAULTS, PRESSURE_FAULTS, SensorOptions
from ehydraulic_sim.simulator import COMMAND_POLICIES, PlantSimulator

__all__ = ["PlantSimNode", "main"]

MODES = ("realtime", "lockstep")
#: the boundaries' thread wakes this long after a boundary, so that the boundary is due
#: by the time it looks (a sleep never ends early, but the float sum may round)
BOUNDARY_MARGIN_S = 20e-6


class PlantSimNode(Node):
    """Simulated servo-hydraulic rig (see module docstring)."""

    def __init__(self) -> None:
        super().__init__("plant_sim")
        install_int_to_double(self)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        rig_file = declare(self, "rig_file", "", "Rig params file; empty = packaged default.",
                           read_only=True)
        self.rate = declare(self, "publish_rate_hz", DEFAULT_RATE_HZ, "Measurement rate [Hz].",
                            low=1.0, high=100000.0, read_only=True)
        self.mode = declare(self, "mode", "realtime", "Time base.", choices=MODES,
                            read_only=True)
        integrator = declare(self, "integrator", "rk4", "The plant's integrator: rk4 (100 us "
                             "steps, the reference) or regime (longer steps where the "
                             "friction allows).", choices=INTEGRATORS, read_only=True)
        self.lockstep_timeout = declare(
            self, "lockstep_timeout_s", 0.5,
            "Lockstep: wall time to wait for the answering command before holding the "
            "last one and counting a miss [s].", low=0.001, high=60.0)
        self.min_subscribers = declare(
            self, "lockstep_min_subscribers", 1,
            "Lockstep: subscribers of joint_states to wait for before the first sample "
            "(2 = the controller and a recorder).", low=1, high=100)
        initial_position = declare(self, "initial_position", 0.0,
                                   "Initial piston position, at rest [m].", low=-1.0, high=1.0)
        self.publish_velocity = declare(self, "publish_velocity", True,
                                        "Publish the piston velocity with the position.")
        self.command_timeout = declare(
            self, "command_timeout_s", 0.1,
            "Watchdog: no valid command for this long (wall time) -> zero current [s].",
            low=0.001, high=60.0)
        command_limit = declare(self, "command_limit_a", 0.02,
                                "Hard bound on the command; beyond it a command is refused [A].",
                                low=0.0, high=10.0)
        policy = declare(self, "command_policy", "hold_last",
                         "What replaces a refused command.", choices=COMMAND_POLICIES)
        declare_realism(self)
        declare(self, "fault.position", "none", "Position sensor fault.",
                choices=POSITION_FAULTS)
        declare(self, "fault.pressure", "none", "Pressure sensor fault.",
                choices=PRESSURE_FAULTS)
        declare(self, "fault.supply_loss", False, "Supply pressure lost (p_S falls to p_R).")
        declare(self, "fault.valve_stuck", False, "Servovalve spool stuck where it is.")
        self.diagnostics_period = declare(self, "diagnostics_period_s", 1.0,
                                          "Period of /diagnostics [s].", low=0.01, high=60.0)
        fifo_priority = declare(
            self, "fifo_priority", DEFAULT_FIFO_PRIORITY, "Realtime: SCHED_FIFO priority of "
            "this process's threads (the boundaries, the executor, the DDS transport), "
            "0 = the ordinary policy. Without CAP_SYS_NICE or an rtprio limit it is "
            "refused, said on /diagnostics, and the node runs on.", low=0, high=98,
            read_only=True)

        try:
            rig = rig_or_default(rig_file)
            self.sim = PlantSimulator(rig, 1.0 / self.rate, options=self._plant_options(),
                                      sensor_options=self._sensor_options(),
                                      initial_position=initial_position,
                                      command_limit=command_limit, command_policy=policy,
                                      integrator=integrator)
        except (RigParameterError, ValueError) as exc:  # PlantOptionError among them
            raise SystemExit(f"plant_sim: {exc}") from None
        self.sim.warm_up()
        self._apply_faults()

        self.pub_pressures = self.create_publisher(JointState, PRESSURES, CYCLE_HISTORY)
        self.pub_joints = self.create_publisher(JointState, JOINT_STATES, CYCLE_HISTORY)
        self.pub_clock = self.create_publisher(Clock, "/clock", 10)
        self.pub_applied = self.create_publisher(JointState, APPLIED, CYCLE_HISTORY)
        self._applied_bytes = JointStateBytes(APPLIED_NAMES)  # every period: bytes made once
        from diagnostic_msgs.msg import DiagnosticArray

        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._lock = threading.Lock()  # the boundaries' thread against services, parameters
        self._stop = threading.Event()
        if self.mode == "realtime":
            # only the boundaries' thread takes from this reader: its node is never spun
            self._reader_node = Node("_plant_sim_commands", namespace=self.get_namespace(),
                                     context=self.context)
            self._command_sub = self._reader_node.create_subscription(
                JointState, SERVOVALVE, self._on_command, loop_qos())
        else:
            self._reader_node = None
            self._command_sub = self.create_subscription(JointState, SERVOVALVE,
                                                         self._on_command, loop_qos())
        self._command_topic = self._command_sub.topic_name  # resolved once, for messages
        self.create_service(Trigger, "~/reset", self._on_reset)

        self.command = 0.0
        self.command_stamp_ns: int | None = None  # the measurement the held command answers
        self.last_command_wall = time.monotonic()
        self.watchdog_tripped = False
        self.counters = {"steps": 0, "lockstep_misses": 0, "refused_commands": 0,
                         "malformed_commands": 0, "stale_commands": 0, "late_commands": 0,
                         "polled_commands": 0}
        self.last_problem = ""
        self._pending_ns: int | None = None
        self._pending_since = 0.0
        self._started = False
        # realtime: commands as they came (wall time, value, stamp, valid), latched at the
        # next boundary
        self._arrived: deque[tuple[float, float, int, bool]] = deque()
        self._period_ns = round(1e9 / self.rate)
        self._anchor(0)
        self._rate_window = (time.monotonic(), 0)
        self.step_rate = 0.0
        self.realtime_factor = 0.0
        # realtime: wall time between two measurements going out, per report and over the
        # run (a rig's device does not stall; a gap here is the node's, not the plant's)
        self._publish_gaps: deque[float] = deque(maxlen=100_000)
        self._last_publish_wall: float | None = None
        self.publish_gap_max = 0.0

        self._loop_thread: threading.Thread | None = None
        if self.mode == "lockstep":
            self.create_timer(0.005, self._on_lockstep_timer)
        else:
            self._start_timer = self.create_timer(0.0, self._start_boundaries)
        self.create_timer(self.diagnostics_period, self._publish_diagnostics)
        self._fifo_priority = fifo_priority
        self.fifo = "off (not its own process)"  # until on_own_process
        self.get_logger().info(
            f"plant_sim: {self.mode} at {self.rate:g} Hz, {self.sim.n_sub} RK4 sub-steps")

    def on_own_process(self) -> None:
        """SCHED_FIFO for the whole process (``fifo_priority``), by ``run_node`` once the
        node is made: every thread it made has it, and the boundaries' thread, made at the
        first spin, inherits it. Never for a node made inside another program's process
        (a test's, say), whose threads are not its own. Lockstep has no deadline, and a
        busy loop at SCHED_FIFO would take a core from everything else."""
        self.fifo = (realtime_process(self._fifo_priority) if self.mode == "realtime"
                     else "off (lockstep)")
        if self.fifo.startswith("refused"):
            self.get_logger().warning(f"fifo_priority: {self.fifo}")

    def destroy_node(self) -> None:
        self._stop.set()
        if self._loop_thread is not None:
            self._loop_thread.join(timeout=2.0)
        if self._reader_node is not None:
            self._reader_node.destroy_node()
        super().destroy_node()

    # ------------------------------------------------------------ parameters

    def _plant_options(self, overrides: dict[str, object] | None = None) -> PlantOptions:
        options = plant_options(lambda name: self._param(name, overrides))
        if self._param("fault.supply_loss", overrides):
            options = replace(options, supply_scale=0.0)
        if self._param("fault.valve_stuck", overrides):
            options = replace(options, valve_stuck=True)
        return options

    def _sensor_options(self, overrides: dict[str, object] | None = None) -> SensorOptions:
        return sensor_options(lambda name: self._param(name, overrides))

    def _param(self, name: str, overrides: dict[str, object] | None) -> object:
        if overrides and name in overrides:
            return overrides[name]
        return self.get_parameter(name).value

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        overrides = {p.name: p.value for p in parameters}
        try:
            # while declaring, each value is checked on its own (the rest is not there yet)
            self._check(overrides, partial=not hasattr(self, "sim"))
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _check(self, overrides: dict[str, object], partial: bool) -> None:
        for name, value in overrides.items():
            if name == "mode" and value not in MODES:
                raise ValueError(f"mode = {value!r} must be one of {MODES}")
            if name == "command_policy" and value not in COMMAND_POLICIES:
                raise ValueError(f"command_policy = {value!r} must be one of "
                                 f"{COMMAND_POLICIES}")
            if name == "fault.position" and value not in POSITION_FAULTS:
                raise ValueError(f"fault.position = {value!r} must be one of {POSITION_FAULTS}")
            if name == "fault.pressure" and value not in PRESSURE_FAULTS:
                raise ValueError(f"fault.pressure = {value!r} must be one of {PRESSURE_FAULTS}")
            if name == "publish_rate_hz" and not partial:
                raise ValueError("publish_rate_hz is fixed at start; restart the node")
            if partial:
                check_one(name, value)
        if partial:
            return
        if any(n.startswith(PLANT_PREFIX) or n.startswith("fault.") for n in overrides):
            self._plant_options(overrides)
        if any(n.startswith(SENSOR_PREFIX) for n in overrides):
            self._sensor_options(overrides)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        if not hasattr(self, "sim"):
            return
        with self._lock:
            self._apply_parameters_locked(parameters)

    def _apply_parameters_locked(self, parameters: list[Parameter]) -> None:
        names = {p.name for p in parameters}
        if any(n.startswith(PLANT_PREFIX) or n.startswith("fault.") for n in names):
            self.sim.set_options(self._plant_options())
        if any(n.startswith(SENSOR_PREFIX) for n in names):
            faults = (self.sim.sensors.position_fault, self.sim.sensors.pressure_fault)
            from ehydraulic_sim.sensors import Sensors

            self.sim.sensors = Sensors(self._sensor_options())
            self.sim.sensors.position_fault, self.sim.sensors.pressure_fault = faults
        self._apply_faults()
        for p in parameters:
            if p.name == "command_policy":
                self.sim.command_policy = p.value
            elif p.name == "command_limit_a":
                self.sim.command_limit = p.value
            elif p.name == "lockstep_timeout_s":
                self.lockstep_timeout = p.value
            elif p.name == "command_timeout_s":
                self.command_timeout = p.value
            elif p.name == "publish_velocity":
                self.publish_velocity = p.value
        self.get_logger().info("parameters set: " + ", ".join(
            f"{p.name}={p.value}" for p in parameters))

    def _apply_faults(self) -> None:
        self.sim.sensors.position_fault = self.get_parameter("fault.position").value
        self.sim.sensors.pressure_fault = self.get_parameter("fault.pressure").value

    # ------------------------------------------------------------ commands

    def _on_command(self, msg: JointState) -> None:
        try:
            value = parse_current(msg, self._command_topic)
        except MessageError as exc:
            self.counters["malformed_commands"] += 1
            self.last_problem = str(exc)
            return
        check = self.sim.screen(value)
        if check.problem:
            self.counters["refused_commands"] += 1
            self.last_problem = check.problem
            self.get_logger().error(f"command refused: {check.problem}; applying "
                                    f"{check.applied:.4g} A ({self.sim.command_policy})",
                                    throttle_duration_sec=1.0)
        else:
            self.last_command_wall = time.monotonic()
            self.watchdog_tripped = False
        if self.mode == "realtime":  # applied from the next boundary (_on_realtime_timer)
            self._arrived.append((time.monotonic(), check.applied,
                                  stamp_to_ns(msg.header.stamp), not check.problem))
            return
        self.command = check.applied
        self.command_stamp_ns = stamp_to_ns(msg.header.stamp)
        if self.mode == "lockstep":
            if self._pending_ns is not None and stamp_to_ns(msg.header.stamp) == self._pending_ns:
                self._advance_lockstep()
            else:
                self.counters["stale_commands"] += 1

    def _watchdog(self, wall: float) -> float:
        """The command to hold at the wall time ``wall``, zero when none came within
        ``command_timeout_s`` before it."""
        if self.mode == "realtime" and wall - self.last_command_wall > self.command_timeout:
            if not self.watchdog_tripped:
                self.get_logger().warning(
                    f"no valid command for {self.command_timeout:g} s: valve to zero current")
            self.watchdog_tripped = True
            self.command = 0.0
            self.command_stamp_ns = None
        return self.command

    def _take_arrived(self, boundary_ns: int) -> None:
        """The newest command that has arrived becomes the one held from the boundary
        ``boundary_ns`` on; one that answers a measurement older than the previous
        boundary is late."""
        taken = None
        while self._arrived:
            taken = self._arrived.popleft()
            wall, _, stamp_ns, valid = taken
            if boundary_ns - stamp_ns > self._period_ns * 3 // 2:
                self.counters["late_commands"] += 1
            if valid:  # a refused one holds the policy's value and feeds no watchdog
                self.last_command_wall = max(self.last_command_wall, wall)
                self.watchdog_tripped = False
        if taken is not None:
            _, self.command, self.command_stamp_ns, _ = taken

    def _report_applied(self, boundary_ns: int) -> None:
        """Which command is held from ``boundary_ns`` on, and how long after its sample."""
        if self.command_stamp_ns is None:
            return  # none yet, or the watchdog's zero: no measurement answered
        self.pub_applied.publish(self._applied_bytes(
            self.command_stamp_ns,
            (self.command, (boundary_ns - self.command_stamp_ns) * 1e-9)))

    # ------------------------------------------------------------ stepping

    def _anchor(self, step: int) -> None:
        """Realtime: put boundary ``step`` at now, on the wall and on the node's clock."""
        self._anchor_wall = time.monotonic()
        self._anchor_ns = self.get_clock().now().nanoseconds
        self._anchor_step = step
        self._published_step = step - 1
        self._skipped = 0  # periods dropped with a backlog: the grid goes on past them

    def _boundary(self, step: int) -> tuple[float, int]:
        """Realtime: the wall time and the stamp of period boundary ``step``."""
        n = step - self._anchor_step + self._skipped
        return self._anchor_wall + n / self.rate, self._anchor_ns + n * self._period_ns

    def _stamp_ns(self) -> int:
        if self.mode == "lockstep":
            return round(self.sim.time * 1e9)
        return self._boundary(self.sim.step_index)[1]

    def _publish_measurement(self) -> int:
        ns = self._stamp_ns()
        stamp = time_from_ns(ns)
        r = self.sim.read()
        if self.mode == "lockstep":
            self.pub_clock.publish(Clock(clock=stamp))
        if r.pressures_valid:
            self.pub_pressures.publish(joint_state(
                stamp, ("p_b", "p_t", "p_s", "p_r"), effort=(r.p_b, r.p_t, r.p_S, r.p_R)))
        if r.position_valid:
            self.pub_joints.publish(joint_state(
                stamp, ("piston",), position=(r.x_p,),
                velocity=(r.v_p,) if self.publish_velocity else ()))
        return ns

    def _start_boundaries(self) -> None:
        """The first spin: start the boundaries' thread, the grid anchored now.

        Not in ``__init__``: run_node collects and freezes the heap after the node is
        made, and a full collection holds the interpreter for tens of ms."""
        self._start_timer.cancel()
        with self._lock:
            self._anchor(self.sim.step_index)
        self._loop_thread = threading.Thread(target=self._run_realtime,
                                             name="plant_sim_boundaries", daemon=True)
        self._loop_thread.start()

    def _run_realtime(self) -> None:
        """The boundaries' thread: sleep to the next boundary, then serve it."""
        while not self._stop.is_set() and self.context.ok():
            with self._lock:
                wake = self._boundary(self._published_step + 1)[0] + BOUNDARY_MARGIN_S
            delay = wake - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)
            try:
                self._on_realtime_timer()
            except Exception as exc:  # the rig must not fall silent
                if self._stop.is_set() or not self.context.ok():
                    return  # a SIGINT/SIGTERM shut the context down: the publishers with it
                self.get_logger().error(f"boundary failed: {exc!r}",
                                        throttle_duration_sec=1.0)

    def _on_realtime_timer(self) -> None:
        """The boundaries passed since the last call: the state at the last of them goes
        out at once (it was computed at the boundary before), then the plant steps
        on to the next boundary with the command latched now."""
        with self._lock:
            self._serve_boundaries()

    def _serve_boundaries(self) -> None:
        self._poll_commands()
        now = time.monotonic()
        due = int((now - self._anchor_wall) * self.rate) + self._anchor_step - self._skipped
        if due <= self._published_step:
            return
        if due - self.sim.step_index > 10:  # far behind: drop the backlog, real time on
            # the same grid, so that every stamp and delay stays a whole number of periods
            self._skipped += due - self.sim.step_index
            due = self.sim.step_index
        while self.sim.step_index < due:  # the boundaries a stall skipped: the same command
            self._step_realtime(now)
        self._publish_measurement()
        self._published_step = due
        if self._last_publish_wall is not None:
            gap = now - self._last_publish_wall
            self._publish_gaps.append(gap)
            self.publish_gap_max = max(self.publish_gap_max, gap)
        self._last_publish_wall = now
        self._step_realtime(now)

    def _poll_commands(self) -> None:
        """Realtime: take the commands waiting in the reader before a boundary latches
        (:func:`take_waiting`: the executor may have no event for them); counted in
        ``polled_commands``."""
        for msg in take_waiting(self._command_sub):
            self.counters["polled_commands"] += 1
            self._on_command(msg)

    def _step_realtime(self, now: float) -> None:
        """Latch the command at this boundary, say so, and step to the next one."""
        _, stamp_ns = self._boundary(self.sim.step_index)
        self._take_arrived(stamp_ns)
        command = self._watchdog(now)
        self._report_applied(stamp_ns)
        self.sim.step(command)
        self.counters["steps"] += 1

    def _lockstep_ready(self) -> bool:
        return (self.pub_joints.get_subscription_count() >= self.min_subscribers
                and self.pub_pressures.get_subscription_count() > 0
                and self.count_publishers(SERVOVALVE) > 0)

    def _on_lockstep_timer(self) -> None:
        now = time.monotonic()
        if not self._started:
            if self._lockstep_ready():
                if self._pending_since == 0.0:
                    self._pending_since = now  # let discovery settle before the first sample
                elif now - self._pending_since > 0.5:
                    self._started = True
                    self._pending_ns = self._publish_measurement()
                    self._pending_since = now
            return
        if now - self._pending_since > self.lockstep_timeout:
            self.counters["lockstep_misses"] += 1
            self._advance_lockstep()

    def _advance_lockstep(self) -> None:
        self._report_applied(round(self.sim.time * 1e9))
        self.sim.step(self.command)
        self.counters["steps"] += 1
        self._pending_ns = self._publish_measurement()
        self._pending_since = time.monotonic()

    # ------------------------------------------------------------ services, diagnostics

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        with self._lock:
            return self._reset(response)

    def _reset(self, response: Trigger.Response) -> Trigger.Response:
        self.sim.reset()
        self.command = 0.0
        self.command_stamp_ns = None
        self._arrived.clear()
        self._anchor(0)
        self._last_publish_wall = None
        if self.mode == "lockstep" and self._started:
            self._pending_ns = self._publish_measurement()
            self._pending_since = time.monotonic()
        response.success = True
        response.message = (f"reset to x_p = {self.sim.initial_position} m at rest, "
                            f"pressures in static equilibrium")
        return response

    def active_faults(self) -> list[str]:
        """Names of the faults now injected."""
        faults = []
        s = self.sim.sensors
        if s.position_fault != "none":
            faults.append(f"position_{s.position_fault}")
        if s.pressure_fault != "none":
            faults.append(f"pressure_{s.pressure_fault}")
        if self.get_parameter("fault.supply_loss").value:
            faults.append("supply_loss")
        if self.get_parameter("fault.valve_stuck").value:
            faults.append("valve_stuck")
        return faults

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        t0, steps0 = self._rate_window
        elapsed = now - t0
        if elapsed > 0:
            self.step_rate = (self.counters["steps"] - steps0) / elapsed
            self.realtime_factor = self.step_rate / self.rate
        self._rate_window = (now, self.counters["steps"])
        faults = self.active_faults()
        level, message = "OK", "running"
        if self.last_problem or self.watchdog_tripped:
            level = "ERROR" if self.counters["refused_commands"] else "WARN"
            message = self.last_problem or "command watchdog: zero current"
        if faults:
            level = "WARN" if level == "OK" else level
            message = f"faults injected: {', '.join(faults)}" + (
                f"; {message}" if message != "running" else "")
        if self.fifo.startswith("refused"):  # said beside any other problem, which passes
            refused = "running at the ordinary policy: SCHED_FIFO refused"
            level, message = ("WARN", refused) if level == "OK" else (
                level, f"{message}; {refused}")
        values = {"mode": self.mode, "fifo": self.fifo, "sim_time_s": f"{self.sim.time:.6f}",
                  "step_rate_hz": f"{self.step_rate:.1f}",
                  "realtime_factor": f"{self.realtime_factor:.3f}",
                  "command_a": f"{self.command:.6g}",
                  "watchdog_tripped": self.watchdog_tripped,
                  "active_faults": ",".join(faults) or "none", **self.counters}
        if self.mode == "realtime":
            values |= durations_ms("publish_gap", self._publish_gaps)
            values["publish_gap_ms_max_run"] = f"{self.publish_gap_max * 1e3:.3f}"
        self.pub_diag.publish(diagnostic_array(
            self.get_clock().now().to_msg(),
            [diagnostic_status("plant_sim", level, message, values, "simulated rig")]))
        self.last_problem = ""


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run ehydraulic_control plant_sim``."""
    run_node(PlantSimNode, args, default_executor=LOOP_EXECUTOR)


if __name__ == "__main__":
    main()
