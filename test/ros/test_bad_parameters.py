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
    ("plant_sim", "plant.load_mass:=-5.0", "plant.load_mass = -5 must lie in [0, 1000] kg"),
    ("plant_sim", "sensors.pressure_gain_error_b:=0.2",
     "sensors.pressure_gain_error_b = 0.2 must lie in [-0.05, 0.05]"),
])
def test_a_bad_parameter_gives_one_line_and_exit_2(ros_domain, node, param, words):
    proc = subprocess.run([str(BIN / node), "--ros-args", "-p", param], capture_output=True,
                          text=True, timeout=120, env=ros_env(ros_domain))
    lines = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert len(lines) == 1 and lines[0].startswith(f"{node}: ") and words in lines[0], lines
    assert "Traceback" not in proc.stderr


def test_virtual_rig_refuses_a_realism_option_outside_its_range(ros_domain):
    """virtual_rig takes the plant's realism at start; a bad one stops it before any bus
    is opened, with one line naming the parameter and its range."""
    proc = subprocess.run([str(BIN / "virtual_rig"), "--ros-args", "-p",
                           "plant.valve_lap_ratio:=0.5"], capture_output=True, text=True,
                          timeout=120, env=ros_env(ros_domain))
    lines = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
    assert proc.returncode != 0 and "Traceback" not in proc.stderr, proc.stderr
    assert lines == ["virtual_rig: plant.valve_lap_ratio = 0.5 must lie in [-0.2, 0.2] "
                     "of the rated current"], lines
