"""plant_sim keeping real time: its publication gaps with a loop, a recorder and a node
that joins and leaves; JSON.

Each run starts the README's quick start (realtime ``plant_sim`` at 1 kHz, the
``controller`` with config/controller.yaml on a 2 Hz sine, enabled and started, and the
``recorder``), then for ``--seconds`` a node joins the graph every 5 s (a new DDS
participant reading /ehydraulic/joint_states, as ``ros2 topic echo`` is) and leaves
2.5 s later. Reported per run:

- plant_sim's own gaps: the wall time between two measurements going out (its
  /diagnostics ``publish_gap_ms_*``: the worst 1 s p99 and the run's max);
- the recorder's: the gaps between the received times of /ehydraulic/joint_states in
  the bag (what a test reading the bag sees; DDS and the recorder's drain add to it);
- the controller's state at the end and its trip cause, if any.

Targets (the unmodelled-rig issue): gaps p99 ≤ 2 ms, max ≤ 10 ms.

``--range localhost`` (the default) runs as every process on this machine does, with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: rmw_fastrtps then installs shared memory
whatever the environment says. ``--range subnet`` runs ROS's own default range, where
run_node's UDP-only transports apply (docs/nodes.md); it runs inside a network
namespace of its own (``unshare -rn``, loopback up with multicast), so that no traffic
leaves the machine.

    .venv/bin/python benchmarks/sim_gaps.py [--seconds 60] [--runs 3] [--range subnet]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ehydraulic_control.core.defaults import LOOP_FIFO_PRIORITY
from ehydraulic_control.tools.processes import NodeProcess, node_group, ros_probe, spin_until

CONFIG = Path(__file__).resolve().parents[1] / "config" / "controller.yaml"
JOIN_PERIOD_S = 5.0
JOIN_STAY_S = 2.5


def canary(seconds: float) -> None:
    """The baseline, in a process of its own: a thread that sleeps to each 1 ms boundary
    as plant_sim's does, with no ROS and no work; its gaps are what the machine alone
    gives (a stall of the whole machine shows here too). Prints JSON."""
    period = 1e-3
    t0 = time.monotonic()
    last = t0
    gaps: list[float] = []
    stalls: list[tuple[float, float]] = []
    k = 0
    while last - t0 < seconds:
        k += 1
        delay = t0 + k * period - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)
        now = time.monotonic()
        due = int((now - t0) / period)
        if due >= k:
            gap = now - last
            gaps.append(gap)
            if gap > 5e-3:
                stalls.append((round(now, 3), round(gap * 1e3, 1)))
            last = now
            k = due
    g = np.array(gaps) * 1e3
    print(json.dumps({"gap_p99_ms": float(np.percentile(g, 99)), "gap_max_ms": float(g.max()),
                      "stalls_over_5ms": stalls}))


def one_run(seconds: float, domain: int, logs: Path) -> dict[str, object]:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    bag = logs / f"gaps-{domain}-{time.time_ns()}.mcap"
    reports: list[dict[str, str]] = []
    with ros_probe(domain, "gaps_probe") as (node, executor), node_group() as procs:
        diag: dict[str, dict[str, str]] = {}

        def on_diag(m: DiagnosticArray) -> None:
            for s in m.status:
                values = {kv.key: kv.value for kv in s.values}
                diag[s.name] = values
                if s.name == "plant_sim" and "publish_gap_ms_p99" in values:
                    reports.append(values)

        node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
        procs["recorder"] = NodeProcess("recorder", "--ros-args", "-p", f"output:={bag}",
                                        domain=domain, log_dir=logs)
        procs["plant_sim"] = NodeProcess(  # as the README's quick start starts it
            "plant_sim", "--ros-args", "-p", f"fifo_priority:={LOOP_FIFO_PRIORITY}",
            domain=domain, log_dir=logs)
        procs["controller"] = NodeProcess(
            "controller", "--ros-args", "--params-file", str(CONFIG), "-p",
            "reference.type:=sine", domain=domain, log_dir=logs)
        clients = {name: node.create_client(Trigger, f"/controller/{name}")
                   for name in ("enable", "start")}
        ok = spin_until(executor, lambda: all(c.service_is_ready() for c in clients.values())
                        and diag.get("controller", {}).get("delay_reports", "0") != "0"
                        and diag.get("recorder", {}).get("matched /ehydraulic/joint_states",
                                                         "0") not in ("", "0"), 60.0)
        if not ok:
            return {"error": "the nodes did not come up", "log": procs["plant_sim"].log()}
        for name in ("enable", "start"):
            future = clients[name].call_async(Trigger.Request())
            spin_until(executor, future.done, 5.0)
        reports.clear()  # from the start of RUN on
        baseline = subprocess.Popen([sys.executable, __file__, "--canary", str(seconds)],
                                    stdout=subprocess.PIPE, text=True)
        t_end = time.monotonic() + seconds
        joins = 0
        while time.monotonic() < t_end:
            slot_end = min(time.monotonic() + JOIN_PERIOD_S, t_end)
            with ros_probe(domain, f"joiner_{joins}") as (joiner, joiner_executor):
                joins += 1
                joiner.create_subscription(JointState, "/ehydraulic/joint_states",
                                           lambda m: None, 10)
                stay = time.monotonic() + JOIN_STAY_S
                while time.monotonic() < min(stay, slot_end):
                    executor.spin_once(timeout_sec=0.002)
                    joiner_executor.spin_once(timeout_sec=0.002)
            spin_until(executor, lambda: False, max(0.0, slot_end - time.monotonic()), 0.05)
        spin_until(executor, lambda: False, 1.2, 0.05)  # the last report
        machine = json.loads(baseline.communicate(timeout=30)[0])
        controller = dict(diag.get("controller", {}))
        plant = dict(diag.get("plant_sim", {}))
    from ehydraulic_control.data.bag import read_messages

    received = np.array([m.log_time_ns for m in read_messages(
        bag, ["/ehydraulic/joint_states"])], dtype=float)
    bag_gaps = np.diff(received) / 1e6 if received.size > 1 else np.array([math.nan])
    return {
        "joins": joins,
        "sim_gap_p99_worst_ms": max((float(r["publish_gap_ms_p99"]) for r in reports),
                                    default=math.nan),
        "sim_gap_p50_median_ms": float(np.median([float(r["publish_gap_ms_p50"])
                                                  for r in reports])) if reports else math.nan,
        "sim_gap_max_ms": max((float(r["publish_gap_ms_max"]) for r in reports),
                              default=math.nan),
        "sim_gap_max_run_ms": float(plant.get("publish_gap_ms_max_run", "nan")),
        "bag_gap_p99_ms": float(np.percentile(bag_gaps, 99)),
        "bag_gap_max_ms": float(np.max(bag_gaps)),
        "bag_samples": int(received.size),
        "controller_state": controller.get("state", ""),
        "controller_fault": controller.get("fault_cause", controller.get("cause", "")),
        "late_commands": int(plant.get("late_commands", -1)),
        "baseline_gap_p99_ms": machine["gap_p99_ms"], "baseline_gap_max_ms": machine["gap_max_ms"],
        "baseline_stalls_over_5ms": machine["stalls_over_5ms"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--domain", type=int, default=140 + os.getpid() % 30)
    parser.add_argument("--range", choices=("localhost", "subnet"), default="localhost")
    parser.add_argument("--canary", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--in-namespace", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.canary:
        canary(args.canary)
        return
    if args.range == "subnet" and not args.in_namespace:
        script = ("ip link set lo up && ip link set lo multicast on && exec "
                  + " ".join(map(shlex.quote, [sys.executable, *sys.argv, "--in-namespace"])))
        env = os.environ | {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
        sys.exit(subprocess.run(["unshare", "-rn", "sh", "-c", script], env=env).returncode)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = args.range.upper()
    logs = Path(tempfile.mkdtemp(prefix="ehydraulic-gaps-"))
    runs = []
    for i in range(args.runs):
        r = one_run(args.seconds, args.domain, logs)
        runs.append(r)
        print(f"run {i + 1}: {json.dumps(r)}", file=sys.stderr, flush=True)
    good = [r for r in runs if "error" not in r]
    out = {"machine": platform.platform(), "cpus": os.cpu_count(), "seconds": args.seconds,
           "discovery_range": args.range,
           "runs": runs, "join_period_s": JOIN_PERIOD_S, "join_stay_s": JOIN_STAY_S,
           "targets": {"gap_p99_ms": 2.0, "gap_max_ms": 10.0},
           "sim_gap_p99_worst_ms": max((r["sim_gap_p99_worst_ms"] for r in good),
                                       default=math.nan),
           "sim_gap_max_ms": max((r["sim_gap_max_run_ms"] for r in good), default=math.nan),
           "bag_gap_max_ms": max((r["bag_gap_max_ms"] for r in good), default=math.nan)}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
