"""config/controller.yaml states the settings' own defaults, key by key."""

from __future__ import annotations

import math
from pathlib import Path

import yaml

from ehydraulic_control.controller.settings import ControllerSettings

CONFIG = Path(__file__).resolve().parent.parent / "config" / "controller.yaml"
NODE_ONLY = {"gains_source"}  # a parameter of the node, not of the settings
RENAMED = {"control_rate_hz": "control_rate"}


def _default(key: str, settings: ControllerSettings) -> object:
    if key in ("k_o", "k_p", "k_v"):
        return getattr(settings.gains, key)
    group, _, name = key.partition(".")
    if name:
        return getattr(getattr(settings, group), name)
    value = getattr(settings, RENAMED.get(key, key))
    if key == "friction_slope_max" and math.isinf(value):
        return 0.0  # the node's 0 = no bound
    return value


def test_every_key_of_the_controller_file_is_the_settings_default():
    params = yaml.safe_load(CONFIG.read_text())["controller"]["ros__parameters"]
    defaults = ControllerSettings()
    keys = [k for k in params if k not in NODE_ONLY]
    assert len(keys) > 25
    for key in keys:
        assert params[key] == _default(key, defaults), key
