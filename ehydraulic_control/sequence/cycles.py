"""What a run did per cycle, fed chunk by chunk: peaks and valleys against the command,
level crossings, the reversals a rainflow count takes, the cycles recorded in full.

Every capture here keeps only what it needs across chunks (the cycle in progress, the
last sample, the reversal being formed), so that a run of 10⁵ cycles is counted without
its samples being held. The rainflow count is ASTM E1049-85's, by the ``rainflow``
package, on the reversals :func:`reversals` extracts (a hysteresis gate drops the
sensor's and the loop's small wiggles, which are no load cycles).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

__all__ = ["RAINFLOW_BINS", "Crossings", "CycleCapture", "Reversals", "full_cycle",
           "rainflow_count"]

#: the rainflow count's bins over the program's span
RAINFLOW_BINS = 50


@dataclass
class CycleCapture:
    """Peak and valley of each counted cycle: measured and commanded, and when.

    A counted cycle n (1, 2, …) is the samples of a cyclic or sweep step while n − 1
    cycles are complete. ``rows``: (cycle, t_peak, peak, command_peak, t_valley,
    valley, command_valley) per finished cycle, in the signal's unit."""

    rows: list[tuple[float, ...]] = field(default_factory=list)
    _open: list[float] | None = None  # the cycle in progress

    def feed(self, t: np.ndarray, x: np.ndarray, x_d: np.ndarray, cycle: np.ndarray,
             counted: np.ndarray) -> None:
        """A chunk: times, measured and commanded levels, each sample's cycle number,
        and whether it lies in a counted (cyclic or sweep) step."""
        keep = np.flatnonzero(counted)
        if keep.size == 0:
            self._close()
            return
        t, x, x_d, cycle = t[keep], x[keep], x_d[keep], cycle[keep]
        starts = np.flatnonzero(np.r_[True, np.diff(cycle) != 0])
        for j, s in enumerate(starts):
            e = starts[j + 1] if j + 1 < starts.size else t.size
            hi, lo = s + int(np.argmax(x[s:e])), s + int(np.argmin(x[s:e]))
            part = [float(cycle[s]), t[hi], x[hi], float(np.max(x_d[s:e])), t[lo], x[lo],
                    float(np.min(x_d[s:e]))]
            if self._open is not None and self._open[0] == part[0]:
                part = self._merge(self._open, part)
            elif self._open is not None:
                self._close()
            self._open = part  # the last group may go on in the next chunk

    @staticmethod
    def _merge(a: list[float], b: list[float]) -> list[float]:
        peak = a[1:3] if a[2] >= b[2] else b[1:3]
        valley = a[4:6] if a[5] <= b[5] else b[4:6]
        return [a[0], *peak, max(a[3], b[3]), *valley, min(a[6], b[6])]

    def _close(self) -> None:
        if self._open is not None:
            self.rows.append(tuple(self._open))
            self._open = None

    def finish(self) -> np.ndarray:
        """Every cycle's row (the last one closed), as an array (cycles × 7)."""
        self._close()
        return np.array(self.rows, dtype=float).reshape(-1, 7)


@dataclass
class Crossings:
    """Each crossing of each of ``levels`` [m] by the measured signal: (level, t, +1 up
    or −1 down, the cycles completed then), the time interpolated between samples."""

    levels: tuple[float, ...]
    rows: list[tuple[float, float, float, float]] = field(default_factory=list)
    _last: tuple[float, float] | None = None

    def feed(self, t: np.ndarray, x: np.ndarray, cycles: np.ndarray) -> None:
        if not self.levels or t.size == 0:
            return
        if self._last is not None:
            t_all, x_all = np.r_[self._last[0], t], np.r_[self._last[1], x]
            c_all = np.r_[cycles[0], cycles]
        else:
            t_all, x_all, c_all = t, x, cycles
        for level in self.levels:
            above = x_all >= level
            at = np.flatnonzero(above[1:] != above[:-1])
            for j in at:
                x0, x1 = x_all[j] - level, x_all[j + 1] - level
                frac = x0 / (x0 - x1) if x1 != x0 else 0.0
                when = t_all[j] + frac * (t_all[j + 1] - t_all[j])
                self.rows.append((level, float(when), 1.0 if x1 > x0 else -1.0,
                                  float(c_all[j + 1])))
        self._last = (float(t[-1]), float(x[-1]))

    def finish(self) -> np.ndarray:
        rows = sorted(self.rows, key=lambda r: r[1])
        return np.array(rows, dtype=float).reshape(-1, 4)


