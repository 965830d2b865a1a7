"""Rig parameters: a frozen, validated dataclass and its YAML loader.

The parameter file uses the ROS 2 ``node: ros__parameters:`` layout so that one
file serves ``--params-file`` and the offline command-line tools::

    /**:
      ros__parameters:
        rig:
          m_p: 11.12
          ...
"""

from __future__ import annotations

import math
import re
import sys
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml

__all__ = [
    "RIG_UNITS",
    "RIG_VECTOR_FIELDS",
    "RigParameterError",
    "RigParameters",
    "default_rig",
    "default_rig_path",
    "load_rig",
    "load_ros_parameters",
    "read_yaml",
    "rig_from_mapping",
    "rig_or_default",
    "rig_std_errors",
]


class _ParamsLoader(yaml.SafeLoader):
    """SafeLoader that reads 1e9 and 1.0e9 as floats, as YAML 1.2 and ROS do."""


_ParamsLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:\d+\.?\d*|\.\d+)[eE][-+]?\d+$"),
    list("-+0123456789."),
)


def read_yaml(text: str) -> Any:
    """Parse YAML with ROS-compatible float literals (``1e9`` is a float)."""
    return yaml.load(text, Loader=_ParamsLoader)


class RigParameterError(ValueError):
    """A rig parameter is missing, unknown or breaks a physical rule."""


RIG_UNITS: dict[str, str] = {
    "m_p": "kg",
    "A_b": "m²",
    "A_t": "m²",
    "stroke": "m",
    "V_b0": "m³",
    "V_t0": "m³",
    "beta_e": "Pa",
    "p_S": "Pa",
    "p_R": "Pa",
    "C_v1": "m³/(s·A·√Pa)",
    "C_v2": "m³/(s·A·√Pa)",
    "C_v3": "m³/(s·A·√Pa)",
    "C_v4": "m³/(s·A·√Pa)",
    "i_rated": "A",
    "i_v_off": "A",
    "C_L": "m³/(s·Pa)",
    "F_c": "N",
    "F_s": "N",
    "v_s": "m/s",
    "sigma": "N·s/m",
    "v_eps": "m/s",
    "g": "m/s²",
    "F_L": "N",
}


@dataclass(frozen=True)
class RigParameters:
    """Physical parameters of the actuator and servovalve (SI units).

    Symbols follow the paper: areas ``A_b``/``A_t`` (Eq. (7)), chamber volumes
    at mid stroke ``V_b0``/``V_t0`` (Eqs. (1), (2) with the corrected sign of
    docs/design.md, Physics), valve land coefficients ``C_v1..C_v4`` (Eqs. (11)-(13)),
    leakage ``C_L`` (Eq. (3)) and a Stribeck + Coulomb + viscous friction.
    Every rule is checked at construction; a violation raises
    :class:`RigParameterError` naming the key, the rule and the value.
    """

    m_p: float
    A_b: float
    A_t: float
    stroke: float
    V_b0: float
    V_t0: float
    beta_e: float
    p_S: float
    p_R: float
    C_v1: float
    C_v2: float
    C_v3: float
    C_v4: float
    i_rated: float
    i_v_off: float
    C_L: float
    F_c: float
    F_s: float
    v_s: float
    sigma: float
    v_eps: float
    g: float
    F_L: float

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise RigParameterError(
                    f"{f.name} = {value!r} must be a number in {RIG_UNITS[f.name]}"
                )
            if not math.isfinite(value):
                raise RigParameterError(f"{f.name} = {value} must be finite")
            object.__setattr__(self, f.name, float(value))
        for name in ("m_p", "A_b", "A_t", "stroke", "V_b0", "V_t0", "beta_e",
                     "C_v1", "C_v2", "C_v3", "C_v4", "i_rated", "v_s", "v_eps"):
            value = getattr(self, name)
            if value <= 0.0:
                raise RigParameterError(
                    f"{name} = {value:.4g} {RIG_UNITS[name]} must be positive"
                )
        for name in ("C_L", "F_c", "F_s", "sigma", "g", "p_R"):
            value = getattr(self, name)
            if value < 0.0:
                raise RigParameterError(
                    f"{name} = {value:.4g} {RIG_UNITS[name]} must not be negative"
                )
        if self.V_b0 <= self.A_b * self.stroke:
            raise RigParameterError(
                f"V_b0 = {self.V_b0:.3g} m³ must exceed A_b·stroke = "
                f"{self.A_b * self.stroke:.3g} m³"
            )
        if self.V_t0 <= self.A_t * self.stroke:
            raise RigParameterError(
                f"V_t0 = {self.V_t0:.3g} m³ must exceed A_t·stroke = "
                f"{self.A_t * self.stroke:.3g} m³"
            )
        if self.p_S <= self.p_R:
            raise RigParameterError(
                f"p_S = {self.p_S:.4g} Pa must exceed p_R = {self.p_R:.4g} Pa"
            )
        if self.F_s < self.F_c:
            raise RigParameterError(
                f"F_s = {self.F_s:.4g} N must be at least F_c = {self.F_c:.4g} N"
            )
        if abs(self.i_v_off) >= self.i_rated:
            raise RigParameterError(
                f"|i_v_off| = {abs(self.i_v_off):.4g} A must be below "
                f"i_rated = {self.i_rated:.4g} A"
            )

    def vector(self) -> np.ndarray:
        """The parameters as a float array in :data:`RIG_VECTOR_FIELDS` order.

        The compiled model kernels (:mod:`ehydraulic_control.core.model`) take this.
        """
        return np.array([getattr(self, name) for name in RIG_VECTOR_FIELDS])

    def as_dict(self) -> dict[str, float]:
        """The parameters as a plain mapping (YAML-ready)."""
        return asdict(self)

    def replace(self, **changes: float) -> RigParameters:
        """A copy with some parameters changed, validated again."""
        data = self.as_dict()
        for key in changes:
            if key not in data:
                raise RigParameterError(f"unknown rig parameter {key!r}")
        data.update(changes)
        return RigParameters(**data)


