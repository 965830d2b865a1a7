"""``ehydraulic paper``: the paper's Figs. 3–5 reproduced in simulation (PNG + markdown).

Default rig, ideal valve (the paper's assumptions), the tanh step (10 mm,
50 ms rise), control at ``rate`` (10 kHz: close to the continuous laws the
figures show).

- Fig. 3: near-IO and cascade (analytic Ḟ_p,d), all poles at −250 by (36):
  overlaid, with their largest difference.
- Fig. 4: start at all poles −202 (k_o = 202, k_p = 4.537e5, k_v = 4492) and
  change k_o alone (×½, ×1, ×2, ×4), k_p and k_v fixed.
- Fig. 5: the same start, k_p alone changed (×½, ×1, ×2, ×4).
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from ehydraulic_control.controller.settings import ControllerSettings, make_law
from ehydraulic_control.core.laws import CascadeGains
from ehydraulic_control.core.reference import TanhStep
from ehydraulic_control.core.rig import RigParameters, default_rig
from ehydraulic_control.core.tuning import cascade_gains

__all__ = ["reproduce"]

FACTORS = (0.5, 1.0, 2.0, 4.0)


def _run(structure: str, rig: RigParameters, gains: CascadeGains, rate: float,
         duration: float):
    from ehydraulic_sim.runner import run_closed_loop

    law = make_law(rig, ControllerSettings(structure=structure, gains=gains, control_rate=rate))
    return run_closed_loop(law, TanhStep(), rig, duration=duration, control_rate=rate)


def _figure(path: Path, title: str, runs: list[tuple[str, object]], note: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    first = runs[0][1]
    a.plot(first.t, first.x_d * 1e3, "k--", lw=1, label="x_d")
    for label, r in runs:
        a.plot(r.t, r.x_p * 1e3, label=label)
        b.plot(r.t, r.error * 1e3, label=label)
    a.set_ylabel("x_p [mm]")
    b.set_ylabel("e = x_p − x_d [mm]")
    b.set_xlabel("time [s]")
    a.set_title(title + (f"\n{note}" if note else ""), fontsize=10)
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def reproduce(out: str | os.PathLike = "runs/paper", rate: float = 10000.0,
              duration: float = 0.4, rig: RigParameters | None = None) -> dict[str, object]:
    """Write fig3.png, fig4.png, fig5.png and metrics.md under ``out``; return the numbers."""
    rig = rig or default_rig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[tuple[str, str, object]] = []
    g250 = cascade_gains(250.0, rig.m_p)
    io = _run("io_linearizing", rig, g250, rate, duration)
    cascade = _run("cascade", rig, g250, rate, duration)
    diff = float(np.max(np.abs(io.x_p - cascade.x_p)))
    _figure(out / "fig3.png", "Fig. 3: near-IO and cascade, all poles at −250",
            [("near-IO", io), ("cascade", cascade)],
            f"largest |Δx_p| = {diff:.2e} m at {rate:g} Hz")
    rows += [("Fig. 3", "near-IO, poles −250", io), ("Fig. 3", "cascade, poles −250", cascade)]
    g202 = cascade_gains(202.0, rig.m_p)
    results: dict[str, object] = {"fig3_max_difference_m": diff}
    for fig, name in (("fig4", "k_o"), ("fig5", "k_p")):
        runs = []
        for f in FACTORS:
            gains = replace(g202, **{name: getattr(g202, name) * f})
            r = _run("cascade", rig, gains, rate, duration)
            label = f"{name} = {getattr(gains, name):.4g}"
            runs.append((label, r))
            rows.append((f"Fig. {fig[-1]}", label + " (others at −202)", r))
        _figure(out / f"{fig}.png", f"Fig. {fig[-1]}: tuning with {name} from all poles at "
                f"−202 (k_o = {g202.k_o:g}, k_p = {g202.k_p:.4g}, k_v = {g202.k_v:.4g})", runs)
    lines = ["| figure | run | max \\|e\\| [mm] | RMS e [mm] | overshoot of x_p [%] |",
             "|---|---|---|---|---|"]
    for fig, label, r in rows:
        m = r.metrics()
        over = max(0.0, float(np.max(r.x_p) - r.x_d[-1]) / float(r.x_d[-1] - r.x_d[0])) * 100
        lines.append(f"| {fig} | {label} | {m.max_abs_error * 1e3:.3f} | "
                     f"{m.rms_error * 1e3:.3f} | {over:.2f} |")
    (out / "metrics.md").write_text("\n".join(lines) + "\n")
    results["table"] = lines
    results["files"] = [str(out / f) for f in ("fig3.png", "fig4.png", "fig5.png",
                                               "metrics.md")]
    return results
