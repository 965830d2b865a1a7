"""Closed loop on the ideal model: the paper's theory, equivalence and sign rules."""

import numpy as np
import pytest
from scipy.linalg import expm

from ehydraulic_control.core.law_registry import default_pid_gains, make_position_law
from ehydraulic_control.core.model import pressure_force_rate
from ehydraulic_control.core.reference import Hold, TanhStep
from ehydraulic_control.core.tuning import cascade_gains, io_gains, io_gains_from_poles
from ehydraulic_sim.runner import run_closed_loop

OFFSET = 0.002  # m


def _third_order_error(io, e0, t):
    """Closed-form solution of e''' + k3 ë + k2 ė + k1 e = 0, e(0)=e0, ė(0)=ë(0)=0."""
    a = np.array([[0, 1, 0], [0, 0, 1], [-io.k1, -io.k2, -io.k3]], dtype=float)
    return np.array([(expm(a * tk) @ [e0, 0.0, 0.0])[0] for tk in t])


def _io_law(rig, rate, a=250.0, **kw):
    return make_position_law("io_linearizing", rig, 1.0 / rate,
                             cascade=cascade_gains(a, rig.m_p), **kw)


def test_near_io_error_follows_triple_pole_closed_form(rig):
    a, rate = 250.0, 50_000.0
    r = run_closed_loop(_io_law(rig, rate, a), Hold(0.0), rig, duration=0.08,
                        control_rate=rate, x0=OFFSET)
    theory = OFFSET * (1 + a * r.t + (a * r.t) ** 2 / 2) * np.exp(-a * r.t)
    deviation = np.max(np.abs(r.error - theory)) / OFFSET
    assert deviation <= 0.02  # measured 0.70 % at 50 kHz (1.7 % at 20 kHz)


def test_near_io_error_follows_distinct_poles(rig):
    rate = 50_000.0
    io = io_gains_from_poles([150.0, 250.0, 400.0])
    from ehydraulic_control.core.laws import NearIOController

    law = NearIOController(rig, io, 1.0 / rate)
    r = run_closed_loop(law, Hold(0.0), rig, duration=0.08, control_rate=rate, x0=-OFFSET)
    theory = _third_order_error(io, -OFFSET, r.t[::20])
    deviation = np.max(np.abs(r.error[::20] - theory)) / OFFSET
    assert deviation <= 0.02


def test_sampling_degrades_gracefully(rig):
    """Deviation from the continuous theory shrinks with the control rate (design.md, Sampling)."""
    a = 250.0
    deviations = []
    for rate in (1000.0, 5000.0, 20000.0):
        r = run_closed_loop(_io_law(rig, rate, a), Hold(0.0), rig, duration=0.08,
                            control_rate=rate, x0=OFFSET)
        theory = OFFSET * (1 + a * r.t + (a * r.t) ** 2 / 2) * np.exp(-a * r.t)
        deviations.append(np.max(np.abs(r.error - theory)) / OFFSET)
    assert deviations[0] > deviations[1] > deviations[2]
    assert deviations[2] < 0.02 < deviations[0]


@pytest.mark.parametrize("rate", [1000.0, 20000.0])
def test_cascade_analytic_equals_near_io(rig, rate):
    """Paper Fig. 3: both structures at poles −250 give the same trajectory."""
    g = cascade_gains(250.0, rig.m_p)
    io = run_closed_loop(make_position_law("io_linearizing", rig, 1 / rate, cascade=g),
                         TanhStep(), rig, duration=0.5, control_rate=rate)
    ca = run_closed_loop(make_position_law("cascade", rig, 1 / rate, cascade=g),
                         TanhStep(), rig, duration=0.5, control_rate=rate)
    assert np.max(np.abs(io.x_p - ca.x_p)) <= 1e-9
    np.testing.assert_allclose(io.i_v, ca.i_v, rtol=0, atol=1e-12)
    # the near-IO law records its equivalent cascade's F_p,d (35)-(36), for the plots
    np.testing.assert_allclose(io.F_pd, ca.F_pd, rtol=0, atol=1e-6)
    assert np.ptp(io.F_pd) > 100.0


@pytest.mark.parametrize(("rate", "cutoff", "bound"),
                         [(20000.0, 1000.0, 2e-6), (1000.0, 200.0, 6e-5)])
