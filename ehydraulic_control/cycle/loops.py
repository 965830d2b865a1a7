"""rig_controller's loop behind one interface: the compiled cycle, or the Python loop.

The controller node in loop mode talks to a :class:`RigLoopPort` only. It
binds the port to the CAN bridge before the bus opens (:meth:`RigLoopPort.bind`),
runs the state machine's commands and new settings through it
(``port.call(lambda: port.core.start())``), and publishes what it drains.
Two ports:

- :class:`CompiledLoop`: the kernel of :mod:`cycle.kernel` in a thread that
  never takes the interpreter (:class:`cycle.rig_cycle.RigCycle`). It is its
  own ``core``: the state, the cause and the commands are the kernel's, read
  from and written to its shared blocks. The kernel writes every cycle into a
  ring in shared memory, the monitoring process's when there is one.
- :class:`PythonLoop`: :class:`controller.rig_loop.RigLoop` around a
  :class:`controller.supervisor.ControllerCore`, in the bridge's receive
  thread: every law, every interface python-can has, lockstep too.

:func:`loop_choice` picks one from the ``loop_kernel`` parameter: ``auto``
takes the compiled cycle wherever it can run (the PID family, the periodic
SYNC, SocketCAN or udp_frames) and says why not otherwise.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from ehydraulic_control.canopen.loop_socket import LOOP_INTERFACES
from ehydraulic_control.controller.cycle_ring import VALUES, CycleRing
from ehydraulic_control.controller.rig_loop import Cycle, RigLoop
from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.controller.supervisor import (
    CAUSE_CODES,
    FAULT_CAUSES,
    STATES,
    ControllerCore,
)
from ehydraulic_control.controller.timing import TimingSettings, thread_cpu_seconds
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_control.cycle import blocks as b
from ehydraulic_control.cycle.kernel import RECORD
from ehydraulic_control.cycle.rig_cycle import FRONT_TIMEOUT_S, RigCycle, kernel_problem

__all__ = ["DEFAULT_LOOP_KERNEL", "DEFAULT_LOOP_PROCESS", "LOOP_KERNELS", "CompiledLoop",
           "PythonLoop", "RigLoopPort", "check_rate", "loop_choice", "make_rig_loop"]

LOOP_KERNELS = ("auto", "compiled", "python")  # rig_controller's loop_kernel parameter
DEFAULT_LOOP_KERNEL = LOOP_KERNELS[0]
#: the compiled kernel in a process of its own (cycle.loop_process), the front in this one
DEFAULT_LOOP_PROCESS = True
RING_ROWS = 16384  # 16 s at 1 kHz: the front's 100 Hz reader is never that far behind
LATENCY_WINDOW = 1000  # the cycles a report's sample → command percentiles cover


class RigLoopPort(Protocol):
    """What the controller node needs of its rig loop."""

    kind: str  # "compiled" or "python"
    core: Any  # ControllerCore's commands, state and settings (CompiledLoop: itself)

    def bind(self, bridge) -> None:
        """Before the bridge opens its bus: take its samples (or its cycle) from now."""

    def call(self, fn: Callable[[], Any], timeout: float = 1.0) -> Any:
        """Run ``fn`` on the core at a cycle boundary; its result."""

    def refuses(self, settings: ControllerSettings) -> str:
        """Why this loop cannot run ``settings`` ("" when it can)."""

    def drain(self) -> list[Cycle]:
        """The cycles since the last drain that this process publishes."""

    def diagnostics(self) -> dict[str, object]:
        """The loop's counters and its sample → command times [s] (``latencies``)."""

    def command_zero(self) -> None:
        """Zero current now (a state change outside a cycle left the core idle)."""

    @property
    def timing_report(self) -> dict[str, str]:
        """What the OS granted the loop where it runs in a process of its own (SCHED_FIFO,
        CPUs, mlockall: :class:`controller.timing.Timing`'s report); empty in this one."""


