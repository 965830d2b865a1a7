"""Draw docs/node_graph.png: the processes and topics of the two set-ups.

    .venv/bin/python docs/node_graph.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

OUT = Path(__file__).resolve().parent / "node_graph.png"

NODES = {  # name: (x, y, note)
    "plant_sim\nor can_bridge": (0.15, 0.55, "the rig: simulated,\nor the CANopen master"),
    "controller": (0.62, 0.55, "near-IO, cascade,\nforce, PID"),
    "recorder": (0.62, 0.12, "MCAP bag"),
    "virtual_rig": (0.15, 0.12, "CANopen devices\n(simulated rig, in place of a real one)"),
}
EDGES = [  # (from, to, label, curve)
    ("plant_sim\nor can_bridge", "controller", "/ehydraulic/joint_states\n/ehydraulic/pressures",
     0.25),
    ("controller", "plant_sim\nor can_bridge", "/ehydraulic/servovalve_current", 0.25),
    ("controller", "recorder", "/controller/status, /diagnostics,\nevery topic above", 0.0),
    ("virtual_rig", "plant_sim\nor can_bridge", "CAN: SYNC, PDOs,\nheartbeats", 0.0),
]


def main() -> None:
    fig, ax = plt.subplots(figsize=(9, 5.2))
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 0.8)
    ax.axis("off")
    w, h = 0.2, 0.11
    for name, (x, y, note) in NODES.items():
        ax.add_patch(FancyBboxPatch((x - w / 2, y - h / 2), w, h,
                                    boxstyle="round,pad=0.01", fc="#dce9f5", ec="#1f4e79"))
        ax.text(x, y + 0.01, name, ha="center", va="center", fontsize=10, weight="bold")
        ax.text(x, y - h / 2 - 0.045, note, ha="center", va="center", fontsize=8,
                color="#444")
    for a, b, label, curve in EDGES:
        (xa, ya, _), (xb, yb, _) = NODES[a], NODES[b]
        arrow = FancyArrowPatch((xa, ya), (xb, yb), connectionstyle=f"arc3,rad={curve}",
                                arrowstyle="-|>", mutation_scale=14, shrinkA=40, shrinkB=40,
                                color="#1f4e79")
        ax.add_patch(arrow)
        mx, my = (xa + xb) / 2, (ya + yb) / 2
        if curve:
            my += -0.16 if xa < xb else 0.16
        ax.text(mx + (0.0 if curve else 0.02), my, label, ha="center" if curve else "left",
                va="center", fontsize=8, family="monospace")
    ax.set_title("ehydraulic_control: processes and topics (DDS on one machine)", fontsize=11)
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
