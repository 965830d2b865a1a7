"""The rig_controller executable, its compiled and its Python loop, in one run.

virtual_rig (in a network namespace of its own) + the controller + the recorder
taking every cycle's four messages, on the rig's periodic SYNC: ``make
demo-can`` (``--loop rig``: ``rig_controller`` on udp_frames) with each
``loop_kernel`` (``compiled``: the kernel without the interpreter; ``python``:
the law in the bridge's CAN thread, the baseline), against ``--loop topics``
(``can_bridge`` and ``controller`` as two processes, the cycle through DDS, on
python-can's udp_multicast), for the tanh step and the 2 Hz sine; each
``loop_monitor`` asked for (``process``, the default: the cycles published from a
process of their own; ``thread``: from the loop's process), all at the demo's
SCHED_FIFO priority (``--fifo``, 50; 0 = off). Per run: the share of SYNCs
answered late, sample → command on the bus (the loop's p50 and p99) or the
round trip (topics), the tracking beside the chain's offline model
(``can_demo.chain_counterpart``, one SYNC of command delay), whether the bag
holds every cycle, and the CPU each process used over the run (from /proc), as
a share of one core (the monitoring process apart). Timings depend on the
machine and its load: measured here, never asserted in a test.

    .venv/bin/python benchmarks/rig_controller.py [--seconds 60] [--repeats 5]
        [--baseline-repeats 1] [--rate 1000] [--references tanh_step sine]
        [--kernels compiled python] [--monitors process] [--fifo 50] [--param N:=V ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile

import can_chain  # benchmarks/, the script's own folder


def run(args: list[str], out_dir: str, seconds: float) -> dict:
    """One ``can_demo`` run of ``seconds`` (can_chain.py's runner)."""
    return can_chain.run(["--duration", str(seconds), *args], out_dir,
                         timeout=3 * seconds + 300)


def summary(runs: list[dict]) -> dict[str, object]:
    ok = [r for r in runs if "error" not in r]
    out: dict[str, object] = {"runs": len(runs), "failed": len(runs) - len(ok)}
    if not ok:
        return out | {"errors": [r["error"] for r in runs]}
    timing = [r.get("sample_to_command_ms") or r.get("round_trip_ms") for r in ok]
    # a run whose controller tripped (an overrun: late_limit late answers in a row) holds
    # the valve from there on, and every later SYNC counts late
    untripped = [r for r in ok if not r.get("controller_trip")]
    offline = ok[0]["offline_max_abs_error_mm"]
    out |= {
        "late_share": [round(r["late_answers"] / max(r["sync_frames"], 1), 5) for r in ok],
        "p50_ms": [t and round(t["p50_median"], 3) for t in timing],
        "p99_ms": [t and round(t["p99_worst"], 3) for t in timing],
        "max_abs_error_mm": [round(r["max_abs_error_mm"], 4) for r in ok],
        "offline_max_abs_error_mm": round(offline, 4),
        "within_2_percent_of_offline": sum(
            abs(r["max_abs_error_mm"] - offline) <= 0.02 * offline for r in ok),
        "rms_error_mm": [round(r["rms_error_mm"], 4) for r in ok],
        "offline_rms_error_mm": round(ok[0]["offline_rms_error_mm"], 4),
        "rms_within_2_percent_of_offline": sum(
            abs(r["rms_error_mm"] - r["offline_rms_error_mm"]) <= 0.02 * r["offline_rms_error_mm"]
            for r in ok),
        "loop_kernel": sorted({r.get("loop_kernel", "") for r in ok}),
        "verdict_ok": sum(r.get("verdict") == "ok" for r in ok),
        "controller_trips": [r.get("controller_trip") for r in ok],
        "late_share_untripped": [round(r["late_answers"] / max(r["sync_frames"], 1), 5)
                                 for r in untripped],
        "bag_cycles_vs_syncs": [(r["samples"], r["sync_frames"]) for r in ok],
        "monitoring_dropped": [r.get("monitoring_dropped", 0) for r in ok],
        "gc_ms_max": [r.get("gc_ms_max", 0.0) for r in ok],
        "cpu_share_of_a_core": [r["cpu_share_of_a_core"] for r in ok],
        "bridge_fault": [r["bridge_fault"] for r in ok if r["bridge_fault"]],
    }
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--repeats", type=int, default=5, help="runs of rig_controller")
    parser.add_argument("--baseline-repeats", type=int, default=1,
                        help="runs of today's two processes, in the same run")
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="a parameter for rig_controller (as can_demo --param)")
    parser.add_argument("--references", nargs="+", default=["tanh_step", "sine"])
    parser.add_argument("--kernels", nargs="+", default=["compiled", "python"],
                        choices=["compiled", "python"],
                        help="rig_controller's loop_kernel values, each --repeats runs")
    parser.add_argument("--fifo", type=int, default=50,
                        help="can_demo --fifo: SCHED_FIFO of the loop and the rig's answer")
    parser.add_argument("--monitors", nargs="+", default=["process"],
                        choices=["process", "thread"],
                        help="rig_controller's loop_monitor values, each --repeats runs")
    args = parser.parse_args()
    results: dict[str, object] = {"seconds": args.seconds, "rate_hz": args.rate}
    rate = ["--rate", str(args.rate), "--fifo", str(args.fifo)]
    params = [arg for p in args.param for arg in ("--param", p)]
    results["params"] = args.param
    results["fifo"] = args.fifo
    with tempfile.TemporaryDirectory(prefix="rig-controller-bench-") as out:
        for reference in args.references:
            variants = [(f"rig_controller, loop_kernel {k}, loop_monitor {m}", "rig",
                         [*params, "--param", f"loop_monitor:={m}", "--param",
                          f"loop_kernel:={k}"], args.repeats)
                        for k in args.kernels for m in args.monitors]
            variants.append(("can_bridge + controller", "topics", [], args.baseline_repeats))
            for name, loop, extra, repeats in variants:
                if not repeats:
                    continue
                runs = [run(["--loop", loop, "--sync", "periodic", "--reference", reference,
                             *rate, *extra], out, args.seconds)
                        for _ in range(repeats)]
                results[f"{reference}, {name}"] = summary(runs)
                print(f"{reference}, {name}: done", file=sys.stderr)
    print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
