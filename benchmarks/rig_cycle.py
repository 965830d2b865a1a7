"""The compiled rig cycle against today's Python rig loop, in one run, on the same bus.

virtual_rig runs in its own process (the ``udp_frames`` bus, in a network
namespace of its own). This process holds the CAN bridge (periodic SYNC) and
one of three loops, the PID at the same gains:

- ``python``: today's :class:`controller.rig_loop.RigLoop`, the law in the
  bridge's CAN thread (``rig_controller``'s ``loop_kernel python``), the bridge's SYNC thread;
- ``kernel``: :class:`cycle.rig_cycle.RigCycle`, SYNC, sample, supervisor, law
  and set-point in one compiled thread without the interpreter, on sockets of
  its own;
- ``kernel_process``: the same kernel in a process of its own
  (``loop_process``, what ``rig_controller`` runs), this process its front.

Both carry the same Python load beside the loop: a thread that holds the
interpreter for ``--gil-load-ms`` every 10 ms (the node's executor; 0: none, what
a loop process without the nodes would have), and the monitoring side that takes
the cycles every 50 ms. ``--busy 2`` adds two processes that spin on both cores
(the developers' load test); ``--fifo 50`` runs the loop's threads and
virtual_rig's answering thread at SCHED_FIFO 50. Per run: the
share of SYNCs answered late (the sample's set-point sent after the next
SYNC), samples missing at their next SYNC, sample → set-point on the bus (p50,
p99), the tanh step's max |e| over the first 0.5 s of RUN and the 2 Hz sine's
RMS beside the chain's offline model (``can_demo.chain_counterpart``: the same
PID, one SYNC of command delay), trips, and CPU: this process, the
kernel's thread alone, and of that the cycles' own work (the rest is the
OS's). The bus load of each rate is the device file's (``canopen.bus_load``).
Timings depend on the machine and its load: measured here, never asserted in a
test.

    .venv/bin/python benchmarks/rig_cycle.py [--rates 1000 2000] [--seconds 20]
        [--repeats 3] [--loops python kernel kernel_process] [--busy 0 2] [--gil-load-ms 2 0]
        [--fifo 0 50]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

CHANNEL = "239.74.163.2:43113"
RUN_STATE = 2.0


def _gil_load(stop: threading.Event, ms: float) -> None:
    """Python work of ``ms`` every 10 ms (the node's executor publishing and checking)."""
    while not stop.wait(0.01):
        t_end = time.perf_counter() + ms * 1e-3
        while time.perf_counter() < t_end:
            sum(range(200))


def _settings(reference: str, rate: float, law: str = "pid", pid: dict[str, float] | None = None):
    """As the CAN demo's PID (with the gains ``pid`` changes), or the valve-aware law at
    its published tuned point (docs/fair/fair.json at the rate, one sample of delay:
    ``benchmarks/fair.py``); the interlocks wide: a run is measured, not tripped on. The
    node's gain check must pass them: a run of settings the node refuses measures
    nothing a user runs."""
    from dataclasses import replace

    from ehydraulic_control.controller.checks import gain_check
    from ehydraulic_control.controller.settings import (
        ControllerSettings,
        InterlockLimits,
        ReferenceSettings,
    )
    from ehydraulic_control.core.rig import default_rig

    common = dict(reference=ReferenceSettings(type=reference),
                  limits=InterlockLimits(tracking_error_max=0.02, saturation_time_max=5.0))
    if law == "pid":
        s = ControllerSettings(structure="pid", control_rate=rate, delay_samples=1, **common)
        s = replace(s, pid=replace(s.pid, **(pid or {})))
        if problem := gain_check(default_rig(), s):
            raise SystemExit(f"rig_cycle: the node refuses the PID at {rate:g} Hz: {problem}")
        return s
    from benchmarks.fair import settings_for

    rows = json.loads((ROOT / "docs" / "fair" / "fair.json").read_text())["rows"]
    row = next(r for r in rows if r["rate_hz"] == rate and r["delay"] == 1)
    tuned = settings_for("valve_aware", np.array(row["tuning"]["valve_aware"]["x"]), rate, 1)
    # valve_aware_regime: the same law, its horizon's model by regime
    return replace(tuned, horizon_integrator="regime" if law.endswith("_regime") else "rk4",
                   **common)


def run_once(loop_kind: str, reference: str, rate: float, seconds: float, folder: Path,
             domain: int, gil_load_ms: float, fifo: int = 0, law: str = "pid",
             plant_valve_hz: float = 0.0, beyond_bus: bool = False,
             pid: dict[str, float] | None = None) -> dict:
    from diagnostic_msgs.msg import DiagnosticArray

    from ehydraulic_control.canopen.devices import load_devices
    from ehydraulic_control.canopen.master import BusSettings, CanBridge
    from ehydraulic_control.controller.checks import warm_up
    from ehydraulic_control.controller.rig_loop import RigLoop
    from ehydraulic_control.controller.supervisor import ControllerCore
    from ehydraulic_control.controller.timing import Timing, TimingSettings, thread_cpu_seconds
    from ehydraulic_control.core.rig import default_rig
    from ehydraulic_control.cycle import blocks as b
    from ehydraulic_control.cycle.kernel import RECORD
    from ehydraulic_control.cycle.rig_cycle import RigCycle
    from ehydraulic_control.tools.can_demo import simulated_device_file
    from ehydraulic_control.tools.processes import (
        NodeProcess,
        cpu_seconds,
        node_group,
        ros_probe,
        spin_until,
    )

    rig = default_rig()
    device_file = simulated_device_file(folder, 1.0, ROOT / "config" / "can_devices.yaml")
    devices = load_devices(device_file)
    settings = _settings(reference, rate, law, pid)
    bus = BusSettings(interface="udp_frames", channel=CHANNEL, sync_period_s=1.0 / rate,
                      command_timeout_s=0.1, state_timeout_s=5.0,
                      check_load=not beyond_bus)
    with ros_probe(domain, "rig_cycle_bench") as (node, executor), node_group() as procs:
        seen: list[int] = []
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: seen.append(1), 10)
        procs["virtual_rig"] = NodeProcess(
            "virtual_rig", "--ros-args", "-p", "interface:=udp_frames", "-p",
            f"channel:={CHANNEL}", "-p", f"device_file:={device_file}", "-p",
            f"control_rate_hz:={rate!r}", "-p", "sync_loss_periods:=1000.0", "-p",
            f"answer_fifo_priority:={fifo}", "-p",
            f"plant.valve_bandwidth_hz:={plant_valve_hz!r}", domain=domain, log_dir=folder)
        if not spin_until(executor, lambda: bool(seen), 60.0, 0.05):
            raise RuntimeError("virtual_rig did not come up")
        bridge = CanBridge(devices, bus, lambda s: None)
        timing = Timing(TimingSettings(fifo_priority=fifo))  # the loop's threads
        bridge.thread_setup = timing.prepare_thread
        cycle = core = loop = None
        if loop_kind in ("kernel", "kernel_process"):
            own = TimingSettings(fifo_priority=fifo) if loop_kind == "kernel_process" else None
            cycle = RigCycle(devices, rig, settings, devices.valve.rated_current, 16384,
                             late_limit=1_000_000, thread_setup=timing.prepare_thread,
                             loop_process=own)
            cycle.warm_up()
            bridge.cycle = cycle
        else:
            warm_up(rig, settings)
            core = ControllerCore(rig, settings)
            loop = RigLoop(core, bridge.command,
                           late_answers=lambda: bridge.counters.late_answers,
                           late_limit=1_000_000, thread_setup=timing.prepare_thread)
            bridge.on_sample = loop.on_sample
        bridge.open()
        bridge.identify()
        stop = threading.Event()
        load = threading.Thread(target=_gil_load, args=(stop, gil_load_ms), daemon=True)
        if gil_load_ms > 0:
            load.start()
        rows = []
        try:
            bridge.start()
            if not bridge.wait_sequence(10.0) or not bridge.active:
                raise RuntimeError(f"the valve did not become ACTIVE: {bridge.fault}")
            time.sleep(0.05)
            if cycle is not None:
                cycle.request(b.R_ENABLE, timeout=5.0)
                cycle.ring.read()  # from the start of RUN
                k0 = cycle.counters
            else:
                loop.call(core.enable, timeout=5.0)
                loop.drain()
                c0 = (bridge.counters.late_answers, bridge.counters.sync)
            cpu0, wall0 = cpu_seconds(os.getpid()), time.monotonic()
            process = cycle is not None and cycle.loop_process is not None
            kcpu0 = thread_cpu_seconds(cycle.native_id, process) if cycle is not None else 0.0
            work0 = cycle.counters["work_ns"] if cycle is not None else 0
            if cycle is not None:
                ok, why = cycle.start_reference(timeout=5.0)
            else:
                ok, why = loop.call(core.start, timeout=5.0)
            if not ok:
                raise RuntimeError(why)
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:  # the monitoring side: take, keep
                time.sleep(0.05)
                bridge.check()
                if cycle is not None:
                    stamps, r = cycle.ring.read()
                    rows.append(np.column_stack([stamps, r]))
                else:
                    rows.extend(loop.drain())
            cpu, wall = cpu_seconds(os.getpid()) - cpu0, time.monotonic() - wall0
            if cycle is not None:
                kernel_cpu = thread_cpu_seconds(cycle.native_id, process) - kcpu0
                k = cycle.counters
                kernel_work = (k["work_ns"] - work0) * 1e-9
                syncs, late = k["syncs"] - k0["syncs"], k["late"] - k0["late"]
                missing = k["missing"] - k0["missing"]
                trip = "" if k["cause"] == 0 else f"cause {k['cause']}"
            else:
                kernel_cpu = kernel_work = None
                late = bridge.counters.late_answers - c0[0]
                syncs = bridge.counters.sync - c0[1]
                missing = None
                trip = core.fault_cause
            fault = bridge.fault
        finally:
            stop.set()
            if load.is_alive():
                load.join()
            bridge.stop()
            bridge.close()
        procs["virtual_rig"].stop()
    if cycle is not None:
        table = np.concatenate(rows) if rows else np.zeros((0, 7 + len(RECORD)))
        values = 7  # stamp, x_p p_b p_t i_v, names id, n: then RECORD
        state = table[:, values + RECORD.index("state")]
        e = table[:, values + RECORD.index("e")][state == RUN_STATE]
        stamps = table[:, 0][state == RUN_STATE]
        lat = table[:, values + RECORD.index("latency_us")] * 1e-3
        answer = table[:, values + RECORD.index("answer_us")] * 1e-3
        cycle.ring.release()
    else:
        running = [r for r in rows if r.status.get("state") == RUN_STATE]
        e = np.array([r.status["e"] for r in running])
        stamps = np.array([r.stamp_ns for r in running], dtype=float)
        lat = np.array(loop.latencies) * 1e3
        answer = np.zeros(0)
    t = (stamps - stamps[0]) * 1e-9 if stamps.size else stamps
    window = t <= 0.5
    return {"loop": loop_kind, "reference": reference, "rate_hz": rate,
            "gil_load_ms": gil_load_ms,
            "fifo": dict(timing.report) | (cycle.loop_report if cycle is not None else {}),
            "seconds": wall,
            "syncs": syncs, "late": late,
            "late_share": late / max(syncs, 1),
            "missing_share": None if missing is None else missing / max(syncs, 1),
            "trip": trip, "bridge_fault": fault,
            "sample_to_command_ms": {"p50": float(np.percentile(lat, 50)),
                                     "p99": float(np.percentile(lat, 99)),
                                     "max": float(lat.max())} if lat.size else None,
            # SYNC → the sample complete (virtual_rig's answer, the kernel's measure)
            "sync_to_sample_ms": {"p50": float(np.percentile(answer, 50)),
                                  "p99": float(np.percentile(answer, 99)),
                                  "max": float(answer.max())} if answer.size else None,
            "cpu_share_of_a_core": cpu / wall,
            "kernel_cpu_share_of_a_core": None if kernel_cpu is None else kernel_cpu / wall,
            # of which the cycles' own work (sample → set-point frame, the record): the
            # rest is the OS's, the bus's system calls and the wake-ups
            "kernel_work_share_of_a_core": None if kernel_work is None else
            kernel_work / wall,
            "run_cycles": int(e.size),
            "max_abs_error_mm": float(np.max(np.abs(e[window]))) * 1e3 if e.size else None,
            "rms_error_mm": float(np.sqrt(np.mean(e * e))) * 1e3 if e.size else None}


