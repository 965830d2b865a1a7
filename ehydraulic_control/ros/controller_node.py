"""The ``controller`` node: position control of the rig over the topic contract.

Event-driven: one /ehydraulic/servovalve_current per position measurement,
its header.stamp copied from that measurement, computed with the pressures of
the same stamp (or the newest, if they come later). Gains and settings are
parameters, validated in the on-set callback and applied in the post-set
callback, so ``ros2 param set`` and ``set_parameters_atomically`` act from the
next cycle, all together.

``loop_mode`` (the ``rig_controller`` executable, :mod:`ros.rig_node`): the
same node around a rig loop (:class:`cycle.loops.RigLoopPort`): the compiled
rig cycle, or the Python loop that the CAN bridge drives from its own thread
(``loop_kernel``). The node then subscribes to no measurement; every change
to the core (parameters, services, the set-point) runs at a cycle boundary
through the loop, and a 100 Hz timer publishes every cycle's current and
status (and, through the bridge node, its measurements) from the loop's
buffer, or a monitoring process publishes them from the loop's ring.
"""

from __future__ import annotations

import math
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ehydraulic_control.controller.checks import (
    covered_delays,
    covers_delay,
    followed_delays,
    gain_check,
    margin_check,
    warm_up,
)
from ehydraulic_control.controller.delay import (
    FOLLOW_NEEDED,
    FOLLOW_WINDOW,
    DelayFollower,
    DelayMonitor,
    delay_in_samples,
    range_text,
)
from ehydraulic_control.controller.parameters import parameter_specs, settings_from_parameters
from ehydraulic_control.controller.sample_times import SampleTimes
from ehydraulic_control.controller.settings import (
    ControllerSettings,
)
from ehydraulic_control.controller.supervisor import ControllerCore
from ehydraulic_control.controller.timing import Timing, TimingSettings, ordinary_thread
from ehydraulic_control.core.defaults import DEFAULT_FIFO_PRIORITY
from ehydraulic_control.core.laws import SettingsError
from ehydraulic_control.core.rig import RigParameterError, rig_or_default, rig_std_errors
from ehydraulic_control.core.tuning import TuningError, io_gains, io_poles
from ehydraulic_control.cycle.blocks import ACTION_CODES
from ehydraulic_control.cycle.kernel import RECORD
from ehydraulic_control.cycle.loops import (
    DEFAULT_LOOP_KERNEL,
    DEFAULT_LOOP_PROCESS,
    LOOP_KERNELS,
    CompiledLoop,
    RigLoopPort,
    make_rig_loop,
)
from ehydraulic_control.cycle.rig_cycle import FRONT_TIMEOUT_S
from ehydraulic_control.data.topics import (
    APPLIED,
    APPLIED_NAMES,
    JOINT_STATES,
    PRESSURES,
    SERVOVALVE,
    SETPOINT,
    STATUS,
    TEST_CROSSING_NAMES,
    TEST_CROSSINGS,
    TEST_PEAK_NAMES,
    TEST_PEAKS,
    TEST_STATUS,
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
    parse_position,
    parse_pressures,
    realtime_process,
    run_node,
    stamp_to_ns,
    take_waiting,
)
from ehydraulic_control.ros.monitor_process import (
    DEFAULT_MONITOR_MODE,
    MONITOR_MODES,
    MonitorProcess,
)
from ehydraulic_control.ros.params import declare, install_int_to_double
from ehydraulic_control.sequence.session import TestSession

__all__ = ["ControllerNode", "main"]

# the GIL switch interval while a parameter set's delay checks run in their thread: a
# sample that arrives meanwhile waits at most this long for the interpreter (a fifth of
# a 1 kHz period; the default 5 ms would make its command late by five samples)
CHECK_SWITCH_INTERVAL_S = 0.0002


