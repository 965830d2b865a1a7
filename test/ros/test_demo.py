"""The ROS demo end to end: three processes, a live k_p change, the bag read back."""

from __future__ import annotations

import numpy as np
import pytest

from ehydraulic_control.core.law_registry import make_position_law
from ehydraulic_control.core.reference import TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_control.tools.ros_demo import run_ros_demo
from ehydraulic_sim.runner import run_closed_loop


def test_ros_demo(ros_domain, tmp_path):
    lines: list[str] = []
    result = run_ros_demo(tmp_path, domain=ros_domain, log=lines.append)
    assert result.exit_codes == {"plant_sim": 0, "controller": 0, "recorder": 0}
    assert result.bag.is_file() and not result.run.truncated
    # the recorder's own account, from its last report in the bag
    said = [line for line in lines if line.startswith("  recorder: ")]
    assert len(said) == 1 and " messages written, " in said[0] and " lost " in said[0], lines
    # its verdict: the first step is the offline model's, to rounding
    assert result.verdict == "ok" and lines[-2].startswith(
        "  verdict: ok: the first step equals the offline model (largest difference "), lines
    assert lines[-1] == f"next: ehydraulic analyze {result.bag} --plot run.png", lines
    (change,) = [c for c in result.run.gain_changes if c.name == "k_p"]
    assert change.value == pytest.approx(result.k_p_after)
    # (seen once with both cores busy: one segment; the message says what the bag held)
    state = result.run.status.get("state")
    edges = [] if state is None else [
        (round(float(result.run.status_t[i]), 4), float(state[i]))
        for i in np.nonzero(np.diff(state))[0] + 1]
    assert len(result.segments) == 2, (
        [(s.t0, s.t1, s.kind) for s in result.segments], "state changes", edges,
        "gain changes", [(c.t, c.name) for c in result.run.gain_changes])

    # Before the change the lockstep run is the offline runner's, sample for sample.
    rig = default_rig()
    law = make_position_law("io_linearizing", rig, 1e-3, cascade=cascade_gains(250.0, rig.m_p))
    offline = run_closed_loop(law, TanhStep(), rig, duration=0.45, control_rate=1000.0)
    t = result.run.status_t
    first = t <= 0.45 + 1e-9
    k = np.round(t[first] * 1000).astype(int)
    np.testing.assert_allclose(result.run.status["x_p"][first], offline.x_p[k], atol=1e-12,
                               rtol=0)
    before, after = result.segments[0].tracking, result.segments[1].tracking
    assert before.max_abs_error == pytest.approx(offline.metrics().max_abs_error, rel=1e-6)
    assert after.rms_error > 1.2 * before.rms_error  # the softer k_p tracks worse
    assert any(str(result.bag) in line for line in lines)
    # analyze on the recorder's bag: the two steps, the gain change
    from ehydraulic_control.data.analysis import report

    data = report(result.run, rig.i_rated)
    assert [seg["kind"] for seg in data["segments"]] == ["step", "step"]
    # one segmentation: the demo's summary and analyze cut the bag at the same times
    assert [(seg["t0"], seg["t1"]) for seg in data["segments"]] == [
        (seg.t0, seg.t1) for seg in result.segments]
    assert data["segments"][0]["step"]["amplitude"] == pytest.approx(0.01, rel=1e-3)
    assert any(c["name"] == "k_p" for c in data["gain_changes"])


