"""Sensor → command latency of the controller node against a bare echo node; prints JSON.

Two processes over Fast DDS on loopback: this script plays the rig (pressures,
then joint_states, from a 1 kHz timer) and times each answer on
/ehydraulic/servovalve_current matched by header.stamp. Measured for the
``controller`` (HOLD, near-IO law) and for ``benchmarks/echo_node.py`` (no
computation), each with the SingleThreadedExecutor and the EventsExecutor
(EHYDRAULIC_EXECUTOR). The figure is the ratio controller / echo in the same
run. Also the controller's compute time per step in-process (no ROS).

    .venv/bin/python benchmarks/latency.py [--seconds 60]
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

from ehydraulic_control.controller.settings import ControllerSettings, ReferenceSettings
from ehydraulic_control.controller.supervisor import ControllerCore
from ehydraulic_control.core.model import static_equilibrium
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.ros.io import joint_state, time_from_ns
from ehydraulic_control.tools.processes import NodeProcess, node_group, ros_probe, spin_until

HERE = Path(__file__).resolve().parent


def compute_time_us() -> dict[str, float]:
    """Median µs per ControllerCore.step (state RUN) for each structure."""
    rig = default_rig()
    p_b, p_t, _ = static_equilibrium(rig)
    out = {}
    for structure in ("io_linearizing", "cascade", "pid", "force"):
        core = ControllerCore(rig, ControllerSettings(
            structure=structure, reference=ReferenceSettings(type="sine", amplitude=0.001)))
        core.step(0.0, 0.0, 0.0, p_b, p_t)
        core.enable()
        core.start()
        times = []
        for k in range(1, 20001):
            t0 = time.perf_counter_ns()
            core.step(k * 1e-3, 1e-4, 0.0, p_b, p_t)
            times.append(time.perf_counter_ns() - t0)
        out[structure] = float(np.median(times[1000:])) / 1e3
    return out


def measure(executable: list[str], executor: str, seconds: float, domain: int,
            log_dir: Path) -> dict[str, float]:
    """Ping the node at 1 kHz for ``seconds``; latency statistics in ms."""
    from sensor_msgs.msg import JointState

    p_b, p_t, _ = static_equilibrium(default_rig())
    sent: dict[int, int] = {}
    latency: dict[int, int] = {}
    with ros_probe(domain, "latency_probe") as (node, ex), node_group() as procs:
        os.environ["EHYDRAULIC_EXECUTOR"] = executor
        procs["target"] = NodeProcess(executable[0], *executable[1:], domain=domain,
                                      log_dir=log_dir)
        del os.environ["EHYDRAULIC_EXECUTOR"]
        pub_p = node.create_publisher(JointState, "/ehydraulic/pressures", 10)
        pub_j = node.create_publisher(JointState, "/ehydraulic/joint_states", 10)

        def on_command(msg) -> None:
            ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if ns in sent and ns not in latency:
                latency[ns] = time.perf_counter_ns() - sent[ns]

        node.create_subscription(JointState, "/ehydraulic/servovalve_current", on_command,
                                 100)
        k = [0]
        measuring = [False]

        def tick() -> None:
            k[0] += 1
            ns = k[0] * 1_000_000
            stamp = time_from_ns(ns)
            pub_p.publish(joint_state(stamp, ("p_b", "p_t"), effort=(p_b, p_t)))
            if measuring[0]:
                sent[ns] = time.perf_counter_ns()
            pub_j.publish(joint_state(stamp, ("piston",), position=(0.0,), velocity=(0.0,)))

        spin_until(ex, lambda: node.count_publishers("/ehydraulic/servovalve_current") > 0,
                   30.0, 0.05)
        node.create_timer(1e-3, tick)
        spin_until(ex, lambda: False, 2.0, 0.01)  # warm-up: discovery, caches
        measuring[0] = True
        spin_until(ex, lambda: False, seconds, 0.01)
        measuring[0] = False
        spin_until(ex, lambda: False, 0.5, 0.01)  # the last answers
    values = np.array(list(latency.values()), dtype=float) / 1e6
    if values.size == 0:
        return {"samples": len(sent), "answered": 0}
    return {"samples": len(sent), "answered": int(values.size),
            "missed": len(sent) - int(values.size),
            "send_rate_hz": len(sent) / seconds,
            "p50_ms": float(np.percentile(values, 50)),
            "p99_ms": float(np.percentile(values, 99)), "max_ms": float(values.max())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--domain", type=int, default=150 + os.getpid() % 50)
    args = parser.parse_args()
    log_dir = Path(tempfile.mkdtemp(prefix="ehydraulic-latency-"))
    out: dict[str, object] = {"machine": platform.platform(), "cpus": os.cpu_count(),
                              "seconds": args.seconds,
                              "controller_compute_us_per_step": compute_time_us()}
    for executor in ("single", "events"):
        echo = measure([str(HERE / "echo_node.py")], executor, args.seconds, args.domain,
                       log_dir)
        ctl = measure(["controller", "--ros-args", "-p", "autostart:=true", "-p",
                       "reference.type:=hold", "-p", "limits.stale_periods:=1000"],
                      executor, args.seconds, args.domain, log_dir)
        out[f"echo_{executor}"] = echo
        out[f"controller_{executor}"] = ctl
        if "p50_ms" in echo and "p50_ms" in ctl:
            out[f"ratio_p50_{executor}"] = ctl["p50_ms"] / echo["p50_ms"]
            out[f"ratio_p99_{executor}"] = ctl["p99_ms"] / echo["p99_ms"]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
