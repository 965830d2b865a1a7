"""The shipped Foxglove layout names only what the station serves."""

from __future__ import annotations

import json
from pathlib import Path

from ehydraulic_control.controller.supervisor import STATE_CODES
from ehydraulic_control.ros.station_node import (
    PRESSURES_VIEW_TOPIC,
    SERVICES,
    TRACKING_TOPIC,
    pressures_view,
    tracking_view,
)

LAYOUT = Path(__file__).resolve().parents[1] / "config" / "foxglove" / "station.json"


def test_every_panel_names_a_channel_field_or_service_of_the_station():
    layout = json.loads(LAYOUT.read_text())
    status = {"x_d": 0.01, "x_p": 0.0099, "e": -1e-4, "v_p": 0.0, "F_p": 100.0,
              "F_pd": 110.0, "i_v": 0.001, "state": 2.0}
    fields = {TRACKING_TOPIC: set(tracking_view(status, 0.01)),
              PRESSURES_VIEW_TOPIC: set(pressures_view(("p_b", "p_t", "p_s", "p_r"),
                                                       (1e6, 2e6, 21e6, 0.3e6)))}
    configs = layout["configById"]
    plotted = set()
    for key, config in configs.items():
        if key.startswith("Plot!"):
            for path in config["paths"]:
                topic, field = path["value"].split(".", 1)
                assert field.removesuffix(".@negative") in fields[topic], path["value"]
                plotted.add(field)
        if key.startswith("CallService!"):
            node, name = config["serviceName"].rsplit("/", 1)
            assert node == "/controller" and name in SERVICES, config["serviceName"]
        if key.startswith("Indicator!"):
            topic, field = config["path"].split(".", 1)
            assert field in fields[topic]
            assert {r["rawValue"] for r in config["rules"]} == set(STATE_CODES)
    # what the issue asks the station to show: x_d/x_p, e, i_v against ±i_rated, pressures
    assert {"x_d_mm", "x_p_mm", "e_mm", "i_v_mA", "i_rated_mA", "p_b_MPa"} <= plotted
    assert {k.split("!")[0] for k in configs} >= {"Plot", "Parameters", "CallService",
                                                   "Indicator"}
    # every panel the layout tree places is configured, and every configured one placed
    def leaves(node):
        return [node] if isinstance(node, str) else [*leaves(node["first"]),
                                                    *leaves(node["second"])]
    assert sorted(leaves(layout["layout"])) == sorted(configs)
