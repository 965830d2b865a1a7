"""Tracking metrics of a run (max |e|, RMS e, saturation share)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["TrackingMetrics", "tracking_metrics"]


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
