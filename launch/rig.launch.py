"""The real rig: /can_bridge (managed) + /controller + recorder (a full ROS 2 Jazzy install).

    ros2 launch ehydraulic_control rig.launch.py
    ros2 launch ehydraulic_control rig.launch.py bag:=run.mcap
    ros2 launch ehydraulic_control rig.launch.py loop:=topics

``loop:=rig`` (the default) runs both nodes in the ``rig_controller`` process,
the law inside the bridge's CAN thread: the cycle never passes through DDS.
``loop:=topics`` runs ``can_bridge`` and ``controller`` as two processes on
topics (a distributed set-up; at 1 kHz most SYNCs are answered late there).
The bridge is configured and activated at start (``autostart``); drive it by
hand instead with ``ros2 lifecycle set /can_bridge configure|activate|deactivate``
after ``autostart:=false``. The controller starts DISABLED: enable and start
it with its services once the rig is ready.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import LifecycleNode, Node
from launch_ros.substitutions import FindPackageShare

PKG = "ehydraulic_control"


def generate_launch_description() -> LaunchDescription:
    config = PathJoinSubstitution([FindPackageShare(PKG), "config"])
    files = [PathJoinSubstitution([config, "can_bridge.yaml"]),
             PathJoinSubstitution([config, "controller.yaml"])]
    rig = IfCondition(PythonExpression(["'", LaunchConfiguration("loop"), "' == 'rig'"]))
    topics = IfCondition(PythonExpression(["'", LaunchConfiguration("loop"), "' == 'topics'"]))
    return LaunchDescription([
        DeclareLaunchArgument("loop", default_value="rig", choices=["rig", "topics"],
                              description="rig: one process, the law in the CAN thread; "
                              "topics: can_bridge and controller processes"),
        DeclareLaunchArgument("bag", default_value="",
                              description="MCAP output; empty = ehydraulic_<UTC time>.mcap"),
        DeclareLaunchArgument("station", default_value="true",
                              description="the Foxglove station on station_port"),
        DeclareLaunchArgument("station_port", default_value="8765"),
        DeclareLaunchArgument("record", default_value="true"),
        DeclareLaunchArgument("autostart", default_value="true",
                              description="configure + activate the bridge at start"),
        # two nodes in one process: no name= (it would rename both); the bridge's
        # autostart by a node-scoped argument (a dict would reach the controller too)
        Node(package=PKG, executable="rig_controller", output="screen", condition=rig,
             parameters=files,
             ros_arguments=["-p", ["can_bridge:autostart:=",
                                   LaunchConfiguration("autostart")]]),
        LifecycleNode(package=PKG, executable="can_bridge", name="can_bridge", namespace="",
                      output="screen", condition=topics,
                      parameters=[files[0], {"autostart": LaunchConfiguration("autostart")}]),
        Node(package=PKG, executable="controller", name="controller", output="screen",
             condition=topics, parameters=[files[1]]),
        Node(package=PKG, executable="recorder", name="recorder", output="screen",
             condition=IfCondition(LaunchConfiguration("record")),
             parameters=[{"output": LaunchConfiguration("bag")}]),
        Node(package=PKG, executable="station", name="station", output="screen",
             condition=IfCondition(LaunchConfiguration("station")),
             parameters=[{"port": LaunchConfiguration("station_port")}]),
    ])
