"""The plant's ``regime`` integrator against RK4, in closed loop, both against Radau.

The runner's closed loop with the plant stepped by scipy's Radau (rtol 1e-10) between
samples is the reference; RK4 at 100 µs and the regime integrator run the same loop.
PID and near-IO (poles −250), a 2 Hz sine (5 mm) and the tanh step, 0.6 s at 1 kHz,
the ideal valve and a 150 Hz one (PID only: near-IO rings through it at 1 kHz).
Prints the largest position difference of each against Radau, as JSON. The open-loop
replay on random rigs, where the integrators alone are compared, is a test
(test/test_regime_integrator.py).

    PYTHONPATH=. .venv/bin/python benchmarks/regime.py
"""

from __future__ import annotations

import json

import numpy as np
from scipy.integrate import solve_ivp

import ehydraulic_sim.simulator as simulator
from ehydraulic_control.core.integrator import P_FLOOR, PlantOptions, plant_rhs, start_state
from ehydraulic_control.core.law_registry import default_pid_gains, make_position_law
from ehydraulic_control.core.reference import Sine, TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_sim.runner import run_closed_loop

RIG = default_rig()


def radau_hold(state, t, i_v, F_L, dt, n_sub, rig_vec, plant):
    """integrate_hold's signature, the hold integrated by Radau."""
    y = start_state(state, i_v, rig_vec, plant)
    out = np.empty(6)

    def rates(tt, yy):
        plant_rhs(tt, yy, i_v, F_L, rig_vec, plant, out)
        return out.copy()

    sol = solve_ivp(rates, (t, t + dt), y, method="Radau", rtol=1e-10,
                    atol=[1e-12, 1e-10, 1e-2, 1e-2, 1e-12, 1e-9])
    y = sol.y[:, -1].copy()
    y[2], y[3] = max(y[2], plant[P_FLOOR]), max(y[3], plant[P_FLOOR])
    return y


def run(structure: str, reference, options: PlantOptions, integrator: str = "rk4"):
    law = make_position_law(structure, RIG, 1e-3, cascade=cascade_gains(250.0, RIG.m_p),
                            pid=default_pid_gains(RIG))
    return run_closed_loop(law, reference, RIG, duration=0.6, control_rate=1000.0,
                           options=options, integrator=integrator).x_p


def main() -> None:
    out: dict[str, dict[str, float]] = {}
    valves = {"ideal valve": PlantOptions(), "150 Hz valve": PlantOptions(
        valve_bandwidth_hz=150.0, beta_e_scale=0.8, friction_scale=1.3)}
    for valve, options in valves.items():
        for structure in ("pid", "io_linearizing"):
            if structure == "io_linearizing" and valve != "ideal valve":
                continue
            for name, reference in (("sine", Sine(amplitude=0.005, frequency=2.0)),
                                    ("tanh", TanhStep())):
                saved = simulator.integrate_hold
                simulator.integrate_hold = radau_hold
                try:
                    exact = run(structure, reference, options)
                finally:
                    simulator.integrate_hold = saved
                out[f"{structure}, {name}, {valve}"] = {
                    f"{integrator}_max_position_difference_nm": round(float(np.max(np.abs(
                        run(structure, reference, options, integrator) - exact))) * 1e9, 1)
                    for integrator in ("rk4", "regime")}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
