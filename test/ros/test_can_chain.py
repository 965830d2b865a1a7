"""The CAN chain across processes over python-can udp_multicast, in a network namespace.

Multicast stays on this machine: each run re-executes itself under
``unshare -n`` with loopback up and a multicast route on lo
(:func:`ehydraulic_control.tools.can_demo.in_netns`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ehydraulic_control.controller.supervisor import FAULT_CAUSES, STATE_CODES
from ehydraulic_control.data.bag import read_messages
from ehydraulic_control.tools.can_demo import DEGRADED_EXIT

HERE = Path(__file__).resolve().parent
#: a demo that ran: its verdict ok, or degraded (how well it runs is this machine's load)
RAN = (0, DEGRADED_EXIT)
RUN_TOPICS = ("/ehydraulic/joint_states", "/ehydraulic/pressures",
              "/ehydraulic/servovalve_current", "/controller/status")


def _netns(args: list[str], domain: int, timeout: float = 240.0,
           codes: tuple[int, ...] = (0,)) -> dict:
    """Run ``args`` in a netns; its last stdout line as JSON. ``codes``: the exit codes
    taken (a demo's degraded verdict, DEGRADED_EXIT, is a run that worked)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    run = subprocess.Popen([sys.executable, "-c",
                            "import sys; from ehydraulic_control.tools.can_demo import "
                            "in_netns; sys.exit(in_netns(sys.argv[1:]) or 0)", *args],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        stdout, stderr = run.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        # a SIGTERM, which in_netns passes on, so that the run stops its nodes (a SIGKILL
        # would leave them running) and what it printed so far says where it stood
        run.terminate()
        try:
            stdout, stderr = run.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            run.kill()
            stdout, stderr = run.communicate()
        pytest.fail(f"no end within {timeout:.0f} s; it printed:\n{stdout[-2000:]}"
                    f"\n{stderr[-4000:]}")
    assert run.returncode in codes, stdout[-3000:] + stderr[-3000:]
    result = json.loads(stdout.strip().splitlines()[-1])
    if "verdict" in result:  # the exit code says the verdict
        assert run.returncode == (0 if result["verdict"] == "ok" else DEGRADED_EXIT), result
    return result


@pytest.fixture(scope="module")
def netns_ok():
    from ehydraulic_control.tools.can_demo import netns_problem

    problem = netns_problem()  # the same unshare form as the demo's own
    if problem:
        pytest.skip(f"no network namespace for multicast CAN here: {problem}")


def test_lifecycle_over_udp_can(netns_ok, ros_domain):
    seen = _netns([sys.executable, str(HERE / "can_lifecycle_check.py")], ros_domain)
    assert seen["bad_configure"] is False
    assert "valve.eds: missing" in seen["bad_log"] or "valve.eds" in seen["bad_log"]
    assert seen["configure"] and seen["activate"] and seen["state_active"] == "active"
    assert seen["joint_states"] > 0 and seen["syncs_active"] > 200
    assert seen["deactivate"] and seen["state_inactive"] == "inactive"
    last = seen["frames_after_deactivate"]
    rpdo = [i for i, (cid, _) in enumerate(last) if cid == 0x201]
    assert rpdo and last[rpdo[-1]][1] == "01000000"  # control word DISABLED, set-point 0
    assert all(cid != 0x080 for cid, _ in last[rpdo[-1]:])  # no SYNC after it
    assert seen["joint_states_after_deactivate"] == 0
    assert seen["alive_after_invalid"] == "inactive"  # an invalid transition kills nothing


@pytest.mark.parametrize(("structure", "velocity"), [("pid", "difference"),
                                                     ("io_linearizing", "difference")])
