"""Offline closed loop: a position law at a control rate around the plant model.

The law samples the plant state at t_k = k·dt, its current is held (zero-order
hold) until t_(k+1), and the plant is integrated in between by
:func:`ehydraulic_control.core.integrator.integrate_hold`. This is the loop the tests compare
with the paper's theory and the ROS nodes with each other.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ehydraulic_control.core.estimation import VelocityEstimator
from ehydraulic_control.core.integrator import DEFAULT_MAX_STEP, PlantOptions
from ehydraulic_control.core.law_registry import PositionLaw
from ehydraulic_control.core.laws import Measurement, ReferenceSample
from ehydraulic_control.core.metrics import TrackingMetrics, tracking_metrics
from ehydraulic_control.core.model import pressure_force
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_sim.sensors import SensorOptions
from ehydraulic_sim.simulator import PlantSimulator

__all__ = ["CSV_COLUMNS", "SimulationResult", "applied_commands", "run_closed_loop"]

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


def run_closed_loop(law: PositionLaw, reference: Callable[[float], ReferenceSample],
                    plant_rig: RigParameters, *, duration: float, control_rate: float,
                    x0: float = 0.0, options: PlantOptions | None = None,
                    sensor_options: SensorOptions | None = None,
                    max_step: float = DEFAULT_MAX_STEP, integrator: str = "rk4",
                    command_delay: int | Sequence[int] = 0,
                    velocity_estimator: VelocityEstimator | None = None,
                    on_applied: Callable[[int], None] | None = None
                    ) -> SimulationResult:
    """Simulate ``law`` tracking ``reference`` on the rig ``plant_rig``.

    ``law`` carries its own (nominal) rig; ``plant_rig`` with ``options``
    (realism, mismatch factors) is the true one, ``sensor_options`` its
    sensors. ``control_rate`` [Hz] must match the law's ``dt``. Rows hold the
    true state at t_k; the law sees the sensor readings. ``command_delay``
    whole periods pass between the law's output and the valve (a synchronous
    CANopen RPDO, applied at the next SYNC: 1); the valve holds 0 A before. A
    sequence gives each period's own delay (jitter, :func:`applied_commands`).
    ``velocity_estimator``: None, the law sees the measured velocity; else
    it sees this estimate from the position and pressure readings, as the
    controller node computes it when no velocity is measured. ``on_applied``: called
    before each update with the delay [samples] of the command in force over the period
    before, as plant_sim and the CAN bridge report it (none before the first arrives;
    :class:`~ehydraulic_control.controller.delay.DelayFollower` takes them). ``integrator``:
    ``rk4`` (RK4 at ``max_step``) or ``regime`` (longer steps out of the friction's
    stiff band, :func:`~ehydraulic_control.core.integrator.integrate_hold_by_regime`).
    """
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f"duration = {duration!r} s must be positive")
    if not (math.isfinite(control_rate) and control_rate > 0.0):
        raise ValueError(f"control_rate = {control_rate!r} Hz must be positive")
    delays = _delays(command_delay, round(duration * control_rate) + 1)
    dt = 1.0 / control_rate
    if abs(law.dt - dt) > 1e-12 * dt:
        raise ValueError(f"law period {law.dt} s differs from 1/control_rate = {dt} s")
    sim = PlantSimulator(plant_rig, dt, options=options, sensor_options=sensor_options,
                         initial_position=x0, max_step=max_step, integrator=integrator)
    n = round(duration * control_rate) + 1
    rig_vec = sim.rig.vector()
    rows = np.empty((n, 13))
    measured = np.empty((n, 4))  # what the law saw: x_p, p_b, p_t, p_S
    last = None
    commands = np.zeros(n)
    in_force = applied_commands(delays)
    for k in range(n):
        t = sim.time
        reading = sim.read()
        if reading.position_valid or last is None:
            last = reading
        ref = reference(t)
        if on_applied is not None and k > 0 and in_force[k - 1] >= 0:
            on_applied(k - 1 - int(in_force[k - 1]))
        v_seen = last.v_p if velocity_estimator is None else \
            velocity_estimator.update(t, last.x_p, last.p_b, last.p_t)
        out = law.update(ref, Measurement(last.x_p, v_seen, last.p_b, last.p_t,
                                          last.p_S, last.p_R))
        x_p, v_p, p_b, p_t = sim.state[:4]
        measured[k] = (last.x_p, last.p_b, last.p_t, last.p_S)
        rows[k] = (t, ref.x, ref.dx, x_p, v_p, p_b, p_t,
                   pressure_force(p_b, p_t, rig_vec), out.F_pd, out.i_v, out.i_unsat,
                   out.w, out.sign)
        if k < n - 1:
            commands[k] = out.i_v
            j = in_force[k]
            sim.step(sim.screen(commands[j] if j >= 0 else 0.0).applied)
    cols = rows.T
    return SimulationResult(*cols, i_rated=plant_rig.i_rated,
                            info={"control_rate": control_rate, "substeps": sim.n_sub,
                                  "measured": dict(zip(("x_p", "p_b", "p_t", "p_S"),
                                                       measured.T, strict=True))})


def _delays(command_delay: int | Sequence[int], n: int) -> np.ndarray:
    """Each period's command delay [samples], checked: one integer for all, or one each."""
    if isinstance(command_delay, (int, np.integer)) and not isinstance(command_delay, bool):
        delays = np.full(n, int(command_delay))
    else:
        delays = np.asarray(command_delay)
        if delays.ndim != 1 or len(delays) < n or delays.dtype.kind not in "iu":
            raise ValueError(f"command_delay: a sequence needs one integer per period "
                             f"({n}), got {delays.shape} of {delays.dtype}")
        delays = delays[:n]
    if delays.min() < 0 or delays.max() > 1000:
        raise ValueError(f"command_delay = {command_delay!r}: each must be an integer in "
                         f"0..1000")
    return delays


def applied_commands(delays: np.ndarray) -> np.ndarray:
    """Which command is in force over each period: index j, or −1 (none yet, 0 A).

    The command computed at sample j arrives at j + delays[j]; commands arrive
    in order (a topic or a bus does not overtake), so one held up holds up the
    ones behind it. Over [t_k, t_k+1] the newest command arrived by k is held,
    as plant_sim and a synchronous RPDO apply it.
    """
    arrival = np.maximum.accumulate(np.arange(len(delays)) + delays)
    in_force = np.searchsorted(arrival, np.arange(len(delays)), side="right") - 1
    return in_force
