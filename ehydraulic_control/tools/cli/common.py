"""What every command of ``ehydraulic`` shares: the one-line parser, the option types that
name their rule, the check that refuses options a run would ignore (docs/cli.md)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

from ehydraulic_control.core.rig import RigParameterError, RigParameters, load_rig, rig_or_default

DESCRIPTION = ("Nonlinear position control of a servo-hydraulic rig: tuning, offline "
               "simulation, the ROS demo, analysis of recorded runs, live parameters.")

# the bounds of the command line's numbers (docs/cli.md): beyond them a run is either
# meaningless or takes longer than anyone waits for
RATE_HZ = (10.0, 20000.0)
DURATION_S = 60.0
POLE_MAX = 1e5  # rad/s


class UsageError(Exception):
    """Bad command-line input: printed as one line, exit code 2."""


class HelpWithDefaults(argparse.HelpFormatter):
    """Help with each option's default, where it has one."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("%(default)" not in text and action.default not in (None, False,
                                                                argparse.SUPPRESS)
                and action.option_strings):
            text += " (default: %(default)s)"
        return text


ARGV: list[str] = []  # this call's argv: the hint for a value that begins with '-'


class OneLineParser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line and exit 2; no abbreviated options."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)
        kwargs.setdefault("formatter_class", HelpWithDefaults)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        if message.endswith("expected one argument") or "expected 3 arguments" in message:
            option = message.split(":")[0].removeprefix("argument ").split("/")[-1]
            if option in ARGV:
                after = ARGV[ARGV.index(option) + 1:][:1]
                if after and after[0].startswith("-") and after[0][1:2].isdigit():
                    message += (f" (a value that begins with '-' goes after '=': "
                                f"{option}={after[0]})")
        raise UsageError(message)


def as_number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def as_positive(text: str) -> float:
    value = as_number(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return value


def bounded(low: float, high: float, unit: str, *, above: bool = False
             ) -> Callable[[str], float]:
    """A converter to a number in [low, high] (``above``: in (low, high])."""
    def convert(text: str) -> float:
        value = as_number(text)
        if value > high or value < low or (above and value == low):
            rule = f"> {low:g}" if above else f">= {low:g}"
            raise argparse.ArgumentTypeError(f"{text!r} must be {rule} and <= {high:g} {unit}")
        return value
    convert.__name__ = "number"
    return convert


def as_integer(low: int, high: int, unit: str) -> Callable[[str], int]:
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


as_rate = bounded(*RATE_HZ, "Hz")
as_duration = bounded(0.0, DURATION_S, "s", above=True)
_pole_range = bounded(0.0, POLE_MAX, "rad/s", above=True)


def as_pole(text: str) -> float:
    """A pole's magnitude a (the poles are at −a, as the README writes them)."""
    try:
        return _pole_range(text)
    except argparse.ArgumentTypeError as exc:
        value = as_number(text)
        if value < 0.0 and -value <= POLE_MAX:
            raise argparse.ArgumentTypeError(
                f"{exc} (the poles are at -A: give the magnitude, {-value:g})") from None
        raise


as_pole.__name__ = "number"


def as_range(text: str):
    """START:STOP:STEP, or one positive number."""
    from ehydraulic_control.tools.sweep import parse_range

    if ":" not in text:
        return [as_positive(text)]
    try:
        return parse_range(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def as_segments(text: str) -> tuple[tuple[float, float], ...]:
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


def given_options(args: argparse.Namespace) -> set[str]:
    """The options this call's argv gave (by their dest), not defaulted."""
    actions = args.parser._option_string_actions  # argparse keeps no other record
    given = set()
    for token in ARGV:
        if token == "--":
            break
        action = actions.get(token.split("=", 1)[0]) if token.startswith("-") else None
        if action is not None:
            given.add(action.dest)
    return given


def option_name(args: argparse.Namespace, dest: str) -> str:
    """The option string of ``dest`` (its long form)."""
    for action in args.parser._actions:
        if action.dest == dest and action.option_strings:
            return action.option_strings[-1]
    return dest


def refuse_unused(args: argparse.Namespace, unused: dict[str, str]) -> None:
    """Options given that this call would ignore: refused, with what to add."""
    given = given_options(args)
    for dest, why in unused.items():
        if dest in given:
            raise UsageError(f"{option_name(args, dest)} {why}")



def rig_file(text: str) -> Path:
    """A rig params file that loads and keeps its rules: checked as the options are read,
    so that a bad one names its option and nothing starts."""
    path = Path(text)
    try:
        load_rig(path)
    except RigParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return path


def output_file(text: str) -> Path:
    """A file to write: its folder must exist, checked as the options are read, so that
    a run is not made for nothing."""
    path = Path(text)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(f"no folder {folder} for {path}")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a folder, not a file")
    return path


def rig_of(args: argparse.Namespace) -> RigParameters:
    """The rig of ``--rig``, else the packaged one."""
    return rig_or_default(args.rig)


def add_rig(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", type=rig_file, help="rig params file (default: the packaged "
                   "config/rig.yaml)")


#: what a group's add_commands is given: command(name, help, func) → its parser
Command = Callable[[str, str, Callable[[argparse.Namespace], int]], argparse.ArgumentParser]
