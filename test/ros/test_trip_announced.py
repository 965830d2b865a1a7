"""A trip without input still tells the truth: plant_sim + controller + recorder over DDS.

A position dropout and a stopped plant_sim (SIGSTOP) trip the stale-data
interlock with no measurement arriving: the controller announces FAULT with
its cause on /controller/status and commands 0 A at once, stamped with its own
clock; the status goes on while nothing arrives; reset → enable → start runs
again; the bag holds the announcement. A trip is never early: the stamps show a full
stale limit without the missing data. How late it comes depends on how busy the machine
is, so that is measured in benchmarks/stale_trip.py.
"""

from __future__ import annotations

import signal
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rosutil import command_until, set_params, spin_until, trigger_clients
from sensor_msgs.msg import JointState

from ehydraulic_control.controller.supervisor import CAUSE_CODES, STATE_CODES, STATES
from ehydraulic_control.data.analysis import load_run
from ehydraulic_control.data.bag import read_messages

FAULT, RUN = float(STATE_CODES["FAULT"]), float(STATE_CODES["RUN"])
STALE = float(CAUSE_CODES["stale_data"])
STALE_PERIODS = 500  # at the node's 1 kHz: a 0.5 s limit


def _watch(node):
    seen = {"cycles": [], "events": [], "currents": [], "pressures": []}

    def on_status(msg):
        values = dict(zip(msg.name, msg.position, strict=True))
        ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        seen["cycles" if "x_d" in values else "events"].append((ns, values))

    def on_current(msg):
        ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        seen["currents"].append((ns, msg.effort[0]))

    def on_pressures(msg):
        seen["pressures"].append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)

    def on_diag(msg):
        for status in msg.status:
            if status.name == "recorder":
                seen["recorder"] = {kv.key for kv in status.values}

    seen["recorder"] = set()
    node.create_subscription(JointState, "/controller/status", on_status, 5000)
    node.create_subscription(JointState, "/ehydraulic/servovalve_current", on_current, 5000)
    node.create_subscription(JointState, "/ehydraulic/pressures", on_pressures, 5000)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    return seen


def _state(seen) -> float:
    """The state of the newest status (a cycle's or an event's, by stamp)."""
    latest = max((seen["cycles"][-1:] + seen["events"][-1:]), key=lambda m: m[0],
                 default=(0, {"state": float("nan")}))
    return latest[1]["state"]


def _announced_fault(seen, since: int):
    return next(((ns, v) for ns, v in seen["events"] if ns > since and v["state"] == FAULT),
                None)


