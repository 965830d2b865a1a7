"""``ehydraulic tune``: poles to gains and back (Eqs. (35), (36)), checked at a rate."""

from __future__ import annotations

import argparse
import json
import math

from ehydraulic_control.core.laws import CascadeGains, IOGains
from ehydraulic_control.core.rig import load_rig, rig_or_default
from ehydraulic_control.core.tuning import (
    Decomposition,
    cascade_decompositions,
    cascade_gains,
    describe,
    io_gains_from_poles,
)
from ehydraulic_control.tools.cli.common import (
    RATE_HZ,
    Command,
    UsageError,
    add_rig,
    as_integer,
    as_number,
    as_pole,
    as_positive,
    as_rate,
    refuse_unused,
)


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
    """--mass, else the rig file's m_p (the packaged rig without --rig)."""
    if args.mass is not None:
        return args.mass
    return load_rig(args.rig).m_p if args.rig is not None else rig_or_default(None).m_p


def _cmd_tune(args: argparse.Namespace) -> int:
    if args.rate is None:
        refuse_unused(args, {d: "only acts with --rate: add --rate HZ to check the gains "
                              "at a control rate" for d in (
                                  "delay", "structure", "sampled", "no_predictor", "k_i",
                                  "friction_slope_max", "valve_hz", "valve_damping", "horizon",
                                  "horizon_moves", "rate_penalty")})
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
    from ehydraulic_control.controller.checks import largest_stable_a, settings_poles
    from ehydraulic_control.controller.settings import ControllerSettings

    rig = rig_or_default(args.rig)
    if args.mass is not None:
        rig = rig.replace(m_p=args.mass)
    settings = ControllerSettings(structure=args.structure, gains=gains,
                                  control_rate=args.rate,
                                  delay_samples=0 if args.no_predictor else args.delay,
                                  sampled_force_loop=args.sampled, k_i=args.k_i,
                                  friction_slope_max=args.friction_slope_max or math.inf,
                                  valve_bandwidth_hz=args.valve_hz,
                                  valve_damping=args.valve_damping, horizon=args.horizon,
                                  horizon_moves=args.horizon_moves,
                                  rate_penalty=args.rate_penalty)
    poles = settings_poles(rig, settings, delay=args.delay)
    best = largest_stable_a(rig, settings, delay=args.delay)
    law = args.structure + (", sampled-data force loop" if args.sampled else "") + \
        (f", predictor over {args.delay}" if settings.delay_samples else "") + \
        (f", k_i = {args.k_i:g}" if args.k_i else "") + \
        (f", friction guard {args.friction_slope_max:g}" if args.friction_slope_max else "") + \
        (f", valve {args.valve_hz:g} Hz" if args.valve_hz else "") + \
        (f", horizon {args.horizon} in {args.horizon_moves} moves, rate penalty "
         f"{args.rate_penalty:g}" if args.horizon else "")
    return {"rate_hz": args.rate, "delay": args.delay, "law": law,
            "radius": poles.radius, "problem": poles.problem,
            "largest_stable_a": best}


def add_commands(command: Command) -> None:
    """This group's commands, on the parser ``command`` adds them to."""
    tune = command("tune", "poles -> gains and back (Eqs. (35), (36))", _cmd_tune)
    tune.add_argument("--pole", type=as_pole, help="all three poles at -A [rad/s]")
    tune.add_argument("--poles", type=as_pole, nargs=3, metavar="P",
                      help="three pole magnitudes [rad/s]")
    tune.add_argument("--k1", type=as_positive, help="[1/s³]")
    tune.add_argument("--k2", type=as_positive, help="[1/s²]")
    tune.add_argument("--k3", type=as_positive, help="[1/s]")
    tune.add_argument("--k-o", dest="k_o", type=as_positive, help="[1/s]")
    tune.add_argument("--k-p", dest="k_p", type=as_positive, help="[N/m]")
    tune.add_argument("--k-v", dest="k_v", type=as_positive, help="[N·s/m]")
    tune.add_argument("--mass", type=as_positive, help="moving mass m_p [kg] (default: the "
                      "rig file's)")
    add_rig(tune)
    tune.add_argument("--rate", type=as_rate, help="check the gains at this control rate "
                      f"[Hz, {RATE_HZ[0]:g}..{RATE_HZ[1]:g}]: discrete closed-loop poles "
                      "and the largest stable a")
    tune.add_argument("--delay", type=as_integer(0, 20, "samples"), default=0,
                      help="with --rate: transport delay [samples]")
    tune.add_argument("--structure", default="io_linearizing",
                      choices=("io_linearizing", "cascade"), help="with --rate: the law")
    tune.add_argument("--sampled", action="store_true",
                      help="with --rate: the sampled-data force loop (and the predictor "
                      "over --delay)")
    tune.add_argument("--no-predictor", action="store_true",
                      help="with --rate: the delay is there but the law does not predict")
    tune.add_argument("--k-i", dest="k_i", type=as_number, default=0.0,
                      help="with --rate: integral gain [N/(m·s)]")
    tune.add_argument("--friction-slope-max", dest="friction_slope_max", type=as_number,
                      default=0.0, help="with --rate: the friction guard [N·s/m] (0: none)")
    tune.add_argument("--valve-hz", dest="valve_hz", type=as_number, default=0.0,
                      help="with --rate: the nominal servovalve bandwidth [Hz] the law "
                      "estimates its spool through and the check linearises (0: ideal)")
    tune.add_argument("--valve-damping", dest="valve_damping", type=as_number, default=0.7,
                      help="with --valve-hz: its damping ratio")
    tune.add_argument("--horizon", type=as_integer(0, 50, "samples"), default=0,
                      help="with --rate: the valve-aware force loop over this many samples")
    tune.add_argument("--horizon-moves", dest="horizon_moves", type=as_integer(1, 10, "moves"),
                      default=4, help="with --horizon: its current moves")
    tune.add_argument("--rate-penalty", dest="rate_penalty", type=as_number, default=0.0,
                      help="with --horizon: the penalty on current steps")
    tune.add_argument("--json", action="store_true", help="machine-readable output")

