"""A fair comparison: every structure tuned with the same budget, judged on random rigs.

Structures:

- ``pid``: the rig engineer's loop, the PID family: p, i, velocity
  feed-forward ff, acceleration feed-forward aff, ΔP stabilisation dp
  (the high-pass at its default 2 Hz);
- ``sampled``: the paper's near-IO law at the sample rate, with the predictor
  over the delay and the one-step sampled force loop (ideal valve), the
  friction guard (2e3 N·s/m) and integral action: a by (36), k_i;
- ``valve_aware``: the same law with the nominal valve (spool estimate) and
  the force loop over a 4 ms horizon in 4 moves: a, k_i, the rate penalty ρ;
- ``valve_2step``: the valve inverted over its relative degree of two, the
  discrete counterpart of backstepping through it: a horizon of 2 samples in
  2 moves, no rate penalty: a, k_i;
- ``valve_terminal``: the force loop that leaves the hydraulic mode to its
  own damping: an 8 ms horizon in 4 moves whose force error counts over its
  last quarter only: a, k_i, ρ.

Tuning, per rate and delay: each structure's free gains by Nelder-Mead (in
log or scaled coordinates, from the project's defaults) with the same budget
of evaluations. One evaluation is the tanh step plus the 2 Hz sine (RMS
errors summed) on three models: the nominal one (the rig file, the data
sheet's 150 Hz valve, the sensor noise) and two corners of the stated
uncertainty, β_e −20 %, friction +30 %, a 200 Hz valve, and β_e +20 %,
friction −30 %, a 100 Hz valve, each with the nominal supply (no dip); the
true rigs of the evaluation are other points inside it. A setting that
diverges or trips on any of them scores 1000 mm. The discrete gain check
(which the controller node applies, through the nominal valve) is reported
for each tuned setting, not used to tune: it is a linearisation at two
operating points, and it refuses gains the simulations run well (the default
PID at 2 and 5 kHz moving at 2 cm/s: the oil column's pair at |z| 1.01–1.03).

Evaluation: the tuned gains on the same 20 random true rigs for every
structure: β_e ±20 %, friction ±30 %, valve 100-200 Hz, sensor noise (1 µm,
10 kPa), a 3 MPa supply dip of 50 ms at 0.3 s. ``valve_known`` is
valve_aware told each draw's true valve (the identified-valve limit). A
run "trips" when it would trip the controller's default interlocks
(|e| > 5 mm, a chamber pressure outside 0..23 MPa) and "diverges" when it
leaves the finite numbers.

    .venv/bin/python benchmarks/fair.py [--budget 30] [--draws 20] [--rates 1000 2000 5000]
        [--out docs/fair] [--workers 2] [--scheduler tcp://host:8786]
    .venv/bin/python benchmarks/fair.py --explain [--out docs/fair]

``--explain`` runs each tuned setting of ``fair.json`` on the nominal model with
one realism item at a time (RMS step / sine [mm], ``explain.md``): what limits it.
``--unmodelled`` does the same with the items the law's model lacks (docs/plant.md),
each alone at a typical value, for the PID and the valve-aware law at one sample of
delay (``unmodelled.md``).

    .venv/bin/python benchmarks/fair.py --unmodelled [--out docs/fair]
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import platform
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from ehydraulic_control.controller.checks import gain_check
from ehydraulic_control.controller.settings import ControllerSettings, InterlockLimits
from ehydraulic_control.controller.settings import make_law as settings_law
from ehydraulic_control.core.integrator import PlantOptions
from ehydraulic_control.core.law_registry import default_pid_gains
from ehydraulic_control.core.laws import Measurement, PIDGains, SettingsError
from ehydraulic_control.core.loop_poles import loop_check
from ehydraulic_control.core.reference import Sine, TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_control.tools.cluster import run_tasks
from ehydraulic_sim.runner import run_closed_loop
from ehydraulic_sim.sensors import SensorOptions
from ehydraulic_sim.simulator import PlantSimulator

RIG = default_rig()
NOMINAL_VALVE_HZ = 150.0
HORIZON_MOVES = 4
FRICTION_GUARD = 2e3
REFS = {"step": (TanhStep(), 0.5, 0.0), "sine": (Sine(amplitude=0.01, frequency=2.0), 1.25, 0.25)}
STRUCTURES = ("pid", "sampled", "valve_aware", "valve_2step", "valve_terminal")
MODEL_BASED = STRUCTURES[1:]
HORIZON_S = {"valve_aware": 4e-3, "valve_terminal": 8e-3}
TERMINAL_SHARE = 0.25
NOISE = {"position_noise_std": 1e-6, "pressure_noise_std": 1e4}
DIP = {"supply_dip_depth": 3e6, "supply_dip_start": 0.3, "supply_dip_duration": 0.05}
LIMITS = InterlockLimits()
PID0 = default_pid_gains(RIG)
AFF_SCALE = 2e-5  # A·s²/m per unit of the tuning coordinate
DP_SCALE = 3e-7   # A/N per unit
K_I_SCALE = 3e6   # N/(m·s) per unit


def settings_for(structure: str, x: np.ndarray, rate: float, delay: int,
                 valve_hz: float = NOMINAL_VALVE_HZ) -> ControllerSettings:
    """The controller settings a tuning point ``x`` stands for (module docstring)."""
    common = {"control_rate": rate, "delay_samples": 0 if structure == "pid" else delay,
              "valve_bandwidth_hz": valve_hz}
    if structure == "pid":
        pid = PIDGains(p=PID0.p * math.exp(x[0]), i=PID0.i * math.exp(x[1]),
                       ff=PID0.ff * (1.0 + x[2]), aff=AFF_SCALE * abs(x[3]),
                       dp=DP_SCALE * abs(x[4]))
        return ControllerSettings(structure="pid", pid=pid, **common)
    gains = cascade_gains(250.0 * math.exp(x[0]), RIG.m_p)
    s = ControllerSettings(structure="io_linearizing", gains=gains, sampled_force_loop=True,
                           k_i=K_I_SCALE * abs(x[1]), friction_slope_max=FRICTION_GUARD,
                           **common)
    if structure == "sampled":  # the paper's ideal valve, in the law and in its check
        return replace(s, valve_bandwidth_hz=0.0)
    if structure == "valve_2step":
        return replace(s, horizon=2, horizon_moves=2, rate_penalty=0.0)
    return replace(s, horizon=max(1, round(HORIZON_S[structure] * rate)),
                   horizon_moves=HORIZON_MOVES, rate_penalty=0.1 * math.exp(x[2]))


def law_for(structure: str, settings: ControllerSettings, rig=RIG):
    """The law of ``settings``; valve_terminal weighs its horizon's last quarter only."""
    law = settings_law(rig, settings)
    if structure == "valve_terminal":
        law.terminal_share = TERMINAL_SHARE
    return law


