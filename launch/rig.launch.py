"""The real rig: can_bridge (managed) + controller + recorder (a full ROS 2 Jazzy install).

    ros2 launch ehydraulic_control rig.launch.py
    ros2 launch ehydraulic_control rig.launch.py bag:=run.mcap

The bridge is configured and activated at start (``autostart``); drive it by
hand instead with ``ros2 lifecycle set /can_bridge configure|activate|deactivate``
after ``autostart:=false``. The controller starts DISABLED: enable and start
it with its services once the rig is ready.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode, Node
from launch_ros.substitutions import FindPackageShare

PKG = "ehydraulic_control"


def generate_launch_description() -> LaunchDescription:
    config = PathJoinSubstitution([FindPackageShare(PKG), "config"])
    return LaunchDescription([
        DeclareLaunchArgument("bag", default_value="",
                              description="MCAP output; empty = ehydraulic_<UTC time>.mcap"),
        DeclareLaunchArgument("record", default_value="true"),
        DeclareLaunchArgument("autostart", default_value="true",
                              description="configure + activate the bridge at start"),
        LifecycleNode(package=PKG, executable="can_bridge", name="can_bridge", namespace="",
                      output="screen",
                      parameters=[PathJoinSubstitution([config, "can_bridge.yaml"]),
                                  {"autostart": LaunchConfiguration("autostart")}]),
        Node(package=PKG, executable="controller", name="controller", output="screen",
             parameters=[PathJoinSubstitution([config, "controller.yaml"])]),
        Node(package=PKG, executable="recorder", name="recorder", output="screen",
             condition=IfCondition(LaunchConfiguration("record")),
             parameters=[{"output": LaunchConfiguration("bag")}]),
    ])
