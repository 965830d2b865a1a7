"""``ehydraulic identify``: the rig's parameters from a recorded run (commissioning).

Reads the controller's status (the measured position and the current it sent)
and the pressures from an MCAP bag, runs :func:`core.identification.identify`
and writes ``identified.yaml`` in the layout of ``config/rig.yaml``: the rig's
parameters under ``rig:`` (loadable as ``--rig`` by every command and as
``rig_file`` by every node), and beside it, under ``identification:``, what is
not a rig parameter: the valve's bandwidth and damping (the plant's
``valve_bandwidth_hz``/``valve_damping``, and the sampled law's
``valve_bandwidth_hz``), the spool's lap and hysteresis (the plant's
``valve_lap_ratio``/``valve_hysteresis_ratio``), the delay in samples (the
controller's ``delay_samples``), the pressure transducers' offsets [Pa] (the
sensors' ``pressure_offset_b``/``pressure_offset_t``), each estimate's standard
error, the residual RMS of each signal and the warnings.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import yaml

from ehydraulic_control.core.identification import (
    FREE,
    Identification,
    IdentificationError,
    Recording,
    fit_traces,
    identify,
)
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_control.data.analysis import load_run
from ehydraulic_control.data.bag import BagError

__all__ = ["missing_warning", "read_bag", "recording_from_bag", "run_identify",
           "write_identified"]


#: the share of the run's cycles missing from the bag beyond which identify warns
MISSING_WARN_SHARE = 0.01


def recording_from_bag(path: str | Path) -> Recording:
    """The run's samples on its cycle grid; a missing cycle is a row of NaN (skipped)."""
    return read_bag(path)[0]


def missing_warning(missing: int, cycles: int) -> str:
    """The warning for ``missing`` of ``cycles`` cycles missing from the bag; empty when
    they are within ``MISSING_WARN_SHARE``."""
    if cycles <= 0 or missing <= MISSING_WARN_SHARE * cycles:
        return ""
    return (f"{missing} of {cycles} cycles ({missing / cycles:.1%}) are missing from the "
            f"bag: the recorder lost them (its /diagnostics in the bag count what it "
            f"dropped); the fit skips them, but a run recorded whole is worth more")


def read_bag(path: str | Path) -> tuple[Recording, int, int]:
    """:func:`recording_from_bag`, and how many of the run's cycles are missing from the
    bag (no status or no pressures on the cycle's stamp) of how many."""
    run = load_run(path)
    for name in ("x_p", "i_v"):
        if name not in run.status:
            raise BagError(f"{path}: /controller/status has no {name!r}; record the "
                           f"controller's status")
    if not run.pressures_t.size or not {"p_b", "p_t"} <= set(run.pressures):
        raise BagError(f"{path}: no /ehydraulic/pressures with p_b and p_t (topics found: "
                       f"{', '.join(sorted(run.counts))}); record the pressures to identify")
    t = run.status_t
    if len(t) < 3:
        raise IdentificationError(f"{path}: {len(t)} control cycles; identification needs "
                                  f"a run of at least 2 s")
    dt = float(np.median(np.diff(t)))
    if not dt > 0.0:
        raise IdentificationError(f"{path}: the cycles' stamps do not advance")
    index = np.round((t - t[0]) / dt).astype(np.int64)
    n = int(index[-1]) + 1
    if n > 10 * len(t):
        raise IdentificationError(f"{path}: the cycles are {n} periods apart but only "
                                  f"{len(t)} were recorded; not one run")

    def grid(values: np.ndarray, at: np.ndarray) -> np.ndarray:
        out = np.full(n, np.nan)
        ok = (at >= 0) & (at < n)
        out[at[ok]] = values[ok]
        return out

    p_index = np.round((run.pressures_t - t[0]) / dt).astype(np.int64)
    p_S = grid(run.pressures["p_S"], p_index) if "p_S" in run.pressures else None
    present = np.zeros(n, dtype=bool)
    present[index] = True
    pressed = np.zeros(n, dtype=bool)
    pressed[p_index[(p_index >= 0) & (p_index < n)]] = True
    missing = int(np.count_nonzero(~(present & pressed)))
    return Recording(dt, grid(run.status["x_p"], index), grid(run.pressures["p_b"], p_index),
                     grid(run.pressures["p_t"], p_index), grid(run.status["i_v"], index),
                     p_S), missing, n