def test_lockstep_chain_across_processes_is_its_offline_model(netns_ok, ros_domain, tmp_path,
                                                              structure, velocity):
    """virtual_rig + can_bridge (lockstep) + controller + recorder: the tanh step as offline."""
    result = _netns([sys.executable, "-m", "ehydraulic_control.tools.can_demo", "--json",
                     "--loop", "topics", "--structure", structure, "--velocity", velocity,
                     "--out-dir", str(tmp_path)], ros_domain, codes=RAN)
    assert result["exit_codes"] == {"can_bridge": 0, "controller": 0, "virtual_rig": 0,
                                    "recorder": 0}
    assert result["bridge"] == "running", result
    # every sample answered before the next SYNC (late_answers: misses answered later)
    # one line pytest prints whole: what the miss was (a sample formed and never
    # published, its wake lost, is published by the bridge's check and counted in
    # wakes_missed: docs/testing.md)
    assert result["lockstep_misses"] == 0, "; ".join(f"{k} {result[k]}" for k in (
        "lockstep_misses", "late_answers", "last_miss", "resent", "wakes_missed",
        "longest_wait_ms",
        "wall_s", "samples", "sync_frames", "bridge_fault"))
    # the first SYNC waited for the recorder: every sample and command is in the bag
    # (checked first: a lost message would also move the metrics below)
    stamps: dict[str, list[int]] = {}
    between: list[float] = []  # statuses announced between cycles: their states
    for m in read_messages(result["bag"], topics=list(RUN_TOPICS)):
        if m.topic == "/controller/status" and "x_d" not in m.message.name:
            # the idle status fires as the sim clock's first tick arrives, which can come
            # before the first sample: the DISABLED state before the run, never a cycle
            between.append(dict(zip(m.message.name, m.message.position))["state"])
            continue
        stamps.setdefault(m.topic, []).append(m.message.header.stamp.sec * 10**9
                                              + m.message.header.stamp.nanosec)
    assert set(between) <= {STATE_CODES["DISABLED"]}, between  # no trip, no stop
    counts = {topic: len(v) for topic, v in stamps.items()}
    t0 = min(v[0] for v in stamps.values())
    # short enough that pytest prints it whole: each topic's count, first and last stamp
    # [ms from the earliest]
    seen = "; ".join(f"{topic.rsplit('/', 1)[-1]} {len(v)} [{(v[0] - t0) / 1e6:g}, "
                     f"{(v[-1] - t0) / 1e6:g}]" for topic, v in stamps.items())
    assert len(set(counts.values())) == 1 and counts[RUN_TOPICS[0]] > 500, (
        f"{seen}; resent {result.get('resent')}, late {result.get('late_answers')}")
    for topic, v in stamps.items():
        assert np.all(np.diff(v) == 1_000_000), topic  # one per SYNC, none missing
    # measured: PID max 0.231 vs 0.231 mm; near-IO with the predictor max 1.15 vs 1.15 mm,
    # RMS 0.358 vs 0.368 mm (its RMS moves by 1 % offline for a 4 ppm change of an input's
    # scale: held to 4 %; the velocity observer's loop is more sensitive still, so it is
    # measured in benchmarks/)
    rms_rel = 0.04 if structure == "io_linearizing" else 0.02
    assert result["max_abs_error_mm"] == pytest.approx(result["offline_max_abs_error_mm"],
                                                       rel=0.02), result
    assert result["rms_error_mm"] == pytest.approx(result["offline_rms_error_mm"],
                                                   rel=rms_rel), result


def test_periodic_chain_runs_end_to_end(netns_ok, ros_domain, tmp_path):
    """The rig's real-time SYNC: the chain runs; its tracking depends on this machine."""
    result = _netns([sys.executable, "-m", "ehydraulic_control.tools.can_demo", "--json",
                     "--loop", "topics", "--sync", "periodic", "--out-dir", str(tmp_path)],
                    ros_domain, codes=RAN)
    assert result["exit_codes"] == {"can_bridge": 0, "controller": 0, "virtual_rig": 0,
                                    "recorder": 0}
    assert Path(result["bag"]).is_file()
    # the demo's device file gives the simulated devices 1 s heartbeat timeouts, which a
    # loaded 2-core machine keeps: the bridge must end without any latched fault, also
    # where a stall tripped the controller and its commands stopped (the bridge then
    # holds the valve and takes it back to ACTIVE with the next command; statuses read
    # late once latched "left DEVICE_MODE_ACTIVE by itself" here, test_bridge_safety's
    # test_a_hold_read_late_after_the_next_command_is_no_trip)
    assert result["bridge_fault"] == "", result
    assert not any(w in result["bridge"] for w in ("EMCY", "bus error", "heartbeat")), result
    assert result["lockstep_misses"] == 0 and result["sync_frames"] > 500, result


