"""``ehydraulic sweep``: the practical tuning range of the rig over pole locations.

All three poles at −a by (36) for each a of the range, run by the batch
simulator (one run per a, in parallel) on the tanh step; ``realistic`` adds
the 150 Hz valve and the β_e −20 % / friction +30 % mismatch. Per a: max |e|,
RMS e, overshoot, saturation share, whether the run stayed finite, and the
discrete-time verdict of the controller's gain check at the rate. With
``vary``, one of k_o, k_p, k_v is swept by factors around the rule instead.
"""

from __future__ import annotations

import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from ehydraulic_control.core.defaults import DEFAULT_RATE_HZ
from ehydraulic_control.core.reference import TanhStep
from ehydraulic_control.core.rig import RigParameters, default_rig
from ehydraulic_control.core.tuning import cascade_gains

__all__ = ["parse_range", "sweep"]

REALISTIC = {"valve_bandwidth_hz": 150.0, "beta_e_scale": 0.8, "friction_scale": 1.3}


def parse_range(text: str) -> np.ndarray:
    """'100:400:25' → 100, 125, …, 400 (inclusive)."""
    try:
        start, stop, step = (float(v) for v in text.split(":"))
    except ValueError:
        raise ValueError(f"{text!r} must be START:STOP:STEP") from None
    if not (0 < start <= stop < math.inf and step > 0):
        raise ValueError(f"{text!r} needs 0 < START <= STOP and STEP > 0")
    if (stop - start) / step > 1000:
        raise ValueError(f"{text!r} has {int((stop - start) / step) + 1} points; at most 1001")
    return np.arange(start, stop + 0.5 * step, step)


def sweep_case(structure: str, rig: RigParameters, gains, options, duration: float,
               rate: float, pole: float, factor: float) -> dict[str, float]:
    """One row: the tanh step's closed loop (the batch kernel) and the discrete check."""
    from ehydraulic_control.controller.settings import ControllerSettings, make_law
    from ehydraulic_control.core.loop_poles import loop_check
    from ehydraulic_sim.batch import run_batch

    result = run_batch(structure, rig, TanhStep(), duration=duration, control_rate=rate,
                       cascade=[gains], options=options)
    settings = ControllerSettings(structure=structure, gains=gains, control_rate=rate)
    verdict = loop_check(lambda r: make_law(r, settings), rig, rate)
    return {"pole": float(pole), "factor": float(factor), "k_o": gains.k_o, "k_p": gains.k_p,
            "k_v": gains.k_v, "max_abs_error_mm": float(result.max_abs_error[0] * 1e3),
            "rms_error_mm": float(result.rms_error[0] * 1e3),
            "overshoot_pct": float(result.overshoot[0] * 100),
            "saturated_pct": float(result.saturated_share[0] * 100),
            "finite": bool(result.stable[0]), "accepted": verdict.ok,
            "radius": float(verdict.radius)}


def sweep(poles: np.ndarray, *, rate: float = DEFAULT_RATE_HZ, realistic: bool = False,
          structure: str = "io_linearizing", duration: float = 0.4,
          rig: RigParameters | None = None, out: str | os.PathLike | None = None,
          vary: str | None = None, factors: np.ndarray | None = None, workers: int = 2,
          scheduler: str | None = None) -> list[dict[str, float]]:
    """Rows per pole (module docstring); with ``out``, a CSV-like table and a PNG there.

    With ``vary`` (k_o, k_p or k_v) the first pole is the base and that one gain
    is multiplied by each of ``factors``, the other two kept on the rule. Each
    row is a Dask task (:func:`tools.cluster.run_tasks`: a local cluster of
    ``workers``, or the one at ``scheduler``).
    """
    from ehydraulic_control.core.integrator import PlantOptions
    from ehydraulic_control.tools.cluster import run_tasks

    rig = rig or default_rig()
    options = PlantOptions(**REALISTIC) if realistic else PlantOptions()
    if vary is not None:
        if vary not in ("k_o", "k_p", "k_v"):
            raise ValueError(f"--vary {vary!r} must be k_o, k_p or k_v")
        base = cascade_gains(float(poles[0]), rig.m_p)
        factors = np.asarray(factors if factors is not None else [1.0])
        gains = [replace(base, **{vary: getattr(base, vary) * f}) for f in factors]
        poles = np.full(len(gains), float(poles[0]))
    else:
        factors = np.ones(len(poles))
        gains = [cascade_gains(float(a), rig.m_p) for a in poles]
    rows, _ = run_tasks(sweep_case, [(structure, rig, g, options, duration, rate, a, f)
                                     for a, f, g in zip(poles, factors, gains, strict=True)],
                        workers, scheduler)
    if out is not None:
        _write(Path(out), rows, rate, realistic, structure, vary)
    return rows


def _write(out: Path, rows, rate: float, realistic: bool, structure: str,
           vary: str | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0])
    (out / "sweep.csv").write_text(",".join(keys) + "\n" + "\n".join(
        ",".join(str(r[k]) for k in keys) for r in rows) + "\n")
    a = [r[vary] if vary else r["pole"] for r in rows]
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    ax[0].semilogy(a, [r["max_abs_error_mm"] for r in rows], "o-", label="max |e|")
    ax[0].semilogy(a, [r["rms_error_mm"] for r in rows], "s-", label="RMS e")
    ax[0].set_ylabel("error [mm]")
    ax[1].plot(a, [r["overshoot_pct"] for r in rows], "o-", label="overshoot")
    ax[1].plot(a, [r["saturated_pct"] for r in rows], "s-", label="saturated")
    ax[1].set_ylabel("[%]")
    ax[2].plot(a, [r["radius"] for r in rows], "o-", label="largest |z| (linearised)")
    ax[2].axhline(1.0, color="k", lw=0.6)
    bad = [x for x, r in zip(a, rows, strict=True) if not r["accepted"]]
    for p in bad:
        for x in ax:
            x.axvspan(p * 0.99, p * 1.01, color="C3", alpha=0.15)
    ax[2].set_ylabel("|z|")
    ax[2].set_xlabel(f"{vary} (the others on the rule at a = {rows[0]['pole']:g})" if vary
                     else "pole a [rad/s] (all three at −a)")
    ax[0].set_title(f"{structure} at {rate:g} Hz, {'realistic' if realistic else 'ideal'} "
                    f"rig; red: refused by the discrete check", fontsize=10)
    for x in ax:
        x.grid(alpha=0.3)
        x.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "sweep.png", dpi=110)
    plt.close(fig)