def verdict(structure: str, settings: ControllerSettings) -> str:
    """The controller's gain check of the tuned law (through its nominal valve)."""
    if structure != "valve_terminal":
        return gain_check(RIG, settings) or "accepted"
    poles = loop_check(lambda r: law_for(structure, settings, r), RIG, settings.control_rate,
                       settings.delay_samples,
                       valve=(settings.valve_bandwidth_hz, settings.valve_damping))
    return poles.problem or "accepted"


def start(structure: str) -> np.ndarray:
    """The tuning's start: the project's defaults (a = 250, no k_i, ρ = 0.1)."""
    return {"pid": np.zeros(5), "sampled": np.zeros(2), "valve_aware": np.zeros(3),
            "valve_2step": np.zeros(2), "valve_terminal": np.zeros(3)}[structure]


def run_case(structure: str, settings: ControllerSettings, ref_name: str,
             options: PlantOptions, sensors: SensorOptions) -> dict[str, float]:
    """One closed-loop run: RMS and max |e| [mm], tripped, diverged."""
    ref, duration, skip = REFS[ref_name]
    try:
        r = run_closed_loop(law_for(structure, settings), ref, RIG, duration=duration,
                            control_rate=settings.control_rate, options=options,
                            sensor_options=sensors)
    except (ValueError, FloatingPointError, ZeroDivisionError):
        return DIVERGED
    return judged(r, skip)


DIVERGED = {"rms_mm": math.inf, "max_mm": math.inf, "tripped": True, "diverged": True}


