"""The CAN chain across processes: tracking and round trip per SYNC mode and rate.

Runs ``make demo-can`` (virtual_rig + the rig loop, or can_bridge + controller
on topics, + recorder over udp_multicast, in a network namespace of its own) ``--repeats`` times for
each configuration and prints one JSON: per configuration the tracking
(max |e|, RMS) next to the chain's offline model, the late answers, and the
round trip bridge → controller → bridge (median and worst p99 of the 1 s
reports). Timings depend on the machine and its load: they are measured
here, never asserted in a test.

    .venv/bin/python benchmarks/can_chain.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile

from ehydraulic_control.tools.can_demo import DEGRADED_EXIT

CONFIGURATIONS = {
    "lockstep 1 kHz, PID": ["--loop", "topics", "--sync", "lockstep"],
    "lockstep 1 kHz, near-IO + predictor": ["--loop", "topics", "--sync", "lockstep",
                                            "--structure", "io_linearizing"],
    "lockstep 1 kHz, near-IO + predictor + velocity observer": [
        "--loop", "topics", "--sync", "lockstep", "--structure", "io_linearizing",
        "--velocity", "observer"],
    "lockstep 1 kHz, near-IO + predictor + observer + sampled force loop": [
        "--loop", "topics", "--sync", "lockstep", "--structure", "io_linearizing",
        "--velocity", "observer", "--sampled"],
    "periodic 250 Hz, PID": ["--loop", "topics", "--sync", "periodic", "--rate", "250"],
    "periodic 500 Hz, PID": ["--loop", "topics", "--sync", "periodic", "--rate", "500"],
    "periodic 1 kHz, PID": ["--loop", "topics", "--sync", "periodic"],
    "rig loop, periodic 1 kHz, PID": ["--loop", "rig"],
    "rig loop, periodic 2 kHz, PID": ["--loop", "rig", "--rate", "2000"],
}


def run(args: list[str], out_dir: str, timeout: float = 600.0) -> dict:
    """One ``can_demo --json`` run: its result, or {"error": its last line}."""
    proc = subprocess.run([sys.executable, "-m", "ehydraulic_control.tools.can_demo", "--json",
                           "--out-dir", out_dir, *args], capture_output=True, text=True,
                          timeout=timeout)
    if proc.returncode not in (0, DEGRADED_EXIT):  # a degraded run ran: its figures count
        return {"error": proc.stderr.strip().splitlines()[-1:] or ["exit code "
                                                                   f"{proc.returncode}"]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def summary(runs: list[dict]) -> dict[str, object]:
    ok = [r for r in runs if "error" not in r]
    out: dict[str, object] = {"runs": len(runs), "failed": len(runs) - len(ok)}
    if not ok:
        return out | {"errors": [r["error"] for r in runs]}
    trips = [r["round_trip_ms"] for r in ok if r["round_trip_ms"]]
    out |= {
        "max_abs_error_mm": [round(r["max_abs_error_mm"], 4) for r in ok],
        "rms_error_mm": [round(r["rms_error_mm"], 4) for r in ok],
        "offline_max_abs_error_mm": round(ok[0]["offline_max_abs_error_mm"], 4),
        "offline_rms_error_mm": round(ok[0]["offline_rms_error_mm"], 4),
        "late_answer_share": [round(r["late_answers"] / max(r["sync_frames"], 1), 4)
                              for r in ok],
        "lockstep_misses": [r["lockstep_misses"] for r in ok],
        "round_trip_p50_ms": [round(t["p50_median"], 3) for t in trips],
        "round_trip_p99_ms": [round(t["p99_worst"], 3) for t in trips],
        "sample_to_command_p50_ms": [round(r["sample_to_command_ms"]["p50_median"], 3)
                                     for r in ok if r.get("sample_to_command_ms")],
        "sample_to_command_p99_ms": [round(r["sample_to_command_ms"]["p99_worst"], 3)
                                     for r in ok if r.get("sample_to_command_ms")],
        "bridge": sorted({r["bridge"] for r in ok}),
    }
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    results = {}
    with tempfile.TemporaryDirectory(prefix="can-chain-") as out_dir:
        for name, extra in CONFIGURATIONS.items():
            print(f"  {name} ...", file=sys.stderr, flush=True)
            results[name] = summary([run(extra, out_dir) for _ in range(args.repeats)])
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
