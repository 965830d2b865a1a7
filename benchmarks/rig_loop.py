"""The rig loop (controller inside the bridge's cycle) against the real-time SYNC.

virtual_rig runs in its own process (python-can udp_multicast, in a network
namespace of its own); this process holds the CAN bridge (periodic SYNC, the
rig's real-time mode) and the controller core, which answers each sample in
the thread that received it (:class:`ehydraulic_control.controller.rig_loop.RigLoop`).
No ROS in the loop. Per rate it measures the share of SYNCs answered late,
the time from a sample's arrival to its command on the bus, the tracking of
the tanh step against the chain's offline model (``can_demo.chain_counterpart``:
the same law and gains, one SYNC of command delay) and the CPU this process
used (from /proc). Timings depend on the machine and its load: measured here,
never asserted in a test.

The timing hygiene is the node's own (:class:`controller.timing.Timing`), and
``--hygiene`` measures each item against the full set in the same run, at the
first rate: ``all`` (gc frozen and off, collected at 1 Hz off the loop; a 0.5 ms
GIL switch interval), ``gc_on`` (the automatic collector left on, nothing
frozen), ``switch_5ms`` (Python's default switch interval), ``fifo`` (all, plus
SCHED_FIFO 50 for the loop's and the SYNC thread and mlockall), ``none``
(nothing of it). A thread that holds the interpreter as the node's executor
does (``--gil-load-ms`` of Python work every 10 ms, 0 = none) makes the switch
interval matter.

``--laws`` runs the loop with each law at the first rate: ``pid`` (the PID
with one sample of delay, the default) and ``valve_aware`` (the near-IO law
at poles −400 with the predictor over one sample and the force loop over a
4-sample horizon, ρ = 0.1, the friction guard 2e3: the fair comparison's
kind of law, docs/tuning.md), whose update costs about 50 times the PID's;
its tracking has no offline counterpart here. virtual_rig's valve is the
ideal one, and so is the law's nominal valve (``--law-valve-hz``, default 0:
a 150 Hz nominal valve on it over-drives the plant, measured in
docs/results.md).

``--profile`` runs the first rate once more under cProfile, one profiler per thread
of this process, and reports where the threads' time goes that is not a wait
(select, sleep, a lock): python-can, canopen, the bridge, the controller core and
its law, the socket calls, the rest, each as µs per cycle and as a share. The
profiler slows function calls, so the shares, not the µs, are the figures to read.

    .venv/bin/python benchmarks/rig_loop.py [--rates 1000 2000] [--seconds 10] [--repeats 3]
        [--hygiene all gc_on switch_5ms fifo none] [--gil-load-ms 2]
        [--laws pid valve_aware] [--law-valve-hz 0] [--profile]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


HYGIENE = {  # name: (TimingSettings keywords, gc frozen and off)
    "all": ({}, True),
    "gc_on": ({}, False),
    "switch_5ms": ({"switch_interval_s": 0.005}, True),
    "fifo": ({"fifo_priority": 50, "lock_memory": True}, True),
    "none": ({"switch_interval_s": 0.005}, False),
}


def _gil_load(stop, ms: float) -> None:
    """Python work of ``ms`` every 10 ms (the node's executor publishing and checking)."""
    while not stop.wait(0.01):
        t_end = time.perf_counter() + ms * 1e-3
        while time.perf_counter() < t_end:
            sum(range(200))


def law_settings(law: str, rate: float, valve_hz: float = 0.0):
    """The controller settings ``--laws`` names (module docstring)."""
    from ehydraulic_control.controller.settings import ControllerSettings
    from ehydraulic_control.core.rig import default_rig
    from ehydraulic_control.core.tuning import cascade_gains

    if law == "pid":
        return ControllerSettings(structure="pid", delay_samples=1, control_rate=rate)
    return ControllerSettings(structure="io_linearizing",
                              gains=cascade_gains(400.0, default_rig().m_p), delay_samples=1,
                              control_rate=rate, sampled_force_loop=True,
                              friction_slope_max=2e3, valve_bandwidth_hz=valve_hz, horizon=4,
                              rate_penalty=0.1)


def run_once(rate: float, seconds: float, folder: Path, domain: int,
             hygiene: str = "all", gil_load_ms: float = 0.0, law: str = "pid",
             law_valve_hz: float = 0.0) -> dict:
    import threading

    from diagnostic_msgs.msg import DiagnosticArray

    from ehydraulic_control.canopen.devices import load_devices
    from ehydraulic_control.canopen.master import BusSettings, CanBridge
    from ehydraulic_control.controller.checks import warm_up
    from ehydraulic_control.controller.rig_loop import RigLoop
    from ehydraulic_control.controller.supervisor import ControllerCore
    from ehydraulic_control.controller.timing import Timing, TimingSettings
    from ehydraulic_control.core.rig import default_rig
    from ehydraulic_control.tools.can_demo import GROUP, chain_counterpart, simulated_device_file
    from ehydraulic_control.tools.processes import (
        NodeProcess,
        cpu_seconds,
        node_group,
        ros_probe,
        spin_until,
    )

    rig = default_rig()
    device_file = simulated_device_file(folder, 1.0, ROOT / "config" / "can_devices.yaml")
    settings = law_settings(law, rate, law_valve_hz)
    warm_up(rig, settings)
    core = ControllerCore(rig, settings)
    keywords, gc_off = HYGIENE[hygiene]
    timing = Timing(TimingSettings(**keywords))
    bus = BusSettings(interface="udp_multicast", channel=GROUP, sync_period_s=1.0 / rate,
                      command_timeout_s=0.1, state_timeout_s=5.0)
    rows = []
    with ros_probe(domain, "rig_loop_bench") as (node, executor), node_group() as procs:
        seen: list[int] = []
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: seen.append(1), 10)
        procs["virtual_rig"] = NodeProcess(
            "virtual_rig", "--ros-args", "-p", "interface:=udp_multicast", "-p",
            f"channel:={GROUP}", "-p", f"device_file:={device_file}", "-p",
            f"control_rate_hz:={rate!r}", "-p", "sync_loss_periods:=1000.0",
            domain=domain, log_dir=folder)
        if not spin_until(executor, lambda: bool(seen), 60.0, 0.05):
            raise RuntimeError("virtual_rig did not come up")
        bridge = CanBridge(load_devices(device_file), bus, lambda s: None)
        loop = RigLoop(core, bridge.command, late_answers=lambda: bridge.counters.late_answers,
                       late_limit=1_000_000,  # measured here, not tripped on
                       thread_setup=timing.prepare_thread)
        bridge.on_sample = loop.on_sample
        bridge.thread_setup = timing.prepare_thread
        bridge.open()
        bridge.identify()
        switch = sys.getswitchinterval()
        timing.prepare_process()  # the node's: gc frozen and off, the switch interval
        if not gc_off:
            gc.unfreeze()
            gc.enable()
            timing.report["gc"] = "automatic collection on, nothing frozen"
        stop = threading.Event()
        load = threading.Thread(target=_gil_load, args=(stop, gil_load_ms), daemon=True)
        if gil_load_ms > 0:
            load.start()
        try:
            bridge.start()
            if not bridge.wait_sequence(10.0) or not bridge.active:
                raise RuntimeError(f"the valve did not become ACTIVE: {bridge.fault}")
            time.sleep(0.05)
            loop.call(core.enable, timeout=5.0)
            late0, sync0 = bridge.counters.late_answers, bridge.counters.sync
            cpu0, wall0 = cpu_seconds(os.getpid()), time.monotonic()
            loop.call(core.start, timeout=5.0)
            deadline = time.monotonic() + seconds
            next_gc = time.monotonic() + 1.0
            while time.monotonic() < deadline:  # the monitoring side: drain, keep
                time.sleep(0.05)
                rows.extend(loop.drain())
                if gc_off and time.monotonic() >= next_gc:  # as the node, off the loop
                    timing.collect()
                    next_gc += 1.0
            cpu, wall = cpu_seconds(os.getpid()) - cpu0, time.monotonic() - wall0
            late, syncs = bridge.counters.late_answers - late0, bridge.counters.sync - sync0
            fault = bridge.fault or core.fault_cause
        finally:
            stop.set()
            if load.is_alive():
                load.join()
            sys.setswitchinterval(switch)
            gc.enable()
            gc.unfreeze()
            bridge.stop()
            bridge.close()
        procs["virtual_rig"].stop()
    running = [r for r in rows if r.status.get("state") == 2.0]
    t = np.array([(r.stamp_ns - running[0].stamp_ns) * 1e-9 for r in running])
    e = np.array([r.status["e"] for r in running])
    window = t <= 0.5
    offline = chain_counterpart("pid", 1, rate, 0.5).metrics() if law == "pid" else None
    lat = np.array(loop.latencies) * 1e3
    return {"rate_hz": rate, "hygiene": hygiene, "law": law, "law_valve_hz": law_valve_hz,
            "timing": dict(timing.report),
            "gil_load_ms": gil_load_ms, "seconds": wall, "syncs": syncs, "late": late,
            "late_share": late / max(syncs, 1), "fault": fault,
            "sample_to_command_ms": {"p50": float(np.percentile(lat, 50)),
                                     "p99": float(np.percentile(lat, 99)),
                                     "max": float(lat.max())},
            "cpu_share_of_a_core": cpu / wall,
            "cycles_kept": len(rows), "dropped": loop.dropped,
            "max_abs_error_mm": float(np.max(np.abs(e[window]))) * 1e3,
            "offline_max_abs_error_mm": offline.max_abs_error * 1e3 if offline else None}


