"""Identification against hidden truth: accuracy, coverage, speed, and what it buys.

``--draws`` true rigs drawn around the packaged one (β_e ±25 %, C_v ±20 % per land,
friction ±40 %, a valve of 80–300 Hz with damping 0.5–0.9, 0–2 samples of sensor
delay: ``ehydraulic_sim.commissioning.draw_rig``), each recorded on an excitation
run with the PID through the offline runner, sensor noise on (1 µm, 10 kPa) and
16-bit inputs, then identified from what the law saw. Reported per parameter:
the share of draws within the issue's accuracy (β_e and each C_v 3 %, F_c, F_s,
σ 10 %, the valve's bandwidth 10 %, the delay exact), the largest error, and the
share whose standard error covers the error (|error| ≤ 3σ). Speed: the time of
one identification of a 20 s run (and of each draw). Tracking: on ``--tracking``
of the draws, the sampled near-IO law as the controller node runs it (poles
−250, the sampled force loop, the predictor over ``delay_samples``; the node has
no valve model) tracking the 2 Hz, 10 mm sine on the true rig, built from the
nominal rig (delay 0), from the identified rig and delay, and from the truth; the
ratio identified/truth (target ≤ 1.5). The draws run as Dask tasks.

    .venv/bin/python benchmarks/identify.py [--draws 20] [--tracking 5] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ehydraulic_control.core.identification import identify
from ehydraulic_control.core.integrator import PlantOptions
from ehydraulic_control.core.metrics import tracking_metrics
from ehydraulic_control.core.reference import Excitation, Sine
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.sample_rate import SampledController
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_control.tools.cluster import run_tasks
from ehydraulic_sim.commissioning import TrueRig, draw_rig, record_excitation
from ehydraulic_sim.runner import run_closed_loop
from ehydraulic_sim.sensors import SensorOptions

NOMINAL = default_rig()
WITHIN = {"beta_e": 0.03, "C_v1": 0.03, "C_v2": 0.03, "C_v3": 0.03, "C_v4": 0.03,
          "F_c": 0.10, "F_s": 0.10, "sigma": 0.10, "valve_bandwidth_hz": 0.10,
          "valve_damping": None, "C_L": None, "v_s": None}


def _sine_rms(true: TrueRig, rig, valve_hz: float, valve_damping: float, delay: int,
              seed: int) -> float:
    """RMS error [m] of the sampled near-IO law built from ``rig`` on the true plant."""
    dt = 1e-3
    law = SampledController(rig, cascade_gains(250.0, rig.m_p), dt,
                            structure="io_linearizing", delay=delay, sampled=True,
                            valve_bandwidth_hz=valve_hz, valve_damping=valve_damping)
    sensors = SensorOptions(position_noise_std=1e-6, pressure_noise_std=1e4, adc_bits=16,
                            delay_samples=true.delay_samples, seed=seed)
    options = PlantOptions(valve_bandwidth_hz=true.valve_bandwidth_hz,
                           valve_damping=true.valve_damping)
    try:
        result = run_closed_loop(law, Sine(amplitude=0.01, frequency=2.0), true.rig,
                                 duration=1.25, control_rate=1000.0, options=options,
                                 sensor_options=sensors)
    except (ValueError, FloatingPointError):
        return math.inf
    keep = result.t >= 0.25
    m = tracking_metrics(result.x_d[keep], result.x_p[keep])
    return m.rms_error if math.isfinite(m.rms_error) else math.inf


def one_draw(seed: int, tracking: bool) -> dict[str, object]:
    true = draw_rig(NOMINAL, seed)
    rec, _ = record_excitation(true, NOMINAL, seed=seed)
    t0 = time.perf_counter()
    found = identify(rec, NOMINAL)
    seconds = time.perf_counter() - t0
    truth = true.truth()
    out: dict[str, object] = {
        "seed": seed, "run_s": len(rec.x_p) * rec.dt, "identify_s": seconds,
        "delay_true": true.delay_samples, "delay_found": found.delay_samples,
        "errors": {k: (e.value - truth[k]) / truth[k] if truth[k] else e.value
                   for k, e in found.estimates.items()},
        "z": {k: (e.value - truth[k]) / e.std_error if e.std_error > 0 else math.nan
              for k, e in found.estimates.items()},
        "warnings": found.warnings}
    if tracking:
        # the law as the controller node runs it: the rig file and delay_samples (the
        # node's sampled law has no valve model)
        out["sine_rms_mm"] = {
            "nominal": 1e3 * _sine_rms(true, NOMINAL, 0.0, 0.7, 0, seed),
            "identified": 1e3 * _sine_rms(true, found.rig, 0.0, 0.7, found.delay_samples,
                                          seed),
            "truth": 1e3 * _sine_rms(true, true.rig, 0.0, 0.7, true.delay_samples, seed)}
    return out


def twenty_seconds() -> dict[str, float]:
    """The speed target's case: one identification of a 20 s excitation run at 1 kHz."""
    reference = Excitation(seconds=6.0, ramp_velocity=0.003, ramp_travel=0.006, hold=0.3)
    true = draw_rig(NOMINAL, 1)
    rec, _ = record_excitation(true, NOMINAL, reference=reference, seed=1)
    identify(rec, NOMINAL)  # compiled once
    t0 = time.perf_counter()
    identify(rec, NOMINAL)
    return {"run_s": len(rec.x_p) * rec.dt, "identify_s": time.perf_counter() - t0}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=20)
    parser.add_argument("--tracking", type=int, default=5,
                        help="of the draws, this many also run the tracking comparison")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scheduler", help="tcp://host:8786 (default: a local cluster)")
    args = parser.parse_args()
    speed = twenty_seconds()
    print(f"20 s run: {speed}", file=sys.stderr)
    if args.draws < 1:  # the speed case alone
        print(json.dumps({"draws": 0, "twenty_second_run": speed}, indent=1))
        return 0
    tasks = [(seed, seed <= args.tracking) for seed in range(1, args.draws + 1)]
    draws, workers = run_tasks(one_draw, tasks, args.workers, args.scheduler)
    summary: dict[str, object] = {"draws": len(draws), "workers": workers,
                                  "twenty_second_run": speed}
    params = {}
    for name, share in WITHIN.items():
        errors = np.array([d["errors"][name] for d in draws])
        z = np.array([d["z"][name] for d in draws])
        params[name] = {
            "max_abs_error": float(np.max(np.abs(errors))),
            "within_target": None if share is None else
            float(np.mean(np.abs(errors) <= share)),
            "covered_3_sigma": float(np.mean(np.abs(z) <= 3.0))}
    summary["parameters"] = params
    summary["delay_exact"] = float(np.mean([d["delay_found"] == d["delay_true"]
                                            for d in draws]))
    summary["identify_s"] = {"median": float(np.median([d["identify_s"] for d in draws])),
                             "max": float(np.max([d["identify_s"] for d in draws])),
                             "run_s": float(np.median([d["run_s"] for d in draws]))}
    tracked = [d for d in draws if "sine_rms_mm" in d]
    summary["tracking_sine_rms_mm"] = [d["sine_rms_mm"] | {"seed": d["seed"]}
                                       for d in tracked]
    summary["identified_over_truth"] = [d["sine_rms_mm"]["identified"]
                                        / d["sine_rms_mm"]["truth"] for d in tracked]
    summary["warnings"] = {d["seed"]: d["warnings"] for d in draws if d["warnings"]}
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
