"""The plant's ``regime`` integrator: longer steps where the friction's regime allows.

Against scipy's Radau (rtol 1e-10) on the same commands, replayed hold by hold (an
open-loop replay: the integrators are compared, not a loop's sensitivity to them), on
random realistic rigs with valve reversals and end-stop contact; the batch and the runner
on the same kernel; bad options refused with the reason.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ehydraulic_control.core.integrator import (
    P_FLOOR,
    PlantOptions,
    check_integrator,
    integrate_hold,
    integrate_hold_by_regime,
    plant_rhs,
    regime_step_for,
    start_state,
    substeps_for,
    true_rig,
)
from ehydraulic_control.core.law_registry import default_pid_gains, make_position_law
from ehydraulic_control.core.model import static_equilibrium
from ehydraulic_control.core.reference import Sine, TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_sim.batch import run_batch
from ehydraulic_sim.runner import run_closed_loop
from ehydraulic_sim.simulator import PlantSimulator

NOMINAL = default_rig()
DT = 1e-3


def _replay(kind: str, commands: np.ndarray, rig, options: PlantOptions) -> np.ndarray:
    """[x_p, v_p, p_b, p_t] at every sample with ``commands`` held in turn, from rest."""
    rv, pv = rig.vector(), options.vector()
    p_b, p_t, i_eq = static_equilibrium(rig)
    y = np.array([0.0, 0.0, p_b, p_t, i_eq, 0.0])
    n_sub, long_step = substeps_for(DT, rig, options), regime_step_for(DT, rig, options)
    out = np.empty(6)
    xs = [y[:4].copy()]
    for k, i_v in enumerate(commands):
        t = k * DT
        if kind == "radau":
            def rates(tt, yy, i_v=float(i_v)):
                plant_rhs(tt, yy, i_v, rig.F_L, rv, pv, out)
                return out.copy()

            sol = solve_ivp(rates, (t, t + DT), start_state(y, i_v, rv, pv), method="Radau",
                            rtol=1e-10, atol=[1e-12, 1e-10, 1e-2, 1e-2, 1e-12, 1e-9])
            assert sol.success
            y = sol.y[:, -1].copy()
            y[2], y[3] = max(y[2], pv[P_FLOOR]), max(y[3], pv[P_FLOOR])
        elif kind == "rk4":
            y = integrate_hold(y, t, i_v, rig.F_L, DT, n_sub, rv, pv)
        else:
            y = integrate_hold_by_regime(y, t, i_v, rig.F_L, DT, n_sub, long_step, rv, pv)
        xs.append(y[:4].copy())
    return np.array(xs)


@pytest.mark.parametrize("case", range(4))
def test_regime_against_radau_on_random_realistic_rigs(case):
    rng = np.random.default_rng(100 + case)
    options = PlantOptions(valve_bandwidth_hz=rng.uniform(100.0, 200.0),
                           beta_e_scale=rng.uniform(0.8, 1.2),
                           friction_scale=rng.uniform(0.7, 1.3),
                           supply_dip_depth=3e6, supply_dip_start=0.1)
    rig = true_rig(NOMINAL, options)
    # the PID's commands on a 2 Hz sine: the spool reverses, v crosses zero; case 2 a
    # tanh step, at rest before and after (the friction's stiff band, where a long step
    # is unstable); case 3 asks for 100 mm, beyond the 75 mm stroke: the end stop
    reference = (TanhStep(start_time=0.1) if case == 2 else
                 Sine(amplitude=0.1 if case == 3 else 0.005, frequency=2.0))
    law = make_position_law("pid", NOMINAL, DT, pid=default_pid_gains(NOMINAL))
    run = run_closed_loop(law, reference, NOMINAL, duration=0.4, control_rate=1.0 / DT,
                          options=options)
    commands = run.i_v[:-1]
    assert np.any(np.diff(np.sign(commands)) != 0)  # a valve reversal
    exact = _replay("radau", commands, rig, options)
    if case == 3:
        assert np.max(np.abs(exact)) > rig.stroke  # contact
    regime = _replay("regime", commands, rig, options)
    # measured 59-385 nm (RK4 at 100 µs: 1-680 nm, the most in contact)
    assert np.max(np.abs(regime[:, 0] - exact[:, 0])) <= 1e-6
    # and it took long steps: not RK4's trace
    assert np.max(np.abs(regime[:, 0] - _replay("rk4", commands, rig, options)[:, 0])) > 1e-10


def test_the_exponential_step_at_rest_against_radau():
    """Deep in the friction's stiff band (|v| ≤ 0.29 mm/s = 0.29 v_ε): the exponential RK4
    steps. Velocity and pressures are compared too, where the position hardly moves."""
    _, _, i_eq = static_equilibrium(NOMINAL)
    k = np.arange(300)
    commands = i_eq + 5e-6 * np.sin(2 * np.pi * 5.0 * k * DT)
    options = PlantOptions()
    exact = _replay("radau", commands, NOMINAL, options)
    assert np.max(np.abs(exact[:, 1])) < 0.3 * NOMINAL.v_eps  # at rest throughout
    error = np.max(np.abs(_replay("regime", commands, NOMINAL, options) - exact), axis=0)
    # measured 0.19 nm, 3.5e-8 m/s, 1.9 Pa (a wrong weight of the scheme: 0.9 mm/s, 1.3 kPa)
    assert error[0] <= 2e-9 and error[1] <= 3e-7 and max(error[2:]) <= 20.0, error
    rk4 = _replay("rk4", commands, NOMINAL, options)
    assert np.max(np.abs(rk4[:, 2] - exact[:, 2])) < 1e-3  # RK4 at 100 µs, 3e-6 Pa
    assert error[2] > 1e-2  # the exponential steps ran, not RK4's


@pytest.mark.parametrize("structure", ["io_linearizing", "pid"])
def test_batch_and_runner_share_the_regime_kernel(structure):
    # at 2 kHz, where near-IO through the 150 Hz valve does not ring (at 1 kHz it does,
    # and its trace then follows rounding: test_valve_aware.py)
    options = [PlantOptions(), PlantOptions(valve_bandwidth_hz=150.0, friction_scale=1.3)]
    ref = Sine(amplitude=0.005, frequency=4.0)
    gains = cascade_gains(250.0, NOMINAL.m_p)
    batch = run_batch(structure, NOMINAL, ref, duration=0.3, control_rate=2000.0,
                      cascade=[gains] * 2, pid=[default_pid_gains(NOMINAL)] * 2,
                      options=options, integrator="regime", keep_traces=True)
    for j, opt in enumerate(options):
        law = make_position_law(structure, NOMINAL, 5e-4, cascade=gains,
                                pid=default_pid_gains(NOMINAL))
        offline = run_closed_loop(law, ref, NOMINAL, duration=0.3, control_rate=2000.0,
                                  options=opt, integrator="regime")
        np.testing.assert_allclose(batch.x_p[j], offline.x_p, rtol=0, atol=1e-15)
        law.reset()
        rk4 = run_closed_loop(law, ref, NOMINAL, duration=0.3, control_rate=2000.0,
                              options=opt)
        assert not np.array_equal(rk4.x_p, offline.x_p)  # the option reached the kernel


def test_the_long_step_is_held_by_the_valve_and_the_period():
    assert regime_step_for(1e-3, NOMINAL) == pytest.approx(2.5e-4)
    assert regime_step_for(1e-4, NOMINAL) == pytest.approx(1e-4)  # never past the period
    fast = regime_step_for(1e-3, NOMINAL, PlantOptions(valve_bandwidth_hz=400.0))
    assert fast == pytest.approx(0.42 / (2 * np.pi * 400.0))


@pytest.mark.parametrize(("integrator", "max_step", "reason"), [
    ("euler", 1e-4, "integrator = 'euler' must be one of rk4, regime"),
    ("rk4", 2e-4, "max_step = 0.0002 s is above the accuracy bound 0.0001 s"),
    ("regime", float("nan"), "max_step = nan s must be a positive number"),
    ("rk4", 0.0, "max_step = 0.0 s must be a positive number"),
])
def test_bad_integrator_options_are_refused_with_the_reason(integrator, max_step, reason):
    with pytest.raises(ValueError, match=re.escape(reason)):
        check_integrator(integrator, max_step)
    with pytest.raises(ValueError, match=r"must be|above the accuracy bound"):
        PlantSimulator(NOMINAL, DT, integrator=integrator, max_step=max_step)
    law = make_position_law("pid", NOMINAL, DT, pid=default_pid_gains(NOMINAL))
    with pytest.raises(ValueError, match=r"must be|above the accuracy bound"):
        run_closed_loop(law, Sine(), NOMINAL, duration=0.01, control_rate=1.0 / DT,
                        integrator=integrator, max_step=max_step)
    with pytest.raises(ValueError, match=r"must be|above the accuracy bound"):
        run_batch("pid", NOMINAL, Sine(), duration=0.01, control_rate=1.0 / DT,
                  pid=[default_pid_gains(NOMINAL)], integrator=integrator, max_step=max_step)