WAITS = ("select", "sleep", "acquire", "wait", "poll", "recv_into")  # built-ins that block
GROUPS = (  # (name, a path piece of the function's file); the first that matches
    ("the bridge", "ehydraulic_control/canopen/"),
    ("controller core and law", "ehydraulic_control/"),
    ("python-can", "site-packages/can/"), ("canopen", "site-packages/canopen/"),
)


def _group(file: str, name: str) -> str | None:
    """The group a profiled function's own time goes to; None for a wait."""
    if file == "~":  # a built-in
        if any(w in name for w in WAITS):
            return None
        return "socket calls" if ("sendto" in name or "recvmsg" in name) else "other"
    for group, piece in GROUPS:
        if piece in file.replace("\\", "/"):
            return group
    return "other"


def profiled(rate: float, seconds: float, domain: int) -> dict:
    """One run of :func:`run_once` with a cProfile per thread (module docstring)."""
    import cProfile
    import pstats
    import threading

    profiles: list[cProfile.Profile] = []

    def start(frame, event, arg):  # the first event of each new thread: its own profiler
        profile = cProfile.Profile()
        profiles.append(profile)
        sys.setprofile(None)
        profile.enable()

    threading.setprofile(start)
    try:
        with tempfile.TemporaryDirectory(prefix="rig-loop-") as folder:
            run = run_once(rate, seconds, Path(folder), domain)
    finally:
        threading.setprofile(None)
    busy: dict[str, float] = {}
    for profile in profiles:
        profile.disable()
        stats = pstats.Stats(profile).stats  # type: ignore[attr-defined]
        for (file, _, name), (_, _, own, _, _) in stats.items():
            group = _group(file, name)
            if group is not None:
                busy[group] = busy.get(group, 0.0) + own
    cycles = max(run["syncs"], 1)
    total = sum(busy.values())
    return {"rate_hz": rate, "cycles": cycles, "late_share": run["late_share"],
            "us_per_cycle": {k: round(v / cycles * 1e6, 1) for k, v in
                             sorted(busy.items(), key=lambda kv: -kv[1])},
            "share": {k: round(v / total, 3) for k, v in sorted(busy.items(),
                                                                key=lambda kv: -kv[1])}}


