"""The PID baseline's ΔP stabilisation and acceleration feed-forward (off by default)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from ehydraulic_control.controller.checks import gain_check
from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.core.law_registry import default_pid_gains, make_position_law
from ehydraulic_control.core.laws import PIDGains, SettingsError, highpass_alpha, pid_current
from ehydraulic_control.core.reference import TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_sim.runner import run_closed_loop

RIG = default_rig()
BASE = default_pid_gains(RIG)


def _step(**kw):
    args = dict(e=0.0, e_prev=0.0, dx_d=0.0, integral=0.0, d_term=0.0, p=0.0, i=0.0, d=0.0,
                ff=0.0, tau=1e-3, dt=1e-3, i_off=0.0, i_rated=0.01, anti_windup=2,
                tracking_time=0.01)
    args.update(kw)
    return pid_current(**args)


def test_the_terms_are_off_by_default_and_add_what_they_say():
    assert (BASE.aff, BASE.dp) == (0.0, 0.0)
    _, u, *_ = _step(ddx_d=2.0, aff=1e-3)
    assert u == pytest.approx(2e-3)  # aff ẍ_d
    alpha = highpass_alpha(2.0, 1e-3)
    _, u, _, _, hp = _step(F_p=1500.0, F_prev=1000.0, dp=1e-6, dp_alpha=alpha)
    assert hp == pytest.approx(alpha * 500.0) and u == pytest.approx(-1e-6 * alpha * 500.0)
    # a static load is no input: the first sample takes itself as the previous, and a
    # held force decays out of the term at the high-pass's rate
    _, u, _, _, hp = _step(F_p=5000.0, F_prev=math.nan, dp=1e-6, dp_alpha=alpha)
    assert hp == 0.0 and u == 0.0
    held = alpha * 500.0
    for _ in range(2000):
        _, _, _, _, held = _step(F_p=1500.0, F_prev=1500.0, dp_term=held, dp=1e-6,
                                 dp_alpha=alpha)
    assert abs(held) < 1e-8 * 500.0
    assert alpha == pytest.approx(1.0 / (1.0 + 2.0 * math.pi * 2.0 * 1e-3))


def test_delta_p_feedback_damps_the_oil_column_and_the_gain_check_judges_it():
    """At 1 kHz a PID of p = 8 A/m rings on the 269 Hz hydraulic mode and the gain check
    refuses it; a little ΔP feedback damps that mode (the step tracks), and too much
    is refused again."""
    def run(dp: float) -> float:
        law = make_position_law("pid", RIG, 1e-3, pid=replace(BASE, p=8.0, dp=dp))
        r = run_closed_loop(law, TanhStep(), RIG, duration=0.6, control_rate=1000.0)
        return float(np.max(np.abs(r.x_p - r.x_d)))

    def check(dp: float) -> str:
        return gain_check(RIG, ControllerSettings(structure="pid",
                                                  pid=replace(BASE, p=8.0, dp=dp)))

    assert run(0.0) > 1e-3 and check(0.0).startswith("unstable")  # measured 2.14 mm
    assert run(3e-7) < 0.15e-3  # measured 0.086 mm
    assert not check(3e-7).startswith("unstable")
    assert "269" in check(3e-7)  # the oil column's pair, now near the damping bound
    assert run(3e-6) > 5e-3 and check(3e-6).startswith("unstable")


def test_the_new_gains_are_checked_and_live_in_the_settings():
    for bad in ({"dp": -1e-6}, {"aff": math.nan}, {"dp_highpass_hz": 0.0}):
        with pytest.raises(SettingsError):
            PIDGains(p=3.0, **bad)
    s = ControllerSettings(structure="pid", pid=replace(BASE, dp=3e-7, aff=2e-5))
    law = make_position_law("pid", RIG, 1e-3, pid=s.pid)
    assert law.gains.dp == 3e-7 and law.law_state().shape == (5,)
