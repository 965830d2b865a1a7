"""CANopen device configuration and profiles: CiA 408 valve amplifier, CiA 401 inputs (no rclpy).

The device file (``config/can_devices.yaml``; ``can_devices_encoder.yaml``
takes the position from a CiA 406 encoder instead) names, per device, its node
id, EDS file and identity, the SDO writes made at activation, the PDO
mappings, and for the analogue inputs the scaling raw int16 → SI of each
channel with its plausible range and its live range (a reading outside it
is a broken line). :func:`load_devices` checks everything against the EDS
and raises :class:`ConfigError` naming the entry.
The CiA 408 profile's objects, words and states are :mod:`canopen.profiles.cia408`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ehydraulic_control.canopen.profiles.cia408 import (
    DEFAULT_FULL_SCALE,
    FAULT_REACTIONS,
    HOLD_SETPOINT,
    REFERENCE_VALUE,
    SETPOINT_MEANINGS,
)
from ehydraulic_control.core.rig import packaged_config, read_yaml

__all__ = [
    "CONSUMER_HEARTBEAT",
    "CYCLE_PERIOD",
    "NMT_NAMES",
    "BridgeDevices",
    "Channel",
    "ConfigError",
    "DeviceConfig",
    "Identity",
    "Master",
    "PdoConfig",
    "default_device_file",
    "load_devices",
    "parse_object",
]

CYCLE_PERIOD = (0x1006, 0)  # CiA 301 communication cycle period [µs]
CONSUMER_HEARTBEAT = (0x1016, 1)  # CiA 301: master node id << 16 | time [ms]
NMT_NAMES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational",
             0x7F: "pre-operational"}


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
    """One PDO: number, COB-ID, transmission type, mapped objects (index, sub, bits), and
    whether each is of a signed type in the EDS."""

    number: int
    cob_id: int
    transmission: int
    entries: tuple[tuple[int, int, int], ...]
    signed: tuple[bool, ...] = ()

    @property
    def bits(self) -> int:
        return sum(b for _, _, b in self.entries)


@dataclass(frozen=True)
class Channel:
    """An analogue input: value = offset + scale · raw, plausible within [low, high].

    ``live``: the raw counts a connected sensor can give (e.g. 4–20 mA with
    a live zero: below about 3.6 mA the line is broken); a reading outside
    is a cable break. Full-scale codes are readings like any other.
    """

    name: str
    index: int
    subindex: int
    scale: float
    offset: float
    low: float
    high: float
    bits: int = 16
    live: tuple[int, int] | None = None

    def to_si(self, raw: int) -> tuple[float, str]:
        """(value, problem): problem is empty for a valid reading, else the reason."""
        if self.live is not None and not self.live[0] <= raw <= self.live[1]:
            return math.nan, (f"{self.name}: cable break (raw {raw} outside the live range "
                              f"{self.live[0]}..{self.live[1]})")
        value = self.offset + self.scale * raw
        if not self.low <= value <= self.high:
            return math.nan, f"{self.name}: {value:.6g} outside [{self.low:g}, {self.high:g}]"
        return value, ""

    def to_raw(self, value: float) -> int:
        """The raw count of an SI value (the virtual rig's side), clamped to the live range."""
        from ehydraulic_control.canopen.frames import raw_count

        low, high = self.raw_range
        return int(raw_count(value, self.offset, self.scale, low, high))

    @property
    def raw_range(self) -> tuple[int, int]:
        """The counts :meth:`to_raw` gives: the live range, else the signed ``bits``."""
        top = (1 << (self.bits - 1)) - 1
        return self.live if self.live is not None else (-top, top)


@dataclass(frozen=True)
class Identity:
    """CiA 301 identity: device type 0x1000, vendor id 0x1018.1, product code 0x1018.2."""

    device_type: int
    vendor_id: int
    product_code: int

    def mismatch(self, seen: Identity) -> str:
        """What differs from ``seen`` (empty when nothing does)."""
        return "; ".join(f"{name.replace('_', ' ')} {getattr(seen, name):#010x}, the device "
                         f"file expects {getattr(self, name):#010x}"
                         for name in ("device_type", "vendor_id", "product_code")
                         if getattr(seen, name) != getattr(self, name))


@dataclass(frozen=True)
class DeviceConfig:
    """One CANopen device of the bridge."""

    name: str
    node_id: int
    eds: Path
    heartbeat_timeout_s: float
    identity: Identity
    sdo: tuple[tuple[int, int, int], ...] = ()
    rpdo: tuple[PdoConfig, ...] = ()
    tpdo: tuple[PdoConfig, ...] = ()
    channels: tuple[Channel, ...] = ()
    rated_current: float = math.nan
    full_scale: int | None = DEFAULT_FULL_SCALE  # None: read 0x6311.1 at set-up
    setpoint_meaning: str = "current"
    hold_setpoint: int = 0
    fault_reaction: str = "disable"
    objects: frozenset[tuple[int, int]] = frozenset()  # what the EDS has

    def has(self, obj: tuple[int, int]) -> bool:
        return obj in self.objects


@dataclass(frozen=True)
class Master:
    """The bridge on the bus: its node id, heartbeat, and the devices' watch on it."""

    node_id: int = 127
    heartbeat_ms: int = 100
    consumer_timeout_ms: int = 400  # written to each device's 0x1016.1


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
    master: Master = field(default_factory=Master)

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
    from canopen.objectdictionary import SIGNED_TYPES

    if raw is None:
        return ()
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: must map PDO numbers to settings")
    out = []
    for number, spec in raw.items():
        w = f"{where}.{number}"
        if not isinstance(spec, dict) or "map" not in spec or "cob_id" not in spec:
            raise ConfigError(f"{w}: needs cob_id and map")
        entries, signed = [], []
        for k, text in enumerate(spec["map"]):
            index, sub = parse_object(text, f"{w}.map[{k}]")
            var = _od_variable(od, index, sub, f"{w}.map[{k}]")
            if not getattr(var, "pdo_mappable", True):
                raise ConfigError(f"{w}.map[{k}]: {text} is not PDO-mappable in the EDS")
            bits = len(var) if hasattr(var, "__len__") else 16
            entries.append((index, sub, int(bits)))
            signed.append(getattr(var, "data_type", None) in SIGNED_TYPES)
        pdo = PdoConfig(int(number), int(spec["cob_id"]), int(spec.get("transmission", 1)),
                        tuple(entries), tuple(signed))
        if pdo.bits > 64:
            raise ConfigError(f"{w}: {pdo.bits} bits mapped do not fit in a CAN frame (64)")
        if not 0x181 <= pdo.cob_id <= 0x57F:
            raise ConfigError(f"{w}: cob_id {pdo.cob_id:#x} is outside the PDO range")
        out.append(pdo)
    return tuple(out)


def _int(raw: dict, key: str, where: str, low: int, high: int, default: int | None = None
         ) -> int:
    value = raw.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ConfigError(f"{where}.{key}: {value!r} must be an integer in {low}..{high}")
    return value


def _choice(raw: dict, key: str, where: str, choices, default: str | None = None) -> str:
    value = raw.get(key, default)
    if value not in choices:
        raise ConfigError(f"{where}.{key}: {value!r} must be one of {', '.join(choices)}")
    return value


def _objects(od) -> frozenset[tuple[int, int]]:
    out = set()
    for index in od:
        entry = od[index]
        if hasattr(entry, "subindices"):
            out |= {(index, sub) for sub in entry.subindices}
        else:
            out.add((index, 0))
    return frozenset(out)


def _identity(raw: dict, od, where: str) -> Identity:
    """The identity the device must report: the device file's, else the EDS defaults."""
    given = raw.get("identity") or {}
    if not isinstance(given, dict):
        raise ConfigError(f"{where}.identity: must map device_type, vendor_id, product_code")
    values = {}
    for key, (index, sub) in (("device_type", (0x1000, 0)), ("vendor_id", (0x1018, 1)),
                              ("product_code", (0x1018, 2))):
        if key in given:
            values[key] = _int(given, key, f"{where}.identity", 0, 0xFFFFFFFF)
            continue
        var = _od_variable(od, index, sub, f"{where}.identity.{key}")
        if var.default is None:
            raise ConfigError(f"{where}.identity.{key}: not in the device file, and the EDS "
                              f"gives {index:#06x}.{sub} no default")
        values[key] = int(var.default)
    return Identity(**values)


def _channel(cname: str, spec: object, od, where: str) -> Channel:
    w = f"{where}.channels.{cname}"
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
    live = spec.get("live")
    if live is not None:
        top = (1 << (bits - 1)) - 1
        if not (isinstance(live, list) and len(live) == 2
                and all(isinstance(v, int) and -top - 1 <= v <= top for v in live)
                and live[0] < live[1]):
            raise ConfigError(f"{w}.live: {live!r} must be [low, high] raw counts, "
                              f"low < high, within the {bits}-bit range")
        live = (live[0], live[1])
    return Channel(cname, index, sub, scale, float(spec.get("offset", 0.0)),
                   float(spec["min"]), float(spec["max"]), bits, live)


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
    objects = _objects(od)
    sdo = []
    for text, value in (raw.get("sdo") or {}).items():
        index, sub = parse_object(text, f"{name}.sdo")
        _od_variable(od, index, sub, f"{name}.sdo.{text}")
        sdo.append((index, sub, int(value)))
    timeout = float(raw.get("heartbeat_timeout_s", 0.3))
    if not timeout > 0.0:
        raise ConfigError(f"{name}.heartbeat_timeout_s: {timeout} must be positive")
    channels = tuple(_channel(c, spec, od, name) for c, spec in
                     (raw.get("channels") or {}).items())
    valve: dict[str, object] = {}
    if name == "valve":
        full_scale = raw.get("full_scale", "read")
        if full_scale == "read":
            if REFERENCE_VALUE not in objects:
                raise ConfigError("valve.full_scale: read needs the reference value 0x6311.1,"
                                  " which the EDS lacks; state the counts at 100 %")
            valve["full_scale"] = None
        else:
            valve["full_scale"] = _int(raw, "full_scale", name, 1, 32767)
        if "setpoint_meaning" not in raw:
            raise ConfigError(f"valve.setpoint_meaning: missing; say what 100 % of 0x6300 "
                              f"is for this amplifier: {', '.join(SETPOINT_MEANINGS)}")
        valve["setpoint_meaning"] = _choice(raw, "setpoint_meaning", name, SETPOINT_MEANINGS)
        valve["hold_setpoint"] = _int(raw, "hold_setpoint", name, -32768, 32767, 0)
        if HOLD_SETPOINT not in objects:
            raise ConfigError("valve.eds: no hold set-point 0x6314.1 (HOLD regulates to it)")
        valve["fault_reaction"] = _choice(raw, "fault_reaction", name, FAULT_REACTIONS,
                                          "disable")
        valve["rated_current"] = float(raw.get("rated_current", math.nan))
    return DeviceConfig(name, node_id, eds, timeout, _identity(raw, od, name), tuple(sdo),
                        _pdos(raw.get("rpdo"), od, f"{name}.rpdo"),
                        _pdos(raw.get("tpdo"), od, f"{name}.tpdo"), channels,
                        objects=objects, **valve)


def _master(raw: object) -> Master:
    if raw is None:
        return Master()
    if not isinstance(raw, dict):
        raise ConfigError("master: must map node_id, heartbeat_ms, consumer_timeout_ms")
    master = Master(_int(raw, "node_id", "master", 1, 127, Master.node_id),
                    _int(raw, "heartbeat_ms", "master", 1, 65535, Master.heartbeat_ms),
                    _int(raw, "consumer_timeout_ms", "master", 1, 65535,
                         Master.consumer_timeout_ms))
    if master.consumer_timeout_ms <= master.heartbeat_ms:
        raise ConfigError(f"master.consumer_timeout_ms: {master.consumer_timeout_ms} must "
                          f"exceed heartbeat_ms {master.heartbeat_ms}, or every device trips")
    return master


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
    master = _master(raw.get("master"))
    ids = [d.node_id for d in (valve, io, encoder) if d is not None]
    if valve.node_id == io.node_id:
        raise ConfigError(f"io.node_id: {io.node_id} is the valve's node id too")
    if encoder is not None and encoder.node_id in (valve.node_id, io.node_id):
        raise ConfigError(f"encoder.node_id: {encoder.node_id} is taken by another device")
    if master.node_id in ids:
        raise ConfigError(f"master.node_id: {master.node_id} is a device's node id too")
    if not (math.isfinite(valve.rated_current) and valve.rated_current > 0.0):
        raise ConfigError("valve.rated_current: must be a positive current [A]")
    if not valve.has(CONSUMER_HEARTBEAT):
        raise ConfigError("valve.eds: no consumer heartbeat 0x1016.1, so the valve could "
                          "not notice a dead master")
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
    valve_status = {(i, s) for pdo in valve.tpdo for i, s, _ in pdo.entries}
    for need in ((0x6041, 0), (0x6301, 1)):
        if need not in valve_status:
            raise ConfigError(f"valve.tpdo: must map {need[0]:#06x}.{need[1]} (status word "
                              f"and actual value)")
    return BridgeDevices(valve, io, path, encoder, master)


def default_device_file() -> Path:
    """The packaged config/can_devices.yaml (source tree, installed share, ament index)."""
    path = packaged_config("can_devices.yaml")
    if path is None:
        raise ConfigError("the packaged config/can_devices.yaml is not found (is the package "
                          "installed?)")
    return path
