"""``ehydraulic call`` and ``param``: a running node's services and parameters."""

from __future__ import annotations

import argparse

from ehydraulic_control.tools.cli.common import Command


def _cmd_call(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.call import run_call

    return run_call(args)


def _cmd_param(args: argparse.Namespace) -> int:
    from ehydraulic_control.tools.param import run_param

    return run_param(args)


def add_commands(command: Command) -> None:
    """This group's commands, on the parser ``command`` adds them to."""
    from ehydraulic_control.tools.call import add_call_command
    from ehydraulic_control.tools.param import add_param_command

    add_call_command(command("call", "call a running node's service (as ros2 service call): "
                             "enable, start, hold, disable, reset", _cmd_call))
    add_param_command(command("param", "list, get or set a running node's parameters "
                              "(as ros2 param)", _cmd_param))