class ControllerNode(Node):
    """Near-IO / cascade / PID position controller with interlocks (module docstring)."""

    def __init__(self, loop_mode: bool = False,
                 bus: tuple[str, str] = ("periodic", "socketcan"), **node_kwargs) -> None:
        """``bus``: in loop mode, the bridge's sync_mode and interface (which loop can
        run: :func:`cycle.loops.loop_choice`)."""
        super().__init__("controller", **node_kwargs)  # e.g. context= in tests
        install_int_to_double(self)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        declare(self, "rig_file", "", "Nominal rig params file; empty = packaged default.",
                read_only=True)
        try:
            self.rig = rig_or_default(self.get_parameter("rig_file").value)
        except RigParameterError as exc:
            raise SystemExit(f"controller: {exc}") from None
        self._declare_parameters(loop_mode)
        try:
            settings = self._settings({})
        except (SettingsError, TuningError, ValueError) as exc:
            raise SystemExit(f"controller: {exc}") from None
        self.loop: RigLoopPort | None = None
        self.loop_note = ""  # why the rig loop is not the compiled one
        self.timing: Timing | None = None
        if loop_mode:
            self.timing = Timing(self._timing_settings())
            self.loop, self.loop_note = self._rig_loop(settings, bus)
            self.core = self.loop.core
        else:
            self.core = ControllerCore(self.rig, settings)
        warm_up(self.rig, settings)
        # the delay the loop has, from the valve side's reports, and the range the law covers
        self.delay = DelayMonitor(settings.limits.delay_periods)
        self.covered = covered_delays(self.rig, settings)
        # a parameter set's delay checks (50-300 ms of pole computations) run here, off
        # the executor, which must go on answering samples (_recheck_delays)
        self._checks = ThreadPoolExecutor(1, "delay-checks", initializer=ordinary_thread)
        self._delay_checks: tuple[ControllerSettings, Future] | None = None
        # on topics, a predictor may follow the delay (the rig cycle's is the bus's)
        self._follow(self._followed(settings, self.get_parameter("validate_gains").value,
                                    self.covered))
        self.sample_times = SampleTimes()  # on topics: the rig's rate, from the stamps
        # an identified rig file carries its standard errors: flag the parameters whose
        # uncertainty the law, at these settings, cannot hold
        try:
            errors = rig_std_errors(self.get_parameter("rig_file").value)
        except RigParameterError as exc:
            raise SystemExit(f"controller: {exc}") from None
        self.rig_flags = margin_check(self.rig, settings, errors)
        for flag in self.rig_flags:
            self.get_logger().warning(f"rig_file: {flag}")
        self.autostart = self.get_parameter("autostart").value

        self.pub_current = self.create_publisher(JointState, SERVOVALVE, CYCLE_HISTORY)
        self.pub_status = self.create_publisher(JointState, STATUS, CYCLE_HISTORY)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._bridge_node = None
        self.monitor: MonitorProcess | None = None
        self._loop_seen = 0  # the loop's cycles at the last publishing timer
        self._sample_subs: tuple = ()
        if loop_mode:
            self.create_timer(0.01, self._publish_cycles)
            self._current_bytes = JointStateBytes(("servovalve",), "effort")
            self._status_bytes: dict[tuple[str, ...], JointStateBytes] = {}
        else:
            # the newest sample only, best effort (loop_qos); the stale timer also takes
            # what waits in the readers (take_waiting: the executor may have no event)
            self._sample_subs = (
                self.create_subscription(JointState, PRESSURES, self._on_pressures,
                                         loop_qos()),
                self.create_subscription(JointState, JOINT_STATES,
                                         self._on_joint_states, loop_qos()))
            self.create_subscription(JointState, APPLIED, self._on_applied,
                                     CYCLE_HISTORY)
        self.create_subscription(JointState, SETPOINT, self._on_setpoint, 10)
        # the names under this node's namespace, for the messages that name a topic
        # (resolved once: the samples' callbacks pass them every cycle)
        self._joints_topic = self.resolve_topic_name(JOINT_STATES)
        self._pressures_topic = self.resolve_topic_name(PRESSURES)
        self._applied_topic = self.resolve_topic_name(APPLIED)
        self._setpoint_topic = self.resolve_topic_name(SETPOINT)
        for name in ("enable", "start", "hold", "disable", "reset"):
            self.create_service(Trigger, f"~/{name}", self._service(name))
        # a test program (docs/tests.md): played by the core on topics; the rig loop's
        # kernel fills its reference ahead and does not play one yet
        self.test = TestSession(self.rig)
        self.pub_test = self.create_publisher(DiagnosticArray, TEST_STATUS, 10)
        # reliable, a second's history: a cycle's row is sent once
        self.pub_peaks = self.create_publisher(JointState, TEST_PEAKS, CYCLE_HISTORY)
        self.pub_crossings = self.create_publisher(JointState, TEST_CROSSINGS, CYCLE_HISTORY)
        for name in ("load", "run", "hold", "resume", "stop"):
            self.create_service(Trigger, f"~/test/{name}", self._test_service(name))
        self.create_timer(0.1, self._publish_test_status)
        self.fifo = ("off (rig_controller: loop_fifo_priority)" if loop_mode
                     else "off (not its own process)")  # until on_own_process

        self._pressures: dict[str, float] | None = None
        self._pressures_ns = -1
        self._pending: tuple[int, JointState] | None = None
        self._epoch_ns: int | None = None  # whole second of the first measurement stamp
        self.counters = {"cycles": 0, "bad_messages": 0, "repeated": 0, "bad_reports": 0,
                         "polled_samples": 0}
        self._answered: tuple[int, float] | None = None  # the last sample's stamp, current
        self.last_problem = ""
        self._announced = self.core.state  # the state the last status said
        # the node clock's time of the last status [ns]: under use_sim_time a stalled
        # lockstep loop stops the clock too, and a status between two SYNCs would be
        # a sample the bag does not have
        self._last_status_ns = 0
        self._idle_period = 1.0 / self.get_parameter("status_idle_hz").value
        self.create_timer(self._idle_period, self._on_idle_timer)
        # under use_sim_time the node's timers wait for /clock, which a lockstep bridge
        # starts only once its subscribers are there: a status in wall time until then
        # lets a recorder match /controller/status before the run's first cycle
        self.create_timer(self._idle_period, self._on_before_clock_timer,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(0.01, self._on_stale_timer)
        self.create_timer(1.0, self._publish_diagnostics)
        self._log_gains()

    # ------------------------------------------------------------ parameters

    def on_own_process(self) -> None:
        """SCHED_FIFO for the whole process on topics (``fifo_priority``), by ``run_node``
        once the node is made: each sample waits for this process to be scheduled. Never
        for a node made inside another program's process (a test's, rig_controller's,
        whose loop has its own, ``loop_fifo_priority``). Under use_sim_time a lockstep
        plant waits for the answer: no deadline, and a loop that runs as fast as it can
        at SCHED_FIFO takes a core from the rest."""
        if self.loop is not None:
            return
        self.fifo = ("off (use_sim_time)" if self.get_parameter("use_sim_time").value
                     else realtime_process(self.get_parameter("fifo_priority").value))
        if self.fifo.startswith("refused"):
            self.get_logger().warning(f"fifo_priority: {self.fifo}")

    def _declare_parameters(self, loop_mode: bool) -> None:
        """The settings' parameters (:mod:`controller.parameters`), then the node's own."""
        for spec in parameter_specs(self.rig):
            declare(self, spec.name, spec.default, spec.description, low=spec.low,
                    high=spec.high, choices=spec.choices)
        declare(self, "validate_gains", True,
                "Refuse gains, rates and delays whose nominal closed loop (linearised at "
                "rest with ZOH and the delay) is unstable or badly damped.")
        declare(self, "autostart", False, "Enable and start at the first measurement.")
        declare(self, "late_limit", 10, "rig_controller: SYNCs in a row answered too late "
                "before the loop trips (overrun).", low=1, high=100000, read_only=True)
        if loop_mode:
            declare(self, "loop_switch_interval_s", 0.0005, "rig_controller: the GIL switch "
                    "interval, the longest the loop waits for the interpreter [s].",
                    low=1e-6, high=0.1, read_only=True)
            declare(self, "loop_fifo_priority", 0, "rig_controller: SCHED_FIFO priority of "
                    "the loop's and the SYNC thread (0 = off).", low=0, high=98,
                    read_only=True)
            declare(self, "loop_monitor", DEFAULT_MONITOR_MODE, "rig_controller: who "
                    "publishes every cycle's measurements, current and status: a process of "
                    "its own (process) or a thread of the loop's process (thread).",
                    choices=MONITOR_MODES, read_only=True)
            declare(self, "loop_kernel", DEFAULT_LOOP_KERNEL, "rig_controller: the rig "
                    "loop: compiled (the kernel without the interpreter: the PID family "
                    "and the sample-rate laws, periodic SYNC, socketcan or udp_frames), "
                    "python (every law and bus), or auto (compiled where it can run).",
                    choices=LOOP_KERNELS, read_only=True)
            declare(self, "loop_process", DEFAULT_LOOP_PROCESS, "rig_controller, compiled "
                    "loop: the kernel runs in a process of its own, this one's nodes talk "
                    "to it through shared memory, and if this process dies it goes on "
                    "and trips loop_front_action after loop_front_timeout_s (SIGTERM ends "
                    "it with set-point 0 and HOLD); false: a thread of this process.",
                    read_only=True)
            declare(self, "loop_front_timeout_s", FRONT_TIMEOUT_S, "rig_controller, compiled loop: "
                    "no beat from this process's front for this long trips the kernel "
                    "with loop_front_action [s].", low=0.01, high=60.0, read_only=True)
            declare(self, "loop_front_action", "hold", "rig_controller, compiled loop: "
                    "what the kernel does when the front stops beating.",
                    choices=tuple(ACTION_CODES), read_only=True)
            declare(self, "loop_lock_memory", False, "rig_controller: mlockall (no page "
                    "faults in the loop).", read_only=True)
            self.declare_parameter("loop_cpus", Parameter.Type.INTEGER_ARRAY,
                                   ParameterDescriptor(description="rig_controller: CPUs "
                                                       "of the loop's and the SYNC thread "
                                                       "(unset = any).", read_only=True))
        if not loop_mode:
            declare(self, "fifo_priority", DEFAULT_FIFO_PRIORITY, "On topics in real time: "
                    "SCHED_FIFO priority of this process's threads (the executor, the DDS "
                    "transport), 0 = the ordinary policy; not under use_sim_time. Without "
                    "CAP_SYS_NICE or an rtprio limit it is refused, said on /diagnostics, "
                    "and the node runs on.", low=0, high=98, read_only=True)
        declare(self, "test_file", "", "The test file ~/test/load reads (docs/tests.md); "
                "empty = none.")
        declare(self, "status_idle_hz", 10.0, "Status rate while no measurement arrives "
                "[Hz], so that a viewer never reads a stale state.", low=0.1, high=1000.0,
                read_only=True)

    def _timing_settings(self) -> TimingSettings:
        p = self.get_parameter
        try:
            cpus = tuple(p("loop_cpus").value)
        except ParameterUninitializedException:  # not set: any CPU
            cpus = ()
        try:
            return TimingSettings(p("loop_switch_interval_s").value,
                                  p("loop_fifo_priority").value, p("loop_lock_memory").value,
                                  cpus)
        except ValueError as exc:
            raise SystemExit(f"controller: {exc}") from None

    def _rig_loop(self, settings: ControllerSettings,
                  bus: tuple[str, str]) -> tuple[RigLoopPort, str]:
        """The loop ``loop_kernel`` asks for, and why it is not the compiled one
        (:func:`cycle.loops.make_rig_loop`)."""
        p = self.get_parameter
        try:
            return make_rig_loop(
                p("loop_kernel").value, self.rig, settings, bus, p("late_limit").value,
                p("loop_front_timeout_s").value, p("loop_front_action").value,
                thread_setup=self.timing.prepare_thread,
                loop_process=self._timing_settings() if p("loop_process").value else None)
        except ValueError as exc:
            raise SystemExit(f"controller: {exc}") from None

    def _p(self, name: str, changes: dict[str, object]) -> object:
        return changes[name] if name in changes else self.get_parameter(name).value

    def _settings(self, changes: dict[str, object]) -> ControllerSettings:
        settings = settings_from_parameters(lambda name: self._p(name, changes), self.rig.m_p)
        if getattr(self, "follower", None) is not None and settings.delay_follow and \
                "delay_samples" not in changes:
            # the delay followed, not the one it started with: a gain change keeps it
            settings = replace(settings, delay_samples=self.core.settings.delay_samples)
        return settings

    def _followed(self, settings: ControllerSettings, validate: bool,
                  covered: tuple[int, int]) -> dict[int, tuple[int, int]]:
        return followed_delays(self.rig, settings, validate, covered) if self.loop is None \
            else {}

    def _follow(self, followed: dict[int, tuple[int, int]]) -> None:
        """The delays the predictor may follow, each with its covered range (none: off)."""
        self.followed = followed
        allowed = tuple(d for d in followed if d > 0)
        if not followed:
            self.follower = None
        elif getattr(self, "follower", None) is None:
            self.follower = DelayFollower(self.core.settings.delay_samples, allowed)
        else:  # new settings: what it may take, from where it is; its moves go on counting
            self.follower.allowed = frozenset(allowed)
            self.follower.delay = self.core.settings.delay_samples

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        if not hasattr(self, "core"):
            return SetParametersResult(successful=True)  # declaration: checked as a whole
        changes = {p.name: p.value for p in parameters}
        for p in parameters:
            if isinstance(p.value, float) and not math.isfinite(p.value):
                return SetParametersResult(successful=False,
                                           reason=f"{p.name} = {p.value} must be finite")
        if self.get_parameter("gains_source").value == "cascade" and \
                "gains_source" not in changes and {"k1", "k2", "k3"} & set(changes):
            return SetParametersResult(
                successful=False,
                reason="k1..k3 are derived from k_o, k_p, k_v (gains_source = cascade); "
                       "set gains_source to io to set them directly")
        try:
            settings = self._settings(changes)
        except (SettingsError, TuningError, ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if self.loop is not None and (problem := self.loop.refuses(settings)):
            return SetParametersResult(successful=False, reason=problem)
        if self.loop is None and "control_rate_hz" in changes and \
                (problem := self.sample_times.problem(settings.control_rate)):
            return SetParametersResult(successful=False, reason=problem)
        old = self.core.settings
        validate = self._p("validate_gains", changes)
        recheck = replace(settings, reference=old.reference, limits=old.limits) != old
        if recheck and validate:
            # a following predictor is checked at the delay it follows (_settings): the
            # median of the last second's reports lags its moves
            measured = settings.delay_samples if self.followed and settings.delay_follow \
                else self.measured_delay()
            problem = gain_check(self.rig, settings, measured)
            if problem:
                return SetParametersResult(successful=False, reason=problem)
        self._candidate = settings, recheck, validate
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        if not hasattr(self, "core") or not hasattr(self, "_candidate"):
            return
        candidate, recheck, validate = self._candidate
        if candidate.limits.delay_periods != self.delay.periods:
            self.delay.set_periods(candidate.limits.delay_periods)
        self._core(lambda: self.core.apply(candidate))
        if recheck:
            self._recheck_delays(candidate, validate)
        elif self._delay_checks is None:
            self._follow(self.followed)
        if any(p.name == "autostart" for p in parameters):
            self.autostart = self.get_parameter("autostart").value
        self.get_logger().info("parameters set: " + ", ".join(
            f"{p.name}={p.value}" for p in parameters))
        self._log_gains()

    def _recheck_delays(self, settings: ControllerSettings, validate: bool) -> None:
        """The delays new gains cover and may follow, computed in the checks' thread.

        The gain check that refuses a bad set runs in the on-set callback, at the
        measured delay; the ranges around it take longer than the executor may stop
        answering samples (a 1 kHz loop whose commands wait 100 ms trips on delay).
        Until they are in (:meth:`_take_recheck`), the old covered range stands and
        the predictor makes no move; a start judges the new settings at the measured
        delay (:meth:`_delay_problem`)."""
        self._delay_checks = settings, self._checks.submit(self._delay_ranges, settings, validate)
        if self.follower is not None:
            self.follower.allowed = frozenset()
            self.follower.delay = self.core.settings.delay_samples

    def _delay_ranges(self, settings: ControllerSettings, validate: bool
                      ) -> tuple[tuple[int, int], dict[int, tuple[int, int]]]:
        """In the checks' thread: :func:`covered_delays` and :func:`followed_delays`.
        A short switch interval while they run: the executor's thread, woken by a sample,
        waits at most that long for the interpreter."""
        interval = sys.getswitchinterval()
        sys.setswitchinterval(min(interval, CHECK_SWITCH_INTERVAL_S))
        try:
            covered = covered_delays(self.rig, settings)
            return covered, self._followed(settings, validate, covered)
        finally:
            sys.setswitchinterval(interval)

    def _take_recheck(self, wait: bool = False) -> bool:
        """Apply the delay checks of the last parameter set once they are in (``wait``:
        wait for them); true while they are still running."""
        if self._delay_checks is None:
            return False
        settings, future = self._delay_checks
        if not (wait or future.done()):
            return True
        self._delay_checks = None
        try:
            covered, followed = future.result()
        except Exception as exc:  # said; the old range stands and the predictor stays
            self.get_logger().error(f"delay checks of the new parameters failed: {exc}; "
                                    f"the predictor stays at {settings.delay_samples}")
            return False
        self.covered = covered
        self._follow(followed)
        self.get_logger().info(f"delay checks: the new parameters cover "
                               f"{range_text(covered)}" + (
                                   f", follow {','.join(map(str, sorted(followed)))}"
                                   if followed else ""))
        return False

    def _log_gains(self) -> None:
        """Log the gains, the derived k1..k3 and the poles; keep them for status."""
        s = self.core.settings
        io = io_gains(s.gains, self.rig.m_p)
        self._gain_values = {"k_o": s.gains.k_o, "k_p": s.gains.k_p, "k_v": s.gains.k_v,
                             "k1": io.k1, "k2": io.k2, "k3": io.k3}
        if s.structure == "pid":  # the node's default now: say the gains that run
            pid = s.pid
            self.get_logger().info(f"pid: p={pid.p:.6g} A/m i={pid.i:.6g} d={pid.d:.6g} "
                                   f"ff={pid.ff:.6g}")
            return
        poles = ", ".join(f"{p.real:.1f}{p.imag:+.1f}j" for p in io_poles(io))
        self.get_logger().info(
            f"{s.structure}: k_o={s.gains.k_o:.6g} k_p={s.gains.k_p:.6g} "
            f"k_v={s.gains.k_v:.6g} -> k1={io.k1:.6g} k2={io.k2:.6g} k3={io.k3:.6g}, "
            f"poles {poles} rad/s")

    # ------------------------------------------------------------ measurements

    def _on_pressures(self, msg: JointState) -> None:
        try:
            pressures = parse_pressures(msg, self._pressures_topic)
        except MessageError as exc:
            self._bad(str(exc))
            return
        self._pressures = pressures
        self._pressures_ns = stamp_to_ns(msg.header.stamp)
        if self._pending is not None and self._pressures_ns >= self._pending[0]:
            _, pending = self._pending
            self._pending = None
            self._control(pending)

    def _on_joint_states(self, msg: JointState) -> None:
        ns = stamp_to_ns(msg.header.stamp)
        if self._answered is not None and ns == self._answered[0]:
            # a measurement sent again (lockstep after a lost message): the same answer,
            # the law is not stepped twice on one sample
            self.pub_current.publish(joint_state(msg.header.stamp, ("servovalve",),
                                                 effort=(self._answered[1],)))
            self.counters["repeated"] += 1
            return
        if self._pressures is not None and self._pressures_ns >= ns:
            self._control(msg)
        else:
            if self._pending is not None:  # pressures never came for the previous one
                self._control(self._pending[1])
            self._pending = (ns, msg)

    def _control(self, msg: JointState) -> None:
        ns = stamp_to_ns(msg.header.stamp)
        try:
            x, v = parse_position(msg, self._joints_topic)
            if self._pressures is None:
                raise MessageError("no pressure measurement yet")
        except MessageError as exc:
            self._bad(str(exc), msg)
            return
        p = self._pressures
        self.sample_times.add(ns)
        now = self.get_clock().now().nanoseconds * 1e-9
        s = self.core.settings
        limit_ns = s.limits.stale_periods / s.control_rate * 1e9
        if ns - self._pressures_ns > limit_ns and self.core.state not in ("DISABLED", "FAULT"):
            # positions go on, pressures do not: the law would run on old pressures
            self.core.trip(f"stale sensor data: no pressure measurement for "
                           f"{(ns - self._pressures_ns) * 1e-6:.1f} ms (limit "
                           f"{limit_ns * 1e-6:.1f} ms)", s.limits.stale_action, "stale_data")
        if self._epoch_ns is None:  # the core's time counts from the first stamp's second:
            self._epoch_ns = ns - ns % 1_000_000_000  # epoch seconds would resolve 0.24 µs
        t = (ns - self._epoch_ns) * 1e-9
        result = self.core.step(t, x, v, p["p_b"], p["p_t"], p.get("p_s"),
                                p.get("p_r"), wall_time=now)
        for trip in self.test.after_step(self.core, result.values, p["p_b"], p["p_t"]):
            self.get_logger().warning(trip.line())
            self._publish_test_status()
        if self.test.captures:
            self._publish_captures(msg.header.stamp, *self.test.captures)
        if self.test.player is not None:
            self._set_step_gains()
        if self.autostart and self.core.state == "DISABLED" and not self.core.fault_cause:
            self.core.enable()
            self.core.start()
            self.autostart = False
            result = self.core.step(t, x, v, p["p_b"], p["p_t"], p.get("p_s"),
                                    p.get("p_r"), wall_time=now)
        self._publish(msg, result.i_v, result.values)

    def _bad(self, reason: str, msg: JointState | None = None) -> None:
        self.counters["bad_messages"] += 1
        self.last_problem = reason
        self.get_logger().error(reason, throttle_duration_sec=1.0)
        i_v = self.core.bad_input(reason)
        if msg is not None:
            self._publish(msg, i_v, self.core.status_values() | {"i_v": i_v, "x_d": math.nan})
        else:
            self._announce()

    def _publish(self, msg: JointState, i_v: float, values: dict[str, float]) -> None:
        self.pub_current.publish(joint_state(msg.header.stamp, ("servovalve",),
                                             effort=(i_v,)))
        self._answered = (stamp_to_ns(msg.header.stamp), i_v)
        self.counters["cycles"] += 1
        self._status(msg.header.stamp, values)

    def _status(self, stamp, values: dict[str, float]) -> None:
        values = {**values, **self._gain_values}
        self.pub_status.publish(joint_state(stamp, values.keys(), position=values.values()))
        self._announced = self.core.state
        self._last_status_ns = self.get_clock().now().nanoseconds

    def _announce(self) -> None:
        """A state change outside a cycle (a timer, a service): say it at once, with the
        node's clock; in FAULT or DISABLED command zero current too."""
        if self.core.state == self._announced:
            return
        if self.core.state == "FAULT":
            self.get_logger().error(f"FAULT: {self.core.fault_cause}")
        stamp = self.get_clock().now().to_msg()
        values = self.core.status_values()
        if values["i_v"] == 0.0:
            self.pub_current.publish(joint_state(stamp, ("servovalve",), effort=(0.0,)))
            if self.loop is not None:  # the rig loop: the valve itself, not a topic
                self.loop.command_zero()
        self._status(stamp, values)

    def _on_idle_timer(self) -> None:
        """No measurement for a while: the status goes on at status_idle_hz."""
        now = self.get_clock().now()
        if (now.nanoseconds - self._last_status_ns) * 1e-9 >= self._idle_period:
            self._status(now.to_msg(), self.core.status_values())

    def _on_before_clock_timer(self) -> None:
        """No sim time yet and no cycle: the idle status, stamped 0 (before the run)."""
        if self.get_clock().now().nanoseconds == 0 and self.counters["cycles"] == 0:
            self._status(self.get_clock().now().to_msg(), self.core.status_values())

    def _on_applied(self, msg: JointState) -> None:
        """The valve side applied a command: its delay [samples], and the delay trip."""
        self._take_recheck()
        try:
            values = dict(zip(msg.name, msg.position, strict=True))
            delay = delay_in_samples(values[APPLIED_NAMES[1]], self.core.settings.control_rate)
        except (KeyError, ValueError, TypeError) as exc:
            self.counters["bad_reports"] += 1
            self.last_problem = (f"{self._applied_topic}: {exc} "
                                 f"(names {list(msg.name)})")
            return
        if self.follower is not None and (to := self.follower.report(delay)) is not None:
            before = self.core.settings.delay_samples
            if self._core(lambda: self.core.follow_delay(to)):
                # the reports that made the move were outside the range before it: a path
                # that goes back and forth is followed both ways, not tripped on
                self.delay.forgive(to, FOLLOW_WINDOW - 1)
                self.covered = self.followed[to]
                self.get_logger().info(
                    f"delay followed: {FOLLOW_NEEDED} of the last {FOLLOW_WINDOW} commands "
                    f"applied {to} sample(s) after their sample; the predictor moves from "
                    f"{before} to {to} (covers {range_text(self.covered)})")
        reason = self.delay.report(delay, self.covered)
        if reason and self.core.state in ("HOLD", "RUN"):
            self.core.trip(reason, self.core.settings.limits.delay_action, "delay")
            self._announce()

    def measured_delay(self) -> int | None:
        """The loop's delay [samples] as the gain check and start take it: the median of
        the reports; None unreported. A late command is jitter: the one before it is
        held a little longer, which the laws ride out (docs/tuning.md); a delay that
        stays beyond the covered range trips (:meth:`DelayMonitor.report`)."""
        return self.delay.percentile(50)

    def _start_problem(self) -> str:
        """Why a start is refused on topics (the rate or the delay); empty when none."""
        if self.loop is None and (problem := self.sample_times.problem(
                self.core.settings.control_rate)):
            return f"start refused: {problem}"
        return self._delay_problem()

    def _delay_problem(self) -> str:
        """Why the measured delay forbids a start; empty when covered or not measured.
        While a parameter set's ranges are being computed (:meth:`_recheck_delays`), a
        delay outside the old range is judged by the new settings at that delay alone
        (one pole computation, as the set's gain check): a script that sets and then
        starts is neither refused on the old range nor kept waiting."""
        self._take_recheck()
        measured = self.measured_delay()
        low, high = self.covered
        if measured is None or low <= measured <= high:
            return ""
        if self._delay_checks is not None and \
                covers_delay(self.rig, self.core.settings, measured):
            return ""
        s = self.delay.stats()
        return (f"start refused: the loop's measured delay is {measured} samples (median; "
                f"p99 {s['delay_p99']}, max {s['delay_max']}), the law covers "
                f"{range_text(self.covered)} "
                f"(delay_samples {self.core.settings.delay_samples}): set delay_samples to "
                f"{measured} or use a law that covers it")

    def _on_setpoint(self, msg: JointState) -> None:
        try:
            x, _ = parse_position(msg, self._setpoint_topic)
        except MessageError as exc:
            self.get_logger().error(str(exc), throttle_duration_sec=1.0)
            return
        try:
            self._core(lambda: self.core.set_setpoint(x))
        except ValueError as exc:  # the compiled loop takes none
            self.get_logger().error(f"{self._setpoint_topic}: {exc}",
                                    throttle_duration_sec=5.0)

    def _on_stale_timer(self) -> None:
        for sub in self._sample_subs:  # pressures first: a position waits for its pressures
            for msg in take_waiting(sub):
                self.counters["polled_samples"] += 1
                sub.callback(msg)
        now = self.get_clock().now().nanoseconds * 1e-9
        self._core(lambda: self.core.check_stale(now))
        self._announce()

    def _service(self, name: str):
        def handler(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
            problem = self._start_problem() if name == "start" else ""
            if problem:
                ok, message = False, problem
            elif name == "enable":
                now = self.get_clock().now().nanoseconds * 1e-9
                ok, message = self._core(lambda: self.core.enable(now))
                if ok:
                    self.delay.restart()
            else:
                ok, message = self._core(getattr(self.core, name))
            return self._answer(response, name, ok, message)
        return handler

    def _answer(self, response: Trigger.Response, name: str, ok: bool,
                message: str) -> Trigger.Response:
        """A service's answer: said in the response and the log, the state announced."""
        response.success = ok
        response.message = message
        self._announce()
        # one call site per severity: rclpy refuses a second severity at the same line
        if ok:
            self.get_logger().info(f"{name}: {message}")
        else:
            self.get_logger().warning(f"{name}: {message}")
        return response

    def _test_service(self, name: str):
        def handler(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
            if self.loop is not None:
                ok, message = False, ("rig_controller does not play test programs yet: run "
                                      "them on the topics controller (docs/tests.md)")
            elif name == "run" and (problem := self._start_problem()):
                ok, message = False, problem
            elif name == "load":
                level = self.core.last_position
                ok, message = self.test.load(self.get_parameter("test_file").value,
                                             self.core.settings,
                                             0.0 if level is None else level)
            else:
                ok, message = getattr(self.test, name)(self.core)
            self._publish_test_status()
            return self._answer(response, f"test/{name}", ok, message)
        return handler

    def _set_step_gains(self) -> None:
        """A test step's own gains from its first sample, through the parameters' own
        validation (as ros2 param set); the values they replaced after it. A set the
        validation refuses stops the test."""
        changes = self.test.gain_changes(self.core, lambda n: self.get_parameter(n).value)
        if not changes:
            return
        results = self.set_parameters([Parameter(n, value=v) for n, v in changes.items()])
        refused = [f"{n}: {r.reason}" for n, r in zip(changes, results, strict=True)
                   if not r.successful]
        if refused:
            self.get_logger().error(f"test step gains refused, the test stops: "
                                    f"{'; '.join(refused)}")
            self.test.stop(self.core)
        self._publish_test_status()

    def _publish_captures(self, stamp, peaks, crossings) -> None:
        """Each finished cycle's peak and valley, each crossing: a message each (the
        recorder takes controller/*)."""
        for row in peaks:
            self.pub_peaks.publish(joint_state(stamp, TEST_PEAK_NAMES, position=row))
        for row in crossings:
            self.pub_crossings.publish(joint_state(stamp, TEST_CROSSING_NAMES, position=row))

    def _publish_test_status(self) -> None:
        status = self.test.status(self.core)
        trips = status.pop("trips", [])
        values = {k: v for k, v in status.items() if k != "message"}
        values |= {f"trip {n}": line for n, line in enumerate(trips)}
        level = "WARN" if trips else "OK"
        self.pub_test.publish(diagnostic_array(self.get_clock().now().to_msg(), [
            diagnostic_status(f"{self.get_fully_qualified_name()}: test", level,
                              str(status.get("message", status.get("state", ""))),
                              values)]))

    # ------------------------------------------------------------ loop mode

    def _core(self, fn):
        """Run ``fn`` on the core: at the loop's next cycle boundary in loop mode."""
        return fn() if self.loop is None else self.loop.call(fn)

    def attach(self, bridge_node) -> None:
        """The can_bridge node whose bridge the loop commands (rig_controller); with
        ``loop_monitor: process``, the process that publishes the cycles starts."""
        self._bridge_node = bridge_node
        if self.get_parameter("loop_monitor").value != DEFAULT_MONITOR_MODE:
            return
        topics = {"joints": bridge_node.resolve_topic_name(JOINT_STATES),
                  "pressures": bridge_node.resolve_topic_name(PRESSURES),
                  "current": self.pub_current.topic_name,
                  "status": self.pub_status.topic_name}
        try:
            self.monitor = MonitorProcess(topics, self.context.get_domain_id(),
                                          self.get_namespace())
        except RuntimeError as exc:
            raise SystemExit(f"controller: {exc}") from None
        if isinstance(self.loop, CompiledLoop):  # its kernel writes into the child's ring
            self.monitor.names_id(RECORD)
            self.loop.use_ring(self.monitor.ring)
        bridge_node.publish_measurements = False

    def destroy_node(self) -> None:
        """The monitoring process publishes the last cycles, then ends."""
        if self.monitor is not None:
            self._publish_cycles()
            self.monitor.close()
            self.monitor = None
        if isinstance(self.loop, CompiledLoop):
            self.loop.close()
        self._checks.shutdown(wait=False, cancel_futures=True)
        super().destroy_node()

    def _publish_cycles(self) -> None:
        """The loop's cycles since the last call: measurements, current, status."""
        self._take_recheck()
        cycles = self.loop.drain()
        advanced = self.loop.cycles != self._loop_seen
        self._loop_seen = self.loop.cycles
        if self.monitor is not None:  # another process publishes them
            self.monitor.write(cycles, self._gain_values)
            self.counters["cycles"] = self.monitor.handed
            if self._bridge_node is not None and self._bridge_node.lockstep:
                for c in cycles:  # /clock only: the bridge has no measurement publishers
                    self._bridge_node.publish_sample(c.stamp_ns, c.x_p, c.p_b, c.p_t)
        else:
            for c in cycles:
                if self._bridge_node is not None:
                    self._bridge_node.publish_sample(c.stamp_ns, c.x_p, c.p_b, c.p_t)
                self.pub_current.publish(self._current_bytes(c.stamp_ns, (c.i_v,)))
                self.counters["cycles"] += 1
                values = {**c.status, **self._gain_values}
                names = tuple(values)
                template = self._status_bytes.get(names)
                if template is None:  # a new set of names (another structure): made once
                    template = self._status_bytes[names] = JointStateBytes(names)
                self.pub_status.publish(template(c.stamp_ns, values.values()))
                # hand the interpreter over between two cycles' messages: a sample waiting
                # in the loop's thread gets it now, not at the end of the switch interval
                time.sleep(0)
        if cycles or advanced:
            self._announced = self.core.state  # as _status does
            self._last_status_ns = self.get_clock().now().nanoseconds
        if self.autostart and self.loop.cycles and self.core.state == "DISABLED" and \
                not self.core.fault_cause:
            now = self.get_clock().now().nanoseconds * 1e-9
            if self._core(lambda: self.core.enable(now))[0]:
                self._core(self.core.start)
                self.autostart = False

    def _publish_diagnostics(self) -> None:
        checking = self._take_recheck()
        core = self.core
        level = {"FAULT": "ERROR", "DISABLED": "OK", "HOLD": "OK", "RUN": "OK"}[core.state]
        message = core.state if core.state != "FAULT" else f"FAULT: {core.fault_cause}"
        if self.last_problem and level == "OK":
            level, message = "WARN", f"{core.state}; last problem: {self.last_problem}"
        values = {"state": core.state, "structure": core.settings.structure,
                  "fault_cause": core.fault_cause or "none",
                  "fault_action": core.fault_action or "none", **self.counters,
                  "rig_margins": "; ".join(self.rig_flags) or "ok"}
        if self.loop is None:  # on topics: the delay the valve side reports
            low, high = self.covered
            values |= self.delay.stats() | {
                "delay_covered": f"{low}..{high}" + (" (new gains: checking)" if checking
                                                     else ""),
                "delay_samples": core.settings.delay_samples,
                "delay_follow": ("off" if self.follower is None else
                                 ",".join(map(str, sorted(self.followed)))),
                "delay_moves": 0 if self.follower is None else self.follower.moves}
            rate = self.sample_times.rate()
            values["sample_rate_hz"] = f"{rate:.1f}" if rate is not None else "none"
            values["fifo"] = self.fifo
            # said beside any other problem, which passes
            notes = ["on topics at the ordinary policy: SCHED_FIFO refused"] \
                if self.fifo.startswith("refused") else []
            if problem := self._start_problem():
                notes.append(problem.replace("start refused: ", ""))
            if notes:
                level, message = ("WARN", f"{core.state}; " + "; ".join(notes)) \
                    if level == "OK" else (level, f"{message}; " + "; ".join(notes))
        if self.timing is not None:
            self.timing.collect()  # off the loop: the young generations, timed
            # the loop's own process says its own (its priority, CPUs and memory lock)
            report = self.timing.report | (self.loop.timing_report if self.loop else {})
            values |= {f"timing_{k}": v for k, v in report.items()}
            values["gc_ms_max"] = f"{self.timing.gc_ms_max:.3f}"
            refused = {k: v for k, v in report.items() if v.startswith("refused")}
            if refused and level == "OK":
                level, message = "WARN", f"{core.state}; the loop runs without " + \
                    "; ".join(f"{k}: {v}" for k, v in refused.items())
        if self.loop is not None:
            loop = self.loop.diagnostics()
            dropped = loop.pop("dropped")
            if (monitor := self.monitor) is not None:
                dropped += monitor.ring.dropped  # overwritten before the child read them
                if not monitor.alive:  # and what it will never read
                    dropped += monitor.handed - monitor.ring.published - monitor.ring.dropped
                values["monitoring_published"] = monitor.ring.published
                if not monitor.alive and level != "ERROR":
                    level, message = "WARN", (f"{core.state}; the monitoring process ended "
                                              f"(exit code {monitor.process.exitcode}): "
                                              f"cycles are not published")
            if self.loop_note:
                loop["loop_kernel_why"] = self.loop_note
            values |= {"monitoring_dropped": dropped,
                       **durations_ms("sample_to_command", loop.pop("latencies")), **loop}
        self.pub_diag.publish(diagnostic_array(
            self.get_clock().now().to_msg(), [diagnostic_status("controller", level, message,
                                                                values)]))
        self.last_problem = ""


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run ehydraulic_control controller``."""
    run_node(ControllerNode, args, default_executor=LOOP_EXECUTOR)


if __name__ == "__main__":
    main()
