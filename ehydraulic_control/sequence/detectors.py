"""Limit detectors (docs/tests.md, "Limit detectors"), evaluated chunk by chunk.

A detector watches one signal of :data:`~.definition.SIGNALS`: outside its bound or band,
or further than ``error`` from the command, for at least ``persistence`` seconds in a
row, it trips once, at the sample that completes the persistence. A test's detectors
hold in every step, a step's only in its own segments. Only what a run needs across
chunks is kept: since when each detector has been outside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehydraulic_control.sequence.definition import Detector
from ehydraulic_control.sequence.program import Program

__all__ = ["DetectorBank", "Trip", "signals"]


@dataclass(frozen=True)
class Trip:
    """A detector that tripped: which, when [s of program time], at which cycle, the
    value that tripped it, and in which step (its key in the file)."""

    detector: Detector
    t: float
    cycle: int
    value: float
    step: str

    def line(self) -> str:
        d = self.detector
        rule = f"|error| > {d.error:g}" if d.against_command else \
            f"outside [{d.low:g}, {d.high:g}]"
        return (f"detector {d.name!r} ({d.signal} {rule} for {d.persistence:g} s) tripped "
                f"at {self.t:.4f} s, cycle {self.cycle}, in {self.step}: {d.signal} = "
                f"{self.value:.6g}; action {d.action}")


def signals(x_p: np.ndarray, x_d: np.ndarray, p_b: np.ndarray, p_t: np.ndarray,
            i_v: np.ndarray, cycles: np.ndarray, A_b: float, A_t: float
            ) -> dict[str, np.ndarray]:
    """Every detector signal of a chunk: the measured ones and the derived force
    A_b p_b − A_t p_t [N], tracking error x_p − x_d [m], current [A] and count."""
    return {"position": x_p, "pressure_b": p_b, "pressure_t": p_t,
            "force": A_b * p_b - A_t * p_t, "tracking_error": x_p - x_d, "current": i_v,
            "cycles": cycles.astype(float)}


class DetectorBank:
    """The detectors of a program, each with the segments it holds in."""

    def __init__(self, program: Program) -> None:
        self.program = program
        everywhere = np.ones(len(program.segments), dtype=bool)
        self.detectors: list[tuple[Detector, np.ndarray]] = [
            (d, everywhere) for d in program.test.detectors]
        own: dict[int, tuple[Detector, np.ndarray]] = {}
        for seg in program.segments:
            for d in seg.step.detectors:
                if id(d) not in own:
                    own[id(d)] = (d, np.zeros(len(program.segments), dtype=bool))
                own[id(d)][1][seg.index] = True
        self.detectors += list(own.values())
        self._since = [math.nan] * len(self.detectors)  # outside since [s], or nan
        self.tripped: list[Trip] = []

    def state(self) -> list[float]:
        """What the bank keeps across chunks (to run a chunk again from it)."""
        return list(self._since)

    def restore(self, state: list[float]) -> None:
        self._since = list(state)

    def first_trip(self, t: np.ndarray, values: dict[str, np.ndarray], x_d: np.ndarray,
                   segment: np.ndarray, cycles: np.ndarray, stop_at: int | None = None
                   ) -> tuple[int, list[Trip]]:
        """The chunk's first sample at which a detector trips (its index, and every trip
        at that sample), or (−1, []); the state is advanced to that sample (or the end).
        ``stop_at``: evaluate only the samples before it."""
        n = t.size if stop_at is None else stop_at
        first, trips = -1, []
        found: list[tuple[int, int]] = []
        outs = [self._outside(d, where, values, x_d, segment, n)
                for d, where in self.detectors]
        for j, ((d, _), outside) in enumerate(zip(self.detectors, outs, strict=True)):
            if not outside.any():
                continue
            before = not math.isnan(self._since[j])
            starts = outside & ~np.r_[before, outside[:-1]]
            start_of = np.maximum.accumulate(np.where(starts, np.arange(n), -1))
            since = np.where(start_of >= 0, t[np.maximum(start_of, 0)], self._since[j])
            hit = np.flatnonzero(outside & (t[:n] - since >= d.persistence - 1e-12))
            if hit.size:
                found.append((int(hit[0]), j))
        if found:
            first = min(k for k, _ in found)
            for k, j in found:
                if k == first:
                    d = self.detectors[j][0]
                    seg = self.program.segments[int(segment[k])]
                    trips.append(Trip(d, float(t[k]), int(cycles[k]),
                                      float(values[d.signal][k]), f"test.{seg.path}"))
            n = first + 1
        self._advance(t[:n], [out[:n] for out in outs])
        self.tripped += trips
        return first, trips

    @staticmethod
    def _outside(d: Detector, where: np.ndarray, values: dict[str, np.ndarray],
                 x_d: np.ndarray, segment: np.ndarray, n: int) -> np.ndarray:
        """Whether each of the first ``n`` samples is outside ``d``'s limit, in its
        segments."""
        value = values[d.signal][:n]
        outside = (np.abs(value - x_d[:n]) > d.error) if d.against_command else \
            (value < d.low) | (value > d.high)
        return outside & where[segment[:n]]

    def _advance(self, t: np.ndarray, outs: list[np.ndarray]) -> None:
        """Each detector's 'outside since' at the end of these samples."""
        if t.size == 0:
            return
        for j, out in enumerate(outs):
            if not out[-1]:
                self._since[j] = math.nan
                continue
            inside = np.flatnonzero(~out)
            if inside.size:
                self._since[j] = float(t[inside[-1] + 1])
            elif math.isnan(self._since[j]):
                self._since[j] = float(t[0])