def offline(reference: str, rate: float, seconds: float, law: str = "pid",
            plant_valve_hz: float = 0.0, pid: dict[str, float] | None = None) -> dict:
    """The chain's offline model of the run (the same law and valve, one SYNC of command
    delay)."""
    from ehydraulic_control.core.integrator import PlantOptions
    from ehydraulic_control.tools.can_demo import chain_counterpart

    s = _settings(reference, rate, law, pid)
    options = PlantOptions(valve_bandwidth_hz=plant_valve_hz)
    m = chain_counterpart("pid", 1, rate, 0.5, reference=reference, settings=s,
                          options=options).metrics()
    long = chain_counterpart("pid", 1, rate, seconds, reference=reference, settings=s,
                             options=options).metrics()
    return {"max_abs_error_mm": m.max_abs_error * 1e3, "rms_error_mm": long.rms_error * 1e3}


def main() -> int:
    from ehydraulic_control.canopen.bus_load import bus_load
    from ehydraulic_control.canopen.devices import default_device_file, load_devices
    from ehydraulic_control.tools.can_demo import in_netns

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[1000.0, 2000.0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--loops", nargs="+", default=["python", "kernel"],
                        choices=["python", "kernel", "kernel_process"],
                        help="kernel: the compiled cycle in a thread of this process; "
                        "kernel_process: in a process of its own (loop_process)")
    parser.add_argument("--references", nargs="+", default=["tanh_step", "sine"])
    parser.add_argument("--laws", nargs="+", default=["pid"],
                        choices=["pid", "valve_aware", "valve_aware_regime"],
                        help="the PID, or the valve-aware law at its tuned point (its "
                        "horizon's model by RK4, or by regime)")
    parser.add_argument("--plant-valve-hz", type=float, default=0.0,
                        help="virtual_rig's servovalve bandwidth (0: ideal; the valve-aware "
                        "law's nominal valve is 150 Hz)")
    parser.add_argument("--busy", type=int, nargs="+", default=[0, 2],
                        help="processes spinning beside the run (0: none)")
    parser.add_argument("--gil-load-ms", type=float, nargs="+", default=[2.0],
                        help="Python work every 10 ms in the loop's process (0: none)")
    parser.add_argument("--pid", nargs="*", default=[], metavar="GAIN=VALUE",
                        help="the PID's gains changed (e.g. dp=1e-6: the node's PID without "
                        "ΔP stabilisation fails its gain check from 3 kHz on)")
    parser.add_argument("--beyond-bus", action="store_true",
                        help="run rates a 1 Mbit/s bus cannot carry (the loop and virtual_rig "
                        "on the stand-in bus, which has no bit rate; the load is reported)")
    parser.add_argument("--fifo", type=int, nargs="+", default=[0],
                        help="SCHED_FIFO priority of the loop's and virtual_rig's answering "
                        "threads (0: off)")
    args = parser.parse_args()
    try:
        pid = {k: float(v) for k, v in (item.split("=", 1) for item in args.pid)}
    except ValueError:
        parser.error(f"--pid takes GAIN=VALUE, got {args.pid}")
    from dataclasses import fields

    from ehydraulic_control.core.laws import PIDGains

    if unknown := set(pid) - {f.name for f in fields(PIDGains)}:
        parser.error(f"--pid: no PID gain {sorted(unknown)}")
    code = in_netns([sys.executable, str(Path(__file__).resolve()), *sys.argv[1:]])
    if code is not None:
        return code
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    domain = int(os.environ.get("ROS_DOMAIN_ID", 100 + os.getpid() % 100))
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    devices = load_devices(default_device_file())
    results: dict[str, object] = {"bus_load": {
        f"{rate:g} Hz": round(bus_load(devices, 1.0 / rate, 1_000_000).load, 3)
        for rate in args.rates}}
    for rate, reference, law in ((r, ref, law) for r in args.rates
                                 for ref in args.references for law in args.laws):
        named = ("" if law == "pid" else f" {law}") + (
            f", valve {args.plant_valve_hz:g} Hz" if args.plant_valve_hz else "") + (
            f", PID {' '.join(args.pid)}" if pid and law == "pid" else "")
        results[f"offline{named} {reference} {rate:g} Hz"] = offline(
            reference, rate, args.seconds, law, args.plant_valve_hz, pid)
        cases = [(busy, gil, fifo) for busy in args.busy for gil in args.gil_load_ms
                 for fifo in args.fifo]
        for busy, gil, fifo in cases:
            runs: dict[str, list] = {loop_kind: [] for loop_kind in args.loops}
            # the loops take turns within each repeat: the machine's load drifts alike
            for _, loop_kind in ((r, k) for r in range(args.repeats) for k in args.loops):
                spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                            for _ in range(busy)]
                try:
                    with tempfile.TemporaryDirectory(prefix="rig-cycle-") as folder:
                        runs[loop_kind].append(run_once(
                            loop_kind, reference, rate, args.seconds, Path(folder), domain,
                            gil, fifo, law, args.plant_valve_hz, args.beyond_bus,
                            pid))
                except RuntimeError as exc:
                    runs[loop_kind].append({"error": str(exc)})
                finally:
                    for p in spinners:
                        p.kill()
                        p.wait()
                print(json.dumps(runs[loop_kind][-1]), file=sys.stderr)
            for loop_kind, made in runs.items():
                key = f"{loop_kind}{named} {reference} {rate:g} Hz" + (
                    f", {busy} busy" if busy else "")
                key += "" if gil == 2.0 else f", Python load {gil:g} ms/10 ms"
                key += f", SCHED_FIFO {fifo}" if fifo else ""
                results[key] = made
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
