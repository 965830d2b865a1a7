"""controller node: live tuning through the parameter services, interlocks, services."""

from __future__ import annotations

import itertools
import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from rosutil import in_process, set_params, spin_until
from sensor_msgs.msg import JointState

from ehydraulic_control.core.model import static_equilibrium
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.ros.io import joint_state, time_from_ns

RIG = default_rig()
P_B, P_T, _ = static_equilibrium(RIG)


class Rig:
    """The probe plays the rig: it sends a measurement and waits for the answer."""

    def __init__(self, node, executor):
        self.node, self.executor = node, executor
        self.pub_joints = node.create_publisher(JointState, "/ehydraulic/joint_states", 10)
        self.pub_press = node.create_publisher(JointState, "/ehydraulic/pressures", 10)
        self.commands: dict[int, float] = {}
        self.status: dict[int, dict[str, float]] = {}
        self.events: list[tuple[int, dict[str, float]]] = []
        self.diag: dict[str, object] = {}
        self.k = 0
        node.create_subscription(JointState, "/ehydraulic/servovalve_current",
                                 self._on_command, 100)
        node.create_subscription(JointState, "/controller/status", self._on_status, 100)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)

    def _on_command(self, msg):
        self.commands[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = msg.effort[0]

    def _on_status(self, msg):
        ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        values = dict(zip(msg.name, msg.position, strict=True))
        if "x_d" in values:  # a control cycle
            self.status[ns] = values
        else:  # announced between cycles: a state change, or the idle status
            self.events.append((ns, values))

    def _on_diag(self, msg):
        for s in msg.status:
            self.diag[s.name] = s

    def send(self, x=0.0, v=0.0, p_b=P_B, p_t=P_T, *, joints=None, pressures=None,
             wait=True, with_pressures=True) -> float | None:
        """One sample at t = k ms; returns the command that answers it."""
        self.k += 1
        ns = self.k * 1_000_000
        stamp = time_from_ns(ns)
        if with_pressures:
            self.pub_press.publish(pressures or joint_state(stamp, ("p_b", "p_t"),
                                                            effort=(p_b, p_t)))
        msg = joints or joint_state(stamp, ("piston",), position=(x,), velocity=(v,))
        msg.header.stamp = stamp
        self.pub_joints.publish(msg)
        if not wait:
            return None
        assert spin_until(self.executor, lambda: ns in self.commands and ns in self.status,
                          10.0), "no answer"
        return self.commands[ns]

    def service(self, name: str, x: float = 0.0):
        """Call ~/name with a fresh measurement at ``x`` just before (enable needs it)."""
        from std_srvs.srv import Trigger

        clients = self.__dict__.setdefault("clients", {})  # one per service (rosutil)
        if name not in clients:
            clients[name] = self.node.create_client(Trigger, f"/controller/{name}")
        client = clients[name]
        assert client.wait_for_service(timeout_sec=20.0)
        self.send(x=x)
        future = client.call_async(Trigger.Request())
        assert spin_until(self.executor, future.done, 20.0)
        return future.result()

    def connect(self, proc):
        node = self.node
        assert spin_until(self.executor, lambda: node.count_subscribers(
            "/ehydraulic/joint_states") > 0 and node.count_publishers(
            "/ehydraulic/servovalve_current") > 0, 30.0), proc.log()
        spin_until(self.executor, lambda: False, 0.5)
        for _ in range(50):  # until the first answer arrives (discovery settled)
            self.send(wait=False)
            if spin_until(self.executor, lambda: len(self.commands) > 0, 0.2):
                break


@pytest.fixture
def controller(ros, launch):
    node, executor = ros
    # the probe answers each sample at once, as lockstep does: no delay to predict; the
    # paper's law, whose current at rest is not zero (the node's default PID's is)
    proc = launch("controller", "--ros-args", "-p", "limits.stale_periods:=1000",
                  "-p", "reference.type:=hold", "-p", "delay_samples:=0",
                  "-p", "structure:=io_linearizing")
    rig = Rig(node, executor)
    rig.connect(proc)
    return proc, rig


def _set(rig, *params, atomically=False):
    return set_params(rig.node, rig.executor, "/controller", list(params), atomically)


def test_positions_without_pressures_trip_as_stale_data(controller):
    """Positions go on, pressures stop: after stale_periods (1000) the controller trips."""
    from ehydraulic_control.controller.supervisor import CAUSE_CODES, STATE_CODES

    _, rig = controller
    assert rig.service("enable").success
    for _ in range(1100):
        rig.send(x=0.0, wait=False, with_pressures=False)
        rig.executor.spin_once(timeout_sec=0.0)

    def faulted() -> bool:
        return bool(rig.status) and rig.status[max(rig.status)]["state"] == STATE_CODES["FAULT"]

    assert spin_until(rig.executor, faulted, 20.0)
    last = rig.status[max(rig.status)]
    assert last["cause"] == CAUSE_CODES["stale_data"] and last["i_v"] == 0.0
    assert spin_until(rig.executor, lambda: "controller" in rig.diag and "no pressure "
                      "measurement" in rig.diag["controller"].message, 10.0)


def test_live_tuning(controller):
    proc, rig = controller
    assert rig.service("enable").success
    assert rig.service("start").success
    before = rig.send(x=0.001)
    again = rig.send(x=0.001)
    assert again == pytest.approx(before, rel=1e-9)

    # accepted: the next cycle uses the new gain; an integer is taken as a double
    (result,) = _set(rig, Parameter("k_p", value=5.0e5))
    assert result.successful
    after = rig.send(x=0.001)
    assert after != pytest.approx(before, rel=1e-6)
    (result,) = _set(rig, Parameter("k_o", value=300))
    assert result.successful
    rig.send(x=0.001)
    assert rig.status[max(rig.status)]["k_o"] == 300.0

    # rejected: negative, NaN, wrong type, unknown structure, unstable at 1 kHz
    for param, words in [
        (Parameter("k_o", value=-5.0), "out of range"),
        (Parameter("k_v", value=math.nan), "value: nan"),
        (Parameter("k_p", value="stiff"), "type"),
        (Parameter("structure", value="fuzzy"), "must be one of"),
        (Parameter("k_o", value=5000.0), "1000 Hz"),
    ]:
        (result,) = _set(rig, param)
        assert not result.successful, param.name
        assert words in result.reason, result.reason
    unchanged = rig.send(x=0.001)
    status = rig.status[max(rig.status)]
    assert (status["k_o"], status["k_p"]) == (300.0, 5.0e5)
    assert unchanged == pytest.approx(rig.send(x=0.001), rel=1e-9)

    # atomic: three gains land in one cycle
    (result,) = _set(rig, Parameter("k_o", value=200.0), Parameter("k_p", value=4.448e5),
                     Parameter("k_v", value=4448.0), atomically=True)
    assert result.successful
    rig.send(x=0.001)
    status = rig.status[max(rig.status)]
    assert (status["k_o"], status["k_p"], status["k_v"]) == (200.0, 4.448e5, 4448.0)
    # k1..k3 are derived unless gains_source is io
    (result,) = _set(rig, Parameter("k1", value=1e6))
    assert not result.successful and "gains_source" in result.reason
    (result,) = _set(rig, Parameter("gains_source", value="io"), Parameter("k1", value=8e6),
                     Parameter("k2", value=1.2e5), Parameter("k3", value=600.0),
                     atomically=True)
    assert result.successful
    rig.send(x=0.001)
    assert rig.status[max(rig.status)]["k3"] == pytest.approx(600.0)
    assert proc.proc.poll() is None


def test_a_repeated_sample_gets_the_same_answer_without_a_second_cycle(controller):
    """The bridge sends an unanswered lockstep sample again: the law steps once on it."""
    _, rig = controller
    assert rig.service("enable").success
    assert rig.service("start").success
    rig.send(x=0.001)
    answers: list[float] = []
    rig.node.create_subscription(JointState, "/ehydraulic/servovalve_current",
                                 lambda m: answers.append(m.effort[0]), 100)
    first = rig.send(x=0.002)
    ns = rig.k * 1_000_000
    cycles = len(rig.status)
    statuses = [rig.status[ns]]
    rig.k -= 1  # the same stamp again, with another position (a repeat is not re-read)
    del rig.commands[ns]
    again = rig.send(x=0.003)
    assert again == first and first != 0.0
    assert len(rig.status) == cycles and rig.status[ns] == statuses[0]  # no second status
    # the next stamp is a cycle of its own again
    assert rig.send(x=0.003) != first and len(rig.status) == cycles + 1
    assert spin_until(rig.executor, lambda: "controller" in rig.diag and any(
        kv.key == "repeated" and int(kv.value) >= 1
        for kv in rig.diag["controller"].values), 10.0)


@pytest.mark.parametrize(("kind", "cause"), [
    ("nan_position", "is nan"),
    ("missing_pressure", "no channel named 'p_t'"),
    ("wrong_name", "no channel named 'piston'"),
    ("empty", "position[0] for 'piston' missing"),
    ("position_limit", "outside soft limits"),
    ("pressure_limit", "pressure p_b"),
    ("stale", "stale sensor data"),
])
def test_interlocks(controller, kind, cause):
    proc, rig = controller
    rig.send()
    assert rig.service("enable").success
    assert rig.send() != 0.0  # HOLD: the law holds the position
    stamp = time_from_ns(0)
    if kind == "nan_position":
        current = rig.send(x=math.nan)
    elif kind == "missing_pressure":
        rig.send(pressures=joint_state(stamp, ("p_b",), effort=(P_B,)), wait=False)
        spin_until(rig.executor, lambda: False, 0.3)
        current = rig.send()
    elif kind == "wrong_name":
        current = rig.send(joints=joint_state(stamp, ("rod",), position=(0.0,)))
    elif kind == "empty":
        current = rig.send(joints=joint_state(stamp, ("piston",)))
    elif kind == "position_limit":
        current = rig.send(x=0.072)
    elif kind == "pressure_limit":
        current = rig.send(p_b=24e6)
    else:  # stop sending: the timer must notice
        n = len(rig.commands)
        assert spin_until(rig.executor, lambda: len(rig.commands) > n, 5.0)
        current = rig.commands[max(rig.commands)] if rig.commands else None
    assert spin_until(rig.executor, lambda: "controller" in rig.diag
                      and "FAULT" in rig.diag["controller"].message, 5.0)
    status = rig.diag["controller"]
    assert cause in status.message, status.message
    assert status.level == DiagnosticStatus.ERROR
    if kind in ("nan_position", "wrong_name", "empty", "pressure_limit", "stale",
                "missing_pressure"):
        assert current == 0.0  # action disable: zero current
    else:
        assert current != 0.0  # action hold: the law holds the position
    assert proc.proc.poll() is None
    response = rig.service("reset")
    assert response.success and "DISABLED" in response.message
    rig.send()
    assert rig.service("enable").success
    rig.send()
    assert rig.status[max(rig.status)]["state"] == 1.0  # HOLD again


def test_segments_setpoint_and_force_references(ros, launch):
    """Segments run from the present position; setpoints pass the prefilter; force mode."""
    node, executor = ros
    proc = launch("controller", "--ros-args", "-p", "limits.stale_periods:=1000",
                  "-p", "delay_samples:=0", "-p", "reference.type:=segments",
                  "-p", "reference.segments:=[0.003, 0.05, 0.003, 0.02, -0.002, 0.05]")
    rig = Rig(node, executor)
    rig.connect(proc)
    x0 = 0.001
    rig.send(x=x0)
    assert rig.service("enable", x=x0).success
    response = rig.service("start", x=x0)
    assert response.success and "segments" in response.message
    t_start = max(rig.status)
    for _ in range(130):
        rig.send(x=x0)
    x_d = {round((ns - t_start) / 1e6): s["x_d"] for ns, s in rig.status.items()
           if ns > t_start}
    assert x_d[1] == pytest.approx(x0, abs=1e-6)  # no jump at the start
    assert x_d[50] == pytest.approx(x0 + 0.003, abs=1e-9)  # end of segment 1
    assert x_d[70] == pytest.approx(x0 + 0.003, abs=1e-9)  # held for segment 2
    assert x_d[120] == pytest.approx(x0 - 0.002, abs=1e-9)  # end of segment 3

    # A setpoint stream: the 4th-order prefilter, from the present position.
    rig.send(x=x0)
    setpoint = node.create_publisher(JointState, "/controller/setpoint", 10)
    assert spin_until(executor, lambda: setpoint.get_subscription_count() > 0, 10.0)
    setpoint.publish(joint_state(time_from_ns(0), ("piston",), position=(x0 + 0.004,)))
    for _ in range(500):  # samples until x_d leaves x0 upward: the setpoint was taken
        rig.send(x=x0)  # (the segments before ended at x0 - 2 mm)
        if rig.status[max(rig.status)]["x_d"] > x0:
            break
    first = max(rig.status)
    for _ in range(400):
        rig.send(x=x0)
    trace = [s["x_d"] for ns, s in sorted(rig.status.items()) if ns > first]
    assert max(abs(b - a) for a, b in itertools.pairwise(trace)) < 1e-4
    assert trace[-1] == pytest.approx(x0 + 0.004, abs=1e-4)
    assert trace == sorted(trace)  # a prefiltered step does not overshoot

    # The force structure: the inner loop (22) alone, from the present force.
    assert rig.service("hold", x=x0).success
    (result,) = _set(rig, Parameter("structure", value="force"),
                     Parameter("reference.type", value="tanh_step"),
                     Parameter("reference.force_amplitude", value=-500.0), atomically=True)
    assert result.successful, result.reason
    assert rig.service("start", x=x0).success
    start = max(rig.status)
    for _ in range(200):
        rig.send(x=x0)
    run = [s for ns, s in sorted(rig.status.items()) if ns > start]
    F_p = RIG.A_b * P_B - RIG.A_t * P_T
    assert run[0]["F_pd"] == pytest.approx(F_p, abs=1.0)
    assert run[-1]["F_pd"] == pytest.approx(F_p - 500.0, abs=5.0)
    assert math.isnan(run[-1]["x_d"]) and math.isfinite(run[-1]["e_F"])
    assert rig.commands[max(rig.commands)] < 0.0  # less force: the current goes negative
    (result,) = _set(rig, Parameter("k_o", value=900.0))
    assert not result.successful and "k_o <= 500" in result.reason


def test_sample_rate_parameters(controller):
    """Predictor, sampled force loop, integral: validated by the discrete-time check."""
    proc, rig = controller
    assert rig.service("enable").success
    assert rig.service("start").success
    before = rig.send(x=0.001)
    (result,) = _set(rig, Parameter("delay_samples", value=1),
                     Parameter("sampled_force_loop", value=True),
                     Parameter("structure", value="cascade"), atomically=True)
    assert result.successful, result.reason
    after = rig.send(x=0.001)
    assert math.isfinite(after) and after != pytest.approx(before, rel=1e-6)
    (result,) = _set(rig, Parameter("k_p", value=4e7), Parameter("k_v", value=4e4),
                     atomically=True)
    assert not result.successful
    assert "1 sample(s) of delay" in result.reason
    assert "largest a that passes" in result.reason
    (result,) = _set(rig, Parameter("k_i", value=3e6), Parameter("friction_slope_max",
                                                                 value=2000), atomically=True)
    assert result.successful, result.reason
    rig.send(x=0.001)
    (result,) = _set(rig, Parameter("delay_samples", value=-1))
    assert not result.successful
    # the valve-aware force loop, live: the one-step loop through the valve is refused by
    # the gain check, the horizon through it is taken; a valve above Nyquist is refused
    (result,) = _set(rig, Parameter("valve_bandwidth_hz", value=150.0))
    assert not result.successful and "unstable" in result.reason, result.reason
    (result,) = _set(rig, Parameter("valve_bandwidth_hz", value=150.0),
                     Parameter("horizon", value=4), Parameter("rate_penalty", value=0.1),
                     atomically=True)
    assert result.successful, result.reason
    assert math.isfinite(rig.send(x=0.001))
    (result,) = _set(rig, Parameter("rate_penalty", value=0.3))
    assert result.successful, result.reason
    (result,) = _set(rig, Parameter("valve_bandwidth_hz", value=700.0))
    assert not result.successful and "Nyquist 500 Hz" in result.reason, result.reason
    assert proc.proc.poll() is None


def test_a_control_rate_that_differs_from_the_samples_is_refused(controller):
    """The samples' stamps give the rig's rate: a live control_rate_hz that differs from
    it is refused naming both, and so is a start when the rig's rate changed."""
    _, rig = controller
    for _ in range(60):  # the probe's samples come every 1 ms (each answered: none lost)
        rig.send()
    (result,) = _set(rig, Parameter("control_rate_hz", value=500.0))
    assert not result.successful
    assert result.reason == ("control_rate_hz = 500 Hz, but the samples come at 1000 Hz "
                             "(their stamps): set control_rate_hz to the rig's rate"), result
    (result,) = _set(rig, Parameter("control_rate_hz", value=1020.0))  # within 5 %
    assert result.successful, result.reason
    assert rig.service("enable").success
    for _ in range(600):  # the rig now samples every 2 ms: most of the last 1000
        rig.k += 1
        rig.send()
    refused = rig.service("start")
    assert not refused.success
    assert refused.message.startswith("start refused: control_rate_hz = 1020 Hz, but the "
                                      "samples come at 500 Hz"), refused.message


def test_the_measured_delay_is_reported_and_start_refuses_an_uncovered_one(controller):
    """The valve side's reports give the delay (/diagnostics); ~/start and the gain check
    take the median; a lasting delay outside what the law covers trips as 'delay'."""
    from ehydraulic_control.controller.supervisor import CAUSE_CODES, STATE_CODES
    from ehydraulic_control.data.topics import APPLIED_NAMES, APPLIED_TOPIC

    proc, rig = controller
    # a predictor that stays where it is set (delay_follow off; the next test follows)
    (result,) = _set(rig, Parameter("delay_samples", value=1),  # nothing measured yet
                     Parameter("delay_follow", value=False), atomically=True)
    assert result.successful, result.reason
    pub = rig.node.create_publisher(JointState, APPLIED_TOPIC, 1000)
    assert spin_until(rig.executor, lambda: pub.get_subscription_count() > 0, 20.0)

    def report(n: int, delay: int, names=APPLIED_NAMES) -> None:
        for _ in range(n):
            pub.publish(joint_state(time_from_ns(rig.k * 1_000_000), names,
                                    position=(0.0, delay * 1e-3)))
            rig.executor.spin_once(timeout_sec=0.0)

    def diag(**expected) -> bool:
        rig.send(wait=False)  # the rig goes on measuring meanwhile (no stale data)
        if "controller" not in rig.diag:
            return False
        values = {kv.key: kv.value for kv in rig.diag["controller"].values}
        return all(values.get(k) == str(v) for k, v in expected.items())

    report(300, 3)  # a path three samples late: the controller (delay_samples 1) says so
    assert spin_until(rig.executor, lambda: diag(delay_reports=300, delay_p50=3, delay_p99=3,
                                                 delay_covered="0..1"), 20.0), rig.diag
    assert rig.diag["controller"].level == DiagnosticStatus.WARN
    assert "measured delay is 3 samples" in rig.diag["controller"].message
    assert rig.service("enable").success  # HOLD is allowed: the trip watches it
    refused = rig.service("start")
    assert not refused.success
    assert refused.message.startswith("start refused: the loop's measured delay is 3 samples "
                                      "(median; p99 3, max 3), the law covers 0..1 "
                                      "(delay_samples 1)"), refused.message
    # the gain check runs at the measured delay: near-IO predicting 1 is lost at 3
    (result,) = _set(rig, Parameter("k_p", value=6.0e5))
    assert not result.successful
    assert "3 sample(s) of delay (measured; the law predicts 1)" in result.reason, result.reason

    report(500, 1)  # the path recovers: the median of the 800 is 1
    assert spin_until(rig.executor, lambda: diag(delay_reports=800, delay_p50=1), 20.0)
    assert rig.service("start").success
    (result,) = _set(rig, Parameter("k_p", value=6.0e5))
    assert result.successful, result.reason

    report(3, 1, names=("i_v",))  # a malformed report: counted, no trip
    assert spin_until(rig.executor, lambda: diag(bad_reports=3), 20.0)
    rig.send()
    assert rig.status[max(rig.status)]["state"] == STATE_CODES["RUN"]

    report(51, 4)  # 51 of the last 100 at 4: past limits.delay_periods (50), a trip

    def tripped() -> bool:
        return any(v["state"] == STATE_CODES["FAULT"] for _, v in rig.events)

    assert spin_until(rig.executor, tripped, 20.0)
    fault = next(v for _, v in rig.events if v["state"] == STATE_CODES["FAULT"])
    assert fault["cause"] == CAUSE_CODES["delay"]
    assert spin_until(rig.executor, lambda: "controller" in rig.diag and "transport delay: "
                      "51 of the last 100" in rig.diag["controller"].message, 10.0)
    assert proc.proc.poll() is None


def test_a_following_predictor_moves_to_the_measured_delay(controller):
    """delay_follow (the node's default): reports of a lasting delay the law covers once
    it predicts over it move the predictor there (/diagnostics delay_samples, the log),
    start is taken and a gain change is checked there; one past FOLLOW_MAX still trips."""
    from ehydraulic_control.controller.delay import FOLLOW_MAX, FOLLOW_NEEDED
    from ehydraulic_control.controller.supervisor import CAUSE_CODES, STATE_CODES
    from ehydraulic_control.data.topics import APPLIED_NAMES, APPLIED_TOPIC

    proc, rig = controller
    (result,) = _set(rig, Parameter("delay_samples", value=1))
    assert result.successful, result.reason
    pub = rig.node.create_publisher(JointState, APPLIED_TOPIC, 1000)
    assert spin_until(rig.executor, lambda: pub.get_subscription_count() > 0, 20.0)

    def report(n: int, delay: int) -> None:
        for _ in range(n):
            pub.publish(joint_state(time_from_ns(rig.k * 1_000_000), APPLIED_NAMES,
                                    position=(0.0, delay * 1e-3)))
            rig.executor.spin_once(timeout_sec=0.0)

    def diag(**expected) -> bool:
        rig.send(wait=False)
        if "controller" not in rig.diag:
            return False
        values = {kv.key: kv.value for kv in rig.diag["controller"].values}
        return all(values.get(k) == str(v) for k, v in expected.items())

    assert spin_until(rig.executor, lambda: diag(delay_follow="1,2,3,4", delay_moves=0,
                                                 delay_samples=1), 20.0), rig.diag
    report(300, 3)
    assert spin_until(rig.executor, lambda: diag(delay_samples=3, delay_moves=1,
                                                 delay_covered="3..3"), 20.0), rig.diag
    assert "the predictor moves from 1 to 3" in proc.log()
    assert rig.service("enable").success
    assert rig.service("start").success  # covered now: nothing refused
    checked = proc.log().count("delay checks: ")
    (result,) = _set(rig, Parameter("k_p", value=6.0e5))  # checked at 3, and kept there
    assert result.successful, result.reason
    # the predictor moves again once the new gains' delay checks are in (their thread)
    assert spin_until(rig.executor, lambda: diag(delay_samples=3) and
                      proc.log().count("delay checks: ") > checked, 20.0), rig.diag
    for _ in range(6):  # a path that goes back and forth: followed both ways, no trip
        report(FOLLOW_NEEDED + 5, 2)
        report(FOLLOW_NEEDED + 5, 1)
    assert spin_until(rig.executor, lambda: diag(delay_samples=1, delay_moves=13), 20.0), \
        rig.diag
    rig.send()
    assert rig.status[max(rig.status)]["state"] == STATE_CODES["RUN"]
    report(60, FOLLOW_MAX + 2)  # past what it may follow: the interlock's

    def tripped() -> bool:
        return any(v["state"] == STATE_CODES["FAULT"] for _, v in rig.events)

    assert spin_until(rig.executor, tripped, 20.0)
    fault = next(v for _, v in rig.events if v["state"] == STATE_CODES["FAULT"])
    assert fault["cause"] == CAUSE_CODES["delay"]


def test_the_stale_timer_takes_the_samples_no_event_announced(ros_domain):
    """A sample that sits in the controller's readers with no event for the executor is
    answered at the next stale timer (every 10 ms, inside the 20 ms stale limit): here
    the controller is never spun, so only the timer's own take can answer it."""
    import time

    import rclpy

    from ehydraulic_control.data.topics import (
        JOINT_STATES_TOPIC,
        PRESSURES_TOPIC,
        SERVOVALVE_TOPIC,
    )
    from ehydraulic_control.ros.controller_node import ControllerNode

    with in_process(ros_domain) as (peer, made):
        controller = ControllerNode()
        made.append(controller)
        sensor = rclpy.create_node("sensor", context=peer)
        made.append(sensor)
        joints = sensor.create_publisher(JointState, JOINT_STATES_TOPIC, 10)
        pressures = sensor.create_publisher(JointState, PRESSURES_TOPIC, 10)
        answers = []
        sensor.create_subscription(JointState, SERVOVALVE_TOPIC, answers.append, 10)
        p_b, p_t, _ = static_equilibrium(default_rig())
        ns = 1_000_000_000
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and controller.counters["cycles"] == 0:
            stamp = time_from_ns(ns)
            pressures.publish(joint_state(stamp, ("p_b", "p_t"), effort=(p_b, p_t)))
            joints.publish(joint_state(stamp, ("piston",), position=(0.0,),
                                       velocity=(0.0,)))
            time.sleep(0.005)
            controller._on_stale_timer()
        assert controller.counters["cycles"] >= 1
        assert controller.counters["polled_samples"] >= 2
        executor = rclpy.executors.SingleThreadedExecutor(context=peer)
        executor.add_node(sensor)
        assert spin_until(executor, lambda: answers, 5.0)
        assert answers[0].header.stamp == time_from_ns(ns)


def test_an_identified_rig_whose_errors_the_law_cannot_hold_is_flagged(ros_domain, tmp_path):
    """A rig file from ``identify`` carries its standard errors: at start the controller
    names each parameter whose ±3 σ its law's loop cannot hold (checks.margin_check),
    in its log and on /diagnostics (``rig_margins``), and runs on."""
    import yaml

    from ehydraulic_control.ros.controller_node import ControllerNode

    rig = {k: float(v) for k, v in RIG.as_dict().items()}
    path = tmp_path / "identified.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"rig": rig, "identification": {
        "std_error": {"beta_e": 0.2e9, "F_c": 0.5, "v_s": None}}}}}))
    with in_process(ros_domain, ["--ros-args", "-p", f"rig_file:={path}"]) as (_, made):
        controller = ControllerNode()
        made.append(controller)
        assert len(controller.rig_flags) == 1, controller.rig_flags
        assert controller.rig_flags[0].startswith("beta_e = 1e+09 ± 3 σ (60.0%): the law's")