RIG_VECTOR_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(RigParameters))


def rig_from_mapping(data: Any, source: str = "rig") -> RigParameters:
    """Build :class:`RigParameters` from a mapping, refusing missing and unknown keys."""
    if not isinstance(data, dict):
        raise RigParameterError(f"{source}: expected a mapping of rig parameters, "
                                f"got {type(data).__name__}")
    known = set(RIG_VECTOR_FIELDS)
    unknown = sorted(set(map(str, data)) - known)
    if unknown:
        hints = []
        for key in unknown:
            close = [k for k in RIG_VECTOR_FIELDS if k.lower() == key.lower()]
            hints.append(f"{key!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise RigParameterError(f"{source}: unknown rig parameter {', '.join(hints)}")
    missing = [k for k in RIG_VECTOR_FIELDS if k not in data]
    if missing:
        raise RigParameterError(f"{source}: missing rig parameter {', '.join(missing)}")
    try:
        return RigParameters(**{k: data[k] for k in RIG_VECTOR_FIELDS})
    except RigParameterError as exc:
        raise RigParameterError(f"{source}: {exc}") from None


def load_ros_parameters(path: str | Path, node: str | None = None) -> dict[str, Any]:
    """Read the ``ros__parameters`` mapping of one node from a ROS 2 params file.

    ``node`` selects the entry (its name with or without a leading ``/``);
    without it, ``/**`` is used, else the only entry of the file. Errors are
    :class:`RigParameterError` with the file name.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise RigParameterError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise RigParameterError(f"{path}: not a text file (byte {exc.object[exc.start]:#04x} "
                                f"at {exc.start}); a params file is YAML") from None
    try:
        doc = read_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or type(exc).__name__
        raise RigParameterError(f"{path}: not valid YAML{where} ({problem})") from None
    if not isinstance(doc, dict) or not doc:
        raise RigParameterError(f"{path}: expected '<node>: ros__parameters:' at the top")
    entries = {str(k): v for k, v in doc.items()}
    if node is not None:
        candidates = [node, "/" + node.lstrip("/"), node.lstrip("/"), "/**"]
        key = next((c for c in candidates if c in entries), None)
    elif "/**" in entries:
        key = "/**"
    else:
        key = next(iter(entries)) if len(entries) == 1 else None
    if key is None:
        raise RigParameterError(
            f"{path}: no entry for node {node!r} (entries: {', '.join(entries)})"
        )
    entry = entries[key]
    if not isinstance(entry, dict) or "ros__parameters" not in entry:
        raise RigParameterError(f"{path}: entry {key!r} has no 'ros__parameters' mapping")
    params = entry["ros__parameters"]
    if not isinstance(params, dict):
        raise RigParameterError(f"{path}: {key}.ros__parameters must be a mapping")
    return params


def load_rig(path: str | Path, node: str | None = None) -> RigParameters:
    """Load and validate the ``rig:`` parameters of a ROS params file."""
    params = load_ros_parameters(path, node)
    if "rig" not in params:
        raise RigParameterError(f"{path}: missing 'rig' in ros__parameters")
    return rig_from_mapping(params["rig"], source=str(path))


def rig_std_errors(path: str | Path | None, node: str | None = None) -> dict[str, float]:
    """The standard errors ``ehydraulic identify`` wrote with the rig of ``path``
    (``identification.std_error``) for the rig's own parameters; empty for a rig file
    without them (or no file). A value that is not a number, or is negative, is a
    :class:`RigParameterError` naming it; a kept parameter's (null) is left out."""
    if not path:
        return {}
    found = load_ros_parameters(path, node).get("identification", {})
    errors = found.get("std_error", {}) if isinstance(found, dict) else {}
    if not isinstance(errors, dict):
        raise RigParameterError(f"{path}: identification.std_error must be a mapping")
    fields = set(RIG_VECTOR_FIELDS)
    out = {}
    for name, value in errors.items():
        if value is None or name not in fields:
            continue  # kept, or the valve's (not the rig's)
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value) or value < 0.0:
            raise RigParameterError(f"{path}: identification.std_error.{name} = {value!r} "
                                    f"must be a number >= 0")
        out[str(name)] = float(value)
    return out


def packaged_config(name: str) -> Path | None:
    """A file of the packaged ``config/``: the source tree, this prefix's share, the ament index."""
    source_tree = Path(__file__).resolve().parents[2]  # ehydraulic_control/core/rig.py
    candidates = [source_tree / "config" / name,
                  Path(sys.prefix) / "share" / "ehydraulic_control" / "config" / name]
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("ehydraulic_control"))
                          / "config" / name)
    except Exception:  # not in an ament index
        pass
    return next((c for c in candidates if c.is_file()), None)


def default_rig_path() -> Path:
    """Path of the packaged default ``rig.yaml`` (source tree or installed share)."""
    path = packaged_config("rig.yaml")
    if path is None:
        raise RigParameterError("default rig.yaml not found (is the package installed?)")
    return path


def default_rig() -> RigParameters:
    """The default rig of docs/design.md, Default rig."""
    return load_rig(default_rig_path())


def rig_or_default(path: str | Path | None) -> RigParameters:
    """The rig of ``path``; the default rig when ``path`` is empty or None."""
    return load_rig(path) if path else default_rig()