@pytest.mark.parametrize("fault", ["dropout", "pressure_dropout", "sigstop"])
def test_a_stale_trip_is_announced_with_zero_current(ros, launch, tmp_path, fault):
    node, executor = ros
    seen = _watch(node)
    bag = tmp_path / "trip.mcap"
    rec = launch("recorder", "--ros-args", "-p", f"output:={bag}")
    sim = launch("plant_sim", "--ros-args", "-p", "command_timeout_s:=5.0")
    # PID: the realtime loop through DDS has a varying delay the near-IO law does not take
    launch("controller", "--ros-args", "-p", "autostart:=true", "-p", "structure:=pid",
           "-p", "reference.amplitude:=0.0", "-p", f"limits.stale_periods:={STALE_PERIODS}",
           "-p", "limits.tracking_error_max:=0.05",  # this test is about stale data:
           "-p", "limits.delay_periods:=100000")  # no delay trip on a loaded machine either
    assert spin_until(executor, lambda: any(v["state"] == RUN for _, v in seen["cycles"][-5:]),
                      60.0), [(v["state"], v["cause"]) for _, v in seen["cycles"][-3:]]
    # the recorder hears the controller before the fault comes (its channels exist)
    assert spin_until(executor, lambda: {"count /controller/status",
                                         "count /ehydraulic/servovalve_current"}
                      <= seen["recorder"], 30.0), rec.log()
    if fault == "dropout":  # the restart's clients, discovered before the load of the trip
        trigger_clients(node, *(f"/controller/{n}" for n in ("reset", "enable", "start")))
    t_trip = seen["cycles"][-1][0]
    if fault == "dropout":
        assert set_params(node, executor, "/plant_sim",
                          [Parameter("fault.position", value="dropout")])[0].successful
    elif fault == "pressure_dropout":  # the positions go on: the cycle's own check trips
        assert set_params(node, executor, "/plant_sim",
                          [Parameter("fault.pressure", value="dropout")])[0].successful
    else:
        sim.signal(signal.SIGSTOP)
    limit_ns = STALE_PERIODS * 1_000_000
    try:
        if fault == "pressure_dropout":
            # a cycle says it: FAULT on the position sample that found the pressures stale
            assert spin_until(executor, lambda: any(
                v["state"] == FAULT for ns, v in seen["cycles"] if ns > t_trip), 20.0)
            ns, values = next((ns, v) for ns, v in seen["cycles"]
                              if ns > t_trip and v["state"] == FAULT)
            assert values["cause"] == STALE and values["i_v"] == 0.0
            assert spin_until(executor, lambda: (ns, 0.0) in seen["currents"], 10.0)
            # not early: the sample that tripped came a full limit after the last pressures
            # (a pressure message this probe missed would only be later still)
            last = max(p for p in seen["pressures"] if p <= ns)
            assert ns - last > limit_ns, (ns - last) * 1e-6
            return
        assert spin_until(executor, lambda: _announced_fault(seen, t_trip) is not None, 20.0)
        ns, values = _announced_fault(seen, t_trip)
        assert values["cause"] == STALE and values["i_v"] == 0.0
        # not early: a full limit after the last sample the controller answered (its own
        # receipt of it, which the limit counts from, comes after the sample's stamp)
        last = max(c for c, _ in seen["cycles"] if c <= ns)
        assert ns - last >= limit_ns, (ns - last) * 1e-6
        # the zero current is commanded with the announcement, stamped alike
        assert spin_until(executor, lambda: (ns, 0.0) in seen["currents"], 10.0)
        # nothing arrives, and the status goes on (status_idle_hz): never a stale RUN
        n = len(seen["events"])
        assert spin_until(executor, lambda: len(seen["events"]) >= n + 3, 10.0)
        assert all(v["state"] == FAULT and v["cause"] == STALE for _, v in seen["events"][n:])
    finally:
        if fault == "sigstop":
            sim.signal(signal.SIGCONT)
        else:
            name = "fault.position" if fault == "dropout" else "fault.pressure"
            set_params(node, executor, "/plant_sim", [Parameter(name, value="none")])

    if fault != "dropout":
        return  # the restart and the bag: checked on the dropout
    # each command until the status shows its state (a refusal while the measurements
    # come back, or an answer DDS lost on a loaded machine, is followed by another call);
    # a machine with every core busy can stall plant_sim past the stale limit again
    # after the restart: then the sequence starts over from the state the status shows
    following = {"FAULT": "reset", "DISABLED": "enable", "HOLD": "start"}
    deadline = time.monotonic() + 90.0
    while _state(seen) != RUN and time.monotonic() < deadline:
        state = STATES[int(_state(seen))]
        command_until(node, executor, f"/controller/{following[state]}",
                      lambda state=state: _state(seen) != STATE_CODES[state],
                      min(30.0, max(0.0, deadline - time.monotonic())))
    assert _state(seen) == RUN, STATES[int(_state(seen))]
    rec.stop(sig=signal.SIGINT)
    run = load_run(bag)  # the announcement between cycles is in the bag, with its 0 A
    assert any(state == FAULT and cause == STALE for _, state, cause in run.events)
    zero = [m for m in read_messages(bag, ["/ehydraulic/servovalve_current"])
            if m.message.header.stamp.sec * 10**9 + m.message.header.stamp.nanosec == ns]
    assert zero and zero[0].message.effort[0] == 0.0