def test_demo_can_runs_the_rig_loop_and_records_every_cycle(netns_ok, ros_domain, tmp_path):
    """``make demo-can``'s default: virtual_rig + rig_controller (periodic SYNC) + recorder.
    The bag holds every cycle's four messages on the SYNC grid; how well it tracks depends
    on this machine's load (benchmarks/can_chain.py), here only that it does."""
    result = _netns([sys.executable, "-m", "ehydraulic_control.tools.can_demo", "--json",
                     "--out-dir", str(tmp_path)], ros_domain, codes=RAN)
    assert result["loop"] == "rig" and result["sync"] == "periodic", result
    assert result["loop_kernel"] == "compiled", result  # the PID on udp_frames
    assert result["exit_codes"] == {"rig_controller": 0, "virtual_rig": 0, "recorder": 0}
    assert result["bridge_fault"] == "", result
    assert result["sample_to_command_ms"] is not None, result
    # how well it tracks needs the loop to keep its rate, which a loaded machine breaks
    # (a trip on tracking error is possible): that is measured in
    # benchmarks/can_chain.py and rig_controller.py. Here: a trip, if any, is named.
    trip = result["controller_trip"]
    assert trip is None or trip[1] in FAULT_CAUSES[1:], result
    stamps: dict[str, list[int]] = {}
    for m in read_messages(result["bag"], topics=list(RUN_TOPICS)):
        if m.topic == "/controller/status" and "x_d" not in m.message.name:
            continue  # announced between cycles
        stamps.setdefault(m.topic, []).append(m.message.header.stamp.sec * 10**9
                                              + m.message.header.stamp.nanosec)
    counts = {topic: len(v) for topic, v in stamps.items()}
    assert len(counts) == 4 and len(set(counts.values())) == 1, counts
    assert counts[RUN_TOPICS[0]] > 500, counts
    for topic, v in stamps.items():
        assert np.all(np.diff(v) == 1_000_000), topic  # one per SYNC, none missing


def test_sigkill_of_the_bridge_fails_the_valve_safe(netns_ok, ros_domain):
    """The bridge's process dies: the valve's consumer heartbeat (0x1016.1) notices."""
    seen = _netns([sys.executable, str(HERE / "master_loss_check.py")], ros_domain)
    assert seen["rig_up"] and seen["driven"], seen
    assert seen["state_before"] in ("HOLD", "DEVICE_MODE_ACTIVE"), seen
    assert seen["bridge_exit"] == -9, seen  # killed, so no orderly DISABLED was sent
    assert seen["reacted"] and seen["state_after"] == "FAULT_DISABLED", seen
    assert seen["spool_command_A"] == 0.0  # the fail-safe null
    # the valve's own measure: from the last heartbeat it heard to its reaction, at least
    # the consumer time (not earlier); how much later is a timing claim (benchmarks/)
    loss = seen["master_loss"]
    assert loss.startswith("heartbeat of the master (node 127) lost: FAULT_DISABLED after ")
    assert int(loss.rsplit(" ", 2)[1]) >= seen["consumer_ms"], loss
    # CiA 301 EMCY 0x8130 (heartbeat error), little-endian, from the valve
    assert any(data.startswith("3081") for data in seen["emcy"]), seen["emcy"]


@pytest.mark.parametrize("interface", ["udp_multicast", "udp_frames"])
def test_rig_controller_runs_the_loop_in_one_process(netns_ok, ros_domain, interface):
    """/can_bridge and /controller in one process, the law in the CAN thread (python-can's
    udp_multicast) or in the compiled rig cycle (udp_frames): it tracks, takes a
    parameter at a cycle boundary, refuses a bad one, answers a service, and publishes
    every cycle with its sample's stamp."""
    os.environ["RIG_LOOP_INTERFACE"] = interface  # (the check's own environment)
    try:
        seen = _netns([sys.executable, str(HERE / "rig_controller_check.py")], ros_domain)
    finally:
        del os.environ["RIG_LOOP_INTERFACE"]
    compiled = interface == "udp_frames"
    assert seen["loop_kernel"] == ("compiled" if compiled else "python"), seen
    assert seen["ran"], {k: seen.get(k) for k in ("states", "controller_then", "bridge_then",
                                                  "before_fault")}
    assert seen["set_ok"] and seen["applied"], seen
    assert not seen["bad_ok"] and "k_p" in seen["bad_reason"], seen
    assert len(seen["k_p_after_bad"]) == 1, seen  # the refused set changed nothing
    assert seen["hold"][0] and seen["held"], {k: seen.get(k) for k in (
        "hold", "held", "controller_diagnostics", "before_fault")}
    counts = seen["counts"]  # where all three topics are heard
    assert min(counts.values()) > 300, (counts, seen["heard_from"])
    # every cycle's three topics on its sample's stamp, the SYNC grid (a message the
    # probe lost on a loaded machine does not count against it; the few state changes
    # announced between cycles are off the grid)
    off = seen["off_grid"]
    assert off["joints"] == 0 and off["current"] == 0 and 0 <= off["status"] <= 5, seen
    # the OS refused SCHED_FIFO and mlockall (setpriv): named, WARN, and the loop ran on
    if compiled:  # the kernel does not run the force loop alone: refused, named
        assert not seen["law_ok"] and "not structure 'force'" in seen["law_reason"], seen
    diag = seen["controller_diagnostics"]
    # (the compiled cycle's kernel thread sends the SYNCs: there is no SYNC thread)
    for item in ("fifo_loop", "mlockall") if compiled else ("fifo_loop", "fifo_sync",
                                                             "mlockall"):
        assert diag[f"timing_{item}"].startswith("refused:"), diag
    assert diag["level"] == "1" and "the loop runs without" in diag["message"], diag
    # the kernel in a process of its own (loop_process), whose refusals are the ones named
    if compiled:
        assert diag["loop_process"].startswith("pid "), diag
    assert diag["timing_gc"].startswith("frozen"), diag
    # the rig killed: the heartbeat watch trips the bridge (1 s timeout in this device
    # file), which sends set-point 0 and DISABLED; the controller trips as stale
    assert seen["heartbeat_trip"] and "heartbeat" in seen["bridge_message"], seen
    assert seen["zeroed_after_s"] is not None and seen["zeroed_after_s"] < 5.0, seen
    assert seen["last_rpdo"] == "01000000", seen
    # the Python loop trips on its samples' silence; the kernel trips with the bridge
    assert seen["controller_after"] and ("heartbeat" if compiled else "stale") in \
        seen["controller_after"], seen
    assert seen["exit"] == 0, seen


