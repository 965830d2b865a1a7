"""The valve-aware force loop: spool estimate, horizon, parameters, gain check, live tuning."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from ehydraulic_control.controller.checks import gain_check, settings_poles
from ehydraulic_control.controller.parameters import settings_from_parameters
from ehydraulic_control.controller.settings import ControllerSettings, make_law
from ehydraulic_control.controller.supervisor import ControllerCore
from ehydraulic_control.core.integrator import PlantOptions
from ehydraulic_control.core.laws import Measurement, SettingsError
from ehydraulic_control.core.reference import Sine, TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.sample_rate import Q_LONG_STEP, Q_N_SUB, SampledController
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_sim.runner import run_closed_loop
from ehydraulic_sim.sensors import SensorOptions
from ehydraulic_sim.simulator import PlantSimulator

RIG = default_rig()
VALVE = 150.0


def _rms(result, skip: float = 0.0) -> float:
    sel = result.t >= skip
    return float(np.sqrt(np.mean((result.x_p[sel] - result.x_d[sel]) ** 2)))


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_the_spool_estimate_is_the_plants_spool_when_the_valve_model_is_exact(delay):
    """The law sees the position d samples late; its spool estimate at the present
    sample, from the commands alone through the nominal valve, is the plant's."""
    dt = 1e-3
    sim = PlantSimulator(RIG, dt, options=PlantOptions(valve_bandwidth_hz=VALVE,
                                                      valve_damping=0.7))
    law = SampledController(RIG, cascade_gains(250.0, RIG.m_p), dt, delay=delay,
                            valve_bandwidth_hz=VALVE, valve_damping=0.7, horizon=4,
                            rate_penalty=0.1, friction_slope_max=2e3)
    sim.state[4:6] = 0.0  # the spool at rest where the estimate starts (reset())
    ref = Sine(amplitude=0.005, frequency=5.0)
    states = [sim.state.copy()] * (delay + 1)
    worst = 0.0
    moved = 0.0
    for k in range(300):
        x = states[-1 - delay]
        m = Measurement(x[0], x[1], x[2], x[3], RIG.p_S, RIG.p_R)
        i_v = law.update(ref(k * dt), m).i_v
        truth = sim.state[4:6]
        worst = max(worst, abs(law.spool_estimate[0] - truth[0]),
                    abs(law.spool_estimate[1] - truth[1]) * dt)
        moved = max(moved, abs(truth[0]))
        sim.step(float(i_v))
        states.append(sim.state.copy())
    assert moved > 1e-3  # the spool travelled
    assert worst <= 1e-9, worst


@pytest.mark.parametrize("delay", [0, 1])
def test_on_the_ideal_rig_the_horizon_law_is_the_sampled_law(delay):
    """Ideal valve, no rate penalty, one move per sample: each sample's target is
    reachable by its own command, so the horizon solves what the one-step loop does."""
    g = cascade_gains(250.0, RIG.m_p)
    sensors = SensorOptions(delay_samples=delay)

    def rms(**extra) -> float:
        law = SampledController(RIG, g, 1e-3, delay=delay, sampled=True, **extra)
        return _rms(run_closed_loop(law, TanhStep(), RIG, duration=0.4, control_rate=1000.0,
                                    sensor_options=sensors))

    one_step = rms()
    horizon = rms(horizon=4, horizon_moves=4)
    assert one_step > 1e-6  # a real error to compare
    assert abs(horizon - one_step) <= 0.01 * one_step, (horizon, one_step)


def test_through_the_valve_the_horizon_tracks_where_the_one_step_loop_rings():
    """150 Hz valve, 1 kHz, one sample of delay: the one-step inversion through the
    valve rings (measured 1.03 mm RMS on the sine); the horizon holds it (0.021 mm)."""
    g = cascade_gains(400.0, RIG.m_p)
    options = PlantOptions(valve_bandwidth_hz=VALVE)
    sensors = SensorOptions(delay_samples=1)
    common = {"delay": 1, "sampled": True, "valve_bandwidth_hz": VALVE,
              "friction_slope_max": 2e3}

    def rms(**extra) -> float:
        law = SampledController(RIG, g, 1e-3, **common, **extra)
        r = run_closed_loop(law, Sine(amplitude=0.01, frequency=2.0), RIG, duration=0.75,
                            control_rate=1000.0, options=options, sensor_options=sensors)
        return _rms(r, 0.25) if np.all(np.isfinite(r.x_p)) else math.inf

    assert rms(horizon=4, rate_penalty=0.1) < 0.05e-3
    assert rms() > 0.5e-3


def test_the_horizon_by_regime_tracks_as_rk4_does():
    """The horizon's model by regime (longer steps where the friction allows) gives the
    law of the RK4 model within 2 % on the sine through a 150 Hz valve, and steps it
    with fewer model evaluations (its long step above the RK4 step)."""
    g = cascade_gains(400.0, RIG.m_p)
    options = PlantOptions(valve_bandwidth_hz=VALVE)
    sensors = SensorOptions(delay_samples=1)
    out = {}
    for integrator in ("rk4", "regime"):
        law = SampledController(RIG, g, 1e-3, delay=1, sampled=True, valve_bandwidth_hz=VALVE,
                                friction_slope_max=2e3, horizon=4, rate_penalty=0.1,
                                horizon_integrator=integrator)
        q = law.parameters()[0]
        out[integrator] = (_rms(run_closed_loop(
            law, Sine(amplitude=0.01, frequency=2.0), RIG, duration=0.75, control_rate=1000.0,
            options=options, sensor_options=sensors), 0.25), q[Q_LONG_STEP] * q[Q_N_SUB])
    assert out["rk4"][1] == pytest.approx(1e-3)  # its step: the RK4 step
    assert out["regime"][1] > 1.5e-3  # longer steps than RK4's
    assert out["regime"][0] == pytest.approx(out["rk4"][0], rel=0.02), out
    assert out["regime"][0] != out["rk4"][0]  # the regime's own steps: not RK4's numbers


