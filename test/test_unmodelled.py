"""The realism the law's model lacks (PlantOptions, SensorOptions): each item does to
the simulated rig what its physics says, and a value outside its range is refused
with the key and the range (docs/plant.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehydraulic_control.core.integrator import (
    ACCUMULATOR,
    LOAD_X,
    OFF_AT_ZERO,
    PLAY,
    RANGES,
    PlantOptionError,
    PlantOptions,
    oil_rig,
    true_rig,
)
from ehydraulic_control.core.model import BETA_E, C_LEAK, SIGMA, static_equilibrium
from ehydraulic_sim.batch import run_batch
from ehydraulic_sim.sensors import SENSOR_RANGES, SensorOptions
from ehydraulic_sim.simulator import PlantSimulator

DT = 1e-3


def _run(rig, commands, **options):
    sim = PlantSimulator(rig, DT, options=PlantOptions(**options))
    states = [sim.state.copy()]
    for i_v in commands:
        sim.step(float(i_v))
        states.append(sim.state.copy())
    return sim, np.array(states)


def _hold(rig, **options):
    """The current that holds the piston (and the load) at rest."""
    weight = options.get("load_mass", 0.0) * rig.g
    return static_equilibrium(true_rig(rig, PlantOptions(**options)), F_L=rig.F_L + weight)[2]


def test_a_compliant_load_rests_on_its_spring_and_rings_at_the_coupled_mode(rig):
    load = {"load_mass": 30.0, "load_frequency_hz": 40.0, "load_damping_ratio": 0.02}
    i_eq = _hold(rig, **load)
    _, rest = _run(rig, [i_eq] * 200, **load)
    assert np.abs(rest[:, 0]).max() < 1e-6  # the start is at rest
    sag = rig.g / (2 * math.pi * 40.0) ** 2
    assert rest[0, LOAD_X] == pytest.approx(-sag)
    # a short push: the load swings against the piston at the lower mode of the two
    # masses on the oil column's spring k_h and the load's k_L
    sim = PlantSimulator(rig, 1e-4, options=PlantOptions(**load))
    swing = []
    for k in range(10000):
        sim.step(i_eq + (0.3 * rig.i_rated if k < 20 else 0.0))
        swing.append(sim.state[0] - sim.state[LOAD_X])
    spectrum = np.abs(np.fft.rfft(np.array(swing) - np.mean(swing)))
    peak = np.fft.rfftfreq(len(swing), 1e-4)[np.argmax(spectrum)]
    k_h = rig.beta_e * (rig.A_b ** 2 / rig.V_b0 + rig.A_t ** 2 / rig.V_t0)
    k_L = 30.0 * (2 * math.pi * 40.0) ** 2
    stiffness = np.array([[k_h + k_L, -k_L], [-k_L, k_L]])
    modes = np.sqrt(np.linalg.eigvals(np.diag([1 / rig.m_p, 1 / 30.0]) @ stiffness).real)
    assert peak == pytest.approx(modes.min() / (2 * math.pi), rel=0.05)
    rigid = PlantSimulator(rig, 1e-4)
    assert rigid.state[LOAD_X] == rigid.state[0]  # off: the load is the piston


def test_overlap_is_a_dead_band_and_underlap_doubles_the_gain_near_null(rig):
    i_eq = _hold(rig)
    small = [i_eq + 0.05 * rig.i_rated] * 50
    _, zero_lap = _run(rig, small)
    _, over = _run(rig, small, valve_lap_ratio=0.1)
    _, over_eq = _run(rig, [i_eq] * 50, valve_lap_ratio=0.1)
    _, under = _run(rig, small, valve_lap_ratio=-0.1)
    _, under_eq = _run(rig, [i_eq] * 50, valve_lap_ratio=-0.1)
    assert zero_lap[-1, 0] > 1e-4
    # within the dead band the valve passes nothing: the command makes no difference
    # (the piston drifts alike on its leakage, which no opening now balances)
    np.testing.assert_allclose(over[:, 0], over_eq[:, 0], rtol=0, atol=1e-12)
    assert under[-1, 0] - under_eq[-1, 0] == pytest.approx(2.0 * zero_lap[-1, 0], rel=0.05)
    large = [i_eq + 0.5 * rig.i_rated] * 20
    _, zero_lap = _run(rig, large)
    _, over = _run(rig, large, valve_lap_ratio=0.1)
    assert 0.5 * zero_lap[-1, 0] < over[-1, 0] < 0.95 * zero_lap[-1, 0]


def test_hysteresis_is_a_play_and_threshold_a_least_change(rig):
    half = 0.5 * 0.04 * rig.i_rated
    up, down = 0.3 * rig.i_rated, 0.1 * rig.i_rated
    _, s = _run(rig, [up] * 5 + [down] * 5, valve_hysteresis_ratio=0.04)
    assert s[5, PLAY] == pytest.approx(up - half)
    assert s[10, PLAY] == pytest.approx(down + half)
    assert s[10, 4] == pytest.approx(down + half)  # the ideal spool follows the play
    steps = [0.1, 0.105, 0.109, 0.2]
    _, s = _run(rig, [c * rig.i_rated for c in steps], valve_threshold_ratio=0.02)
    assert list(s[1:, PLAY] / rig.i_rated) == pytest.approx([0.1, 0.1, 0.1, 0.2])
    _, s = _run(rig, [c * rig.i_rated for c in steps])
    assert s[-1, PLAY] == s[0, PLAY]  # off: the play state is not used


def test_saturation_holds_the_flow_at_the_spool_stop(rig):
    i_eq = _hold(rig)
    _, rated = _run(rig, [i_eq + rig.i_rated] * 10)
    _, twice = _run(rig, [i_eq + 2 * rig.i_rated] * 10)
    _, stopped = _run(rig, [i_eq + 2 * rig.i_rated] * 10, valve_saturation_ratio=1.0)
    assert twice[-1, 0] > 1.5 * rated[-1, 0]
    assert stopped[-1, 0] == pytest.approx(rated[-1, 0], rel=0.02)


def test_line_volumes_soften_the_oil_column(rig):
    from ehydraulic_control.core.integrator import plant_rhs

    i_v = _hold(rig) + 0.2 * rig.i_rated
    rates = []
    for options in (PlantOptions(), PlantOptions(line_volume_b=2e-4, line_volume_t=1.5e-4)):
        sim = PlantSimulator(rig, DT, options=options)
        out = np.empty_like(sim.state)
        plant_rhs(0.0, sim.state, i_v, rig.F_L, sim.rig.vector(), options.vector(), out)
        rates.append(out)
    # at mid stroke the same flow into twice each chamber's volume: half the rate
    assert rates[1][2] == pytest.approx(0.5 * rates[0][2], rel=1e-9)
    assert rates[1][3] == pytest.approx(0.5 * rates[0][3], rel=1e-9)


def test_the_accumulator_sags_with_flow_and_the_pump_refills_it(rig):
    acc = {"accumulator_gas_volume": 5e-4, "pump_flow": 2e-4}
    i_eq = _hold(rig)
    sim, s = _run(rig, [i_eq + rig.i_rated] * 60 + [-rig.i_rated] * 60 + [i_eq] * 1500,
                  **acc)
    sag = rig.p_S - s[:, ACCUMULATOR].min()
    assert sag > 0.5e6
    assert rig.p_S - s[-1, ACCUMULATOR] < 0.2 * sag  # refilled
    assert sim.supply_pressure() == pytest.approx(s[-1, ACCUMULATOR])
    stiff, _ = _run(rig, [i_eq + rig.i_rated] * 60)
    assert stiff.supply_pressure() == rig.p_S


def test_the_oil_warms_over_the_run(rig):
    o = PlantOptions(oil_temperature_rise=20.0, oil_warm_up_time=100.0)
    rv, pv = rig.vector(), o.vector()
    assert oil_rig(rv, pv, 0.0)[BETA_E] == pytest.approx(rig.beta_e)
    warm = oil_rig(rv, pv, 100.0)
    dT = 20.0 * (1.0 - math.exp(-1.0))
    assert warm[BETA_E] == pytest.approx(rig.beta_e * (1.0 - 0.005 * dT))
    assert warm[C_LEAK] == pytest.approx(rig.C_L * math.exp(0.03 * dT))
    assert warm[SIGMA] == pytest.approx(rig.sigma * math.exp(-0.03 * dT))
    assert oil_rig(rv, PlantOptions().vector(), 100.0) is rv
    # the simulator steps the warm oil: a late push builds pressure more slowly
    push = _hold(rig) + 0.2 * rig.i_rated
    rises = []
    for options in (PlantOptions(), o):
        sim = PlantSimulator(rig, DT, options=options)
        sim.step_index = 200_000  # 200 s into the run
        p0 = sim.state[2]
        sim.step(push)
        rises.append(sim.state[2] - p0)
    assert rises[1] < 0.99 * rises[0]


UNMODELLED = PlantOptions(load_mass=40.0, load_frequency_hz=60.0, valve_lap_ratio=0.02,
                          valve_hysteresis_ratio=0.01, valve_saturation_ratio=1.2,
                          line_volume_b=5e-5, accumulator_gas_volume=3e-4, pump_flow=2e-4,
                          oil_temperature_rise=40.0, oil_warm_up_time=1.0)


@pytest.mark.parametrize("structure", ["pid", "io_linearizing"])
def test_the_batch_steps_the_same_plant_as_the_runner(rig, structure):
    """run_batch (the tuning's and the comparison's engine) and the offline runner step
    the plant with every item on alike, and differently from the clean plant."""
    from ehydraulic_control.core.law_registry import default_pid_gains, make_position_law
    from ehydraulic_control.core.reference import Sine
    from ehydraulic_control.core.tuning import cascade_gains
    from ehydraulic_sim.runner import run_closed_loop

    sine = Sine(amplitude=0.005, frequency=4.0)
    cascade, pid = cascade_gains(150.0, rig.m_p), default_pid_gains(rig)
    batch = run_batch(structure, rig, sine, duration=0.3, control_rate=1000.0,
                      cascade=[cascade] * 2, pid=[pid] * 2,
                      options=[PlantOptions(), UNMODELLED], keep_traces=True)
    law = make_position_law(structure, rig, 1e-3, cascade=cascade, pid=pid)
    offline = run_closed_loop(law, sine, rig, duration=0.3, control_rate=1000.0,
                              options=UNMODELLED)
    np.testing.assert_allclose(batch.x_p[1], offline.x_p, rtol=0, atol=1e-12)
    assert np.abs(batch.x_p[1] - batch.x_p[0]).max() > 1e-5


@pytest.mark.parametrize("name", sorted(RANGES))
def test_an_option_outside_its_range_is_refused_with_its_range(name):
    low, high, _ = RANGES[name]
    for value in (high * 1.5 + 1.0, low - 1.0):
        if name in OFF_AT_ZERO and value <= 0.0:
            value = 0.5 * low  # below the range but not off
        with pytest.raises(PlantOptionError) as err:
            PlantOptions(**{name: value})
        assert name in str(err.value) and f"[{low:g}, {high:g}]" in str(err.value)
    PlantOptions(**{name: high})  # the ends are in
    if name in OFF_AT_ZERO:
        PlantOptions(**{name: 0.0})


def test_sensor_errors(rig):
    R = 0.1
    s = SensorOptions(position_range=R, position_nonlinearity=0.001)
    from ehydraulic_sim.sensors import Sensors

    sensors = Sensors(s)
    p_b, p_t, _ = static_equilibrium(rig)
    def read(x, sensors=sensors):
        return sensors.read(np.array([x, 0.0, p_b, p_t]), rig.p_S, rig.p_R)
    assert read(0.0).x_p == 0.0 and read(R).x_p == pytest.approx(R)
    assert read(R / 2).x_p == pytest.approx(R / 2 + 1e-4)
    sensors = Sensors(SensorOptions(position_resolution=1e-5))
    assert read(1.234e-4, sensors).x_p == pytest.approx(1.2e-4)
    sensors = Sensors(SensorOptions(pressure_offset_b=5e4, pressure_gain_error_t=-0.01))
    r = read(0.0, sensors)
    assert r.p_b == pytest.approx(p_b + 5e4) and r.p_t == pytest.approx(0.99 * p_t)


@pytest.mark.parametrize("name", sorted(SENSOR_RANGES))
def test_a_sensor_error_outside_its_range_is_refused_with_its_range(name):
    low, high, _ = SENSOR_RANGES[name]
    with pytest.raises(ValueError) as err:
        SensorOptions(**{name: high * 2 + 1.0})
    assert name in str(err.value) and f"[{low:g}, {high:g}]" in str(err.value)
