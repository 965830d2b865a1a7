"""Integrator accuracy against scipy's Radau and offline-runner speed; prints JSON.

Accuracy: the paper's tanh step (10 mm, poles −250, near-IO, 1 kHz, ideal
valve) with the RK4 plant, against the same closed loop whose plant is
integrated by solve_ivp(Radau, rtol = 1e-10, atol tight) between samples.
Speed: one offline run of 2 s at 1 kHz control, as a real-time factor.

    .venv/bin/python benchmarks/integrator.py
"""

from __future__ import annotations

import json
import platform
import time

import numpy as np
from scipy.integrate import solve_ivp

from ehydraulic_control.core.integrator import PlantOptions, plant_rhs
from ehydraulic_control.core.law_registry import make_position_law
from ehydraulic_control.core.laws import Measurement
from ehydraulic_control.core.reference import TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_sim.runner import run_closed_loop


def reference_trace(rig, duration: float, rate: float) -> np.ndarray:
    """x_p(t_k) with the plant integrated by Radau between control samples."""
    law = make_position_law("io_linearizing", rig, 1.0 / rate,
                            cascade=cascade_gains(250.0, rig.m_p))
    ref = TanhStep()
    from ehydraulic_control.core.model import static_equilibrium

    p_b, p_t, i_eq = static_equilibrium(rig)
    y = np.array([0.0, 0.0, p_b, p_t, i_eq, 0.0])
    rv, pv = rig.vector(), PlantOptions().vector()
    out = np.empty(6)
    n = round(duration * rate) + 1
    xs = np.empty(n)
    dt = 1.0 / rate
    for k in range(n):
        t = k * dt
        xs[k] = y[0]
        cmd = law.update(ref(t), Measurement(y[0], y[1], y[2], y[3], rig.p_S, rig.p_R)).i_v
        y[4] = cmd

        def f(tt, yy, cmd=cmd):
            plant_rhs(tt, yy, cmd, rig.F_L, rv, pv, out)
            return out.copy()

        if k < n - 1:
            sol = solve_ivp(f, (t, t + dt), y, method="Radau", rtol=1e-10,
                            atol=[1e-12, 1e-10, 1e-2, 1e-2, 1e-12, 1e-9])
            y = sol.y[:, -1].copy()
    return xs


def main() -> None:
    rig = default_rig()
    duration, rate = 0.5, 1000.0
    results: dict[str, object] = {"machine": platform.platform(),
                                  "python": platform.python_version()}
    exact = reference_trace(rig, duration, rate)
    for max_step in (1e-4, 4e-5, 1e-5):
        law = make_position_law("io_linearizing", rig, 1.0 / rate,
                                cascade=cascade_gains(250.0, rig.m_p))
        r = run_closed_loop(law, TanhStep(), rig, duration=duration, control_rate=rate,
                            max_step=max_step)
        results[f"max_position_error_m_step_{max_step:g}"] = float(np.max(np.abs(r.x_p - exact)))
    law = make_position_law("io_linearizing", rig, 1e-3, cascade=cascade_gains(250.0, rig.m_p))
    run_closed_loop(law, TanhStep(), rig, duration=0.1, control_rate=rate)  # warm up
    timings = []
    for _ in range(3):
        law.reset()
        t0 = time.perf_counter()
        run_closed_loop(law, TanhStep(), rig, duration=2.0, control_rate=rate)
        timings.append(time.perf_counter() - t0)
    results["runner_realtime_factor_1kHz"] = 2.0 / min(timings)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