def test_an_excitation_run_on_plant_sim_identifies_the_plant(ros_domain, tmp_path, capsys):
    """The commissioning walkthrough on ROS: plant_sim (a drawn true rig, its valve, noise,
    16-bit inputs, a sensor delay) with the PID on the excitation reference, recorded;
    ``ehydraulic identify`` on the bag finds the plant, not the packaged rig."""
    import yaml

    from ehydraulic_control.core.rig import load_rig
    from ehydraulic_control.tools.cli import main as cli_main
    from ehydraulic_control.tools.ros_demo import run_excitation_demo
    from ehydraulic_sim.commissioning import draw_rig

    true = draw_rig(default_rig(), 11)
    rig_file = tmp_path / "true_rig.yaml"
    rig_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
        "rig": true.rig.as_dict()}}}))
    params = [f"plant.valve_bandwidth_hz:={true.valve_bandwidth_hz!r}",
              f"plant.valve_damping:={true.valve_damping!r}",
              "sensors.position_noise_std:=1e-06", "sensors.pressure_noise_std:=10000.0",
              "sensors.adc_bits:=16", f"sensors.delay_samples:={true.delay_samples}"]
    said: list[str] = []
    result = run_excitation_demo(tmp_path, domain=ros_domain, plant_rig=str(rig_file),
                                 plant_params=params, ramp_velocity=0.004,
                                 ramp_travel=0.006, log=said.append)
    bag = result.bag
    # a verdict (whether the recorder lost messages depends on the machine's load: its
    # words for each case are test_demo_verdicts.py's), and the next command with the
    # bag's own path
    assert any(line.startswith(("  verdict: ok: ", "  verdict: DEGRADED: "))
               for line in said), said
    assert said[-1] == f"next: ehydraulic identify {bag} --out identified.yaml", said
    out = tmp_path / "identified.yaml"
    assert cli_main(["identify", str(bag), "--out", str(out)]) == 0, capsys.readouterr().err
    found = load_rig(out)
    extra = yaml.safe_load(out.read_text())["/**"]["ros__parameters"]["identification"]
    assert extra["delay_samples"] == true.delay_samples
    for name, share in (("beta_e", 0.03), ("C_v1", 0.03), ("C_v4", 0.03), ("F_c", 0.10)):
        assert abs(getattr(found, name) / getattr(true.rig, name) - 1.0) < share, name
    assert abs(extra["valve_bandwidth_hz"] / true.valve_bandwidth_hz - 1.0) < 0.10


def test_the_demo_keeps_running_for_live_tuning_until_ctrl_c(ros_domain, tmp_path):
    """``ehydraulic demo --keep-running``: after the scripted steps the rig runs on; a
    gain set with ``ehydraulic param`` lands in the bag; Ctrl-C (SIGINT) ends it with the
    usual report and exit 0."""
    import signal
    import subprocess
    import sys
    import time

    from ehydraulic_control.tools.processes import ros_env

    cli = [sys.executable, "-m", "ehydraulic_control.tools.cli"]
    demo = subprocess.Popen([*cli, "demo", "--keep-running", "--station-port", "0",
                             "--domain", str(ros_domain), "--out-dir", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=ros_env(ros_domain))
    try:
        lines = []
        deadline = time.monotonic() + 180.0
        while time.monotonic() < deadline:
            line = demo.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "running on until Ctrl-C" in line:
                break
        assert "running on until Ctrl-C" in "".join(lines), "".join(lines) + demo.stderr.read()
        assert demo.poll() is None  # it runs on
        tuned = subprocess.run([*cli, "param", "set", "/controller", "k_p", "300000.0",
                                "--timeout", "20"], capture_output=True, text=True,
                               env=ros_env(ros_domain), timeout=120)
        assert tuned.returncode == 0, tuned
        demo.send_signal(signal.SIGINT)
        out, err = demo.communicate(timeout=120)
    finally:
        if demo.poll() is None:
            demo.kill()
    assert demo.returncode == 0, err
    assert "exit codes plant_sim 0, controller 0, recorder 0" in out, out
    assert "k_p=300000 at" in out, out  # the live change, read back from the bag


@pytest.mark.parametrize("seen", ["before", "during"])
def test_a_demo_refuses_a_domain_with_a_controller_already_on_it(launch, ros_domain,
                                                                  tmp_path, monkeypatch,
                                                                  seen):
    """Two demos on one exported ROS_DOMAIN_ID would share topics and services (both
    ended in FAULT once). One seen before the start is refused before anything is made
    (here the look lasts until discovery shows it); one that discovery shows only
    later ends the run with the same error, the other left running."""
    import time

    from ehydraulic_control.tools import ros_demo
    from ehydraulic_control.tools.processes import ros_probe, spin_until
    from ehydraulic_control.tools.ros_demo import DemoError

    other = launch("controller")
    with ros_probe(ros_domain, "look") as (node, executor):  # the other one is seen
        assert spin_until(executor, lambda: any(
            n == "controller" for n, _ in node.get_node_names_and_namespaces()), 60.0)
    if seen == "before":
        monkeypatch.setattr(ros_demo, "LOOK_AROUND_S", 60.0)
    else:
        monkeypatch.setattr(ros_demo, "refuse_a_running_controller", lambda domain: None)
    runs = tmp_path / "runs"
    t0 = time.monotonic()
    with pytest.raises(DemoError, match=f"a controller already runs on ROS_DOMAIN_ID "
                       f"{ros_domain}; stop it, or give the demo another --domain"):
        run_ros_demo(runs, domain=ros_domain, log=lambda line: None)
    if seen == "before":
        assert not runs.exists() and time.monotonic() - t0 < 60.0
    assert other.running()
