"""Candidate stiffness-aware plant integrators against RK4, measured (issue: integrator).

The smooth friction's slope at v = 0 (F_s/v_ε + σ, |λ| ≈ 1.35e4 s⁻¹) holds
explicit RK4 to about 100 µs steps. Two ways around it, written here as
compiled kernels with integrate_hold's signature and run in the offline runner's
closed loop (near-IO, poles −250, 10 mm tanh step, 1 kHz) against the plant
integrated by scipy's Radau (rtol 1e-10, benchmarks/integrator.py):

- ``if_rk4``: integrating-factor (Lawson) RK4, the friction's slope at the
  step's start taken exactly on v;
- ``ars233``: the IMEX scheme ARS(2,3,3) (Ascher, Ruuth, Spiteri 1997), the
  friction implicit (a bracketed scalar Newton solve per stage), the rest
  explicit;
- ``regime``: steps that change with the friction's regime, chosen at each
  step's start from v, v̇ and the force's rate (a bound on how far v moves
  within the step): plain RK4 at ``MOVE_STEP`` while |v| stays above
  ``OUTSIDE`` v_ε (the slope there is σ-like), the integrating factor at
  ``REST_STEP`` while |v| stays below ``INSIDE`` v_ε (the slope nearly
  constant), the short step in between and in end-stop contact.

And the runner's own floor: the same loop with a plant that does not move (the
law, the sensors and the bookkeeping alone), the figure that bounds its
real-time factor whatever the integrator.

Prints, per method and step, the largest position error against Radau and the
kernel's time per 1 ms control period. Not a part of the package: the numbers
decide whether one goes in.

    .venv/bin/python benchmarks/stiff_methods.py
"""

from __future__ import annotations

import json
import math
import time

import integrator as radau  # benchmarks/, the script's own folder
import numpy as np
from numba import njit

from ehydraulic_control.core import integrator as core
from ehydraulic_control.core.integrator import (
    P_FLOOR,
    PlantOptions,
    plant_rhs,
    start_state,
)
from ehydraulic_control.core.law_registry import make_position_law
from ehydraulic_control.core.model import A_B, A_T, M_P, STROKE, V_EPS, friction, friction_slope
from ehydraulic_control.core.reference import TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains

GAMMA = (3.0 + math.sqrt(3.0)) / 6.0
MOVE_STEP = 2.5e-4  # [s] RK4 where the friction is not stiff
REST_STEP = 5.0e-4  # [s] the integrating factor inside the band
OUTSIDE = 3.0  # |v| above this many v_ε: slope ≤ 1.5e3 N·s/m + σ
INSIDE = 0.3  # |v| below this many v_ε: slope within 9 % of its value at 0


@njit(cache=True)
def if_rk4(state, t, i_v, F_L, dt, n_sub, rig_vec, plant):
    """Lawson RK4 with dv/dt ≈ −λ v, λ = F_f'(v_n)/m, integrated exactly."""
    n = state.shape[0]
    y = start_state(state, i_v, rig_vec, plant)
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    h = dt / n_sub
    for step in range(n_sub):
        ts = t + step * h
        lam = friction_slope(y[1], rig_vec) / rig_vec[M_P]
        plant_rhs(ts, y, i_v, F_L, rig_vec, plant, k1)
        _lawson_step(y, ts, h, lam, i_v, F_L, rig_vec, plant, k1, k2, k3, k4, tmp)
    return y


@njit(cache=True)
def _solve_v(rhs, hg, rig_vec):
    """v with v + hg F_f(v)/m = rhs: F_f rises with v, so one root, between 0 and rhs."""
    m = rig_vec[M_P]
    lo, hi = (0.0, rhs) if rhs >= 0.0 else (rhs, 0.0)
    v = rhs / (1.0 + hg * friction_slope(0.0, rig_vec) / m)
    for _ in range(30):
        g = v + hg * friction(v, rig_vec) / m - rhs
        if g > 0.0:
            hi = v
        else:
            lo = v
        nv = v - g / (1.0 + hg * friction_slope(v, rig_vec) / m)
        if not lo <= nv <= hi:
            nv = 0.5 * (lo + hi)
        if abs(nv - v) <= 1e-15 + 1e-13 * abs(nv):
            return nv
        v = nv
    return v


@njit(cache=True)
def _explicit(t, y, i_v, F_L, rig_vec, plant, out):
    plant_rhs(t, y, i_v, F_L, rig_vec, plant, out)
    out[1] += friction(y[1], rig_vec) / rig_vec[M_P]


