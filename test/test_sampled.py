"""Sample-rate laws: predictor, sampled-data force loop, integral action, discrete check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehydraulic_control.controller.checks import gain_check
from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.core.integrator import PlantOptions
from ehydraulic_control.core.law_registry import make_law, make_position_law
from ehydraulic_control.core.laws import Measurement, ReferenceSample, SettingsError
from ehydraulic_control.core.loop_poles import closed_loop_poles, largest_stable_pole, loop_check
from ehydraulic_control.core.model import pressure_force
from ehydraulic_control.core.reference import Hold, Sine, TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.sample_rate import SampledController, predict_state
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_sim.runner import run_closed_loop
from ehydraulic_sim.simulator import PlantSimulator

RIG = default_rig()
GAINS = cascade_gains(250.0, RIG.m_p)


@pytest.mark.parametrize("delay", [1, 2, 5])
def test_predictor_equals_the_nominal_simulation(delay):
    sim = PlantSimulator(RIG, 1e-3)
    rng = np.random.default_rng(delay)
    commands = rng.uniform(-2e-3, 2e-3, 40)
    states = [sim.state.copy()]
    for i_v in commands:
        sim.step(float(i_v))
        states.append(sim.state.copy())
    plant = PlantOptions().vector()
    for k in range(delay, 40):
        x = states[k - delay]
        m = Measurement(x[0], x[1], x[2], x[3], RIG.p_S, RIG.p_R)
        y = predict_state(m, commands[k - delay:k], 1e-3, sim.n_sub, RIG.vector(), plant)
        np.testing.assert_allclose(y[:4], states[k][:4], rtol=1e-12, atol=1e-15)


def test_sampled_force_loop_reaches_its_target_at_the_next_sample():
    law = SampledController(RIG, GAINS, 1e-3, structure="cascade", sampled=True)
    sim = PlantSimulator(RIG, 1e-3)
    ref = Sine(amplitude=0.005, frequency=3.0)
    misses = []
    for _ in range(400):
        r = sim.read()
        out = law.update(ref(sim.time), Measurement(*r[:6]))
        target = law.last_F_target
        sim.step(out.i_v)
        if abs(out.i_unsat) < RIG.i_rated:
            misses.append(abs(pressure_force(sim.state[2], sim.state[3], RIG.vector())
                              - target))
    assert len(misses) > 350
    assert max(misses) < 1e-3  # N, on forces of kN: the secant converged


def test_continuous_settings_reproduce_the_paper_law():
    """delay 0, no sampled loop, no integral, no guard: the cascade law, to rounding."""
    plain = make_position_law("cascade", RIG, 1e-3, cascade=GAINS)
    wrapped = SampledController(RIG, GAINS, 1e-3, structure="cascade", sampled=False)
    a = run_closed_loop(plain, TanhStep(), RIG, duration=0.3, control_rate=1000.0)
    b = run_closed_loop(wrapped, TanhStep(), RIG, duration=0.3, control_rate=1000.0)
    np.testing.assert_allclose(b.x_p, a.x_p, rtol=0, atol=1e-15)


def test_integral_action_removes_a_load_offset_without_windup():
    # Coulomb/Stribeck friction makes any hold under load hunt (stick-slip, docs/tuning.md);
    # the steady error itself is measured on a rig without it.
    smooth = RIG.replace(F_c=0.0, F_s=0.0)
    loaded = smooth.replace(F_L=500.0)  # a load the nominal model does not know
    results = {}
    for k_i in (0.0, 3e7):
        law = SampledController(smooth, GAINS, 1e-3, structure="cascade", sampled=True,
                                k_i=k_i)
        r = run_closed_loop(law, Hold(0.0), loaded, duration=1.0, control_rate=1000.0)
        results[k_i] = abs(r.error[-1])
    assert results[0.0] > 0.5 * 500.0 / GAINS.k_p  # of the order of F_L / k_p without it
    assert results[3e7] < 1e-3 * results[0.0]
    # a step that rails the valve for tens of ms: the integral is frozen meanwhile
    step = TanhStep(amplitude=0.04, rise_time=0.005)
    law = SampledController(RIG, GAINS, 1e-3, structure="cascade", sampled=True, k_i=3e7)
    sim = PlantSimulator(RIG, 1e-3)
    frozen = []
    overshoot = 0.0
    for _ in range(600):
        r = sim.read()
        before = law.integral
        out = law.update(step(sim.time), Measurement(*r[:6]))
        if out.i_v != out.i_unsat:
            frozen.append(law.integral == before)
        overshoot = max(overshoot, sim.state[0] - 0.04)
        sim.step(out.i_v)
    assert len(frozen) > 10 and all(frozen)
    assert abs(law.integral) * 3e7 <= law.integral_limit + 1e-9
    assert overshoot < 0.1 * 0.04


def test_friction_guard_bounds_the_feedforward():
    law = SampledController(RIG, GAINS, 1e-3, sampled=False, friction_slope_max=1e3)
    free = SampledController(RIG, GAINS, 1e-3, sampled=False)
    ref = ReferenceSample(0.0, 0.0, 0.0, 0.0)
    m = Measurement(0.0, 1e-5, 1.2e7, 9e6, RIG.p_S, RIG.p_R)  # near v = 0, accelerating
    guarded, unguarded = law.update(ref, m), free.update(ref, m)
    assert abs(guarded.dF_pd) < abs(unguarded.dF_pd) / 20


def test_bad_sampled_settings_are_refused():
    with pytest.raises(SettingsError, match="delay"):
        SampledController(RIG, GAINS, 1e-3, delay=-1)
    with pytest.raises(SettingsError, match="k_i"):
        SampledController(RIG, GAINS, 1e-3, k_i=math.nan)
    with pytest.raises(SettingsError, match="structure"):
        SampledController(RIG, GAINS, 1e-3, structure="pid")


def test_discrete_validation_rejects_and_accepts():
    # The paper's near-IO at 1 kHz with one sample of delay: badly damped / unstable.
    problem = gain_check(RIG, ControllerSettings(structure="io_linearizing",
                                                 delay_samples=0, k_i=0.0))
    assert problem == ""
    io_delayed = loop_check(lambda r: make_position_law("io_linearizing", r, 1e-3,
                                                        cascade=GAINS), RIG, 1000.0, 1)
    assert not io_delayed.ok and "damp" in io_delayed.problem
    # With the predictor over the delay the same gains pass, and the node's check says why.
    ok = gain_check(RIG, ControllerSettings(structure="cascade", delay_samples=1,
                                            sampled_force_loop=True))
    assert ok == ""
    bad = gain_check(RIG, ControllerSettings(structure="cascade", delay_samples=1,
                                             sampled_force_loop=True,
                                             gains=cascade_gains(1500.0, RIG.m_p)))
    assert "at 1000 Hz with 1 sample(s) of delay" in bad
    assert "the largest a that passes here is" in bad
    a_max = largest_stable_pole(lambda a, r: SampledController(
        r, cascade_gains(a, RIG.m_p), 1e-3, delay=1), RIG, 1000.0, 1)
    assert 300.0 < a_max < 1500.0
    poles = closed_loop_poles(lambda r: make_position_law("io_linearizing", r, 1e-3,
                                                          cascade=GAINS), RIG, 1000.0)
    assert poles.ok and 0.9 < abs(poles.internal) < 1.0  # the pressure-level mode


def test_near_io_with_a_predictor_records_its_equivalent_cascades_force_demand():
    """With delay_samples the near-IO law's F_p,d is the cascade's (35)-(36) at the
    predicted state: the same trajectory, the same F_p,d (plots, analyze)."""
    g = cascade_gains(250.0, RIG.m_p)
    runs = {s: run_closed_loop(make_law(s, RIG, 1e-3, cascade=g, delay_samples=1),
                               TanhStep(), RIG, duration=0.3, control_rate=1000.0,
                               command_delay=1) for s in ("io_linearizing", "cascade")}
    io, ca = runs["io_linearizing"], runs["cascade"]
    assert np.all(np.isfinite(io.F_pd)) and np.ptp(io.F_pd) > 100.0
    np.testing.assert_allclose(io.F_pd, ca.F_pd, rtol=0, atol=1e-3)
