"""The compiled loop's CPU share on /diagnostics: cycles' work only."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from ehydraulic_control.cycle import loops


def test_the_share_leaves_out_the_start_up_and_says_none_once_the_kernel_is_gone(
        monkeypatch):
    """A loop process has spent a second importing before its first report: the first
    report that sees it says nothing, the next its cycles' share, and one after it ended
    (its CPU reads 0) nothing again, never 0 % or over 100 %."""
    cpu = {"s": 1.0}  # its start-up: imports and numba's cache
    monkeypatch.setattr(loops, "thread_cpu_seconds", lambda pid, process: cpu["s"])
    clock = {"t": 100.0}
    monkeypatch.setattr(time, "monotonic", lambda: clock["t"])
    loop = loops.CompiledLoop.__new__(loops.CompiledLoop)
    loop._cpu_seen = (0, clock["t"], 0.0, 0.0)
    work = {"work_ns": 7 * 10**8}  # the cycles' own work, the kernel's counter
    loop.cycle = SimpleNamespace(native_id=0, loop_process=object(), counters=work)
    assert loop.kernel_cpu_share() is None  # not started
    loop.cycle.native_id = 4242
    clock["t"] += 1.0
    assert loop.kernel_cpu_share() is None  # first seen: its start-up is no cycle's work
    clock["t"] += 1.0
    cpu["s"] += 0.05
    work["work_ns"] += 2 * 10**6
    assert loop.kernel_cpu_share() == pytest.approx(0.05)
    assert loop.kernel_work_share == pytest.approx(0.002)  # of which the cycles' work
    clock["t"] += 1.0
    cpu["s"] = 0.0  # gone
    assert loop.kernel_cpu_share() is None and loop.kernel_work_share is None
