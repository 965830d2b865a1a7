"""The tests import the working tree, not the copy installed in .venv."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import ehydraulic_control
import ehydraulic_sim

ROOT = Path(__file__).resolve().parent.parent


def test_tests_import_the_working_tree():
    for package in (ehydraulic_control, ehydraulic_sim):
        assert Path(package.__file__).resolve().parent.parent == ROOT, package.__file__


def test_processes_started_by_tests_import_the_working_tree():
    out = subprocess.run([sys.executable, "-c", "import ehydraulic_control; "
                          "print(ehydraulic_control.__file__)"], capture_output=True,
                         text=True, cwd="/", check=True)
    assert Path(out.stdout.strip()).resolve().parent.parent == ROOT, out.stdout


def _friction_velocity(tree: Path, env: dict, keyed: bool = True) -> str:
    """One RK4 hold of the plant from the copy ``tree``, compiled with the tests' cache
    (``keyed``) or numba's own."""
    script = ("import sys; sys.path[:0] = [sys.argv[1], sys.argv[2]]\n"
              "from pathlib import Path\n"
              "from source_cache import configure\n"
              + ("configure(Path(sys.argv[1]))\n" if keyed else "") +
              "import numpy as np\n"
              "from ehydraulic_control.core.integrator import PlantOptions, integrate_hold\n"
              "from ehydraulic_control.core.rig import default_rig\n"
              "r = default_rig()\n"
              "y = integrate_hold(np.array([0.0, 0.05, 8e6, 12e6, 0.0, 0.0]), 0.0, 1e-3, 0.0,"
              " 1e-3, 10, r.vector(), PlantOptions().vector())\n"
              "print(repr(float(y[1])))\n")
    out = subprocess.run([sys.executable, "-c", script, str(tree), str(ROOT / "test")],
                         capture_output=True, text=True, env=env, cwd=tree, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip()


def _edit_and_rerun(tree: Path, keyed: bool) -> tuple[str, str]:
    import shutil

    for package in ("ehydraulic_control", "ehydraulic_sim"):
        shutil.copytree(ROOT / package, tree / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH")}
    before = _friction_velocity(tree, env, keyed)
    model = tree / "ehydraulic_control" / "core" / "model.py"
    text = model.read_text()
    viscous = "+ rig_vec[SIGMA] * v_p"
    assert viscous in text
    model.write_text(text.replace(viscous, "+ 4.0 * rig_vec[SIGMA] * v_p", 1))
    return before, _friction_velocity(tree, env, keyed)


def test_an_edit_in_a_callee_file_is_compiled_anew(tmp_path):
    """integrate_hold (integrator.py) calls the friction (model.py): after model.py
    changed, the tests' cache compiles integrate_hold anew (source_cache.py)."""
    before, after = _edit_and_rerun(tmp_path, keyed=True)
    assert any((tmp_path / "build" / "numba-cache").rglob("*.nbc"))  # it was cached
    assert after != before, (before, after)
