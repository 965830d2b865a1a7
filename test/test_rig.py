"""Rig parameter files: the default loads, every bad value is refused clearly."""

from pathlib import Path

import pytest
import yaml

from ehydraulic_control.core.rig import (
    RIG_VECTOR_FIELDS,
    RigParameterError,
    default_rig_path,
    load_rig,
)


def _write(tmp_path: Path, rig: dict, name: str = "rig.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"rig": rig}}}))
    return path


@pytest.fixture
def good(rig) -> dict:
    return rig.as_dict()


def test_default_rig_is_design_rig(rig):
    assert rig.m_p == 11.12
    assert rig.A_b == pytest.approx(1.96e-3)
    assert rig.beta_e == 1.0e9  # "1.0e9" in the file: a float, as in ROS
    assert rig.p_S == 21.0e6
    assert default_rig_path().name == "rig.yaml"
    assert len(rig.vector()) == len(RIG_VECTOR_FIELDS)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("A_b", -1e-3, r"A_b = -0\.001 m² must be positive"),
        ("V_b0", 1.0e-4, r"V_b0 = 0\.0001 m³ must exceed A_b·stroke = 0\.000147 m³"),
        ("V_t0", 1.0e-4, r"V_t0 = 0\.0001 m³ must exceed A_t·stroke"),
        ("p_S", 0.2e6, r"p_S = 2e\+05 Pa must exceed p_R = 3e\+05 Pa"),
        ("F_s", 50.0, r"F_s = 50 N must be at least F_c = 100 N"),
        ("beta_e", float("nan"), r"beta_e = nan must be finite"),
        ("m_p", "heavy", r"m_p = 'heavy' must be a number in kg"),
        ("C_L", -1e-13, r"C_L = -1e-13 m³/\(s·Pa\) must not be negative"),
        ("i_v_off", 0.02, r"\|i_v_off\| = 0\.02 A must be below i_rated"),
    ],
)
def test_bad_values_are_refused(tmp_path, good, key, value, message):
    good[key] = value
    with pytest.raises(RigParameterError, match=message):
        load_rig(_write(tmp_path, good))


def test_missing_key_is_named(tmp_path, good):
    del good["beta_e"]
    with pytest.raises(RigParameterError, match="missing rig parameter beta_e"):
        load_rig(_write(tmp_path, good))


def test_typo_key_is_named_with_hint(tmp_path, good):
    good["v_b0"] = good.pop("V_b0")
    hint = r"unknown rig parameter 'v_b0' \(did you mean 'V_b0'\?\)"
    with pytest.raises(RigParameterError, match=hint):
        load_rig(_write(tmp_path, good))


def test_bad_files(tmp_path):
    with pytest.raises(RigParameterError, match="cannot read"):
        load_rig(tmp_path / "absent.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("rig: [unclosed")
    with pytest.raises(RigParameterError, match="not valid YAML"):
        load_rig(bad)
    flat = tmp_path / "flat.yaml"
    flat.write_text("m_p: 11.12\n")
    with pytest.raises(RigParameterError, match="no 'ros__parameters'"):
        load_rig(flat)
    norig = tmp_path / "norig.yaml"
    norig.write_text("/**:\n  ros__parameters:\n    k_o: 1.0\n")
    with pytest.raises(RigParameterError, match="missing 'rig'"):
        load_rig(norig)


def test_replace_revalidates(rig):
    assert rig.replace(beta_e=0.8e9).beta_e == 0.8e9
    with pytest.raises(RigParameterError, match="unknown rig parameter 'beta'"):
        rig.replace(beta=1.0)
    with pytest.raises(RigParameterError, match="must be positive"):
        rig.replace(m_p=0.0)
