"""The shared defaults are written once (core/defaults.py): an AST check over the package.

How it decides: for each known default (its value and the names that carry it), a
numeric literal of that value is a typed copy when it is
- the default of a function parameter whose name carries the default's word,
- the ``default=`` of an ``add_argument`` whose option carries it, or
- the default (second positional argument) of a ``declare(node, name, …)`` whose
  parameter name carries it.
Other literals of the same value (a range's bound, a unit factor) are not defaults.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from ehydraulic_control.core.defaults import DEFAULT_POLE_RAD_S, DEFAULT_RATE_HZ

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ehydraulic_control", "ehydraulic_sim")
#: value, the word its names carry, and the one file allowed to write it
KNOWN = [(DEFAULT_RATE_HZ, "rate", "ehydraulic_control/core/defaults.py"),
         (DEFAULT_POLE_RAD_S, "pole", "ehydraulic_control/core/defaults.py")]


def _is_value(node: ast.AST | None, value: float) -> bool:
    return isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and \
        not isinstance(node.value, bool) and float(node.value) == value


def typed_copies(source: str, value: float, word: str) -> list[int]:
    """The lines of ``source`` that type ``value`` as a default of a ``word`` name."""
    lines = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            a = node.args
            positional = [*a.posonlyargs, *a.args]
            pairs = list(zip(positional[len(positional) - len(a.defaults):], a.defaults,
                             strict=True))
            pairs += [(arg, d) for arg, d in zip(a.kwonlyargs, a.kw_defaults, strict=True)
                      if d is not None]
            lines += [d.lineno for arg, d in pairs if word in arg.arg and _is_value(d, value)]
        elif isinstance(node, ast.Call):
            name = node.func.attr if isinstance(node.func, ast.Attribute) else \
                getattr(node.func, "id", "")
            if name == "add_argument":
                options = [c.value for c in node.args if isinstance(c, ast.Constant)
                           and isinstance(c.value, str)]
                lines += [k.value.lineno for k in node.keywords if k.arg == "default"
                          and any(word in o for o in options) and _is_value(k.value, value)]
            elif name == "declare" and len(node.args) >= 3:
                key = node.args[1]
                if isinstance(key, ast.Constant) and isinstance(key.value, str) and \
                        word in key.value and _is_value(node.args[2], value):
                    lines.append(node.args[2].lineno)
    return sorted(lines)


@pytest.mark.parametrize(("value", "word", "owner"), KNOWN)
def test_a_shared_default_is_typed_only_in_its_owner(value, word, owner):
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            relative = path.relative_to(ROOT).as_posix()
            if relative != owner and (lines := typed_copies(path.read_text(), value, word)):
                found[relative] = lines
    assert not found, f"{value:g} typed as a {word} default outside {owner}: {found}"


def test_the_check_sees_each_kind_of_typed_default():
    source = '''
def run(rate: float = 1000.0, other: float = 1000.0, *, sync_rate=1000): ...
p.add_argument("--rate", type=float, default=1000.0)
p.add_argument("--count", default=1000.0)
declare(self, "publish_rate_hz", 1000.0, "Measurement rate [Hz].", high=1000.0)
declare(self, "timeout_s", 1000.0, "not a rate")
'''
    assert typed_copies(source, 1000.0, "rate") == [2, 2, 3, 5]


#: a node whose parameters mirror a settings dataclass: each such parameter's default is
#: read from the dataclass (``declare(self, name, settings.name, …)``), never typed
MIRRORS = [("ehydraulic_control/ros/can_bridge_node.py",
            "ehydraulic_control.canopen.master", "BusSettings")]


def typed_mirrors(source: str, names: set[str]) -> list[tuple[str, int]]:
    """The ``declare`` calls of ``source`` that type a literal default for one of ``names``."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "declare" and \
                len(node.args) >= 3 and isinstance(node.args[1], ast.Constant) and \
                node.args[1].value in names and isinstance(node.args[2], ast.Constant):
            out.append((node.args[1].value, node.args[2].lineno))
    return out


@pytest.mark.parametrize(("path", "module", "cls"), MIRRORS)
def test_a_node_takes_its_settings_defaults_from_the_dataclass(path, module, cls):
    import dataclasses
    import importlib

    names = {f.name for f in dataclasses.fields(getattr(importlib.import_module(module), cls))}
    source = (ROOT / path).read_text()
    assert typed_mirrors(source, names) == [], f"{path} types {cls} defaults"
    # the check sees one: the same call with the value typed
    assert typed_mirrors('declare(self, "channel", "can0", "python-can channel.")',
                         names) == [("channel", 1)]
