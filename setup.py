"""ament_python package ehydraulic_control (colcon build, or pip install .)."""

import re
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

package_name = "ehydraulic_control"
# the one version string is package.xml's (ROS reads it there)
version = re.search(r"<version>([^<]+)</version>",
                    (Path(__file__).parent / "package.xml").read_text()).group(1)

setup(
    name=package_name,
    version=version,
    packages=find_packages(include=["ehydraulic_control*", "ehydraulic_sim*"]),
    package_data={"ehydraulic_control": ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", glob("config/*.yaml") + glob("config/*.eds")),
        (f"share/{package_name}/config/foxglove", glob("config/foxglove/*.json")),
        (f"share/{package_name}/config/tests",
         glob("config/tests/*.yaml") + glob("config/tests/*.csv")),
        (f"share/{package_name}/launch", glob("launch/*.py")),
    ],
    python_requires=">=3.11",
    install_requires=["setuptools", "numpy", "scipy", "numba", "pyyaml", "mcap",
                      "mcap-ros2-support", "python-can", "canopen", "msgpack", "matplotlib",
                      "tqdm", "foxglove-sdk", "dask[distributed]", "rainflow"],
    extras_require={"test": ["pytest", "hypothesis", "ruff"]},
    zip_safe=False,
    maintainer="ehydraulic_control maintainers",
    maintainer_email="maintainers@ehydraulic-control.invalid",
    description="Nonlinear position control of a servo-hydraulic test rig (ROS 2 Jazzy).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "ehydraulic = ehydraulic_control.tools.cli:main",
            "plant_sim = ehydraulic_sim.ros.sim_node:main",
            "controller = ehydraulic_control.ros.controller_node:main",
            "recorder = ehydraulic_control.ros.recorder_node:main",
            "can_bridge = ehydraulic_control.ros.can_bridge_node:main",
            "rig_controller = ehydraulic_control.ros.rig_node:main",
            "station = ehydraulic_control.ros.station_node:main",
            "virtual_rig = ehydraulic_sim.ros.virtual_rig_node:main",
        ],
        # python-can finds third-party buses by this group: can.Bus(interface="udp_frames")
        "can.interface": [
            "udp_frames = ehydraulic_control.canopen.udp_frames:UdpFrameBus",
        ],
    },
)