def judged(r, skip: float) -> dict[str, float]:
    """A run's RMS and max |e| [mm] from ``skip`` [s] on, and whether it tripped (the
    controller's default tracking and pressure interlocks) or diverged."""
    if not (np.all(np.isfinite(r.x_p)) and np.all(np.isfinite(r.p_b))):
        return DIVERGED
    e = r.x_p - r.x_d
    sel = r.t >= skip
    tripped = bool(np.max(np.abs(e)) > LIMITS.tracking_error_max
                   or min(r.p_b.min(), r.p_t.min()) < LIMITS.pressure_min
                   or max(r.p_b.max(), r.p_t.max()) > LIMITS.pressure_max)
    return {"rms_mm": float(np.sqrt(np.mean(e[sel] ** 2)) * 1e3),
            "max_mm": float(np.max(np.abs(e[sel])) * 1e3), "tripped": tripped,
            "diverged": False}


TUNING_MODELS = (  # the nominal model and two corners of the uncertainty (docstring)
    {"valve_bandwidth_hz": NOMINAL_VALVE_HZ},
    {"valve_bandwidth_hz": 200.0, "beta_e_scale": 0.8, "friction_scale": 1.3},
    {"valve_bandwidth_hz": 100.0, "beta_e_scale": 1.2, "friction_scale": 0.7},
)
PENALTY_MM = 1000.0


def nominal_score(structure: str, x: np.ndarray, rate: float, delay: int) -> float:
    """The tuning objective: step + sine RMS [mm] summed over the tuning models;
    ``PENALTY_MM`` when the settings are invalid, diverge or trip."""
    try:
        s = settings_for(structure, x, rate, delay)
    except SettingsError:
        return PENALTY_MM
    sensors = SensorOptions(delay_samples=delay, seed=1, **NOISE)
    total = 0.0
    for model in TUNING_MODELS:
        for ref in REFS:
            out = run_case(structure, s, ref, PlantOptions(**model), sensors)
            if out["diverged"] or out["tripped"]:
                return PENALTY_MM
            total += out["rms_mm"]
    return total


def tune(structure: str, rate: float, delay: int, budget: int) -> dict[str, object]:
    """Nelder-Mead over the structure's coordinates, ``budget`` evaluations."""
    x0 = start(structure)
    simplex = np.vstack([x0] + [x0 + 0.5 * np.eye(x0.size)[k] for k in range(x0.size)])
    seen: list[float] = []

    def f(x: np.ndarray) -> float:
        if len(seen) >= budget:  # the budget is a hard limit on simulations
            return 2.0 * PENALTY_MM
        value = nominal_score(structure, x, rate, delay)
        seen.append(value)
        return value

    t0 = time.perf_counter()
    res = minimize(f, x0, method="Nelder-Mead",
                   options={"maxfev": budget, "initial_simplex": simplex, "xatol": 1e-3,
                            "fatol": 1e-6})
    best = float(res.fun)
    settings = settings_for(structure, res.x, rate, delay)
    return {"x": [float(v) for v in res.x], "tuning_mm": best if best < PENALTY_MM else math.inf,
            "evaluations": len(seen), "failed": int(sum(v >= PENALTY_MM for v in seen)),
            "seconds": time.perf_counter() - t0, "settings": describe(settings),
            "gain_check": verdict(structure, settings)}


def describe(s: ControllerSettings) -> dict[str, float]:
    if s.structure == "pid":
        return {k: float(getattr(s.pid, k)) for k in ("p", "i", "ff", "aff", "dp")}
    out = {"a": float(s.gains.k_o), "k_i": s.k_i}
    if s.horizon:
        out |= {"horizon": s.horizon, "horizon_moves": s.horizon_moves,
                "rate_penalty": s.rate_penalty}
    return out


