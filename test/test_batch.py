"""Batch simulator: the offline runner's numbers, run by run, and unstable runs flagged."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ehydraulic_control.core.integrator import PlantOptions
from ehydraulic_control.core.law_registry import default_pid_gains, make_position_law
from ehydraulic_control.core.laws import SettingsError
from ehydraulic_control.core.reference import Sine, TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_sim.batch import run_batch
from ehydraulic_sim.runner import run_closed_loop

RIG = default_rig()
REALISTIC = PlantOptions(valve_bandwidth_hz=150.0, beta_e_scale=0.8, friction_scale=1.3)


@pytest.mark.parametrize("structure", ["io_linearizing", "cascade", "pid"])
def test_batch_equals_the_offline_runner(structure):
    gains = [cascade_gains(a, RIG.m_p) for a in (150.0, 250.0)]
    pid = [default_pid_gains(RIG),  # and the ΔP and acceleration terms on
           replace(default_pid_gains(RIG), dp=3e-7, aff=3e-5, dp_highpass_hz=5.0)]
    options = [PlantOptions(), REALISTIC]
    batch = run_batch(structure, RIG, Sine(amplitude=0.005, frequency=4.0), duration=0.3,
                      control_rate=2000.0, cascade=gains, pid=pid, options=options,
                      keep_traces=True)
    for j in range(2):
        law = make_position_law(structure, RIG, 5e-4, cascade=gains[j], pid=pid[j])
        offline = run_closed_loop(law, Sine(amplitude=0.005, frequency=4.0), RIG,
                                  duration=0.3, control_rate=2000.0, options=options[j])
        np.testing.assert_allclose(batch.x_p[j], offline.x_p, rtol=0, atol=1e-15)
        m = offline.metrics()
        assert batch.max_abs_error[j] == pytest.approx(m.max_abs_error, rel=1e-12)
        assert batch.rms_error[j] == pytest.approx(m.rms_error, rel=1e-9)
        assert batch.saturated_share[j] == pytest.approx(m.saturated_share, abs=1e-12)
    assert batch.stable.all()


def test_numerical_derivative_and_overshoot():
    gains = [cascade_gains(250.0, RIG.m_p)]
    batch = run_batch("cascade", RIG, TanhStep(), duration=0.4, control_rate=1000.0,
                      cascade=gains, derivative="numerical", cutoff_hz=200.0,
                      keep_traces=True)
    law = make_position_law("cascade", RIG, 1e-3, cascade=gains[0], derivative="numerical",
                            cutoff_hz=200.0)
    offline = run_closed_loop(law, TanhStep(), RIG, duration=0.4, control_rate=1000.0)
    np.testing.assert_allclose(batch.x_p[0], offline.x_p, rtol=0, atol=1e-15)
    step = offline.x_d[-1] - offline.x_d[0]
    expected = max(0.0, float(np.max(offline.x_p - offline.x_d[-1])) / step)
    assert batch.overshoot[0] == pytest.approx(expected, abs=1e-12)


def test_unstable_runs_are_flagged_not_raised():
    gains = [cascade_gains(250.0, RIG.m_p), cascade_gains(3000.0, RIG.m_p)]
    batch = run_batch("io_linearizing", RIG, TanhStep(), duration=0.3, control_rate=1000.0,
                      cascade=gains)
    assert batch.stable[0] and batch.max_abs_error[0] < 1e-3
    assert batch.saturated_share[0] == 0.0
    # poles at -3000 at 1 kHz: the sampled loop oscillates with the valve railed, which
    # keeps the state finite ("stable" means finite); the saturation share flags it
    assert batch.stable[1] and batch.saturated_share[1] > 0.9
    assert batch.max_abs_error[1] > 1e-3


def test_bad_batch_input():
    with pytest.raises(SettingsError, match="structure"):
        run_batch("fuzzy", RIG, TanhStep(), duration=0.1, control_rate=1000.0)
    with pytest.raises(SettingsError, match="cascade gains"):
        run_batch("cascade", RIG, TanhStep(), duration=0.1, control_rate=1000.0)
    with pytest.raises(ValueError, match="plant options for 1 runs"):
        run_batch("cascade", RIG, TanhStep(), duration=0.1, control_rate=1000.0,
                  cascade=[cascade_gains(250.0, RIG.m_p)], options=[REALISTIC] * 2)
