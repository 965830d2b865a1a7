"""Each realism option and fault changes the simulated rig the way it should."""

import math

import numpy as np
import pytest

from ehydraulic_control.core.integrator import PlantOptionError, PlantOptions
from ehydraulic_control.core.model import static_equilibrium
from ehydraulic_sim.sensors import SensorOptions
from ehydraulic_sim.simulator import PlantSimulator

DT = 1e-3


def _open_loop(rig, current, steps, **kw):
    sim = PlantSimulator(rig, DT, **kw)
    states = [sim.state.copy()]
    for _ in range(steps):
        sim.step(current)
        states.append(sim.state.copy())
    return sim, np.array(states)


def test_valve_dynamics_delay_the_pressure_response(rig):
    _, ideal = _open_loop(rig, 0.002, 10)
    _, lagged = _open_loop(rig, 0.002, 10, options=PlantOptions(valve_bandwidth_hz=150.0))
    F = lambda s: rig.A_b * s[:, 2] - rig.A_t * s[:, 3]  # noqa: E731
    # after 1 ms the ideal valve has built far more force than the 150 Hz valve
    assert abs(F(ideal)[1] - F(ideal)[0]) > 3 * abs(F(lagged)[1] - F(lagged)[0])
    assert lagged[-1, 4] == pytest.approx(0.002, rel=0.05)  # the spool has caught up


def test_spool_null_offset_moves_the_piston(rig):
    _, _, i_eq = static_equilibrium(rig)  # the current that balances the leakage
    _, still = _open_loop(rig, i_eq, 100)
    _, drift = _open_loop(rig, i_eq, 100, options=PlantOptions(spool_null_offset=2e-4))
    assert abs(still[-1, 0]) < 1e-6
    assert drift[-1, 0] > 1e-4


def test_supply_loss_slows_the_piston(rig):
    _, healthy = _open_loop(rig, 0.004, 50)
    _, lost = _open_loop(rig, 0.004, 50, options=PlantOptions(supply_scale=0.2))
    assert healthy[-1, 0] > 2 * lost[-1, 0] > 0


def test_supply_dip_is_a_raised_cosine(rig):
    sim = PlantSimulator(rig, DT, options=PlantOptions(
        supply_dip_depth=5e6, supply_dip_start=0.01, supply_dip_duration=0.02))
    p = []
    for _ in range(40):
        p.append(sim.supply_pressure())
        sim.step(0.0)
    assert p[0] == rig.p_S and min(p) == pytest.approx(rig.p_S - 5e6, rel=1e-3)
    assert p[-1] == rig.p_S


def test_stuck_valve_keeps_its_spool(rig):
    sim = PlantSimulator(rig, DT)
    sim.step(0.003)
    sim.set_options(PlantOptions(valve_stuck=True))
    v_before = sim.state[1]
    for _ in range(20):
        sim.step(-0.01)  # the command reverses, the spool does not
    assert sim.state[4] == pytest.approx(0.003)
    assert sim.state[1] > 0 and sim.state[0] > 0 and v_before > 0


def test_end_stop_stops_the_piston(rig):
    _, s = _open_loop(rig, rig.i_rated, 800)
    assert np.all(np.isfinite(s))
    assert s[:, 0].max() < rig.stroke + 0.002  # stiff contact: a little penetration
    assert abs(s[-1, 1]) < 1e-3  # at rest on the stop
    V_t = rig.V_t0 - rig.A_t * s[:, 0]
    assert V_t.min() > 0


def test_pressure_floor_prevents_cavitation(rig):
    _, s = _open_loop(rig, -rig.i_rated, 800, options=PlantOptions(pressure_floor=5e4))
    assert np.all(np.isfinite(s))
    assert s[:, 2:4].min() >= 5e4


def test_mismatch_factors_change_the_true_rig(rig):
    sim = PlantSimulator(rig, DT, options=PlantOptions(beta_e_scale=0.8, friction_scale=1.3,
                                                       mass_scale=1.1))
    assert sim.rig.beta_e == pytest.approx(0.8e9)
    assert sim.rig.F_c == pytest.approx(130.0)
    assert sim.rig.m_p == pytest.approx(12.232)
    assert sim.nominal.beta_e == 1e9


def test_sensor_noise_quantisation_and_delay(rig):
    sim = PlantSimulator(rig, DT, sensor_options=SensorOptions(
        position_noise_std=1e-5, adc_bits=12, delay_samples=3, seed=7))
    readings = []
    for _ in range(20):
        readings.append(sim.read())
        sim.step(0.002)
    x = np.array([r.x_p for r in readings])
    step = 0.2 / (2**12 - 1)
    np.testing.assert_allclose(np.round((x + 0.1) / step) * step - 0.1, x, atol=1e-12)
    # three samples of delay: the first readings all show the start
    sim2 = PlantSimulator(rig, DT, sensor_options=SensorOptions(delay_samples=3))
    seen = []
    for _ in range(6):
        seen.append(sim2.read().x_p)
        sim2.step(0.004)
    assert seen[0] == seen[1] == seen[2] == seen[3] == 0.0 and seen[4] > 0.0


def test_sensor_faults(rig):
    sim = PlantSimulator(rig, DT)
    sim.step(0.004)
    sim.sensors.position_fault = "stuck"
    stuck = sim.read().x_p
    for _ in range(5):
        sim.step(0.004)
        assert sim.read().x_p == stuck
    sim.sensors.position_fault = "dropout"
    assert sim.read().position_valid is False
    sim.sensors.position_fault = "none"
    sim.sensors.pressure_fault = "fail"
    r = sim.read()
    assert r.position_valid and math.isnan(r.p_b) and math.isnan(r.p_t)


@pytest.mark.parametrize(("command", "policy", "applied"), [
    (math.nan, "hold_last", 0.001), (math.inf, "zero", 0.0), (1.0, "hold_last", 0.001),
    (-1.0, "zero", 0.0), (0.005, "zero", 0.005)])
def test_bad_commands_are_refused(rig, command, policy, applied):
    sim = PlantSimulator(rig, DT, command_policy=policy)
    sim.step(0.001)
    check = sim.screen(command)
    assert check.applied == applied
    assert bool(check.problem) == (command != 0.005)


def test_bad_options_are_refused():
    with pytest.raises(PlantOptionError, match=r"supply_scale = 2\.0 must lie in"):
        PlantOptions(supply_scale=2.0)
    with pytest.raises(PlantOptionError, match=r"valve_bandwidth_hz = -1\.0 must not be negative"):
        PlantOptions(valve_bandwidth_hz=-1.0)
    with pytest.raises(ValueError, match="delay_samples"):
        SensorOptions(delay_samples=-1)
