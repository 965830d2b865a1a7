"""The ``ehydraulic`` command line: tune, simulate, compare, demo, analyze, paper, sweep,
recover.

Bad input gives one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from ehydraulic_control.core.law_registry import (
    POSITION_STRUCTURES,
    default_pid_gains,
    make_position_law,
)
from ehydraulic_control.core.laws import CascadeGains, GainError, IOGains, PIDGains
from ehydraulic_control.core.reference import REFERENCE_TYPES, ReferenceError, make_reference
from ehydraulic_control.core.rig import RigParameterError, RigParameters, load_rig, rig_or_default
from ehydraulic_control.core.tuning import (
    Decomposition,
    TuningError,
    cascade_decompositions,
    cascade_gains,
    describe,
    io_gains_from_poles,
)
from ehydraulic_control.data.bag import BagError

__all__ = ["main"]


class UsageError(Exception):
    """Bad command-line input: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line and exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _positive(text: str) -> float:
    value = _number(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return value


# ------------------------------------------------------------------ tune


def _format_pole(p: complex) -> str:
    if abs(p.imag) < 1e-9 * max(1.0, abs(p)):
        return f"{p.real:.4g}"
    return f"{p.real:.4g}{p.imag:+.4g}j"


def _print_table(decompositions: list[Decomposition], m_p: float) -> None:
    print(f"m_p = {m_p:g} kg; {len(decompositions)} cascade decomposition(s)"
          + (", fastest inner loop first" if len(decompositions) > 1 else ""))
    header = (f"{'':>3} {'k_o [1/s]':>11} {'k_p [N/m]':>11} {'k_v [N·s/m]':>12} "
              f"{'k1 [1/s³]':>11} {'k2 [1/s²]':>11} {'k3 [1/s]':>10} "
              f"{'inner pole':>10} {'outer poles [rad/s]':>22} {'ω_n':>8} {'ζ':>6}")
    print(header)
    for n, d in enumerate(decompositions, 1):
        g, io = d.gains, d.io
        outer = ", ".join(_format_pole(p) for p in d.outer_poles)
        print(f"{n:>3} {g.k_o:>11.5g} {g.k_p:>11.5g} {g.k_v:>12.5g} {io.k1:>11.5g} "
              f"{io.k2:>11.5g} {io.k3:>10.5g} {d.inner_pole:>10.4g} {outer:>22} "
              f"{d.omega_n:>8.4g} {d.zeta:>6.3f}")


def _mass(args: argparse.Namespace) -> float:
    if args.mass is not None:
        return args.mass
    if args.rig is not None:
        return load_rig(args.rig).m_p
    raise UsageError("missing --mass M (kg) or --rig FILE")


def _cmd_tune(args: argparse.Namespace) -> int:
    modes = [args.pole is not None, args.poles is not None,
             any(v is not None for v in (args.k1, args.k2, args.k3)),
             any(v is not None for v in (args.k_o, args.k_p, args.k_v))]
    if sum(modes) != 1:
        raise UsageError("give exactly one of --pole A, --poles P1 P2 P3, "
                         "--k1 --k2 --k3, or --k-o --k-p --k-v")
    m_p = _mass(args)
    if args.pole is not None:
        decompositions = [describe(cascade_gains(args.pole, m_p), m_p)]
    elif args.poles is not None:
        decompositions = cascade_decompositions(io_gains_from_poles(args.poles), m_p)
    elif modes[2]:
        if None in (args.k1, args.k2, args.k3):
            raise UsageError("--k1, --k2 and --k3 go together")
        decompositions = cascade_decompositions(IOGains(args.k1, args.k2, args.k3), m_p)
    else:
        if None in (args.k_o, args.k_p, args.k_v):
            raise UsageError("--k-o, --k-p and --k-v go together")
        gains = CascadeGains(args.k_o, args.k_p, args.k_v)
        decompositions = [describe(gains, m_p)]
    discrete = _discrete_check(args, decompositions[0].gains) if args.rate else None
    if args.json:
        items = [d.as_dict() for d in decompositions]
        out = items[0] if len(items) == 1 else items
        if discrete is not None:
            out = {"gains": out, "discrete": discrete}
        print(json.dumps(out, indent=2))
    else:
        _print_table(decompositions, m_p)
        if discrete is not None:
            d = discrete
            print(f"\nat {d['rate_hz']:g} Hz with {d['delay']} sample(s) of delay "
                  f"({d['law']}), nominal rig linearised at rest and moving:")
            print(f"  largest |z| = {d['radius']:.4f}: "
                  + (d["problem"] or "stable and damped (accepted by the controller)"))
            print(f"  largest stable a on the rule (36): {d['largest_stable_a']:.0f} rad/s")
    return 0


def _discrete_check(args: argparse.Namespace, gains: CascadeGains) -> dict[str, object]:
    """The controller's discrete-time check for the first decomposition (issue: sample rate)."""
    from ehydraulic_control.controller.checks import largest_stable_a, loop_poles
    from ehydraulic_control.controller.settings import ControllerSettings

    rig = rig_or_default(args.rig)
    if args.mass is not None:
        rig = rig.replace(m_p=args.mass)
    if not 0 <= args.delay <= 20:
        raise UsageError(f"--delay {args.delay} must be 0..20 samples")
    settings = ControllerSettings(structure=args.structure, gains=gains,
                                  control_rate=args.rate,
                                  delay_samples=0 if args.no_predictor else args.delay,
                                  sampled_force_loop=args.sampled, k_i=args.k_i)
    poles = loop_poles(rig, settings, delay=args.delay)
    best = largest_stable_a(rig, settings, delay=args.delay)
    law = args.structure + (", sampled-data force loop" if args.sampled else "") + \
        (f", predictor over {args.delay}" if settings.delay_samples else "") + \
        (f", k_i = {args.k_i:g}" if args.k_i else "")
    return {"rate_hz": args.rate, "delay": args.delay, "law": law,
            "radius": poles.radius, "problem": poles.problem,
            "largest_stable_a": best}


# ------------------------------------------------------------------ simulate


def _rig(args: argparse.Namespace) -> RigParameters:
    return rig_or_default(args.rig)


def _cascade_from_args(args: argparse.Namespace, m_p: float) -> CascadeGains:
    explicit = [args.k_o, args.k_p, args.k_v]
    if any(v is not None for v in explicit):
        if None in explicit:
            raise UsageError("--k-o, --k-p and --k-v go together")
        if args.pole is not None:
            raise UsageError("give --pole or --k-o/--k-p/--k-v, not both")
        return CascadeGains(*explicit)
    return cascade_gains(args.pole if args.pole is not None else 250.0, m_p)


def _pid_from_args(args: argparse.Namespace, rig: RigParameters) -> PIDGains:
    base = default_pid_gains(rig)
    return PIDGains(
        p=base.p if args.pid_p is None else args.pid_p,
        i=base.i if args.pid_i is None else args.pid_i,
        d=base.d if args.pid_d is None else args.pid_d,
        ff=base.ff if args.pid_ff is None else args.pid_ff,
        anti_windup=args.anti_windup,
    )


def _reference_from_args(args: argparse.Namespace):
    return make_reference(args.reference, amplitude=args.amplitude, offset=args.offset,
                          start_time=args.start_time, rise_time=args.rise_time,
                          frequency=args.frequency, f1=args.f1,
                          duration=args.chirp_duration)


def _simulate(structure: str, args: argparse.Namespace, rig: RigParameters):
    from ehydraulic_sim.runner import run_closed_loop

    dt = 1.0 / args.control_rate
    law = make_position_law(structure, rig, dt, cascade=_cascade_from_args(args, rig.m_p),
                            pid=_pid_from_args(args, rig), sign_rule=args.sign_rule,
                            derivative=args.derivative, cutoff_hz=args.cutoff_hz)
    return run_closed_loop(law, _reference_from_args(args), rig, duration=args.duration,
                           control_rate=args.control_rate, x0=args.initial_position)


def _print_metrics(label: str, result) -> None:
    m = result.metrics()
    print(f"{label:<16} max|e| = {m.max_abs_error * 1e3:8.4f} mm   "
          f"RMS e = {m.rms_error * 1e3:8.4f} mm   "
          f"saturated {m.saturated_share * 100:5.1f} %")


def _cmd_simulate(args: argparse.Namespace) -> int:
    rig = _rig(args)
    result = _simulate(args.structure, args, rig)
    if args.out:
        result.write_csv(args.out)
        print(f"wrote {args.out} ({len(result.t)} rows)")
    _print_metrics(args.structure, result)
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    rig = _rig(args)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    print(f"Offline closed loop, default rig (m_p = {rig.m_p} kg): tanh step "
          f"{args.amplitude * 1e3:g} mm, rise {args.rise_time * 1e3:g} ms, "
          f"poles -{args.pole if args.pole else 250:g}, {args.control_rate:g} Hz control")
    for structure in POSITION_STRUCTURES:
        result = _simulate(structure, args, rig)
        path = out / f"demo_{structure}.csv"
        result.write_csv(path)
        _print_metrics(structure, result)
    print(f"traces in {out}/demo_*.csv")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.ros_demo import DemoError, run_ros_demo

    try:
        run_ros_demo(args.out_dir, domain=args.domain, pole=args.pole,
                     k_p_factor=args.k_p_factor)
    except DemoError as exc:
        print(f"ehydraulic demo: {exc}", file=sys.stderr)
        return 1
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    from ehydraulic_control.data.analysis import load_run, plot, report

    rig = rig_or_default(args.rig)
    run = load_run(args.bag, progress=not args.json)
    data = report(run, rig.i_rated)
    if args.plot:
        plot(run, args.plot, rig.i_rated)
        data["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(data, indent=2, default=str))
        return 0
    print(f"{run.path}: {data['duration_s']:.3f} s, "
          + ", ".join(f"{k} {v}" for k, v in sorted(run.counts.items())))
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
    if args.plot:
        print(f"  plot: {args.plot}")
    return 0


def _cmd_paper(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.paper import reproduce

    result = reproduce(args.out, rate=args.rate, duration=args.duration, rig=_rig(args))
    print("\n".join(result["table"]))
    print(f"Fig. 3: largest |Δx_p| near-IO vs cascade = {result['fig3_max_difference_m']:.2e} m")
    print("wrote " + ", ".join(result["files"]))
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.sweep import parse_range, sweep

    poles = parse_range(args.pole) if ":" in args.pole else [_positive(args.pole)]
    factors = parse_range(args.factors) if args.vary else None
    rows = sweep(poles, rate=args.rate, realistic=args.realistic, structure=args.structure,
                 duration=args.duration, rig=_rig(args), out=args.out, vary=args.vary,
                 factors=factors)
    key = args.vary or "pole"
    print(f"{key:>10} {'max|e| mm':>10} {'RMS mm':>8} {'overshoot %':>12} "
          f"{'saturated %':>12} {'finite':>7} {'accepted':>9} {'|z|':>7}")
    for r in rows:
        print(f"{r[key]:>10.4g} {r['max_abs_error_mm']:>10.4f} {r['rms_error_mm']:>8.4f} "
              f"{r['overshoot_pct']:>12.2f} {r['saturated_pct']:>12.1f} "
              f"{r['finite']!s:>7} {r['accepted']!s:>9} {r['radius']:>7.4f}")
    good = []
    for r in rows:  # the contiguous range from the slowest pole up
        if not (r["finite"] and r["accepted"]):
            break
        good.append(r)
    if good:
        best = min(good, key=lambda r: r["rms_error_mm"])
        print(f"practical range: {key} {good[0][key]:.4g}...{good[-1][key]:.4g} "
              f"(accepted and finite from the lowest up); lowest RMS there at "
              f"{key} = {best[key]:.4g}")
    if args.out:
        print(f"wrote {args.out}/sweep.csv and {args.out}/sweep.png")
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


# ------------------------------------------------------------------ main


def _add_rig(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", type=Path, help="rig params file (default: config/rig.yaml)")


def _add_sim_options(p: argparse.ArgumentParser) -> None:
    _add_rig(p)
    p.add_argument("--pole", type=_positive, help="all three poles at -A [rad/s] (36)")
    p.add_argument("--k-o", dest="k_o", type=_positive, help="force loop gain [1/s]")
    p.add_argument("--k-p", dest="k_p", type=_positive, help="position gain [N/m]")
    p.add_argument("--k-v", dest="k_v", type=_positive, help="velocity gain [N·s/m]")
    p.add_argument("--pid-p", type=_number, help="PID P gain [A/m]")
    p.add_argument("--pid-i", type=_number, help="PID I gain [A/(m·s)]")
    p.add_argument("--pid-d", type=_number, help="PID D gain [A·s/m]")
    p.add_argument("--pid-ff", type=_number, help="PID velocity feedforward [A·s/m]")
    p.add_argument("--anti-windup", default="back_calculation",
                   choices=("back_calculation", "conditional", "none"))
    p.add_argument("--sign-rule", default="exact", choices=("exact", "previous"))
    p.add_argument("--derivative", default="analytic", choices=("analytic", "numerical"),
                   help="cascade F_p,d derivative")
    p.add_argument("--cutoff-hz", type=_positive, default=200.0,
                   help="numerical derivative low-pass cutoff [Hz]")
    p.add_argument("--reference", default="tanh_step", choices=REFERENCE_TYPES)
    p.add_argument("--amplitude", type=_number, default=0.01, help="[m]")
    p.add_argument("--offset", type=_number, default=0.0, help="[m]")
    p.add_argument("--start-time", type=_number, default=0.1, help="tanh step centre [s]")
    p.add_argument("--rise-time", type=_positive, default=0.05, help="10-90 %% [s]")
    p.add_argument("--frequency", type=_positive, default=2.0, help="sine / chirp f0 [Hz]")
    p.add_argument("--f1", type=_positive, default=10.0, help="chirp end frequency [Hz]")
    p.add_argument("--chirp-duration", type=_positive, default=5.0, help="[s]")
    p.add_argument("--initial-position", type=_number, default=0.0, help="x_p(0) [m]")
    p.add_argument("--duration", type=_positive, default=0.5, help="[s]")
    p.add_argument("--control-rate", type=_positive, default=1000.0, help="[Hz]")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ehydraulic``."""
    parser = _Parser(prog="ehydraulic", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    tune = sub.add_parser("tune", help="poles -> gains and back (Eqs. (35), (36))")
    tune.add_argument("--pole", type=_positive, help="all three poles at -A [rad/s]")
    tune.add_argument("--poles", type=_positive, nargs=3, metavar="P",
                      help="three pole magnitudes [rad/s]")
    tune.add_argument("--k1", type=_positive, help="[1/s³]")
    tune.add_argument("--k2", type=_positive, help="[1/s²]")
    tune.add_argument("--k3", type=_positive, help="[1/s]")
    tune.add_argument("--k-o", dest="k_o", type=_positive, help="[1/s]")
    tune.add_argument("--k-p", dest="k_p", type=_positive, help="[N/m]")
    tune.add_argument("--k-v", dest="k_v", type=_positive, help="[N·s/m]")
    tune.add_argument("--mass", type=_positive, help="moving mass m_p [kg]")
    _add_rig(tune)
    tune.add_argument("--rate", type=_positive, help="check the gains at this control rate "
                      "[Hz]: discrete closed-loop poles and the largest stable a")
    tune.add_argument("--delay", type=int, default=0, help="transport delay [samples]")
    tune.add_argument("--structure", default="io_linearizing",
                      choices=("io_linearizing", "cascade"), help="law for --rate")
    tune.add_argument("--sampled", action="store_true",
                      help="with --rate: the sampled-data force loop (and the predictor "
                      "over --delay)")
    tune.add_argument("--no-predictor", action="store_true",
                      help="with --rate: the delay is there but the law does not predict")
    tune.add_argument("--k-i", dest="k_i", type=_number, default=0.0,
                      help="with --rate: integral gain [N/(m·s)]")
    tune.add_argument("--json", action="store_true", help="machine-readable output")
    tune.set_defaults(func=_cmd_tune)

    sim = sub.add_parser("simulate", help="offline closed loop to CSV")
    sim.add_argument("--structure", default="io_linearizing", choices=POSITION_STRUCTURES)
    _add_sim_options(sim)
    sim.add_argument("--out", type=Path, help="CSV file to write")
    sim.set_defaults(func=_cmd_simulate)

    compare = sub.add_parser("compare", help="offline comparison of the three structures")
    _add_sim_options(compare)
    compare.add_argument("--out-dir", default="runs", help="folder for the CSV traces")
    compare.set_defaults(func=_cmd_compare)

    demo = sub.add_parser("demo", help="the ROS demo: plant_sim + controller + recorder")
    demo.add_argument("--out-dir", default="runs", help="folder for the bag and the logs")
    demo.add_argument("--domain", type=int, help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, "
                      "else 100 + PID mod 100)")
    demo.add_argument("--pole", type=_positive, default=250.0,
                      help="all three poles at -A [rad/s]")
    demo.add_argument("--k-p-factor", type=_positive, default=0.5,
                      help="k_p is multiplied by this mid-run")
    demo.set_defaults(func=_cmd_demo)

    ana = sub.add_parser("analyze", help="metrics and plots of a recorded run (MCAP)")
    ana.add_argument("bag", type=Path, help="the .mcap (ours or ros2 bag record -s mcap)")
    ana.add_argument("--plot", type=Path, help="write a PNG of the run")
    ana.add_argument("--json", action="store_true", help="machine-readable output")
    _add_rig(ana)
    ana.set_defaults(func=_cmd_analyze)

    pap = sub.add_parser("paper", help="the paper's Figs. 3-5 in simulation (PNG + table)")
    pap.add_argument("--out", default="runs/paper", help="folder for the figures")
    pap.add_argument("--rate", type=_positive, default=10000.0, help="control rate [Hz]")
    pap.add_argument("--duration", type=_positive, default=0.4, help="[s]")
    _add_rig(pap)
    pap.set_defaults(func=_cmd_paper)

    swp = sub.add_parser("sweep", help="error, overshoot, saturation, stability vs pole")
    swp.add_argument("--pole", default="100:400:25",
                     help="START:STOP:STEP [rad/s], or one pole with --vary")
    swp.add_argument("--vary", choices=("k_o", "k_p", "k_v"),
                     help="sweep this gain by --factors around the rule at --pole")
    swp.add_argument("--factors", default="0.5:4:0.5", help="START:STOP:STEP (with --vary)")
    swp.add_argument("--rate", type=_positive, default=1000.0, help="control rate [Hz]")
    swp.add_argument("--realistic", action="store_true",
                     help="150 Hz valve, β_e −20 %%, friction +30 %%")
    swp.add_argument("--structure", default="io_linearizing",
                     choices=("io_linearizing", "cascade"))
    swp.add_argument("--duration", type=_positive, default=0.4, help="[s]")
    swp.add_argument("--out", help="folder for sweep.csv and sweep.png")
    _add_rig(swp)
    swp.set_defaults(func=_cmd_sweep)

    rec = sub.add_parser("recover", help="a valid bag from one a killed recorder left")
    rec.add_argument("bag", type=Path, help="the .mcap to recover")
    rec.add_argument("-o", "--out", type=Path, help="output (default: NAME-recovered.mcap)")
    rec.set_defaults(func=_cmd_recover)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ehydraulic`` console script."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return int(args.func(args))
    except (UsageError, GainError, TuningError, RigParameterError, ReferenceError,
            BagError, ValueError, OSError) as exc:
        command = f"ehydraulic {argv[0]}" if argv else "ehydraulic"
        if argv is None and len(sys.argv) > 1:
            command = f"ehydraulic {sys.argv[1]}"
        print(f"{command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
