"""An identified rig file's standard errors against the law's margins (checks.margin_check,
rig.rig_std_errors): a parameter the law cannot hold at ±3 σ is flagged by name."""

from __future__ import annotations

import pytest
import yaml

from ehydraulic_control.controller.checks import margin_check
from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.core.rig import RigParameterError, default_rig, rig_std_errors

RIG = default_rig()
PID = ControllerSettings(structure="pid", delay_samples=1)
NEAR_IO = ControllerSettings(delay_samples=1)


def _identified(path, std_error):
    rig = {k: float(v) for k, v in RIG.as_dict().items()}
    doc = {"/**": {"ros__parameters": {"rig": rig, "identification": {
        "valve_bandwidth_hz": 150.0, "std_error": std_error}}}}
    path.write_text(yaml.safe_dump(doc))
    return path


def test_the_standard_errors_are_read_with_the_rig(tmp_path):
    path = _identified(tmp_path / "id.yaml", {"beta_e": 2e6, "v_s": None,
                                              "valve_bandwidth_hz": 3.0})
    assert rig_std_errors(path) == {"beta_e": 2e6}  # kept and valve entries left out
    assert rig_std_errors("") == {}
    assert rig_std_errors(_identified(tmp_path / "plain.yaml", {})) == {}
    with pytest.raises(RigParameterError, match=r"std_error\.F_c = 'x' must be a number"):
        rig_std_errors(_identified(tmp_path / "bad.yaml", {"F_c": "x"}))


@pytest.mark.parametrize("settings", [PID, NEAR_IO], ids=["pid", "near-IO"])
def test_small_errors_pass_and_large_ones_are_flagged_by_name(settings):
    assert margin_check(RIG, settings, {"beta_e": 1e6, "F_c": 1.0, "C_v1": 1e-8}) == []
    flags = margin_check(RIG, settings, {"beta_e": 0.2e9, "F_s": 1.0})
    assert len(flags) == 1 and flags[0].startswith("beta_e = 1e+09 ± 3 σ (60.0%)"), flags
    assert "the law's loop fails" in flags[0]
    flags = margin_check(RIG, settings, {"F_c": 60.0})  # the spread reaches below zero
    assert flags == ["F_c = 100 ± 3 σ (180.0%): at -80 the rig breaks its rules "
                     "(F_c = -80 N must not be negative)"]