def test_an_integer_given_for_a_double_parameter_is_taken_as_a_double(ros_domain):
    """``--ros-args -p k_o:=300``: rclpy reads 300 as an integer, which the declaration of
    a double would refuse; the nodes take it as 300.0, as ``ros2 param set`` does."""
    from ehydraulic_control.ros.controller_node import ControllerNode

    with in_process(ros_domain, ["--ros-args", "-p", "k_o:=300", "-p",
                                 "structure:=cascade"]) as (_, made):
        controller = ControllerNode()
        made.append(controller)
        value = controller.get_parameter("k_o").value
        assert isinstance(value, float) and value == 300.0
        assert controller.core.settings.gains.k_o == 300.0


def test_a_live_set_leaves_the_delay_ranges_to_a_thread_of_their_own(ros_domain,
                                                                      monkeypatch):
    """The delays new gains cover and may follow take 50-300 ms of pole computations, longer
    than a 1 kHz loop may wait for its commands: a set is answered (and its gains run)
    without them, the gain check that refuses a bad set having run in the callback; the
    old range stands and the predictor makes no move until they are in, then both are
    taken. A start meanwhile judges the new settings at the measured delay, which the old
    range does not cover here: it is taken at once."""
    import threading

    from std_srvs.srv import Trigger

    from ehydraulic_control.controller.checks import followed_delays
    from ehydraulic_control.ros import controller_node as module

    release = threading.Event()
    real = module.covered_delays

    def held(rig, settings):
        assert release.wait(60.0)
        return real(rig, settings)

    with in_process(ros_domain, ["--ros-args", "-p", "structure:=io_linearizing", "-p",
                                 "delay_samples:=1"]) as (_, made):
        controller = module.ControllerNode()
        made.append(controller)
        old = controller.covered
        assert controller.follower is not None and controller.follower.allowed
        monkeypatch.setattr(module, "covered_delays", held)
        answers: list = []
        setter = threading.Thread(target=lambda: answers.append(
            controller.set_parameters([Parameter("delay_samples", value=2)])))
        try:
            setter.start()
            setter.join(20.0)
            assert answers and answers[0][0].successful, "the set waited for the checks"
            assert controller.core.settings.delay_samples == 2  # the law predicts 2 now
            assert controller.covered == old and controller.follower.allowed == frozenset()
            assert controller._take_recheck()  # still running
            for _ in range(50):  # the loop's delay measured at 2, outside the old 0..1
                controller.delay.report(2, (0, 5))
            assert controller.measured_delay() == 2 and not old[0] <= 2 <= old[1]
            controller.core.step(0.0, 0.0, 0.0, P_B, P_T)  # a sample, then HOLD
            assert controller.core.enable(0.0)[0]
            response = controller._service("start")(Trigger.Request(), Trigger.Response())
            assert response.success, response.message  # not refused on the old range
            assert controller._take_recheck()  # and it did not wait for the checks
        finally:
            release.set()
        assert controller._take_recheck(wait=True) is False
        new = real(controller.rig, controller.core.settings)
        assert new != old  # the check below tells the new range from the old
        assert controller.covered == new
        followed = followed_delays(controller.rig, controller.core.settings, True, new)
        assert controller.followed == followed
        assert controller.follower.allowed == frozenset(d for d in followed if d > 0)
