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

import numpy as np
from numba import njit

from ehydraulic_control.core.laws import filtered_derivative
from ehydraulic_control.core.model import acceleration
from ehydraulic_control.core.rig import RigParameters

__all__ = ["ESTIMATE", "ESTIMATORS", "VelocityEstimator", "check_estimator", "estimate_velocity"]

ESTIMATORS = ("difference", "observer")


def check_estimator(mode: str, cutoff_hz: float, observer_hz: float) -> None:
    """ValueError naming the setting when the estimator cannot be built from these."""
    if mode not in ESTIMATORS:
        raise ValueError(f"velocity_estimator = {mode!r} must be one of {ESTIMATORS}")
    for name, value in (("velocity_cutoff_hz", cutoff_hz),
                        ("velocity_observer_hz", observer_hz)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} = {value!r} Hz must be positive")


#: the estimator's state: v [m/s], the last x (or its estimate) [m], its t [s], the
#: model's acceleration there [m/s²], and whether a sample came (:func:`estimate_velocity`)
ESTIMATE = ("v", "x", "t", "a", "have_x")
E_V, E_X, E_T, E_A, E_HAVE_X = range(len(ESTIMATE))


@njit(cache=True)
def _observer_acceleration(v_p: float, p_b: float, p_t: float, F_L: float,
                           rig_vec: np.ndarray) -> float:
    """The model's acceleration at v_p, Eq. (9); a bad pressure coasts the step (0)."""
    a = acceleration(v_p, p_b, p_t, F_L, rig_vec)
    return a if math.isfinite(a) else 0.0


@njit(cache=True)
def estimate_velocity(E: np.ndarray, observer: bool, tau: float, omega: float, t: float,
                      x_p: float, p_b: float, p_t: float, F_L: float,
                      rig_vec: np.ndarray) -> float:
    """The estimate at the sample (t [s], x_p [m], p_b, p_t [Pa]); ``E`` (:data:`ESTIMATE`)
    updated in place. Compiled, so that the rig cycle's kernel estimates as offline."""
    if E[E_HAVE_X] == 0.0:
        E[E_X], E[E_T], E[E_HAVE_X] = x_p, t, 1.0
        E[E_A] = _observer_acceleration(E[E_V], p_b, p_t, F_L, rig_vec) if observer else 0.0
        return E[E_V]
    dt = t - E[E_T]
    if not dt > 0.0:
        return E[E_V]  # a repeated or older stamp: nothing new
    E[E_T] = t
    if not observer:
        E[E_V] = filtered_derivative(x_p, E[E_X], E[E_V], tau, dt)
        E[E_X] = x_p
        return E[E_V]
    # current observer: predict over the step with the acceleration varying linearly
    # from the last sample's to this one's (its pressures are measured with x_p; the
    # friction taken at the velocity predicted by the last one), correct with the
    # position; the gains place both poles of the error dynamics at z = exp(−ω dt)
    v = E[E_V]
    a_prev = E[E_A]
    a_new = _observer_acceleration(v + dt * a_prev, p_b, p_t, F_L, rig_vec)
    x_pred = E[E_X] + dt * v + dt * dt * (2.0 * a_prev + a_new) / 6.0
    v_pred = v + 0.5 * dt * (a_prev + a_new)
    residual = x_p - x_pred
    z = math.exp(-omega * dt)
    E[E_X] = x_pred + (1.0 - z * z) * residual
    E[E_V] = v_pred + (1.0 - z) ** 2 / dt * residual
    E[E_A] = _observer_acceleration(E[E_V], p_b, p_t, F_L, rig_vec)
    return E[E_V]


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
        self.state = np.zeros(len(ESTIMATE))

    @property
    def v(self) -> float:
        return float(self.state[E_V])

    def continue_from(self, other: VelocityEstimator) -> None:
        """Take over another estimator's state (a live change of mode or cutoff)."""
        self.state[:] = other.state

    def measured(self, t: float, x_p: float, v_p: float) -> None:
        """A sample that carries its velocity: an estimate taken up later starts from it."""
        self.state[E_V], self.state[E_X], self.state[E_T] = v_p, x_p, t
        self.state[E_HAVE_X] = 1.0

    def update(self, t: float, x_p: float, p_b: float, p_t: float) -> float:
        """The estimate at the sample (t [s], x_p [m], p_b, p_t [Pa])."""
        return float(estimate_velocity(self.state, self.mode == "observer", self.tau,
                                       self.omega, t, x_p, p_b, p_t, self.rig.F_L,
                                       self._rig_vec))
