"""Velocity estimates for rigs that measure position and pressures only."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.controller.supervisor import ControllerCore
from ehydraulic_control.core.estimation import VelocityEstimator
from ehydraulic_control.core.laws import SettingsError
from ehydraulic_sim.simulator import PlantSimulator


def _open_loop(rig, n: int = 400, dt: float = 1e-3):
    """The plant under a current that swings the piston: true states at each sample."""
    sim = PlantSimulator(rig, dt)
    rows = []
    for k in range(n):
        rows.append((sim.time, *sim.state[:4]))
        sim.step(2e-3 * math.sin(2 * math.pi * 5 * k * dt))
    return np.array(rows)


def test_observer_tracks_the_velocity_without_the_filter_lag(rig):
    rows = _open_loop(rig)
    v_true = rows[:, 2]
    errors = {}
    for mode in ("difference", "observer"):
        est = VelocityEstimator(rig, mode, cutoff_hz=200.0, observer_hz=200.0)
        v = np.array([est.update(t, x, p_b, p_t) for t, x, _, p_b, p_t in rows])
        errors[mode] = np.sqrt(np.mean((v - v_true)[50:] ** 2))
    scale = np.max(np.abs(v_true))
    assert scale > 0.02  # the piston moved
    # measured: observer 0.8 % of the peak velocity RMS (its error sits at the reversals,
    # where the friction is steep), the filtered difference 2.9 %
    assert errors["observer"] < 0.01 * scale, errors
    assert errors["observer"] < 0.5 * errors["difference"], errors


def test_observer_coasts_over_a_bad_pressure_and_refuses_bad_settings(rig):
    est = VelocityEstimator(rig, "observer")
    for k in range(5):
        assert math.isfinite(est.update(k * 1e-3, 0.0, math.nan, 1e6))
    assert est.update(0.004, 0.0, 1e6, 1e6) == est.v  # an old stamp: no change
    with pytest.raises(ValueError, match="must be one of"):
        VelocityEstimator(rig, "kalman")
    with pytest.raises(ValueError, match="observer_hz"):
        VelocityEstimator(rig, "observer", observer_hz=0.0)
    with pytest.raises(SettingsError, match="velocity_estimator = 'kalman'"):
        ControllerSettings(velocity_estimator="kalman")


def test_live_change_of_estimator_keeps_the_estimate(rig):
    """A switch to the observer mid-run starts from the current estimate, not from 0."""
    rows = _open_loop(rig, n=200)
    core = ControllerCore(rig, ControllerSettings(structure="pid"))
    for t, x, _, p_b, p_t in rows[:150]:
        v_before = core.step(t, x, None, p_b, p_t).values["v_p"]
    core.apply(ControllerSettings(structure="pid", velocity_estimator="observer"))
    assert core.velocity.mode == "observer"
    t, x, _, p_b, p_t = rows[150]
    v_after = core.step(t, x, None, p_b, p_t).values["v_p"]
    assert abs(v_before) > 0.01  # moving: a restart from 0 would show
    assert abs(v_after - v_before) < 0.2 * abs(v_before)
