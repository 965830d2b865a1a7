"""Controller structures by name: the one factory the CLI, runner and nodes share."""

from __future__ import annotations

from ehydraulic_control.core.laws import (
    CascadeController,
    CascadeGains,
    GainError,
    NearIOController,
    PIDController,
    PIDGains,
)
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_control.core.tuning import io_gains

__all__ = ["POSITION_STRUCTURES", "PositionLaw", "default_pid_gains", "make_position_law"]

POSITION_STRUCTURES = ("io_linearizing", "cascade", "pid")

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
            raise GainError("io_linearizing needs cascade gains k_o, k_p, k_v")
        return NearIOController(rig, io_gains(cascade, rig.m_p), dt, sign_rule=sign_rule)
    if structure == "cascade":
        if cascade is None:
            raise GainError("cascade needs gains k_o, k_p, k_v")
        return CascadeController(rig, cascade, dt, derivative=derivative,
                                 cutoff_hz=cutoff_hz, sign_rule=sign_rule)
    if structure == "pid":
        if pid is None:
            raise GainError("pid needs PID gains")
        return PIDController(rig, pid, dt)
    raise GainError(f"structure = {structure!r} must be one of {POSITION_STRUCTURES}")


def default_pid_gains(rig: RigParameters) -> PIDGains:
    """A PID baseline for ``rig``: P with velocity feedforward 1/K_q and a little I.

    K_q = C_v1 √((p_S − p_R)/2) / A_b is the valve's velocity gain at half
    the supply pressure drop across each land [m/(s·A)]; p = 3 A/m gives an
    outer bandwidth of about 3·K_q rad/s (≈ 170 rad/s on the default rig),
    well below the hydraulic natural frequency.
    """
    k_q = rig.C_v1 * ((rig.p_S - rig.p_R) / 2.0) ** 0.5 / rig.A_b
    return PIDGains(p=3.0, i=30.0, d=0.0, ff=1.0 / k_q)
