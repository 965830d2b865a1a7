"""A recorded run as arrays: the controller's status, the measurements, gain changes (no rclpy).

Reads bags written by the ``recorder`` node or by ``ros2 bag record -s mcap``
(the readable part of a cut one, too) through :func:`bag.read_messages`.
Times are the messages' header stamps (simulated time in a lockstep run).
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ehydraulic_control.core.metrics import (
    StepMetrics,
    TrackingMetrics,
    step_metrics,
    tracking_metrics,
)
from ehydraulic_control.data.bag import BagError, RecoveryReport, check_bag_file, read_messages
from ehydraulic_control.data.topics import (
    JOINT_STATES_TOPIC,
    PARAMETER_EVENTS_TOPIC,
    PRESSURES_TOPIC,
    STATUS_TOPIC,
)

__all__ = ["GainChange", "RunData", "Segment", "law_line", "load_run", "plot", "plot_overlay",
           "report", "segment_metrics", "segments"]


@dataclass(frozen=True)
class GainChange:
    """A parameter the controller accepted, from /parameter_events [s, name, value]."""

    t: float
    name: str
    value: object


@dataclass
class RunData:
    """Named series of one run; ``status[name]`` and ``pressures[name]`` share their ``t``."""

    path: str
    status_t: np.ndarray
    status: dict[str, np.ndarray]
    pressures_t: np.ndarray
    pressures: dict[str, np.ndarray]
    gain_changes: list[GainChange] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    truncated: bool = False
    truncation_reason: str = ""
    #: status between cycles (a state change, or no input): (t [s], state, cause code)
    events: list[tuple[float, float, float]] = field(default_factory=list)
    #: the controller's structure when the bag saw it declared or set ("" if never)
    structure: str = ""


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _parameter_value(value) -> object:
    kinds = {1: "bool_value", 2: "integer_value", 3: "double_value", 4: "string_value"}
    return getattr(value, kinds.get(value.type, "double_value"), None)


def _series(rows: list[tuple[float, dict[str, float]]]) -> tuple[np.ndarray, dict]:
    t = np.array([r[0] for r in rows], dtype=float)
    names = list(dict.fromkeys(n for _, values in rows for n in values))
    return t, {n: np.array([values.get(n, np.nan) for _, values in rows]) for n in names}


class NoCyclesError(BagError):
    """A bag whose controller announced states but ran no cycle; ``last``: its last
    state and cause codes (the CLI names them)."""

    def __init__(self, message: str, last: dict[str, float]) -> None:
        super().__init__(message)
        self.last = last


def load_run(path: str | os.PathLike, node_name: str = "/controller",
             progress: bool = False) -> RunData:
    """Load the controller status, pressures and gain changes of the bag at ``path``."""
    check_bag_file(path)  # a directory, a text file: said as such
    report = RecoveryReport()
    status_rows: list[tuple[float, dict[str, float]]] = []
    pressure_rows: list[tuple[float, dict[str, float]]] = []
    changes: list[GainChange] = []
    events: list[tuple[float, float, float]] = []
    counts: dict[str, int] = {}
    structure = ""
    topics = (STATUS_TOPIC, PRESSURES_TOPIC, PARAMETER_EVENTS_TOPIC, JOINT_STATES_TOPIC)
    items = read_messages(path, topics, report)
    if progress and Path(path).stat().st_size > 20_000_000:  # long bags: a progress bar
        from tqdm import tqdm

        items = tqdm(items, desc=Path(path).name, unit=" msg", leave=False)
    for item in items:
        counts[item.topic] = counts.get(item.topic, 0) + 1
        msg = item.message
        if item.topic == STATUS_TOPIC:
            values = dict(zip(msg.name, msg.position, strict=False))
            if "x_d" in values:  # a control cycle
                status_rows.append((_stamp(msg), values))
            else:  # announced between cycles
                events.append((_stamp(msg), values.get("state", math.nan),
                               values.get("cause", math.nan)))
        elif item.topic == PRESSURES_TOPIC:
            pressure_rows.append((_stamp(msg), dict(zip(msg.name, msg.effort, strict=False))))
        elif item.topic == PARAMETER_EVENTS_TOPIC and msg.node == node_name:
            t = msg.stamp.sec + msg.stamp.nanosec * 1e-9
            for p in msg.new_parameters:  # declared while the recorder ran: the start
                if p.name == "structure" and not structure:
                    structure = str(_parameter_value(p.value))
            # every parameter the controller accepted: each may change the law's run
            # (a hand list of gain names falls behind the settings)
            changes += [GainChange(t, p.name, _parameter_value(p.value))
                        for p in msg.changed_parameters]
    if not status_rows and events:  # the controller spoke, but no cycle ran
        _, state, cause = max(events)
        raise NoCyclesError(f"{path}: {STATUS_TOPIC} has {len(events)} state message(s) and "
                            f"no control cycle: the run ended before the controller's first "
                            f"sample; nothing to analyse", {"state": state, "cause": cause})
    if not status_rows:
        raise BagError(f"{path}: no {STATUS_TOPIC} messages (topics found: "
                       f"{', '.join(sorted(counts)) or 'none'}); record the controller's "
                       f"status to analyse a run")
    status_rows.sort(key=lambda r: r[0])
    pressure_rows.sort(key=lambda r: r[0])
    status_t, status = _series(status_rows)
    pressures_t, pressures = _series(pressure_rows) if pressure_rows else (np.empty(0), {})
    return RunData(str(path), status_t, status, pressures_t, pressures, changes, counts,
                   report.truncated, report.reason, sorted(events), structure)


def segment_metrics(run: RunData, boundaries: Iterable[float], i_rated: float | None = None,
                    running_only: bool = True) -> list[tuple[float, float, TrackingMetrics]]:
    """Tracking metrics between consecutive ``boundaries`` [s] (while in RUN, by default)."""
    edges = sorted(boundaries)
    out = []
    for t0, t1 in itertools.pairwise(edges):
        sel = (run.status_t >= t0) & (run.status_t < t1)
        if running_only and "state" in run.status:
            sel &= run.status["state"] == 2.0
        if not np.any(sel):
            continue
        s = run.status
        out.append((t0, t1, tracking_metrics(
            s["x_d"][sel], s["x_p"][sel], s.get("dx_d", np.zeros(0))[sel] if "dx_d" in s
            else None, s["i_v"][sel] if "i_v" in s else None, i_rated)))
    return out


@dataclass
class Segment:
    """A stretch of RUN between state or gain changes: a step, or tracking."""

    t0: float
    t1: float
    kind: str  # "step" or "tracking"
    tracking: TrackingMetrics
    step: StepMetrics | None = None

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"t0": self.t0, "t1": self.t1, "kind": self.kind,
                                  **self.tracking.as_dict()}
        if self.step is not None:
            out["step"] = self.step.as_dict()
        return out


def segments(run: RunData, i_rated: float | None = None, min_samples: int = 20
             ) -> list[Segment]:
    """Split the RUN samples at state changes and gain changes and measure each piece.

    A piece whose reference ends at rest (the last tenth of it has |ẋ_d|
    below 1 % of its peak) after moving is a **step** (rise, overshoot, 2 %
    settling, steady-state error besides the tracking figures); any other
    piece that moves is **tracking**. A piece whose reference stays within
    1 µm (the rest after a step, between two gain changes) is no segment.
    """
    s = run.status
    t = run.status_t
    running = s["state"] == 2.0 if "state" in s else np.ones(t.size, dtype=bool)
    cuts = sorted({c.t for c in run.gain_changes})
    edges = np.zeros(t.size, dtype=bool)
    edges[1:] = running[1:] != running[:-1]
    for c in cuts:
        k = int(np.searchsorted(t, c))
        if 0 < k < t.size:
            edges[k] = True
    starts = [0, *np.nonzero(edges)[0].tolist(), t.size]
    out = []
    for a, b in itertools.pairwise(starts):
        if b - a < min_samples or not running[a]:
            continue
        x_d, x_p = s["x_d"][a:b], s["x_p"][a:b]
        dx_d = s["dx_d"][a:b] if "dx_d" in s else np.gradient(x_d, t[a:b])
        i_v = s["i_v"][a:b] if "i_v" in s else None
        if not np.all(np.isfinite(x_d)):
            continue  # the force structure: no position reference
        if float(np.ptp(x_d)) < 1e-6:
            continue  # a reference at rest: nothing to measure
        tracking = tracking_metrics(x_d, x_p, dx_d, i_v, i_rated)
        peak = float(np.max(np.abs(dx_d)))
        tail = np.abs(dx_d[int(0.9 * (b - a)):])
        moved = abs(x_d[-1] - x_d[0]) > 1e-6
        if peak > 0 and moved and float(np.max(tail)) < 0.01 * peak:
            out.append(Segment(float(t[a]), float(t[b - 1]), "step", tracking,
                               step_metrics(t[a:b], x_d, x_p)))
        elif peak > 0:
            out.append(Segment(float(t[a]), float(t[b - 1]), "tracking", tracking))
    return out


def state_changes(run: RunData) -> list[dict[str, float]]:
    """The controller's state over the run, each change once: its time [s], the state's
    and the cause's codes (/controller/status: ``state``, and ``cause`` where the status
    carries one; NaN where it does not). The cycles' own column and the announcements
    between cycles are merged, so that a FAULT the loop latched shows with its cause."""
    points = [(float(t), float(state), float(cause)) for t, state, cause in run.events]
    if "state" in run.status:
        causes = run.status.get("cause")
        changed = np.flatnonzero(np.diff(run.status["state"], prepend=np.nan) != 0.0)
        points += [(float(run.status_t[k]), float(run.status["state"][k]),
                    float(causes[k]) if causes is not None else math.nan) for k in changed]
    points.sort(key=lambda p: p[0])
    out: list[dict[str, float]] = []
    for t, state, cause in points:
        if not math.isfinite(state):
            continue
        if not out or state != out[-1]["state"]:
            out.append({"t": t, "state": state, "cause": cause})
        elif not math.isfinite(out[-1]["cause"]) and math.isfinite(cause):
            out[-1]["cause"] = cause
    return out


def recorder_counts(path: str | os.PathLike) -> dict[str, int] | None:
    """The recorder's own account in its last /diagnostics report in the bag: messages
    written, dropped (a publisher's sequence numbers that never arrived) and lost (taken
    but not written); None when the bag holds no such report."""
    last = None
    for item in read_messages(path, ["/diagnostics"]):
        for status in item.message.status:
            if status.name == "recorder":
                last = {kv.key: kv.value for kv in status.values}
    if last is None:
        return None
    return {key: int(float(last.get(key, "0"))) for key in ("messages", "dropped", "lost")}


def report(run: RunData, i_rated: float | None = None) -> dict[str, object]:
    """Everything ``ehydraulic analyze`` prints: segments, pressures, gain changes, the
    controller's state changes."""
    p = run.pressures
    return {
        "state_changes": state_changes(run),
        "bag": run.path, "truncated": run.truncated,
        "truncation": run.truncation_reason, "messages": run.counts,
        "duration_s": float(run.status_t[-1] - run.status_t[0]) if run.status_t.size else 0.0,
        "segments": [seg.as_dict() for seg in segments(run, i_rated)],
        "peak_p_b_Pa": float(np.nanmax(p["p_b"])) if "p_b" in p else None,
        "peak_p_t_Pa": float(np.nanmax(p["p_t"])) if "p_t" in p else None,
        "gain_changes": [{"t": c.t, "name": c.name, "value": c.value}
                         for c in run.gain_changes],
    }


