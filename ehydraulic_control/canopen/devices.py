"""CANopen device configuration and profiles: CiA 408 valve amplifier, CiA 401 inputs (no rclpy).

The device file (``config/can_devices.yaml``; ``can_devices_encoder.yaml``
takes the position from a CiA 406 encoder instead) names, per device, its node
id, EDS file, the SDO writes made at activation, the PDO mappings, and for
the analogue inputs the scaling raw int16 → SI of each channel with its
range. :func:`load_devices` checks everything against the EDS and raises
:class:`ConfigError` naming the entry.

CiA 408 subset used on both sides of the bus. Device control word 0x6040:
bit 0 D (power stage on), bit 1 H (hold), bit 2 M (device mode active),
bit 3 R (fault reset, on its rising edge). States: DISABLED (fail-safe
spool position), HOLD (hold set-point), ACTIVE (follow the set-point 0x6300),
FAULT (fail-safe, left only by R). Status word 0x6041: bits 0-2 echo the
D, H, M of the state, bit 3 FAULT. Set-point 0x6300.1 and actual value
0x6301.1 are int16 with 16384 = 100 % = rated current.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ehydraulic_control.core.rig import packaged_config, read_yaml

__all__ = [
    "CW_ACTIVE",
    "CW_DISABLED",
    "CW_FAULT_RESET",
    "CW_HOLD",
    "FULL_SCALE",
    "BridgeDevices",
    "Channel",
    "ConfigError",
    "DeviceConfig",
    "PdoConfig",
    "ValveStateMachine",
    "current_to_setpoint",
    "default_device_file",
    "load_devices",
    "parse_object",
    "setpoint_to_current",
]

FULL_SCALE = 16384  # set-point counts at 100 % (rated current)
CW_D, CW_H, CW_M, CW_R = 0x1, 0x2, 0x4, 0x8
CW_DISABLED = CW_D
CW_HOLD = CW_D | CW_H
CW_ACTIVE = CW_D | CW_H | CW_M
CW_FAULT_RESET = CW_R
SW_FAULT = 0x8
CABLE_BREAK_CODES = (0x7FFF, -0x8000)  # CiA 401 over/under-range: a broken sensor line


class ConfigError(ValueError):
    """A device file entry is wrong; the message names it."""


def parse_object(text: object, where: str) -> tuple[int, int]:
    """'0x6300.1' → (0x6300, 1); '0x6040' → (0x6040, 0)."""
    try:
        index, _, sub = str(text).partition(".")
        return int(index, 16), int(sub, 16) if sub else 0
    except ValueError:
        raise ConfigError(f"{where}: {text!r} is not an object address like 0x6300.1") \
            from None


@dataclass(frozen=True)
class PdoConfig:
    """One PDO: number, COB-ID, transmission type, mapped objects (index, sub, bits)."""

    number: int
    cob_id: int
    transmission: int
    entries: tuple[tuple[int, int, int], ...]

    @property
    def bits(self) -> int:
        return sum(b for _, _, b in self.entries)


@dataclass(frozen=True)
class Channel:
    """An analogue input channel: value = offset + scale · raw, valid within [low, high]."""

    name: str
    index: int
    subindex: int
    scale: float
    offset: float
    low: float
    high: float
    bits: int = 16

    def to_si(self, raw: int) -> tuple[float, str]:
        """(value, problem): problem is empty for a valid reading, else the reason."""
        if self.bits == 16 and raw in CABLE_BREAK_CODES:
            return math.nan, f"{self.name}: cable break (raw {raw:#06x})"
        value = self.offset + self.scale * raw
        if not self.low <= value <= self.high:
            return math.nan, f"{self.name}: {value:.6g} outside [{self.low:g}, {self.high:g}]"
        return value, ""

    def to_raw(self, value: float) -> int:
        """The raw count of an SI value (the virtual rig's side), clamped to int16."""
        raw = round((value - self.offset) / self.scale)
        top = (1 << (self.bits - 1)) - 2
        return max(-top, min(top, raw))


@dataclass(frozen=True)
class DeviceConfig:
    """One CANopen device of the bridge."""

    name: str
    node_id: int
    eds: Path
    heartbeat_timeout_s: float
    sdo: tuple[tuple[int, int, int], ...] = ()
    rpdo: tuple[PdoConfig, ...] = ()
    tpdo: tuple[PdoConfig, ...] = ()
    channels: tuple[Channel, ...] = ()
    rated_current: float = math.nan


@dataclass(frozen=True)
class BridgeDevices:
    """The valve amplifier, the analogue input module and, optionally, a CiA 406 encoder.

    With an encoder the piston position comes from it and the input module
    supplies the pressures.
    """

    valve: DeviceConfig
    io: DeviceConfig
    path: Path = field(default=Path("."))
    encoder: DeviceConfig | None = None

    @property
    def all(self) -> tuple[DeviceConfig, ...]:
        return (self.valve, self.io) + ((self.encoder,) if self.encoder else ())

    @property
    def inputs(self) -> tuple[DeviceConfig, ...]:
        """The devices whose TPDOs make a measurement."""
        return (self.io,) + ((self.encoder,) if self.encoder else ())

    def channel(self, name: str) -> Channel:
        return next(c for d in self.inputs for c in d.channels if c.name == name)


def _od(eds: Path, node_id: int, where: str):
    import canopen

    if not eds.is_file():
        raise ConfigError(f"{where}.eds: {eds} does not exist")
    try:
        return canopen.import_od(str(eds), node_id)
    except Exception as exc:  # the EDS parser raises many kinds
        raise ConfigError(f"{where}.eds: {eds} cannot be read: {exc}") from None


def _od_variable(od, index: int, sub: int, where: str):
    try:
        entry = od[index]
    except KeyError:
        raise ConfigError(f"{where}: object {index:#06x} is not in the EDS") from None
    if hasattr(entry, "subindices") or (hasattr(entry, "__getitem__") and sub):
        try:
            return entry[sub]
        except (KeyError, TypeError):
            raise ConfigError(f"{where}: object {index:#06x}.{sub} is not in the EDS") \
                from None
    if sub:
        raise ConfigError(f"{where}: object {index:#06x} has no sub-index {sub}")
    return entry


def _pdos(raw: object, od, where: str) -> tuple[PdoConfig, ...]:
    if raw is None:
        return ()
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: must map PDO numbers to settings")
    out = []
    for number, spec in raw.items():
        w = f"{where}.{number}"
        if not isinstance(spec, dict) or "map" not in spec or "cob_id" not in spec:
            raise ConfigError(f"{w}: needs cob_id and map")
        entries = []
        for k, text in enumerate(spec["map"]):
            index, sub = parse_object(text, f"{w}.map[{k}]")
            var = _od_variable(od, index, sub, f"{w}.map[{k}]")
            if not getattr(var, "pdo_mappable", True):
                raise ConfigError(f"{w}.map[{k}]: {text} is not PDO-mappable in the EDS")
            bits = len(var) if hasattr(var, "__len__") else 16
            entries.append((index, sub, int(bits)))
        pdo = PdoConfig(int(number), int(spec["cob_id"]), int(spec.get("transmission", 1)),
                        tuple(entries))
        if pdo.bits > 64:
            raise ConfigError(f"{w}: {pdo.bits} bits mapped do not fit in a CAN frame (64)")
        if not 0x181 <= pdo.cob_id <= 0x57F:
            raise ConfigError(f"{w}: cob_id {pdo.cob_id:#x} is outside the PDO range")
        out.append(pdo)
    return tuple(out)


def _device(name: str, raw: dict, folder: Path) -> DeviceConfig:
    if not isinstance(raw, dict):
        raise ConfigError(f"{name}: missing or not a mapping")
    for key in ("node_id", "eds"):
        if key not in raw:
            raise ConfigError(f"{name}.{key}: missing")
    node_id = raw["node_id"]
    if not (isinstance(node_id, int) and 1 <= node_id <= 127):
        raise ConfigError(f"{name}.node_id: {node_id!r} must be 1..127")
    eds = folder / str(raw["eds"])
    od = _od(eds, node_id, name)
    sdo = []
    for text, value in (raw.get("sdo") or {}).items():
        index, sub = parse_object(text, f"{name}.sdo")
        _od_variable(od, index, sub, f"{name}.sdo.{text}")
        sdo.append((index, sub, int(value)))
    timeout = float(raw.get("heartbeat_timeout_s", 0.3))
    if not timeout > 0.0:
        raise ConfigError(f"{name}.heartbeat_timeout_s: {timeout} must be positive")
    channels = []
    for cname, spec in (raw.get("channels") or {}).items():
        w = f"{name}.channels.{cname}"
        if not isinstance(spec, dict) or "object" not in spec or "scale" not in spec:
            raise ConfigError(f"{w}: needs object and scale")
        if "min" not in spec or "max" not in spec:
            raise ConfigError(f"{w}: a scaling needs its range (min and max)")
        index, sub = parse_object(spec["object"], f"{w}.object")
        var = _od_variable(od, index, sub, f"{w}.object")
        bits = len(var) if hasattr(var, "__len__") else 16
        scale = float(spec["scale"])
        if not (math.isfinite(scale) and scale != 0.0):
            raise ConfigError(f"{w}.scale: {scale} must be finite and nonzero")
        if not float(spec["min"]) < float(spec["max"]):
            raise ConfigError(f"{w}: min {spec['min']} must be below max {spec['max']}")
        channels.append(Channel(cname, index, sub, scale, float(spec.get("offset", 0.0)),
                                float(spec["min"]), float(spec["max"]), bits))
    return DeviceConfig(name, node_id, eds, timeout, tuple(sdo),
                        _pdos(raw.get("rpdo"), od, f"{name}.rpdo"),
                        _pdos(raw.get("tpdo"), od, f"{name}.tpdo"), tuple(channels),
                        float(raw.get("rated_current", math.nan)))


def load_devices(path: str | Path) -> BridgeDevices:
    """Read and check the device file (module docstring); EDS paths are relative to it."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"device file {path} does not exist")
    try:
        raw = read_yaml(path.read_text())
    except Exception as exc:
        raise ConfigError(f"device file {path}: {exc}") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"device file {path}: not a mapping")
    valve = _device("valve", raw.get("valve"), path.parent)
    io = _device("io", raw.get("io"), path.parent)
    encoder = _device("encoder", raw["encoder"], path.parent) if raw.get("encoder") else None
    if valve.node_id == io.node_id:
        raise ConfigError(f"io.node_id: {io.node_id} is the valve's node id too")
    if encoder is not None and encoder.node_id in (valve.node_id, io.node_id):
        raise ConfigError(f"encoder.node_id: {encoder.node_id} is taken by another device")
    if not (math.isfinite(valve.rated_current) and valve.rated_current > 0.0):
        raise ConfigError("valve.rated_current: must be a positive current [A]")
    names: list[str] = []
    for dev in (io, encoder) if encoder else (io,):
        mapped = {(i, s) for pdo in dev.tpdo for i, s, _ in pdo.entries}
        for c in dev.channels:
            if (c.index, c.subindex) not in mapped:
                raise ConfigError(f"{dev.name}.channels.{c.name}: {c.index:#06x}.{c.subindex}"
                                  f" is in no {dev.name} TPDO")
            names.append(c.name)
    twice = {n for n in names if names.count(n) > 1}
    if twice:
        raise ConfigError(f"channels: {', '.join(sorted(twice))} given by two devices")
    missing = {"piston", "p_b", "p_t"} - set(names)
    if missing:
        where = "io.channels" if encoder is None else "io/encoder channels"
        raise ConfigError(f"{where}: missing {', '.join(sorted(missing))}")
    valve_objects = {(i, s) for pdo in valve.rpdo for i, s, _ in pdo.entries}
    for need in ((0x6040, 0), (0x6300, 1)):
        if need not in valve_objects:
            raise ConfigError(f"valve.rpdo: must map {need[0]:#06x}.{need[1]} (control word "
                              f"and set-point)")
    return BridgeDevices(valve, io, path, encoder)


def default_device_file() -> Path:
    """The packaged config/can_devices.yaml (source tree, installed share, ament index)."""
    path = packaged_config("can_devices.yaml")
    if path is None:
        raise ConfigError("the packaged config/can_devices.yaml is not found (is the package "
                          "installed?)")
    return path


def current_to_setpoint(i_v: float, rated: float) -> tuple[int, bool]:
    """Current [A] → set-point counts, clamped to ±100 %; (counts, clamped)."""
    if not math.isfinite(i_v):
        return 0, True
    counts = round(i_v / rated * FULL_SCALE)
    if counts > FULL_SCALE:
        return FULL_SCALE, True
    if counts < -FULL_SCALE:
        return -FULL_SCALE, True
    return counts, False


def setpoint_to_current(counts: int, rated: float) -> float:
    return counts * rated / FULL_SCALE


class ValveStateMachine:
    """The CiA 408 device states of the valve amplifier (the virtual rig's side)."""

    def __init__(self) -> None:
        self.state = "DISABLED"
        self.fault_code = 0
        self._last_reset = False

    def control(self, word: int) -> None:
        reset = bool(word & CW_R)
        if self.state == "FAULT":
            if reset and not self._last_reset:
                self.state = "DISABLED"
                self.fault_code = 0
        elif (word & CW_ACTIVE) == CW_ACTIVE:
            self.state = "ACTIVE"
        elif (word & CW_HOLD) == CW_HOLD:
            self.state = "HOLD"
        else:
            self.state = "DISABLED"
        self._last_reset = reset

    def fault(self, code: int) -> None:
        self.state = "FAULT"
        self.fault_code = code

    @property
    def status_word(self) -> int:
        return {"DISABLED": CW_D, "HOLD": CW_HOLD, "ACTIVE": CW_ACTIVE,
                "FAULT": SW_FAULT}[self.state]

    def spool_command(self, setpoint: int, rated: float) -> float:
        """Current at the spool: the set-point when ACTIVE, null (fail-safe) otherwise."""
        return setpoint_to_current(setpoint, rated) if self.state == "ACTIVE" else 0.0


def state_of_status(word: int) -> str:
    """The device state a status word reports."""
    if word & SW_FAULT:
        return "FAULT"
    if (word & CW_ACTIVE) == CW_ACTIVE:
        return "ACTIVE"
    if (word & CW_HOLD) == CW_HOLD:
        return "HOLD"
    return "DISABLED"
