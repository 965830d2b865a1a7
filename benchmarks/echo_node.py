"""A bare rclpy echo: answers every /ehydraulic/joint_states with a servovalve command.

The baseline of benchmarks/latency.py: the same topics and stamps as the
controller, no computation. The executor comes from EHYDRAULIC_EXECUTOR.
"""

from __future__ import annotations

from rclpy.node import Node
from sensor_msgs.msg import JointState

from ehydraulic_control.ros.io import JOINT_STATES_TOPIC, SERVOVALVE_TOPIC, run_node


class EchoNode(Node):
    def __init__(self) -> None:
        super().__init__("echo")
        self.pub = self.create_publisher(JointState, SERVOVALVE_TOPIC, 10)
        self.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_msg, 10)

    def _on_msg(self, msg: JointState) -> None:
        out = JointState()
        out.header.stamp = msg.header.stamp
        out.name = ["servovalve"]
        out.effort = [0.0]
        self.pub.publish(out)


if __name__ == "__main__":
    run_node(EchoNode)