def loop_choice(choice: str, settings: ControllerSettings, sync_mode: str,
                interface: str) -> tuple[str, str]:
    """(``compiled`` or ``python``, why not compiled) for the ``loop_kernel`` parameter.

    ValueError (one line) when ``compiled`` is asked for and cannot run."""
    if choice not in LOOP_KERNELS:
        raise ValueError(f"loop_kernel = {choice!r} must be one of {LOOP_KERNELS}")
    why = kernel_problem(settings)
    if not why and sync_mode != "periodic":
        why = f"the compiled rig cycle runs on the periodic SYNC, not sync_mode {sync_mode}"
    if not why and interface not in LOOP_INTERFACES:
        why = (f"the compiled rig cycle speaks {' or '.join(LOOP_INTERFACES)}, not "
               f"interface {interface}")
    if choice == "python" or (choice == "auto" and why):
        return "python", why or "loop_kernel python"
    if why:
        raise ValueError(f"loop_kernel = compiled: {why}")
    return "compiled", ""


def make_rig_loop(choice: str, rig: RigParameters, settings: ControllerSettings,
                  bus: tuple[str, str], late_limit: int = 10,
                  front_timeout_s: float = FRONT_TIMEOUT_S, front_action: str = "hold",
                  thread_setup: Callable[[str], Any] | None = None,
                  loop_process: TimingSettings | None = None) -> tuple[RigLoopPort, str]:
    """The rig loop ``loop_kernel`` = ``choice`` asks for on ``bus`` (the bridge's sync_mode
    and interface), and why it is not the compiled one ("" when it is).

    ``loop_process``: the compiled kernel's own process and its timing (None: a thread of
    this one). ValueError (one line) for a front action, or a compiled loop, that cannot
    be."""
    if front_action not in b.ACTION_CODES:  # checked whichever loop runs
        raise ValueError(f"loop_front_action = {front_action!r} must be one of "
                         f"{tuple(b.ACTION_CODES)}")
    kind, why = loop_choice(choice, settings, *bus)
    if kind == "compiled":
        return CompiledLoop(rig, settings, late_limit, front_timeout_s, front_action,
                            thread_setup=thread_setup, loop_process=loop_process), why
    return PythonLoop(ControllerCore(rig, settings), late_limit,
                      thread_setup=thread_setup), why


def check_rate(settings: ControllerSettings, bridge) -> None:
    """The cycle rate has one owner, the bridge's SYNC period: ValueError (one line) when
    the controller's ``control_rate_hz`` differs from it."""
    sync_hz = 1.0 / bridge.bus_settings.sync_period_s
    if round(1e9 / settings.control_rate) != round(1e9 * bridge.bus_settings.sync_period_s):
        raise ValueError(f"the controller's control_rate_hz = {settings.control_rate:g} Hz "
                         f"differs from the bridge's SYNC at {sync_hz:g} Hz: the SYNC "
                         f"period sets the rate, give both nodes the same control_rate_hz")


def _rate_refused(settings: ControllerSettings, bridge) -> str:
    """:func:`check_rate` as a parameter set's refusal ("" when the rate is the SYNC's,
    or no bridge is bound yet: binding checks it)."""
    if bridge is None:
        return ""
    try:
        check_rate(settings, bridge)
    except ValueError as exc:
        return str(exc)
    return ""


class PythonLoop(RigLoop):
    """:class:`RigLoop` as a port: it commands the bridge it is bound to."""

    kind = "python"

    def __init__(self, core, late_limit: int = 10,
                 thread_setup: Callable[[str], Any] | None = None) -> None:
        self._bridge = None
        super().__init__(core, self._command_bridge, late_answers=self._late_count,
                         late_limit=late_limit, thread_setup=thread_setup,
                         hold=self._hold_bridge)

    def bind(self, bridge) -> None:
        check_rate(self.core.settings, bridge)
        self._bridge = bridge
        bridge.on_sample = self.on_sample

    def _command_bridge(self, i_v: float, stamp_ns: int) -> None:
        if self._bridge is not None:
            self._bridge.command(i_v, stamp_ns)

    def _hold_bridge(self) -> None:
        if self._bridge is not None:
            self._bridge.hold()

    def command_zero(self) -> None:
        self._command_bridge(0.0, 0)

    @property
    def timing_report(self) -> dict[str, str]:
        return {}  # the loop is a thread of this process: the node's Timing says it

    def _late_count(self) -> int:
        return self._bridge.counters.late_answers if self._bridge is not None else 0

    def refuses(self, settings: ControllerSettings) -> str:
        return _rate_refused(settings, self._bridge)

    def diagnostics(self) -> dict[str, object]:
        return {"loop_kernel": self.kind, "loop_cycles": self.cycles,
                "late_in_a_row": self.late_in_a_row, "latencies": self.latencies,
                "dropped": self.dropped}


