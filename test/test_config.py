"""The controller's parameters come from its settings; config/controller.yaml states them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from ehydraulic_control.controller.parameters import (
    INFO,
    NODE_DEFAULTS,
    RIG_DEPENDENT,
    parameter_specs,
    settings_from_parameters,
    settings_from_values,
)
from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.core.defaults import LOOP_FIFO_PRIORITY
from ehydraulic_control.core.rig import default_rig

CONFIG = Path(__file__).resolve().parent.parent / "config" / "controller.yaml"
RIG = default_rig()
M_P = RIG.m_p


def test_every_key_of_the_controller_file_is_the_settings_default():
    params = yaml.safe_load(CONFIG.read_text())["controller"]["ros__parameters"]
    defaults = {s.name: s.default for s in parameter_specs(RIG)}
    assert len(params) > 25
    # the node's own: the quick start's SCHED_FIFO, whose one source is core/defaults
    assert params.pop("fifo_priority") == LOOP_FIFO_PRIORITY
    for key, value in params.items():
        assert key in defaults, f"{key} is no controller parameter"
        assert value == defaults[key], key
    # what the rig decides is left to the node, which computes it for its own rig
    assert not RIG_DEPENDENT & set(params), sorted(RIG_DEPENDENT & set(params))


def test_the_parameters_round_trip_to_the_settings():
    specs = parameter_specs(RIG)
    values = {s.name: s.default for s in specs}
    # the node's defaults are the settings' but where NODE_DEFAULTS says (the delay a
    # node's path has, one sample, and the law that rides out its jitter)
    assert settings_from_parameters(values.__getitem__, M_P) == replace(
        ControllerSettings(), **NODE_DEFAULTS)
    assert NODE_DEFAULTS == {"delay_samples": 1, "delay_follow": True, "structure": "pid"}
    assert len(specs) == len(INFO)
    for s in specs:
        assert s.description.strip(), s.name
        if isinstance(s.default, str):
            assert s.default in s.choices, s.name  # every text parameter has its choices
    changed = dict(values, **{"k_p": 3.0e5, "limits.stale_periods": 7,
                               "reference.segments": [0.002, 0.1, 0.0, 0.2],
                               "friction_slope_max": 2000.0, "control_rate_hz": 2000.0})
    s = settings_from_parameters(changed.__getitem__, M_P)
    assert s.gains.k_p == 3.0e5 and s.limits.stale_periods == 7
    assert s.reference.segments == ((0.002, 0.1), (0.0, 0.2))
    assert s.friction_slope_max == 2000.0 and s.control_rate == 2000.0


def test_io_gains_as_the_source():
    values = {s.name: s.default for s in parameter_specs(RIG)}
    values["gains_source"] = "io"
    s = settings_from_parameters(values.__getitem__, M_P)
    assert s.gains.k_o == pytest.approx(250.0, rel=1e-9)


def test_the_default_gains_are_computed_for_the_rigs_mass():
    """The node's defaults on another rig put the three poles of Eq. (29) at the default
    pole (Eq. (36) for that m_p), never the packaged rig's gains on another mass."""
    import numpy as np

    from ehydraulic_control.core.defaults import DEFAULT_POLE_RAD_S
    from ehydraulic_control.core.laws import IOGains
    from ehydraulic_control.core.tuning import io_poles

    for m_p in (M_P, 50.0):
        defaults = {s.name: s.default for s in parameter_specs(replace(RIG, m_p=m_p))}
        assert defaults["k_p"] == DEFAULT_POLE_RAD_S ** 2 * m_p
        assert defaults["k_v"] == 2.0 * DEFAULT_POLE_RAD_S * m_p
        poles = io_poles(IOGains(defaults["k1"], defaults["k2"], defaults["k3"]))
        np.testing.assert_allclose(poles.real, -DEFAULT_POLE_RAD_S, rtol=1e-3)
    assert ControllerSettings().gains.k_p == DEFAULT_POLE_RAD_S ** 2 * M_P


def test_the_pid_feedforward_is_computed_for_the_rigs_valve():
    """pid.ff defaults to 1/K_q of the node's rig (the valve's velocity gain at half the
    supply drop across each land), on the packaged rig and on one with another valve."""
    from ehydraulic_control.core.law_registry import default_pid_gains

    for rig in (RIG, replace(RIG, C_v1=2.0 * RIG.C_v1), replace(RIG, A_b=0.5 * RIG.A_b)):
        k_q = rig.C_v1 * ((rig.p_S - rig.p_R) / 2.0) ** 0.5 / rig.A_b
        defaults = {s.name: s.default for s in parameter_specs(rig)}
        assert defaults["pid.ff"] == pytest.approx(1.0 / k_q, rel=1e-12)
        assert defaults["pid.ff"] == default_pid_gains(rig).ff
    assert ControllerSettings().pid == default_pid_gains(RIG)
    # a node on another valve that is given no pid.ff runs that rig's
    other = replace(RIG, C_v1=2.0 * RIG.C_v1)
    assert settings_from_values({}, other).pid.ff == pytest.approx(
        0.5 * settings_from_values({}, RIG).pid.ff, rel=1e-12)
