"""A node started with a bad --ros-args -p value: one line naming the parameter, exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from ehydraulic_control.tools.processes import ros_env

BIN = Path(sys.executable).parent


@pytest.mark.parametrize(("node", "param", "words"), [
    ("controller", "limits.delay_periods:=0", "limits.delay_periods"),
    ("controller", "k_o:=-1.0", "k_o"),
    ("plant_sim", "mode:=fast", "mode = 'fast' must be one of"),
])
def test_a_bad_parameter_gives_one_line_and_exit_2(ros_domain, node, param, words):
    proc = subprocess.run([str(BIN / node), "--ros-args", "-p", param], capture_output=True,
                          text=True, timeout=120, env=ros_env(ros_domain))
    lines = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert len(lines) == 1 and lines[0].startswith(f"{node}: ") and words in lines[0], lines
    assert "Traceback" not in proc.stderr
