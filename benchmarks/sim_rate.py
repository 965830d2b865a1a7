"""plant_sim speed: realtime publish rate and jitter, lockstep steps per wall-second; JSON.

Realtime: plant_sim alone at 1 kHz, this script counts /ehydraulic/joint_states
and the inter-arrival times. Lockstep: plant_sim + controller (autostart, near-IO
tanh step), simulated seconds per wall-second from /clock, with both nodes on the
SingleThreadedExecutor and on the EventsExecutor (EHYDRAULIC_EXECUTOR).

    .venv/bin/python benchmarks/sim_rate.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from ehydraulic_control.tools.processes import NodeProcess, node_group, ros_probe, spin_until


def realtime(seconds: float, domain: int, logs: Path) -> dict[str, float]:
    from sensor_msgs.msg import JointState

    with ros_probe(domain, "rate_probe") as (node, executor), node_group() as procs:
        arrivals: list[int] = []
        node.create_subscription(JointState, "/ehydraulic/joint_states",
                                 lambda m: arrivals.append(time.perf_counter_ns()), 1000)
        procs["sim"] = NodeProcess("plant_sim", domain=domain, log_dir=logs)
        spin_until(executor, lambda: bool(arrivals), 30.0, 0.05)
        spin_until(executor, lambda: False, 1.0, 0.01)  # discovery settles
        arrivals.clear()
        spin_until(executor, lambda: False, seconds, 0.01)
        received = list(arrivals)
    gaps = np.diff(np.array(received, dtype=float)) / 1e6
    return {"rate_hz": len(received) / seconds, "target_hz": 1000.0,
            "gap_p50_ms": float(np.percentile(gaps, 50)),
            "gap_p99_ms": float(np.percentile(gaps, 99)), "gap_max_ms": float(gaps.max())}


def lockstep(seconds: float, domain: int, logs: Path, executor_name: str
             ) -> dict[str, float]:
    from rosgraph_msgs.msg import Clock

    with ros_probe(domain, "rate_probe") as (node, executor), node_group() as procs:
        clock: list[tuple[float, float]] = []
        node.create_subscription(Clock, "/clock", lambda m: clock.append(
            (time.monotonic(), m.clock.sec + m.clock.nanosec * 1e-9)), 1000)
        os.environ["EHYDRAULIC_EXECUTOR"] = executor_name  # for the two nodes
        procs["ctl"] = NodeProcess("controller", "--ros-args", "-p", "use_sim_time:=true",
                                   "-p", "autostart:=true", "-p", "delay_samples:=0",
                                   domain=domain, log_dir=logs)
        procs["sim"] = NodeProcess("plant_sim", "--ros-args", "-p", "mode:=lockstep",
                                   domain=domain, log_dir=logs)
        del os.environ["EHYDRAULIC_EXECUTOR"]
        spin_until(executor, lambda: bool(clock), 40.0, 0.05)
        spin_until(executor, lambda: False, 1.0, 0.01)
        start = clock[-1]
        spin_until(executor, lambda: False, seconds, 0.01)
        stop = clock[-1]
    factor = (stop[1] - start[1]) / (stop[0] - start[0])
    return {"sim_seconds_per_wall_second": factor, "steps_per_second": factor * 1000.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--domain", type=int, default=200 + os.getpid() % 30)
    args = parser.parse_args()
    logs = Path(tempfile.mkdtemp(prefix="ehydraulic-simrate-"))
    out = {"machine": platform.platform(), "cpus": os.cpu_count(), "seconds": args.seconds,
           "realtime_1kHz": realtime(args.seconds, args.domain, logs),
           "lockstep_with_controller_single": lockstep(args.seconds, args.domain, logs,
                                                       "single"),
           "lockstep_with_controller_events": lockstep(args.seconds, args.domain, logs,
                                                       "events")}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
