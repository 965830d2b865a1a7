"""Nonlinear control at a rig's sample rates and delays against the PID baseline; JSON.

Plant: the default rig with β_e −20 %, friction +30 % and a 150 Hz servovalve
(the laws know none of it), the measurement delayed by 0, 1 or 2 samples.
Control rates 1, 2, 5 kHz. References: the 2 Hz, 10 mm sine (metrics after
the first 0.25 s, past the start transient) and the tanh step (10 mm, 50 ms).
Laws, all at poles −250 by (36) unless named:

- io_continuous, cascade_continuous: the paper's laws as they are;
- cascade_sampled: predictor over the delay + sampled-data force loop;
- cascade_sampled_ki: the same + integral action (k_i = 3e6 N/(m·s)) and the
  friction-slope guard (2e3 N·s/m);
- pid_best: the PID baseline, best of a grid (p ∈ {1, 2, 3, 5, 8} A/m,
  i ∈ {0, 30, 100} A/(m·s), ff ∈ {0, 1/K_q}) by the sum of the sine and step
  RMS errors, chosen per rate and delay.

    .venv/bin/python benchmarks/sample_rate.py
"""

from __future__ import annotations

import itertools
import json
import platform

import numpy as np

from ehydraulic_control.core.integrator import PlantOptions
from ehydraulic_control.core.law_registry import make_position_law
from ehydraulic_control.core.laws import PIDGains
from ehydraulic_control.core.metrics import tracking_metrics
from ehydraulic_control.core.reference import Sine, TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.sample_rate import SampledController
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_sim.runner import run_closed_loop
from ehydraulic_sim.sensors import SensorOptions

RIG = default_rig()
REALISTIC = PlantOptions(valve_bandwidth_hz=150.0, beta_e_scale=0.8, friction_scale=1.3)
REFERENCES = {"sine": (Sine(amplitude=0.01, frequency=2.0), 1.25, 0.25),
              "step": (TanhStep(), 0.5, 0.0)}


def run(law, rate: float, delay: int, ref_name: str) -> dict[str, float]:
    ref, duration, skip = REFERENCES[ref_name]
    try:
        r = run_closed_loop(law, ref, RIG, duration=duration, control_rate=rate,
                            options=REALISTIC, sensor_options=SensorOptions(delay_samples=delay))
    except (ValueError, FloatingPointError):
        return {"rms_mm": float("nan"), "max_mm": float("nan"), "saturated": float("nan")}
    sel = r.t >= skip
    m = tracking_metrics(r.x_d[sel], r.x_p[sel], r.dx_d[sel], r.i_v[sel], RIG.i_rated)
    finite = np.all(np.isfinite(r.x_p))
    return {"rms_mm": m.rms_error * 1e3 if finite else float("nan"),
            "max_mm": m.max_abs_error * 1e3 if finite else float("nan"),
            "saturated": m.saturated_share}


def laws(rate: float, delay: int):
    dt = 1.0 / rate
    g = cascade_gains(250.0, RIG.m_p)
    return {
        "io_continuous": lambda: make_position_law("io_linearizing", RIG, dt, cascade=g),
        "cascade_continuous": lambda: make_position_law("cascade", RIG, dt, cascade=g),
        "cascade_sampled": lambda: SampledController(RIG, g, dt, delay=delay, sampled=True),
        "cascade_sampled_ki": lambda: SampledController(
            RIG, g, dt, delay=delay, sampled=True, k_i=3e6, friction_slope_max=2e3),
    }


def pid_grid(rate: float, delay: int) -> tuple[dict, dict]:
    k_q = RIG.C_v1 * ((RIG.p_S - RIG.p_R) / 2.0) ** 0.5 / RIG.A_b
    best, best_score = None, float("inf")
    for p, i, ff in itertools.product((1.0, 2.0, 3.0, 5.0, 8.0), (0.0, 30.0, 100.0),
                                      (0.0, 1.0 / k_q)):
        gains = PIDGains(p=p, i=i, ff=ff)
        results = {name: run(make_position_law("pid", RIG, 1.0 / rate, pid=gains), rate,
                             delay, name) for name in REFERENCES}
        score = sum(v["rms_mm"] for v in results.values())
        if np.isfinite(score) and score < best_score:
            best, best_score = ({"p": p, "i": i, "ff": ff}, results), score
    return best


def main() -> None:
    out: dict[str, object] = {"machine": platform.platform(), "plant": REALISTIC.as_dict(),
                              "cases": []}
    for rate, delay in itertools.product((1000.0, 2000.0, 5000.0), (0, 1, 2)):
        case: dict[str, object] = {"rate_hz": rate, "delay": delay}
        for name, make in laws(rate, delay).items():
            case[name] = {ref: run(make(), rate, delay, ref) for ref in REFERENCES}
        gains, results = pid_grid(rate, delay)
        case["pid_best"] = {**results, "gains": gains}
        nonlinear = [k for k in case if k not in ("rate_hz", "delay", "pid_best")]
        best = min(nonlinear, key=lambda k: case[k]["sine"]["rms_mm"]
                   if np.isfinite(case[k]["sine"]["rms_mm"]) else float("inf"))
        case["best_nonlinear_sine"] = best
        case["ratio_pid_to_best_sine_rms"] = (case["pid_best"]["sine"]["rms_mm"]
                                              / case[best]["sine"]["rms_mm"])
        out["cases"].append(case)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