def law_line(run: RunData) -> str:
    """"io_linearizing, poles −250.0, −250.0, −250.0 rad/s, 1000 Hz": the structure (as
    the bag saw it declared or last set), the poles of the k1..k3 the first cycle ran
    (Eq. (29); not for the PID) and the rate of the status stamps."""
    from ehydraulic_control.core.laws import IOGains
    from ehydraulic_control.core.tuning import io_poles

    changed = [c.value for c in run.gain_changes if c.name == "structure"]
    structure = str(changed[-1]) if changed else run.structure
    parts = [structure or "structure not recorded"]
    s = run.status
    if structure != "pid" and all(k in s and np.isfinite(s[k][0]) for k in ("k1", "k2", "k3")):
        try:
            poles = io_poles(IOGains(float(s["k1"][0]), float(s["k2"][0]), float(s["k3"][0])))
        except ValueError:
            poles = None
        if poles is not None:
            parts.append("poles " + ", ".join(
                f"{p.real:.1f}" + (f"{p.imag:+.1f}j" if abs(p.imag) > 0.05 else "")
                for p in sorted(poles, key=lambda p: (p.real, p.imag))) + " rad/s")
    if run.status_t.size > 2:
        parts.append(f"{1.0 / float(np.median(np.diff(run.status_t))):.4g} Hz")
    return ", ".join(parts)


