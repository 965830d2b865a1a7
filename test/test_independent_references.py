"""Independent references where the code used to check itself.

- the predictor (RK4 of the nominal model) against scipy's ``solve_ivp``
  (Radau, tight tolerances) on the model's own rates, Eqs. (1), (2), (9);
- the discrete gain check's poles against a linearisation made here: the
  continuous Jacobian of plant + law by finite differences, the zero-order
  hold by ``scipy.signal.cont2discrete``;
- the velocity estimator's difference filter against its closed form.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import cont2discrete

from ehydraulic_control.core.integrator import PlantOptions, substeps_for
from ehydraulic_control.core.law_registry import make_position_law
from ehydraulic_control.core.laws import Measurement, ReferenceSample
from ehydraulic_control.core.loop_poles import closed_loop_poles
from ehydraulic_control.core.model import acceleration, pressure_derivatives, static_equilibrium
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.sample_rate import predict_state
from ehydraulic_control.core.tuning import cascade_gains

RIG = default_rig()
VEC = RIG.vector()


def _rates(y: np.ndarray, i_v: float) -> np.ndarray:
    """d/dt [x_p, v_p, p_b, p_t] of the nominal model (ideal valve, constant supply)."""
    x, v, p_b, p_t = y
    dp_b, dp_t = pressure_derivatives(x, v, p_b, p_t, i_v, RIG.p_S, RIG.p_R, VEC)
    return np.array([v, acceleration(v, p_b, p_t, RIG.F_L, VEC), dp_b, dp_t])


@pytest.mark.parametrize("delay", [1, 3])
def test_predictor_against_solve_ivp(delay):
    dt = 1e-3
    rng = np.random.default_rng(7 + delay)
    p_b, p_t, _ = static_equilibrium(RIG)
    # moving up at 5 cm/s with about the current that keeps it moving: no velocity
    # reversal, where the friction slope F_s/v_ε is stiff and RK4 at the step its stability
    # allows is far less accurate (issue of the integrator, measured in benchmarks/)
    y = np.array([0.002, 0.05, p_b, p_t])
    commands = rng.uniform(0.8e-3, 1.1e-3, delay)
    predicted = predict_state(Measurement(*y, RIG.p_S, RIG.p_R), commands, dt,
                              substeps_for(dt, RIG, PlantOptions()), VEC,
                              PlantOptions().vector())[:4]
    exact = y.copy()
    for k, i_v in enumerate(commands):
        sol = solve_ivp(lambda t, s, i=float(i_v): _rates(s, i), (k * dt, (k + 1) * dt), exact,
                        method="Radau", rtol=1e-11, atol=[1e-13, 1e-11, 1e-3, 1e-3])
        assert sol.success
        exact = sol.y[:, -1]
    scale = np.array([1e-3, 1e-2, 1e6, 1e6])  # mm, cm/s, MPa
    np.testing.assert_allclose(predicted / scale, exact / scale, rtol=0, atol=1e-4)
    assert not np.allclose(exact, y)  # it moved: the comparison means something


def _law_rates(x: np.ndarray, law, ref: ReferenceSample) -> np.ndarray:
    i_v = law.update(ref, Measurement(*x, RIG.p_S, RIG.p_R)).i_unsat
    return _rates(x, i_v)


def test_discrete_poles_against_an_independent_linearisation():
    """The near-IO law (30) has no states of its own; with no delay its sampled loop is
    the ZOH of the plant linearised with the law's gain matrix: x[k+1] = (Ad + Bd K) x[k]."""
    rate = 1000.0
    gains = cascade_gains(250.0, RIG.m_p)
    big = RIG.replace(i_rated=RIG.i_rated * 1e6)  # no saturation, as the check does
    law = make_position_law("io_linearizing", big, 1.0 / rate, cascade=gains)
    p_b, p_t, i_eq = static_equilibrium(RIG)
    x0 = np.array([0.0, 0.0, p_b, p_t])
    ref = ReferenceSample(0.0, 0.0, 0.0, 0.0)
    # friction at rest is the stiff F_s/v_ε slope; the check's "at rest" point is that
    scale = np.array([1e-3, 1e-2, 1e5, 1e5])
    A = np.empty((4, 4))
    B = np.empty((4, 1))
    K = np.empty((1, 4))
    for j in range(4):
        h = 1e-6 * scale[j]
        e = np.zeros(4)
        e[j] = h
        A[:, j] = (_rates(x0 + e, i_eq) - _rates(x0 - e, i_eq)) / (2 * h)
        K[0, j] = (law.update(ref, Measurement(*(x0 + e), RIG.p_S, RIG.p_R)).i_unsat
                   - law.update(ref, Measurement(*(x0 - e), RIG.p_S, RIG.p_R)).i_unsat) / (2 * h)
    hi = 1e-9
    B[:, 0] = (_rates(x0, i_eq + hi) - _rates(x0, i_eq - hi)) / (2 * hi)
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(4), np.zeros((4, 1))), 1.0 / rate, method="zoh")
    z_mine = np.linalg.eigvals(Ad + Bd @ K)
    poles = closed_loop_poles(lambda r: make_position_law("io_linearizing", r, 1.0 / rate,
                                                          cascade=gains), RIG, rate)
    z_theirs = np.concatenate([poles.z, [poles.internal]])
    for z in z_mine:  # every pole found here is one of the check's, and back
        assert np.min(np.abs(z_theirs - z)) < 2e-3 * max(abs(z), 1e-2), (z, z_theirs)
    for z in z_theirs:
        assert np.min(np.abs(z_mine - z)) < 2e-3 * max(abs(z), 1e-2), (z, z_mine)


def test_difference_estimator_is_its_closed_form():
    """The filtered difference s/(τ s + 1), τ = 1/(2π f_c), by backward Euler: on a ramp
    v_k = c (1 − r^k) with r = τ/(τ + dt); on a sine, after the transient, the steady state
    Re[H(e^(jωdt)) A e^(jωt)] with H(z) = (1 − 1/z)/(τ (1 − 1/z) + dt)."""
    from ehydraulic_control.core.estimation import VelocityEstimator

    dt, f_c = 1e-3, 200.0
    tau = 1.0 / (2 * math.pi * f_c)
    p_b, p_t, _ = static_equilibrium(RIG)
    k = np.arange(120)
    t = k * dt
    c = 0.03
    est = VelocityEstimator(RIG, "difference", f_c)
    got = np.array([est.update(float(tk), float(c * tk), p_b, p_t) for tk in t])
    r = tau / (tau + dt)
    np.testing.assert_allclose(got, c * (1 - r ** k), rtol=1e-12, atol=1e-15)
    A, w = 0.01, 2 * math.pi * 7.0
    est = VelocityEstimator(RIG, "difference", f_c)
    got = np.array([est.update(float(tk), float(A * math.sin(w * tk)), p_b, p_t) for tk in t])
    zi = np.exp(-1j * w * dt)
    H = (1 - zi) / (tau * (1 - zi) + dt)
    steady = np.imag(H * A * np.exp(1j * w * t))
    np.testing.assert_allclose(got[60:], steady[60:], rtol=0, atol=1e-12)
