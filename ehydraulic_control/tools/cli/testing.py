"""``ehydraulic test check`` and ``ehydraulic test run`` (also ``simulate --test``): a test
file checked and drawn without running it, or run offline (docs/tests.md)."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_control.sequence.definition import load_test
from ehydraulic_control.sequence.program import Program, RigLimits, layout
from ehydraulic_control.tools.cli.common import (
    Command,
    UsageError,
    add_rig,
    as_number,
    output_file,
    rig_of,
)

__all__ = ["add_commands", "add_test_options", "peak_line", "run_test_command"]

#: the drawing's samples at most: a longer program is drawn as each bin's min and max
DRAWN = 4000


def _params(path: Path | None, rig: RigParameters) -> ControllerSettings:
    """The controller settings of a ROS params file (its ``controller`` or ``/**`` node,
    or its only one), the node's defaults for the rest; none: the node's defaults."""
    import yaml

    from ehydraulic_control.controller.parameters import settings_from_values

    values: dict = {}
    if path is not None:
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise UsageError(f"--params-file {path}: {exc}") from None
        nodes = data if isinstance(data, dict) else {}
        node = nodes.get("controller") or nodes.get("/**") or \
            (next(iter(nodes.values())) if len(nodes) == 1 else None)
        if not isinstance(node, dict) or not isinstance(node.get("ros__parameters"), dict):
            raise UsageError(f"--params-file {path}: no controller's ros__parameters in it")
        values = node["ros__parameters"]
    return settings_from_values(values, rig)


def _program(args: argparse.Namespace) -> tuple[Program, RigParameters, ControllerSettings]:
    rig = rig_of(args)
    settings = _params(args.params_file, rig)
    test = load_test(args.file)
    return layout(test, args.start, RigLimits.of(rig, settings)), rig, settings


def _describe(program: Program) -> list[str]:
    low, high = program.span()
    lines = [f"test {program.test.name!r}: {len(program.segments)} steps once unrolled, "
             f"{program.duration:.6g} s at {program.control_rate:g} Hz "
             f"({program.samples} samples), {program.cycles} counted cycles, "
             f"levels {low:g} .. {high:g} m"]
    for seg in program.segments[:8]:
        lines.append(f"  {seg.path:<28} {type(seg.step).__name__.lower():<12} "
                     f"{seg.t0:10.4f} s  {seg.start:+.6f} -> {seg.end:+.6f} m"
                     + (f"  {seg.cycles} cycles" if seg.cycles else ""))
    if len(program.segments) > 8:
        lines.append(f"  … {len(program.segments) - 8} more")
    detectors = {id(d): d for seg in program.segments for d in program.detectors_of(seg.index)}
    for d in detectors.values():
        rule = f"|error| > {d.error:g}" if d.against_command else f"in [{d.low:g}, {d.high:g}]"
        lines.append(f"  detector {d.name!r}: {d.signal} {rule}, {d.persistence:g} s, "
                     f"{d.action}")
    return lines


def _draw(program: Program, path: Path) -> None:
    """The command over the program: every sample when it has few, else each of DRAWN
    bins' lowest and highest sample (so that a cyclic step shows its envelope)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dt = 1.0 / program.control_rate
    n = program.samples
    fig, ax = plt.subplots(figsize=(10, 4))
    if n <= 2 * DRAWN:
        t = np.arange(n) * dt
        ax.plot(t, program.command(t)[0][:, 0] * 1e3, lw=0.8)
    else:
        edges = np.linspace(0, n, DRAWN + 1).astype(int)
        lows, highs = np.empty(DRAWN), np.empty(DRAWN)
        per_bin = 2000  # samples evaluated per bin at most, evenly spread
        for j in range(DRAWN):
            k = np.unique(np.linspace(edges[j], edges[j + 1] - 1,
                                      min(per_bin, edges[j + 1] - edges[j])).astype(int))
            x = program.command(k * dt)[0][:, 0]
            lows[j], highs[j] = x.min(), x.max()
        mid = (edges[:-1] + edges[1:]) * 0.5 * dt
        ax.fill_between(mid, lows * 1e3, highs * 1e3, step="mid", lw=0.5)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("x_d [mm]")
    ax.set_title(f"{program.test.name}: {program.cycles} counted cycles")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _cmd_check(args: argparse.Namespace) -> int:
    program, _, _ = _program(args)
    for line in _describe(program):
        print(line)
    if args.plot:
        _draw(program, args.plot)
        print(f"wrote {args.plot}")
    return 0


def _write_csv(path: Path, header: tuple[str, ...], rows) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows([[f"{v:.9g}" for v in row] for row in rows])


def run_test_command(args: argparse.Namespace) -> int:
    """Run the test offline; write its captures into ``--out-dir``; exit 0 when it
    completed, 3 when a detector or the supervisor ended it."""
    from ehydraulic_control.sequence.run import FULL_RECORD, run_test

    program, rig, settings = _program(args)
    print(_describe(program)[0])
    run = run_test(program, rig, settings, integrator=args.integrator)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = run.summary()
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    _write_csv(out / "peaks.csv", ("cycle", "t_peak_s", "peak_m", "command_peak_m",
                                   "t_valley_s", "valley_m", "command_valley_m"), run.peaks)
    _write_csv(out / "crossings.csv", ("level_m", "t_s", "direction", "cycles"),
               run.crossings)
    _write_csv(out / "rainflow.csv", ("range_m", "cycles"), run.rainflow)
    _write_csv(out / "full_cycles.csv", FULL_RECORD, run.full)
    for trip in run.trips:
        print(f"  {trip.line()}")
    print(f"{run.end}{f' ({run.cause})' if run.cause else ''}: {run.cycles} of "
          f"{program.cycles} cycles, {run.duration:.6g} s of {program.duration:.6g} s in "
          f"{run.wall_s:.1f} s wall; max |e| {run.max_error * 1e3:.4f} mm; "
          f"{len(run.peaks)} peaks, {len(run.crossings)} crossings, "
          f"{len(run.full)} rows in full; wrote {out}/")
    if len(run.peaks):
        print(f"  {peak_line(run.peaks)}")
    if args.plot and len(run.peaks):
        from ehydraulic_control.data.analysis import plot_peaks

        plot_peaks(run.peaks, args.plot, program.test.name)
        print(f"wrote {args.plot}")
    return 0 if run.end == "complete" else 3


def peak_line(peaks: np.ndarray) -> str:
    """The peaks and valleys against their commands, in one line."""
    from ehydraulic_control.data.analysis import peak_errors

    e = peak_errors(peaks)
    return (f"{e['cycles']:.0f} cycles: peak − command max {e['peak_max'] * 1e3:.4f} mm "
            f"(median {e['peak_median'] * 1e3:.4f}), valley − command max "
            f"{e['valley_max'] * 1e3:.4f} mm (median {e['valley_median'] * 1e3:.4f})")


def add_test_options(p: argparse.ArgumentParser) -> None:
    """The options every test command has."""
    add_rig(p)
    p.add_argument("--params-file", type=Path, help="the controller's ROS params file "
                   "(e.g. config/controller.yaml); default: the node's defaults")
    p.add_argument("--start", type=as_number, default=0.0,
                   help="the level the test starts from [m]")


def _as_test_file(text: str) -> Path:
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"no test file {path}")
    return path


def add_commands(command: Command) -> None:
    test = command("test", "test files: check one, or run it offline", lambda a: _help(a))
    sub = test.add_subparsers(dest="test_command", metavar="ACTION",
                              parser_class=type(test))
    check = sub.add_parser("check", help="check a test file and draw its command")
    check.set_defaults(func=_cmd_check, parser=check)
    check.add_argument("file", type=_as_test_file, help="the test file (test.yaml)")
    add_test_options(check)
    check.add_argument("--plot", type=output_file, help="write a PNG of the command")
    run = sub.add_parser("run", help="run a test file offline (as simulate --test)")
    run.set_defaults(func=run_test_command, parser=run)
    run.add_argument("file", type=_as_test_file, help="the test file (test.yaml)")
    add_test_options(run)
    run.add_argument("--out-dir", default="runs/test", help="folder for the captures")
    run.add_argument("--integrator", default="rk4", choices=("rk4", "regime"),
                     help="the plant's integrator")
    run.add_argument("--plot", type=output_file,
                     help="write a PNG of the peaks and valleys over the count")


def _help(args: argparse.Namespace) -> int:
    args.parser.print_help()
    return 0

