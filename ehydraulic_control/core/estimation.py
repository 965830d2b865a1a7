"""The piston velocity when no sensor measures it (no rclpy).

The laws need v_p (f_F, Eq. (16), and the outer loop, Eq. (31)); a rig
often measures the position and the chamber pressures only. Two estimates:

- ``difference``: the backward difference through a first-order low-pass at
  ``cutoff_hz`` (:func:`laws.filtered_derivative`). Its lag grows as the
  cutoff falls, its noise as it rises.
- ``observer``: a current observer of (x_p, v_p) driven by the model's
  acceleration from the measured pressures, Eq. (9) (friction at the
  estimated velocity, the nominal load), and corrected by the measured
  position, both error poles at ``observer_hz``. With pressures measured the
  acceleration is known, so the estimate has no filter lag; a model error
  ΔF biases it by about ΔF/(m_p · 2π·observer_hz). Its error sits at the
  velocity reversals, where the friction's slope is steep.

Both take the samples' own stamps as the step, so an uneven grid is handled.
"""

from __future__ import annotations

import math

from ehydraulic_control.core.laws import filtered_derivative
from ehydraulic_control.core.model import acceleration
from ehydraulic_control.core.rig import RigParameters

__all__ = ["ESTIMATORS", "VelocityEstimator", "check_estimator"]

ESTIMATORS = ("difference", "observer")


def check_estimator(mode: str, cutoff_hz: float, observer_hz: float) -> None:
    """ValueError naming the setting when the estimator cannot be built from these."""
    if mode not in ESTIMATORS:
        raise ValueError(f"velocity_estimator = {mode!r} must be one of {ESTIMATORS}")
    for name, value in (("velocity_cutoff_hz", cutoff_hz),
                        ("velocity_observer_hz", observer_hz)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} = {value!r} Hz must be positive")


class VelocityEstimator:
    """v_p from the position (and, for the observer, the pressures); module docstring."""

    def __init__(self, rig: RigParameters, mode: str = "difference",
                 cutoff_hz: float = 200.0, observer_hz: float = 200.0) -> None:
        check_estimator(mode, cutoff_hz, observer_hz)
        self.rig = rig
        self._rig_vec = rig.vector()
        self.mode = mode
        self.tau = 1.0 / (2.0 * math.pi * cutoff_hz)
        self.omega = 2.0 * math.pi * observer_hz
        self.reset()

    def reset(self) -> None:
        self.v = 0.0
        self._x: float | None = None  # last position (difference) or its estimate (observer)
        self._t = 0.0
        self._a = 0.0

    def continue_from(self, other: VelocityEstimator) -> None:
        """Take over another estimator's state (a live change of mode or cutoff)."""
        self.v, self._x, self._t, self._a = other.v, other._x, other._t, other._a

    def measured(self, t: float, x_p: float, v_p: float) -> None:
        """A sample that carries its velocity: an estimate taken up later starts from it."""
        self.v, self._x, self._t = v_p, x_p, t

    def update(self, t: float, x_p: float, p_b: float, p_t: float) -> float:
        """The estimate at the sample (t [s], x_p [m], p_b, p_t [Pa])."""
        if self._x is None:
            self._x, self._t = x_p, t
            self._a = self._acceleration(self.v, p_b, p_t)
            return self.v
        dt = t - self._t
        if not dt > 0.0:
            return self.v  # a repeated or older stamp: nothing new
        self._t = t
        if self.mode == "difference":
            self.v = filtered_derivative(x_p, self._x, self.v, self.tau, dt)
            self._x = x_p
            return self.v
        # current observer: predict over the step with the acceleration varying linearly
        # from the last sample's to this one's (its pressures are measured with x_p; the
        # friction taken at the velocity predicted by the last one), correct with the
        # position; the gains place both poles of the error dynamics at z = exp(−ω dt)
        a_prev = self._a
        a_new = self._acceleration(self.v + dt * a_prev, p_b, p_t)
        x_pred = self._x + dt * self.v + dt * dt * (2.0 * a_prev + a_new) / 6.0
        v_pred = self.v + 0.5 * dt * (a_prev + a_new)
        residual = x_p - x_pred
        z = math.exp(-self.omega * dt)
        self._x = x_pred + (1.0 - z * z) * residual
        self.v = v_pred + (1.0 - z) ** 2 / dt * residual
        self._a = self._acceleration(self.v, p_b, p_t)
        return self.v

    def _acceleration(self, v_p: float, p_b: float, p_t: float) -> float:
        """The model's acceleration at v_p, Eq. (9) (observer only; 0 for the difference)."""
        if self.mode != "observer":
            return 0.0
        a = acceleration(v_p, p_b, p_t, self.rig.F_L, self._rig_vec)
        return a if math.isfinite(a) else 0.0  # a bad pressure: coast this step
