"""``ehydraulic param list|get|set NODE [NAME] [VALUE]``: a running node's parameters.

The same parameter services as ``ros2 param`` (``~/list_parameters``,
``~/get_parameters``, ``~/set_parameters``), for a venv without ros2cli; a
value is read as ``ros2 param set`` reads it (YAML: ``0.5`` a double, ``3``
an integer, ``true`` a bool, ``[1.0, 2.0]`` an array), and a refusal prints the
node's own reason as ``ros2 param`` does.
"""

from __future__ import annotations

import argparse
import sys

from ehydraulic_control.core.rig import read_yaml
from ehydraulic_control.tools.processes import DOMAIN_MAX

__all__ = ["add_param_command", "parameter_from_text", "run_param"]


def add_param_command(p: argparse.ArgumentParser) -> None:
    """The options of ``ehydraulic param``."""
    p.add_argument("action", choices=("list", "get", "set"), help="what to do")
    p.add_argument("node", help="the node, e.g. /controller")
    p.add_argument("name", nargs="?", help="the parameter (get, set)")
    p.add_argument("value", nargs="?", help="set: the value, as ros2 param set reads it")
    p.add_argument("--domain", help=f"ROS_DOMAIN_ID, 0..{DOMAIN_MAX} (default: $ROS_DOMAIN_ID)")
    p.add_argument("--timeout", type=float, default=5.0,
                   help="s to wait for the node's parameter services")


def parameter_from_text(name: str, text: str):
    """An rclpy Parameter from ``text`` as ``ros2 param set`` reads it; ValueError if none."""
    from rclpy.parameter import Parameter

    try:
        value = read_yaml(text)
    except Exception as exc:  # yaml's errors have no common base worth naming
        raise ValueError(f"value {text!r} is not YAML: {exc}") from None
    if value is None:
        raise ValueError(f"value {text!r} is empty")
    if isinstance(value, list):
        kinds = {type(v) for v in value}
        if len(kinds) > 1 and kinds != {int, float}:
            raise ValueError(f"value {text!r}: an array holds one type")
        if kinds == {int, float}:
            value = [float(v) for v in value]
    if isinstance(value, dict):
        raise ValueError(f"value {text!r} is a mapping; a parameter holds one value or array")
    return Parameter(name, value=value)


def _describe(value) -> str:
    """A ParameterValue as ``ros2 param get`` prints it."""
    from rcl_interfaces.msg import ParameterType

    kinds = {ParameterType.PARAMETER_BOOL: ("Boolean value", "bool_value"),
             ParameterType.PARAMETER_INTEGER: ("Integer value", "integer_value"),
             ParameterType.PARAMETER_DOUBLE: ("Double value", "double_value"),
             ParameterType.PARAMETER_STRING: ("String value", "string_value"),
             ParameterType.PARAMETER_BYTE_ARRAY: ("Byte values", "byte_array_value"),
             ParameterType.PARAMETER_BOOL_ARRAY: ("Boolean values", "bool_array_value"),
             ParameterType.PARAMETER_INTEGER_ARRAY: ("Integer values", "integer_array_value"),
             ParameterType.PARAMETER_DOUBLE_ARRAY: ("Double values", "double_array_value"),
             ParameterType.PARAMETER_STRING_ARRAY: ("String values", "string_array_value")}
    if value.type not in kinds:
        return "Parameter not set."
    label, field = kinds[value.type]
    shown = getattr(value, field)
    if not isinstance(shown, (bool, int, float, str)):
        shown = list(shown)
    return f"{label} {'is' if 'values' not in label else 'are'}: {shown}"


def _did_you_mean(name: str, names: list[str]) -> str:
    """``; did you mean k_p?`` for the names closest to ``name`` (case aside), or ``""``."""
    import difflib

    lower = {n.lower(): n for n in names}
    close = difflib.get_close_matches(name.lower(), list(lower), n=3, cutoff=0.6)
    return f"; did you mean {' or '.join(lower[c] for c in close)}?" if close else ""


def run_param(args: argparse.Namespace) -> int:
    """The command; 0 done, 2 bad input or a refused value, 1 no such node."""
    from ehydraulic_control.tools.processes import domain_id, ros_probe, spin_until

    if args.action == "list" and args.name is not None:
        raise ValueError("param list takes NODE only")
    if args.action == "get" and (args.name is None or args.value is not None):
        raise ValueError("param get takes NODE NAME")
    if args.action == "set" and (args.name is None or args.value is None):
        raise ValueError("param set takes NODE NAME VALUE")
    if not 0.0 < args.timeout <= 600.0:
        raise ValueError(f"--timeout {args.timeout:g} must be > 0 and <= 600 s")
    node_name = args.node if args.node.startswith("/") else "/" + args.node
    parameter = (parameter_from_text(args.name, args.value) if args.action == "set"
                 else None)
    domain = domain_id(args.domain, "--domain")
    from rclpy.parameter_client import AsyncParameterClient

    with ros_probe(domain, "ehydraulic_param") as (node, executor):
        client = AsyncParameterClient(node, node_name)
        if not spin_until(executor, lambda: client.services_are_ready(), args.timeout, 0.05):
            print(f"ehydraulic param: no node {node_name} answers on ROS_DOMAIN_ID {domain} "
                  f"(waited {args.timeout:g} s; is it running?)", file=sys.stderr)
            return 1

        def wait(future):
            if not spin_until(executor, future.done, args.timeout, 0.01):
                raise TimeoutError(f"{node_name} did not answer in {args.timeout:g} s")
            return future.result()

        names = sorted(wait(client.list_parameters()).result.names)
        if args.action == "list":
            for name in names:
                print(f"  {name}")
            return 0
        if args.name not in names:
            print(f"ehydraulic param: {node_name} has no parameter {args.name!r}"
                  + _did_you_mean(args.name, names), file=sys.stderr)
            return 2
        if args.action == "get":
            values = wait(client.get_parameters([args.name])).values
            text = _describe(values[0]) if values else "Parameter not set."
            print(text)
            return 0 if values and text != "Parameter not set." else 2
        result = wait(client.set_parameters([parameter])).results[0]
        if result.successful:
            print("Set parameter successful")
            return 0
        print(f"Setting parameter failed: {result.reason}", file=sys.stderr)
        return 2