def _descendants(pid: int) -> set[int]:
    from ehydraulic_control.tools.processes import child_pids

    out: set[int] = set()
    todo = [pid]
    while todo:
        for child in child_pids(todo.pop()):
            if child not in out:
                out.add(child)
                todo.append(child)
    return out


@pytest.mark.parametrize("how", ["SIGTERM", "Ctrl-C"])
def test_a_stopped_demo_can_stops_every_process_it_started(netns_ok, ros_domain, tmp_path,
                                                          how):
    """``kill <pid>`` of a running demo, or a Ctrl-C (SIGINT to its process group): the
    run inside the namespace hears it, stops its nodes (rig_controller, its monitoring
    process, virtual_rig, the recorder) and ends; nothing is left running. A Ctrl-C ends
    in one line naming the bag kept so far, exit 130."""
    import signal
    import time

    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    demo = subprocess.Popen([sys.executable, "-c",
                             "import sys; from ehydraulic_control.tools.can_demo import "
                             "in_netns; sys.exit(in_netns(sys.argv[1:]) or 0)",
                             sys.executable, "-m", "ehydraulic_control.tools.can_demo",
                             "--duration", "60", "--out-dir", str(tmp_path)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,
                            # as a terminal starts it (a background job ignores SIGINT)
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    started: set[int] = set()
    try:
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline:  # the nodes and the monitor are up
            started |= _descendants(demo.pid)
            names = {Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace")
                     for p in started if Path(f"/proc/{p}").exists()}
            if sum(any(n in c for c in names) for n in ("rig_controller", "virtual_rig",
                                                       "recorder")) == 3 and \
                    any("multiprocessing" in c for c in names):
                break
            time.sleep(0.5)
        else:
            raise AssertionError(f"the demo's nodes did not all start: {names}")

        def status_recorded() -> bool:  # the recorder flushes its bag every second
            for bag in tmp_path.rglob("*.mcap"):
                try:
                    return any(True for _ in read_messages(bag, ["/controller/status"]))
                except Exception:  # a file the recorder has only begun: not yet a bag
                    return False
            return False

        # interrupted once the loop runs and its status is in the bag (not after a fixed
        # time: a loaded machine may still be setting up the devices)
        deadline = time.monotonic() + 90.0
        while not status_recorded() and time.monotonic() < deadline:
            time.sleep(0.5)
        started |= _descendants(demo.pid)
        if how == "SIGTERM":
            demo.send_signal(signal.SIGTERM)
        else:  # the terminal's Ctrl-C reaches every process of the foreground group
            os.killpg(demo.pid, signal.SIGINT)
        _, err = demo.communicate(timeout=60)
        if how == "Ctrl-C":
            assert demo.returncode == 130, err
            lines = err.strip().splitlines()
            assert len(lines) == 1 and "interrupted: every node it started is stopped; " \
                "the bag so far is kept: " in lines[0], err
            bag = lines[0].rsplit(": ", 1)[1]
            assert any(m.topic == "/controller/status" for m in read_messages(bag))
        deadline = time.monotonic() + 20.0
        alive = started
        while time.monotonic() < deadline:
            alive = {p for p in started if Path(f"/proc/{p}").exists() and "Z" not in
                     Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[:1]}
            if not alive:
                break
            time.sleep(0.2)
        assert not alive, [Path(f"/proc/{p}/cmdline").read_bytes() for p in alive]
    finally:
        demo.kill()
        demo.wait(10)
        for p in _descendants(demo.pid) | started:
            try:
                os.kill(p, signal.SIGKILL)
            except OSError:
                pass