@njit(cache=True)
def ars233(state, t, i_v, F_L, dt, n_sub, rig_vec, plant):
    """ARS(2,3,3): the friction implicit, the rest explicit."""
    n = state.shape[0]
    y = start_state(state, i_v, rig_vec, plant)
    e1 = np.empty(n)
    e2 = np.empty(n)
    e3 = np.empty(n)
    stage = np.empty(n)
    h = dt / n_sub
    m = rig_vec[M_P]
    g = GAMMA
    for step in range(n_sub):
        ts = t + step * h
        _explicit(ts, y, i_v, F_L, rig_vec, plant, e1)
        for j in range(n):
            stage[j] = y[j] + h * g * e1[j]
        stage[1] = _solve_v(stage[1], h * g, rig_vec)
        i2 = -friction(stage[1], rig_vec) / m
        _explicit(ts + g * h, stage, i_v, F_L, rig_vec, plant, e2)
        for j in range(n):
            stage[j] = y[j] + h * ((g - 1.0) * e1[j] + 2.0 * (1.0 - g) * e2[j])
        stage[1] = _solve_v(stage[1] + h * (1.0 - 2.0 * g) * i2, h * g, rig_vec)
        i3 = -friction(stage[1], rig_vec) / m
        _explicit(ts + (1.0 - g) * h, stage, i_v, F_L, rig_vec, plant, e3)
        for j in range(n):
            y[j] += 0.5 * h * (e2[j] + e3[j])
        y[1] += 0.5 * h * (i2 + i3)
        y[2] = max(y[2], plant[P_FLOOR])
        y[3] = max(y[3], plant[P_FLOOR])
    return y


@njit(cache=True)
def _lawson_step(y, ts, h, lam, i_v, F_L, rig_vec, plant, k1, k2, k3, k4, tmp):
    """One RK4 step from the plain rhs ``k1`` at y; on v the integrating factor of
    −lam v (lam = 0: classical RK4, the same arithmetic as the plant's)."""
    n = y.shape[0]
    e_half = math.exp(-lam * 0.5 * h)
    e_full = e_half * e_half
    k1[1] += lam * y[1]
    for j in range(n):
        tmp[j] = y[j] + 0.5 * h * k1[j]
    tmp[1] = e_half * (y[1] + 0.5 * h * k1[1])
    plant_rhs(ts + 0.5 * h, tmp, i_v, F_L, rig_vec, plant, k2)
    k2[1] += lam * tmp[1]
    for j in range(n):
        tmp[j] = y[j] + 0.5 * h * k2[j]
    tmp[1] = e_half * y[1] + 0.5 * h * k2[1]
    plant_rhs(ts + 0.5 * h, tmp, i_v, F_L, rig_vec, plant, k3)
    k3[1] += lam * tmp[1]
    for j in range(n):
        tmp[j] = y[j] + h * k3[j]
    tmp[1] = e_full * y[1] + h * e_half * k3[1]
    plant_rhs(ts + h, tmp, i_v, F_L, rig_vec, plant, k4)
    k4[1] += lam * tmp[1]
    v_new = e_full * y[1] + h / 6.0 * (e_full * k1[1] + 2.0 * e_half * (k2[1] + k3[1])
                                       + k4[1])
    for j in range(n):
        y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    y[1] = v_new
    y[2] = max(y[2], plant[P_FLOOR])
    y[3] = max(y[3], plant[P_FLOOR])


def make_regime(inside: float):
    """The kernel stepping by the friction's regime (module docstring), ``dt / n_sub`` its
    short step; ``inside`` = 0 leaves out the integrating-factor steps at rest."""

    @njit
    def regime(state, t, i_v, F_L, dt, n_sub, rig_vec, plant):
        n = state.shape[0]
        y = start_state(state, i_v, rig_vec, plant)
        k1 = np.empty(n)
        k2 = np.empty(n)
        k3 = np.empty(n)
        k4 = np.empty(n)
        tmp = np.empty(n)
        m, v_eps = rig_vec[M_P], rig_vec[V_EPS]
        elapsed = 0.0
        while dt - elapsed > 1e-12 * dt:
            ts = t + elapsed
            plant_rhs(ts, y, i_v, F_L, rig_vec, plant, k1)
            left = dt - elapsed
            v, a = abs(y[1]), abs(k1[1])
            jerk = abs(rig_vec[A_B] * k1[2] - rig_vec[A_T] * k1[3]) / m  # |Ḟ_p|/m
            contact = abs(y[0]) > rig_vec[STROKE]
            h, lam = min(REST_STEP, left), 0.0
            if not contact and v + h * a + 0.5 * h * h * jerk < inside * v_eps:
                lam = friction_slope(y[1], rig_vec) / m
            else:
                h = min(MOVE_STEP, left)
                if contact or v - h * a - 0.5 * h * h * jerk < OUTSIDE * v_eps:
                    h = min(dt / n_sub, left)
            if left - h < 0.25 * h:  # no sliver at the period's end
                h = left
            _lawson_step(y, ts, h, lam, i_v, F_L, rig_vec, plant, k1, k2, k3, k4, tmp)
            elapsed += h
        return y

    return regime


@njit(cache=True)
def frozen(state, t, i_v, F_L, dt, n_sub, rig_vec, plant):
    """A plant that does not move: the runner's cost without the integrator."""
    return start_state(state, i_v, rig_vec, plant)


