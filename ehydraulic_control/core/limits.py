"""Command limits: saturation of the servovalve current."""

from __future__ import annotations

from numba import njit

__all__ = ["saturate"]


@njit(cache=True)
def saturate(i_v: float, i_max: float) -> float:
    """Clamp a current command to [−i_max, +i_max] [A]; NaN becomes 0."""
    if i_v != i_v:  # NaN
        return 0.0
    if i_v > i_max:
        return i_max
    if i_v < -i_max:
        return -i_max
    return i_v
