"""The controller's settings: one frozen object per change, validated on construction (no rclpy).

A live change builds a new :class:`ControllerSettings` (refused with a
:class:`SettingsError` naming the value) and hands it to the supervisor whole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache

from ehydraulic_control.core.defaults import DEFAULT_POLE_RAD_S, DEFAULT_RATE_HZ
from ehydraulic_control.core.estimation import VelocityEstimator, check_estimator
from ehydraulic_control.core.law_registry import (
    STRUCTURES,
    default_pid_gains,
    uses_sample_rate_law,
)
from ehydraulic_control.core.law_registry import make_law as registry_make_law
from ehydraulic_control.core.laws import CascadeGains, PIDGains, SettingsError
from ehydraulic_control.core.reference import ReferenceError, make_reference
from ehydraulic_control.core.rig import RigParameters, default_rig
from ehydraulic_control.core.sample_rate import check_horizon_integrator, check_valve_horizon
from ehydraulic_control.core.tuning import cascade_gains

__all__ = ["ACTIONS", "HORIZON_SETTINGS", "STRUCTURES", "ControllerSettings", "InterlockLimits",
           "ReferenceSettings", "default_gains", "make_law"]

ACTIONS = ("hold", "disable")


@cache
def _packaged_rig() -> RigParameters:
    """The packaged rig, which the dataclass's rig-dependent defaults are computed for."""
    return default_rig()


def default_gains(m_p: float) -> CascadeGains:
    """The default cascade gains on a rig of moving mass ``m_p`` [kg]: the three poles at
    −DEFAULT_POLE_RAD_S, Eq. (36)."""
    return cascade_gains(DEFAULT_POLE_RAD_S, m_p)


@dataclass(frozen=True)
class ReferenceSettings:
    """Reference generator settings; the offset is the position at ``start``."""

    type: str = "tanh_step"
    amplitude: float = 0.01
    start_time: float = 0.1
    rise_time: float = 0.05
    frequency: float = 2.0
    f1: float = 10.0
    duration: float = 5.0
    segments: tuple[tuple[float, float], ...] = ()
    force_amplitude: float = 1000.0
    # type excitation (core.reference.Excitation): the multisine, the ramps, the holds
    excitation_f_lo: float = 1.0
    excitation_f_hi: float = 80.0
    excitation_tones: int = 16
    excitation_seconds: float = 6.0
    excitation_velocity_max: float = 0.1
    excitation_ramp_velocity: float = 0.002
    excitation_ramp_speeds: int = 3
    excitation_ramp_travel: float = 0.02
    excitation_hold_s: float = 0.5

    def build(self, offset: float, force: bool = False):
        """The generator, starting at ``offset`` [m]; in newtons when ``force``.

        For the force structure the amplitude is ``force_amplitude`` [N] and
        segment targets are read in newtons.
        """
        segments = tuple((offset + target, d) for target, d in self.segments)
        amplitude = self.force_amplitude if force else self.amplitude
        return make_reference(self.type, amplitude=amplitude, offset=offset,
                              start_time=self.start_time, rise_time=self.rise_time,
                              frequency=self.frequency, f1=self.f1, duration=self.duration,
                              segments=segments, excitation=self.excitation())

    def excitation(self) -> dict[str, float]:
        """The :class:`Excitation` settings of ``excitation_*``."""
        return {"f_lo": self.excitation_f_lo, "f_hi": self.excitation_f_hi,
                "tones": self.excitation_tones, "seconds": self.excitation_seconds,
                "velocity_max": self.excitation_velocity_max,
                "ramp_velocity": self.excitation_ramp_velocity,
                "ramp_speeds": self.excitation_ramp_speeds,
                "ramp_travel": self.excitation_ramp_travel, "hold": self.excitation_hold_s}


