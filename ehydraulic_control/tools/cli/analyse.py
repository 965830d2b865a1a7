"""``ehydraulic analyze`` and ``recover``: a recorded run's metrics and plots, a bag a killed
recorder left."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ehydraulic_control.core.rig import rig_or_default
from ehydraulic_control.data.bag import BagError
from ehydraulic_control.tools.cli.common import Command, add_rig, output_file


def _state_words(change: dict[str, float]) -> str:
    """``FAULT (tracking_error)`` for a state change of ``analysis.state_changes``."""
    from ehydraulic_control.controller.supervisor import FAULT_CAUSES, STATES

    code, cause = change["state"], change["cause"]
    name = STATES[int(code)] if code.is_integer() and 0 <= code < len(STATES) else f"{code:g}"
    if name == "FAULT":
        known = cause == cause and cause.is_integer() and 0 <= cause < len(FAULT_CAUSES)
        name += f" ({FAULT_CAUSES[int(cause)] if known else 'cause not recorded'})"
    return name


def _cmd_analyze(args: argparse.Namespace) -> int:
    from ehydraulic_control.data.analysis import (
        NoCyclesError,
        law_line,
        load_run,
        peak_errors,
        plot,
        plot_peaks,
        report,
        test_peaks,
    )

    rig = rig_or_default(args.rig)
    try:
        run = load_run(args.bag, progress=not args.json)
    except NoCyclesError as exc:  # a run that failed before its first cycle: its last state
        raise BagError(f"{exc} (last state {_state_words(exc.last)})") from None
    data = report(run, rig.i_rated)
    peaks = test_peaks(args.bag)  # a test's counted cycles, when the run played one
    if len(peaks):
        data["test_peaks"] = peak_errors(peaks)
    if args.plot:
        plot(run, args.plot, rig.i_rated, (rig.p_S, rig.p_R))
        data["plot"] = str(args.plot)
        if len(peaks):
            data["peaks_plot"] = str(args.plot.with_name(f"{args.plot.stem}-peaks.png"))
            plot_peaks(peaks, data["peaks_plot"], Path(args.bag).name)
    if args.json:
        print(json.dumps(data, indent=2, default=str))
        return 0
    print(f"{run.path}: {data['duration_s']:.3f} s, "
          + ", ".join(f"{k} {v}" for k, v in sorted(run.counts.items())))
    print(f"  law: {law_line(run)}")
    if run.truncated:
        print(f"  the bag is cut ({run.truncation_reason}): analysed the readable part "
              f"(ehydraulic recover makes it a complete file)")
    for seg in data["segments"]:
        t0, t1 = seg["t0"] - run.status_t[0], seg["t1"] - run.status_t[0]
        line = (f"  {seg['kind']:<8} [{t0:7.3f}, {t1:7.3f}] s  max|e| "
                f"{seg['max_abs_error'] * 1e3:7.3f} mm"
                f"  RMS {seg['rms_error'] * 1e3:7.3f} mm  mean|e| {seg['mean_abs_error'] * 1e3:.3f}"
                f" ± {seg['std_abs_error'] * 1e3:.3f} mm  max|e|/max|ẋ_d| "
                f"{seg['normalised'] * 1e3:.3f} ms  saturated {seg['saturated_share'] * 100:.1f} %")
        print(line)
        if "step" in seg:
            st = seg["step"]
            print(f"           step {st['amplitude'] * 1e3:+.3f} mm: rise (10-90 %) "
                  f"{st['rise_time'] * 1e3:.1f} ms, overshoot {st['overshoot'] * 100:.2f} %, "
                  f"settling (2 %) {st['settling_time'] * 1e3:.1f} ms, steady-state error "
                  f"{st['steady_state_error'] * 1e6:.2f} µm")
    if data["peak_p_b_Pa"] is not None:
        print(f"  peak pressures: p_b {data['peak_p_b_Pa'] / 1e6:.2f} MPa, "
              f"p_t {data['peak_p_t_Pa'] / 1e6:.2f} MPa")
    for c in data["gain_changes"]:
        print(f"  gain change at {c['t'] - run.status_t[0]:.3f} s: {c['name']} = {c['value']}")
    for change in data["state_changes"]:
        print(f"  state at {change['t'] - run.status_t[0]:.3f} s: {_state_words(change)}")
    if len(peaks):
        from ehydraulic_control.tools.cli.testing import peak_line

        print(f"  test: {peak_line(peaks)}")
    if args.plot:
        print(f"  plot: {args.plot}")
        if len(peaks):
            print(f"  peaks plot: {data['peaks_plot']}")
    return 0



def _cmd_recover(args: argparse.Namespace) -> int:
    from ehydraulic_control.data.bag import recover

    out = args.out or args.bag.with_name(args.bag.stem + "-recovered.mcap")
    report = recover(args.bag, out)
    state = (f"the file ends in a cut record ({report.reason})" if report.truncated
             else "the file was complete")
    print(f"{out}: {report.messages} messages on {report.channels} channels recovered; "
          f"{state}")
    for topic, n in sorted(report.per_topic.items()):
        print(f"  {topic:<36} {n}")
    return 0


def add_commands(command: Command) -> None:
    """This group's commands, on the parser ``command`` adds them to."""
    ana = command("analyze", "metrics and plots of a recorded run (MCAP)", _cmd_analyze)
    ana.add_argument("bag", type=Path, help="the .mcap (ours or ros2 bag record -s mcap)")
    ana.add_argument("--plot", type=output_file, help="write a PNG of the run")
    ana.add_argument("--json", action="store_true", help="machine-readable output")
    add_rig(ana)


    rec = command("recover", "a valid bag from one a killed recorder left", _cmd_recover)
    rec.add_argument("bag", type=Path, help="the .mcap to recover")
    rec.add_argument("-o", "--out", type=Path, help="output (default: NAME-recovered.mcap)")