def test_cascade_numerical_derivative_is_close(rig, rate, cutoff, bound):
    # Measured: 0.88 µm at 20 kHz / 1 kHz cutoff, 43 µm at 1 kHz / 200 Hz cutoff.
    g = cascade_gains(250.0, rig.m_p)
    io = run_closed_loop(make_position_law("io_linearizing", rig, 1 / rate, cascade=g),
                         TanhStep(), rig, duration=0.5, control_rate=rate)
    cn = run_closed_loop(make_position_law("cascade", rig, 1 / rate, cascade=g,
                                           derivative="numerical", cutoff_hz=cutoff),
                         TanhStep(), rig, duration=0.5, control_rate=rate)
    difference = np.max(np.abs(io.x_p - cn.x_p))
    assert 0.0 < difference <= bound


def _residuals(rig, r):
    rv = rig.vector()
    return np.array([pressure_force_rate(x, v, pb, pt, i, rig.p_S, rig.p_R, rv) - w
                     for x, v, pb, pt, i, w in zip(r.x_p, r.v_p, r.p_b, r.p_t,
                                                   r.i_unsat, r.w)])


@pytest.mark.parametrize("rate", [1000.0, 20000.0])
def test_exact_sign_rule_linearizes_every_sample(rig, rate):
    r = run_closed_loop(_io_law(rig, rate), TanhStep(), rig, duration=0.5, control_rate=rate)
    ibar = r.i_unsat - rig.i_v_off
    assert np.count_nonzero(np.diff(np.sign(ibar))) >= 2  # the current does change sign
    res = _residuals(rig, r)
    assert np.max(np.abs(res)) <= 1e-12 * np.max(np.abs(r.w)) + 1e-8


@pytest.mark.parametrize("rate", [1000.0, 20000.0])
def test_previous_sign_rule_errs_only_where_the_sign_changes(rig, rate):
    r = run_closed_loop(_io_law(rig, rate, sign_rule="previous"), TanhStep(), rig,
                        duration=0.5, control_rate=rate)
    ibar = r.i_unsat - rig.i_v_off
    changed = np.flatnonzero(np.diff(np.sign(ibar))) + 1
    res = np.abs(_residuals(rig, r))
    tiny = 1e-12 * np.max(np.abs(r.w)) + 1e-8
    assert changed.size >= 2
    assert np.all(res[changed] > tiny)  # wrong branch of g_F at each change
    others = np.setdiff1d(np.arange(len(res)), changed)
    assert np.max(res[others]) <= tiny
    # No chatter on this run: the sign changes no more often than the exact rule's.
    exact = run_closed_loop(_io_law(rig, rate), TanhStep(), rig, duration=0.5,
                            control_rate=rate)
    assert changed.size <= np.count_nonzero(np.diff(np.sign(exact.i_unsat))) + 2


def test_pid_baseline_tracks_and_saturates_safely(rig):
    r = run_closed_loop(make_position_law("pid", rig, 1e-3, pid=default_pid_gains(rig)),
                        TanhStep(), rig, duration=0.5, control_rate=1000.0)
    m = r.metrics()
    assert m.max_abs_error < 1e-3  # measured 0.23 mm on the 10 mm step
    assert np.all((-rig.i_rated <= r.i_v) & (r.i_v <= rig.i_rated))
    big = run_closed_loop(make_position_law("pid", rig, 1e-3, pid=default_pid_gains(rig)),
                          TanhStep(amplitude=0.06, rise_time=0.01), rig, duration=0.5,
                          control_rate=1000.0)
    assert big.metrics().saturated_share > 0.0
    assert np.all((-rig.i_rated <= big.i_v) & (big.i_v <= rig.i_rated))
    railed = np.abs(big.i_unsat) > rig.i_rated  # each railed sample at its own sign
    assert (big.i_unsat[railed] > 0).any()
    np.testing.assert_array_equal(big.i_v[railed], np.sign(big.i_unsat[railed]) * rig.i_rated)
    assert np.all(np.isfinite(big.x_p))


def test_saturation_keeps_unsaturated_value(rig):
    law = _io_law(rig, 1000.0)
    r = run_closed_loop(law, TanhStep(amplitude=0.05, rise_time=0.005), rig, duration=0.3,
                        control_rate=1000.0)
    saturated = np.abs(r.i_unsat) > rig.i_rated
    assert saturated.any()
    np.testing.assert_array_equal(r.i_v[saturated], np.sign(r.i_unsat[saturated]) * rig.i_rated)
    assert (r.i_unsat[saturated] < 0).any() and (r.i_unsat[saturated] > 0).any()
    inside = ~saturated
    np.testing.assert_array_equal(r.i_v[inside], r.i_unsat[inside])
    assert io_gains(cascade_gains(250.0, rig.m_p), rig.m_p).k3 == pytest.approx(750.0)


