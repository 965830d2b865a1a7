"""The ``ehydraulic`` command line: tune, simulate, compare, demo, analyze, paper, sweep,
montecarlo, recover, param.

Bad input gives one line on stderr, naming the option, the value and the rule, and
exit code 2 (docs/cli.md).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from ehydraulic_control import __version__
from ehydraulic_control.core.defaults import DEFAULT_POLE_RAD_S, DEFAULT_RATE_HZ
from ehydraulic_control.core.integrator import INTEGRATORS
from ehydraulic_control.core.law_registry import POSITION_STRUCTURES, default_pid_gains
from ehydraulic_control.core.laws import CascadeGains, IOGains, PIDGains, SettingsError
from ehydraulic_control.core.reference import (
    REFERENCE_TYPES,
    ReferenceError,
    make_reference,
    reach_problem,
)
from ehydraulic_control.core.rig import (
    RigParameterError,
    RigParameters,
    load_rig,
    read_yaml,
    rig_or_default,
)
from ehydraulic_control.core.tuning import (
    Decomposition,
    TuningError,
    cascade_decompositions,
    cascade_gains,
    describe,
    io_gains_from_poles,
)
from ehydraulic_control.data.bag import BagError
from ehydraulic_control.tools.processes import DEGRADED_EXIT, DOMAIN_MAX

__all__ = ["OneLineParser", "UsageError", "build_parser", "main"]

DESCRIPTION = ("Nonlinear position control of a servo-hydraulic rig: tuning, offline "
               "simulation, the ROS demo, analysis of recorded runs, live parameters.")

# the bounds of the command line's numbers (docs/cli.md): beyond them a run is either
# meaningless or takes longer than anyone waits for
RATE_HZ = (10.0, 20000.0)
DURATION_S = 60.0
POLE_MAX = 1e5  # rad/s


class UsageError(Exception):
    """Bad command-line input: printed as one line, exit code 2."""


class _Help(argparse.HelpFormatter):
    """Help with each option's default, where it has one."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("%(default)" not in text and action.default not in (None, False,
                                                                argparse.SUPPRESS)
                and action.option_strings):
            text += " (default: %(default)s)"
        return text


_ARGV: list[str] = []  # this call's argv: the hint for a value that begins with '-'


class OneLineParser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line and exit 2; no abbreviated options."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        if message.endswith("expected one argument") or "expected 3 arguments" in message:
            option = message.split(":")[0].removeprefix("argument ").split("/")[-1]
            if option in _ARGV:
                after = _ARGV[_ARGV.index(option) + 1:][:1]
                if after and after[0].startswith("-") and after[0][1:2].isdigit():
                    message += (f" (a value that begins with '-' goes after '=': "
                                f"{option}={after[0]})")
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


def _bounded(low: float, high: float, unit: str, *, above: bool = False
             ) -> Callable[[str], float]:
    """A converter to a number in [low, high] (``above``: in (low, high])."""
    def convert(text: str) -> float:
        value = _number(text)
        if value > high or value < low or (above and value == low):
            rule = f"> {low:g}" if above else f">= {low:g}"
            raise argparse.ArgumentTypeError(f"{text!r} must be {rule} and <= {high:g} {unit}")
        return value
    convert.__name__ = "number"
    return convert


def _integer(low: int, high: int, unit: str) -> Callable[[str], int]:
    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text!r} must be {low}..{high} {unit}")
        return value
    convert.__name__ = "integer"
    return convert


_rate = _bounded(*RATE_HZ, "Hz")
_duration = _bounded(0.0, DURATION_S, "s", above=True)
_pole_range = _bounded(0.0, POLE_MAX, "rad/s", above=True)


def _pole(text: str) -> float:
    """A pole's magnitude a (the poles are at −a, as the README writes them)."""
    try:
        return _pole_range(text)
    except argparse.ArgumentTypeError as exc:
        value = _number(text)
        if value < 0.0 and -value <= POLE_MAX:
            raise argparse.ArgumentTypeError(
                f"{exc} (the poles are at -A: give the magnitude, {-value:g})") from None
        raise


_pole.__name__ = "number"


