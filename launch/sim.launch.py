"""Simulated rig: plant_sim + controller + recorder (a full ROS 2 Jazzy install).

    ros2 launch ehydraulic_control sim.launch.py
    ros2 launch ehydraulic_control sim.launch.py mode:=lockstep bag:=run.mcap

``mode:=lockstep`` runs on simulated time (the sim publishes /clock and waits
for the controller's answer to each sample); ``realtime`` follows the wall clock.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from ehydraulic_control.core.defaults import LOOP_FIFO_PRIORITY

PKG = "ehydraulic_control"


def generate_launch_description() -> LaunchDescription:
    config = PathJoinSubstitution([FindPackageShare(PKG), "config"])
    mode = LaunchConfiguration("mode")
    lockstep = PythonExpression(["'", mode, "' == 'lockstep'"])
    return LaunchDescription([
        DeclareLaunchArgument("mode", default_value="realtime",
                              description="plant_sim time base: realtime | lockstep"),
        DeclareLaunchArgument("bag", default_value="",
                              description="MCAP output; empty = ehydraulic_<UTC time>.mcap"),
        DeclareLaunchArgument("station", default_value="true",
                              description="the Foxglove station on station_port"),
        DeclareLaunchArgument("station_port", default_value="8765"),
        DeclareLaunchArgument("record", default_value="true",
                              description="start the recorder"),
        DeclareLaunchArgument("delay_samples", default_value=PythonExpression(
            ["0 if '", mode, "' == 'lockstep' else 1"]),
            description="the controller's delay_samples: the path's delay (lockstep "
                        "applies each command at its sample: 0; realtime at the next "
                        "period: 1)"),
        DeclareLaunchArgument("rig_file", default_value=PathJoinSubstitution([config,
                                                                              "rig.yaml"])),
        DeclareLaunchArgument("fifo_priority", default_value=str(LOOP_FIFO_PRIORITY),
                              description="plant_sim's SCHED_FIFO priority in realtime (0 = "
                                          "the ordinary policy); the controller's is in "
                                          "controller.yaml"),
        Node(package=PKG, executable="plant_sim", name="plant_sim", output="screen",
             parameters=[{"mode": mode, "rig_file": LaunchConfiguration("rig_file"),
                          "lockstep_min_subscribers": 2,
                          "fifo_priority": LaunchConfiguration("fifo_priority")}]),
        Node(package=PKG, executable="controller", name="controller", output="screen",
             parameters=[PathJoinSubstitution([config, "controller.yaml"]),
                         {"rig_file": LaunchConfiguration("rig_file"),
                          "delay_samples": LaunchConfiguration("delay_samples"),
                          "use_sim_time": lockstep}]),
        Node(package=PKG, executable="recorder", name="recorder", output="screen",
             condition=IfCondition(LaunchConfiguration("record")),
             parameters=[{"output": LaunchConfiguration("bag")}]),
        Node(package=PKG, executable="station", name="station", output="screen",
             condition=IfCondition(LaunchConfiguration("station")),
             parameters=[{"port": LaunchConfiguration("station_port"), "bridge_node": ""}]),
    ])
