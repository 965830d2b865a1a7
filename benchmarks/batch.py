"""Batch simulator throughput: N = 1000 near-IO runs at once; prints JSON.

Target of the sim issue: ≥ 10,000 rig-seconds per wall-second in aggregate.
Runs: poles −100 … −400 (one per run), 1 s at 1 kHz control, ideal valve, the
tanh step and a 2 Hz sine (5 mm); the plant's RK4 at the default 100 µs and the
``regime`` integrator (250 µs steps out of the friction's stiff band). Baselines
in the same run: one thread, and RK4 for the regime integrator.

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

from ehydraulic_control.core.reference import Sine, TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_sim.batch import run_batch

REFERENCES = {"tanh": TanhStep(), "sine": Sine(amplitude=0.005, frequency=2.0)}


def rate(n_runs: int, duration: float, integrator: str = "rk4",
         reference: str = "tanh") -> tuple[float, int]:
    """Rig-seconds per wall-second (best of 2) and the runs that stayed finite."""
    rig = default_rig()
    gains = [cascade_gains(a, rig.m_p) for a in np.linspace(100.0, 400.0, n_runs)]
    best = float("inf")
    stable = 0
    for _ in range(2):
        t0 = time.perf_counter()
        result = run_batch("io_linearizing", rig, REFERENCES[reference], duration=duration,
                           control_rate=1000.0, cascade=gains, integrator=integrator)
        best = min(best, time.perf_counter() - t0)
        stable = int(result.stable.sum())
    return n_runs * duration / best, stable


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--duration", type=float, default=1.0)
    args = parser.parse_args()
    rate(4, 0.01)  # compile / load the cache
    rate(4, 0.01, "regime")
    threads = numba.config.NUMBA_NUM_THREADS
    out: dict[str, object] = {"machine": platform.platform(), "cpus": os.cpu_count(),
                              "threads": threads, "runs": args.runs,
                              "rig_seconds_per_run": args.duration, "target": 10000.0}
    numba.set_num_threads(1)
    out["rig_s_per_wall_s_1_thread"], _ = rate(args.runs // 4, args.duration)
    numba.set_num_threads(threads)
    for reference in REFERENCES:
        for integrator in ("rk4", "regime"):
            key = f"{reference}_{integrator}"
            out[f"rig_s_per_wall_s_{key}"], out[f"stable_runs_{key}"] = rate(
                args.runs, args.duration, integrator, reference)
        out[f"regime_over_rk4_{reference}"] = (out[f"rig_s_per_wall_s_{reference}_regime"]
                                               / out[f"rig_s_per_wall_s_{reference}_rk4"])
    out["parallel_speedup"] = out["rig_s_per_wall_s_tanh_rk4"] / \
        out["rig_s_per_wall_s_1_thread"]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
