"""Offline closed loop: a position law at a control rate around the plant model.

The law samples the plant state at t_k = k·dt, its current is held (zero-order
hold) until t_(k+1), and the plant is integrated in between by
:func:`ehydraulic_sim.plant.integrate_hold`. This is the loop the tests compare
with the paper's theory and the ROS nodes with each other.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ehydraulic_control.laws import Measurement, ReferenceSample
from ehydraulic_control.metrics import TrackingMetrics, tracking_metrics
from ehydraulic_control.model import pressure_force, static_equilibrium
from ehydraulic_control.rig import RigParameters
from ehydraulic_control.structures import PositionLaw

from .plant import DEFAULT_MAX_STEP, integrate_hold, substeps_for

__all__ = ["CSV_COLUMNS", "SimulationResult", "initial_state", "run_closed_loop"]

CSV_COLUMNS = ("t", "x_d", "dx_d", "x_p", "v_p", "p_b", "p_t", "F_p", "F_pd",
               "i_v", "i_unsat", "w")


@dataclass
class SimulationResult:
    """Sampled trace of a closed-loop run (one row per control period, SI units)."""

    t: np.ndarray
    x_d: np.ndarray
    dx_d: np.ndarray
    x_p: np.ndarray
    v_p: np.ndarray
    p_b: np.ndarray
    p_t: np.ndarray
    F_p: np.ndarray
    F_pd: np.ndarray
    i_v: np.ndarray
    i_unsat: np.ndarray
    w: np.ndarray
    sign: np.ndarray
    i_rated: float = math.nan
    info: dict[str, object] = field(default_factory=dict)

    @property
    def error(self) -> np.ndarray:
        """Tracking error e = x_p − x_d [m] (the paper's sign)."""
        return self.x_p - self.x_d

    def metrics(self) -> TrackingMetrics:
        """Tracking metrics over the whole run."""
        return tracking_metrics(self.x_d, self.x_p, self.dx_d, self.i_v, self.i_rated)

    def write_csv(self, path: str | Path) -> None:
        """Write the trace with a header row (columns :data:`CSV_COLUMNS`)."""
        columns = [getattr(self, name) for name in CSV_COLUMNS]
        with open(path, "w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow(CSV_COLUMNS)
            for row in zip(*columns, strict=True):
                writer.writerow([f"{value:.10g}" for value in row])


def initial_state(rig: RigParameters, x0: float) -> np.ndarray:
    """Plant state at rest at x_p = ``x0`` [m] with pressures in static equilibrium."""
    if not (isinstance(x0, (int, float)) and math.isfinite(x0)) or abs(x0) >= rig.stroke:
        raise ValueError(f"initial position {x0!r} m must lie within ±stroke = "
                         f"±{rig.stroke} m")
    p_b, p_t, _ = static_equilibrium(rig)
    return np.array([float(x0), 0.0, p_b, p_t])


def run_closed_loop(law: PositionLaw, reference: Callable[[float], ReferenceSample],
                    plant_rig: RigParameters, *, duration: float, control_rate: float,
                    x0: float = 0.0, max_step: float = DEFAULT_MAX_STEP) -> SimulationResult:
    """Simulate ``law`` tracking ``reference`` on the plant ``plant_rig``.

    ``law`` carries its own (nominal) rig; ``plant_rig`` is the true one.
    ``control_rate`` [Hz] must match the law's ``dt``.
    """
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f"duration = {duration!r} s must be positive")
    if not (math.isfinite(control_rate) and control_rate > 0.0):
        raise ValueError(f"control_rate = {control_rate!r} Hz must be positive")
    dt = 1.0 / control_rate
    if abs(law.dt - dt) > 1e-12 * dt:
        raise ValueError(f"law period {law.dt} s differs from 1/control_rate = {dt} s")
    n = round(duration * control_rate) + 1
    n_sub = substeps_for(dt, plant_rig, max_step)
    rig_vec = plant_rig.vector()
    state = initial_state(plant_rig, x0)
    rows = np.empty((n, 13))
    p_S, p_R, F_L = plant_rig.p_S, plant_rig.p_R, plant_rig.F_L
    for k in range(n):
        t = k * dt
        x_p, v_p, p_b, p_t = state
        ref = reference(t)
        out = law.update(ref, Measurement(x_p, v_p, p_b, p_t, p_S, p_R))
        rows[k] = (t, ref.x, ref.dx, x_p, v_p, p_b, p_t,
                   pressure_force(p_b, p_t, rig_vec), out.F_pd, out.i_v, out.i_unsat,
                   out.w, out.sign)
        if k < n - 1:
            state = integrate_hold(state, t, out.i_v, F_L, p_S, p_R, dt, n_sub, rig_vec)
    cols = rows.T
    return SimulationResult(*cols, i_rated=plant_rig.i_rated,
                            info={"control_rate": control_rate, "substeps": n_sub})