def test_the_gain_check_sees_the_valve():
    """The check linearises through the nominal valve: the one-step loop through it
    fails, the horizon passes; the same laws with an ideal valve both pass."""
    base = ControllerSettings(structure="cascade", gains=cascade_gains(250.0, RIG.m_p),
                              delay_samples=1, sampled_force_loop=True,
                              friction_slope_max=2e3)
    assert gain_check(RIG, base) == ""
    one_step = gain_check(RIG, replace(base, valve_bandwidth_hz=VALVE))
    assert one_step.startswith("unstable"), one_step
    assert gain_check(RIG, replace(base, valve_bandwidth_hz=VALVE, horizon=4,
                                   rate_penalty=0.1)) == ""


@pytest.mark.parametrize(("name", "value", "says"), [
    ("horizon", -1, "horizon = -1"),
    ("horizon", 51, "0..50"),
    ("horizon_moves", 0, "horizon_moves = 0"),
    ("rate_penalty", -0.5, "rate_penalty = -0.5"),
    ("rate_penalty", math.nan, "rate_penalty = nan"),
    ("valve_bandwidth_hz", 600.0, "Nyquist 500"),
    ("valve_bandwidth_hz", -1.0, "valve_bandwidth_hz = -1.0"),
    ("valve_damping", 0.0, "valve_damping = 0.0"),
    ("horizon_integrator", "euler", "horizon_integrator = 'euler' must be one of rk4, regime"),
])
def test_bad_valve_and_horizon_parameters_are_refused_with_the_reason(name, value, says):
    s = ControllerSettings(structure="cascade")
    values = {"horizon": 8, "valve_bandwidth_hz": VALVE} | {name: value}
    with pytest.raises(SettingsError, match=says.replace(".", r"\.")):
        replace(s, **values)
    # the parameter layer (ros2 param set) refuses the same, through the same check
    defaults = {"structure": "cascade", "control_rate_hz": 1000.0} | values
    specs = {p.name: p.default for p in
             __import__("ehydraulic_control.controller.parameters",
                        fromlist=["parameter_specs"]).parameter_specs(RIG)}
    with pytest.raises(SettingsError, match=says.replace(".", r"\.")):
        settings_from_parameters(lambda n: defaults.get(n, specs[n]), RIG.m_p)


def test_the_pid_takes_no_horizon_and_its_gain_check_sees_the_valve():
    """The PID has no force loop to run over a horizon; its gain check linearises
    through the nominal valve like the others' (the PID law itself ignores it)."""
    with pytest.raises(SettingsError, match="the pid has no force loop"):
        ControllerSettings(structure="pid", horizon=4)
    pid = ControllerSettings(structure="pid", valve_bandwidth_hz=VALVE)
    assert type(make_law(RIG, pid)) is type(make_law(RIG, replace(pid, valve_bandwidth_hz=0.0)))
    ideal = settings_poles(RIG, replace(pid, valve_bandwidth_hz=0.0))
    through = settings_poles(RIG, pid)
    assert through.z.size == ideal.z.size + 2  # the spool's two states
    assert through.radius != pytest.approx(ideal.radius, abs=1e-4)


def test_live_horizon_settings_keep_the_spool_estimate_and_the_commands_in_flight():
    s = ControllerSettings(structure="cascade", delay_samples=1, valve_bandwidth_hz=VALVE,
                           horizon=4, rate_penalty=0.1, friction_slope_max=2e3)
    core = ControllerCore(RIG, s)
    law = core.law
    law.state[-2:] = (1e-3, 0.5)  # a spool in motion
    before = law.law_state().copy()
    core.apply(replace(s, rate_penalty=0.3, horizon=6, horizon_moves=3))
    assert core.law is law
    assert (law.rate_penalty, law.horizon, law.horizon_moves) == (0.3, 6, 3)
    assert np.array_equal(law.law_state(), before)
    # a new nominal valve is a new law (its estimate starts again)
    core.apply(replace(s, valve_bandwidth_hz=120.0))
    assert core.law is not law and core.law.valve_bandwidth_hz == 120.0
    # the horizon alone turns the sample-rate law on, and off again
    plain = ControllerSettings(structure="cascade")
    core = ControllerCore(RIG, plain)
    assert not isinstance(core.law, SampledController)
    core.apply(replace(plain, horizon=4))
    assert isinstance(core.law, SampledController) and core.law.horizon == 4
    core.apply(plain)
    assert not isinstance(core.law, SampledController)
    # the PID keeps its state (its integral) when only the valve its check sees changes
    pid = ControllerSettings(structure="".join(["p", "id"]))  # as a parameter's string
    core = ControllerCore(RIG, pid)
    law = core.law
    core.apply(replace(pid, valve_bandwidth_hz=VALVE))
    assert core.law is law


def test_the_terminal_weights_count_the_horizons_end():
    from ehydraulic_control.core.force_horizon import horizon_weights

    assert horizon_weights(8, 0.25).tolist() == [0, 0, 0, 0, 0, 0, 1, 1]
    assert horizon_weights(4).tolist() == [1, 1, 1, 1]
    assert horizon_weights(3, 0.01).tolist() == [0, 0, 1]  # at least the last sample
    with pytest.raises(SettingsError, match=r"terminal_share = 0\.0"):
        SampledController(RIG, cascade_gains(250.0, RIG.m_p), 1e-3, horizon=8,
                          terminal_share=0.0)
