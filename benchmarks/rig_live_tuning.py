"""Late answers of the rig loop while parameters are set and services called, against quiet.

virtual_rig + ``rig_controller`` (periodic SYNC, the 2 Hz sine, in a network
namespace of its own); a probe sets parameters as ``ros2 param set`` does and
calls the controller's services. The gain check of a set and the services run
in the executor's thread, the law in the CAN thread (``--interface udp_frames``: in
the compiled cycle's own process): what they cost the loop is
the SYNCs answered late in each phase, from the bridge's counters on
/diagnostics, beside a quiet phase of the same length in the same run:

- quiet: nothing asked;
- param set: the PID's ``pid.p`` set every 0.5 s, alternately two values (each runs
  the gain check);
- refused set: ``pid.p`` set to a value the gain check refuses, every 0.5 s;
- services: ``~/hold``, ``~/disable``, ``~/enable``, ``~/start`` in turn, one every 0.5 s.

Timings depend on the machine and its load: measured here, never asserted in
a test.

    .venv/bin/python benchmarks/rig_live_tuning.py [--phase-seconds 10] [--repeats 3]
        [--interface udp_multicast|udp_frames]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def run_once(phase_s: float, folder: Path, domain: int,
             interface: str = "udp_multicast") -> dict:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from std_srvs.srv import Trigger

    from ehydraulic_control.tools.can_demo import bus_channel, simulated_device_file
    from ehydraulic_control.tools.processes import NodeProcess, node_group, ros_probe, spin_until

    device_file = simulated_device_file(folder, 1.0, ROOT / "config" / "can_devices.yaml")
    bus = ["-p", f"interface:={interface}", "-p", f"channel:={bus_channel(interface)}", "-p",
           f"device_file:={device_file}"]
    bridge: dict[str, str] = {}
    controller: dict[str, str] = {}
    reports = [0]

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for s in msg.status:
            values = {kv.key: kv.value for kv in s.values}
            if s.name == "can_bridge":
                bridge.update(values, message=s.message)
                reports[0] += 1
            elif s.name == "controller":
                controller.update(values)

    with ros_probe(domain, "live_tuning_bench") as (node, executor), node_group() as procs:
        node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
        procs["virtual_rig"] = NodeProcess("virtual_rig", "--ros-args", *bus, "-p",
                                           "sync_loss_periods:=1000.0", domain=domain,
                                           log_dir=folder)
        procs["rig_controller"] = NodeProcess(
            "rig_controller", "--ros-args", *bus, "-p", "autostart:=true", "-p",
            "sync_mode:=periodic", "-p", "state_timeout_s:=5.0", "-p", "structure:=pid",
            "-p", "reference.type:=sine", "-p", "late_limit:=100000",
            domain=domain, log_dir=folder)
        if not spin_until(executor, lambda: controller.get("state") == "RUN", 90.0, 0.05):
            raise RuntimeError(f"rig_controller did not reach RUN: {bridge.get('message')}; "
                               f"{procs['rig_controller'].log()[-2000:]}")
        params = AsyncParameterClient(node, "/controller")
        spin_until(executor, params.services_are_ready, 30.0)
        clients = {name: node.create_client(Trigger, f"/controller/{name}")
                   for name in ("hold", "disable", "enable", "start")}

        def counts() -> tuple[int, int]:
            n = reports[0]
            spin_until(executor, lambda: reports[0] > n, 5.0, 0.02)  # a fresh report
            return int(bridge["late_answers"]), int(bridge["sync"])

        def wait(future) -> object:
            spin_until(executor, future.done, 10.0, 0.005)
            return future.result()

        p = wait(params.get_parameters(["pid.p"])).values[0].double_value  # the PID's
        actions = {
            "quiet": lambda i: None,
            "param set": lambda i: wait(params.set_parameters(
                [Parameter("pid.p", value=p * (0.8 if i % 2 else 1.0))])),
            "refused set": lambda i: wait(params.set_parameters(
                [Parameter("pid.p", value=p * 1e3)])),
            "services": lambda i: wait(clients[("hold", "disable", "enable", "start")[i % 4]]
                                       .call_async(Trigger.Request())),
        }
        phases = {}
        for name, action in actions.items():
            late0, sync0 = counts()
            t_end, i, refused = time.monotonic() + phase_s, 0, 0
            while time.monotonic() < t_end:
                result = action(i)
                if name == "refused set" and result is not None and \
                        not result.results[0].successful:
                    refused += 1
                i += 1
                spin_until(executor, lambda: False, 0.5, 0.01)
            late1, sync1 = counts()
            phases[name] = {"late": late1 - late0, "syncs": sync1 - sync0,
                            "late_share": round((late1 - late0) / max(sync1 - sync0, 1), 5),
                            "requests": i if name != "quiet" else 0}
            if name == "refused set":
                phases[name]["refused"] = refused
        procs["rig_controller"].stop()
        procs["virtual_rig"].stop()
    return phases


def main() -> int:
    from ehydraulic_control.tools.can_demo import in_netns

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--phase-seconds", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--interface", default="udp_multicast",
                        choices=("udp_multicast", "udp_frames"),
                        help="udp_multicast: the Python loop in the CAN thread; udp_frames: "
                        "the compiled cycle in a process of its own (loop_kernel auto)")
    args = parser.parse_args()
    code = in_netns([sys.executable, str(Path(__file__).resolve()), *sys.argv[1:]])
    if code is not None:
        return code
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    domain = int(os.environ.get("ROS_DOMAIN_ID", 100 + os.getpid() % 100))
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    runs = []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory(prefix="rig-live-") as folder:
            runs.append(run_once(args.phase_seconds, Path(folder), domain, args.interface))
    print(json.dumps({"phase_seconds": args.phase_seconds, "interface": args.interface,
                      "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
