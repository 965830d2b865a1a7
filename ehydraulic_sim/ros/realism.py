"""The simulated rig's realism as ROS parameters, ``plant.*`` and ``sensors.*``: one
parameter per field of :class:`PlantOptions` and :class:`SensorOptions`, shared by
plant_sim (live) and virtual_rig (at start)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields

from rclpy.node import Node

from ehydraulic_control.core.integrator import OFF_AT_ZERO, RANGES, PlantOptions
from ehydraulic_control.ros.params import declare
from ehydraulic_sim.sensors import SENSOR_RANGES, SensorOptions

__all__ = ["PLANT_PREFIX", "SENSOR_PREFIX", "check_one", "declare_realism", "plant_options",
           "sensor_options"]

PLANT_PREFIX = "plant."
SENSOR_PREFIX = "sensors."


def _description(kind: str, name: str, ranges: dict[str, tuple[float, float, str]]) -> str:
    text = f"{kind} realism: {name} (docs/plant.md)."
    if name in ranges:
        low, high, unit = ranges[name]
        off = " or 0 (off)" if name in OFF_AT_ZERO else ""
        text += f" In [{low:g}, {high:g}]{off} {unit}".rstrip() + "."
    return text


def declare_realism(node: Node, read_only: bool = False) -> None:
    """Declare ``plant.<field>`` and ``sensors.<field>`` with the defaults (all off)."""
    for f in fields(PlantOptions):
        declare(node, PLANT_PREFIX + f.name, f.default, _description("Plant", f.name, RANGES),
                read_only=read_only)
    for f in fields(SensorOptions):
        declare(node, SENSOR_PREFIX + f.name, f.default,
                _description("Sensor", f.name, SENSOR_RANGES), read_only=read_only)


def plant_options(value: Callable[[str], object]) -> PlantOptions:
    """PlantOptions from each ``plant.<field>``'s value; ValueError naming the parameter
    (``plant.<field> = …``) if one breaks its rule."""
    try:
        return PlantOptions(**{f.name: value(PLANT_PREFIX + f.name)
                               for f in fields(PlantOptions)})
    except ValueError as exc:  # PlantOptionError: its message starts with the field
        raise ValueError(PLANT_PREFIX + str(exc)) from None


def sensor_options(value: Callable[[str], object]) -> SensorOptions:
    """SensorOptions from each ``sensors.<field>``'s value; ValueError naming the
    parameter if one breaks its rule."""
    try:
        return SensorOptions(**{f.name: value(SENSOR_PREFIX + f.name)
                                for f in fields(SensorOptions)})
    except ValueError as exc:
        raise ValueError(SENSOR_PREFIX + str(exc)) from None


def check_one(name: str, value: object) -> None:
    """Check one ``plant.*`` or ``sensors.*`` value on its own, the others at their
    defaults (ValueError naming the parameter): what can be checked while declaring."""
    if name.startswith(PLANT_PREFIX):
        plant_options(lambda n: value if n == name else _default(PlantOptions, n))
    elif name.startswith(SENSOR_PREFIX):
        sensor_options(lambda n: value if n == name else _default(SensorOptions, n))


def _default(kind: type, name: str) -> object:
    field = name.split(".", 1)[1]
    return next(f.default for f in fields(kind) if f.name == field)
