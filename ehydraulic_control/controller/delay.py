"""The loop's transport delay, measured from what the valve's side reports (no rclpy).

Each command carries the stamp of the measurement it answers; plant_sim and the
CAN bridge report when they applied it (``/ehydraulic/servovalve_applied``).
The delay of one period is the time from that measurement to the instant its
command took the valve, in samples: 0 in lockstep, 1 for a synchronous RPDO
answered within its period, more when the answer came late or was missed.

The law covers a delay when its loop passes the gain check there
(:func:`checks.covered_delays`). A loop whose delay leaves that range for a
while is tripped by :meth:`DelayMonitor.report` with its own cause, before the
instability it brings shows as a tracking error.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

__all__ = ["DELAY_WINDOW", "FOLLOW_MAX", "FOLLOW_NEEDED", "FOLLOW_WINDOW", "DelayFollower",
           "DelayMonitor", "delay_in_samples", "range_text"]

#: reports the statistics look back over (one second at 1 kHz)
DELAY_WINDOW = 1000
#: the delays [samples] a following predictor may take: 0 is the continuous law, another
#: law; past 4 the loop on topics is stalled, not delayed, and the interlock's to judge
FOLLOW_MAX = 4
#: a following predictor moves to a delay when this many of the last FOLLOW_WINDOW
#: reports show it: a delay that lasts is followed within 35 periods, before the near-IO
#: law's error grows (set where it is, it passes 1 mm 62 ms after a lasting extra
#: sample, docs/tuning.md); jitter, and bursts shorter than that, are ridden out as they
#: are: a burst followed would leave the law a sample off for as long when it ends (a
#: realtime path on topics is late in bursts of a few to tens of periods)
FOLLOW_WINDOW = 50
FOLLOW_NEEDED = 35


def delay_in_samples(delay_s: float, rate: float) -> int:
    """A reported delay [s] in whole samples at ``rate`` [Hz]; ValueError if not a delay."""
    if not (math.isfinite(delay_s) and delay_s >= -0.5 / rate):
        raise ValueError(f"applied delay {delay_s!r} s is not a delay (finite, ≥ 0)")
    return max(0, round(delay_s * rate))


class DelayMonitor:
    """The last :data:`DELAY_WINDOW` delays [samples], their statistics and the trip.

    ``periods``: how many of the last 2·``periods`` reports may lie outside the
    covered range before :meth:`report` names a trip; a short burst (a stall of
    fewer periods) passes, a delay that has grown for good does not.
    """

    def __init__(self, periods: int, window: int = DELAY_WINDOW) -> None:
        self.delays: deque[int] = deque(maxlen=window)
        self.set_periods(periods)
        self.reports = 0
        self.bad_reports = 0

    def clear(self) -> None:
        """Forget the measured delays (a reset of the rig: another path may follow)."""
        self.delays.clear()
        self.restart()

    def set_periods(self, periods: int) -> None:
        """A new ``limits.delay_periods``: its window of 2·periods, counted afresh."""
        self.periods = periods
        self._outside: deque[bool] = deque(maxlen=2 * periods)
        self._outside_count = 0  # sum(self._outside), kept: this runs every period

    def restart(self) -> None:
        """A fresh count for the trip (enable): the delays measured stay."""
        self._outside.clear()
        self._outside_count = 0

    def report(self, delay: int, covered: tuple[int, int]) -> str:
        """Take one period's delay; the trip's reason when too many lie outside ``covered``
        (the delays the law's settings cover, both ends included), else empty."""
        self.reports += 1
        self.delays.append(delay)
        low, high = covered
        if len(self._outside) == self._outside.maxlen:
            self._outside_count -= self._outside[0]  # the one the append drops
        is_outside = not low <= delay <= high
        self._outside.append(is_outside)
        self._outside_count += is_outside
        outside = self._outside_count
        if outside > self.periods:
            return (f"transport delay: {outside} of the last {len(self._outside)} commands "
                    f"applied outside the {range_text(covered)} sample(s) the law covers "
                    f"(last {delay}; limit {self.periods})")
        return ""

    def forgive(self, delay: int, last: int) -> None:
        """A predictor moved to ``delay``: of the ``last`` reports, those at it no longer
        count as outside (they made the move; what the law covers from now on is judged
        from the next report)."""
        for k in range(1, min(last, len(self._outside), len(self.delays)) + 1):
            if self.delays[-k] == delay and self._outside[-k]:
                self._outside[-k] = False
                self._outside_count -= 1

    def percentile(self, q: float) -> int | None:
        """The ``q``-th percentile of the delays [samples] (a delay that was seen, the
        higher of two); None when none."""
        if not self.delays:
            return None
        return int(np.percentile(np.fromiter(self.delays, int), q, method="higher"))

    def stats(self) -> dict[str, object]:
        """p50, p99 and max [samples] over the window ("none" before any report)."""
        if not self.delays:
            return {"delay_p50": "none", "delay_p99": "none", "delay_max": "none",
                    "delay_reports": self.reports}
        return {"delay_p50": self.percentile(50), "delay_p99": self.percentile(99),
                "delay_max": max(self.delays), "delay_reports": self.reports}


def range_text(covered: tuple[int, int]) -> str:
    """A range of delays as the messages write it: 1, or 0..1."""
    low, high = covered
    return f"{low}" if low == high else f"{low}..{high}"


class DelayFollower:
    """The delay [samples] a predictor should use, from the reported ones.

    ``allowed``: the delays it may move to (those whose settings pass the gain check
    there); ``delay``: the one it starts with. :meth:`report` takes each period's
    delay and returns the new one when :data:`FOLLOW_NEEDED` of the last
    :data:`FOLLOW_WINDOW` show an allowed delay other than the present one, else None.
    """

    def __init__(self, delay: int, allowed: tuple[int, ...]) -> None:
        self.delay = delay
        self.allowed = frozenset(allowed)
        self._last: deque[int] = deque(maxlen=FOLLOW_WINDOW)
        self.moves = 0

    def report(self, delay: int) -> int | None:
        last = self._last
        last.append(delay)
        if delay == self.delay or delay not in self.allowed or len(last) < FOLLOW_WINDOW:
            return None
        if sum(d == delay for d in last) < FOLLOW_NEEDED:
            return None
        self.delay = delay
        self.moves += 1
        return delay
