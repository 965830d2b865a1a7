"""The ``rig_controller`` executable: /can_bridge and /controller in one process.

The controller's loop runs inside the CAN bridge's cycle, with no ROS message
in between: each SYNC's sample goes straight to the law and its current
straight to the valve's RPDO (:mod:`cycle.loops`). With ``loop_kernel`` auto
(the default) that is the compiled rig cycle wherever it can run (the PID
family, the periodic SYNC, SocketCAN or udp_frames), in a thread that never
takes the interpreter; otherwise the Python loop in the bridge's receive
thread. The two nodes keep their names, parameters, services and topics:

    ros2 run ehydraulic_control rig_controller --ros-args \\
        --params-file config/can_bridge.yaml --params-file config/controller.yaml

Use it on a rig (``sync_mode: periodic``); the separate ``controller`` node
on topics stays for plant_sim, lockstep and distributed set-ups.
"""

from __future__ import annotations

from ehydraulic_control.ros.can_bridge_node import CanBridgeNode
from ehydraulic_control.ros.controller_node import ControllerNode
from ehydraulic_control.ros.io import run_node

__all__ = ["main", "make_nodes"]


def make_nodes(**node_kwargs) -> list:
    """The two nodes, wired: the bridge's samples drive the controller's loop."""
    bridge = CanBridgeNode(**node_kwargs)
    bus = (bridge.get_parameter("sync_mode").value, bridge.get_parameter("interface").value)
    controller = ControllerNode(loop_mode=True, bus=bus, **node_kwargs)
    bridge.bind_loop(controller.loop.bind, controller.timing.prepare_thread)
    controller.attach(bridge)
    return [bridge, controller]


def _prepared() -> list:
    nodes = make_nodes()
    nodes[1].timing.prepare_process()  # everything exists now: freeze it, no automatic gc
    return nodes


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run ehydraulic_control rig_controller``."""
    # the bridge wakes nothing in the executor from the CAN thread in this mode, but keeps
    # the standard executor as can_bridge does
    run_node(_prepared, args, executor="single")


if __name__ == "__main__":
    main()