def law_cost_us(structure: str, settings: ControllerSettings, cycles: int = 400) -> float:
    """Median time of one law update [µs] on the nominal plant, tracking the sine."""
    law = law_for(structure, settings)
    dt = 1.0 / settings.control_rate
    sim = PlantSimulator(RIG, dt, options=PlantOptions(valve_bandwidth_hz=NOMINAL_VALVE_HZ))
    ref = REFS["sine"][0]
    times = []
    for k in range(cycles):
        x = sim.state
        m = Measurement(x[0], x[1], x[2], x[3], RIG.p_S, RIG.p_R)
        t0 = time.perf_counter()
        i_v = law.update(ref(k * dt), m).i_v
        times.append(time.perf_counter() - t0)
        sim.step(float(i_v))
    return float(np.median(times[cycles // 4:]) * 1e6)


def draw(k: int) -> dict[str, float]:
    """True rig ``k`` of the evaluation (the same for every structure and case)."""
    rng = np.random.default_rng(2026_1217 + k)
    return {"beta_e_scale": float(rng.uniform(0.8, 1.2)),
            "friction_scale": float(rng.uniform(0.7, 1.3)),
            "valve_bandwidth_hz": float(rng.uniform(100.0, 200.0))}


def evaluate(structure: str, x: list[float], rate: float, delay: int, k: int
             ) -> dict[str, dict[str, float]]:
    """Tuned gains ``x`` on true rig ``k``, both references."""
    truth = draw(k)
    options = PlantOptions(valve_damping=0.7, **truth, **DIP)
    sensors = SensorOptions(delay_samples=delay, seed=100 + k, **NOISE)
    name = "valve_aware" if structure == "valve_known" else structure
    valve = truth["valve_bandwidth_hz"] if structure == "valve_known" else NOMINAL_VALVE_HZ
    s = settings_for(name, np.array(x), rate, delay, valve)
    return {ref: run_case(name, s, ref, options, sensors) for ref in REFS}


def summary(runs: list[dict[str, dict[str, float]]]) -> dict[str, object]:
    out: dict[str, object] = {}
    for ref in REFS:
        rms = np.array([r[ref]["rms_mm"] for r in runs])
        out[ref] = {"median_mm": float(np.median(rms)), "worst_mm": float(np.max(rms)),
                    "tripped": int(sum(r[ref]["tripped"] for r in runs)),
                    "diverged": int(sum(r[ref]["diverged"] for r in runs))}
    return out


def table(rows: list[dict]) -> str:
    lines = ["| rate | delay | structure | step median / worst [mm] | sine median / worst [mm] "
             "| runs tripped | tuned | gain check |", "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        for name, res in row["structures"].items():
            tuning = row["tuning"].get(name, row["tuning"]["valve_aware"])
            trips = sum(res[ref]["tripped"] for ref in REFS)
            check = (tuning["gain_check"].split(f" at {row['rate_hz']:g} Hz with")[0]
                     if name != "valve_known" else "—")
            lines.append(
                f"| {row['rate_hz'] / 1000:g} kHz | {row['delay']} | {name} | "
                f"{res['step']['median_mm']:.4f} / {res['step']['worst_mm']:.4f} | "
                f"{res['sine']['median_mm']:.4f} / {res['sine']['worst_mm']:.4f} | {trips} | "
                + ", ".join(f"{k} {v:.3g}" for k, v in tuning["settings"].items())
                + f" | {check} |")
    lines += ["", "| rate | delay | best model-based / best PID, step | sine | "
              "model-based worst / median, step | sine | one update [µs]: "
              + ", ".join(STRUCTURES) + " |", "|---|---|---|---|---|---|---|"]
    for row in rows:
        r = row["ratios"]
        lines.append(f"| {row['rate_hz'] / 1000:g} kHz | {row['delay']} | "
                     f"{r['step']:.3f} ({r['best_step']}) | {r['sine']:.3f} ({r['best_sine']}) | "
                     f"{r['spread_step']:.2f} | {r['spread_sine']:.2f} | "
                     + ", ".join(f"{row['update_us'][n]:.0f}" for n in STRUCTURES) + " |")
    return "\n".join(lines) + "\n"


EXPLAIN = {  # one realism item at a time on the nominal model (--explain)
    "nominal, no noise": ({}, False),
    "sensor noise": ({}, True),
    "supply dip": (DIP, False),
    "β_e −20 %": ({"beta_e_scale": 0.8}, False),
    "β_e +20 %": ({"beta_e_scale": 1.2}, False),
    "friction +30 %": ({"friction_scale": 1.3}, False),
    "friction −30 %": ({"friction_scale": 0.7}, False),
    "valve 100 Hz": ({"valve_bandwidth_hz": 100.0}, False),
    "valve 200 Hz": ({"valve_bandwidth_hz": 200.0}, False),
}


UNMODELLED = {  # what the law's model lacks, one at a time, typical values (docs/plant.md)
    "none": ({}, {}),
    "load 5 kg, 150 Hz": ({"load_mass": 5.0, "load_frequency_hz": 150.0,
                           "load_damping_ratio": 0.03}, {}),
    "load 20 kg, 80 Hz": ({"load_mass": 20.0, "load_frequency_hz": 80.0,
                           "load_damping_ratio": 0.03}, {}),
    "overlap 3 %": ({"valve_lap_ratio": 0.03}, {}),
    "underlap 3 %": ({"valve_lap_ratio": -0.03}, {}),
    "hysteresis 3 %": ({"valve_hysteresis_ratio": 0.03}, {}),
    "threshold 0.5 %": ({"valve_threshold_ratio": 0.005}, {}),
    "spool stop at rated flow": ({"valve_saturation_ratio": 1.0}, {}),
    "hoses 2 × 0.1 L": ({"line_volume_b": 1e-4, "line_volume_t": 1e-4}, {}),
    "accumulator 0.5 L, pump 30 L/min": ({"accumulator_gas_volume": 5e-4,
                                          "pump_flow": 5e-4}, {}),
    "oil +20 K (τ 1 s)": ({"oil_temperature_rise": 20.0, "oil_warm_up_time": 1.0}, {}),
    "position 1 µm, 0.02 % linearity": ({}, {"position_resolution": 1e-6,
                                             "position_nonlinearity": 2e-4}),
    "pressure 0.1 MPa, 0.5 %": ({}, {"pressure_offset_b": 1e5, "pressure_offset_t": -1e5,
                                     "pressure_gain_error_b": 0.005,
                                     "pressure_gain_error_t": -0.005}),
}
UNMODELLED_STRUCTURES = ("pid", "valve_aware")


def explain(structure: str, x: list[float], rate: float, delay: int, item: str
            ) -> dict[str, float]:
    """RMS [mm] of the tuned ``structure`` with one realism ``item`` (``EXPLAIN``)."""
    return {ref: out["rms_mm"] for ref, out in one_item(structure, x, rate, delay,
                                                        item).items()}


def one_item(structure: str, x: list[float], rate: float, delay: int, item: str
             ) -> dict[str, dict[str, float]]:
    """run_case of the tuned ``structure`` on the nominal model with one item of
    ``EXPLAIN`` or ``UNMODELLED``, both references."""
    if item in EXPLAIN:
        extra, noisy = EXPLAIN[item]
        sensor_extra = NOISE if noisy else {}
    else:
        extra, sensor_extra = UNMODELLED[item]
    options = PlantOptions(**({"valve_bandwidth_hz": NOMINAL_VALVE_HZ} | extra))
    sensors = SensorOptions(delay_samples=delay, seed=1, **sensor_extra)
    s = settings_for(structure, np.array(x), rate, delay)
    return {ref: run_case(structure, s, ref, options, sensors) for ref in REFS}


def unmodelled_table(path: Path, workers: int, scheduler: str | None
                     ) -> tuple[str, list[dict[str, object]]]:
    """The PID and the valve-aware law, tuned (``fair.json``, one sample of delay), with
    each item the law's model lacks alone (``--unmodelled``): the table, the rows."""
    rows = [r for r in json.loads((path / "fair.json").read_text())["rows"]
            if r["delay"] == 1]
    tasks = [(n, row["tuning"][n]["x"], row["rate_hz"], row["delay"], item)
             for row in rows for n in UNMODELLED_STRUCTURES for item in UNMODELLED]
    done, _ = run_tasks(one_item, tasks, workers, scheduler)
    out = {(t[0], t[2], t[4]): r for t, r in zip(tasks, done, strict=True)}

    def cell(run: dict[str, float]) -> str:  # † the run would trip the interlocks
        return f"{run['rms_mm']:.4f}" + (" †" if run["tripped"] else "")

    lines = ["| item (alone) | " + " | ".join(
        f"{row['rate_hz'] / 1000:g} kHz + 1: PID / valve-aware, step [mm] | sine [mm]"
        for row in rows) + " |", "|---|" + "---|---|" * len(rows)]
    results = []
    for item in UNMODELLED:
        cells = []
        for row in rows:
            pid, law = (out[(n, row["rate_hz"], item)] for n in UNMODELLED_STRUCTURES)
            cells += [f"{cell(pid['step'])} / {cell(law['step'])}",
                      f"{cell(pid['sine'])} / {cell(law['sine'])}"]
            results.append({"item": item, "rate_hz": row["rate_hz"], "pid": pid,
                            "valve_aware": law})
        lines.append(f"| {item} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n", results


def explain_table(path: Path, workers: int, scheduler: str | None) -> str:
    """What limits each tuned structure: one realism item at a time (``--explain``)."""
    rows = json.loads((path / "fair.json").read_text())["rows"]
    tasks = [(n, row["tuning"][n]["x"], row["rate_hz"], row["delay"], item)
             for row in rows for n in STRUCTURES for item in EXPLAIN]
    done, _ = run_tasks(explain, tasks, workers, scheduler)
    out = {(t[0], t[2], t[3], t[4]): r for t, r in zip(tasks, done, strict=True)}
    lines = ["| rate | delay | structure | " + " | ".join(EXPLAIN) + " |",
             "|---|---|---|" + "---|" * len(EXPLAIN)]
    for row in rows:
        for n in STRUCTURES:
            key = (n, row["rate_hz"], row["delay"])
            lines.append(f"| {row['rate_hz'] / 1000:g} kHz | {row['delay']} | {n} | " + " | ".join(
                f"{out[(*key, item)]['step']:.4f} / {out[(*key, item)]['sine']:.4f}"
                for item in EXPLAIN) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=int, default=30, help="evaluations per tuning")
    parser.add_argument("--draws", type=int, default=20, help="random true rigs")
    parser.add_argument("--rates", type=float, nargs="+", default=[1000.0, 2000.0, 5000.0])
    parser.add_argument("--delays", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--out", type=Path, default=Path("docs/fair"))
    parser.add_argument("--workers", type=int, default=2, help="local Dask workers")
    parser.add_argument("--scheduler", help="a Dask scheduler, e.g. tcp://host:8786")
    parser.add_argument("--explain", action="store_true",
                        help="instead: the tuned settings in --out/fair.json with one "
                        "realism item at a time (--out/explain.md)")
    parser.add_argument("--unmodelled", action="store_true",
                        help="instead: the tuned PID and valve-aware law of --out/fair.json "
                        "with each item the law's model lacks (--out/unmodelled.md)")
    args = parser.parse_args()
    if args.unmodelled:
        text, results = unmodelled_table(args.out, args.workers, args.scheduler)
        (args.out / "unmodelled.md").write_text(text)
        print(json.dumps({"table": str(args.out / "unmodelled.md"), "runs": results},
                         default=float))
        return
    if args.explain:
        text = explain_table(args.out, args.workers, args.scheduler)
        (args.out / "explain.md").write_text(text)
        print(text)
        return
    t0 = time.perf_counter()
    cases = list(itertools.product(args.rates, args.delays))
    jobs = [(n, rate, d, args.budget) for rate, d in cases for n in STRUCTURES]
    tuned_list, workers = run_tasks(tune, jobs, args.workers, args.scheduler)
    tuned = {(n, rate, d): t for (n, rate, d, _), t in zip(jobs, tuned_list, strict=True)}
    evals = [(n, tuned[("valve_aware" if n == "valve_known" else n, rate, d)]["x"], rate, d, k)
             for rate, d in cases for n in (*STRUCTURES, "valve_known")
             for k in range(args.draws)]
    done, _ = run_tasks(evaluate, evals, args.workers, args.scheduler)
    by_case: dict[tuple, list] = {}
    for (n, _, rate, d, _), out in zip(evals, done, strict=True):
        by_case.setdefault((n, rate, d), []).append(out)
    rows = []
    for rate, d in cases:
        res = {n: summary(by_case[(n, rate, d)]) for n in (*STRUCTURES, "valve_known")}
        ratios: dict[str, object] = {}
        for ref in REFS:
            best = min(MODEL_BASED, key=lambda n, ref=ref: res[n][ref]["median_mm"])
            ratios[ref] = res[best][ref]["median_mm"] / res["pid"][ref]["median_mm"]
            ratios[f"best_{ref}"] = best
            ratios[f"spread_{ref}"] = res[best][ref]["worst_mm"] / res[best][ref]["median_mm"]
        # the law's own cost per cycle, measured here after the cluster's work (quiet)
        cost = {n: law_cost_us(n, settings_for(n, np.array(tuned[(n, rate, d)]["x"]), rate,
                                               d)) for n in STRUCTURES}
        rows.append({"rate_hz": rate, "delay": d, "structures": res, "ratios": ratios,
                     "tuning": {n: tuned[(n, rate, d)] for n in STRUCTURES},
                     "update_us": cost})
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.platform(), "budget": args.budget, "draws": args.draws,
            "workers": workers, "seconds": time.perf_counter() - t0,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    (args.out / "fair.json").write_text(json.dumps(meta | {"rows": rows}, indent=1,
                                                   default=float))
    (args.out / "table.md").write_text(table(rows))
    print(json.dumps(meta | {"ratios": [{"rate_hz": r["rate_hz"], "delay": r["delay"],
                                         **r["ratios"]} for r in rows]}, default=float))


if __name__ == "__main__":
    main()
