"""The controller plays a test program on topics: ~/test/load, run, hold, resume, stop,
and ~/test_status; a detector's stop; a bad file refused with its one line."""

from __future__ import annotations

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rosutil import set_params, spin_until
from sensor_msgs.msg import JointState
from test_controller_node import Rig

from ehydraulic_control.core.law_registry import default_pid_gains
from ehydraulic_control.core.rig import default_rig

RIG = default_rig()
K_Q = 1.0 / default_pid_gains(RIG).ff  # the valve's velocity gain [m/(s·A)]


class Plant(Rig):
    """The probe is an ideal valve and piston: v = K_q i_v, one sample at a time."""

    def __init__(self, node, executor):
        super().__init__(node, executor)
        self.x = 0.0
        self.test_status: dict[str, str] = {}
        self.peaks: list[dict[str, float]] = []
        node.create_subscription(DiagnosticArray, "/controller/test_status",
                                 self._on_test_status, 10)
        node.create_subscription(JointState, "/controller/test/peaks", lambda m:
                                 self.peaks.append(dict(zip(m.name, m.position,
                                                            strict=True))), 100)

    def _on_test_status(self, msg):
        for s in msg.status:
            level = s.level[0] if isinstance(s.level, bytes) else int(s.level)
            self.test_status = {kv.key: kv.value for kv in s.values} | {
                "message": s.message, "level": level}

    def run(self, samples: int) -> None:
        for _ in range(samples):
            i_v = self.send(x=self.x)
            self.x += 1e-3 * K_Q * i_v

    def call(self, name: str):
        return self.service(f"test/{name}", x=self.x)

    def wait_status(self, key: str, value: str) -> dict[str, str]:
        assert spin_until(self.executor, lambda: self.test_status.get(key) == value, 10.0), \
            self.test_status
        return self.test_status


@pytest.fixture
def plant(ros, launch, tmp_path):
    node, executor = ros
    test = tmp_path / "test.yaml"
    test.write_text(yaml.safe_dump({"test": {"name": "three cycles", "steps": [
        {"cyclic": {"amplitude": 0.002, "frequency": 5.0, "count": 3, "ramp_in": 1,
                    "ramp_out": 1}}, {"dwell": {"time": 0.1}}]}}))
    # the probe answers each sample at once: no delay (the node's PID covers 0..5); it
    # sends no sample while it waits for a service, a status or a parameter set, which on
    # a loaded machine can take seconds: the stale-data watch at its longest (100 s)
    proc = launch("controller", "--ros-args", "-p", "limits.stale_periods:=100000",
                  "-p", "reference.type:=hold", "-p", f"test_file:={test}")
    rig = Plant(node, executor)
    rig.connect(proc)
    return proc, rig, tmp_path


def test_a_test_is_loaded_run_held_resumed_and_completes(plant):
    _, rig, _ = plant
    assert not rig.call("run").success  # nothing loaded yet
    loaded = rig.call("load")
    assert loaded.success and "3 counted cycles" in loaded.message, loaded.message
    refused = rig.call("run")
    assert not refused.success and "from HOLD, state is DISABLED" in refused.message
    assert rig.service("enable", x=rig.x).success
    started = rig.call("run")
    assert started.success and "RUN test 'three cycles'" in started.message
    rig.run(250)  # 1.25 cycles
    held = rig.call("hold")
    assert held.success and "cycle 1" in held.message, held.message
    rig.run(200)
    status = rig.wait_status("state", "held")
    assert status["cycles"] == "1" and status["step"] == "steps[0]"
    assert rig.call("resume").success
    rig.run(100)
    # a live set under the running test: the law changes, the test goes on
    (result,) = set_params(rig.node, rig.executor, "/controller",
                           [Parameter("pid.p", value=3.3)])
    assert result.successful
    assert rig.wait_status("state", "running")["step"] == "steps[0]"
    rig.run(500)  # the rest: 1.75 cycles and the dwell
    status = rig.wait_status("state", "complete")
    assert status["cycles"] == "3" and status["cycles_total"] == "3"
    # each cycle's peak and valley once, the one the hold cut included, against 2 mm
    assert spin_until(rig.executor, lambda: len(rig.peaks) >= 3, 5.0), rig.peaks
    assert [p["cycle"] for p in rig.peaks] == [1.0, 2.0, 3.0]
    assert rig.peaks[1]["command_peak_m"] == pytest.approx(0.002, rel=1e-3)
    assert abs(rig.peaks[1]["peak_m"] - 0.002) < 1e-4
    last = rig.status[max(rig.status)]
    assert last["state"] == 1.0  # HOLD: the test ended where it left the rig
    assert abs(rig.x) < 2e-4
    assert not rig.call("resume").success


def test_a_detector_stops_the_test_and_a_bad_file_is_one_line(plant):
    _, rig, folder = plant
    stopping = folder / "stop.yaml"
    stopping.write_text(yaml.safe_dump({"test": {
        "name": "stops", "safe_level": 0.0, "taper_time": 0.2,
        "detectors": [{"name": "two cycles", "signal": "cycles", "max": 1,
                       "action": "stop"}],
        "steps": [{"cyclic": {"amplitude": 0.002, "frequency": 5.0, "count": 10}}]}}))
    bad = folder / "bad.yaml"
    bad.write_text(yaml.safe_dump({"test": {"steps": [
        {"repeat": {"count": 0, "steps": [{"dwell": {"time": 1.0}}]}}]}}))
    said = {}
    for path, ok in ((bad, False), (stopping, True)):
        (result,) = set_params(rig.node, rig.executor, "/controller",
                               [Parameter("test_file", value=str(path))])
        assert result.successful
        loaded = rig.call("load")
        assert loaded.success is ok, loaded.message
        said[path.name] = loaded.message
    assert said["bad.yaml"] == ("test.steps[0].repeat.count = 0: must be a whole number "
                                "≥ 1")
    assert rig.service("enable", x=rig.x).success
    assert rig.call("run").success
    rig.run(800)
    status = rig.wait_status("state", "stopped")
    assert "detector 'two cycles'" in status["trip 0"] and "cycle 2" in status["trip 0"]
    assert status["level"] == 1  # WARN: a detector tripped
    assert abs(rig.x) < 3e-4  # tapered to the safe level


def test_a_steps_own_gains_hold_in_that_step_and_go_back_after(plant):
    from rcl_interfaces.msg import ParameterEvent

    _, rig, folder = plant
    seen: list[float] = []
    rig.node.create_subscription(ParameterEvent, "/parameter_events", lambda m: seen.extend(
        p.value.double_value for p in m.changed_parameters if p.name == "pid.p")
        if m.node == "/controller" else None, 100)
    gains = folder / "gains.yaml"
    gains.write_text(yaml.safe_dump({"test": {"name": "gains", "steps": [
        {"dwell": {"time": 0.1}},
        {"dwell": {"time": 0.2}, "gains": {"pid.p": 2.5}},
        {"dwell": {"time": 0.1}}]}}))
    (result,) = set_params(rig.node, rig.executor, "/controller",
                           [Parameter("test_file", value=str(gains))])
    assert result.successful and rig.call("load").success
    assert rig.service("enable", x=rig.x).success and rig.call("run").success
    rig.run(500)
    rig.wait_status("state", "complete")
    assert spin_until(rig.executor, lambda: len(seen) >= 2, 5.0), seen
    assert seen == [2.5, 3.0]  # set at its step, the value it replaced after
