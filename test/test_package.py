"""The ament_python package is whole: package.xml, console scripts, launch files, data."""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARE = Path(sys.prefix) / "share" / "ehydraulic_control"


def _console_scripts() -> set[str]:
    text = (ROOT / "setup.py").read_text()
    return set(re.findall(r'"(\w+) = [\w.]+:main"', text))


def test_package_xml_names_the_package():
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "ehydraulic_control"
    assert root.find("export/build_type").text == "ament_python"
    deps = {e.text for e in root.iter("exec_depend")}
    assert {"rclpy", "launch", "launch_ros", "sensor_msgs", "std_srvs"} <= deps


@pytest.mark.parametrize("launch_file", sorted((ROOT / "launch").glob("*.launch.py")),
                         ids=lambda p: p.name)
def test_launch_files_start_installed_executables(launch_file):
    tree = ast.parse(launch_file.read_text())
    functions = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in functions
    executables = {kw.value.value for n in ast.walk(tree) if isinstance(n, ast.Call)
                   for kw in n.keywords if kw.arg == "executable"
                   and isinstance(kw.value, ast.Constant)}
    assert executables and executables <= _console_scripts()
    assert (SHARE / "launch" / launch_file.name).is_file()  # installed by pip install .


def test_data_files_are_installed():
    for name in ("package.xml", "config/rig.yaml", "config/controller.yaml",
                 "config/tests/road_load.yaml", "config/tests/road_load.csv"):
        assert (SHARE / name).is_file(), name
    marker = Path(sys.prefix) / "share/ament_index/resource_index/packages/ehydraulic_control"
    assert marker.is_file()
    for script in _console_scripts():
        assert (Path(sys.executable).parent / script).is_file(), script
