"""The ``ehydraulic`` command line: tune, simulate, compare, demo, analyze, paper, sweep,
montecarlo, identify, recover, call, param, test; one module per group of commands.

Bad input gives one line on stderr, naming the option, the value and the rule, and
exit code 2 (docs/cli.md).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from ehydraulic_control import __version__
from ehydraulic_control.core.laws import SettingsError
from ehydraulic_control.core.reference import ReferenceError
from ehydraulic_control.core.rig import RigParameterError
from ehydraulic_control.core.tuning import TuningError
from ehydraulic_control.data.bag import BagError
from ehydraulic_control.tools.cli import analyse, param, rig, run, study, testing, tune
from ehydraulic_control.tools.cli.common import ARGV, DESCRIPTION, OneLineParser, UsageError

__all__ = ["OneLineParser", "UsageError", "build_parser", "main"]

GROUPS = (tune, run, testing, analyse, study, rig, param)  # in the order of the help's list


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ehydraulic``: each group adds its commands."""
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

    for group in GROUPS:
        group.add_commands(command)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ehydraulic`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ARGV[:] = argv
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

