"""The controller's parameters come from its settings; config/controller.yaml states them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import yaml

from ehydraulic_control.controller.parameters import (
    INFO,
    NODE_DEFAULTS,
    parameter_specs,
    settings_from_parameters,
)
from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.core.defaults import LOOP_FIFO_PRIORITY
from ehydraulic_control.core.rig import default_rig

CONFIG = Path(__file__).resolve().parent.parent / "config" / "controller.yaml"
M_P = default_rig().m_p


def test_every_key_of_the_controller_file_is_the_settings_default():
    params = yaml.safe_load(CONFIG.read_text())["controller"]["ros__parameters"]
    defaults = {s.name: s.default for s in parameter_specs(M_P)}
    assert len(params) > 25
    # the node's own: the quick start's SCHED_FIFO, whose one source is core/defaults
    assert params.pop("fifo_priority") == LOOP_FIFO_PRIORITY
    for key, value in params.items():
        assert key in defaults, f"{key} is no controller parameter"
        assert value == defaults[key], key


def test_the_parameters_round_trip_to_the_settings():
    specs = parameter_specs(M_P)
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
    values = {s.name: s.default for s in parameter_specs(M_P)}
    values["gains_source"] = "io"
    s = settings_from_parameters(values.__getitem__, M_P)
    assert s.gains.k_o == __import__("pytest").approx(250.0, rel=1e-9)


def test_the_default_gains_are_computed_for_the_rigs_mass():
    """The node's defaults on another rig put the three poles of Eq. (29) at the default
    pole (Eq. (36) for that m_p), never the packaged rig's gains on another mass."""
    import numpy as np

    from ehydraulic_control.core.defaults import DEFAULT_POLE_RAD_S
    from ehydraulic_control.core.laws import IOGains
    from ehydraulic_control.core.tuning import io_poles

    for m_p in (M_P, 50.0):
        defaults = {s.name: s.default for s in parameter_specs(m_p)}
        assert defaults["k_p"] == DEFAULT_POLE_RAD_S ** 2 * m_p
        assert defaults["k_v"] == 2.0 * DEFAULT_POLE_RAD_S * m_p
        poles = io_poles(IOGains(defaults["k1"], defaults["k2"], defaults["k3"]))
        np.testing.assert_allclose(poles.real, -DEFAULT_POLE_RAD_S, rtol=1e-3)
    assert ControllerSettings().gains.k_p == DEFAULT_POLE_RAD_S ** 2 * M_P
