"""The CAN chain without hardware: virtual_rig + can_bridge + controller + recorder.

    sudo ip link add vcan0 type vcan && sudo ip link set vcan0 up
    ros2 launch ehydraulic_control virtual_rig.launch.py bag:=run.mcap

The simulated CANopen rig on a SocketCAN bus (``vcan0`` by default; any
python-can interface with ``interface:=`` and ``channel:=``), the bridge
configured and activated at start. ``sync_mode:=lockstep`` (the default)
sends each SYNC once the last sample is answered and publishes /clock; the
controller then runs on simulated time (``use_sim_time``). ``sync_mode:=periodic``
is the rig's real-time SYNC. The controller starts DISABLED unless
``autostart:=true`` (then it enables and runs its reference at once).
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
    bus = {"interface": LaunchConfiguration("interface"),
           "channel": LaunchConfiguration("channel"),
           "control_rate_hz": LaunchConfiguration("rate")}
    lockstep = PythonExpression(["'", LaunchConfiguration("sync_mode"), "' == 'lockstep'"])
    return LaunchDescription([
        DeclareLaunchArgument("interface", default_value="socketcan"),
        DeclareLaunchArgument("channel", default_value="vcan0"),
        DeclareLaunchArgument("rate", default_value="1000.0", description="SYNC rate [Hz]"),
        DeclareLaunchArgument("sync_mode", default_value="lockstep",
                              description="lockstep (simulated time) or periodic"),
        DeclareLaunchArgument("autostart", default_value="false",
                              description="the controller enables and starts at once"),
        DeclareLaunchArgument("bag", default_value="",
                              description="MCAP output; empty = ehydraulic_<UTC time>.mcap"),
        DeclareLaunchArgument("record", default_value="true"),
        Node(package=PKG, executable="virtual_rig", name="virtual_rig", output="screen",
             parameters=[bus]),
        LifecycleNode(package=PKG, executable="can_bridge", name="can_bridge", namespace="",
                      output="screen",
                      parameters=[PathJoinSubstitution([config, "can_bridge.yaml"]), bus,
                                  {"autostart": True,
                                   "sync_mode": LaunchConfiguration("sync_mode"),
                                   "lockstep_min_subscribers": PythonExpression([
                                       "2 if '", LaunchConfiguration("record"),
                                       "'.lower() == 'true' else 1"])}]),
        Node(package=PKG, executable="controller", name="controller", output="screen",
             parameters=[PathJoinSubstitution([config, "controller.yaml"]),
                         {"control_rate_hz": LaunchConfiguration("rate"),
                          "delay_samples": 1,  # the synchronous RPDO's sample
                          "autostart": LaunchConfiguration("autostart"),
                          "use_sim_time": lockstep}]),
        Node(package=PKG, executable="recorder", name="recorder", output="screen",
             condition=IfCondition(LaunchConfiguration("record")),
             parameters=[{"output": LaunchConfiguration("bag")}]),
    ])
