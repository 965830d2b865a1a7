"""The rig loop: the controller core inside the bridge's sample callback, one thread.

Requests at a cycle boundary, monitoring that never blocks the loop, overruns
tripping the core, bad samples; then the loop on the virtual bus with the
bridge and the virtual rig.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from ehydraulic_control.canopen.process_data import Sample
from ehydraulic_control.controller.rig_loop import RigLoop
from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.controller.supervisor import CAUSE_CODES, ControllerCore
from ehydraulic_control.core.rig import default_rig

RIG = default_rig()
T0 = 1_797_000_000_000_000_000  # a stamp on a whole second [ns]


class Loop:
    """A loop whose commands land in ``sent`` and whose late count is ``late``."""

    def __init__(self, late_limit: int = 3, buffer: int = 8) -> None:
        self.sent: list[tuple[float, int]] = []
        self.late = 0
        self.now = 0.0
        self.core = ControllerCore(RIG, ControllerSettings(structure="pid"))
        self.holds = 0
        self.loop = RigLoop(self.core, lambda i, ns: self.sent.append((i, ns)),
                            late_answers=lambda: self.late, late_limit=late_limit,
                            buffer=buffer, clock=lambda: self.now, wall=lambda: self.now,
                            hold=self._hold)
        self.k = 0

    def _hold(self) -> None:
        self.holds += 1

    def cycle(self, x: float = 0.0, problems: tuple[str, ...] = ()) -> None:
        self.loop.on_sample(Sample(T0 + self.k * 1_000_000, x, 10e6, 10e6, problems))
        self.k += 1
        self.now += 0.001

    def run(self) -> None:
        """A first sample (enable holds the present position), then enable and start."""
        self.cycle()
        assert self.core.enable()[0] and self.core.start()[0], self.core.state


def test_each_sample_is_answered_with_its_stamp():
    lp = Loop()
    lp.run()
    for _ in range(5):
        lp.cycle()
    assert [ns for _, ns in lp.sent] == [T0 + k * 1_000_000 for k in range(6)]
    assert lp.core.state == "RUN" and lp.loop.cycles == 6
    assert all(math.isfinite(i) for i, _ in lp.sent)
    # the core counts from the first stamp's second: t = 0, 1 ms, …
    assert lp.core.last_measurement_time == pytest.approx(0.005)


def test_requests_run_at_a_cycle_boundary_while_cycles_run():
    lp = Loop()
    lp.run()
    lp.cycle()
    assert lp.loop.running  # a cycle within idle_s
    done = threading.Event()
    result = []

    def ask() -> None:
        result.append(lp.loop.call(lambda: (lp.loop.cycles, lp.core.hold()), timeout=5.0))
        done.set()

    caller = threading.Thread(target=ask)
    caller.start()
    time.sleep(0.05)  # the caller waits: nothing runs it between cycles
    assert not done.is_set() and lp.core.state == "RUN"
    lp.cycle()  # the boundary: the request runs before this cycle's step
    assert done.wait(2.0)
    caller.join()
    (cycles, (ok, _)), = result
    assert cycles == 2 and ok and lp.core.state == "HOLD"


def test_requests_run_at_once_while_no_cycle_runs():
    lp = Loop()
    assert not lp.loop.running
    lp.cycle()
    lp.now += 1.0  # no cycle since
    assert lp.loop.call(lp.core.enable)[0] and lp.core.state == "HOLD"
    lp.cycle()
    lp.now += 1.0  # the loop stopped a second ago
    assert lp.loop.call(lambda: 42) == 42


def test_a_request_that_raises_hands_the_error_back():
    lp = Loop()

    def bad() -> None:
        raise ValueError("refused")

    with pytest.raises(ValueError, match="refused"):
        lp.loop.call(bad)


def test_new_settings_reach_the_law_between_two_steps():
    lp = Loop()
    lp.run()
    lp.cycle()
    law = lp.core.law
    settings = replace(lp.core.settings, delay_samples=2)
    threading.Timer(0.02, lp.cycle).start()  # the loop's next cycle, from its own thread
    lp.loop.call(lambda: lp.core.apply(settings), timeout=5.0)
    assert lp.core.law is not law and lp.core.settings.delay_samples == 2


def test_monitoring_drops_the_oldest_and_counts():
    lp = Loop(buffer=4)
    for k in range(6):
        lp.cycle(x=k * 1e-6)
    assert lp.loop.dropped == 2
    kept = lp.loop.drain()
    assert [c.x_p for c in kept] == [k * 1e-6 for k in range(2, 6)]  # the newest, in order
    assert all(c.stamp_ns == T0 + (k + 2) * 1_000_000 for k, c in enumerate(kept))
    assert [c.i_v for c in kept] == [i for i, _ in lp.sent[2:]]
    assert lp.loop.drain() == [] and lp.loop.dropped == 2
    lp.cycle()
    assert len(lp.loop.drain()) == 1 and lp.loop.dropped == 2  # room again: none dropped


def test_late_limit_lates_in_a_row_trip_the_core():
    lp = Loop(late_limit=3)
    lp.run()
    lp.cycle()
    for _ in range(2):
        lp.late += 1
        lp.cycle()
    assert lp.core.state == "RUN" and lp.loop.late_in_a_row == 2
    lp.cycle()  # on time: the run starts again
    assert lp.loop.late_in_a_row == 0
    for _ in range(2):
        lp.late += 1
        lp.cycle()
    assert lp.core.state == "RUN"
    lp.late += 1
    lp.cycle()
    assert lp.core.state == "FAULT" and lp.core.fault_code == CAUSE_CODES["overrun"]
    assert lp.core.fault_cause == ("overrun: 3 cycles in a row answered after the next SYNC "
                                   "(late_limit 3)")
    # the valve to zero and HOLD in the same cycle, and no command after it while FAULT
    assert lp.holds == 1 and lp.loop.held
    n = len(lp.sent)
    for _ in range(3):
        lp.cycle()
    assert len(lp.sent) == n and lp.holds == 1
    assert lp.core.reset()[0]  # reset: commands go out again (zero, DISABLED)
    lp.cycle()
    assert len(lp.sent) == n + 1 and lp.sent[-1][0] == 0.0 and not lp.loop.held


def test_lates_while_disabled_do_not_trip():
    lp = Loop(late_limit=2)
    for _ in range(5):
        lp.late += 1
        lp.cycle()
    assert lp.core.state == "DISABLED" and not lp.core.fault_cause


def test_a_bad_sample_trips_the_core_and_commands_zero():
    lp = Loop()
    lp.run()
    lp.cycle()
    lp.cycle(x=math.nan, problems=("p_b: cable break (raw -8192 outside the live range "
                                   "-819..32767)",))
    assert lp.core.state == "FAULT" and lp.core.fault_code == CAUSE_CODES["bad_input"]
    assert "p_b: cable break" in lp.core.fault_cause and lp.sent[-1][0] == 0.0
    assert math.isnan(lp.loop.drain()[-1].status["x_d"])


def test_a_late_limit_below_one_is_refused():
    with pytest.raises(ValueError, match="late_limit = 0 must be at least 1"):
        RigLoop(ControllerCore(RIG, ControllerSettings()), lambda i, ns: None, late_limit=0)


def test_latency_is_kept_per_cycle():
    lp = Loop()
    lp.cycle()
    assert list(lp.loop.latencies) == [0.0]  # the fake clock does not move within a cycle


# ------------------------------------------------------------------ on the virtual bus


def test_the_loop_tracks_the_tanh_step_through_the_bridge():
    """Bridge + loop in the CAN thread + virtual rig, periodic SYNC at 1 kHz."""
    from test_can import Chain, _wait

    c = Chain(structure="pid", control=False)
    try:
        loop = RigLoop(c.core, c.bridge.command,
                       late_answers=lambda: c.bridge.counters.late_answers, late_limit=50)
        c.bridge.on_sample = loop.on_sample
        c.start()
        assert loop.call(c.core.enable, timeout=5.0)[0]
        assert loop.call(c.core.start, timeout=5.0)[0]
        rows: list = []

        def monitor() -> bool:
            rows.extend(loop.drain())
            return sum(r.status.get("state") == 2.0 for r in rows) >= 500

        assert _wait(monitor, 15.0), (c.core.state, c.core.fault_cause)
        run = [r for r in rows if r.status.get("state") == 2.0][:500]
        e = np.array([r.status["e"] for r in run])
        assert np.max(np.abs(e)) < 1e-3 and c.core.state == "RUN"
        assert not c.bridge.fault and loop.cycles >= 500
        assert np.all(np.diff([r.stamp_ns for r in run]) == 1_000_000)  # every cycle kept
    finally:
        c.close()


def test_thread_setup_runs_once_in_each_thread_that_drives_the_loop():
    """Priority and CPUs go to the thread that runs the cycles, before its first one; a
    new receive thread (the bus reopened) gets them too."""
    lp = Loop()
    seen: list[tuple[str, int, int]] = []  # name, thread, cycles before the call
    lp.loop.thread_setup = lambda name: seen.append((name, threading.get_ident(),
                                                     lp.loop.cycles))
    lp.cycle()
    lp.cycle()
    assert seen == [("loop", threading.get_ident(), 0)]
    other = threading.Thread(target=lp.cycle)
    other.start()
    other.join()
    assert len(seen) == 2 and seen[1][0] == "loop" and seen[1][1] == other.ident
    assert seen[1][2] == 2  # before that thread's first cycle


def test_stamps_of_today_give_the_reference_the_precision_of_stamps_near_zero():
    """The core counts from the first stamp's whole second: epoch nanoseconds as seconds
    would resolve 0.24 µs. The same 2 Hz sine, from a stamp of today and from one near
    zero (both 0.25 s past a second), to 1e-12 m."""
    from ehydraulic_control.controller.settings import ReferenceSettings

    def x_d(first_ns: int) -> list[float]:
        core = ControllerCore(RIG, ControllerSettings(
            structure="pid", reference=ReferenceSettings(type="sine", frequency=2.0)))
        loop = RigLoop(core, lambda i, ns: None, clock=lambda: 0.0, wall=lambda: 0.0)
        loop.on_sample(Sample(first_ns, 0.0, 10e6, 10e6, ()))
        assert core.enable()[0] and core.start()[0]
        for k in range(1, 40):
            loop.on_sample(Sample(first_ns + k * 1_000_000, 0.0, 10e6, 10e6, ()))
        return [c.status["x_d"] for c in loop.drain()[1:]]

    today, near_zero = x_d(T0 + 250_000_000), x_d(1_250_000_000)
    assert today == pytest.approx(near_zero, abs=1e-12, rel=0)
    assert len(set(today)) == len(today)  # the sine moves every cycle


def test_latency_is_the_time_from_arrival_to_the_command():
    lp = Loop()
    ticks = iter([10.0, 10.25, 11.0, 11.5])  # arrival, after the command; twice
    lp.loop.clock = lambda: next(ticks)
    lp.cycle()
    lp.cycle()
    assert list(lp.loop.latencies) == [0.25, 0.5]


def test_a_large_buffer_counts_a_drop_only_when_full():
    """A buffer longer than the small integers Python keeps alike (a test by identity
    would never see it full)."""
    lp = Loop(buffer=300)
    for _ in range(301):
        lp.cycle()
    assert lp.loop.dropped == 1 and len(lp.loop.drain()) == 300


def test_a_late_limit_of_one_is_allowed():
    loop = RigLoop(ControllerCore(RIG, ControllerSettings()), lambda i, ns: None, late_limit=1)
    assert loop.late_limit == 1


def test_the_defaults_are_the_documented_ones():
    loop = RigLoop(ControllerCore(RIG, ControllerSettings()), lambda i, ns: None)
    assert (loop.late_limit, loop._buffer.maxlen, loop.idle_s, loop.latencies.maxlen) == \
        (10, 4096, 0.05, 10_000)
    assert (loop.late_in_a_row, loop._late_seen, loop.cycles, loop.dropped) == (0, 0, 0, 0)


def test_running_means_a_cycle_within_idle_s_not_on_it():
    lp = Loop()
    lp.loop.idle_s = 0.5
    lp.now = 1.0
    lp.cycle()  # the cycle at 1.0; the fake clock moves on to 1.001
    lp.now = 1.25
    assert lp.loop.running
    lp.now = 1.5  # exactly idle_s after it
    assert not lp.loop.running


def test_a_late_count_that_starts_again_is_no_late_answer():
    """A new bridge (configured again) counts from zero: not a late cycle."""
    lp = Loop(late_limit=2)
    lp.run()
    lp.late = 5
    lp.cycle()
    assert lp.loop.late_in_a_row == 1
    lp.late = 0  # the new bridge's count
    lp.cycle()
    assert lp.loop.late_in_a_row == 0 and lp.core.state == "RUN"


def test_lates_that_ran_on_while_disabled_trip_at_the_first_late_once_running():
    lp = Loop(late_limit=2)
    lp.cycle()
    for _ in range(4):  # late while DISABLED: counted, no trip
        lp.late += 1
        lp.cycle()
    assert lp.loop.late_in_a_row == 4 and lp.core.state == "DISABLED"
    assert lp.core.enable()[0] and lp.core.start()[0]
    lp.late += 1
    lp.cycle()
    assert lp.core.state == "FAULT" and lp.core.fault_code == CAUSE_CODES["overrun"]


def test_a_request_that_raises_at_a_cycle_boundary_hands_the_error_back():
    lp = Loop()
    lp.run()
    lp.cycle()  # cycles run: the request waits for the next one, in the loop's thread

    def bad() -> None:
        raise ValueError("refused at the boundary")

    threading.Timer(0.02, lp.cycle).start()
    with pytest.raises(ValueError, match="refused at the boundary"):
        lp.loop.call(bad, timeout=5.0)


def _real_clock_loop(idle_s: float) -> tuple[RigLoop, ControllerCore]:
    core = ControllerCore(RIG, ControllerSettings(structure="pid"))
    return RigLoop(core, lambda i, ns: None, idle_s=idle_s), core


def _sample(k: int) -> Sample:
    return Sample(T0 + k * 1_000_000, 0.0, 10e6, 10e6, ())


def test_a_request_runs_in_the_loops_thread_while_it_cycles_and_in_the_callers_else():
    loop, _ = _real_clock_loop(idle_s=0.5)
    here = threading.get_ident()
    assert loop.call(threading.get_ident) == here  # no cycle yet: at once, in this thread
    stop = threading.Event()

    def cycles() -> None:
        k = 0
        while not stop.is_set():
            loop.on_sample(_sample(k))
            k += 1
            time.sleep(0.005)

    cycler = threading.Thread(target=cycles)
    cycler.start()
    try:
        assert spin_wait(lambda: loop.running, 5.0)
        assert loop.call(threading.get_ident, timeout=5.0) == cycler.ident
    finally:
        stop.set()
        cycler.join()


def test_a_request_waiting_for_a_loop_that_stops_runs_in_the_callers_thread():
    loop, _ = _real_clock_loop(idle_s=0.05)
    loop.on_sample(_sample(0))  # running now, and no cycle after it
    t0 = time.perf_counter()
    assert loop.call(threading.get_ident, timeout=5.0) == threading.get_ident()
    assert time.perf_counter() - t0 < 4.0  # once idle, not at the timeout


def test_a_request_the_running_loop_never_reaches_times_out():
    """A loop that counts as running (idle_s longer than the wait) but takes no cycle."""
    loop, _ = _real_clock_loop(idle_s=5.0)
    loop.on_sample(_sample(0))
    ran = []
    t0 = time.perf_counter()
    with pytest.raises(TimeoutError, match=r"did not run the request within 0\.2 s"):
        loop.call(lambda: ran.append(1), timeout=0.2)
    assert 0.15 <= time.perf_counter() - t0 < 3.0 and ran == []
    loop.on_sample(_sample(1))  # the cancelled request does not run later either
    assert ran == []


def spin_wait(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.001)
    return condition()


@pytest.mark.parametrize("first_ns", [T0 + 250_000_000, 1_000_000])
def test_the_core_counts_seconds_from_the_first_stamps_whole_second(first_ns):
    """t of the core = (stamp − the first stamp's whole second) × 1e-9, exactly; a
    run of simulated time (stamps from 1 ms) counts from 0."""
    core = ControllerCore(RIG, ControllerSettings(structure="pid"))
    seen: list[float] = []
    step = core.step

    def spy(t, *args, **kwargs):
        seen.append(t)
        return step(t, *args, **kwargs)

    core.step = spy
    loop = RigLoop(core, lambda i, ns: None, clock=lambda: 0.0, wall=lambda: 0.0)
    for k in (0, 1, 1000):
        loop.on_sample(Sample(first_ns + k * 1_000_000, 0.0, 10e6, 10e6, ()))
    base = (first_ns % 1_000_000_000) * 1e-9
    assert seen == pytest.approx([base, base + 0.001, base + 1.0], abs=1e-12, rel=0)


def test_drain_stops_at_a_buffer_another_thread_emptied():
    """The race drain guards: the deque emptied between the check and popleft."""
    loop = RigLoop(ControllerCore(RIG, ControllerSettings(structure="pid")),
                   lambda i, ns: None, clock=lambda: 0.0, wall=lambda: 0.0)

    class Emptied:
        def __len__(self) -> int:  # looks full
            return 1

        def popleft(self):
            raise IndexError("pop from an empty deque")

    loop._buffer = Emptied()
    result: list = []
    worker = threading.Thread(target=lambda: result.append(loop.drain()), daemon=True)
    worker.start()
    worker.join(5.0)
    assert result == [[]]  # it returned, with nothing


def test_without_a_bridge_no_cycle_is_late():
    """The default late count is none at all: a loop of late_limit 1 never trips on it."""
    core = ControllerCore(RIG, ControllerSettings(structure="pid"))
    loop = RigLoop(core, lambda i, ns: None, late_limit=1, clock=lambda: 0.0,
                   wall=lambda: 0.0)
    loop.on_sample(Sample(T0, 0.0, 10e6, 10e6, ()))
    assert loop.late_in_a_row == 0
    assert core.enable()[0] and core.start()[0]
    for k in range(1, 5):
        loop.on_sample(Sample(T0 + k * 1_000_000, 0.0, 10e6, 10e6, ()))
    assert core.state == "RUN" and loop.late_in_a_row == 0 and not loop.held


def test_a_request_runs_at_once_not_after_idle_s_when_no_loop_runs():
    """No loop: the request runs in the caller's thread at once. With idle_s = 3 s, a
    request queued and waited for would take 3 s (the bound here: 1.5 s)."""
    loop = RigLoop(ControllerCore(RIG, ControllerSettings(structure="pid")),
                   lambda i, ns: None, idle_s=3.0)
    t0 = time.monotonic()
    assert loop.call(lambda: threading.get_ident()) == threading.get_ident()
    assert time.monotonic() - t0 < 1.5
    assert loop.call(lambda: 7, timeout=10.0) == 7 and time.monotonic() - t0 < 3.0


def test_a_request_waits_for_a_running_loop_until_its_deadline_not_less():
    """The loop runs (its last cycle is recent) but has not reached the request: the
    caller waits, waking every idle_s, until the loop serves it or the deadline (the
    default, 1 s of the loop's clock) passes."""
    lp = Loop()
    lp.cycle()  # running from here, on the frozen clock
    result: list = []

    def ask():
        try:
            result.append(lp.loop.call(lambda: 42))
        except TimeoutError as exc:
            result.append(exc)

    waiter = threading.Thread(target=ask, daemon=True)
    waiter.start()
    time.sleep(0.3)  # six wake-ups of idle_s 0.05, no time on the loop's clock
    assert waiter.is_alive() and result == []
    lp.cycle()  # the next cycle boundary serves it
    waiter.join(5.0)
    assert result == [42]
    # and the default deadline: 1 s of the loop's clock
    late = threading.Thread(target=ask, daemon=True)
    lp.cycle()
    late.start()
    time.sleep(0.2)
    lp.now += 0.9
    lp.loop._last_cycle = lp.now  # still running at 0.9 s
    time.sleep(0.2)
    assert late.is_alive()
    lp.now += 0.2
    lp.loop._last_cycle = lp.now  # running, 1.1 s after the request: past the deadline
    late.join(5.0)
    assert isinstance(result[-1], TimeoutError) and "within 1 s" in str(result[-1])


def test_a_core_in_fault_before_the_first_sample_still_gets_its_zero_out():
    """The loop starts held by nothing: a core that tripped before the first sample
    commands zero through the loop like any other cycle."""
    lp = Loop()
    lp.core.trip("tripped before the loop ran", "disable", "external")
    lp.cycle()
    assert lp.sent == [(0.0, T0)] and not lp.loop.held
