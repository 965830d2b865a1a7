"""The force loop over a horizon through the valve: a model-predictive current.

The one-step sampled force loop (:mod:`sample_rate`) picks the current that
makes the nominal F_p reach the inner loop's target at the next sample. With
a servovalve lag the current hardly moves F_p within one sample, so that
inversion asks for large, alternating currents (it rings). Here the current
is chosen over ``N`` samples instead: M moves u_0 … u_{M−1}, each held for
b = ⌈N/M⌉ samples (the last to the horizon's end), minimise

    Σ_{k=1..N} w_k (F_p(t + kT) − F_k)² + ρ (g_F T)² Σ_{j=0..M−1} (u_j − u_{j−1})²

through the nominal model with its valve (spool state included), where
F_k = F_p,d + Ḟ_p,d kT + e^(−k_o kT)(F_p(t) − F_p,d) is the exact sampled
solution of the force loop (21), u_{−1} the last command sent, and g_F T the
ideal valve's force change per ampere in one sample (Eq. (17), the mean of its
two branches), so that the rate penalty ρ is a pure number. Gauss-Newton from
the continuous inversion (Eq. (18)), the sensitivities by forward differences
through the model; only u_0 is sent (receding horizon). The weights w_k are 1
(track the force at every sample), or 1 only over the horizon's last samples
(``terminal_share``: steer where the force ends and leave what the hydraulic
mode does in between to its own damping).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ehydraulic_control.core.integrator import advance_hold_into
from ehydraulic_control.core.model import F_LOAD, pressure_force

__all__ = ["force_targets", "horizon_current", "horizon_weights"]


def horizon_weights(n: int, terminal_share: float = 1.0) -> np.ndarray:
    """w_k, k = 1..n: 1 over the last ⌈terminal_share · n⌉ samples, 0 before."""
    w = np.zeros(n)
    w[n - max(1, min(n, int(np.ceil(terminal_share * n - 1e-9)))):] = 1.0
    return w


@njit(cache=True)
def force_targets(F_p: float, F_pd: float, dF_pd: float, k_o: float, dt: float,
                  n: int) -> np.ndarray:
    """F_k, k = 1..n, of the sampled force loop (21): the module's target [N]."""
    out = np.empty(n)
    for k in range(n):
        s = (k + 1) * dt
        out[k] = F_pd + dF_pd * s + np.exp(-k_o * s) * (F_p - F_pd)
    return out


@njit(cache=True)
def _trajectory(u: np.ndarray, block: int, start: int, dt: float, n_sub: int,
                long_step: float, rig_vec: np.ndarray, plant: np.ndarray,
                states: np.ndarray, forces: np.ndarray, work: np.ndarray) -> None:
    """Fill ``states[k+1]`` and ``forces[k]`` for samples k ≥ ``start`` (states[start]
    given); sample k holds move min(k // block, M − 1). The model's holds by
    :func:`integrator.advance_hold_into` (RK4 in ``n_sub`` steps, or by regime in steps
    up to ``long_step``), ``work`` their scratch."""
    F_L = rig_vec[F_LOAD]
    last = u.shape[0] - 1
    for k in range(start, forces.shape[0]):
        z = states[k + 1]
        z[:] = states[k]
        advance_hold_into(z, k * dt, u[min(k // block, last)], F_L, dt, n_sub, long_step,
                          rig_vec, plant, work)
        forces[k] = pressure_force(z[2], z[3], rig_vec)


@njit(cache=True)
def horizon_current(y0: np.ndarray, targets: np.ndarray, weights: np.ndarray, moves: int,
                    u_last: float, u_start: float, rate_weight: float, i_limit: float,
                    dt: float, n_sub: int, long_step: float, rig_vec: np.ndarray,
                    plant: np.ndarray, iterations: int) -> tuple[float, float]:
    """u_0 of the horizon problem (module docstring) and its first-sample residual [N].

    ``y0`` the (predicted) state with the spool, ``targets`` F_1..F_N [N] and
    their ``weights`` w_k, ``moves`` M ≤ N, ``rate_weight`` = ρ (g_F T)² [N²/A²]; every command is
    clamped to ±``i_limit`` [A]; the model integrated as :func:`_trajectory` has it.
    """
    n_samples = targets.shape[0]
    n = min(max(moves, 1), n_samples)
    block = -(-n_samples // n)
    n = -(-n_samples // block)  # no empty move at the end
    u = np.full(n, min(max(u_start, -i_limit), i_limit))
    states = np.empty((n_samples + 1, y0.shape[0]))
    states[0] = y0
    forces = np.empty(n_samples)
    probe_states = np.empty((n_samples + 1, y0.shape[0]))
    probe = np.empty(n_samples)
    sens = np.zeros((n_samples, n))
    # first differences D u − d, d = (u_last, 0, …, 0): DᵀD and Dᵀd
    dtd = np.zeros((n, n))
    work = np.empty((7, y0.shape[0]))  # every hold's scratch, once a call
    for k in range(n):
        dtd[k, k] = 2.0 if k < n - 1 else 1.0
        if k > 0:
            dtd[k, k - 1] = -1.0
            dtd[k - 1, k] = -1.0
    for _ in range(iterations):
        _trajectory(u, block, 0, dt, n_sub, long_step, rig_vec, plant, states, forces, work)
        for j in range(n):
            step = max(1e-4 * abs(u[j]), 1e-6)
            saved = u[j]
            u[j] = saved + step
            first = j * block
            probe_states[first] = states[first]
            _trajectory(u, block, first, dt, n_sub, long_step, rig_vec, plant, probe_states,
                        probe, work)
            u[j] = saved
            for k in range(first, n_samples):
                sens[k, j] = (probe[k] - forces[k]) / step
        # (SᵀWS + ρ' DᵀD) δ = SᵀW(F* − F) − ρ' (DᵀD u − Dᵀd)
        weighted = sens * weights[:, np.newaxis]
        lhs = weighted.T @ sens + rate_weight * dtd
        smooth = dtd @ u
        smooth[0] -= u_last
        rhs = weighted.T @ (targets - forces) - rate_weight * smooth
        for k in range(n):
            lhs[k, k] += 1e-12 * (lhs[k, k] + 1.0)  # keeps a flat direction solvable
        delta = np.linalg.solve(lhs, rhs)
        for k in range(n):
            u[k] = min(max(u[k] + delta[k], -i_limit), i_limit)
    _trajectory(u, block, 0, dt, n_sub, long_step, rig_vec, plant, states, forces, work)
    return u[0], forces[0] - targets[0]
