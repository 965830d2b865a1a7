"""A recorded run as arrays: the controller's status, the measurements, gain changes (no rclpy).

Reads bags written by the ``recorder`` node or by ``ros2 bag record -s mcap``
(the readable part of a cut one, too) through :func:`bag.read_messages`.
Times are the messages' header stamps (simulated time in a lockstep run).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from .bag import BagError, RecoveryReport, read_messages
from .metrics import TrackingMetrics, tracking_metrics

__all__ = ["GainChange", "RunData", "load_run", "segment_metrics"]

STATUS_TOPIC = "/controller/status"
JOINT_STATES_TOPIC = "/ehydraulic/joint_states"
PRESSURES_TOPIC = "/ehydraulic/pressures"
PARAMETER_EVENTS_TOPIC = "/parameter_events"
GAIN_NAMES = frozenset({"k_o", "k_p", "k_v", "k1", "k2", "k3", "pid.p", "pid.i", "pid.d",
                        "pid.ff", "structure", "gains_source"})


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


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _parameter_value(value) -> object:
    kinds = {1: "bool_value", 2: "integer_value", 3: "double_value", 4: "string_value"}
    return getattr(value, kinds.get(value.type, "double_value"), None)


def _series(rows: list[tuple[float, dict[str, float]]]) -> tuple[np.ndarray, dict]:
    t = np.array([r[0] for r in rows], dtype=float)
    names = list(dict.fromkeys(n for _, values in rows for n in values))
    return t, {n: np.array([values.get(n, np.nan) for _, values in rows]) for n in names}


def load_run(path: str | os.PathLike, node_name: str = "/controller") -> RunData:
    """Load the controller status, pressures and gain changes of the bag at ``path``."""
    report = RecoveryReport()
    status_rows: list[tuple[float, dict[str, float]]] = []
    pressure_rows: list[tuple[float, dict[str, float]]] = []
    changes: list[GainChange] = []
    counts: dict[str, int] = {}
    topics = (STATUS_TOPIC, PRESSURES_TOPIC, PARAMETER_EVENTS_TOPIC, JOINT_STATES_TOPIC)
    for item in read_messages(path, topics, report):
        counts[item.topic] = counts.get(item.topic, 0) + 1
        msg = item.message
        if item.topic == STATUS_TOPIC:
            status_rows.append((_stamp(msg), dict(zip(msg.name, msg.position, strict=False))))
        elif item.topic == PRESSURES_TOPIC:
            pressure_rows.append((_stamp(msg), dict(zip(msg.name, msg.effort, strict=False))))
        elif item.topic == PARAMETER_EVENTS_TOPIC and msg.node == node_name:
            t = msg.stamp.sec + msg.stamp.nanosec * 1e-9
            for p in msg.changed_parameters:
                if p.name in GAIN_NAMES or p.name.startswith("reference."):
                    changes.append(GainChange(t, p.name, _parameter_value(p.value)))
    if not status_rows:
        raise BagError(f"{path}: no {STATUS_TOPIC} messages (topics found: "
                       f"{', '.join(sorted(counts)) or 'none'}); record the controller's "
                       f"status to analyse a run")
    status_rows.sort(key=lambda r: r[0])
    pressure_rows.sort(key=lambda r: r[0])
    status_t, status = _series(status_rows)
    pressures_t, pressures = _series(pressure_rows) if pressure_rows else (np.empty(0), {})
    return RunData(str(path), status_t, status, pressures_t, pressures, changes, counts,
                   report.truncated, report.reason)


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
