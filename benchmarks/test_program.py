"""A long fatigue test offline: 10⁵ cycles of a 5 Hz sine (5.6 hours of rig time) through
``ehydraulic simulate --test``'s runner, timed; its count, its peaks against the command,
and the size of what it writes; JSON.

The test is one cyclic step (4 mm about 0, ramp-in and ramp-out 5 cycles) with a tracking
detector and cycles recorded in full on a logarithmic spacing (4 per decade); the law is
the node's default (the PID, one sample of delay), the plant the nominal rig at 1 kHz.

    PYTHONPATH=. .venv/bin/python benchmarks/test_program.py [--cycles 100000]
        [--integrator rk4|regime]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from ehydraulic_control.controller.parameters import settings_from_values
from ehydraulic_control.core.rig import default_rig

AMPLITUDE = 0.004


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=100_000)
    parser.add_argument("--frequency", type=float, default=5.0)
    parser.add_argument("--integrator", default="rk4", choices=("rk4", "regime"))
    args = parser.parse_args()
    from ehydraulic_control.tools.cli import main as cli

    rig = default_rig()
    settings = settings_from_values({}, rig)
    with tempfile.TemporaryDirectory() as folder:
        test = Path(folder) / "fatigue.yaml"
        test.write_text(yaml.safe_dump({"test": {
            "name": f"{args.cycles} cycles at {args.frequency:g} Hz",
            "detectors": [{"name": "tracking", "signal": "tracking_error",
                           "band": [-0.002, 0.002], "persistence": 0.01, "action": "stop"}],
            "acquisition": {"full_cycles": {"per_decade": 4}, "level_crossings": [0.0]},
            "steps": [{"cyclic": {"amplitude": AMPLITUDE, "frequency": args.frequency,
                                  "count": args.cycles, "ramp_in": 5, "ramp_out": 5}}]}}))
        out = Path(folder) / "out"
        wall = time.perf_counter()
        with contextlib.redirect_stdout(sys.stderr):  # stdout is the JSON alone
            code = cli(["test", "run", str(test), "--out-dir", str(out), "--integrator",
                        args.integrator])
        wall = time.perf_counter() - wall
        summary = json.loads((out / "summary.json").read_text())
        peaks = np.loadtxt(out / "peaks.csv", delimiter=",", skiprows=1, ndmin=2)
        steady = peaks[5:-5]
        sizes = {p.name: p.stat().st_size for p in sorted(out.iterdir())}
    print(json.dumps({
        "machine": platform.machine(), "python": sys.version.split()[0],
        "cycles_asked": args.cycles, "frequency_hz": args.frequency,
        "integrator": args.integrator, "exit_code": code, "end": summary["end"],
        "cycles_counted": summary["cycles"], "peak_rows": len(peaks),
        "count_exact": summary["cycles"] == args.cycles and len(peaks) == args.cycles
        and peaks[:, 0].tolist() == list(range(1, args.cycles + 1)),
        "program_s": summary["program_s"], "wall_s": wall, "run_wall_s": summary["wall_s"],
        "rig_s_per_wall_s": summary["program_s"] / summary["wall_s"],
        "control_rate_hz": settings.control_rate, "structure": settings.structure,
        "max_error_mm": summary["max_error_mm"],
        "peak_error_pct_max": float(np.max(np.abs(steady[:, 2] - steady[:, 3]))
                                    / AMPLITUDE * 100),
        "valley_error_pct_max": float(np.max(np.abs(steady[:, 5] - steady[:, 6]))
                                      / AMPLITUDE * 100),
        "full_rows": summary["full_rows"], "files_bytes": sizes}, indent=2))


if __name__ == "__main__":
    main()
