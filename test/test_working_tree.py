"""The tests import the working tree, not the copy installed in .venv."""

from __future__ import annotations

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
