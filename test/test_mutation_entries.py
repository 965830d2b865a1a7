"""The mutation harness's equivalents stand where the code they name stands now."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


@pytest.mark.skipif(not (HERE.parent / ".git").exists(), reason="needs the git history")
def test_every_equivalent_mutant_entry_is_at_its_line():
    """An edit above an entry of test/mutation/equivalent.toml moves its line; the entry
    must move with it (test/mutation/reanchor.py), or the mutation run counts its
    mutant as an unexplained survivor and the entry as stale."""
    run = subprocess.run([sys.executable, str(HERE / "mutation" / "reanchor.py"), "--check"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, ("equivalents out of place; run test/mutation/reanchor.py:\n"
                                 + run.stdout)
