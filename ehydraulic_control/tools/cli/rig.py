"""``ehydraulic identify``: the rig's parameters from a recorded run (commissioning)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ehydraulic_control.core.rig import rig_or_default
from ehydraulic_control.tools.cli.common import Command, add_rig, output_file


def _cmd_identify(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.identify import run_identify

    start = rig_or_default(args.rig)
    summary = run_identify(args.bag, start, args.fix, args.out, args.plot)
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
        return 0
    print(f"{args.bag}: delay {summary['sensor']['delay_samples']} samples "
          f"(cost by delay: " + ", ".join(f"{k}: {v:.3g}" for k, v in
                                           summary["cost_by_delay"].items()) + ")")
    for name, e in summary["estimates"].items():
        se = e["std_error"]
        rel = f"± {abs(se / e['value']) * 100:6.2f} %" if se == se and e["value"] else \
            "(kept)"
        flag = "" if e["identified"] else "  not identified"
        print(f"  {name:<19} {e['value']:<12.6g} {rel}{flag}")
    print("  residual RMS: " + ", ".join(f"{k} {v:.4g}" for k, v in
                                         summary["residual_rms"].items()))
    if summary["missing_cycles"]:
        print(f"  {summary['missing_cycles']} of {summary['cycles']} cycles missing from "
              f"the bag")
    if (glitches := summary["skipped_samples"] - summary["missing_cycles"]) > 0:
        print(f"  {glitches} samples with NaN skipped")
    for w in summary["warnings"]:
        print(f"  warning: {w}")
    print(f"  wrote {summary['out']}" + (f", plot {summary['plot']}" if "plot" in summary
                                          else ""))
    return 0


def add_commands(command: Command) -> None:
    """This group's commands, on the parser ``command`` adds them to."""
    from ehydraulic_control.core.identification import FREE

    idf = command("identify", "the rig's parameters from a recorded run, with standard "
                  "errors (commissioning)", _cmd_identify)
    idf.add_argument("bag", type=Path, help="the run's .mcap: the controller's status and "
                     "the pressures, best an excitation run (reference.type: excitation)")
    idf.add_argument("--fix", nargs="+", default=[], metavar="KEY",
                     help="keep these at the start rig's values; any of " + ", ".join(FREE))
    idf.add_argument("--out", type=Path, default=Path("identified.yaml"),
                     help="the identified rig (config/rig.yaml's layout)")
    idf.add_argument("--plot", type=output_file, help="PNG: measured against the model")
    idf.add_argument("--json", action="store_true", help="machine-readable output")
    add_rig(idf)

