"""``make demo-can``: virtual_rig + can_bridge + controller + recorder over a CAN bus.

The processes share a python-can ``udp_multicast`` bus. Multicast must not
leave the machine, so the demo runs in a network namespace of its own
(``unshare -n``, loopback up, a multicast route on lo): :func:`in_netns`
re-executes the command there when it is not there yet. ROS traffic stays
on loopback inside the same namespace.

The controller runs the paper's tanh step (autostart) with the predictor
over one sample (``delay_samples`` 1): the virtual rig applies a set-point
at the SYNC after the sample it answers (a synchronous RPDO), one sample of
delay, with which the continuous law is unstable (sample-rate issue).
``--sync lockstep`` (the default) has the bridge send the next SYNC only
once the answer is on the bus and publish /clock (the controller runs on
simulated time), so that the run does not depend on the processes'
stalls; ``--sync periodic`` is the rig's real-time SYNC. The bag is read
back and its metrics printed beside :func:`chain_counterpart`, the offline
runner as the chain sees the loop.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from ehydraulic_control.canopen.udp_frames import DEFAULT_PORT
from ehydraulic_control.core.defaults import DEFAULT_RATE_HZ
from ehydraulic_control.tools.processes import (
    DEGRADED_EXIT,
    NodeProcess,
    child_pids,
    cpu_seconds,
    domain_id,
    lifecycle_transitions,
    node_group,
    ros_probe,
    spin_until,
)

__all__ = ["bus_channel", "chain_counterpart", "in_netns", "netns_problem", "recorder_matched",
           "run_can_demo", "simulated_device_file", "verdict"]

NETNS_MARK = "EHYDRAULIC_NETNS"
INTERRUPTED_EXIT = 130  # Ctrl-C, as a shell reports it
GROUP = "239.74.163.2"


class DemoInterruptedError(Exception):
    """A Ctrl-C stopped the run; its nodes are stopped, ``bag`` is what was recorded."""

    def __init__(self, bag: Path) -> None:
        super().__init__(str(bag))
        self.bag = bag


def bus_channel(interface: str) -> str:
    """The simulated rig's channel on ``interface``: udp_frames (the compiled cycle's bus)
    or python-can's udp_multicast, on the same group."""
    return f"{GROUP}:{DEFAULT_PORT}" if interface == "udp_frames" else GROUP


def _netns_command(argv: list[str]) -> list[str]:
    """``unshare`` for a fresh network namespace (``-rn`` when not root), lo and multicast up."""
    unshare, ip = shutil.which("unshare"), shutil.which("ip") or "/usr/sbin/ip"
    if unshare is None:
        raise RuntimeError("unshare (util-linux) is needed to keep multicast on this machine")
    script = (f"{ip} link set lo up && {ip} route add 224.0.0.0/4 dev lo && "
              f"exec \"$@\"")
    flags = ["-n"] if os.geteuid() == 0 else ["-r", "-n"]
    return [unshare, *flags, "sh", "-c", script, "sh", *argv]


def netns_problem() -> str:
    """Why :func:`in_netns` cannot work here (empty when it can): the very same command."""
    try:
        probe = subprocess.run(_netns_command(["true"]), capture_output=True, text=True,
                               timeout=30)
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        return str(exc)
    return "" if probe.returncode == 0 else (probe.stderr.strip() or
                                             f"exit code {probe.returncode}")


def in_netns(argv: list[str]) -> int | None:
    """Re-run ``argv`` inside a fresh network namespace; None when already inside one."""
    if os.environ.get(NETNS_MARK) == "1":
        return None
    env = dict(os.environ, **{NETNS_MARK: "1"})
    child = subprocess.Popen(_netns_command(argv), env=env)
    # a SIGTERM to us goes on to the run inside, which stops its nodes and ends
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: child.terminate())
    try:
        while True:
            try:
                return child.wait()
            except KeyboardInterrupt:  # Ctrl-C reached the run inside as well: wait for it
                continue
    finally:
        signal.signal(signal.SIGTERM, previous)


def _durations(values: dict[str, str], name: str) -> tuple[float, float, float] | None:
    """A /diagnostics report's ``{name}_ms_p50/_p99/_max`` (``ros.io.durations_ms``)."""
    if f"{name}_ms_p99" not in values:
        return None
    return tuple(float(values[f"{name}_ms_{q}"]) for q in ("p50", "p99", "max"))


