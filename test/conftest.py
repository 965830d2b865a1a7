"""Shared fixtures, and three rules for every run.

The tests run the working tree: its root goes first on ``sys.path`` and on
``PYTHONPATH`` (so the nodes the tests start import it too), whatever copy
of the package ``.venv`` holds.

numba's cache is keyed by the sources (``source_cache.py``): an edit never runs
a kernel compiled from code that is gone.

``EHYDRAULIC_NO_SKIP=1`` (set by ``.ci/run``) makes a skipped test fail the
run: CI can run every test, so a skip there hides a broken probe.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(ROOT), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))])

from source_cache import configure  # noqa: E402

configure(ROOT)  # numba's cache keyed by these sources, before numba is imported

from ehydraulic_control.core.rig import RigParameters, default_rig  # noqa: E402


@pytest.fixture(scope="session")
def rig() -> RigParameters:
    return default_rig()


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    skipped = terminalreporter.stats.get("skipped", [])
    if os.environ.get("EHYDRAULIC_NO_SKIP") == "1" and skipped:
        terminalreporter.write_line(
            f"EHYDRAULIC_NO_SKIP: {len(skipped)} test(s) skipped, which CI must run:", red=True)
        for report in skipped:
            terminalreporter.write_line(f"  {report.nodeid}: {report.longrepr[-1]}")


def pytest_sessionfinish(session, exitstatus) -> None:
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is None or os.environ.get("EHYDRAULIC_NO_SKIP") != "1":
        return
    if reporter.stats.get("skipped") and exitstatus == 0:
        session.exitstatus = 1