def test_force_loop_error_decays_at_k_o(rig):
    """Eq. (21): ė_F + k_o e_F = 0 for the force loop (22) alone, at 50 kHz."""
    from ehydraulic_control.core.laws import ForceController, Measurement
    from ehydraulic_sim.simulator import PlantSimulator

    rate, k_o = 50_000.0, 250.0
    sim = PlantSimulator(rig, 1.0 / rate)
    law = ForceController(rig, k_o, 1.0 / rate)
    F0 = rig.A_b * sim.state[2] - rig.A_t * sim.state[3]
    F_pd = F0 + 50.0  # 50 N above equilibrium: the piston accelerates, unsaturated
    errors, times = [], []
    for _ in range(int(0.02 * rate)):
        r = sim.read()
        out = law.update(F_pd, 0.0, Measurement(r.x_p, r.v_p, r.p_b, r.p_t, r.p_S, r.p_R))
        errors.append(rig.A_b * r.p_b - rig.A_t * r.p_t - F_pd)
        times.append(sim.time)
        sim.step(out.i_v)
    theory = -50.0 * np.exp(-k_o * np.array(times))
    assert np.max(np.abs(np.array(errors) - theory)) < 0.05  # N; measured 0.006 N


def test_pid_conditional_integration_does_not_wind_up(rig):
    from ehydraulic_control.core.laws import Measurement, PIDController, PIDGains, ReferenceSample

    m = Measurement(0.0, 0.0, 8e6, 12e6, rig.p_S, rig.p_R)
    far = ReferenceSample(0.05, 0.0, 0.0, 0.0)  # 50 mm error: saturated at once
    for mode in ("conditional", "back_calculation", "none"):
        law = PIDController(rig, PIDGains(p=3.0, i=30.0, anti_windup=mode), 1e-3)
        for _ in range(1000):
            out = law.update(far, m)
        assert out.i_v == rig.i_rated
        if mode == "none":
            assert law.integral > 1.0  # 1 s × 30 × 0.05: wound up
        else:
            assert law.integral < 0.01  # held near the clamp


class _Recording:
    """A law that answers a known current sequence and records what it was given."""

    def __init__(self, dt: float, currents) -> None:
        self.dt = dt
        self.currents = list(currents)
        self.seen = []

    def update(self, ref, m):
        from ehydraulic_control.core.laws import ControlOutput

        self.seen.append(m)
        i_v = self.currents[len(self.seen) - 1]
        return ControlOutput(i_v, i_v, 0.0, 0.0, 0.0, 1.0)


def test_command_delay_applies_each_current_one_period_late(rig):
    """command_delay 1 (a synchronous RPDO) = the law answering one period later."""
    dt, n = 1e-3, 40
    currents = [0.002 * np.sin(0.3 * k) for k in range(n + 1)]
    late = run_closed_loop(_Recording(dt, currents), Hold(0.0), rig, duration=n * dt,
                           control_rate=1e3, command_delay=1)
    shifted = run_closed_loop(_Recording(dt, [0.0, *currents]), Hold(0.0), rig,
                              duration=n * dt, control_rate=1e3)
    np.testing.assert_array_equal(late.x_p, shifted.x_p)
    assert np.max(np.abs(late.x_p - late.x_p[0])) > 1e-5  # the currents moved the piston
    with pytest.raises(ValueError, match="command_delay"):
        run_closed_loop(_Recording(dt, currents), Hold(0.0), rig, duration=dt,
                        control_rate=1e3, command_delay=-1)


def test_velocity_estimate_is_the_filtered_backward_difference(rig):
    from ehydraulic_control.core.estimation import VelocityEstimator
    from ehydraulic_control.core.laws import filtered_derivative

    dt, n, cutoff = 1e-3, 60, 200.0
    law = _Recording(dt, [0.004] * (n + 1))
    r = run_closed_loop(law, Hold(0.0), rig, duration=n * dt, control_rate=1e3,
                        velocity_estimator=VelocityEstimator(rig, "difference", cutoff))
    tau = 1.0 / (2.0 * np.pi * cutoff)
    v = 0.0
    expected = [0.0]
    for k in range(1, n + 1):
        v = filtered_derivative(r.x_p[k], r.x_p[k - 1], v, tau, dt)
        expected.append(v)
    seen = np.array([m.v_p for m in law.seen])
    np.testing.assert_allclose(seen, expected, rtol=1e-12, atol=1e-15)  # dt from stamps
    assert np.max(np.abs(seen - r.v_p)) > 1e-4  # not the measured velocity
