"""Robustness study: where each controller wins, and by how much; JSON, table, plot.

Grid: structures × control rate {1, 2, 5, 10 kHz} × measurement delay {0, 1, 2
samples} × rig {ideal as in the paper; realistic: 150 Hz valve, sensor noise
(1 µm, 10 kPa), β_e −20 %, friction +30 %, a 3 MPa supply dip at 0.3 s}, on the
tanh step (10 mm, 50 ms) and the 2 Hz, 10 mm sine (metrics after 0.25 s).

Structures (poles −250 by (36) for the model-based ones): near-IO (paper),
cascade with the analytic Ḟ_p,d (paper), cascade with the numerical Ḟ_p,d
(200 Hz), the sampled variant (predictor over the delay + sampled-data force
loop), the same with integral action (k_i = 3e6) and the friction guard
(2e3 N·s/m), and the PID baseline: the best of a grid p ∈ {2, 5, 8} A/m,
i ∈ {0, 100} A/(m·s), ff ∈ {0, 1/K_q} by the sum of the step and sine RMS
errors, chosen per rate, delay and rig (reproducible: the same grid every run).

    .venv/bin/python benchmarks/study.py [--out docs/study] [--quick]
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import platform
from dataclasses import replace
from pathlib import Path

import numpy as np

from ehydraulic_control.core.integrator import PlantOptions
from ehydraulic_control.core.law_registry import make_position_law
from ehydraulic_control.core.laws import PIDGains
from ehydraulic_control.core.metrics import tracking_metrics
from ehydraulic_control.core.reference import Sine, TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.sample_rate import SampledController
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_control.tools.cluster import run_tasks
from ehydraulic_sim.runner import run_closed_loop
from ehydraulic_sim.sensors import SensorOptions

RIG = default_rig()
RIGS = {
    "ideal": (PlantOptions(), SensorOptions()),
    "realistic": (PlantOptions(valve_bandwidth_hz=150.0, beta_e_scale=0.8, friction_scale=1.3,
                               supply_dip_depth=3e6, supply_dip_start=0.3,
                               supply_dip_duration=0.05),
                  SensorOptions(position_noise_std=1e-6, pressure_noise_std=1e4, seed=7)),
}
REFS = {"step": (TanhStep(), 0.5, 0.0), "sine": (Sine(amplitude=0.01, frequency=2.0), 1.25, 0.25)}
STRUCTURES = ("near_io", "cascade_analytic", "cascade_numerical", "sampled", "sampled_ki",
              "pid_best")


def make_law(name: str, rate: float, delay: int, pid: PIDGains | None = None):
    dt = 1.0 / rate
    g = cascade_gains(250.0, RIG.m_p)
    if name == "near_io":
        return make_position_law("io_linearizing", RIG, dt, cascade=g)
    if name == "cascade_analytic":
        return make_position_law("cascade", RIG, dt, cascade=g)
    if name == "cascade_numerical":
        return make_position_law("cascade", RIG, dt, cascade=g, derivative="numerical",
                                 cutoff_hz=200.0)
    if name == "sampled":
        return SampledController(RIG, g, dt, delay=delay, sampled=True)
    if name == "sampled_ki":
        return SampledController(RIG, g, dt, delay=delay, sampled=True, k_i=3e6,
                                 friction_slope_max=2e3)
    return make_position_law("pid", RIG, dt, pid=pid)


def run(case: tuple) -> dict[str, float]:
    name, rate, delay, rig_name, ref_name, pid = case
    options, sensors = RIGS[rig_name]
    sensors = replace(sensors, delay_samples=delay)
    ref, duration, skip = REFS[ref_name]
    try:
        r = run_closed_loop(make_law(name, rate, delay, pid), ref, RIG, duration=duration,
                            control_rate=rate, options=options, sensor_options=sensors)
    except (ValueError, FloatingPointError):
        return {"rms_mm": math.nan, "max_mm": math.nan, "normalised_ms": math.nan,
                "saturated": math.nan}
    sel = r.t >= skip
    if not np.all(np.isfinite(r.x_p)):
        return {"rms_mm": math.nan, "max_mm": math.nan, "normalised_ms": math.nan,
                "saturated": math.nan}
    m = tracking_metrics(r.x_d[sel], r.x_p[sel], r.dx_d[sel], r.i_v[sel], RIG.i_rated)
    return {"rms_mm": m.rms_error * 1e3, "max_mm": m.max_abs_error * 1e3,
            "normalised_ms": m.normalised * 1e3, "saturated": m.saturated_share}


def pid_grid() -> list[PIDGains]:
    k_q = RIG.C_v1 * ((RIG.p_S - RIG.p_R) / 2.0) ** 0.5 / RIG.A_b
    return [PIDGains(p=p, i=i, ff=ff) for p, i, ff in
            itertools.product((2.0, 5.0, 8.0), (0.0, 100.0), (0.0, 1.0 / k_q))]


def full_table(rows: list[dict]) -> str:
    """Every metric of every case: max |e| [mm], RMS e [mm], max|e|/max|ẋ_d| [ms], saturated [%]."""
    lines = ["| rig | rate | delay | structure | reference | max \\|e\\| [mm] | RMS e [mm] | "
             "max\\|e\\|/max\\|ẋ_d\\| [ms] | saturated [%] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        for n in STRUCTURES:
            for ref in REFS:
                m = row[n][ref]
                lines.append(f"| {row['rig']} | {row['rate_hz'] / 1000:g} kHz | {row['delay']} | "
                             f"{n} | {ref} | {m['max_mm']:.3f} | {m['rms_mm']:.3f} | "
                             f"{m['normalised_ms']:.3f} | {m['saturated'] * 100:.1f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/study"))
    parser.add_argument("--quick", action="store_true", help="1 and 2 kHz only")
    parser.add_argument("--workers", type=int, default=2, help="local Dask workers")
    parser.add_argument("--scheduler", help="a Dask scheduler, e.g. tcp://host:8786")
    args = parser.parse_args()
    rates = (1000.0, 2000.0) if args.quick else (1000.0, 2000.0, 5000.0, 10000.0)
    grid = list(itertools.product(rates, (0, 1, 2), tuple(RIGS)))
    cases = [(n, rate, d, rig, ref, None) for rate, d, rig in grid
             for n in STRUCTURES[:-1] for ref in REFS]
    pids = pid_grid()
    cases += [("pid", rate, d, rig, ref, g) for rate, d, rig in grid for g in pids
              for ref in REFS]
    # every case a Dask task: a local cluster, or --scheduler's (tools.cluster)
    done, _ = run_tasks(run, [(case,) for case in cases], args.workers, args.scheduler)
    results = dict(zip(cases, done, strict=True))
    rows = []
    for rate, d, rig in grid:
        row: dict[str, object] = {"rate_hz": rate, "delay": d, "rig": rig}
        for n in STRUCTURES[:-1]:
            row[n] = {ref: results[(n, rate, d, rig, ref, None)] for ref in REFS}
        scored = [(sum(results[("pid", rate, d, rig, ref, g)]["rms_mm"] for ref in REFS), k)
                  for k, g in enumerate(pids)]
        scored = [s for s in scored if math.isfinite(s[0])]
        k = min(scored)[1]
        g = pids[k]
        row["pid_best"] = {ref: results[("pid", rate, d, rig, ref, g)] for ref in REFS}
        row["pid_best"]["gains"] = {"p": g.p, "i": g.i, "ff": g.ff}
        rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "study.json").write_text(json.dumps(
        {"machine": platform.platform(), "rows": rows}, indent=1, default=float))
    lines = ["| rig | rate | delay | " + " | ".join(STRUCTURES) + " |",
             "|---|---|---|" + "---|" * len(STRUCTURES)]
    for row in rows:
        cells = []
        for n in STRUCTURES:
            sine, step = row[n]["sine"], row[n]["step"]
            cells.append(f"{sine['rms_mm']:.3f} / {step['rms_mm']:.3f}")
        lines.append(f"| {row['rig']} | {row['rate_hz'] / 1000:g} kHz | {row['delay']} | "
                     + " | ".join(cells) + " |")
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    (args.out / "full_table.md").write_text(full_table(rows))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True, sharey=True)
    for i, rig in enumerate(RIGS):
        for d in (0, 1, 2):
            ax = axes[i][d]
            for n in STRUCTURES:
                ys = [next(r for r in rows if r["rig"] == rig and r["delay"] == d
                           and r["rate_hz"] == rate)[n]["sine"]["rms_mm"] for rate in rates]
                ax.loglog([r / 1000 for r in rates], ys, "o-", label=n)
            ax.set_title(f"{rig}, delay {d}", fontsize=9)
            ax.grid(alpha=0.3, which="both")
    for ax in axes[-1]:
        ax.set_xlabel("control rate [kHz]")
    for ax in axes[:, 0]:
        ax.set_ylabel("RMS e on the 2 Hz sine [mm]")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out / "rms_vs_rate.png", dpi=100)
    print(json.dumps({"rows": len(rows), "files": [str(args.out / f) for f in (
        "study.json", "table.md", "rms_vs_rate.png")]}))


if __name__ == "__main__":
    main()