def runner_seconds(kernel, step: float, rig, duration: float = 1.0) -> float:
    """Wall time [s] of the runner's loop over ``duration`` with ``kernel`` (best of 3)."""
    import ehydraulic_sim.simulator as simulator
    from ehydraulic_sim.runner import run_closed_loop

    saved = simulator.integrate_hold, simulator.substeps_for
    simulator.integrate_hold = kernel
    simulator.substeps_for = lambda dt, *a: max(1, math.ceil(dt / step - 1e-9))
    try:
        law = make_position_law("io_linearizing", rig, 1e-3,
                                cascade=cascade_gains(250.0, rig.m_p))
        run_closed_loop(law, TanhStep(), rig, duration=0.1, control_rate=1000.0)
        best = math.inf
        for _ in range(3):
            law.reset()
            t0 = time.perf_counter()
            run_closed_loop(law, TanhStep(), rig, duration=duration, control_rate=1000.0)
            best = min(best, time.perf_counter() - t0)
    finally:
        simulator.integrate_hold, simulator.substeps_for = saved
    return best


def compiled_loop_seconds(rig, duration: float = 2.0) -> float:
    """Wall time [s] per rig-second of one run in the batch's compiled loop (the law's
    kernels and the plant's RK4 at 100 µs, no Python per step), one thread, best of 5."""
    import numba

    from ehydraulic_sim.batch import run_batch

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    gains = [cascade_gains(250.0, rig.m_p)]
    try:
        run_batch("io_linearizing", rig, TanhStep(), duration=0.1, control_rate=1000.0,
                  cascade=gains)
        best = math.inf
        for _ in range(5):
            t0 = time.perf_counter()
            run_batch("io_linearizing", rig, TanhStep(), duration=duration,
                      control_rate=1000.0, cascade=gains, keep_traces=True)
            best = min(best, time.perf_counter() - t0)
    finally:
        numba.set_num_threads(threads)
    return best / duration


def closed_loop_error(kernel, step: float, exact: np.ndarray, rig) -> float:
    """max |x_p − x_p,Radau| of the runner's loop with the plant stepped by ``kernel``."""
    import ehydraulic_sim.simulator as simulator
    from ehydraulic_sim.runner import run_closed_loop

    saved = simulator.integrate_hold, simulator.substeps_for
    simulator.integrate_hold = kernel
    simulator.substeps_for = lambda dt, *a: max(1, math.ceil(dt / step - 1e-9))
    try:
        law = make_position_law("io_linearizing", rig, 1e-3,
                                cascade=cascade_gains(250.0, rig.m_p))
        r = run_closed_loop(law, TanhStep(), rig, duration=0.5, control_rate=1000.0)
    finally:
        simulator.integrate_hold, simulator.substeps_for = saved
    return float(np.max(np.abs(r.x_p - exact)))


def kernel_us(kernel, n_sub: int, rig) -> float:
    y0 = np.array([0.0, 0.0, 8e6, 12e6, 0.0, 0.0])
    rv, pv = rig.vector(), PlantOptions().vector()
    kernel(y0, 0.0, 1e-3, 0.0, 1e-3, n_sub, rv, pv)
    t0 = time.perf_counter()
    for _ in range(20000):
        kernel(y0, 0.0, 1e-3, 0.0, 1e-3, n_sub, rv, pv)
    return (time.perf_counter() - t0) / 20000 * 1e6


def main() -> None:
    rig = default_rig()
    exact = radau.reference_trace(rig, 0.5, 1000.0)
    out: dict[str, dict[str, float]] = {}
    for name, kernel in (("rk4", core.integrate_hold), ("if_rk4", if_rk4),
                         ("ars233", ars233)):
        for step in (1e-4, 2.5e-4, 5e-4):
            n_sub = round(1e-3 / step)
            out[f"{name} h={step * 1e6:.0f} us"] = {
                "max_position_error_m": closed_loop_error(kernel, step, exact, rig),
                "kernel_us_per_1ms_period": round(kernel_us(kernel, n_sub, rig), 2)}
    short = 1e-4
    for inside in (INSIDE, 0.0):  # 0: no integrating factor, only the RK4 steps by regime
        kernel = make_regime(inside)
        out[f"regime inside={inside:g} short={short * 1e6:.0f} us"] = {
            "max_position_error_m": closed_loop_error(kernel, short, exact, rig),
            "runner_ms_per_rig_s": round(runner_seconds(kernel, short, rig) * 1e3, 2)}
    out["rk4 h=100 us"]["runner_ms_per_rig_s"] = round(
        runner_seconds(core.integrate_hold, short, rig) * 1e3, 2)
    out["frozen plant (the runner's floor)"] = {
        "runner_ms_per_rig_s": round(runner_seconds(frozen, short, rig) * 1e3, 2)}
    out["compiled loop (run_batch, N = 1, one thread)"] = {
        "ms_per_rig_s": round(compiled_loop_seconds(rig) * 1e3, 2)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