class CompiledLoop:
    """The compiled rig cycle as a port and as the node's core (module docstring).

    Before :meth:`bind` (the bridge not configured) it is DISABLED and refuses
    to enable. ``front_timeout_s`` / ``front_action``: no beat from this process
    for that long and the kernel trips with that action
    (:meth:`RigCycle.serve` beats)."""

    kind = "compiled"
    force_mode = False

    def __init__(self, rig: RigParameters, settings: ControllerSettings,
                 late_limit: int = 10, front_timeout_s: float = FRONT_TIMEOUT_S,
                 front_action: str = "hold",
                 thread_setup: Callable[[str], Any] | None = None,
                 loop_process: TimingSettings | None = None) -> None:
        if problem := kernel_problem(settings):
            raise ValueError(problem)
        self._loop_process = loop_process
        self.rig = rig
        self.settings = settings
        self.core = self
        self._late_limit = late_limit
        self._front = (front_timeout_s, front_action)
        self._thread_setup = thread_setup
        self.cycle: RigCycle | None = None
        self.ring = CycleRing.create(RING_ROWS, len(RECORD))
        self._own_ring = True  # drained here; False: the monitoring process reads it
        self._bridge = None
        self._names = {name: VALUES + k for k, name in enumerate(RECORD)}
        self._latency_seen = 0  # the ring's rows whose latency a report took
        # the kernel's thread (or process) at the last report: its id, when, its CPU [s]
        self._cpu_seen = (0, time.monotonic(), 0.0, 0.0)
        self.kernel_work_share: float | None = None  # the last share's own-work part

    def use_ring(self, ring: CycleRing) -> None:
        """Write the cycles into ``ring`` (the monitoring process's), not one's own: the
        kernel's rows go there with names id 0, :data:`kernel.RECORD`."""
        if self.cycle is not None:
            raise RuntimeError("the ring is chosen before the bridge is configured")
        self.ring.release()
        self.ring, self._own_ring = ring, False

    def bind(self, bridge) -> None:
        check_rate(self.settings, bridge)
        valve = bridge.devices.valve
        self.cycle = RigCycle(bridge.devices, self.rig, self.settings, valve.rated_current,
                              bridge.full_scale, late_limit=self._late_limit,
                              front_timeout_s=self._front[0], front_action=self._front[1],
                              ring=self.ring, thread_setup=self._thread_setup,
                              loop_process=self._loop_process)
        self._bridge = bridge
        bridge.cycle = self.cycle

    def close(self) -> None:
        if self._own_ring:
            self.ring.release()

    # ------------------------------------------------------------ the port

    def call(self, fn: Callable[[], Any], timeout: float = 1.0) -> Any:
        return fn()  # each command is a request the kernel runs at its next boundary

    def refuses(self, settings: ControllerSettings) -> str:
        why = kernel_problem(settings)
        if why:
            return f"{why} (loop_kernel compiled)"
        return _rate_refused(settings, self._bridge)

    def drain(self) -> list[Cycle]:
        if not self._own_ring:
            return []
        stamps, rows = self.ring.read()
        out = []
        names = self._names
        for stamp, row in zip(stamps.tolist(), rows.tolist(), strict=True):
            out.append(Cycle(stamp, row[0], row[1], row[2], row[3],
                             {name: row[k] for name, k in names.items()}))
        return out

    @property
    def cycles(self) -> int:
        return self._counter(b.B_SAMPLES, "bus")

    @property
    def dropped(self) -> int:
        return self.ring.dropped

    @property
    def late_in_a_row(self) -> int:
        return self._counter(b.B_LATE_ROW, "bus")

    @property
    def latencies(self) -> deque[float]:
        """The sample → command times [s] of the cycles since the last call (the latest
        :data:`LATENCY_WINDOW` of them), read beside the ring's reader, which they leave
        where it is."""
        written = self.ring.written
        n = min(written - self._latency_seen, LATENCY_WINDOW, self.ring.rows.shape[0])
        self._latency_seen = written
        if n <= 0:
            return deque()
        rows = np.arange(written - n, written) % self.ring.rows.shape[0]
        return deque((self.ring.rows[rows, self._names["latency_us"]] * 1e-6).tolist())

    def kernel_cpu_share(self) -> float | None:
        """The kernel thread's CPU since the last call, as a share of one core; None at
        the first call that sees it (a loop process's start-up, its imports and numba's
        cache, is no cycle's work), while there is none and once it is gone."""
        now = time.monotonic()
        cycle = self.cycle
        kernel = cycle.native_id if cycle is not None and cycle.native_id else 0
        cpu = thread_cpu_seconds(kernel, cycle.loop_process is not None) if kernel else 0.0
        work = cycle.counters["work_ns"] * 1e-9 if kernel else 0.0
        (seen, then, before, worked), self._cpu_seen = self._cpu_seen, (kernel, now, cpu,
                                                                        work)
        if not kernel or kernel != seen or not now > then or cpu < before:
            self.kernel_work_share = None
            return None  # (less than before: the thread or process is gone)
        # of which the cycles' own work (the kernel's work_ns): the rest is the OS's,
        # the bus's system calls and the waits' wake-ups
        self.kernel_work_share = (work - worked) / (now - then)
        return (cpu - before) / (now - then)

    def diagnostics(self) -> dict[str, object]:
        k = self.cycle.counters if self.cycle is not None else {}
        return {"loop_kernel": self.kind, "loop_cycles": self.cycles,
                "kernel_cpu_share": "none" if (share := self.kernel_cpu_share()) is None
                else f"{share:.3f}",
                "kernel_work_share": "none" if share is None else
                f"{self.kernel_work_share:.4f}",
                "late_in_a_row": self.late_in_a_row, "latencies": self.latencies,
                "dropped": self.dropped, "missing_samples": k.get("missing", 0),
                "lost_samples": k.get("lost", 0), "torn_settings": k.get("torn", 0),
                "front_lost": k.get("front_lost", 0), **self._process_report()}

    def _process_report(self) -> dict[str, object]:
        """The loop's own process: its pid, or why it is not running."""
        cycle = self.cycle
        if self._loop_process is None:
            return {"loop_process": "off: a thread of this process"}
        if cycle is None or not cycle.loop_report:
            return {"loop_process": "not started"}
        return {"loop_process": f"pid {cycle.native_id}" if cycle.running else
                (cycle.process_ended or "stopped")}

    @property
    def timing_report(self) -> dict[str, str]:
        return dict(self.cycle.loop_report) if self.cycle is not None else {}

    def command_zero(self) -> None:
        """Nothing to do: the kernel commands zero itself from its next cycle on."""

    def _counter(self, index: int, block: str = "counters") -> int:
        """The actuator's counter ``index`` (blocks.K_*), or the bus's (blocks.B_*)."""
        return int(self.cycle.blocks[block][index]) if self.cycle is not None else 0

    def _z(self, index: int) -> float:
        return float(self.cycle.blocks["state"][index]) if self.cycle is not None else math.nan

    # ------------------------------------------------------------ ControllerCore's face

    @property
    def state(self) -> str:
        return STATES[self._counter(b.K_STATE)]

    @property
    def fault_code(self) -> int:
        return self._counter(b.K_CAUSE) if self.state == "FAULT" else 0

    @property
    def fault_action(self) -> str:
        if self.state != "FAULT":
            return ""
        return next(a for a, n in b.ACTION_CODES.items() if n == self._counter(b.K_ACTION))

    @property
    def fault_cause(self) -> str:
        """The latched cause, in words (the kernel keeps its code and its counters)."""
        if self.state != "FAULT":
            return ""
        code, s = self.fault_code, self.settings
        lim = s.limits
        kind = FAULT_CAUSES[code] if 0 <= code < len(FAULT_CAUSES) else str(code)
        words = {
            "position": f"position outside soft limits [{lim.position_min}, "
                        f"{lim.position_max}] m",
            "pressure": f"a pressure outside [{lim.pressure_min:.4g}, "
                        f"{lim.pressure_max:.4g}] Pa",
            "tracking_error": f"tracking error beyond {lim.tracking_error_max * 1e3:.3f} mm",
            "saturation": f"current saturated for more than {lim.saturation_time_max} s",
            "stale_data": f"stale sensor data: no sample for more than "
                          f"{lim.stale_periods} periods",
            "bad_input": "bad input: a sample outside its channel's live range",
            "overrun": f"overrun: {self._late_limit} cycles in a row answered after the "
                       f"next SYNC (late_limit {self._late_limit})",
        }
        if kind == "external":
            k = self.cycle.counters if self.cycle is not None else {}
            if k.get("bus_down"):
                return "external: the loop's socket failed (bus down)"
            if k.get("front_lost"):
                return (f"external: no beat from the front for {self._front[0]:g} s "
                        f"(front_action {self._front[1]})")
            fault = getattr(self._bridge, "fault", "")
            return f"external: {fault}" if fault else \
                "external: the reference ran dry (the front stopped filling it)"
        return words.get(kind, kind) + " (in the compiled cycle)"

    def _request(self, code: int, timeout: float = 1.0, **kw) -> bool:
        if self.cycle is None or not self.cycle.running:
            return False
        try:
            return self.cycle.request(code, timeout, **kw)
        except TimeoutError:
            return False

    def enable(self, now: float | None = None) -> tuple[bool, str]:
        if self.state != "DISABLED":
            return False, f"enable needs DISABLED, state is {self.state}"
        if self.cycle is None or not self._z(b.Z_HAVE_X):
            return False, "enable needs a position measurement first"
        if not self._request(b.R_ENABLE):
            return False, (f"enable needs fresh measurements: none for more than "
                           f"{self.settings.limits.stale_periods} periods")
        return True, f"HOLD at x_p = {self._z(b.Z_HOLD_X):.6f} m"

    def start(self) -> tuple[bool, str]:
        if self.cycle is None or self.state != "HOLD":
            return False, f"start needs HOLD, state is {self.state}"
        try:
            return self.cycle.start_reference()
        except TimeoutError as exc:
            return False, str(exc)

    def hold(self) -> tuple[bool, str]:
        if self.state not in ("HOLD", "RUN") or not self._request(b.R_HOLD):
            return False, f"hold needs HOLD or RUN, state is {self.state}"
        return True, f"HOLD at x_p = {self._z(b.Z_HOLD_X):.6f} m"

    def disable(self) -> tuple[bool, str]:
        if self.state == "FAULT":
            return False, f"FAULT latched ({self.fault_cause}): reset first"
        if self.cycle is not None and self.cycle.running and not self._request(b.R_DISABLE):
            return False, "the rig cycle did not take the disable"
        return True, "DISABLED: zero current"

    def reset(self) -> tuple[bool, str]:
        if self.state != "FAULT":
            return False, f"nothing to reset, state is {self.state}"
        cause = self.fault_cause
        if not self._request(b.R_RESET):
            return False, "the rig cycle did not take the reset"
        return True, f"fault cleared ({cause}): DISABLED"

    def trip(self, cause: str, action: str, kind: str = "external") -> None:
        self._request(b.R_TRIP, arg=float(b.ACTION_CODES[action]),
                      cause=CAUSE_CODES[kind])

    def apply(self, settings: ControllerSettings) -> None:
        if self.cycle is not None:
            self.cycle.apply(settings)  # ValueError for what refuses() names
        self.settings = settings

    def set_setpoint(self, x: float) -> None:
        raise ValueError("the compiled rig cycle takes no set-point stream yet: run the "
                         "reference generators, or set loop_kernel python")

    def check_stale(self, now: float) -> None:
        """The kernel watches its own samples (stale_periods, at its boundary)."""

    def status_values(self) -> dict[str, float]:
        idle = self.state in ("DISABLED", "FAULT")
        x = self._z(b.Z_LAST_X) if self._z(b.Z_HAVE_X) else math.nan
        return {"state": float(self._counter(b.K_STATE)),
                "cause": float(self.fault_code), "x_p": x,
                "i_v": 0.0 if idle else math.nan}

