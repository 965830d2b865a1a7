"""The shipped laws against the loop's delay, offline: the covered range, one sample more,
jitter, and the designs tried for a law that covers d and d + 1; JSON.

For each shipped configuration (config/controller.yaml, and with structure io_linearizing
as it is after commissioning; the lockstep demo's; the CAN
demo's PID): the gain check and max |e| on the tanh step and the 2 Hz sine at command
delays 0..3; the sine with deterministic jitter at its own delay (1 in 100 late, 30
late in a row, a 30 ms stall, 6 % late by 1..5 as measured on the realtime path);
how soon a lasting extra sample shows as error. Then a grid of model-based settings
(poles, k_o, delay_samples, the sampled force loop, the friction guard, the valve-aware
horizon) judged by the gain check at delay_samples and by the covered range's bound
(every pole decaying, damping ``HOLD_DAMPING``) at delay_samples + 1.

    .venv/bin/python benchmarks/delay_margin.py
"""

from __future__ import annotations

import itertools
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from ehydraulic_control.controller.checks import (
    HOLD_DAMPING,
    covered_delays,
    following,
    settings_poles,
)
from ehydraulic_control.controller.parameters import settings_from_values
from ehydraulic_control.controller.settings import ControllerSettings, ReferenceSettings
from ehydraulic_control.core.laws import CascadeGains
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_sim.runner import run_closed_loop

RIG = default_rig()
CONFIG = Path(__file__).resolve().parents[1] / "config" / "controller.yaml"


def shipped() -> dict[str, ControllerSettings]:
    values = yaml.safe_load(CONFIG.read_text())["controller"]["ros__parameters"]
    return {"controller.yaml": settings_from_values(values, RIG),
            "controller.yaml, structure io_linearizing": settings_from_values(
                values | {"structure": "io_linearizing"}, RIG),
            "controller.yaml, structure io_linearizing, delay_follow false":
                settings_from_values(values | {"structure": "io_linearizing",
                                               "delay_follow": False}, RIG),
            "make demo (lockstep)": settings_from_values(
                {"structure": "io_linearizing", "delay_samples": 0}, RIG),
            "make demo-can (PID)": settings_from_values({"structure": "pid",
                                                         "delay_samples": 1}, RIG)}


def run(s: ControllerSettings, reference: str, delay, duration: float = 1.0):
    """The settings as a node on topics runs them: a predictor with ``delay_follow``
    follows the delay the runner reports."""
    s = replace(s, reference=ReferenceSettings(type=reference))
    law, on_applied = following(RIG, s)
    r = run_closed_loop(law, s.reference.build(0.0), RIG, duration=duration,
                        control_rate=s.control_rate, command_delay=delay,
                        on_applied=on_applied)
    return r.error, r.p_t


def patterns(d: int, n: int, seed: int = 1) -> dict[str, np.ndarray]:
    out = {"steady": np.full(n, d)}
    x = np.full(n, d)
    x[50::100] = d + 1
    out["1 in 100 late"] = x
    x = np.full(n, d)
    x[300:330] = d + 1
    out["30 late in a row"] = x
    x = np.full(n, d)
    x[300:330] = d + 30 - np.arange(30)
    out["30 ms stall"] = x
    rng = np.random.default_rng(seed)
    out["6 % late by 1..5"] = np.where(rng.random(n) < 0.94, d, d + rng.integers(1, 6, n))
    return out


def lasting_extra_sample(s: ControllerSettings) -> dict[str, float | None]:
    """One more sample of delay from 0.5 s on, for good, on the sine: when it shows."""
    n = 3001
    delays = np.full(n, s.delay_samples)
    delays[500:] = s.delay_samples + 1
    e, p_t = run(s, "sine", delays, duration=3.0)
    after = np.abs(e[500:])

    def first(mask) -> float | None:
        return float(np.argmax(mask)) if mask.any() else None

    return {"ms_to_1mm": first(after > 1e-3), "ms_to_5mm": first(after > 5e-3),
            "ms_to_23MPa": first(p_t[500:] > 23e6)}


def grid() -> dict[str, object]:
    rows, both = [], 0
    for a, ko, ds, sampled, guard, horizon in itertools.product(
            (250, 150, 80), (1.0, 0.3), (1, 2), (False, True), (np.inf, 2000.0), (0, 4)):
        if horizon and not sampled:
            continue
        g = cascade_gains(a, RIG.m_p)
        s = ControllerSettings(gains=CascadeGains(g.k_o * ko, g.k_p, g.k_v),
                               delay_samples=ds, sampled_force_loop=sampled,
                               friction_slope_max=guard, horizon=horizon,
                               rate_penalty=0.1 if horizon else 0.0)
        # the gain check at its own delay, the covered range's bound one sample on
        ok = [settings_poles(RIG, s, ds).ok,
              settings_poles(RIG, s, ds + 1, min_damping=HOLD_DAMPING).ok]
        both += all(ok)
        rows.append({"a": a, "k_o_share": ko, "delay_samples": ds, "sampled": sampled,
                     "friction_slope_max": None if np.isinf(guard) else guard,
                     "horizon": horizon, "passes_d": ok[0], "passes_d_plus_1": ok[1]})
    return {"settings": len(rows), "pass_d_and_d_plus_1": both,
            "pass_d": sum(r["passes_d"] for r in rows), "rows": rows}


def main() -> None:
    out: dict[str, object] = {"configurations": {}}
    for name, s in shipped().items():
        entry: dict[str, object] = {"structure": s.structure,
                                    "delay_samples": s.delay_samples,
                                    "covered": covered_delays(RIG, s), "delays": {}}
        for d in range(4):
            lp = settings_poles(RIG, s, d)
            row = {"gain_check": lp.problem or "passes", "largest_z": float(lp.radius)}
            for reference in ("tanh_step", "sine"):
                e, p_t = run(s, reference, d)
                row[reference] = {"max_e_mm": float(np.max(np.abs(e)) * 1e3),
                                  "p_t_max_MPa": float(np.max(p_t) / 1e6)}
            entry["delays"][str(d)] = row
        entry["jitter_sine"] = {}
        for label, delays in patterns(s.delay_samples, 1001).items():
            e, p_t = run(s, "sine", delays)
            entry["jitter_sine"][label] = {"max_e_mm": float(np.max(np.abs(e)) * 1e3),
                                           "last_0.4s_max_e_mm":
                                               float(np.max(np.abs(e[-400:])) * 1e3),
                                           "p_t_max_MPa": float(np.max(p_t) / 1e6)}
        entry["lasting_extra_sample_sine"] = lasting_extra_sample(s)
        out["configurations"][name] = entry
    out["designs_for_d_and_d_plus_1"] = grid()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
