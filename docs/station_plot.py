"""Draw the station layout's plots from a recorded run: the picture in docs/station.md.

Each Plot panel of ``config/foxglove/station.json`` becomes an axis, with the
series its message paths name, computed from the bag as the station computes
its channels (``station_node.tracking_view``, ``pressures_view``).

    .venv/bin/python docs/station_plot.py runs/demo-*.mcap docs/station.png
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.data.bag import read_messages
from ehydraulic_control.ros.station_node import (
    PRESSURES_VIEW_TOPIC,
    TRACKING_TOPIC,
    pressures_view,
    tracking_view,
)

LAYOUT = Path(__file__).resolve().parents[1] / "config" / "foxglove" / "station.json"


def series(bag: Path) -> dict[str, list[tuple[float, dict]]]:
    """The station's derived channels over the run: topic -> [(t, message)]."""
    i_rated = default_rig().i_rated
    out: dict[str, list[tuple[float, dict]]] = {TRACKING_TOPIC: [], PRESSURES_VIEW_TOPIC: []}
    for m in read_messages(bag, topics=["/controller/status", "/ehydraulic/pressures"]):
        t = m.message.header.stamp.sec + m.message.header.stamp.nanosec * 1e-9
        if m.topic == "/controller/status" and "x_d" in m.message.name:
            values = dict(zip(m.message.name, m.message.position, strict=True))
            out[TRACKING_TOPIC].append((t, tracking_view(values, i_rated)))
        elif m.topic == "/ehydraulic/pressures":
            out[PRESSURES_VIEW_TOPIC].append((t, pressures_view(m.message.name,
                                                                m.message.effort)))
    return out


def value(message: dict, field: str) -> float:
    negative = field.endswith(".@negative")
    v = message.get(field.removesuffix(".@negative"))
    return float("nan") if v is None else (-v if negative else v)


def main(bag: str, png: str) -> None:
    layout = json.loads(LAYOUT.read_text())
    data = series(Path(bag))
    plots = [(k, c) for k, c in layout["configById"].items() if k.startswith("Plot!")]
    fig, axes = plt.subplots(len(plots), 1, figsize=(10, 2.4 * len(plots)), sharex=True)
    t0 = data[TRACKING_TOPIC][0][0]
    for ax, (_, config) in zip(axes, plots, strict=True):
        for path in config["paths"]:
            topic, field = path["value"].split(".", 1)
            rows = data[topic]
            ax.plot([t - t0 for t, _ in rows], [value(m, field) for _, m in rows],
                    label=path["label"], ls=":" if "rated" in field else "-")
        ax.set_title(config["title"], fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"The station layout's plots, from {Path(bag).name}", fontsize=10)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    print(f"wrote {png}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
