"""Run every benchmark of the project and write one JSON (``make bench``).

Each benchmark is a script here that prints JSON; they run one after the
other in child processes (same venv, ROS traffic on this machine) and their
outputs are gathered, with the date and the machine, into
``benchmarks/results.json`` (or ``--out``).

    .venv/bin/python benchmarks/run_all.py [--quick] [--out FILE]

``--quick`` shortens the timed ROS runs (5 s instead of 60 s / 20 s, one CAN
chain run per configuration instead of three or five). ``--only NAME ...`` runs those
and updates their entries in the existing file (each entry has its own date).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def benchmarks(quick: bool) -> dict[str, list[str]]:
    return {
        "integrator": ["integrator.py"],
        "batch": ["batch.py"],
        "regime": ["regime.py"],
        "stiff_methods": ["stiff_methods.py"],
        "study": ["study.py", "--out", str(Path(tempfile.gettempdir()) / "study-quick") if quick
                  else str(HERE.parent / "docs" / "study")] + (["--quick"] if quick else []),
        "latency": ["latency.py", "--seconds", "5" if quick else "60"],
        "sim_rate": ["sim_rate.py", "--seconds", "5" if quick else "20"],
        "delay_margin": ["delay_margin.py"],
        # 10⁵ cycles of a 5 Hz sine offline (5.6 h of rig time), and with the regime plant
        "test_program": ["test_program.py", "--cycles", "2000" if quick else "100000"],
        "test_program_regime": ["test_program.py", "--cycles", "2000" if quick else "100000",
                                "--integrator", "regime"],
        "quick_start": ["quick_start.py", "--seconds", "5" if quick else "30", "--runs",
                        "1" if quick else "10"],
        # the same beside two processes that spin on both cores, at the nodes' SCHED_FIFO
        # and at the ordinary policy (the baseline, in the same hour)
        "quick_start_loaded": ["quick_start.py", "--seconds", "5" if quick else "30",
                               "--runs", "1" if quick else "3", "--busy", "2"],
        "quick_start_loaded_ordinary": ["quick_start.py", "--seconds", "5" if quick else "30",
                                        "--runs", "1" if quick else "3", "--busy", "2",
                                        "--fifo-priority", "0"],
        # near-IO after the switch, following the delay; and set where it is, in the same hour
        "quick_start_near_io": ["quick_start.py", "--seconds", "5" if quick else "30",
                                "--runs", "1" if quick else "5",
                                "--set", "structure:=io_linearizing"],
        "quick_start_near_io_fixed": ["quick_start.py", "--seconds", "5" if quick else "30",
                                      "--runs", "1" if quick else "5",
                                      "--set", "structure:=io_linearizing",
                                      "--set", "delay_follow:=false"],
        # a live set halfway through RUN (what `ros2 param set` calls), on the shipped PID
        # and on near-IO following the delay: beside quick_start and quick_start_near_io
        "quick_start_live_tune": ["quick_start.py", "--seconds", "5" if quick else "30",
                                  "--runs", "1" if quick else "3", "--tune", "pid.p:=3.3"],
        "quick_start_live_tune_near_io": ["quick_start.py", "--seconds", "5" if quick else "30",
                                          "--runs", "1" if quick else "3",
                                          "--set", "structure:=io_linearizing",
                                          "--tune", "k_o:=200"],
        "stale_trip": ["stale_trip.py", "--runs", "1" if quick else "5"],
        "sim_gaps": ["sim_gaps.py", "--seconds", "5" if quick else "60", "--runs",
                     "1" if quick else "3"],
        "sim_gaps_subnet": ["sim_gaps.py", "--seconds", "5" if quick else "60", "--runs",
                            "1" if quick else "3", "--range", "subnet"],
        "sample_rate": ["sample_rate.py"],
        "can_bus": ["can_bus.py", "--seconds", "3"],
        "can_chain": ["can_chain.py", "--repeats", "1" if quick else "3"],
        "rig_loop": ["rig_loop.py", "--seconds", "3" if quick else "10", "--repeats",
                     "1" if quick else "3", "--hygiene", "all", "gc_on", "switch_5ms",
                     "fifo", "none", "--gil-load-ms", "2", "--laws", "pid", "valve_aware"],
        "rig_cycle": ["rig_cycle.py", "--seconds", "3" if quick else "12", "--repeats",
                      "1" if quick else "3"],
        "rig_cycle_no_python_load": ["rig_cycle.py", "--rates", "1000", "--seconds",
                                     "3" if quick else "12", "--repeats", "1" if quick else "3",
                                     "--loops", "kernel", "--gil-load-ms", "0"],
        "rig_cycle_fifo": ["rig_cycle.py", "--rates", "1000", "--seconds", "3" if quick else "12",
                           "--repeats", "1" if quick else "3", "--fifo", "50"],
        # the kernel in a process of its own (rig_controller's default), no Python load in
        # it, idle and under two busy loops: its CPU and, of that, its own work
        "rig_cycle_kernel_process": ["rig_cycle.py", "--rates", "1000", "2000", "--seconds",
                                     "3" if quick else "20", "--repeats",
                                     "1" if quick else "3", "--loops", "kernel_process",
                                     "--busy", "0", "2", "--gil-load-ms", "0"],
        # 5 kHz: the loop (in its own process) and virtual_rig alone, beyond what a
        # 1 Mbit/s bus carries with these devices (180 %: the stand-in has no bit rate);
        # the PID with ΔP stabilisation (dp), which the gain check passes at 5 kHz: without
        # it the node refuses the PID from 3 kHz on (the oil column)
        "rig_cycle_5k": ["rig_cycle.py", "--rates", "5000", "--seconds",
                         "3" if quick else "20", "--repeats", "1" if quick else "3",
                         "--loops", "kernel_process", "--busy", "0", "--gil-load-ms", "0",
                         "--fifo", "0", "50", "--beyond-bus", "--pid", "dp=1e-6"],
        # the valve-aware law in the compiled cycle, beside the PID, on a 150 Hz valve
        "rig_cycle_valve_aware": ["rig_cycle.py", "--rates", "1000", "--seconds",
                                  "3" if quick else "12", "--repeats", "1" if quick else "3",
                                  "--laws", "valve_aware", "pid", "--plant-valve-hz", "150",
                                  "--busy", "0", "--fifo", "0", "50"],
        # the valve-aware law with its horizon's model by RK4 and by regime, in turns, the
        # kernel in its own process (rig_controller's default)
        "rig_cycle_valve_aware_regime": ["rig_cycle.py", "--rates", "1000", "--seconds",
                                         "3" if quick else "12", "--repeats",
                                         "1" if quick else "3", "--laws", "valve_aware",
                                         "valve_aware_regime", "--plant-valve-hz", "150",
                                         "--busy", "0", "--fifo", "0", "50", "--loops",
                                         "kernel_process", "--gil-load-ms", "0"],
        "rig_cycle_valve_aware_2k": ["rig_cycle.py", "--rates", "2000", "--seconds",
                                     "3" if quick else "12", "--repeats",
                                     "1" if quick else "3", "--laws", "valve_aware",
                                     "--plant-valve-hz", "150", "--busy", "0", "--loops",
                                     "kernel", "--fifo", "50"],
        "rig_controller": ["rig_controller.py", "--seconds", "5" if quick else "60",
                           "--repeats", "1" if quick else "5"],
        "identify": ["identify.py", "--draws", "3" if quick else "20", "--tracking",
                     "1" if quick else "5"],
        "fair": ["fair.py", "--out", str(Path(tempfile.gettempdir()) / "fair-quick") if quick
                 else str(HERE.parent / "docs" / "fair"), "--budget",
                 "8" if quick else "30", "--draws", "4" if quick else "20"],
        # the tuned points of docs/fair/fair.json with each unmodelled item alone
        "fair_unmodelled": ["fair.py", "--unmodelled", "--out", str(HERE.parent / "docs" / "fair")],
        # commission, then control: the law on the nominal rig file, on the rig identify
        # returns from each held-out true rig, and on the truth, against the tuned PID
        "commission": ["commission.py", "--rigs", "2" if quick else "20"],
        # the same with identify given each rig's true delay
        "commission_delay_known": ["commission.py", "--rigs", "2" if quick else "20",
                                   "--delay-known"],
        # one of its rigs commissioned without each unmodelled item in turn
        "commission_ablate": ["commission.py", "--ablate", "9005"],
        "rig_live_tuning": ["rig_live_tuning.py", "--phase-seconds", "3" if quick else "10",
                            "--repeats", "1" if quick else "3"],
        "rig_live_tuning_compiled": ["rig_live_tuning.py", "--phase-seconds",
                                     "3" if quick else "10", "--repeats",
                                     "1" if quick else "3", "--interface", "udp_frames"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=HERE / "results.json")
    parser.add_argument("--only", nargs="*", help="names of benchmarks to run")
    args = parser.parse_args()
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    results: dict[str, object] = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": platform.platform(), "processor": platform.processor(),
        "cpus": os.cpu_count(), "python": platform.python_version(), "benchmarks": {}}
    if args.only and args.out.is_file():  # a partial run updates its entries, keeps the rest
        results["benchmarks"] = json.loads(args.out.read_text()).get("benchmarks", {})
    failed = []
    for name, command in benchmarks(args.quick).items():
        if args.only and name not in args.only:
            continue
        print(f"running {name} ...", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, str(HERE / command[0]), *command[1:]],
                              capture_output=True, text=True, env=env, timeout=5400)
        entry: dict[str, object] = {"wall_s": round(time.monotonic() - t0, 1),
                                    "date": results["date"]}
        if proc.returncode != 0:
            entry["error"] = proc.stderr.strip().splitlines()[-5:]
            failed.append(name)
        else:
            entry["result"] = json.loads(proc.stdout)
        results["benchmarks"][name] = entry
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}" + (f"; failed: {', '.join(failed)}" if failed else ""),
          file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