def _over_reports(reports: list[tuple[float, float, float]]) -> dict[str, float] | None:
    """The 1 s reports of a run: the median p50, the worst p99 and the max [ms]."""
    if not reports:
        return None
    return {"p50_median": sorted(r[0] for r in reports)[len(reports) // 2],
            "p99_worst": max(r[1] for r in reports), "max": max(r[2] for r in reports)}


def recorder_matched(values: dict[str, str], topics) -> bool:
    """The recorder's /diagnostics say each of ``topics`` has a matched publisher; when
    ``topics`` maps each topic to a count, at least that many publishers."""
    wanted = topics if isinstance(topics, dict) else dict.fromkeys(topics, 1)
    return all(int(values.get(f"matched {t}", "") or 0) >= n for t, n in wanted.items())


def _start_bridge(node, executor, recorder: dict[str, str], wanted, proc: NodeProcess,
                  timeout: float) -> None:
    """Configure /can_bridge, wait (``timeout`` s) until the recorder is matched to the
    ``wanted`` publishers (:func:`recorder_matched`), then activate it; RuntimeError with
    ``proc``'s log if a step fails."""
    problem = lifecycle_transitions(node, executor, "/can_bridge", "configure")
    if not problem and not spin_until(
            executor, lambda: recorder_matched(recorder, wanted) or not proc.running(),
            timeout, 0.05):
        problem = f"the recorder did not match {', '.join(wanted)} in {timeout:g} s"
    problem = problem or lifecycle_transitions(node, executor, "/can_bridge", "activate")
    if problem:
        raise RuntimeError(f"{problem}:\n{proc.log()}")


def _monitor_mode(params: Sequence[str]) -> str:
    """rig_controller's ``loop_monitor`` as the user's ``--param`` set it (the last wins)."""
    from ehydraulic_control.ros.monitor_process import DEFAULT_MONITOR_MODE

    mode = DEFAULT_MONITOR_MODE
    for p in params:
        name, _, value = p.partition(":=")
        if name.rsplit(":", 1)[-1] == "loop_monitor":
            mode = value
    return mode


def chain_counterpart(structure: str, delay_samples: int, rate: float, duration: float,
                      velocity_estimator: str = "difference", sampled: bool = False,
                      reference: str = "tanh_step", settings=None, options=None):
    """The offline runner as the SYNC-locked CAN chain sees the loop (same law and gains).

    The controller node's defaults for ``structure`` and ``delay_samples`` (or the whole
    ``settings``, a :class:`ControllerSettings`, when given; ``options``: the plant's
    :class:`PlantOptions`, when not the ideal one);
    the command applied one SYNC late (``command_delay`` 1), 15-bit inputs (the
    device file's 4–20 mA channels: 0..32767 over each range),
    the velocity estimated as the node does without a velocity channel.
    Returns the :class:`SimulationResult`.
    """
    from ehydraulic_control.controller.settings import (
        ControllerSettings,
        ReferenceSettings,
        make_law,
    )
    from ehydraulic_control.core.rig import default_rig
    from ehydraulic_sim.runner import run_closed_loop
    from ehydraulic_sim.sensors import SensorOptions

    rig = default_rig()
    if settings is None:
        settings = ControllerSettings(structure=structure, delay_samples=delay_samples,
                                      control_rate=rate,
                                      velocity_estimator=velocity_estimator,
                                      sampled_force_loop=sampled,
                                      reference=ReferenceSettings(type=reference))
    return run_closed_loop(make_law(rig, settings), settings.reference.build(0.0), rig,
                           duration=duration, control_rate=rate, command_delay=1,
                           sensor_options=SensorOptions(adc_bits=15), options=options,
                           velocity_estimator=settings.make_velocity_estimator(rig))


def simulated_device_file(out_dir: Path, heartbeat_timeout_s: float = 1.0,
                          source: Path | None = None) -> Path:
    """The packaged device file with longer heartbeat timeouts, for the simulated devices.

    virtual_rig's heartbeat producers are Python threads in a process that
    also steps the plant, and so is the bridge's; on a shared 2-core machine a
    heartbeat can come a few hundred ms late, which the rig's 0.3 s (and the
    valve's 0.4 s watch on the bridge) would latch as a device fault.
    The EDS paths are made absolute so that the file works from ``out_dir``.
    ``source``: another device file than the packaged default.
    """
    import yaml

    from ehydraulic_control.canopen.devices import default_device_file

    source = Path(source) if source is not None else default_device_file()
    config = yaml.safe_load(source.read_text())
    for name, device in config.items():
        if name == "master":  # the valve's watch on the bridge's heartbeat, as long
            device["consumer_timeout_ms"] = round(heartbeat_timeout_s * 1e3)
            continue
        device["eds"] = str((source.parent / device["eds"]).resolve())
        device["heartbeat_timeout_s"] = heartbeat_timeout_s
    path = Path(out_dir) / f"{source.stem}_simulated.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def run_can_demo(out_dir: str | os.PathLike = "runs", duration: float = 0.5,
                 delay_samples: int = 1, rate: float = DEFAULT_RATE_HZ, structure: str = "pid",
                 sync: str = "periodic", velocity: str = "difference", sampled: bool = False,
                 loop: str = "rig", reference: str = "tanh_step",
                 params: tuple[str, ...] = (), fifo: int = 0, log=print) -> dict[str, object]:
    """Run the chain for ``duration`` s of the step; return the metrics (inside the netns).

    ``loop`` "rig": the ``rig_controller`` process (bridge and controller in one, the
    law in the CAN thread; periodic SYNC only); "topics": ``can_bridge`` and
    ``controller`` as two processes on topics (lockstep or periodic). ``fifo``: the
    SCHED_FIFO priority of the rig loop's thread and of virtual_rig's answer (0: off;
    refused by the OS, it is named and the run goes on).
    """
    if loop not in ("rig", "topics"):
        raise ValueError(f"loop = {loop!r} must be rig or topics")
    if loop == "rig" and sync != "periodic":
        raise ValueError("the rig loop runs on the rig's periodic SYNC; lockstep is for "
                         "the controller on topics (--loop topics)")
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from ehydraulic_control.core.rig import default_rig
    from ehydraulic_control.data.analysis import load_run, segment_metrics
    from ehydraulic_control.data.topics import (
        JOINT_STATES_TOPIC,
        PRESSURES_TOPIC,
        SERVOVALVE_TOPIC,
        STATUS_TOPIC,
    )

    domain = domain_id(None)
    # Four Python processes at 1 kHz on a small machine: the EventsExecutor keeps the
    # controller answering sooner (the bridge and the recorder keep their own).
    os.environ.setdefault("EHYDRAULIC_EXECUTOR", "events")
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    logs = out / f"demo-can-{stamp}-logs"
    bag = out / f"demo-can-{stamp}.mcap"
    lockstep = sync == "lockstep"
    # the rig loop: udp_frames, the bus whose frames the compiled cycle's own sockets speak
    # (canopen.udp_frames); on topics the bridge's Python thread takes python-can's own
    interface = "udp_frames" if loop == "rig" else "udp_multicast"
    channel = bus_channel(interface)
    bus = ["-p", f"interface:={interface}", "-p", f"channel:={channel}", "-p",
           f"control_rate_hz:={rate!r}", "-p",
           f"device_file:={simulated_device_file(out)}"]
    # lockstep and the rig loop: nothing the recorder costs can disturb the loop, so it
    # takes every topic; periodic on topics: the controller's status only (x_d, x_p, i_v,
    # F_p), a quarter of the traffic
    recorded_topics = [STATUS_TOPIC, "/diagnostics", "/parameter_events", "/rosout"]
    if lockstep or loop == "rig":
        recorded_topics += [JOINT_STATES_TOPIC, PRESSURES_TOPIC, SERVOVALVE_TOPIC, "/clock"]
    topics = ", ".join(recorded_topics)
    cycles_needed = round((duration + 0.3) * rate)
    try:  # a Ctrl-C: the nodes stop (the recorder closes its bag), then one line
        with ros_probe(domain, "can_demo") as (node, executor), node_group() as procs:
            cycles: list[int] = [0]  # the controller's cycle count, from its 1 Hz diagnostics
            rig_up: list[int] = []  # the virtual rig reports once its devices are on the bus
            recorder: dict[str, str] = {}  # the recorder's last /diagnostics values
            bridge: dict[str, str] = {"message": ""}  # the bridge's last /diagnostics
            bridge_reports = [0]
            trips: list[tuple[float, float, float]] = []  # per 1 s report: p50, p99, max [ms]
            loop_times: list[tuple[float, float, float]] = []  # the rig loop's, as trips
            kernel = [""]  # the rig loop's kind: compiled or python (cycle.loops)
            own = [""]  # the compiled loop's own process, "pid N", once a report says it
            fifo_said = [""]  # what the OS said to the loop's SCHED_FIFO
            kernel_cpu: list[float] = []  # the compiled loop's thread, per 1 s report [cores]
            kernel_work: list[float] = []  # of which its cycles' own work (the rest: the OS)
            dropped = [0]  # the rig loop's monitoring entries that found no room
            gc_ms = [0.0]  # the rig loop's longest collection, off the loop [ms]

            def on_diagnostics(msg: DiagnosticArray) -> None:
                for s in msg.status:
                    values = {kv.key: kv.value for kv in s.values}
                    if s.name == "virtual_rig":
                        rig_up.append(1)
                    if s.name == "recorder":
                        recorder.update(values)
                    if s.name == "can_bridge":
                        bridge_reports[0] += 1
                        if (reported := _durations(values, "round_trip")) is not None:
                            trips.append(reported)
                        bridge.update(values, message=s.message,
                                      fault=s.message if s.level == DiagnosticStatus.ERROR else "")
                    if s.name == "controller":
                        cycles[0] = int(values.get("cycles", "0"))
                        kernel[0] = values.get("loop_kernel", kernel[0])
                        if values.get("loop_process", "").startswith("pid"):
                            own[0] = values["loop_process"]  # (the last says "stopped")
                        fifo_said[0] = values.get("timing_fifo_loop", fifo_said[0])
                        if values.get("kernel_cpu_share", "none") != "none" and \
                                kernel[0] == "compiled":
                            kernel_cpu.append(float(values["kernel_cpu_share"]))
                            kernel_work.append(float(values.get("kernel_work_share", "nan")))
                        dropped[0] = int(values.get("monitoring_dropped", "0"))
                        gc_ms[0] = float(values.get("gc_ms_max", "0"))
                        if (reported := _durations(values, "sample_to_command")) is not None:
                            loop_times.append(reported)

            node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
            procs["recorder"] = NodeProcess(
                "recorder", "--ros-args", "-p", f"output:={bag}", "-p", f"topics:=[{topics}]",
                domain=domain, log_dir=logs)
            # periodic: the valve's SYNC watch (0x1006 = 1 ms) at 1 s, not 10 ms: a loaded
            # machine stalls the bridge's SYNC thread for longer than a real master may
            answer = ["-p", f"answer_fifo_priority:={fifo}"] if interface == "udp_frames" else []
            procs["virtual_rig"] = NodeProcess("virtual_rig", "--ros-args", *bus, "-p",
                                               f"sync_loss_periods:={rate:.1f}", *answer,
                                               domain=domain, log_dir=logs)
            extra = [arg for p in params for arg in ("-p", p)]  # the user's, on the controller
            law = ["-p", f"delay_samples:={delay_samples}", "-p", f"reference.type:={reference}",
                   "-p", f"structure:={structure}", "-p", f"velocity_estimator:={velocity}",
                   "-p", f"sampled_force_loop:={str(sampled).lower()}", *extra]  # the last wins
            if loop == "rig":
                spin_until(executor, lambda: bool(rig_up), 60.0, 0.05)  # numba may be compiling
                # the valve confirms each state at a SYNC (state_timeout_s): a loaded machine;
                # autostart for the controller only (node-scoped): the bridge starts once the
                # recorder hears every topic, so that the bag holds the run from its 1st cycle
                procs["rig_controller"] = NodeProcess(
                    "rig_controller", "--ros-args", *bus, "-p", f"loop_fifo_priority:={fifo}", *law,
                    "-p", "controller:autostart:=true",
                    "-p", "sync_mode:=periodic", "-p", "state_timeout_s:=5.0", domain=domain,
                    log_dir=logs)
                # configured (the bridge's publishers exist in thread mode), then activated
                # once the recorder's own subscriptions are matched (not the graph's word)
                # to every publisher of the cycles, so that the bag holds the first cycle:
                # with the monitoring process, the controller node's status and current
                # publishers and the monitor's (a recorder matched to the node's only
                # misses the monitor's first commands and statuses)
                both = 1 if _monitor_mode(params) == "thread" else 2
                recorded = {STATUS_TOPIC: both, SERVOVALVE_TOPIC: both, JOINT_STATES_TOPIC: 1,
                            PRESSURES_TOPIC: 1}
                _start_bridge(node, executor, recorder, recorded, procs["rig_controller"], 60.0)
            else:
                procs["controller"] = NodeProcess(
                    "controller", "--ros-args", *law, "-p", "autostart:=true",
                    "-p", f"control_rate_hz:={rate!r}",
                    "-p", f"use_sim_time:={str(lockstep).lower()}", domain=domain, log_dir=logs)
                spin_until(executor, lambda: (
                    node.count_subscribers(JOINT_STATES_TOPIC) >= 1  # the controller
                    and node.count_subscribers(STATUS_TOPIC) >= 1  # the recorder
                    and node.count_publishers(SERVOVALVE_TOPIC) >= 1), 60.0, 0.05)
                spin_until(executor, lambda: bool(rig_up), 60.0, 0.05)  # numba may be compiling
                # the recorder's subscriptions matched the controller's publishers: the run's
                # first status and command are not lost to DDS matching
                from_controller = [t for t in (STATUS_TOPIC, SERVOVALVE_TOPIC)
                                   if t in recorded_topics]
                spin_until(executor, lambda: recorder_matched(recorder, from_controller)
                           or not procs["controller"].running(), 30.0, 0.05)
                procs["can_bridge"] = NodeProcess(
                    "can_bridge", "--ros-args", *bus,
                    "-p", f"sync_mode:={sync}", "-p", "lockstep_min_subscribers:=2",
                    # a loaded machine can stall a process for seconds, and on a cold numba
                    # cache the controller compiled a path mid-run for about 20 s (CI): wait
                    # for the answer, not run on
                    "-p", "lockstep_timeout_s:=60.0",
                    # and for the valve to confirm each state
                    "-p", "state_timeout_s:=5.0", domain=domain, log_dir=logs)
                # configured, its publishers exist: the first SYNC once the recorder's
                # subscriptions are matched to them, so that the bag holds the first sample
                from_bridge = [t for t in (JOINT_STATES_TOPIC, PRESSURES_TOPIC, "/clock")
                               if t in recorded_topics and (lockstep or t != "/clock")]
                _start_bridge(node, executor, recorder, from_bridge, procs["can_bridge"], 30.0)

            def done() -> bool:
                for name, p in procs.items():
                    if not p.running():
                        raise RuntimeError(f"{name} exited:\n{p.log()}")
                # a latched device fault stops the measurements: the run ends there
                return cycles[0] >= cycles_needed or bool(bridge.get("fault"))

            t_wall = time.monotonic()
            watched = {name: p.pid for name, p in procs.items()}
            if "rig_controller" in procs:  # its monitoring process (loop_monitor: process)
                for pid in child_pids(procs["rig_controller"].pid):
                    watched[f"rig_controller child {pid}"] = pid
            cpu0 = {name: cpu_seconds(pid) for name, pid in watched.items()}
            # diagnostics come at 1 Hz: this process stays off the 1 kHz path
            limit = max(120.0, 3.0 * duration + 60.0)
            if not spin_until(executor, done, limit, 0.05):
                raise RuntimeError(f"the controller ran {cycles[0]} of {cycles_needed} cycles "
                                   f"in {limit:.0f} s; logs in {logs}")
            wall = time.monotonic() - t_wall
            cpu = {name: round((cpu_seconds(pid) - cpu0[name]) / wall, 3)
                   for name, pid in watched.items()}
            children = [name for name in cpu if name.startswith("rig_controller child")]
            if children:  # the busy one is the monitor; the other spawn's resource tracker
                cpu["controller_monitor"] = round(sum(cpu.pop(name) for name in children), 3)
            # the bridge's next 1 Hz diagnostic: its counts at the end of the run
            n_diag = bridge_reports[0]
            spin_until(executor, lambda: bridge_reports[0] >= n_diag + 1, 5.0, 0.05)
            codes = {}
            if "can_bridge" in procs:
                # the SYNC stopped before the signal: a sample being published when the
                # context went down would reach the bag as pressures without its position.
                # The run's report is the bridge's last before it (then it says inactive).
                report = dict(bridge)
                lifecycle_transitions(node, executor, "/can_bridge", "deactivate", timeout=10.0)
                bridge.clear()
                bridge.update(report)
            order = ("rig_controller",) if loop == "rig" else ("can_bridge", "controller")
            for name in (*order, "virtual_rig", "recorder"):
                if name == "recorder":
                    time.sleep(0.3)
                codes[name] = procs[name].stop()
    except KeyboardInterrupt:
        raise DemoInterruptedError(bag) from None
    run = load_run(bag)
    running = run.status_t[run.status["state"] == 2.0]
    t0 = float(running[0]) if len(running) else float(run.status_t[0])
    segments = segment_metrics(run, [t0, t0 + duration], i_rated=default_rig().i_rated)
    if not segments:
        raise RuntimeError(f"the controller never reached RUN (bridge: {bridge['message']}); "
                           f"logs in {logs}")
    (_, _, m), = segments
    offline = chain_counterpart(structure, delay_samples, rate, duration, velocity,
                                sampled, reference).metrics()
    import numpy as np

    from ehydraulic_control.controller.supervisor import FAULT_CAUSES, STATE_CODES

    # the controller's first trip, from the statuses of every cycle: [s into RUN, cause]
    state, cause = run.status["state"], run.status.get("cause")
    fault = np.flatnonzero(state == STATE_CODES["FAULT"]) if cause is not None else []
    trip = None
    if len(fault):
        code = int(cause[fault[0]])
        trip = [round(float(run.status_t[fault[0]] - t0), 4),
                FAULT_CAUSES[code] if 0 <= code < len(FAULT_CAUSES) else str(code)]
    result = {"bag": str(bag), "exit_codes": codes, "samples": len(run.status_t),
              "controller_trip": trip,
              "sync": sync, "max_abs_error_mm": m.max_abs_error * 1e3,
              "rms_error_mm": m.rms_error * 1e3, "saturated_share": m.saturated_share,
              "offline_max_abs_error_mm": offline.max_abs_error * 1e3,
              "offline_rms_error_mm": offline.rms_error * 1e3, "wall_s": wall,
              "delay_samples": delay_samples, "rate_hz": rate, "structure": structure,
              "velocity_estimator": velocity, "sampled_force_loop": sampled,
              "bridge": bridge["message"], "bridge_fault": bridge.get("fault", ""),
              "round_trip_ms": _over_reports(trips),
              "lockstep_misses": int(bridge.get("lockstep_misses", "0")),
              "late_answers": int(bridge.get("late_answers", "0")),
              "longest_wait_ms": int(bridge.get("longest_wait_ms", "0")),
              "last_miss": bridge.get("last_miss", ""), "resent": int(bridge.get("resent", "0")),
              "wakes_missed": int(bridge.get("wakes_missed", "0")),
              "sync_frames": int(bridge.get("sync", "0")), "loop": loop,
              "reference": reference, "cpu_share_of_a_core": cpu,
              "monitoring_dropped": dropped[0], "gc_ms_max": gc_ms[0],
              "sample_to_command_ms": _over_reports(loop_times), "loop_kernel": kernel[0],
              "fifo": fifo, "fifo_loop": fifo_said[0],
              # the reports of the run (the first one also has the start in it)
              "kernel_cpu_share": sorted(kernel_cpu[1:])[len(kernel_cpu[1:]) // 2]
              if len(kernel_cpu) > 1 else None,
              "kernel_work_share": sorted(kernel_work[1:])[len(kernel_work[1:]) // 2]
              if len(kernel_work) > 1 else None}
    law = (f"{structure}, delay_samples {delay_samples}, velocity {velocity}"
           f"{', sampled force loop' if sampled else ''}")
    where = "the law in the CAN thread"
    if kernel[0] == "compiled":
        where = ("the compiled rig cycle in a process of its own" if own[0].startswith("pid")
                 else "the compiled rig cycle in a thread") + \
            ", no interpreter on the cycle's path"
    chain = (f"rig_controller (can_bridge and controller in one process, {where}: {law})"
             if loop == "rig" else f"can_bridge + controller ({law})")
    priority = (f"; the loop's thread: {fifo_said[0] or f'SCHED_FIFO {fifo}, not reported'}"
                if fifo and loop == "rig" else "")
    log(f"CAN demo: virtual_rig + {chain} + recorder; {interface} {channel} in its own "
        f"network namespace, SYNC {sync} at {rate:g} Hz{priority}")
    log(f"  {reference.replace('_', ' ')}, first {duration:g} s of RUN: max|e| = "
        f"{m.max_abs_error * 1e3:.3f} mm, RMS e = {m.rms_error * 1e3:.3f} mm, "
        f"saturated {m.saturated_share * 100:.1f} %")
    log(f"  offline runner as the chain sees the loop: max|e| = "
        f"{offline.max_abs_error * 1e3:.3f} mm, RMS e = {offline.rms_error * 1e3:.3f} mm")
    late = (f"{result['lockstep_misses']} lockstep misses" if lockstep else
            f"{result['late_answers']} answered after the next SYNC")
    log(f"  {cycles[0]} cycles in {wall:.1f} s wall; bridge: {bridge['message']} "
        f"({result['sync_frames']} SYNCs, {late})")
    if trips:
        rt = result["round_trip_ms"]
        log(f"  bridge → controller → bridge: {rt['p50_median']:.2f} ms median, p99 up to "
            f"{rt['p99_worst']:.2f} ms, max {rt['max']:.1f} ms (period {1e3 / rate:g} ms)")
    if loop_times:
        rt = result["sample_to_command_ms"]
        share = result["kernel_cpu_share"]
        work = result["kernel_work_share"]
        cpu = (f"; the kernel {share * 100:.1f} % of a core, its cycles' own work "
               f"{work * 100:.2f} % (the rest: the OS's bus calls and wake-ups)"
               if share is not None else "")
        log(f"  sample → command on the bus (in the loop): {rt['p50_median']:.3f} ms median, "
            f"p99 up to {rt['p99_worst']:.3f} ms, max {rt['max']:.2f} ms{cpu}")
    log(f"  exit codes {codes}; bag {bag}")
    result["verdict"], line = verdict(result)
    log(f"  verdict: {line}")
    return result


#: the bands a demo's run is judged by (docs/can.md, "make demo-can")
LATE_BAND = 0.001  # late SYNCs, of those sent
TRACKING_BAND = 0.02  # max|e| and RMS e beyond the offline model's, relative


def verdict(result: dict) -> tuple[str, str]:
    """("ok" or "degraded", the line): late SYNCs and tracking against their bands, the
    trips and the device faults, in the words of the docs."""
    problems, said = [], []
    syncs = max(int(result["sync_frames"]), 1)
    if result["sync"] == "lockstep":
        misses = int(result["lockstep_misses"])
        said.append(f"lockstep misses {misses}")
        if misses:
            problems.append(f"{misses} lockstep misses")
    else:
        share = int(result["late_answers"]) / syncs
        said.append(f"late SYNCs {share * 100:.2f} % (band ≤ {LATE_BAND * 100:g} %)")
        if share > LATE_BAND:
            problems.append(f"late SYNCs {share * 100:.2f} % > {LATE_BAND * 100:g} %")
    worst = max(result["max_abs_error_mm"] / result["offline_max_abs_error_mm"],
                result["rms_error_mm"] / result["offline_rms_error_mm"]) - 1.0
    said.append(f"tracking within {max(worst, 0.0) * 100:.1f} % of the offline model "
                f"(band ≤ {TRACKING_BAND * 100:g} %)")
    if worst > TRACKING_BAND:
        problems.append(f"tracking {worst * 100:.1f} % beyond the offline model")
    if result["controller_trip"]:
        at, cause = result["controller_trip"]
        problems.append(f"the controller tripped on {cause} {at:.3f} s into RUN")
    if result["bridge_fault"]:
        problems.append(f"the bridge faulted: {result['bridge_fault']}")
    if problems:
        return "degraded", "DEGRADED: " + "; ".join(problems)
    return "ok", "ok: " + "; ".join(said)


def main(argv: list[str] | None = None) -> int:
    """``python -m ehydraulic_control.tools.can_demo`` (``--help`` for the options)."""
    from ehydraulic_control.tools.cli import OneLineParser, UsageError

    argv = list(sys.argv[1:] if argv is None else argv)
    prog = "python -m ehydraulic_control.tools.can_demo"
    parser = OneLineParser(prog=prog, description="The controller over a simulated CANopen "
                           "rig (virtual_rig + can_bridge), in its own netns.")
    try:
        return _main(parser, argv)
    except UsageError as exc:  # one line, exit 2, as the ehydraulic command line
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except DemoInterruptedError as stop:
        kept = f"the bag so far is kept: {stop.bag}" if stop.bag.is_file() else \
            "no bag was written"
        print(f"{prog}: interrupted: every node it started is stopped; {kept}",
              file=sys.stderr)
        return INTERRUPTED_EXIT
    except KeyboardInterrupt:  # before the run began (or in the namespace's wrapper)
        print(f"{prog}: interrupted", file=sys.stderr)
        return INTERRUPTED_EXIT
    except (RuntimeError, ValueError, OSError) as exc:  # the run failed: say why, once
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1


def _main(parser, argv: list[str]) -> int:
    parser.add_argument("--structure", default="pid", choices=("pid", "io_linearizing",
                                                                "cascade"))
    parser.add_argument("--delay", type=int, default=1, help="the controller's "
                        "delay_samples (predictor; the chain has one)")
    parser.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, help="SYNC rate [Hz]")
    parser.add_argument("--loop", default="rig", choices=("rig", "topics"),
                        help="rig: rig_controller, the law in the bridge's CAN thread (a "
                        "rig's set-up); topics: can_bridge and controller processes")
    parser.add_argument("--sync", default=None, choices=("lockstep", "periodic"),
                        help="periodic (the rig loop's, the default) or lockstep (topics "
                        "only, the default there)")
    parser.add_argument("--velocity", default="difference", choices=("difference", "observer"),
                        help="the controller's velocity_estimator (no velocity on the bus)")
    parser.add_argument("--sampled", action="store_true",
                        help="the controller's sampled_force_loop (near-IO, cascade)")
    parser.add_argument("--duration", type=float, default=0.5, help="s of RUN analysed")
    parser.add_argument("--reference", default="tanh_step", choices=("tanh_step", "sine"),
                        help="the controller's reference.type (2 Hz, 10 mm for the sine)")
    parser.add_argument("--out-dir", default="runs")
    parser.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="a parameter for the controller's process (rig_controller or "
                        "controller), as --ros-args -p; repeatable")
    parser.add_argument("--fifo", type=int, default=50, metavar="0..98",
                        help="SCHED_FIFO priority of the rig loop's thread and of "
                        "virtual_rig's answer (0: off; a refusal is named, the run goes on)")
    parser.add_argument("--json", action="store_true", help="the result as JSON on stdout")
    args = parser.parse_args(argv)  # before the netns: a bad option fails at once
    bad = [p for p in args.param if ":=" not in p or not p.split(":=", 1)[0]]
    if bad:
        parser.error(f"--param {bad[0]!r}: expected NAME:=VALUE")
    if not 0 <= args.fifo <= 98:
        parser.error(f"--fifo {args.fifo}: a SCHED_FIFO priority is 1..98, or 0 for off")
    if args.sync is None:
        args.sync = "periodic" if args.loop == "rig" else "lockstep"
    if args.loop == "rig" and args.sync != "periodic":
        parser.error("--sync lockstep needs --loop topics: the rig loop runs on the rig's "
                     "periodic SYNC")
    if os.environ.get(NETNS_MARK) != "1":  # checked once, before the namespace
        try:
            domain_id(None)
        except ValueError as exc:
            parser.error(str(exc))
    code = in_netns([sys.executable, "-m", "ehydraulic_control.tools.can_demo", *argv])
    if code is not None:
        return code
    result = run_can_demo(args.out_dir, duration=args.duration, delay_samples=args.delay,
                          rate=args.rate, structure=args.structure, sync=args.sync,
                          velocity=args.velocity, sampled=args.sampled, loop=args.loop,
                          reference=args.reference, params=tuple(args.param), fifo=args.fifo,
                          log=(lambda *a: print(*a, file=sys.stderr)) if args.json
                          else print)
    if args.json:
        print(json.dumps(result))
    return 0 if result["verdict"] == "ok" else DEGRADED_EXIT


if __name__ == "__main__":
    sys.exit(main())