@dataclass(frozen=True)
class InterlockLimits:
    """Interlock thresholds and actions (``hold`` or ``disable``), SI units."""

    position_min: float = -0.07
    position_max: float = 0.07
    position_action: str = "hold"
    pressure_min: float = 0.0
    pressure_max: float = 23.0e6
    pressure_action: str = "disable"
    tracking_error_max: float = 0.005
    force_error_max: float = 20000.0
    tracking_action: str = "hold"
    stale_periods: int = 20
    stale_action: str = "disable"
    input_action: str = "disable"
    saturation_time_max: float = 0.5
    saturation_action: str = "hold"
    delay_periods: int = 50
    delay_action: str = "hold"

    def __post_init__(self) -> None:
        for name in ("position_action", "pressure_action", "tracking_action", "stale_action",
                     "input_action", "saturation_action", "delay_action"):
            if getattr(self, name) not in ACTIONS:
                raise SettingsError(f"{name} = {getattr(self, name)!r} must be one of {ACTIONS}")
        if not self.position_min < self.position_max:
            raise SettingsError(f"position_min = {self.position_min} m must be below "
                            f"position_max = {self.position_max} m")
        if not self.pressure_min < self.pressure_max:
            raise SettingsError(f"pressure_min = {self.pressure_min} Pa must be below "
                            f"pressure_max = {self.pressure_max} Pa")
        if not self.tracking_error_max > 0.0:
            raise SettingsError(f"tracking_error_max = {self.tracking_error_max} m must be "
                                f"positive")
        if not (isinstance(self.stale_periods, int) and self.stale_periods >= 1):
            raise SettingsError(f"stale_periods = {self.stale_periods!r} must be an integer ≥ 1")
        if not (isinstance(self.delay_periods, int) and self.delay_periods >= 1):
            raise SettingsError(f"delay_periods = {self.delay_periods!r} must be an integer ≥ 1")
        if not self.saturation_time_max > 0.0:
            raise SettingsError(f"saturation_time_max = {self.saturation_time_max} s must be "
                            f"positive")


#: settings of the horizon force loop a running law takes in place (its state kept)
HORIZON_SETTINGS = ("horizon", "horizon_moves", "rate_penalty")


