"""The hydraulic model: f_F, g_F, friction and equilibrium against the model itself."""

import numpy as np
import pytest

from ehydraulic_control.core.integrator import PlantOptions, integrate_hold, plant_rhs
from ehydraulic_control.core.model import (
    chamber_volumes,
    f_F,
    friction,
    friction_slope,
    g_F,
    g_F_branches,
    orifice_flows,
    pressure_force,
    pressure_force_rate,
    static_equilibrium,
)


def _random_states(rig, n, seed=1):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = rng.uniform(-0.9, 0.9) * rig.stroke
        v = rng.uniform(-0.3, 0.3)
        p_b = rng.uniform(rig.p_R + 1e6, rig.p_S - 1e6)
        p_t = rng.uniform(rig.p_R + 1e6, rig.p_S - 1e6)
        i_v = rng.uniform(-1.0, 1.0) * rig.i_rated
        yield x, v, p_b, p_t, i_v


def test_volumes_follow_corrected_signs(rig):
    V_b, V_t = chamber_volumes(0.01, rig.vector())
    assert V_b == pytest.approx(rig.V_b0 + rig.A_b * 0.01)
    assert V_t == pytest.approx(rig.V_t0 - rig.A_t * 0.01)


def test_flow_directions(rig):
    rv = rig.vector()
    q_b, q_t = orifice_flows(0.005, 10e6, 10e6, rig.p_S, rig.p_R, rv)
    assert q_b > 0 and q_t > 0  # P -> bottom, top -> tank: piston goes up
    q_b, q_t = orifice_flows(-0.005, 10e6, 10e6, rig.p_S, rig.p_R, rv)
    assert q_b < 0 and q_t < 0


def test_force_rate_is_f_plus_g_times_current(rig):
    rv = rig.vector()
    for x, v, p_b, p_t, i_v in _random_states(rig, 200):
        sign = 1.0 if i_v >= rig.i_v_off else -1.0
        lhs = pressure_force_rate(x, v, p_b, p_t, i_v, rig.p_S, rig.p_R, rv)
        rhs = f_F(x, v, p_b, p_t, rv) + g_F(x, p_b, p_t, rig.p_S, rig.p_R, sign, rv) * (
            i_v - rig.i_v_off)
        assert lhs == pytest.approx(rhs, rel=1e-12, abs=1e-6)


def test_f_and_g_match_finite_difference_of_F_p(rig):
    """Ḟ_p = f_F + g_F ī_v against a central difference of F_p along the model's flow."""
    rv = rig.vector()
    ideal = PlantOptions(pressure_floor=0.0).vector()
    h = 2e-7
    for x, v, p_b, p_t, i_v in _random_states(rig, 50, seed=2):
        state = np.array([x, v, p_b, p_t, i_v, 0.0])
        ahead = integrate_hold(state, 0.0, i_v, 0.0, h, 1, rv, ideal)
        behind = integrate_hold(state, 0.0, i_v, 0.0, -h, 1, rv, ideal)
        fd = (pressure_force(ahead[2], ahead[3], rv)
              - pressure_force(behind[2], behind[3], rv)) / (2 * h)
        sign = 1.0 if i_v >= rig.i_v_off else -1.0
        model = f_F(x, v, p_b, p_t, rv) + g_F(x, p_b, p_t, rig.p_S, rig.p_R, sign, rv) * (
            i_v - rig.i_v_off)
        assert fd == pytest.approx(model, rel=1e-6)


def test_g_F_positive_inside_pressure_range(rig):
    rv = rig.vector()
    for x, _, p_b, p_t, _ in _random_states(rig, 100, seed=3):
        g_pos, g_neg = g_F_branches(x, p_b, p_t, rig.p_S, rig.p_R, rv)
        assert g_pos > 0 and g_neg > 0


def test_friction_slope_matches_finite_difference(rig):
    rv = rig.vector()
    for v in np.linspace(-0.05, 0.05, 41):
        h = 1e-8
        fd = (friction(v + h, rv) - friction(v - h, rv)) / (2 * h)
        assert friction_slope(v, rv) == pytest.approx(fd, rel=1e-5, abs=1e-3)
    assert friction(0.0, rv) == 0.0
    assert friction(1.0, rv) == pytest.approx(rig.F_c + rig.sigma, rel=1e-6)
    assert friction_slope(0.0, rv) == pytest.approx(rig.F_s / rig.v_eps + rig.sigma)


def test_static_equilibrium_is_at_rest(rig):
    p_b, p_t, i_v = static_equilibrium(rig)
    out = np.empty(6)
    for x in (-0.05, 0.0, 0.05):
        plant_rhs(0.0, np.array([x, 0.0, p_b, p_t, i_v, 0.0]), i_v, rig.F_L, rig.vector(),
                  PlantOptions().vector(), out)
        np.testing.assert_allclose(out[1], 0.0, atol=1e-9)
        np.testing.assert_allclose(out[2:], 0.0, atol=1e-3)  # Pa/s
    assert rig.p_R < p_b < rig.p_S and rig.p_R < p_t < rig.p_S
    with pytest.raises(ValueError, match="cannot be held"):
        static_equilibrium(rig, F_L=1e6)
