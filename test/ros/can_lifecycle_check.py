"""Run inside a network namespace (test_can_chain.py): the can_bridge lifecycle over UDP CAN.

Prints one JSON object with what it saw; the test asserts on it.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

import can
import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from sensor_msgs.msg import JointState

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from rosutil import call, spin_until

from ehydraulic_control.tools.processes import NodeProcess

GROUP = "239.74.163.2"
BUS = ["-p", "interface:=udp_multicast", "-p", f"channel:={GROUP}"]


START = time.monotonic()


def step(what: str) -> None:
    """One line on stderr per step, with the time since the start: a run that never ends
    says where it stood (test_can_chain prints it)."""
    print(f"{time.monotonic() - START:7.1f} s  {what}", file=sys.stderr, flush=True)


def main() -> None:
    domain = int(os.environ["ROS_DOMAIN_ID"])
    logs = Path(tempfile.mkdtemp(prefix="can-lifecycle-"))
    broken = logs / "broken.yaml"
    broken.write_text("valve: {node_id: 1}\n")
    out: dict[str, object] = {}
    rclpy.init(domain_id=domain)
    node = rclpy.create_node("can_probe")
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor()
    ex.add_node(node)
    joints: list[float] = []
    node.create_subscription(JointState, "/ehydraulic/joint_states",
                             lambda m: joints.append(m.position[0]), 100)
    spy = can.Bus(interface="udp_multicast", channel=GROUP, receive_own_messages=False)
    seen: deque = deque(maxlen=5000)  # read all the time: a full socket drops the newest
    syncs = [0]  # every SYNC heard (the deque keeps only the last frames)

    def listen() -> None:
        while not stop.is_set():
            msg = spy.recv(0.05)
            if msg is not None:
                seen.append((msg.arbitration_id, bytes(msg.data).hex()))
                syncs[0] += msg.arbitration_id == 0x080

    stop = threading.Event()
    reader = threading.Thread(target=listen, daemon=True)
    reader.start()
    rig = NodeProcess("virtual_rig", "--ros-args", *BUS, domain=domain, log_dir=logs)
    bad = NodeProcess("can_bridge", "--ros-args", *BUS, "-r", "__node:=bad_bridge", "-p",
                      f"device_file:={broken}", domain=domain, log_dir=logs)
    bridge = NodeProcess("can_bridge", "--ros-args", *BUS, domain=domain, log_dir=logs)
    clients: dict = {}
    try:
        def change(name: str, transition: int, timeout: float = 30.0) -> bool:
            if ("change", name) not in clients:  # one client per service (rosutil)
                clients["change", name] = node.create_client(ChangeState,
                                                             f"/{name}/change_state")
            client = clients["change", name]
            assert client.wait_for_service(timeout_sec=30.0), f"{name} has no lifecycle"
            req = ChangeState.Request()
            req.transition.id = transition
            return bool(call(ex, client.call_async(req), timeout).success)

        def state(name: str) -> str:
            if ("get", name) not in clients:
                clients["get", name] = node.create_client(GetState, f"/{name}/get_state")
            client = clients["get", name]
            client.wait_for_service(timeout_sec=30.0)
            return call(ex, client.call_async(GetState.Request()), 30.0).current_state.label

        # the rig's devices answer once it says so (no heartbeat before a master sets
        # 0x1017, so the bus itself shows nothing yet)
        step("nodes started; waiting for the rig's devices")
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and "virtual_rig on" not in rig.log():
            time.sleep(0.05)
        step("configure the bridge with a broken device file")
        out["bad_configure"] = change("bad_bridge", Transition.TRANSITION_CONFIGURE)
        out["bad_log"] = bad.log()
        step("configure and activate the bridge")
        out["configure"] = change("can_bridge", Transition.TRANSITION_CONFIGURE)
        out["activate"] = change("can_bridge", Transition.TRANSITION_ACTIVATE)
        out["state_active"] = state("can_bridge")
        # no controller commands here: the bridge holds the valve after command_timeout_s,
        # and on a loaded machine the valve's HOLD may come later than state_timeout_s,
        # which trips the bridge and ends the samples (a fault passes none on). So the
        # samples are shown to flow, and the SYNC to keep its stream, which no trip stops
        step("active: waiting for samples and SYNCs")
        first = syncs[0]
        spin_until(ex, lambda: len(joints) > 0 and syncs[0] - first > 200, 20.0)
        out["joint_states"] = len(joints)
        out["syncs_active"] = syncs[0] - first
        step("deactivate")
        out["deactivate"] = change("can_bridge", Transition.TRANSITION_DEACTIVATE)
        # three heartbeats of the valve after the last SYNC the spy heard prove that it has
        # heard the end of the SYNC stream (it may lag the bus on a loaded machine: the
        # heartbeats counted from the moment of the deactivation could still be older)

        def settled() -> bool:
            frames = list(seen)
            syncs = [i for i, (cid, _) in enumerate(frames) if cid == 0x080]
            return bool(syncs) and sum(1 for cid, _ in frames[syncs[-1]:]
                                       if cid == 0x701) >= 3

        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not settled():
            time.sleep(0.05)
        frames = [(cid, data) for cid, data in list(seen)
                  if not 0x701 <= cid <= 0x77F]  # heartbeats go on
        out["frames_after_deactivate"] = frames[-20:]
        step("an invalid transition")
        out["state_inactive"] = state("can_bridge")
        try:  # deactivate again from inactive: refused, and the node lives on
            out["invalid_transition"] = change("can_bridge", Transition.TRANSITION_DEACTIVATE,
                                               timeout=3.0)
        except TimeoutError:
            out["invalid_transition"] = "no answer"
        out["alive_after_invalid"] = state("can_bridge")
        n = len(joints)
        spin_until(ex, lambda: False, 0.3)
        out["joint_states_after_deactivate"] = len(joints) - n
        step("done: stopping the nodes")
    finally:
        for p in (bridge, bad, rig):
            p.stop()
        stop.set()
        reader.join(1.0)
        spy.shutdown()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
