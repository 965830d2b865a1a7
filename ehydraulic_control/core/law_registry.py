"""Controller structures by name: the one list and the one factory of laws.

:func:`make_law` builds every law the project runs (the node, the runner,
batch, the CLI and the loop check): the paper's continuous laws, the force
loop alone, or the sample-rate variant when one of its additions is on.
"""

from __future__ import annotations

import math

from ehydraulic_control.core.laws import (
    CascadeController,
    CascadeGains,
    ForceController,
    NearIOController,
    PIDController,
    PIDGains,
    SettingsError,
)
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_control.core.sample_rate import SampledController
from ehydraulic_control.core.tuning import io_gains

__all__ = ["POSITION_STRUCTURES", "STRUCTURES", "PositionLaw", "default_pid_gains", "make_law",
           "make_position_law", "uses_sample_rate_law"]

POSITION_STRUCTURES = ("io_linearizing", "cascade", "pid")
STRUCTURES = (*POSITION_STRUCTURES, "force")  # force: the inner loop (22) alone

PositionLaw = NearIOController | CascadeController | PIDController


def make_position_law(structure: str, rig: RigParameters, dt: float, *,
                      cascade: CascadeGains | None = None, pid: PIDGains | None = None,
                      sign_rule: str = "exact", derivative: str = "analytic",
                      cutoff_hz: float = 200.0) -> PositionLaw:
    """A position law by name.

    ``io_linearizing`` takes k1..k3 from ``cascade`` by Eq. (35), as the paper
    recommends; ``cascade`` uses the gains directly; ``pid`` needs ``pid``.
    """
    if structure == "io_linearizing":
        if cascade is None:
            raise SettingsError("io_linearizing needs cascade gains k_o, k_p, k_v")
        return NearIOController(rig, io_gains(cascade, rig.m_p), dt, sign_rule=sign_rule,
                                equivalent=cascade)
    if structure == "cascade":
        if cascade is None:
            raise SettingsError("cascade needs gains k_o, k_p, k_v")
        return CascadeController(rig, cascade, dt, derivative=derivative,
                                 cutoff_hz=cutoff_hz, sign_rule=sign_rule)
    if structure == "pid":
        if pid is None:
            raise SettingsError("pid needs PID gains")
        return PIDController(rig, pid, dt)
    raise SettingsError(f"structure = {structure!r} must be one of {POSITION_STRUCTURES}")


def uses_sample_rate_law(structure: str, delay_samples: int = 0,
                         sampled_force_loop: bool = False, k_i: float = 0.0,
                         friction_slope_max: float = math.inf, valve_bandwidth_hz: float = 0.0,
                         horizon: int = 0) -> bool:
    """True when a sample-rate addition is on (then :class:`SampledController` runs)."""
    return structure != "pid" and (delay_samples > 0 or sampled_force_loop or k_i > 0.0
                                   or math.isfinite(friction_slope_max)
                                   or valve_bandwidth_hz > 0.0 or horizon > 0)


def make_law(structure: str, rig: RigParameters, dt: float, *,
             cascade: CascadeGains | None = None, pid: PIDGains | None = None,
             sign_rule: str = "exact", derivative: str = "analytic", cutoff_hz: float = 200.0,
             delay_samples: int = 0, sampled_force_loop: bool = False, k_i: float = 0.0,
             integral_limit: float = 2000.0, friction_slope_max: float = math.inf,
             valve_bandwidth_hz: float = 0.0, valve_damping: float = 0.7, horizon: int = 0,
             horizon_moves: int = 4, rate_penalty: float = 0.0,
             horizon_integrator: str = "rk4"):
    """Any law by name: the sample-rate variant when an addition is on, else the
    continuous law (:func:`make_position_law`, or the force loop (22) alone)."""
    if uses_sample_rate_law(structure, delay_samples, sampled_force_loop, k_i,
                            friction_slope_max, valve_bandwidth_hz, horizon):
        if cascade is None:
            raise SettingsError(f"{structure} needs cascade gains k_o, k_p, k_v")
        return SampledController(rig, cascade, dt, structure=structure, delay=delay_samples,
                                 sampled=sampled_force_loop, k_i=k_i,
                                 integral_limit=integral_limit,
                                 friction_slope_max=friction_slope_max,
                                 valve_bandwidth_hz=valve_bandwidth_hz,
                                 valve_damping=valve_damping, horizon=horizon,
                                 horizon_moves=horizon_moves, rate_penalty=rate_penalty,
                                 horizon_integrator=horizon_integrator)
    if structure == "force":
        if cascade is None:
            raise SettingsError("force needs the gain k_o")
        return ForceController(rig, cascade.k_o, dt, sign_rule=sign_rule)
    return make_position_law(structure, rig, dt, cascade=cascade, pid=pid, sign_rule=sign_rule,
                             derivative=derivative, cutoff_hz=cutoff_hz)


def default_pid_gains(rig: RigParameters) -> PIDGains:
    """A PID baseline for ``rig``: P with velocity feedforward 1/K_q and a little I.

    K_q = C_v1 √((p_S − p_R)/2) / A_b is the valve's velocity gain at half
    the supply pressure drop across each land [m/(s·A)]; p = 3 A/m gives an
    outer bandwidth of about 3·K_q rad/s (≈ 170 rad/s on the default rig),
    well below the hydraulic natural frequency.
    """
    k_q = rig.C_v1 * ((rig.p_S - rig.p_R) / 2.0) ** 0.5 / rig.A_b
    return PIDGains(p=3.0, i=30.0, d=0.0, ff=1.0 / k_q)
