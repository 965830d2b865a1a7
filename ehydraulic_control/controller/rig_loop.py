"""The rig loop: the controller inside the CAN bridge's cycle, in one thread (no rclpy).

ros2_control's read → update → write in one thread at a fixed rate, for the CAN
rig: each SYNC's sample (read) goes straight to the :class:`ControllerCore`
(update) and its current straight to the valve's RPDO (write), in the thread that
received the sample, with no message in between. Everything else reaches the loop
at a cycle boundary or leaves it without blocking:

- **Requests** (new settings, enable, start, hold, disable, reset, a set-point)
  come from other threads through :meth:`RigLoop.call`: queued, run by the loop
  before its next step, the caller waiting for the result. While no cycle runs
  (none for ``idle_s``) they run at once in the caller's thread, under the
  same lock the loop steps under, so the core never sees two threads at once.
- **Monitoring**: each cycle's sample, command and status go to a bounded
  buffer (:meth:`drain` empties it from another thread). When it is full the
  oldest entry goes and is counted (``dropped``): the loop never waits for
  its readers.
- **Overruns**: the bridge counts the SYNCs that went out before the last
  sample was answered (``late_answers``). ``late_limit`` such cycles in a row
  trip the core (latched, with a named cause) and send the valve to zero and
  HOLD (``hold``); no command goes out until the core is reset.

The time from a sample's arrival to its command on the bus is kept per cycle
(:attr:`latencies`, seconds) for the node's diagnostics.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

from ehydraulic_control.controller.supervisor import ControllerCore

__all__ = ["Cycle", "RigLoop"]


@dataclass(frozen=True)
class Cycle:
    """What one cycle read, commanded and reported (for the monitoring thread)."""

    stamp_ns: int
    x_p: float
    p_b: float
    p_t: float
    i_v: float
    status: dict[str, float] = field(default_factory=dict)


class RigLoop:
    """The controller core driven by the bridge's samples (module docstring).

    ``command(i_v, stamp_ns)`` puts the current on the bus (the bridge's);
    ``late_answers()`` reads the bridge's late count; ``clock`` gives seconds for the
    loop's own timing, ``wall`` those of the core's stale check; ``thread_setup("loop")``
    runs in the loop's thread before its first cycle (priority, CPUs:
    :class:`controller.timing.Timing`); ``hold()`` sends the valve to zero and HOLD.
    """

    def __init__(self, core: ControllerCore, command: Callable[[float, int], Any],
                 late_answers: Callable[[], int] = lambda: 0, late_limit: int = 10,
                 buffer: int = 4096, idle_s: float = 0.05,
                 clock: Callable[[], float] = time.perf_counter,
                 wall: Callable[[], float] = time.time,
                 thread_setup: Callable[[str], Any] | None = None,
                 hold: Callable[[], Any] = lambda: None) -> None:
        if late_limit < 1:
            raise ValueError(f"late_limit = {late_limit} must be at least 1")
        self.core = core
        self._command = command
        self._late_answers = late_answers
        self.late_limit = late_limit
        self.idle_s = idle_s
        self.clock = clock
        self.wall = wall  # the time base of the core's stale check (the node's clock)
        self._lock = threading.Lock()
        self._requests: queue.SimpleQueue[tuple[Callable[[], Any], Future]] = \
            queue.SimpleQueue()
        self._buffer: deque[Cycle] = deque(maxlen=buffer)
        self.latencies: deque[float] = deque(maxlen=10_000)  # [s], drained by the node
        self.dropped = 0  # monitoring entries the buffer had no room for
        self.cycles = 0
        self.late_in_a_row = 0
        self._late_seen = 0
        self._epoch_ns: int | None = None
        self._last_cycle = -math.inf
        self.thread_setup = thread_setup  # run in the loop's thread at its first cycle
        self._hold = hold  # the valve to zero and HOLD (the overrun's reaction)
        self.held = False  # after an overrun: no command until the core leaves FAULT
        self._thread: int | None = None

    # ------------------------------------------------------------ the loop's thread

    def on_sample(self, sample) -> None:
        """One cycle: requests, the law, the command; then the monitoring entry."""
        arrived = self.clock()
        if self._thread != (ident := threading.get_ident()):  # a new thread (bus reopened)
            self._thread = ident
            if self.thread_setup is not None:
                self.thread_setup("loop")
        with self._lock:
            self._run_requests()
            core = self.core
            if self._epoch_ns is None:  # the core counts from the first stamp's second
                self._epoch_ns = sample.stamp_ns - sample.stamp_ns % 1_000_000_000
            t = (sample.stamp_ns - self._epoch_ns) * 1e-9
            late = self._late_answers()
            if late > self._late_seen:
                self.late_in_a_row += 1
            else:
                self.late_in_a_row = 0
            self._late_seen = late
            if self.late_in_a_row >= self.late_limit and core.state not in ("FAULT",
                                                                             "DISABLED"):
                core.trip(f"overrun: {self.late_in_a_row} cycles in a row answered after the "
                          f"next SYNC (late_limit {self.late_limit})", "disable", "overrun")
                self.held = True
                self._hold()  # zero and HOLD at once: the loop cannot be trusted to answer
            elif self.held and core.state != "FAULT":  # reset: commands go out again
                self.held = False
            if sample.problems:
                i_v = core.bad_input("; ".join(sample.problems))
                values = core.status_values() | {"i_v": i_v, "x_d": math.nan}
            else:
                result = core.step(t, sample.x_p, None, sample.p_b, sample.p_t,
                                   wall_time=self.wall())
                i_v, values = result.i_v, result.values
            if not self.held:
                self._command(i_v, sample.stamp_ns)
            self.latencies.append(self.clock() - arrived)
            self.cycles += 1
            self._last_cycle = arrived
        if len(self._buffer) == self._buffer.maxlen:
            self.dropped += 1
        self._buffer.append(Cycle(sample.stamp_ns, sample.x_p, sample.p_b, sample.p_t, i_v,
                                  values))

    def _run_requests(self) -> None:
        while True:
            try:
                fn, future = self._requests.get_nowait()
            except queue.Empty:
                return
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(fn())
                except Exception as exc:  # handed back to the caller
                    future.set_exception(exc)

    # ------------------------------------------------------------ other threads

    @property
    def running(self) -> bool:
        """A cycle ran within ``idle_s``."""
        return self.clock() - self._last_cycle < self.idle_s

    def call(self, fn: Callable[[], Any], timeout: float = 1.0) -> Any:
        """Run ``fn`` at the next cycle boundary and return its result (module docstring).

        TimeoutError when the loop stops before it gets there.
        """
        if not self.running:
            with self._lock:
                if not self.running:  # the loop may have started meanwhile
                    return fn()
        future: Future = Future()
        self._requests.put((fn, future))
        deadline = self.clock() + timeout
        while True:
            try:
                return future.result(timeout=min(self.idle_s, max(0.0, deadline
                                                                  - self.clock())))
            except TimeoutError:
                if not self.running and future.cancel():  # stopped: run it here
                    with self._lock:
                        self._run_requests()
                        return fn()
                if future.done():
                    return future.result()
                if self.clock() >= deadline and future.cancel():
                    raise TimeoutError(f"the rig loop did not run the request within "
                                       f"{timeout:.3g} s") from None

    def drain(self) -> list[Cycle]:
        """The cycles since the last drain, oldest first (another thread's)."""
        out = []
        while self._buffer:
            try:
                out.append(self._buffer.popleft())
            except IndexError:
                break
        return out