@njit(cache=True)
def _reversals(x, gate: float, state, out) -> int:
    """Peaks and valleys of ``x`` at least ``gate`` apart, into ``out``; their count.
    ``state``: (direction +1/−1/0, the extreme so far, the last reversal), kept."""
    n_out = 0
    direction, extreme, last = state[0], state[1], state[2]
    for k in range(x.shape[0]):
        v = x[k]
        if direction == 0.0:
            if math.isnan(extreme):
                extreme = v
                last = v
            elif v - last >= gate:
                direction, extreme = 1.0, v
            elif last - v >= gate:
                direction, extreme = -1.0, v
        elif direction > 0.0:
            if v > extreme:
                extreme = v
            elif extreme - v >= gate:  # the peak is a reversal
                out[n_out] = extreme
                n_out += 1
                last, extreme, direction = extreme, v, -1.0
        else:
            if v < extreme:
                extreme = v
            elif v - extreme >= gate:
                out[n_out] = extreme
                n_out += 1
                last, extreme, direction = extreme, v, 1.0
    state[0], state[1], state[2] = direction, extreme, last
    return n_out


@dataclass
class Reversals:
    """The measured signal's reversals (ASTM E1049's peaks and valleys), chunk by chunk,
    those smaller than ``gate`` ignored; the first sample starts the sequence."""

    gate: float
    values: list[np.ndarray] = field(default_factory=list)
    _state: np.ndarray = field(default_factory=lambda: np.array([0.0, math.nan, math.nan]))
    _first: float = math.nan

    def feed(self, x: np.ndarray) -> None:
        if x.size == 0:
            return
        if math.isnan(self._first):
            self._first = float(x[0])
        out = np.empty(x.size)
        n = _reversals(np.ascontiguousarray(x, dtype=float), self.gate, self._state, out)
        if n:
            self.values.append(out[:n].copy())

    def finish(self) -> np.ndarray:
        """The reversals with the first sample and the extreme in progress at its ends."""
        parts = [np.array([self._first])] if not math.isnan(self._first) else []
        parts += self.values
        if self._state[0] != 0.0:
            parts.append(np.array([self._state[1]]))
        return np.concatenate(parts) if parts else np.zeros(0)


def rainflow_count(reversals: np.ndarray, binsize: float) -> list[tuple[float, float]]:
    """(range, cycles) pairs, ranges binned to ``binsize`` (their bins' upper edges), by
    the ``rainflow`` package (ASTM E1049-85; half cycles count ½)."""
    import rainflow

    if reversals.size < 2:
        return []
    return [(float(r), float(c)) for r, c in rainflow.count_cycles(reversals,
                                                                    binsize=binsize)]


def full_cycle(n: int, every: int = 0, per_decade: int = 0) -> bool:
    """Whether counted cycle ``n`` (1, 2, …) is recorded in full: every ``every``-th (and
    the first), or ``per_decade`` cycles per decade on a logarithmic spacing (1, and the
    cycles nearest 10^(j/per_decade))."""
    if n < 1:
        return False
    if every:
        return n == 1 or n % every == 0
    if per_decade:
        j = round(per_decade * math.log10(n))
        return round(10.0 ** (j / per_decade)) == n
    return False
