"""Timing hygiene for the rig loop: what the OS grants, and what it refused.

The rig loop (:mod:`controller.rig_loop`) shares one Python process with rclpy's
executor. What keeps its cycle short, each optional and each reported:

- **garbage collection**: everything made before the loop starts is frozen
  (never scanned again) and the automatic collector is off; the node collects
  the youngest generation itself, off the loop, at 1 Hz (:meth:`Timing.collect`,
  timed);
- **GIL switch interval** (``sys.setswitchinterval``): how long the loop's
  thread may wait for the interpreter when a sample arrives;
- **SCHED_FIFO** at ``fifo_priority`` (1–98; 0 = off) for the loop's thread and
  the SYNC producer's, **CPU affinity** (``cpus``) for the same threads, and
  **mlockall** (no page faults in the loop).

Where the OS refuses one (no CAP_SYS_NICE, a memlock limit, a CPU that is not
there), the refusal is kept as one line naming the cause, and the loop runs on
without it: :attr:`Timing.report` holds one entry per item, :attr:`refused`
those that failed.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
import threading
import time
from dataclasses import dataclass

__all__ = ["Timing", "TimingSettings", "ordinary_thread", "thread_cpu_seconds"]

MCL_CURRENT, MCL_FUTURE = 1, 2  # <sys/mman.h>


@dataclass(frozen=True)
class TimingSettings:
    """The loop's timing options (module docstring); validated on construction."""

    switch_interval_s: float = 0.0005
    fifo_priority: int = 0
    lock_memory: bool = False
    cpus: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not 1e-6 <= self.switch_interval_s <= 0.1:
            raise ValueError(f"loop_switch_interval_s = {self.switch_interval_s!r} s must "
                             f"be in [1e-06, 0.1]")
        if not 0 <= self.fifo_priority <= 98:
            raise ValueError(f"loop_fifo_priority = {self.fifo_priority!r} must be 0 (off) "
                             f"or 1..98")
        if any(c < 0 for c in self.cpus) or len(set(self.cpus)) != len(self.cpus):
            raise ValueError(f"loop_cpus = {list(self.cpus)!r} must be distinct CPU numbers "
                             f">= 0")


def thread_cpu_seconds(native_id: int, process: bool = False) -> float:
    """User + system CPU of this process's thread ``native_id`` so far [s]; 0 once gone.
    ``process``: of the process ``native_id`` instead (a child, all its threads)."""
    try:
        with open(f"/proc/{native_id}/stat" if process else
                  f"/proc/self/task/{native_id}/stat") as f:
            stat = f.read()
    except OSError:
        return 0.0
    fields = stat.rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def ordinary_thread() -> None:
    """In the thread itself: the ordinary policy (SCHED_OTHER), whatever the process has.

    A node on topics runs its whole process at SCHED_FIFO (``fifo_priority``); a thread
    that computes off the cycle (the delay checks of a parameter set) must not hold a
    core at that priority, so that the executor's thread takes the CPU whenever a
    sample arrives. A policy the OS refuses to lower leaves it as it was."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        pass


def _os_error(exc: OSError) -> str:
    return f"refused: {exc.strerror or exc} (errno {exc.errno})"


class Timing:
    """Applies :class:`TimingSettings` to the process and to the loop's threads."""

    def __init__(self, settings: TimingSettings) -> None:
        self.settings = settings
        self.report: dict[str, str] = {}
        self.gc_ms_max = 0.0  # the longest collection of :meth:`collect` [ms]
        self._lock = threading.Lock()

    @property
    def refused(self) -> dict[str, str]:
        """The items the OS refused, each with its cause."""
        return {k: v for k, v in self.report.items() if v.startswith("refused")}

    def prepare_process(self) -> None:
        """Once, after the nodes exist and before the loop runs: gc, switch interval, memory."""
        gc.collect()
        gc.freeze()
        gc.disable()
        self.report["gc"] = "frozen at start, automatic collection off (generation 0 at 1 Hz)"
        sys.setswitchinterval(self.settings.switch_interval_s)
        self.report["switch_interval"] = f"{sys.getswitchinterval() * 1e3:.3g} ms"
        if not self.settings.lock_memory:
            self.report["mlockall"] = "off"
            return
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            errno = ctypes.get_errno()
            self.report["mlockall"] = _os_error(OSError(errno, os.strerror(errno)))
        else:
            self.report["mlockall"] = "current and future pages locked"

    def prepare_thread(self, name: str) -> None:
        """In the thread itself (the loop's, the SYNC producer's): priority and CPUs."""
        s = self.settings
        with self._lock:
            if s.fifo_priority:
                try:
                    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(s.fifo_priority))
                    self.report[f"fifo_{name}"] = f"SCHED_FIFO priority {s.fifo_priority}"
                except OSError as exc:
                    self.report[f"fifo_{name}"] = _os_error(exc)
            else:
                self.report.setdefault(f"fifo_{name}", "off")
            if s.cpus:
                try:
                    os.sched_setaffinity(0, s.cpus)
                    self.report[f"cpus_{name}"] = ",".join(map(str, s.cpus))
                except OSError as exc:
                    self.report[f"cpus_{name}"] = _os_error(exc)
            else:
                self.report.setdefault(f"cpus_{name}", "any")

    def collect(self) -> float:
        """A collection of the youngest generation (call it off the loop); its time [ms].

        Generation 0 only: what the loop and rclpy make and drop is freed by reference
        counting; a collection of the older generations holds the interpreter for
        milliseconds (4–14 ms measured in rig_controller), which the loop would wait.
        """
        t0 = time.perf_counter()
        gc.collect(0)
        ms = (time.perf_counter() - t0) * 1e3
        self.gc_ms_max = max(self.gc_ms_max, ms)
        return ms
