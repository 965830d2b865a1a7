"""The rate the samples come at, from their stamps (no rclpy).

Judged on a regular stream only (most intervals near their median): a stream with
many samples lost could be a slower rig or a lossy path, which stamps cannot tell.

On topics the rig's rate is plant_sim's (``publish_rate_hz``) or the bridge's,
and the controller's ``control_rate_hz`` is a separate setting: the laws'
discrete parts (the predictor's delay, the sampled force loop, the PID's
integral and derivative, the gain check) assume that period. A rate that differs
from the samples' is refused, live and at start, with both rates named.
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["RATE_TOLERANCE", "SampleTimes"]

#: stamp intervals the rate is the median of (a second at 1 kHz)
RATE_WINDOW = 1000
#: intervals needed before the rate is judged
RATE_MIN_INTERVALS = 50
#: the share by which control_rate_hz may differ from the samples' rate
RATE_TOLERANCE = 0.05
#: the share of intervals within RATE_TOLERANCE of their median for the stream to be
#: judged: a stream that lost many samples (a burst a reader's queue dropped) has no
#: rate of its own to tell, and is not judged
REGULAR_SHARE = 0.8


class SampleTimes:
    """The median interval of the last :data:`RATE_WINDOW` samples' stamps (a lost sample
    does not move it), and the problem of a control rate that differs from it."""

    def __init__(self, window: int = RATE_WINDOW) -> None:
        self.intervals: deque[int] = deque(maxlen=window)
        self._last: int | None = None

    def add(self, stamp_ns: int) -> None:
        """A sample's stamp [ns]; a repeated or older one is not an interval."""
        if self._last is not None and stamp_ns > self._last:
            self.intervals.append(stamp_ns - self._last)
        if self._last is None or stamp_ns > self._last:
            self._last = stamp_ns

    def rate(self) -> float | None:
        """The samples' rate [Hz]; None before :data:`RATE_MIN_INTERVALS` intervals, or
        while fewer than :data:`REGULAR_SHARE` of them lie near their median."""
        if len(self.intervals) < RATE_MIN_INTERVALS:
            return None
        intervals = np.fromiter(self.intervals, np.int64)
        median = float(np.median(intervals))
        if np.mean(np.abs(intervals - median) <= RATE_TOLERANCE * median) < REGULAR_SHARE:
            return None
        return 1e9 / median

    def problem(self, control_rate: float) -> str:
        """Why ``control_rate`` [Hz] does not fit the samples ("" when it does or no rate
        is known yet)."""
        rate = self.rate()
        if rate is None or abs(control_rate / rate - 1.0) <= RATE_TOLERANCE:
            return ""
        return (f"control_rate_hz = {control_rate:g} Hz, but the samples come at "
                f"{rate:.4g} Hz (their stamps): set control_rate_hz to the rig's rate")
