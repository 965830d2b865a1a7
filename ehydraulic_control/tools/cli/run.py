"""``ehydraulic simulate``, ``compare`` and ``demo``: the offline closed loop and the ROS demo."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ehydraulic_control.core.defaults import DEFAULT_POLE_RAD_S, DEFAULT_RATE_HZ
from ehydraulic_control.core.law_registry import POSITION_STRUCTURES, default_pid_gains
from ehydraulic_control.core.laws import CascadeGains, PIDGains
from ehydraulic_control.core.reference import REFERENCE_TYPES, make_reference, reach_problem
from ehydraulic_control.core.rig import RigParameters, read_yaml, rig_or_default
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_control.tools.cli.common import (
    DURATION_S,
    RATE_HZ,
    Command,
    UsageError,
    add_rig,
    as_duration,
    as_integer,
    as_number,
    as_pole,
    as_positive,
    as_rate,
    as_segments,
    bounded,
    given_options,
    option_name,
    output_file,
    refuse_unused,
    rig_file,
    rig_of,
)
from ehydraulic_control.tools.processes import DEGRADED_EXIT, DOMAIN_MAX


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
    refuse_unused(args, {d: f"does not act on --reference {kind} (it acts on "
                          f"{', '.join(users[d])})"
                          for d in users if d not in REFERENCE_OPTIONS[kind]})
    if kind == "segments" and args.segments is None:
        raise UsageError("--reference segments needs --segments TARGET:DURATION,... "
                         "(targets [m] from --offset, durations [s]), e.g. 0.01:0.2,0:0.2")
    if structure == "pid":
        refuse_unused(args, {d: "sets the model-based laws; --structure pid takes "
                              "--pid-p, --pid-i, --pid-d, --pid-ff" for d in MODEL_OPTIONS})
    elif structure is not None:
        refuse_unused(args, {d: f"only acts with --structure pid (this is {structure})"
                              for d in PID_OPTIONS})
    if structure not in (None, "cascade"):
        refuse_unused(args, {"derivative": "only acts with --structure cascade (its F_p,d "
                                            "derivative)"})
    if args.derivative != "numerical":
        refuse_unused(args, {"cutoff_hz": "only acts with --derivative numerical"})
    nyquist = 0.5 * args.control_rate
    for dest in ("frequency", "f1"):
        if dest in REFERENCE_OPTIONS[kind] and getattr(args, dest) >= nyquist:
            raise UsageError(f"{option_name(args, dest)} {getattr(args, dest):g} Hz must be "
                             f"below half the control rate ({nyquist:g} Hz)")
    limits = InterlockLimits()
    low, high = limits.position_min, limits.position_max
    if not low <= args.initial_position <= high:
        raise UsageError(f"--initial-position {args.initial_position:g} m is outside the "
                         f"soft limits [{low:g}, {high:g}] m")
    if problem := reach_problem(_reference_from_args(args), low, high):
        values = ", ".join(f"{option_name(args, d)} {getattr(args, d)!r}"
                           for d in ("amplitude", "offset") if d in REFERENCE_OPTIONS[kind])
        raise UsageError(f"--reference {kind} ({values}): {problem}")


def _simulate(structure: str, args: argparse.Namespace, rig: RigParameters):
    from ehydraulic_control.controller.checks import gain_check
    from ehydraulic_control.controller.settings import ControllerSettings, make_law
    from ehydraulic_sim.runner import run_closed_loop

    # the node's way to its law: settings, then the one make_law
    settings = ControllerSettings(
        structure=structure, gains=_cascade_from_args(args, rig.m_p),
        pid=_pid_from_args(args, rig), sign_rule=args.sign_rule, derivative=args.derivative,
        cutoff_hz=args.cutoff_hz, control_rate=args.control_rate)
    if problem := gain_check(rig, settings):
        # run anyway (a study of a bad loop is a use), but say what the node would do
        print(f"note: the controller node refuses these {structure} settings: {problem}",
              file=sys.stderr)
    law = make_law(rig, settings)
    plant = rig_or_default(args.plant_rig) if args.plant_rig else rig
    return run_closed_loop(law, _reference_from_args(args), plant, duration=args.duration,
                           control_rate=args.control_rate, x0=args.initial_position)


def _print_metrics(label: str, result) -> None:
    m = result.metrics()
    print(f"{label:<16} max|e| = {m.max_abs_error * 1e3:8.4f} mm   "
          f"RMS e = {m.rms_error * 1e3:8.4f} mm   "
          f"saturated {m.saturated_share * 100:5.1f} %")


#: simulate's options that a test file replaces (its steps are the reference; its gains
#: come from --params-file)
TEST_REPLACES = ("structure", "pole", "k_o", "k_p", "k_v", "pid_p", "pid_i", "pid_d",
                 "pid_ff", "pid_aff", "pid_dp", "pid_dp_hz", "anti_windup", "sign_rule",
                 "derivative", "cutoff_hz", "reference", "amplitude", "offset", "start_time",
                 "rise_time", "frequency", "f1", "chirp_duration", "segments", "duration",
                 "control_rate", "out", "plant_rig")


def _cmd_simulate(args: argparse.Namespace) -> int:
    if args.test is not None:
        from ehydraulic_control.tools.cli.testing import run_test_command

        refuse_unused(args, dict.fromkeys(TEST_REPLACES, "does not apply with --test (the "
                                          "test file has the steps, --params-file the law)"))
        return run_test_command(argparse.Namespace(
            file=args.test, rig=args.rig, params_file=args.params_file,
            start=args.initial_position, out_dir=args.out_dir, integrator="rk4", plot=None))
    refuse_unused(args, dict.fromkeys(("params_file", "out_dir"), "applies with --test only"))
    _check_sim_options(args, args.structure)
    rig = rig_of(args)
    result = _simulate(args.structure, args, rig)
    if args.out:
        result.write_csv(args.out)
        print(f"wrote {args.out} ({len(result.t)} rows)")
    _print_metrics(args.structure, result)
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    _check_sim_options(args, None)
    rig = rig_of(args)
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
    if args.excitation and given_options(args) & {"pole", "k_p_factor", "station_port",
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



def _add_sim_options(p: argparse.ArgumentParser) -> None:
    add_rig(p)
    p.add_argument("--plant-rig", type=rig_file, help="the plant's own rig file, when it is not "
                   "the one the laws are built from (--rig): e.g. --rig identified.yaml "
                   "against the rig it was identified on")
    p.add_argument("--pole", type=as_pole, help="all three poles at -A [rad/s] (36); "
                   "default 250 unless --k-o/--k-p/--k-v")
    p.add_argument("--k-o", dest="k_o", type=as_positive, help="force loop gain [1/s]")
    p.add_argument("--k-p", dest="k_p", type=as_positive, help="position gain [N/m]")
    p.add_argument("--k-v", dest="k_v", type=as_positive, help="velocity gain [N·s/m]")
    p.add_argument("--pid-p", type=as_number, help="PID P gain [A/m] (default: the rig's)")
    p.add_argument("--pid-i", type=as_number, help="PID I gain [A/(m·s)]")
    p.add_argument("--pid-d", type=as_number, help="PID D gain [A·s/m]")
    p.add_argument("--pid-ff", type=as_number, help="PID velocity feedforward [A·s/m]")
    p.add_argument("--pid-aff", type=as_number, help="PID acceleration feedforward [A·s²/m] "
                   "(default 0: off)")
    p.add_argument("--pid-dp", type=as_number, help="PID ΔP stabilisation: gain on the "
                   "high-passed load force F_p [A/N] (default 0: off)")
    p.add_argument("--pid-dp-hz", type=as_positive, help="PID ΔP high-pass cutoff [Hz] "
                   "(default 2)")
    p.add_argument("--anti-windup", default="back_calculation",
                   choices=("back_calculation", "conditional", "none"), help="PID windup")
    p.add_argument("--sign-rule", default="exact", choices=("exact", "previous"),
                   help="the valve opening's sign in g_F (Eq. (28))")
    p.add_argument("--derivative", default="analytic", choices=("analytic", "numerical"),
                   help="cascade F_p,d derivative")
    p.add_argument("--cutoff-hz", type=as_positive, default=200.0,
                   help="numerical derivative low-pass cutoff [Hz]")
    p.add_argument("--reference", default="tanh_step", choices=REFERENCE_TYPES,
                   help="x_d(t)")
    p.add_argument("--amplitude", type=as_number, default=0.01,
                   help="step height / sine amplitude [m]")
    p.add_argument("--offset", type=as_number, default=0.0, help="start position of x_d [m]")
    p.add_argument("--start-time", type=bounded(0.0, DURATION_S, "s"), default=0.1,
                   help="tanh step centre [s]")
    p.add_argument("--rise-time", type=bounded(0.0, DURATION_S, "s", above=True),
                   default=0.05, help="tanh step 10-90 %% rise [s]")
    p.add_argument("--frequency", type=as_positive, default=2.0, help="sine / chirp f0 [Hz]")
    p.add_argument("--f1", type=as_positive, default=10.0, help="chirp end frequency [Hz]")
    p.add_argument("--chirp-duration", type=bounded(0.0, 600.0, "s", above=True),
                   default=5.0, help="chirp sweep time [s]")
    p.add_argument("--segments", type=as_segments, metavar="T:D,...",
                   help="--reference segments: targets [m] from --offset and durations [s], "
                   "e.g. 0.01:0.2,0:0.2")
    p.add_argument("--initial-position", type=as_number, default=0.0, help="x_p(0) [m]")
    p.add_argument("--duration", type=as_duration, default=0.5,
                   help=f"simulated time [s], at most {DURATION_S:g}")
    p.add_argument("--control-rate", type=as_rate, default=DEFAULT_RATE_HZ,
                   help=f"[Hz], {RATE_HZ[0]:g}..{RATE_HZ[1]:g}")


def add_commands(command: Command) -> None:
    """This group's commands, on the parser ``command`` adds them to."""
    sim = command("simulate", "offline closed loop, metrics and a CSV", _cmd_simulate)
    sim.add_argument("--structure", default="io_linearizing", choices=POSITION_STRUCTURES,
                     help="the law")
    _add_sim_options(sim)
    sim.add_argument("--out", type=Path, help="CSV file to write")
    sim.add_argument("--test", type=Path, help="run this test file offline instead "
                     "(ehydraulic test run; docs/tests.md)")
    sim.add_argument("--params-file", type=Path, help="with --test: the controller's ROS "
                     "params file (default: the node's defaults)")
    sim.add_argument("--out-dir", default="runs/test", help="with --test: the captures' folder")

    compare = command("compare", "offline comparison of the three structures", _cmd_compare)
    _add_sim_options(compare)
    compare.add_argument("--out-dir", default="runs", help="folder for the CSV traces")
    compare.add_argument("--plot", type=output_file, help="write a PNG overlaying the structures")

    demo = command("demo", "the ROS demo: plant_sim + controller + recorder", _cmd_demo)
    demo.add_argument("--out-dir", default="runs", help="folder for the bag and the logs")
    demo.add_argument("--domain", help=f"ROS_DOMAIN_ID, 0..{DOMAIN_MAX} (default: "
                      "$ROS_DOMAIN_ID, else 1 + PID mod 100)")
    demo.add_argument("--pole", type=as_pole, default=DEFAULT_POLE_RAD_S,
                      help="all three poles at -A [rad/s]")
    demo.add_argument("--station-port", type=as_integer(0, 65535, ""), default=8765,
                      help="the Foxglove station's port; 0: no station")
    demo.add_argument("--k-p-factor", type=bounded(0.0, 100.0, "", above=True), default=0.5,
                      help="k_p is multiplied by this mid-run")
    demo.add_argument("--keep-running", action="store_true",
                      help="after the scripted steps the rig runs on until Ctrl-C, for the "
                      "station, `ehydraulic param` and `ehydraulic call`")
    demo.add_argument("--excitation", action="store_true",
                      help="instead: a commissioning run (the PID on the excitation "
                      "reference) for ehydraulic identify")
    demo.add_argument("--plant-rig", type=rig_file, help="--excitation: the plant's true rig "
                      "file (the controller keeps the packaged one)")
    demo.add_argument("--plant-param", type=_plant_param, action="append", default=[],
                      metavar="NAME:=VALUE", help="--excitation: a plant_sim plant.* or "
                      "sensors.* parameter, e.g. plant.valve_bandwidth_hz:=150")