@dataclass(frozen=True)
class ControllerSettings:
    """Everything the controller needs besides the rig (one atomic unit for live tuning)."""

    structure: str = "io_linearizing"
    # on another rig, default_gains(rig.m_p) and default_pid_gains(rig) (ff = 1/K_q):
    # the nodes' parameters take those (controller.parameters)
    gains: CascadeGains = field(default_factory=lambda: default_gains(_packaged_rig().m_p))
    pid: PIDGains = field(default_factory=lambda: default_pid_gains(_packaged_rig()))
    sign_rule: str = "exact"
    derivative: str = "analytic"
    cutoff_hz: float = 200.0
    control_rate: float = DEFAULT_RATE_HZ
    velocity_cutoff_hz: float = 200.0
    velocity_estimator: str = "difference"
    velocity_observer_hz: float = 200.0
    setpoint_bandwidth_hz: float = 5.0
    reference: ReferenceSettings = field(default_factory=ReferenceSettings)
    limits: InterlockLimits = field(default_factory=InterlockLimits)
    # the sample-rate additions (core.sample_rate); all off = the paper's continuous laws
    delay_samples: int = 0
    delay_follow: bool = False  # the predictor follows the measured delay (DelayFollower)
    sampled_force_loop: bool = False
    k_i: float = 0.0
    integral_limit: float = 2000.0
    friction_slope_max: float = math.inf
    # the valve-aware force loop (core.sample_rate, core.force_horizon); 0 = off
    valve_bandwidth_hz: float = 0.0
    valve_damping: float = 0.7
    horizon: int = 0
    horizon_moves: int = 4
    rate_penalty: float = 0.0
    horizon_integrator: str = "rk4"  # the horizon's model: RK4, or by regime (faster)

    def make_velocity_estimator(self, rig: RigParameters) -> VelocityEstimator:
        """The estimate of v_p for measurements without one (:mod:`estimation`)."""
        return VelocityEstimator(rig, self.velocity_estimator, self.velocity_cutoff_hz,
                                 self.velocity_observer_hz)

    @property
    def uses_sampled(self) -> bool:
        """True when a sample-rate addition is on (then :class:`SampledController` runs)."""
        return uses_sample_rate_law(self.structure, self.delay_samples,
                                    self.sampled_force_loop, self.k_i,
                                    self.friction_slope_max, self.valve_bandwidth_hz,
                                    self.horizon)

    def __post_init__(self) -> None:
        if self.structure not in STRUCTURES:
            raise SettingsError(f"structure = {self.structure!r} must be one of {STRUCTURES}")
        if not (math.isfinite(self.control_rate) and self.control_rate > 0.0):
            raise SettingsError(f"control_rate = {self.control_rate} Hz must be positive")
        try:
            check_estimator(self.velocity_estimator, self.velocity_cutoff_hz,
                            self.velocity_observer_hz)
        except ValueError as exc:
            raise SettingsError(str(exc)) from None
        try:
            low, high = self.reference.build(0.0).span()
        except ReferenceError as exc:
            raise SettingsError(f"reference: {exc}") from None
        if self.reference.type == "excitation" and \
                self.reference.excitation_f_hi >= 0.5 * self.control_rate:
            raise SettingsError(f"reference: excitation_f_hi = {self.reference.excitation_f_hi:g} "
                            f"Hz must be below half the control rate "
                            f"({0.5 * self.control_rate:g} Hz)")
        width = self.limits.position_max - self.limits.position_min
        if self.structure != "force" and high - low > width:  # from any start: start() checks
            raise SettingsError(f"reference: x_d moves over {high - low:g} m, more than the soft "
                            f"limits allow ({self.limits.position_min:g} to "
                            f"{self.limits.position_max:g} m); positions are in metres")
        if not (isinstance(self.delay_samples, int) and 0 <= self.delay_samples <= 20):
            raise SettingsError(f"delay_samples = {self.delay_samples!r} must be 0..20")
        if not isinstance(self.delay_follow, bool):
            raise SettingsError(f"delay_follow = {self.delay_follow!r} must be true or false")
        if not (math.isfinite(self.k_i) and self.k_i >= 0.0):
            raise SettingsError(f"k_i = {self.k_i} N/(m·s) must be finite and ≥ 0")
        if not self.integral_limit > 0.0:
            raise SettingsError(f"integral_limit = {self.integral_limit} N must be positive")
        if not self.friction_slope_max > 0.0:
            raise SettingsError(f"friction_slope_max = {self.friction_slope_max} N·s/m must be "
                            f"positive (inf = no bound)")
        check_valve_horizon(1.0 / self.control_rate, self.valve_bandwidth_hz,
                            self.valve_damping, self.horizon, self.horizon_moves,
                            self.rate_penalty)
        check_horizon_integrator(self.horizon_integrator)
        if self.structure == "pid" and self.horizon > 0:
            raise SettingsError("horizon is the model-based laws' (io_linearizing, cascade, "
                            "force); the pid has no force loop")


def make_law(rig: RigParameters, s: ControllerSettings):
    """The law the settings name (:func:`law_registry.make_law`)."""
    return registry_make_law(s.structure, rig, 1.0 / s.control_rate, cascade=s.gains, pid=s.pid,
                             sign_rule=s.sign_rule, derivative=s.derivative,
                             cutoff_hz=s.cutoff_hz, delay_samples=s.delay_samples,
                             sampled_force_loop=s.sampled_force_loop, k_i=s.k_i,
                             integral_limit=s.integral_limit,
                             friction_slope_max=s.friction_slope_max,
                             valve_bandwidth_hz=s.valve_bandwidth_hz,
                             valve_damping=s.valve_damping, horizon=s.horizon,
                             horizon_moves=s.horizon_moves, rate_penalty=s.rate_penalty,
                             horizon_integrator=s.horizon_integrator)
