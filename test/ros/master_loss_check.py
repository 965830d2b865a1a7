"""Run inside a network namespace (test_can_chain.py): SIGKILL the bridge, watch the valve.

virtual_rig + can_bridge (autostart) over UDP CAN; once the valve is driven (HOLD or
ACTIVE), the bridge's process is killed, and the valve's own watch on the bridge's
heartbeat (0x1016.1) must take it to its fault reaction. Prints one JSON object.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from rosutil import bus_spy, udp_can_rig

from ehydraulic_control.tools.processes import NodeProcess, node_group, ros_probe, spin_until


def main() -> None:
    domain = int(os.environ["ROS_DOMAIN_ID"])
    logs, bus = udp_can_rig("can-master-loss-")
    out: dict[str, object] = {"consumer_ms": 1000}
    rig: dict[str, str] = {}
    bridge: dict[str, str] = {}
    history: list[str] = []  # what the diagnostics said, for a failure's message

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for s in msg.status:
            values = {kv.key: kv.value for kv in s.values}
            if s.name == "virtual_rig":
                rig.update(values)
            elif s.name == "can_bridge":
                bridge.update(values, message=s.message)
            history.append(f"{s.name}: {s.message} {values.get('valve_state')} "
                           f"{values.get('status_word', '')} {values.get('sync', '')}")

    with bus_spy(0x081) as emcy, ros_probe(domain, "master_loss_probe") as (node, executor), \
            node_group() as procs:  # emcy: the valve's EMCY frames
        node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
        # the plant, and the valve's SYNC watch off: this is the heartbeat's test
        procs["virtual_rig"] = NodeProcess("virtual_rig", "--ros-args", *bus, "-p",
                                           "sync_loss_periods:=1000000.0", domain=domain,
                                           log_dir=logs)
        out["rig_up"] = spin_until(executor, lambda: bool(rig), 60.0, 0.05)
        procs["can_bridge"] = NodeProcess("can_bridge", "--ros-args", *bus, "-p",
                                          "autostart:=true", "-p", "state_timeout_s:=5.0",
                                          domain=domain, log_dir=logs)
        # no controller: ACTIVE, then HOLD after the command timeout; both are driven
        out["driven"] = spin_until(executor, lambda: bridge.get("valve_active") == "True"
                                   and rig.get("valve_state") in ("HOLD",
                                                                  "DEVICE_MODE_ACTIVE"),
                                   60.0, 0.05)
        time.sleep(0.5)  # the valve has heard several of the bridge's heartbeats
        out["state_before"] = rig.get("valve_state")
        if not out["driven"]:
            out["history"] = history[-12:]
        procs["can_bridge"].signal(signal.SIGKILL)
        killed = time.monotonic()
        out["bridge_exit"] = procs["can_bridge"].stop(timeout=10.0)
        out["reacted"] = spin_until(executor,
                                    lambda: rig.get("valve_state") == "FAULT_DISABLED",
                                    30.0, 0.05)
        out["seen_after_s"] = time.monotonic() - killed
        out["state_after"] = rig.get("valve_state")
        out["spool_command_A"] = float(rig.get("spool_command_A", "nan"))
        out["master_loss"] = rig.get("master_loss")
        out["emcy"] = [data for t, data in emcy if t >= killed]
        procs["virtual_rig"].stop()
    print(json.dumps(out))


if __name__ == "__main__":
    sys.exit(main())