def main() -> int:
    from ehydraulic_control.tools.can_demo import in_netns

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[1000.0, 2000.0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--hygiene", nargs="+", default=["all"], choices=list(HYGIENE),
                        help="variants at the first rate (the other rates: all)")
    parser.add_argument("--gil-load-ms", type=float, default=0.0)
    parser.add_argument("--laws", nargs="+", default=["pid"], choices=["pid", "valve_aware"],
                        help="laws at the first rate (the other rates: pid)")
    parser.add_argument("--law-valve-hz", type=float, default=0.0,
                        help="valve_aware: the law's nominal valve [Hz] (0: ideal)")
    parser.add_argument("--profile", action="store_true",
                        help="one more run at the first rate under cProfile: where the time goes")
    args = parser.parse_args()
    code = in_netns([sys.executable, str(Path(__file__).resolve()), *sys.argv[1:]])
    if code is not None:
        return code
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    domain = int(os.environ.get("ROS_DOMAIN_ID", 100 + os.getpid() % 100))
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    results = {}
    for k, rate in enumerate(args.rates):
        variants = [(h, "pid") for h in (args.hygiene if k == 0 else ["all"])]
        variants += [("all", law) for law in args.laws if law != "pid"] if k == 0 else []
        for hygiene, law in variants:
            runs = []
            for _ in range(args.repeats):
                with tempfile.TemporaryDirectory(prefix="rig-loop-") as folder:
                    runs.append(run_once(rate, args.seconds, Path(folder), domain, hygiene,
                                         args.gil_load_ms, law, args.law_valve_hz))
                print(json.dumps(runs[-1]), file=sys.stderr)
            key = f"{rate:g} Hz" if hygiene == "all" else f"{rate:g} Hz, {hygiene}"
            results[key + ("" if law == "pid" else f", {law}")] = runs
    if args.profile:
        results["profile"] = profiled(args.rates[0], args.seconds, domain)
        print(json.dumps(results["profile"]), file=sys.stderr)
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
