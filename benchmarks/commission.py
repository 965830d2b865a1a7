"""Commission, then control: the valve-aware law on what it knows of the rig, against the PID.

On held-out true rigs whose every parameter is off nominal and which have dynamics
the law's model lacks, the law at its published tuned point (``docs/fair/fair.json``,
1 kHz, one sample of delay) is given one of three levels of information, side by side:

- ``nominal``: the rig file and the data sheet's 150 Hz valve, one sample of delay;
- ``commissioned``: the rig, valve and delay that ``identify`` returns from an excitation
  run on that true rig (``commissioning.record_excitation``: the PID on the excitation
  reference, 16-bit readings with noise, the unmodelled items on), as a rig engineer
  would commission it; a valve it finds at or past the loop's Nyquist rate is one the
  run could not see, and the law keeps the data sheet's;
- ``truth``, for reference only: the true rig, valve and delay (the unmodelled items
  still unknown to it).

The PID runs at its tuned point (the same file) and needs no model. No rig has a
velocity channel: every law estimates it as the controller does
(``ControllerSettings.make_velocity_estimator``). The gains by Eq. (36) follow the
moving mass the law is told (nominal and identified: the rig file's).

Each true rig, from its seed (``HELD_OUT``, fixed once: never used while tuning the
laws or writing this benchmark):

- the identification's spreads (``commissioning.draw_rig``: β_e ±25 %, C_v ±20 % per
  land, friction ±40 %, a valve of 80–300 Hz with damping 0.5–0.9, 0–2 samples of
  sensor delay) and the tolerances ``identify`` does not estimate: moving mass ±10 %,
  areas ±2 %, v_s ±30 %, leakage C_L ×0.5–2, current offset ±1 % of rated;
- what the law's model lacks (docs/plant.md), drawn per rig: a load of 2–20 kg on a
  mode of 80–200 Hz (every other rig), a spool lap of −2…+2 % and hysteresis of
  0–2 % of rated current, hoses of 0–0.1 L per side, the oil 0–15 K warmer over the
  run (τ 1 s), pressure transducers off by ±0.1 MPa and ±0.5 %.

Judged as ``fair.py`` judges (its ``REFS`` and trip rule): the tanh step's and the 2 Hz
sine's RMS error, per level the median and worst over the rigs and the ratio of the
law's median to the PID's.

    .venv/bin/python benchmarks/commission.py [--rigs 20] [--workers 2] [--delay-known]
    .venv/bin/python benchmarks/commission.py --ablate SEED
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent), str(HERE)]  # the working tree's package, and fair.py

from fair import DIVERGED, REFS, RIG, judged, law_for, settings_for  # noqa: E402

from ehydraulic_control.core.identification import identify  # noqa: E402
from ehydraulic_control.core.integrator import PlantOptions  # noqa: E402
from ehydraulic_control.core.tuning import cascade_gains  # noqa: E402
from ehydraulic_control.tools.cluster import run_tasks  # noqa: E402
from ehydraulic_sim.commissioning import draw_rig, record_excitation  # noqa: E402
from ehydraulic_sim.runner import run_closed_loop  # noqa: E402
from ehydraulic_sim.sensors import SensorOptions  # noqa: E402

RATE, DELAY = 1000.0, 1
HELD_OUT = tuple(range(9_001, 9_041))  # the held-out rigs' seeds (module docstring)
LEVELS = ("nominal", "commissioned", "truth")
NOISE = {"position_noise_std": 1e-6, "pressure_noise_std": 1e4}


def true_rig(seed: int):
    """The drawn rig, its valve and delay (``draw_rig``), with the tolerances and the
    unmodelled items of the module docstring: (TrueRig, plant options, sensor options)."""
    true = draw_rig(RIG, seed)
    rng = np.random.default_rng(seed + 7_000_000)
    r = true.rig
    rig = r.replace(m_p=r.m_p * rng.uniform(0.9, 1.1), A_b=r.A_b * rng.uniform(0.98, 1.02),
                    A_t=r.A_t * rng.uniform(0.98, 1.02), v_s=r.v_s * rng.uniform(0.7, 1.3),
                    C_L=r.C_L * math.exp(rng.uniform(math.log(0.5), math.log(2.0))),
                    i_v_off=r.i_v_off + 0.01 * r.i_rated * rng.uniform(-1.0, 1.0))
    plant = {"valve_lap_ratio": float(rng.uniform(-0.02, 0.02)),
             "valve_hysteresis_ratio": float(rng.uniform(0.0, 0.02)),
             "line_volume_b": float(rng.uniform(0.0, 1e-4)),
             "line_volume_t": float(rng.uniform(0.0, 1e-4)),
             "oil_temperature_rise": float(rng.uniform(0.0, 15.0)), "oil_warm_up_time": 1.0}
    if seed % 2 == 0:
        plant |= {"load_mass": float(rng.uniform(2.0, 20.0)),
                  "load_frequency_hz": float(rng.uniform(80.0, 200.0)),
                  "load_damping_ratio": 0.03}
    sensors = {"pressure_offset_b": float(rng.uniform(-1e5, 1e5)),
               "pressure_offset_t": float(rng.uniform(-1e5, 1e5)),
               "pressure_gain_error_b": float(rng.uniform(-0.005, 0.005)),
               "pressure_gain_error_t": float(rng.uniform(-0.005, 0.005))}
    return replace(true, rig=rig), plant, sensors


def run(structure: str, settings, law_rig, true, plant: dict, sensors: dict, ref_name: str,
        seed: int) -> dict[str, float]:
    """One closed-loop run on the true rig: RMS and max |e| [mm], tripped, diverged."""
    ref, duration, skip = REFS[ref_name]
    options = PlantOptions(valve_bandwidth_hz=true.valve_bandwidth_hz,
                           valve_damping=true.valve_damping, **plant)
    sensor_options = SensorOptions(delay_samples=true.delay_samples, seed=seed, **NOISE,
                                   **sensors)
    try:
        r = run_closed_loop(law_for(structure, settings, law_rig), ref, true.rig,
                            duration=duration, control_rate=RATE, options=options,
                            sensor_options=sensor_options,
                            velocity_estimator=settings.make_velocity_estimator(law_rig))
    except (ValueError, FloatingPointError, ZeroDivisionError):
        return DIVERGED
    return judged(r, skip)


#: the unmodelled items by name, each the plant and sensor options it sets (--ablate)
ITEMS = {"load mode": ("load_mass", "load_frequency_hz", "load_damping_ratio"),
         "spool lap": ("valve_lap_ratio",), "hysteresis": ("valve_hysteresis_ratio",),
         "hoses": ("line_volume_b", "line_volume_t"),
         "oil warming": ("oil_temperature_rise", "oil_warm_up_time"),
         "pressure transducers": ("pressure_offset_b", "pressure_offset_t",
                                  "pressure_gain_error_b", "pressure_gain_error_t")}


def one_rig(seed: int, tuned: dict, without: tuple[str, ...] = (),
            delay_known: bool = False) -> dict[str, object]:
    """Commission true rig ``seed``, then run the PID and the law at each level;
    ``without``: the unmodelled items (``ITEMS``) left off; ``delay_known``: identify is
    given the true sensor delay instead of choosing one."""
    true, plant, sensors = true_rig(seed)
    off = {key for item in without for key in ITEMS[item]}
    plant = {k: v for k, v in plant.items() if k not in off}
    sensors = {k: v for k, v in sensors.items() if k not in off}
    t0 = time.monotonic()
    rec, _ = record_excitation(true, RIG, rate=RATE, seed=seed, plant=plant, sensors=sensors)
    found = identify(rec, RIG, delays=[true.delay_samples] if delay_known else range(4))
    identify_s = time.monotonic() - t0
    pid = settings_for("pid", np.array(tuned["pid"]), RATE, DELAY)
    law = settings_for("valve_aware", np.array(tuned["valve_aware"]), RATE, DELAY)
    a = law.gains.k_o

    def told(rig, valve_hz: float, damping: float, delay: int):
        return replace(law, gains=cascade_gains(a, rig.m_p), valve_bandwidth_hz=valve_hz,
                       valve_damping=damping, delay_samples=delay)

    # a valve identified at or past the loop's Nyquist rate is one the run could not see
    # (the law refuses it): the rig engineer keeps the data sheet's
    seen = found.valve_bandwidth_hz < 0.5 * RATE
    valve = (found.valve_bandwidth_hz, found.valve_damping) if seen else \
        (law.valve_bandwidth_hz, law.valve_damping)
    levels = {"nominal": (RIG, law),
              "commissioned": (found.rig, told(found.rig, *valve, found.delay_samples)),
              "truth": (true.rig, told(true.rig, true.valve_bandwidth_hz, true.valve_damping,
                                       true.delay_samples))}
    out: dict[str, object] = {"seed": seed, "without": list(without),
                              "identify_s": identify_s,
                              "delay": {"true": true.delay_samples,
                                        "identified": found.delay_samples},
                              "load": "load_mass" in plant,
                              "valve_hz": {"true": true.valve_bandwidth_hz,
                                           "identified": found.valve_bandwidth_hz,
                                           "kept_data_sheet": not seen}}
    out["pid"] = {ref: run("pid", pid, RIG, true, plant, sensors, ref, seed) for ref in REFS}
    for level, (rig, settings) in levels.items():
        out[level] = {ref: run("valve_aware", settings, rig, true, plant, sensors, ref, seed)
                      for ref in REFS}
    return out


def summary(rows: list[dict]) -> dict[str, object]:
    out: dict[str, object] = {}
    for who in ("pid", *LEVELS):
        out[who] = {}
        for ref in REFS:
            rms = np.array([r[who][ref]["rms_mm"] for r in rows])
            out[who][ref] = {"median_mm": float(np.median(rms)), "worst_mm": float(rms.max()),
                             "worst_over_median": float(rms.max() / np.median(rms)),
                             "tripped": int(sum(r[who][ref]["tripped"] for r in rows))}
    out["law_over_pid"] = {level: {ref: out[level][ref]["median_mm"] /
                                   out["pid"][ref]["median_mm"] for ref in REFS}
                           for level in LEVELS}
    return out


def table(s: dict) -> str:
    lines = ["| median RMS e [mm] (worst), trips | step | 2 Hz sine | law / PID (step, sine) |",
             "|---|---|---|---|"]
    for who in ("pid", *LEVELS):
        cells = [f"{s[who][ref]['median_mm']:.4f} ({s[who][ref]['worst_mm']:.4f}), "
                 f"{s[who][ref]['tripped']}" for ref in REFS]
        ratio = "—" if who == "pid" else ", ".join(
            f"{s['law_over_pid'][who][ref]:.2f}" for ref in REFS)
        name = "PID (tuned)" if who == "pid" else f"valve-aware, {who}"
        lines.append(f"| {name} | {cells[0]} | {cells[1]} | {ratio} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rigs", type=int, default=20, help="held-out rigs (at most "
                        f"{len(HELD_OUT)})")
    parser.add_argument("--workers", type=int, default=2, help="local Dask workers")
    parser.add_argument("--scheduler", help="a Dask scheduler, e.g. tcp://host:8786")
    parser.add_argument("--delay-known", action="store_true",
                        help="identify is given each rig's true sensor delay")
    parser.add_argument("--ablate", type=int, metavar="SEED",
                        help="one rig instead: commissioned with all its unmodelled items, "
                        "with none, and without each in turn (what misleads identify)")
    args = parser.parse_args()
    if not 1 <= args.rigs <= len(HELD_OUT):
        parser.error(f"--rigs {args.rigs}: 1..{len(HELD_OUT)}")
    fair = json.loads((HERE.parent / "docs" / "fair" / "fair.json").read_text())
    row = next(r for r in fair["rows"] if r["rate_hz"] == RATE and r["delay"] == DELAY)
    tuned = {k: row["tuning"][k]["x"] for k in ("pid", "valve_aware")}
    t0 = time.monotonic()
    if args.ablate is not None:
        cases = [(), tuple(ITEMS), *((item,) for item in ITEMS)]
        rows, workers = run_tasks(one_rig, [(args.ablate, tuned, c) for c in cases],
                                  args.workers, args.scheduler)
        print(json.dumps({"machine": platform.platform(), "seed": args.ablate,
                          "workers": workers, "seconds": time.monotonic() - t0,
                          "runs": rows}))
        return
    rows, workers = run_tasks(one_rig, [(seed, tuned, (), args.delay_known)
                                        for seed in HELD_OUT[:args.rigs]],
                              args.workers, args.scheduler)
    s = summary(rows)
    print(table(s), file=sys.stderr)
    print(json.dumps({"machine": platform.platform(), "rate_hz": RATE, "delay": DELAY,
                      "rigs": args.rigs, "delay_known": args.delay_known, "workers": workers,
                      "seconds": time.monotonic() - t0, "summary": s, "table": table(s),
                      "runs": rows}))


if __name__ == "__main__":
    main()
