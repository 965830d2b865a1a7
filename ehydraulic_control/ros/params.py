"""ROS parameter helpers shared by the nodes: typed declarations, int → double.

``ros2 param set /controller k_o 300`` sends an INTEGER; a pre-set callback
turns it into the DOUBLE the parameter was declared as, so users are not
refused for leaving out the ".0".
"""

from __future__ import annotations

from collections.abc import Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

__all__ = ["declare", "install_int_to_double"]


def declare(node: Node, name: str, default: object, description: str, *,
            low: float | None = None, high: float | None = None,
            choices: Sequence[str] = (), read_only: bool = False) -> object:
    """Declare a parameter with a descriptor (unit and rule in ``description``)."""
    text = description
    if choices:
        text += f" One of: {', '.join(choices)}."
    descriptor = ParameterDescriptor(description=text, read_only=read_only)
    if low is not None and high is not None:
        if isinstance(default, float):
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
        elif isinstance(default, int) and not isinstance(default, bool):
            descriptor.integer_range = [
                IntegerRange(from_value=int(low), to_value=int(high), step=0)]
    if isinstance(default, float):
        _integer_override_as_double(node, name)
    return node.declare_parameter(name, default, descriptor).value


def _integer_override_as_double(node: Node, name: str) -> None:
    """``--ros-args -p k_o:=250`` for a double: rclpy reads 250 as an integer and refuses
    it at declaration (the set-time conversion, :func:`install_int_to_double`, is not
    consulted for overrides). Taken as 250.0 here, as ``ros2 param set`` takes it."""
    overrides = getattr(node, "_parameter_overrides", None)
    given = overrides.get(name) if isinstance(overrides, dict) else None
    if given is not None and given.type_ == Parameter.Type.INTEGER:
        overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(given.value))


def install_int_to_double(node: Node) -> None:
    """Accept integer values for parameters declared as doubles."""

    def convert(parameters: list[Parameter]) -> list[Parameter]:
        out = []
        for p in parameters:
            if p.type_ == Parameter.Type.INTEGER and node.has_parameter(p.name) and \
                    node.get_parameter(p.name).type_ == Parameter.Type.DOUBLE:
                p = Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
            out.append(p)
        return out

    node.add_pre_set_parameters_callback(convert)
