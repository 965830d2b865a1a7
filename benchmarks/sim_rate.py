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

from ehydraulic_control.processes import NodeProcess


def _probe(domain: int):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("rate_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    return rclpy, context, node, executor


def realtime(seconds: float, domain: int, logs: Path) -> dict[str, float]:
    from sensor_msgs.msg import JointState

    rclpy, context, node, executor = _probe(domain)
    arrivals: list[int] = []
    node.create_subscription(JointState, "/ehydraulic/joint_states",
                             lambda m: arrivals.append(time.perf_counter_ns()), 1000)
    sim = NodeProcess("plant_sim", domain=domain, log_dir=logs)
    try:
        end = time.monotonic() + 30.0
        while not arrivals and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        arrivals.clear()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        received = list(arrivals)
    finally:
        sim.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    gaps = np.diff(np.array(received, dtype=float)) / 1e6
    return {"rate_hz": len(received) / seconds, "target_hz": 1000.0,
            "gap_p50_ms": float(np.percentile(gaps, 50)),
            "gap_p99_ms": float(np.percentile(gaps, 99)), "gap_max_ms": float(gaps.max())}


def lockstep(seconds: float, domain: int, logs: Path, executor_name: str
             ) -> dict[str, float]:
    from rosgraph_msgs.msg import Clock

    os.environ["EHYDRAULIC_EXECUTOR"] = executor_name  # for the two nodes
    rclpy, context, node, executor = _probe(domain)
    clock: list[tuple[float, float]] = []
    node.create_subscription(Clock, "/clock", lambda m: clock.append(
        (time.monotonic(), m.clock.sec + m.clock.nanosec * 1e-9)), 1000)
    ctl = NodeProcess("controller", "--ros-args", "-p", "use_sim_time:=true", "-p",
                      "autostart:=true", domain=domain, log_dir=logs)
    sim = NodeProcess("plant_sim", "--ros-args", "-p", "mode:=lockstep", domain=domain,
                      log_dir=logs)
    del os.environ["EHYDRAULIC_EXECUTOR"]
    try:
        end = time.monotonic() + 40.0
        while not clock and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        start = clock[-1]
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        stop = clock[-1]
    finally:
        sim.stop()
        ctl.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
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
