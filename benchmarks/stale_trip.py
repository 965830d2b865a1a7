"""How soon a stopped rig is announced: the stale-data trip of the controller node; prints JSON.

plant_sim (realtime) and the controller (PID, autostart) over Fast DDS on loopback.
Each run stops plant_sim with SIGSTOP once the controller is in RUN, and times the
controller's FAULT announcement on /controller/status (cause stale data, 0 A) from the
last cycle it published before. The figure is that time beyond the stale limit
(``limits.stale_periods`` / rate), against the stale timer's own period (10 ms), the
baseline of the same run: the announcement is due at the first timer tick past the
limit. The pass/fail test (test/ros/test_trip_announced.py) checks what is announced
and that it never comes early; how late it comes depends on how busy the machine is,
so it is measured here.

    .venv/bin/python benchmarks/stale_trip.py [--runs 5] [--stale-periods 500]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import tempfile
from pathlib import Path

import numpy as np

from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.controller.supervisor import CAUSE_CODES, STATE_CODES
from ehydraulic_control.tools.processes import NodeProcess, node_group, ros_probe, spin_until

FAULT, RUN = float(STATE_CODES["FAULT"]), float(STATE_CODES["RUN"])
STALE = float(CAUSE_CODES["stale_data"])
TIMER_PERIOD_MS = 10.0  # the controller's stale timer (controller_node: create_timer(0.01))


def one_run(domain: int, stale_periods: int, log_dir: Path) -> dict[str, float | str]:
    from sensor_msgs.msg import JointState

    with node_group() as procs, ros_probe(domain, "stale_trip") as (node, executor):
        cycles: list[tuple[int, float]] = []
        events: list[tuple[int, dict[str, float]]] = []

        def on_status(msg) -> None:
            values = dict(zip(msg.name, msg.position, strict=True))
            ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            if "x_d" in values:
                cycles.append((ns, values["state"]))
            else:
                events.append((ns, values))

        node.create_subscription(JointState, "/controller/status", on_status, 5000)
        procs["sim"] = NodeProcess("plant_sim", domain=domain, log_dir=log_dir)
        procs["ctl"] = NodeProcess(
            "controller", "--ros-args", "-p", "autostart:=true", "-p", "structure:=pid",
            "-p", "reference.amplitude:=0.0", "-p", f"limits.stale_periods:={stale_periods}",
            "-p", "limits.tracking_error_max:=0.05", "-p", "limits.delay_periods:=100000",
            domain=domain, log_dir=log_dir)
        if not spin_until(executor, lambda: any(s == RUN for _, s in cycles[-5:]), 60.0):
            return {"result": "never in RUN"}
        spin_until(executor, lambda: False, 1.0)  # a second of RUN before the stop
        procs["sim"].signal(signal.SIGSTOP)
        try:
            since = cycles[-1][0]
            found = spin_until(executor, lambda: any(
                ns > since and v["state"] == FAULT for ns, v in events), 30.0)
            if not found:
                return {"result": "no announcement in 30 s"}
            ns, values = next((ns, v) for ns, v in events if ns > since and v["state"] == FAULT)
            return {"result": "announced" if values["cause"] == STALE else "other cause",
                    "after_last_cycle_ms": (ns - since) * 1e-6,
                    "zero_current": float(values["i_v"] == 0.0)}
        finally:
            procs["sim"].signal(signal.SIGCONT)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--stale-periods", type=int, default=500)
    parser.add_argument("--domain", type=int, default=150 + os.getpid() % 50)
    args = parser.parse_args()
    log_dir = Path(tempfile.mkdtemp(prefix="ehydraulic-stale-trip-"))
    limit_ms = args.stale_periods / ControllerSettings().control_rate * 1e3
    runs = [one_run(args.domain, args.stale_periods, log_dir) for _ in range(args.runs)]
    late = np.array([r["after_last_cycle_ms"] - limit_ms for r in runs
                     if r.get("result") == "announced"])
    out: dict[str, object] = {
        "machine": platform.platform(), "cpus": os.cpu_count(), "runs": runs,
        "stale_limit_ms": limit_ms, "timer_period_ms": TIMER_PERIOD_MS,
        "announced": int(late.size), "of": args.runs}
    if late.size:
        out.update({"beyond_limit_ms_median": float(np.median(late)),
                    "beyond_limit_ms_max": float(late.max()),
                    "beyond_limit_in_timer_periods_max": float(late.max() / TIMER_PERIOD_MS)})
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
