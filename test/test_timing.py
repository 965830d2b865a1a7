"""The rig loop's timing hygiene: what is asked of the OS, and a refusal named, not raised."""

from __future__ import annotations

import gc
import os
import sys

import pytest

from ehydraulic_control.controller import timing as timing_module
from ehydraulic_control.controller.timing import Timing, TimingSettings


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"fifo_priority": 99}, "loop_fifo_priority = 99"),
    ({"fifo_priority": -1}, "loop_fifo_priority = -1"),
    ({"cpus": (0, 0)}, "distinct"),
    ({"cpus": (-1,)}, "distinct CPU numbers >= 0"),
    ({"switch_interval_s": 0.0}, "loop_switch_interval_s = 0.0"),
    ({"switch_interval_s": 0.5}, "loop_switch_interval_s = 0.5"),
])
def test_settings_out_of_range_are_refused_by_name(kwargs, words):
    with pytest.raises(ValueError, match=words):
        TimingSettings(**kwargs)


def test_the_edges_of_the_ranges_are_accepted():
    TimingSettings(fifo_priority=98, cpus=(0, 1), switch_interval_s=1e-6)
    TimingSettings(fifo_priority=0, switch_interval_s=0.1)


def test_a_thread_gets_the_asked_priority_and_cpus(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "sched_setscheduler",
                        lambda pid, policy, param: calls.append((pid, policy,
                                                                 param.sched_priority)))
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cpus: calls.append((pid, cpus)))
    t = Timing(TimingSettings(fifo_priority=80, cpus=(1,)))
    t.prepare_thread("loop")
    assert calls == [(0, os.SCHED_FIFO, 80), (0, (1,))]  # 0: the calling thread
    assert t.report == {"fifo_loop": "SCHED_FIFO priority 80", "cpus_loop": "1"}
    assert t.refused == {}


def test_off_asks_nothing(monkeypatch):
    def refuse(*args):
        raise AssertionError("asked the OS")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    t = Timing(TimingSettings())
    t.prepare_thread("sync")
    assert t.report == {"fifo_sync": "off", "cpus_sync": "any"}


def test_refusals_are_named_and_the_thread_runs_on(monkeypatch):
    def no_nice(*args):
        raise PermissionError(1, "Operation not permitted")

    def no_cpu(*args):
        raise OSError(22, "Invalid argument")

    monkeypatch.setattr(os, "sched_setscheduler", no_nice)
    monkeypatch.setattr(os, "sched_setaffinity", no_cpu)
    t = Timing(TimingSettings(fifo_priority=50, cpus=(63,)))
    t.prepare_thread("loop")  # no exception
    assert t.refused == {"fifo_loop": "refused: Operation not permitted (errno 1)",
                         "cpus_loop": "refused: Invalid argument (errno 22)"}


def test_a_refusal_in_one_thread_stays_when_another_is_granted(monkeypatch):
    state = {"allow": False}

    def maybe(*args):
        if not state["allow"]:
            raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", maybe)
    t = Timing(TimingSettings(fifo_priority=50))
    t.prepare_thread("sync")
    state["allow"] = True
    t.prepare_thread("loop")
    assert t.refused == {"fifo_sync": "refused: Operation not permitted (errno 1)"}
    assert t.report["fifo_loop"] == "SCHED_FIFO priority 50"


class _Libc:
    def __init__(self, result: int) -> None:
        self.result, self.flags = result, None

    def mlockall(self, flags: int) -> int:
        self.flags = flags
        return self.result


@pytest.fixture
def restore_interpreter():
    switch = sys.getswitchinterval()
    yield
    sys.setswitchinterval(switch)
    gc.enable()
    gc.unfreeze()


@pytest.mark.parametrize(("result", "expected"), [
    (0, "current and future pages locked"),
    (-1, "refused: Cannot allocate memory (errno 12)"),
])
def test_process_preparation(monkeypatch, restore_interpreter, result, expected):
    libc = _Libc(result)
    monkeypatch.setattr(timing_module.ctypes, "CDLL", lambda *a, **k: libc)
    monkeypatch.setattr(timing_module.ctypes, "get_errno", lambda: 12)
    t = Timing(TimingSettings(switch_interval_s=0.0002, lock_memory=True))
    t.prepare_process()
    assert not gc.isenabled() and gc.get_freeze_count() > 0
    assert sys.getswitchinterval() == pytest.approx(0.0002)
    assert libc.flags == timing_module.MCL_CURRENT | timing_module.MCL_FUTURE == 3
    assert t.report["mlockall"] == expected
    assert t.report["switch_interval"] == "0.2 ms"
    assert ("mlockall" in t.refused) == (result != 0)


