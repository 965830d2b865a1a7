"""The station node against a real Foxglove WebSocket client (@foxglove/ws-protocol, node).

plant_sim (lockstep) + controller + recorder + station, each a process; the
client watches the channels, sets k_p, is refused k_o = -1, calls hold, and a
second and a third client misbehave. What the client saw is checked against
the bag the recorder wrote in the same run.
"""

from __future__ import annotations

import json
import math
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rosutil import spin_until
from sensor_msgs.msg import JointState

from ehydraulic_control.data.bag import read_messages
from ehydraulic_control.tools.processes import ros_probe

ROOT = Path(__file__).resolve().parents[2]
NODE_MODULES = Path(sys.prefix) / "node" / "node_modules"
CLIENT = ROOT / "test" / "foxglove" / "station_client.js"

needs_node = pytest.mark.skipif(
    shutil.which("node") is None or not (NODE_MODULES / "@foxglove").is_dir(),
    reason="node and the client library (make venv installs it where npm exists)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@needs_node
def test_a_foxglove_client_watches_tunes_and_holds_the_controller(launch, ros_domain,
                                                                  tmp_path):
    bag = tmp_path / "run.mcap"
    port = _free_port()
    recorder = launch("recorder", "--ros-args", "-p", f"output:={bag}")
    controller = launch("controller", "--ros-args", "-p", "use_sim_time:=true",
                        "-p", "autostart:=true", "-p", "structure:=cascade")
    station = launch("station", "--ros-args", "-p", f"port:={port}", "-p", "decimation:=5")
    with ros_probe(ros_domain, "station_probe") as (node, executor):
        assert spin_until(executor, lambda: node.count_subscribers("/ehydraulic/joint_states")
                          >= 3 and node.count_subscribers("/controller/status") >= 2, 60.0)
    launch("plant_sim", "--ros-args", "-p", "mode:=lockstep", "-p",
           "lockstep_min_subscribers:=2", "-p", "lockstep_timeout_s:=5.0")
    # the recorder hears every node's parameter events before the client sets k_p (they
    # are volatile: a loaded CI-like run set it before the match and the bag lacked it):
    # the recorder's own, the controller's, the station's, plant_sim's and this probe's
    with ros_probe(ros_domain, "station_probe") as (node, executor):
        matched: list[int] = []

        def on_diag(msg):
            for status in msg.status:
                if status.name == "recorder":
                    matched.extend(int(kv.value) for kv in status.values
                                   if kv.key == "matched /parameter_events")

        node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
        assert spin_until(executor, lambda: matched and matched[-1] >= 5, 60.0), matched
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({
        "topics": ["/controller/status", "/ehydraulic/servovalve_current",
                   "/station/tracking"],
        "sets": [["/controller.k_p", 347500.0], ["/controller.k_o", -1.0]],
        "service": "/controller/hold"}))
    result = tmp_path / "seen.json"
    out = subprocess.run(["node", str(CLIENT), f"ws://127.0.0.1:{port}", str(plan), str(result)],
                         capture_output=True, text=True, timeout=180,
                         env={"NODE_PATH": str(NODE_MODULES), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    seen = json.loads(result.read_text())
    assert seen["errors"] == [], seen["errors"]
    assert station.running() and controller.running()
    # the station dies (SIGKILL): the controller goes on answering every sample
    station.stop(sig=signal.SIGKILL)
    killed_at = time.monotonic()
    with ros_probe(ros_domain, "station_probe") as (node, executor):
        after: list[int] = []
        node.create_subscription(JointState, "/controller/status",
                                 lambda m: after.append(m.header.stamp.nanosec), 100)
        assert spin_until(executor, lambda: len(after) >= 200, 60.0), len(after)
    assert controller.running() and time.monotonic() - killed_at < 60.0
    for proc in (controller, recorder):  # the recorder last: the bag complete
        proc.stop(sig=signal.SIGINT)

    # every channel came, and a status the client saw is the bag's status of that stamp
    status = seen["messages"]["/controller/status"]
    assert len(status) >= 5 and len(seen["messages"]["/ehydraulic/servovalve_current"]) >= 5
    recorded = {}
    for m in read_messages(bag, topics=["/controller/status", "/parameter_events"]):
        if m.topic == "/controller/status" and "x_d" in m.message.name:
            recorded[(m.message.header.stamp.sec, m.message.header.stamp.nanosec)] = dict(
                zip(m.message.name, m.message.position, strict=True))
    # what the client saw is in the bag, or the recorder says it never got it: under load
    # DDS drops messages before the recorder (it counts them by their sequence numbers,
    # and its /diagnostics in the bag report them); nothing is missing unaccounted
    first = min(recorded)  # (the recorder may match the status after the station does)
    cycles = [s for s in status if s.get("x_d") is not None
              and (s["stamp"]["sec"], s["stamp"]["nsec"]) >= first]
    both = [s for s in cycles if (s["stamp"]["sec"], s["stamp"]["nsec"]) in recorded]
    dropped = max([int(kv.value) for m in read_messages(bag, topics=["/diagnostics"])
                   for st in m.message.status if st.name == "recorder" for kv in st.values
                   if kv.key == "dropped /controller/status"], default=0)
    assert len(cycles) - len(both) <= dropped and len(both) >= 5, \
        (len(both), len(cycles), dropped)
    for s in both:
        row = recorded[(s["stamp"]["sec"], s["stamp"]["nsec"])]
        for name in ("x_d", "x_p", "i_v", "F_p", "k_p"):
            assert s[name] == row[name], name
    tracking = next(t for t in seen["messages"]["/station/tracking"]
                    if (t["stamp"]["sec"], t["stamp"]["nsec"]) in recorded)
    row = recorded[(tracking["stamp"]["sec"], tracking["stamp"]["nsec"])]
    assert tracking["e_mm"] == pytest.approx((row["x_p"] - row["x_d"]) * 1e3, abs=1e-9)
    assert tracking["i_rated_mA"] == 10.0 and math.isfinite(tracking["saturation"])

    # k_p set from the app: the controller took it, and the bag says so
    assert seen["after /controller.k_p=347500"] == 347500.0
    assert any(s.get("k_p") == 347500.0 for s in status)
    events = [p for m in read_messages(bag, topics=["/parameter_events"])
              if m.message.node == "/controller" for p in m.message.changed_parameters]
    assert any(p.name == "k_p" and p.value.double_value == 347500.0 for p in events)
    # k_o = -1: refused with the node's reason, shown to the client; nothing changed
    assert seen["after /controller.k_o=-1"] == seen["parameters_before"]["/controller.k_o"]
    (refusal,) = [s for s in seen["statuses"] if "k_o" in s["message"]]
    assert refusal["level"] == 2 and "refused" in refusal["message"], refusal
    assert not any(p.name == "k_o" for p in events)
    # hold from the app: the controller's service answered, and the state is HOLD
    (answer,) = seen["services"]
    assert answer["success"], answer
    assert status[-1]["state_name"] == "HOLD", status[-1]
    # a malformed message and a client that vanished: the station said so, served on
    assert seen["served_on"]
    log = station.log()
    assert "Invalid message" in log or "Error receiving" in log, log[-2000:]
