"""Batch simulator: N independent closed loops (gains, rigs, realism) advanced at once.

The same kernels as the offline runner (the laws' numba kernels, the plant's
:func:`integrate_hold`), looped over runs in parallel with ``numba.prange``.
One reference for all runs (sampled once, in Python, by the core's
generators); ideal sensors; the exact sign rule. Each run may have its own
gains, true rig and :class:`PlantOptions`. Per run it returns max |e|,
RMS e, saturation share, overshoot and the final error, and optionally the
position trace; a run whose state stops being finite is marked unstable.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from ehydraulic_control.core.integrator import (
    DEFAULT_MAX_STEP,
    N_STATE,
    PlantOptions,
    advance_hold,
    check_integrator,
    initial_state,
    plant_supply_pressure,
    regime_step_for,
    substeps_for,
)
from ehydraulic_control.core.integrator import true_rig as make_true_rig
from ehydraulic_control.core.law_registry import POSITION_STRUCTURES
from ehydraulic_control.core.laws import (
    ANTI_WINDUP_CODES,
    SIGN_EXACT,
    CascadeGains,
    PIDGains,
    ReferenceSample,
    SettingsError,
    cascade_force_demand,
    first_sample_derivative,
    force_rate_target,
    g_floor,
    highpass_alpha,
    io_force_rate_target,
    linearizing_current,
    pid_current,
)
from ehydraulic_control.core.limits import saturate
from ehydraulic_control.core.model import (
    F_LOAD,
    I_RATED,
    I_V_OFF,
    P_R,
    pressure_force,
)
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_control.core.tuning import io_gains

__all__ = ["BATCH_STRUCTURES", "BatchResult", "run_batch"]

BATCH_STRUCTURES = {name: code for code, name in enumerate(POSITION_STRUCTURES)}  # kernel codes
N_METRICS = 6  # max|e|, sum e², saturated samples, overshoot, final |e|, finite


@njit(cache=True)
def _run_one(code: int, gains: np.ndarray, nominal: np.ndarray, true: np.ndarray,
             plant: np.ndarray, state0: np.ndarray, ref: np.ndarray, dt: float, n_sub: int,
             long_step: float, g_min: float, numerical: bool, tau: float, trace: np.ndarray,
             keep: bool, metrics: np.ndarray) -> None:
    n = ref.shape[0]
    y = state0.copy()
    i_rated = nominal[I_RATED]
    p_R = true[P_R]
    F_L = true[F_LOAD]
    step = ref[n - 1, 0] - ref[0, 0]
    direction = 1.0 if step >= 0.0 else -1.0
    max_e = 0.0
    sum_e2 = 0.0
    saturated = 0
    overshoot = 0.0
    finite = 1.0
    integral = 0.0
    d_term = 0.0
    e_prev = math.nan
    dp_term = 0.0
    Fp_prev = math.nan
    F_prev = math.nan
    dF_filtered = 0.0
    last_e = 0.0
    for k in range(n):
        t = k * dt
        x_p = y[0]
        v_p = y[1]
        p_b = y[2]
        p_t = y[3]
        if not (math.isfinite(x_p) and math.isfinite(p_b) and math.isfinite(p_t)):
            finite = 0.0
            break
        x_d = ref[k, 0]
        e = x_p - x_d
        last_e = e
        if abs(e) > max_e:
            max_e = abs(e)
        sum_e2 += e * e
        if step != 0.0:
            over = direction * (x_p - ref[n - 1, 0]) / abs(step)
            if over > overshoot:
                overshoot = over
        if keep:
            trace[k] = x_p
        p_S = plant_supply_pressure(t, y, true, plant)
        if code == 2:
            pe = x_d - x_p
            F_p = pressure_force(p_b, p_t, nominal)
            i_v, u, integral, d_term, dp_term = pid_current(
                pe, e_prev, ref[k, 1], integral, d_term, gains[0], gains[1], gains[2],
                gains[3], gains[4], dt, nominal[I_V_OFF], i_rated, int(gains[5]), gains[6],
                ref[k, 2], gains[7], F_p, Fp_prev, dp_term, gains[8], gains[9])
            e_prev = pe
            Fp_prev = F_p
        else:
            if code == 0:
                w = io_force_rate_target(gains[0], gains[1], gains[2], x_d, ref[k, 1],
                                         ref[k, 2], ref[k, 3], x_p, v_p, p_b, p_t,
                                         nominal[F_LOAD], 0.0, nominal)
            else:
                F_pd, dF_pd = cascade_force_demand(gains[1], gains[2], x_d, ref[k, 1],
                                                   ref[k, 2], ref[k, 3], x_p, v_p, p_b,
                                                   p_t, nominal[F_LOAD], 0.0, nominal)
                if numerical:
                    dF_filtered = first_sample_derivative(F_pd, F_prev, dF_filtered, tau, dt)
                    F_prev = F_pd
                    dF_pd = dF_filtered
                w = force_rate_target(F_pd, dF_pd, gains[0], p_b, p_t, nominal)
            u, _ = linearizing_current(w, x_p, v_p, p_b, p_t, p_S, p_R, SIGN_EXACT, 1.0,
                                       g_min, nominal)
            i_v = saturate(u, i_rated)
        if abs(u) >= i_rated * (1.0 - 1e-9):
            saturated += 1
        if k == n - 1:
            break
        y = advance_hold(y, t, i_v, F_L, dt, n_sub, long_step, true, plant)
    metrics[0] = max_e if finite else math.nan
    metrics[1] = sum_e2 if finite else math.nan
    metrics[2] = saturated
    metrics[3] = overshoot if finite else math.nan
    metrics[4] = abs(last_e) if finite else math.nan
    metrics[5] = finite


@njit(parallel=True, cache=True)
def _run_all(code: int, gains: np.ndarray, nominal: np.ndarray, true: np.ndarray,
             plant: np.ndarray, state0: np.ndarray, ref: np.ndarray, dt: float,
             n_sub: np.ndarray, long_step: np.ndarray, g_min: float, numerical: bool,
             tau: float, traces: np.ndarray, keep: bool, metrics: np.ndarray) -> None:
    for j in prange(gains.shape[0]):
        _run_one(code, gains[j], nominal, true[j], plant[j], state0[j], ref, dt, n_sub[j],
                 long_step[j], g_min, numerical, tau, traces[j], keep, metrics[j])


@dataclass
class BatchResult:
    """Per-run metrics (arrays of length N, SI units) and optional traces (N × samples)."""

    t: np.ndarray
    max_abs_error: np.ndarray
    rms_error: np.ndarray
    saturated_share: np.ndarray
    overshoot: np.ndarray
    final_error: np.ndarray
    stable: np.ndarray
    x_p: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.max_abs_error)


def _gain_rows(structure: str, nominal: RigParameters, cascade, pid, dt: float) -> np.ndarray:
    if structure in ("io_linearizing", "cascade"):
        if not cascade:
            raise SettingsError(f"{structure} needs a list of cascade gains")
        rows = []
        for g in cascade:
            if structure == "io_linearizing":
                io = io_gains(g, nominal.m_p)
                rows.append((io.k1, io.k2, io.k3, 0, 0, 0, 0, 0, 0, 0))
            else:
                rows.append((g.k_o, g.k_p, g.k_v, 0, 0, 0, 0, 0, 0, 0))
        return np.array(rows, dtype=float)
    if not pid:
        raise SettingsError("pid needs a list of PID gains")
    return np.array([(g.p, g.i, g.d, g.ff, 1.0 / (2.0 * math.pi * g.d_filter_hz),
                      ANTI_WINDUP_CODES[g.anti_windup], g.tracking_time_s, g.aff, g.dp,
                      highpass_alpha(g.dp_highpass_hz, dt)) for g in pid])


def run_batch(structure: str, nominal: RigParameters,
              reference: Callable[[float], ReferenceSample], *, duration: float,
              control_rate: float, cascade: Sequence[CascadeGains] | None = None,
              pid: Sequence[PIDGains] | None = None,
              options: PlantOptions | Sequence[PlantOptions] | None = None,
              x0: float = 0.0, derivative: str = "analytic", cutoff_hz: float = 200.0,
              max_step: float = DEFAULT_MAX_STEP, integrator: str = "rk4",
              keep_traces: bool = False) -> BatchResult:
    """Simulate one run per gain set (``cascade`` or ``pid``) on ``nominal`` + ``options``.

    ``options`` is one :class:`PlantOptions` for all runs or one per run (the
    true rig of each run follows its mismatch factors); the laws use
    ``nominal``. Runs start at rest at ``x0`` in static equilibrium.
    ``integrator`` as in the offline runner (``rk4`` or ``regime``).
    """
    if structure not in BATCH_STRUCTURES:
        raise SettingsError(f"structure = {structure!r} must be one of {tuple(BATCH_STRUCTURES)}")
    if derivative not in ("analytic", "numerical"):
        raise SettingsError(f"derivative = {derivative!r} must be analytic or numerical")
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f"duration = {duration!r} s must be positive")
    if not (math.isfinite(control_rate) and control_rate > 0.0):
        raise ValueError(f"control_rate = {control_rate!r} Hz must be positive")
    check_integrator(integrator, max_step)
    gains = _gain_rows(structure, nominal, cascade, pid, 1.0 / control_rate)
    n_runs = gains.shape[0]
    if options is None or isinstance(options, PlantOptions):
        per_run = [options or PlantOptions()] * n_runs
    else:
        per_run = list(options)
        if len(per_run) != n_runs:
            raise ValueError(f"{len(per_run)} plant options for {n_runs} runs")
    dt = 1.0 / control_rate
    n = round(duration * control_rate) + 1
    t = np.arange(n) * dt
    ref = np.array([tuple(reference(tk)) for tk in t], dtype=float)
    cache: dict[PlantOptions, tuple[np.ndarray, np.ndarray, int, float]] = {}
    true = np.empty((n_runs, len(nominal.vector())))
    plant = np.empty((n_runs, len(PlantOptions().vector())))
    state0 = np.empty((n_runs, N_STATE))
    n_sub = np.empty(n_runs, dtype=np.int64)
    long_step = np.zeros(n_runs)  # 0: RK4 at the short step
    for j, opt in enumerate(per_run):
        if opt not in cache:
            rig = make_true_rig(nominal, opt)
            cache[opt] = (rig.vector(), initial_state(rig, opt, x0),
                          substeps_for(dt, rig, opt, max_step),
                          regime_step_for(dt, rig, opt) if integrator == "regime" else 0.0)
        true[j], state0[j], n_sub[j], long_step[j] = cache[opt]
        plant[j] = opt.vector()
    traces = np.zeros((n_runs, n if keep_traces else 1))
    metrics = np.zeros((n_runs, N_METRICS))
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    _run_all(BATCH_STRUCTURES[structure], gains, nominal.vector(), true, plant, state0, ref,
             dt, n_sub, long_step, g_floor(nominal), derivative == "numerical", tau, traces,
             keep_traces, metrics)
    stable = metrics[:, 5] > 0.5
    rms = np.sqrt(metrics[:, 1] / n)
    return BatchResult(t, metrics[:, 0], rms, metrics[:, 2] / n, metrics[:, 3],
                       metrics[:, 4], stable, traces if keep_traces else None)