def write_identified(result: Identification, path: str | Path, source: str) -> None:
    """``identified.yaml`` (module docstring)."""
    rig = {k: float(v) for k, v in result.rig.as_dict().items()}
    extra = {
        "valve_bandwidth_hz": float(result.valve_bandwidth_hz),
        "valve_damping": float(result.valve_damping),
        **{k: float(v) for k, v in result.valve_shape.items()},
        "delay_samples": int(result.delay_samples),
        **{k: float(v) for k, v in result.offsets.items()},
        "std_error": {k: (None if math.isnan(e.std_error) else float(e.std_error))
                      for k, e in result.estimates.items()},
        "identified": {k: bool(e.identified) for k, e in result.estimates.items()},
        "residual_rms": {k: (None if math.isnan(v) else float(v))
                         for k, v in result.residual_rms.items()},
        "skipped_samples": int(result.skipped),
        "warnings": list(result.warnings),
    }
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    text = (f"# Identified by `ehydraulic identify` from {source} ({stamp}).\n"
            f"# rig: the rig's parameters (--rig, rig_file). identification: the valve\n"
            f"# (plant valve_bandwidth_hz / valve_damping / valve_lap_ratio /\n"
            f"# valve_hysteresis_ratio), the delay in samples (controller delay_samples),\n"
            f"# the pressure transducers' offsets [Pa], standard errors, residual RMS,\n"
            f"# warnings.\n")
    text += yaml.safe_dump({"/**": {"ros__parameters": {"rig": rig, "identification": extra}}},
                           sort_keys=False)
    Path(path).write_text(text, encoding="utf-8")


def plot_fit(rec: Recording, result: Identification, path: str | Path,
             seconds: float = 0.5) -> None:
    """The measured signals against the model's free run and one-step prediction, over
    the ``seconds`` of the run where the pressure moves most."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    count = max(10, round(seconds / rec.dt))
    swing = np.nan_to_num(np.abs(np.diff(rec.p_b, prepend=rec.p_b[:1])))
    score = np.convolve(swing, np.ones(count), mode="valid")
    first = int(np.argmax(score)) if score.size else 0
    traces = fit_traces(rec, result, first, count)
    t = np.arange(count) * rec.dt
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for k, (name, scale, unit) in enumerate((("x_p", 1e3, "mm"), ("p_b", 1e-6, "MPa"),
                                             ("p_t", 1e-6, "MPa"))):
        ax = axes[k]
        measured = getattr(rec, name)[first:first + count]
        ax.plot(t, measured * scale, ".", ms=2, color="0.5", label="measured")
        ax.plot(t, traces["free_run"][:, k] * scale, "-", lw=1, label="model, free run "
                "(50 samples from the measured state)")
        ax.plot(t, traces["one_step"][:, k] * scale, "-", lw=0.8, alpha=0.8,
                label="model, one-step prediction")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel(f"t − {first * rec.dt:.3f} s [s]")
    fig.suptitle(f"identified: β_e {result.rig.beta_e / 1e9:.3f} GPa, valve "
                 f"{result.valve_bandwidth_hz:.0f} Hz ζ {result.valve_damping:.2f}, delay "
                 f"{result.delay_samples}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_identify(bag: Path, start: RigParameters, fix: list[str], out: Path,
                 plot: Path | None) -> dict[str, object]:
    """The command: read, identify, write; the summary it prints."""
    unknown = [k for k in fix if k not in FREE]
    if unknown:  # before the bag is read
        raise IdentificationError(f"--fix {unknown[0]}: not a parameter identify estimates "
                                  f"(one of {', '.join(FREE)})")
    rec, missing, cycles = read_bag(bag)
    result = identify(rec, start, fix)
    if warning := missing_warning(missing, cycles):
        result.warnings.append(warning)
    write_identified(result, out, str(bag))
    if plot is not None:
        plot_fit(rec, result, plot)
    summary = result.as_dict()
    summary["missing_cycles"], summary["cycles"] = missing, cycles
    summary["out"] = str(out)
    if plot is not None:
        summary["plot"] = str(plot)
    return summary
