"""Integration of the paper's actuator model, Eqs. (1)-(3), (7)-(9), (11), (12).

State vector ``[x_p, v_p, p_b, p_t]`` (m, m/s, Pa, Pa). The servovalve is
ideal, as in the paper: the flow follows the current instantly. Fixed-step
classical Runge-Kutta (RK4), compiled with numba, over a zero-order-hold
interval; the step must stay below 2.8/|λ| of the stiffest mode (the
friction slope near v = 0, DESIGN.md §2), which :func:`max_stable_step` gives.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ehydraulic_control.model import (
    acceleration,
    pressure_derivatives,
)
from ehydraulic_control.rig import RigParameters

__all__ = ["integrate_hold", "max_stable_step", "plant_rhs", "substeps_for"]

#: Default upper bound on the RK4 step [s]; with the default rig the position
#: error against a tight implicit reference stays far below 1 µm (benchmarks/).
DEFAULT_MAX_STEP = 2.0e-5


@njit(cache=True)
def plant_rhs(t: float, state: np.ndarray, i_v: float, F_L: float, p_S: float,
              p_R: float, rig: np.ndarray, out: np.ndarray) -> None:
    """Right-hand side d/dt [x_p, v_p, p_b, p_t] written into ``out``.

    Eqs. (8), (9) for the motion and (1), (2) for the pressures; ``i_v`` [A]
    is held, ``F_L`` [N] is the load force, ``p_S``/``p_R`` [Pa] the valve's
    supply and return pressures.
    """
    x_p = state[0]
    v_p = state[1]
    p_b = state[2]
    p_t = state[3]
    dp_b, dp_t = pressure_derivatives(x_p, v_p, p_b, p_t, i_v, p_S, p_R, rig)
    out[0] = v_p
    out[1] = acceleration(v_p, p_b, p_t, F_L, rig)
    out[2] = dp_b
    out[3] = dp_t


@njit(cache=True)
def integrate_hold(state: np.ndarray, t: float, i_v: float, F_L: float, p_S: float,
                   p_R: float, dt: float, n_sub: int, rig: np.ndarray) -> np.ndarray:
    """Advance ``state`` by ``dt`` [s] with the current held, in ``n_sub`` RK4 steps."""
    n = state.shape[0]
    y = state.copy()
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    h = dt / n_sub
    for step in range(n_sub):
        ts = t + step * h
        plant_rhs(ts, y, i_v, F_L, p_S, p_R, rig, k1)
        for j in range(n):
            tmp[j] = y[j] + 0.5 * h * k1[j]
        plant_rhs(ts + 0.5 * h, tmp, i_v, F_L, p_S, p_R, rig, k2)
        for j in range(n):
            tmp[j] = y[j] + 0.5 * h * k2[j]
        plant_rhs(ts + 0.5 * h, tmp, i_v, F_L, p_S, p_R, rig, k3)
        for j in range(n):
            tmp[j] = y[j] + h * k3[j]
        plant_rhs(ts + h, tmp, i_v, F_L, p_S, p_R, rig, k4)
        for j in range(n):
            y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    return y


def max_stable_step(rig: RigParameters) -> float:
    """Largest RK4 step [s] stable on the friction mode near v = 0.

    The friction slope at v = 0 is about F_s/v_ε + σ, an eigenvalue
    λ ≈ −(F_s/v_ε + σ)/m_p; RK4 is stable on the real axis for |λ| h < 2.78.
    """
    lam = (rig.F_s / rig.v_eps + rig.sigma) / rig.m_p
    return 2.78 / lam


def substeps_for(dt: float, rig: RigParameters, max_step: float = DEFAULT_MAX_STEP) -> int:
    """RK4 sub-steps per control period ``dt`` [s]: within ``max_step`` and stable."""
    h = min(max_step, 0.5 * max_stable_step(rig))
    return max(1, math.ceil(dt / h - 1e-9))