def _range(text: str):
    """START:STOP:STEP, or one positive number."""
    from ehydraulic_control.tools.sweep import parse_range

    if ":" not in text:
        return [_positive(text)]
    try:
        return parse_range(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _segments(text: str) -> tuple[tuple[float, float], ...]:
    """TARGET:DURATION,... [m, s], the targets from the start position."""
    out = []
    for n, item in enumerate(text.split(",")):
        parts = item.split(":")
        if len(parts) != 2:
            raise argparse.ArgumentTypeError(
                f"segment {n} {item!r} must be TARGET:DURATION (m:s), e.g. 0.01:0.2")
        try:
            target, duration = float(parts[0]), float(parts[1])
        except ValueError:
            raise argparse.ArgumentTypeError(f"segment {n} {item!r}: not numbers") from None
        if not (math.isfinite(target) and math.isfinite(duration) and duration > 0.0):
            raise argparse.ArgumentTypeError(
                f"segment {n} {item!r}: a finite target and a positive duration")
        out.append((target, duration))
    return tuple(out)


def _given(args: argparse.Namespace) -> set[str]:
    """The options this call's argv gave (by their dest), not defaulted."""
    actions = args.parser._option_string_actions  # argparse keeps no other record
    given = set()
    for token in _ARGV:
        if token == "--":
            break
        action = actions.get(token.split("=", 1)[0]) if token.startswith("-") else None
        if action is not None:
            given.add(action.dest)
    return given


def _option(args: argparse.Namespace, dest: str) -> str:
    """The option string of ``dest`` (its long form)."""
    for action in args.parser._actions:
        if action.dest == dest and action.option_strings:
            return action.option_strings[-1]
    return dest


def _refuse_unused(args: argparse.Namespace, unused: dict[str, str]) -> None:
    """Options given that this call would ignore: refused, with what to add."""
    given = _given(args)
    for dest, why in unused.items():
        if dest in given:
            raise UsageError(f"{_option(args, dest)} {why}")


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
    """--mass, else the rig file's m_p (the packaged rig without --rig)."""
    if args.mass is not None:
        return args.mass
    return load_rig(args.rig).m_p if args.rig is not None else rig_or_default(None).m_p


def _cmd_tune(args: argparse.Namespace) -> int:
    if args.rate is None:
        _refuse_unused(args, {d: "only acts with --rate: add --rate HZ to check the gains "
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
    return cascade_gains(args.pole if args.pole is not None else DEFAULT_POLE_RAD_S, m_p)


def _pid_from_args(args: argparse.Namespace, rig: RigParameters) -> PIDGains:
    base = default_pid_gains(rig)
    return PIDGains(
        p=base.p if args.pid_p is None else args.pid_p,
        i=base.i if args.pid_i is None else args.pid_i,
        d=base.d if args.pid_d is None else args.pid_d,
        ff=base.ff if args.pid_ff is None else args.pid_ff,
        aff=base.aff if args.pid_aff is None else args.pid_aff,
        dp=base.dp if args.pid_dp is None else args.pid_dp,
        dp_highpass_hz=base.dp_highpass_hz if args.pid_dp_hz is None else args.pid_dp_hz,
        anti_windup=args.anti_windup,
    )


#: the reference options each reference type uses
REFERENCE_OPTIONS = {
    "tanh_step": ("amplitude", "offset", "start_time", "rise_time"),
    "sine": ("amplitude", "offset", "frequency"),
    "chirp": ("amplitude", "offset", "frequency", "f1", "chirp_duration"),
    "hold": ("offset",),
    "segments": ("offset", "segments"),
    "excitation": ("amplitude", "offset"),  # the rest: the controller's reference.excitation_*
}
PID_OPTIONS = ("pid_p", "pid_i", "pid_d", "pid_ff", "pid_aff", "pid_dp", "pid_dp_hz",
               "anti_windup")
MODEL_OPTIONS = ("pole", "k_o", "k_p", "k_v", "sign_rule", "derivative", "cutoff_hz")


def _reference_from_args(args: argparse.Namespace):
    segments = tuple((args.offset + target, d) for target, d in args.segments or ())
    return make_reference(args.reference, amplitude=args.amplitude, offset=args.offset,
                          start_time=args.start_time, rise_time=args.rise_time,
                          frequency=args.frequency, f1=args.f1,
                          duration=args.chirp_duration, segments=segments)


def _check_sim_options(args: argparse.Namespace, structure: str | None) -> None:
    """Refuse what the run would ignore or what no rig can do (``structure`` None: all)."""
    from ehydraulic_control.controller.settings import InterlockLimits

    kind = args.reference
    users = {d: [k for k, used in REFERENCE_OPTIONS.items() if d in used]
             for used in REFERENCE_OPTIONS.values() for d in used}
    _refuse_unused(args, {d: f"does not act on --reference {kind} (it acts on "
                          f"{', '.join(users[d])})"
                          for d in users if d not in REFERENCE_OPTIONS[kind]})
    if kind == "segments" and args.segments is None:
        raise UsageError("--reference segments needs --segments TARGET:DURATION,... "
                         "(targets [m] from --offset, durations [s]), e.g. 0.01:0.2,0:0.2")
    if structure == "pid":
        _refuse_unused(args, {d: "sets the model-based laws; --structure pid takes "
                              "--pid-p, --pid-i, --pid-d, --pid-ff" for d in MODEL_OPTIONS})
    elif structure is not None:
        _refuse_unused(args, {d: f"only acts with --structure pid (this is {structure})"
                              for d in PID_OPTIONS})
    if structure not in (None, "cascade"):
        _refuse_unused(args, {"derivative": "only acts with --structure cascade (its F_p,d "
                                            "derivative)"})
    if args.derivative != "numerical":
        _refuse_unused(args, {"cutoff_hz": "only acts with --derivative numerical"})
    nyquist = 0.5 * args.control_rate
    for dest in ("frequency", "f1"):
        if dest in REFERENCE_OPTIONS[kind] and getattr(args, dest) >= nyquist:
            raise UsageError(f"{_option(args, dest)} {getattr(args, dest):g} Hz must be "
                             f"below half the control rate ({nyquist:g} Hz)")
    limits = InterlockLimits()
    low, high = limits.position_min, limits.position_max
    if not low <= args.initial_position <= high:
        raise UsageError(f"--initial-position {args.initial_position:g} m is outside the "
                         f"soft limits [{low:g}, {high:g}] m")
    if problem := reach_problem(_reference_from_args(args), low, high):
        values = ", ".join(f"{_option(args, d)} {getattr(args, d)!r}"
                           for d in ("amplitude", "offset") if d in REFERENCE_OPTIONS[kind])
        raise UsageError(f"--reference {kind} ({values}): {problem}")


def _simulate(structure: str, args: argparse.Namespace, rig: RigParameters):
    from ehydraulic_control.controller.settings import ControllerSettings, make_law
    from ehydraulic_sim.runner import run_closed_loop

    # the node's way to its law: settings, then the one make_law
    law = make_law(rig, ControllerSettings(
        structure=structure, gains=_cascade_from_args(args, rig.m_p),
        pid=_pid_from_args(args, rig), sign_rule=args.sign_rule, derivative=args.derivative,
        cutoff_hz=args.cutoff_hz, control_rate=args.control_rate))
    plant = rig_or_default(args.plant_rig) if args.plant_rig else rig
    return run_closed_loop(law, _reference_from_args(args), plant, duration=args.duration,
                           control_rate=args.control_rate, x0=args.initial_position)


def _print_metrics(label: str, result) -> None:
    m = result.metrics()
    print(f"{label:<16} max|e| = {m.max_abs_error * 1e3:8.4f} mm   "
          f"RMS e = {m.rms_error * 1e3:8.4f} mm   "
          f"saturated {m.saturated_share * 100:5.1f} %")


def _cmd_simulate(args: argparse.Namespace) -> int:
    _check_sim_options(args, args.structure)
    rig = _rig(args)
    result = _simulate(args.structure, args, rig)
    if args.out:
        result.write_csv(args.out)
        print(f"wrote {args.out} ({len(result.t)} rows)")
    _print_metrics(args.structure, result)
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    _check_sim_options(args, None)
    rig = _rig(args)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if args.plant_rig:
        rig_or_default(args.plant_rig)  # its rules, before the first run
    where = (f"laws from {args.rig or 'the default rig'}, plant {args.plant_rig}"
             if args.plant_rig else "default rig" if not args.rig else str(args.rig))
    print(f"Offline closed loop, {where} (m_p = {rig.m_p} kg): tanh step "
          f"{args.amplitude * 1e3:g} mm, rise {args.rise_time * 1e3:g} ms, "
          f"poles -{args.pole if args.pole else DEFAULT_POLE_RAD_S:g}, {args.control_rate:g} Hz "
          f"control")
    traces = {}
    for structure in POSITION_STRUCTURES:
        result = _simulate(structure, args, rig)
        path = out / f"demo_{structure}.csv"
        result.write_csv(path)
        _print_metrics(structure, result)
        traces[structure] = {k: getattr(result, k) for k in ("t", "x_d", "x_p", "i_v", "F_p")}
    print(f"traces in {out}/demo_*.csv")
    if args.plot:
        from ehydraulic_control.data.analysis import plot_overlay

        plot_overlay(traces, args.plot, rig.i_rated,
                     f"{args.reference.replace('_', ' ')}, {args.control_rate:g} Hz: "
                     + ", ".join(POSITION_STRUCTURES))
        print(f"plot: {args.plot}")
    return 0


def _plant_param(text: str) -> str:
    """plant_sim's ``plant.<PlantOptions field>`` or ``sensors.<SensorOptions field>``."""
    from dataclasses import fields

    from ehydraulic_control.core.integrator import PlantOptions
    from ehydraulic_sim.sensors import SensorOptions

    name, sep, value = text.partition(":=")
    known = [f"plant.{f.name}" for f in fields(PlantOptions)] + \
        [f"sensors.{f.name}" for f in fields(SensorOptions)]
    if not sep or not value:
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME:=VALUE")
    if name not in known:
        raise argparse.ArgumentTypeError(f"{name!r} is not a plant_sim plant.* or sensors.* "
                                          f"parameter (e.g. plant.valve_bandwidth_hz, "
                                          f"sensors.delay_samples)")
    kind, field = (PlantOptions, name[6:]) if name.startswith("plant.") else \
        (SensorOptions, name[8:])
    try:
        parsed = read_yaml(value)
    except Exception:  # yaml's errors have no common base worth naming
        parsed = value
    default = next(f.default for f in fields(kind) if f.name == field)
    if isinstance(default, float) and isinstance(parsed, int) and not isinstance(parsed, bool):
        parsed = float(parsed)  # plant_sim takes 150 for 150.0 too
    try:
        kind(**{field: parsed})  # its rule and range, before anything starts
    except (ValueError, TypeError) as exc:
        raise argparse.ArgumentTypeError(f"{name.split('.')[0]}.{exc}") from None
    return text


def _cmd_demo(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.ros_demo import (
        DemoError,
        demo_gain_problem,
        run_excitation_demo,
        run_ros_demo,
    )

    if not args.excitation and (args.plant_rig or args.plant_param):
        raise UsageError("--plant-rig and --plant-param go with --excitation (the demo's "
                         "plant is the packaged rig)")
    if args.excitation and _given(args) & {"pole", "k_p_factor", "station_port",
                                           "keep_running"}:
        raise UsageError("--pole, --k-p-factor, --station-port and --keep-running are the "
                         "tanh-step demo's; the excitation run uses the PID and no station")
    try:
        if args.excitation:
            if args.plant_rig:
                rig_or_default(args.plant_rig)  # its rules, before anything starts
            result = run_excitation_demo(args.out_dir, domain=args.domain,
                                         plant_rig=args.plant_rig,
                                         plant_params=args.plant_param)
            return 0 if result.verdict == "ok" else DEGRADED_EXIT
        if problem := demo_gain_problem(args.pole, args.k_p_factor):
            raise UsageError(problem)  # before anything starts
        result = run_ros_demo(args.out_dir, domain=args.domain, pole=args.pole,
                              station_port=args.station_port or None,
                              k_p_factor=args.k_p_factor, keep_running=args.keep_running)
    except DemoError as exc:
        print(f"ehydraulic demo: {exc}", file=sys.stderr)
        return 1
    return 0 if result.verdict == "ok" else DEGRADED_EXIT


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
        plot,
        report,
    )

    rig = rig_or_default(args.rig)
    try:
        run = load_run(args.bag, progress=not args.json)
    except NoCyclesError as exc:  # a run that failed before its first cycle: its last state
        raise BagError(f"{exc} (last state {_state_words(exc.last)})") from None
    data = report(run, rig.i_rated)
    if args.plot:
        plot(run, args.plot, rig.i_rated, (rig.p_S, rig.p_R))
        data["plot"] = str(args.plot)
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
    from ehydraulic_control.tools.sweep import sweep

    if args.vary is None:
        _refuse_unused(args, {"factors": "only acts with --vary k_o|k_p|k_v"})
    elif len(args.pole) > 1:
        raise UsageError(f"--vary {args.vary} sweeps one gain around one pole: give --pole "
                         f"A, not a range ({len(args.pole)} poles)")
    poles = args.pole
    factors = args.factors if args.vary else None
    if args.scheduler is not None:
        _check_scheduler(args)
    rows = sweep(poles, rate=args.rate, realistic=args.realistic, structure=args.structure,
                 duration=args.duration, rig=_rig(args), out=args.out, vary=args.vary,
                 factors=factors, workers=args.workers, scheduler=args.scheduler)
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


def _check_scheduler(args: argparse.Namespace) -> None:
    _refuse_unused(args, {"workers": "sets the local cluster's size; --scheduler uses the "
                                     "workers that cluster has"})
    if not args.scheduler.startswith(("tcp://", "tls://", "inproc://")):
        raise UsageError(f"--scheduler {args.scheduler!r} must be an address such as "
                         f"tcp://host:8786")


def _add_cluster(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=_integer(1, 64, "workers"), default=2,
                   help="the local Dask cluster's worker processes")
    p.add_argument("--scheduler", help="a Dask scheduler to run on, e.g. tcp://host:8786 "
                   "(default: a local cluster on 127.0.0.1)")


def _cmd_montecarlo(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.montecarlo import METRICS, MISMATCH, montecarlo

    rig = _rig(args)
    if args.structure == "pid":
        _refuse_unused(args, {"pole": "sets the model-based laws; --structure pid takes "
                                      "--pid-p, --pid-i, --pid-ff, --pid-dp"})
        base = default_pid_gains(rig)
        gains = PIDGains(p=base.p if args.pid_p is None else args.pid_p,
                         i=base.i if args.pid_i is None else args.pid_i,
                         ff=base.ff if args.pid_ff is None else args.pid_ff,
                         dp=base.dp if args.pid_dp is None else args.pid_dp)
    else:
        _refuse_unused(args, {d: "only acts with --structure pid"
                              for d in ("pid_p", "pid_i", "pid_ff", "pid_dp")})
        gains = cascade_gains(args.pole, rig.m_p)
    if args.scheduler is not None:
        _check_scheduler(args)
    result = montecarlo(args.structure, rig, gains, cases=args.cases, seed=args.seed,
                        reference=args.reference, duration=args.duration, rate=args.rate,
                        workers=args.workers, scheduler=args.scheduler,
                        integrator=args.integrator)
    table = result.table()
    n_bad = int((~result.stable).sum())
    if args.out:
        header = ",".join(["case", *MISMATCH, *METRICS, "stable"])
        from ehydraulic_control.tools.montecarlo import draw

        rows = [",".join([str(k), *(f"{getattr(draw(args.seed, k), m):.6g}" for m in MISMATCH),
                          *(f"{v:.6g}" for v in result.metrics[k])])
                for k in range(args.cases)]
        Path(args.out).write_text(header + "\n" + "\n".join(rows) + "\n")
    if args.json:
        print(json.dumps({"cases": args.cases, "diverged": n_bad, "workers": result.workers,
                          "table": table}, indent=2))
        return 0
    print(f"{args.structure} on {args.cases} random rigs ({', '.join(MISMATCH)} drawn "
          f"uniform; seed {args.seed}), {args.reference}, {args.duration:g} s at "
          f"{args.rate:g} Hz, {result.workers} worker(s): {n_bad} diverged")
    print(f"{'':>18} {'p5':>10} {'p50':>10} {'p95':>10} {'max':>10}")
    for name, q in table.items():
        print(f"{name:>18} " + " ".join(f"{q[k]:>10.4g}" for k in ("p5", "p50", "p95", "max")))
    if args.out:
        print(f"wrote {args.out}")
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


def _rig_file(text: str) -> Path:
    """A rig params file that loads and keeps its rules: checked as the options are read,
    so that a bad one names its option and nothing starts."""
    path = Path(text)
    try:
        load_rig(path)
    except RigParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return path


def _output_file(text: str) -> Path:
    """A file to write: its folder must exist, checked as the options are read, so that
    a run is not made for nothing."""
    path = Path(text)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(f"no folder {folder} for {path}")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a folder, not a file")
    return path


def _add_rig(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", type=_rig_file, help="rig params file (default: the packaged "
                   "config/rig.yaml)")


def _add_sim_options(p: argparse.ArgumentParser) -> None:
    _add_rig(p)
    p.add_argument("--plant-rig", type=_rig_file, help="the plant's own rig file, when it is not "
                   "the one the laws are built from (--rig): e.g. --rig identified.yaml "
                   "against the rig it was identified on")
    p.add_argument("--pole", type=_pole, help="all three poles at -A [rad/s] (36); "
                   "default 250 unless --k-o/--k-p/--k-v")
    p.add_argument("--k-o", dest="k_o", type=_positive, help="force loop gain [1/s]")
    p.add_argument("--k-p", dest="k_p", type=_positive, help="position gain [N/m]")
    p.add_argument("--k-v", dest="k_v", type=_positive, help="velocity gain [N·s/m]")
    p.add_argument("--pid-p", type=_number, help="PID P gain [A/m] (default: the rig's)")
    p.add_argument("--pid-i", type=_number, help="PID I gain [A/(m·s)]")
    p.add_argument("--pid-d", type=_number, help="PID D gain [A·s/m]")
    p.add_argument("--pid-ff", type=_number, help="PID velocity feedforward [A·s/m]")
    p.add_argument("--pid-aff", type=_number, help="PID acceleration feedforward [A·s²/m] "
                   "(default 0: off)")
    p.add_argument("--pid-dp", type=_number, help="PID ΔP stabilisation: gain on the "
                   "high-passed load force F_p [A/N] (default 0: off)")
    p.add_argument("--pid-dp-hz", type=_positive, help="PID ΔP high-pass cutoff [Hz] "
                   "(default 2)")
    p.add_argument("--anti-windup", default="back_calculation",
                   choices=("back_calculation", "conditional", "none"), help="PID windup")
    p.add_argument("--sign-rule", default="exact", choices=("exact", "previous"),
                   help="the valve opening's sign in g_F (Eq. (28))")
    p.add_argument("--derivative", default="analytic", choices=("analytic", "numerical"),
                   help="cascade F_p,d derivative")
    p.add_argument("--cutoff-hz", type=_positive, default=200.0,
                   help="numerical derivative low-pass cutoff [Hz]")
    p.add_argument("--reference", default="tanh_step", choices=REFERENCE_TYPES,
                   help="x_d(t)")
    p.add_argument("--amplitude", type=_number, default=0.01,
                   help="step height / sine amplitude [m]")
    p.add_argument("--offset", type=_number, default=0.0, help="start position of x_d [m]")
    p.add_argument("--start-time", type=_bounded(0.0, DURATION_S, "s"), default=0.1,
                   help="tanh step centre [s]")
    p.add_argument("--rise-time", type=_bounded(0.0, DURATION_S, "s", above=True),
                   default=0.05, help="tanh step 10-90 %% rise [s]")
    p.add_argument("--frequency", type=_positive, default=2.0, help="sine / chirp f0 [Hz]")
    p.add_argument("--f1", type=_positive, default=10.0, help="chirp end frequency [Hz]")
    p.add_argument("--chirp-duration", type=_bounded(0.0, 600.0, "s", above=True),
                   default=5.0, help="chirp sweep time [s]")
    p.add_argument("--segments", type=_segments, metavar="T:D,...",
                   help="--reference segments: targets [m] from --offset and durations [s], "
                   "e.g. 0.01:0.2,0:0.2")
    p.add_argument("--initial-position", type=_number, default=0.0, help="x_p(0) [m]")
    p.add_argument("--duration", type=_duration, default=0.5,
                   help=f"simulated time [s], at most {DURATION_S:g}")
    p.add_argument("--control-rate", type=_rate, default=DEFAULT_RATE_HZ,
                   help=f"[Hz], {RATE_HZ[0]:g}..{RATE_HZ[1]:g}")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ehydraulic``."""
    parser = OneLineParser(prog="ehydraulic", description=DESCRIPTION,
                     epilog="ehydraulic COMMAND --help: that command's options. "
                     "Reference: docs/cli.md.")
    parser.add_argument("--version", action="version", version=f"ehydraulic {__version__}")
    sub = parser.add_subparsers(dest="command", parser_class=OneLineParser, metavar="COMMAND",
                                title="commands")

    def command(name: str, helptext: str, func) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=helptext, description=helptext)
        p.set_defaults(func=func, parser=p)
        return p

    tune = command("tune", "poles -> gains and back (Eqs. (35), (36))", _cmd_tune)
    tune.add_argument("--pole", type=_pole, help="all three poles at -A [rad/s]")
    tune.add_argument("--poles", type=_pole, nargs=3, metavar="P",
                      help="three pole magnitudes [rad/s]")
    tune.add_argument("--k1", type=_positive, help="[1/s³]")
    tune.add_argument("--k2", type=_positive, help="[1/s²]")
    tune.add_argument("--k3", type=_positive, help="[1/s]")
    tune.add_argument("--k-o", dest="k_o", type=_positive, help="[1/s]")
    tune.add_argument("--k-p", dest="k_p", type=_positive, help="[N/m]")
    tune.add_argument("--k-v", dest="k_v", type=_positive, help="[N·s/m]")
    tune.add_argument("--mass", type=_positive, help="moving mass m_p [kg] (default: the "
                      "rig file's)")
    _add_rig(tune)
    tune.add_argument("--rate", type=_rate, help="check the gains at this control rate "
                      f"[Hz, {RATE_HZ[0]:g}..{RATE_HZ[1]:g}]: discrete closed-loop poles "
                      "and the largest stable a")
    tune.add_argument("--delay", type=_integer(0, 20, "samples"), default=0,
                      help="with --rate: transport delay [samples]")
    tune.add_argument("--structure", default="io_linearizing",
                      choices=("io_linearizing", "cascade"), help="with --rate: the law")
    tune.add_argument("--sampled", action="store_true",
                      help="with --rate: the sampled-data force loop (and the predictor "
                      "over --delay)")
    tune.add_argument("--no-predictor", action="store_true",
                      help="with --rate: the delay is there but the law does not predict")
    tune.add_argument("--k-i", dest="k_i", type=_number, default=0.0,
                      help="with --rate: integral gain [N/(m·s)]")
    tune.add_argument("--friction-slope-max", dest="friction_slope_max", type=_number,
                      default=0.0, help="with --rate: the friction guard [N·s/m] (0: none)")
    tune.add_argument("--valve-hz", dest="valve_hz", type=_number, default=0.0,
                      help="with --rate: the nominal servovalve bandwidth [Hz] the law "
                      "estimates its spool through and the check linearises (0: ideal)")
    tune.add_argument("--valve-damping", dest="valve_damping", type=_number, default=0.7,
                      help="with --valve-hz: its damping ratio")
    tune.add_argument("--horizon", type=_integer(0, 50, "samples"), default=0,
                      help="with --rate: the valve-aware force loop over this many samples")
    tune.add_argument("--horizon-moves", dest="horizon_moves", type=_integer(1, 10, "moves"),
                      default=4, help="with --horizon: its current moves")
    tune.add_argument("--rate-penalty", dest="rate_penalty", type=_number, default=0.0,
                      help="with --horizon: the penalty on current steps")
    tune.add_argument("--json", action="store_true", help="machine-readable output")

    sim = command("simulate", "offline closed loop, metrics and a CSV", _cmd_simulate)
    sim.add_argument("--structure", default="io_linearizing", choices=POSITION_STRUCTURES,
                     help="the law")
    _add_sim_options(sim)
    sim.add_argument("--out", type=Path, help="CSV file to write")

    compare = command("compare", "offline comparison of the three structures", _cmd_compare)
    _add_sim_options(compare)
    compare.add_argument("--out-dir", default="runs", help="folder for the CSV traces")
    compare.add_argument("--plot", type=_output_file, help="write a PNG overlaying the structures")

    demo = command("demo", "the ROS demo: plant_sim + controller + recorder", _cmd_demo)
    demo.add_argument("--out-dir", default="runs", help="folder for the bag and the logs")
    demo.add_argument("--domain", help=f"ROS_DOMAIN_ID, 0..{DOMAIN_MAX} (default: "
                      "$ROS_DOMAIN_ID, else 1 + PID mod 100)")
    demo.add_argument("--pole", type=_pole, default=DEFAULT_POLE_RAD_S,
                      help="all three poles at -A [rad/s]")
    demo.add_argument("--station-port", type=_integer(0, 65535, ""), default=8765,
                      help="the Foxglove station's port; 0: no station")
    demo.add_argument("--k-p-factor", type=_bounded(0.0, 100.0, "", above=True), default=0.5,
                      help="k_p is multiplied by this mid-run")
    demo.add_argument("--keep-running", action="store_true",
                      help="after the scripted steps the rig runs on until Ctrl-C, for the "
                      "station, `ehydraulic param` and `ehydraulic call`")
    demo.add_argument("--excitation", action="store_true",
                      help="instead: a commissioning run (the PID on the excitation "
                      "reference) for ehydraulic identify")
    demo.add_argument("--plant-rig", type=_rig_file, help="--excitation: the plant's true rig "
                      "file (the controller keeps the packaged one)")
    demo.add_argument("--plant-param", type=_plant_param, action="append", default=[],
                      metavar="NAME:=VALUE", help="--excitation: a plant_sim plant.* or "
                      "sensors.* parameter, e.g. plant.valve_bandwidth_hz:=150")

    ana = command("analyze", "metrics and plots of a recorded run (MCAP)", _cmd_analyze)
    ana.add_argument("bag", type=Path, help="the .mcap (ours or ros2 bag record -s mcap)")
    ana.add_argument("--plot", type=_output_file, help="write a PNG of the run")
    ana.add_argument("--json", action="store_true", help="machine-readable output")
    _add_rig(ana)

    pap = command("paper", "the paper's Figs. 3-5 in simulation (PNG + table)", _cmd_paper)
    pap.add_argument("--out", default="runs/paper", help="folder for the figures")
    pap.add_argument("--rate", type=_bounded(1000.0, RATE_HZ[1], "Hz"), default=10000.0,
                     help="control rate [Hz]")
    pap.add_argument("--duration", type=_bounded(0.0, 2.0, "s", above=True), default=0.4,
                     help="[s]")
    _add_rig(pap)

    swp = command("sweep", "error, overshoot, saturation, stability vs pole", _cmd_sweep)
    swp.add_argument("--pole", type=_range, default="100:400:25",
                     help="START:STOP:STEP [rad/s], or one pole (with --vary: one)")
    swp.add_argument("--vary", choices=("k_o", "k_p", "k_v"),
                     help="sweep this gain by --factors around the rule at --pole")
    swp.add_argument("--factors", type=_range, default="0.5:4:0.5",
                     help="START:STOP:STEP (with --vary)")
    swp.add_argument("--rate", type=_rate, default=DEFAULT_RATE_HZ, help="control rate [Hz]")
    swp.add_argument("--realistic", action="store_true",
                     help="150 Hz valve, β_e −20 %%, friction +30 %%")
    swp.add_argument("--structure", default="io_linearizing",
                     choices=("io_linearizing", "cascade"), help="the law")
    swp.add_argument("--duration", type=_bounded(0.0, 10.0, "s", above=True), default=0.4,
                     help="[s]")
    swp.add_argument("--out", help="folder for sweep.csv and sweep.png")
    _add_cluster(swp)
    _add_rig(swp)

    mc = command("montecarlo", "a structure and its gains on random mismatch draws: "
                 "percentiles (Dask)", _cmd_montecarlo)
    mc.add_argument("--structure", default="io_linearizing",
                    choices=("io_linearizing", "cascade", "pid"), help="the law")
    mc.add_argument("--pole", type=_pole, default=DEFAULT_POLE_RAD_S, help="all three poles at -A "
                    "[rad/s] (36), the model-based laws' gains")
    mc.add_argument("--pid-p", type=_number, help="PID P [A/m] (default: the rig's)")
    mc.add_argument("--pid-i", type=_number, help="PID I [A/(m·s)]")
    mc.add_argument("--pid-ff", type=_number, help="PID velocity feedforward [A·s/m]")
    mc.add_argument("--pid-dp", type=_number, help="PID ΔP stabilisation [A/N]")
    mc.add_argument("--cases", type=_integer(1, 1_000_000, "cases"), default=200,
                    help="random rigs")
    mc.add_argument("--seed", type=_integer(0, 2**31 - 1, ""), default=1,
                    help="the draws' seed: case k is drawn from (seed, k)")
    mc.add_argument("--reference", default="tanh_step", choices=("tanh_step", "sine"),
                    help="x_d(t): the 10 mm step or a 5 mm 2 Hz sine")
    mc.add_argument("--duration", type=_bounded(0.0, 10.0, "s", above=True), default=0.5,
                    help="[s] per case")
    mc.add_argument("--rate", type=_rate, default=DEFAULT_RATE_HZ, help="control rate [Hz]")
    mc.add_argument("--integrator", default="rk4", choices=INTEGRATORS,
                    help="the plant's: rk4 (100 µs steps, the reference) or regime (longer "
                         "steps where the friction allows, 1.6-1.7x faster; docs/results.md)")
    _add_cluster(mc)
    mc.add_argument("--out", type=Path, help="CSV of every case: its draws and metrics")
    mc.add_argument("--json", action="store_true", help="machine-readable output")
    _add_rig(mc)

    from ehydraulic_control.core.identification import FREE

    idf = command("identify", "the rig's parameters from a recorded run, with standard "
                  "errors (commissioning)", _cmd_identify)
    idf.add_argument("bag", type=Path, help="the run's .mcap: the controller's status and "
                     "the pressures, best an excitation run (reference.type: excitation)")
    idf.add_argument("--fix", nargs="+", default=[], metavar="KEY",
                     help="keep these at the start rig's values; any of " + ", ".join(FREE))
    idf.add_argument("--out", type=Path, default=Path("identified.yaml"),
                     help="the identified rig (config/rig.yaml's layout)")
    idf.add_argument("--plot", type=_output_file, help="PNG: measured against the model")
    idf.add_argument("--json", action="store_true", help="machine-readable output")
    _add_rig(idf)

    rec = command("recover", "a valid bag from one a killed recorder left", _cmd_recover)
    rec.add_argument("bag", type=Path, help="the .mcap to recover")
    rec.add_argument("-o", "--out", type=Path, help="output (default: NAME-recovered.mcap)")

    from ehydraulic_control.tools.call import add_call_command
    from ehydraulic_control.tools.param import add_param_command

    add_call_command(command("call", "call a running node's service (as ros2 service call): "
                             "enable, start, hold, disable, reset", _cmd_call))
    add_param_command(command("param", "list, get or set a running node's parameters "
                              "(as ros2 param)", _cmd_param))
    return parser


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


def _cmd_call(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.call import run_call

    return run_call(args)


def _cmd_param(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.param import run_param

    return run_param(args)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ehydraulic`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    _ARGV[:] = argv
    command = "ehydraulic" + (f" {argv[0]}" if argv and not argv[0].startswith("-") else "")
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 0
        code = int(args.func(args))
        sys.stdout.flush()  # here, so that a reader gone early is met in this try
        return code
    except BrokenPipeError:
        # the reader stopped early (| head): what it took was what it wanted. Point
        # stdout at /dev/null, or the interpreter's own flush at exit fails again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (UsageError, SettingsError, TuningError, RigParameterError, ReferenceError,
            BagError, ValueError, OSError) as exc:
        print(f"{command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: one line, not a traceback; exit 1, not 2
        print(f"{command}: internal error: {type(exc).__name__}: {exc} (please report it)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
