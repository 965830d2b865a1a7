"""Metrics of a run: tracking (max |e|, RMS e, saturation share) and step response."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["StepMetrics", "TrackingMetrics", "step_metrics", "tracking_metrics"]


@dataclass(frozen=True)
class TrackingMetrics:
    """Error statistics of x_p against x_d [m] and of the current [share 0..1].

    ``normalised`` is max|e| / max|ẋ_d| [s], the indicator of the
    hydraulic-manipulator literature (NaN when the reference does not move).
    """

    max_abs_error: float
    rms_error: float
    mean_abs_error: float
    std_abs_error: float
    normalised: float
    saturated_share: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def tracking_metrics(x_d: np.ndarray, x_p: np.ndarray, dx_d: np.ndarray | None = None,
                     i_v: np.ndarray | None = None, i_rated: float | None = None
                     ) -> TrackingMetrics:
    """Metrics of e = x_p − x_d over the samples given."""
    e = np.asarray(x_p, dtype=float) - np.asarray(x_d, dtype=float)
    if e.size == 0:
        raise ValueError("no samples to compute metrics from")
    abs_e = np.abs(e)
    normalised = math.nan
    if dx_d is not None:
        peak = float(np.max(np.abs(dx_d)))
        if peak > 0.0:
            normalised = float(abs_e.max()) / peak
    saturated = math.nan
    if i_v is not None and i_rated is not None:
        saturated = float(np.mean(np.abs(np.asarray(i_v)) >= i_rated * (1.0 - 1e-9)))
    return TrackingMetrics(
        max_abs_error=float(abs_e.max()),
        rms_error=float(np.sqrt(np.mean(e * e))),
        mean_abs_error=float(abs_e.mean()),
        std_abs_error=float(abs_e.std()),
        normalised=normalised,
        saturated_share=saturated,
    )


@dataclass(frozen=True)
class StepMetrics:
    """Step response of x_p to a step of x_d: times [s], overshoot [share], errors [m]."""

    amplitude: float
    rise_time: float
    overshoot: float
    settling_time: float
    steady_state_error: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def step_metrics(t: np.ndarray, x_d: np.ndarray, x_p: np.ndarray,
                 band: float = 0.02) -> StepMetrics:
    """10–90 % rise time, overshoot, ``band`` settling time and steady-state error.

    The step goes from x_d at the first sample to x_d at the last; times are
    measured from the first sample where x_d has moved by 1 % of the step (the
    reference's own start), so that a smooth reference's delay is not counted.
    NaN where the response never gets there.
    """
    t, x_d, x_p = (np.asarray(a, dtype=float) for a in (t, x_d, x_p))
    start, final = x_d[0], x_d[-1]
    amplitude = final - start
    if t.size < 3 or amplitude == 0.0:
        raise ValueError("a step needs x_d to move between the first and the last sample")
    s = (x_p - start) / amplitude  # normalised response, 0 → 1
    r = (x_d - start) / amplitude
    moved = np.nonzero(np.abs(r) >= 0.01)[0]
    t0 = t[moved[0]] if moved.size else t[0]

    def first(cond: np.ndarray) -> float:
        idx = np.nonzero(cond)[0]
        return float(t[idx[0]]) if idx.size else math.nan

    t10, t90 = first(s >= 0.1), first(s >= 0.9)
    outside = np.nonzero(np.abs(s - 1.0) > band)[0]
    settled = math.nan
    if outside.size == 0:
        settled = 0.0
    elif outside[-1] < t.size - 1:
        settled = float(t[outside[-1] + 1] - t0)
    tail = x_p[int(0.9 * t.size):]
    return StepMetrics(amplitude=float(amplitude), rise_time=t90 - t10,
                       overshoot=max(0.0, float(np.max(s)) - 1.0), settling_time=settled,
                       steady_state_error=float(np.mean(tail) - final))