def test_memory_is_not_locked_unless_asked(monkeypatch, restore_interpreter):
    def refuse(*args, **kwargs):
        raise AssertionError("loaded libc")

    monkeypatch.setattr(timing_module.ctypes, "CDLL", refuse)
    t = Timing(TimingSettings())
    t.prepare_process()
    assert t.report["mlockall"] == "off" and t.refused == {}


def test_collect_is_timed_and_keeps_its_longest():
    t = Timing(TimingSettings())
    first = t.collect()
    assert first >= 0.0 and t.gc_ms_max == first
    t.gc_ms_max = 1e9
    t.collect()
    assert t.gc_ms_max == 1e9


def test_collect_times_generation_0_in_milliseconds(monkeypatch):
    """collect(): gc.collect(0), timed by perf_counter, in ms; the longest kept."""
    clock = iter([10.0, 10.0025, 20.0, 20.001])
    generations = []
    monkeypatch.setattr(timing_module.time, "perf_counter", lambda: next(clock))
    monkeypatch.setattr(timing_module.gc, "collect", lambda g=2: generations.append(g))
    t = Timing(TimingSettings())
    assert t.gc_ms_max == 0.0  # nothing collected yet
    assert t.collect() == pytest.approx(2.5, abs=1e-9) and t.gc_ms_max == pytest.approx(2.5)
    assert t.collect() == pytest.approx(1.0, abs=1e-9) and t.gc_ms_max == pytest.approx(2.5)
    assert generations == [0, 0]


def test_settings_are_frozen():
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        TimingSettings().fifo_priority = 50  # a live change is a new object, checked


def test_libc_is_loaded_with_errno_kept_and_a_fallback_name(monkeypatch, restore_interpreter):
    calls = []

    def cdll(name, **kwargs):
        calls.append((name, kwargs))
        return _Libc(0)

    monkeypatch.setattr(timing_module.ctypes, "CDLL", cdll)
    monkeypatch.setattr(timing_module.ctypes.util, "find_library", lambda name: None)
    Timing(TimingSettings(lock_memory=True)).prepare_process()
    # no name found: the glibc soname; use_errno, or a refusal would say errno 0
    assert calls == [("libc.so.6", {"use_errno": True})]


def test_a_threads_cpu_time_is_read_from_proc_as_the_kernel_counts_it():
    """``thread_cpu_seconds`` of this thread: its user + system time, as the thread's own
    CPU clock has it (to /proc's tick); a thread that is not there has none."""
    import threading
    import time

    from ehydraulic_control.controller.timing import thread_cpu_seconds

    me = threading.get_native_id()
    t_end = time.thread_time() + 0.2
    while time.thread_time() < t_end:  # busy, in both user and system time
        os.getppid()
    tick = 1.0 / os.sysconf("SC_CLK_TCK")
    clock = time.thread_time()
    assert abs(thread_cpu_seconds(me) - clock) <= 2 * tick + 0.01, (thread_cpu_seconds(me),
                                                                     clock)
    assert thread_cpu_seconds(2**22 + 12345) == 0.0  # no such thread


def test_a_threads_cpu_time_adds_user_and_system_and_survives_a_paren_in_its_name():
    """In a thread named with a ``)`` (the name field of /proc's stat may hold one), busy
    in user and in system time: at each of several readings /proc's user + system ticks
    equal the thread's own CPU clock to two ticks (each counter truncates on its own),
    which a bitwise or of the two counters misses as soon as they share a bit."""
    import ctypes
    import threading
    import time

    from ehydraulic_control.controller.timing import thread_cpu_seconds

    tick = 1.0 / os.sysconf("SC_CLK_TCK")
    seen: list[tuple[float, float, float]] = []

    def busy() -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        assert libc.prctl(15, b"cpu) (test", 0, 0, 0) == 0  # PR_SET_NAME
        me = threading.get_native_id()
        for _ in range(6):
            t_end = time.thread_time() + 0.1
            while time.thread_time() < t_end:
                os.stat("/")  # a system call: system time
                sum(range(50))  # and user time
            before = time.thread_time()
            value = thread_cpu_seconds(me)
            seen.append((before, value, time.thread_time()))

    worker = threading.Thread(target=busy)
    worker.start()
    worker.join()
    assert len(seen) == 6
    for before, value, after in seen:
        assert before - 2 * tick - 1e-9 <= value <= after + 1e-9, (before, value, after)