def plot(run: RunData, path: str | os.PathLike, i_rated: float | None = None,
         supply: tuple[float, float] | None = None) -> None:
    """x_d and x_p, e, v_p, the current (unsaturated and applied, ±i_rated), the
    pressures with p_S and p_R, F_p and F_p,d (every structure's: the near-IO law
    records its equivalent cascade's (35)-(36)).

    ``supply``: the rig's nominal (p_S, p_R) [Pa], drawn where the bag has none.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s, t = run.status, run.status_t - run.status_t[0]
    fig, ax = plt.subplots(6, 1, figsize=(11.5, 14), sharex=True)
    ax[0].plot(t, s["x_d"] * 1e3, label="x_d", color="k", ls="--", lw=1.0)
    ax[0].plot(t, s["x_p"] * 1e3, label="x_p", color="C0")
    ax[0].set_ylabel("position [mm]")
    ax[1].plot(t, (s["x_p"] - s["x_d"]) * 1e3, color="C3")
    ax[1].axhline(0.0, color="k", lw=0.5)
    ax[1].set_ylabel("e = x_p − x_d [mm]")
    if "v_p" in s:
        ax[2].plot(t, s["v_p"] * 1e3, label="v_p", color="C0")
    if "dx_d" in s:
        ax[2].plot(t, s["dx_d"] * 1e3, label="dx_d/dt", color="k", ls="--", lw=1.0)
    ax[2].set_ylabel("velocity [mm/s]")
    if "i_unsat" in s:
        ax[3].plot(t, s["i_unsat"] * 1e3, label="unsaturated", alpha=0.6, color="C1")
    ax[3].plot(t, s["i_v"] * 1e3, label="applied", color="C0")
    if i_rated:
        for sign in (1, -1):
            ax[3].axhline(sign * i_rated * 1e3, color="k", lw=0.8, ls=":",
                          label="±i_rated" if sign > 0 else None)
    ax[3].set_ylabel("i_v [mA]")
    p, tp = run.pressures, run.pressures_t - run.status_t[0]
    for name, style in (("p_b", {"color": "C0"}), ("p_t", {"color": "C1"}),
                        ("p_s", {"color": "k", "ls": "--", "lw": 1.0}),
                        ("p_r", {"color": "k", "ls": ":", "lw": 1.0})):
        if name in p:
            ax[4].plot(tp, p[name] / 1e6, label=name.replace("_s", "_S").replace("_r", "_R"),
                       **style)
    if supply is not None:  # the nominal lines, where the bag has no measured ones
        for name, value, ls in (("p_s", supply[0], "--"), ("p_r", supply[1], ":")):
            if name not in p:
                ax[4].axhline(value / 1e6, color="k", lw=1.0, ls=ls,
                              label=f"{name.replace('_s', '_S').replace('_r', '_R')} "
                              f"(nominal)")
    ax[4].set_ylabel("pressure [MPa]")
    ax[5].plot(t, s["F_p"] * 1e-3, label="F_p", color="C0")
    if "F_pd" in s and np.any(np.isfinite(s["F_pd"])):
        ax[5].plot(t, s["F_pd"] * 1e-3, label="F_p,d", ls="--", color="C1")
    ax[5].set_ylabel("force [kN]")
    ax[5].set_xlabel("time [s]")
    for n, c in enumerate(run.gain_changes):
        for a in ax:
            a.axvline(c.t - run.status_t[0], color="k", lw=0.8, ls="--")
        ax[0].annotate(f"{c.name}={c.value:.4g}" if isinstance(c.value, float)
                       else f"{c.name}={c.value}", (c.t - run.status_t[0], 0.05 + 0.3 * (n % 3)),
                       xycoords=("data", "axes fraction"), fontsize=7,
                       xytext=(3, 0), textcoords="offset points")
    for a in ax:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:  # beside the axes: never over the data
            a.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8,
                     borderaxespad=0.0)
    title = Path(run.path).name + (" (truncated: the readable part)" if run.truncated else "")
    ax[0].set_title(title + "\n" + law_line(run), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_overlay(traces: dict[str, dict[str, np.ndarray]], path: str | os.PathLike,
                 i_rated: float | None = None, title: str = "") -> None:
    """Several runs of one reference overlaid: x_d and each x_p, e, i_v, F_p.

    ``traces`` maps a label (a structure) to arrays ``t``, ``x_d``, ``x_p``,
    ``i_v`` and ``F_p`` (SI units).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    first = next(iter(traces.values()))
    ax[0].plot(first["t"], first["x_d"] * 1e3, color="k", lw=1.0, ls="--", label="x_d")
    for n, (label, tr) in enumerate(traces.items()):
        # equivalent laws draw the same curve: a wide solid line under a dashed one
        style = {"color": f"C{n}", "lw": (3.0, 1.4, 1.0)[n % 3], "ls": ("-", "--", "-")[n % 3]}
        ax[0].plot(tr["t"], tr["x_p"] * 1e3, label=f"x_p {label}", **style)
        ax[1].plot(tr["t"], (tr["x_p"] - tr["x_d"]) * 1e3, label=label, **style)
        ax[2].plot(tr["t"], tr["i_v"] * 1e3, label=label, **style)
        ax[3].plot(tr["t"], tr["F_p"] * 1e-3, label=label, **style)
    if i_rated:
        for sign in (1, -1):
            ax[2].axhline(sign * i_rated * 1e3, color="k", lw=0.5, ls=":")
    for a, unit in zip(ax, ("position [mm]", "e = x_p − x_d [mm]", "i_v [mA] (±i_rated)",
                            "F_p [kN]"), strict=True):
        a.set_ylabel(unit)
        a.grid(alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    ax[-1].set_xlabel("time [s]")
    ax[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def test_peaks(path: str | os.PathLike) -> np.ndarray:
    """A bag's test peaks (``controller/test/peaks``, one message per counted cycle) as
    rows of :data:`~ehydraulic_control.data.topics.TEST_PEAK_NAMES`; empty when it has
    none."""
    from ehydraulic_control.data.topics import TEST_PEAK_NAMES, TEST_PEAKS_TOPIC

    rows = []
    for m in read_messages(path, [TEST_PEAKS_TOPIC]):
        values = dict(zip(m.message.name, m.message.position, strict=False))
        rows.append([values.get(name, math.nan) for name in TEST_PEAK_NAMES])
    return np.array(rows, dtype=float).reshape(-1, 7)


def plot_peaks(peaks: np.ndarray, path: str | os.PathLike, title: str) -> None:
    """Peaks and valleys against their commands over the cycle count (rows of
    TEST_PEAK_NAMES), and their errors; a log count axis beyond 1000 cycles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = peaks
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    ax[0].plot(p[:, 0], p[:, 2] * 1e3, ".", ms=2, label="peak")
    ax[0].plot(p[:, 0], p[:, 3] * 1e3, "-", lw=0.6, label="commanded peak")
    ax[0].plot(p[:, 0], p[:, 5] * 1e3, ".", ms=2, label="valley")
    ax[0].plot(p[:, 0], p[:, 6] * 1e3, "-", lw=0.6, label="commanded valley")
    ax[0].set_ylabel("[mm]")
    ax[0].legend(fontsize=8)
    ax[1].plot(p[:, 0], (p[:, 2] - p[:, 3]) * 1e3, ".", ms=2, label="peak − command")
    ax[1].plot(p[:, 0], (p[:, 5] - p[:, 6]) * 1e3, ".", ms=2, label="valley − command")
    ax[1].set_xlabel("cycle")
    ax[1].set_ylabel("[mm]")
    ax[1].legend(fontsize=8)
    for a in ax:
        a.grid(True, alpha=0.3)
    if len(p) and p[-1, 0] > 1000:
        ax[1].set_xscale("log")
    fig.suptitle(f"{title}: peaks and valleys over the count")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def peak_errors(peaks: np.ndarray) -> dict[str, float]:
    """The largest and the median |peak − command| and |valley − command| [m]."""
    if not len(peaks):
        return {}
    peak, valley = np.abs(peaks[:, 2] - peaks[:, 3]), np.abs(peaks[:, 5] - peaks[:, 6])
    return {"cycles": float(len(peaks)), "peak_max": float(np.max(peak)),
            "peak_median": float(np.median(peak)), "valley_max": float(np.max(valley)),
            "valley_median": float(np.median(valley))}
