"""Batch simulator throughput: N = 1000 near-IO runs at once; prints JSON.

Target of the sim issue: ≥ 10,000 rig-seconds per wall-second in aggregate.
Runs: poles −100 … −400 (one per run), the tanh step, 1 s at 1 kHz control,
ideal valve; the RK4 step at the default 100 µs and at 200 µs (just inside
the friction mode's stability limit). Baseline in the same run: one thread.

    .venv/bin/python benchmarks/batch.py [--runs 1000] [--duration 1.0]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numba
import numpy as np

from ehydraulic_control.core.reference import TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_sim.batch import run_batch


def rate(n_runs: int, duration: float, max_step: float) -> tuple[float, int]:
    rig = default_rig()
    gains = [cascade_gains(a, rig.m_p) for a in np.linspace(100.0, 400.0, n_runs)]
    best = float("inf")
    stable = 0
    for _ in range(2):
        t0 = time.perf_counter()
        result = run_batch("io_linearizing", rig, TanhStep(), duration=duration,
                           control_rate=1000.0, cascade=gains, max_step=max_step)
        best = min(best, time.perf_counter() - t0)
        stable = int(result.stable.sum())
    return n_runs * duration / best, stable


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--duration", type=float, default=1.0)
    args = parser.parse_args()
    rate(4, 0.01, 1e-4)  # compile / load the cache
    threads = numba.config.NUMBA_NUM_THREADS
    out: dict[str, object] = {"machine": platform.platform(), "cpus": os.cpu_count(),
                              "threads": threads, "runs": args.runs,
                              "rig_seconds_per_run": args.duration, "target": 10000.0}
    numba.set_num_threads(1)
    out["rig_s_per_wall_s_1_thread"], _ = rate(args.runs // 4, args.duration, 1e-4)
    numba.set_num_threads(threads)
    for step in (1e-4, 2e-4):
        value, stable = rate(args.runs, args.duration, step)
        out[f"rig_s_per_wall_s_step_{step:g}"] = value
        out[f"stable_runs_step_{step:g}"] = stable
    out["parallel_speedup"] = out["rig_s_per_wall_s_step_0.0001"] / \
        out["rig_s_per_wall_s_1_thread"]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
