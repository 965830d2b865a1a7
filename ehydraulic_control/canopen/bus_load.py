"""The load the cycle's frames put on a classic CAN bus, worst case, from the device file.

Each cycle carries the SYNC, every synchronous TPDO due at that SYNC, and the
valve's set-point RPDO. A classic frame with an 11-bit identifier and n data
bytes takes 8n + 47 bits with its interframe space, plus at most
⌊(34 + 8n − 1)/4⌋ stuff bits (Davis, Burns, Bril and Lukkien, "Controller Area
Network (CAN) schedulability analysis: refuted, revisited and revised", 2007).
A TPDO of transmission type t (1..240) goes out at every t-th SYNC.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ehydraulic_control.canopen.devices import BridgeDevices, ConfigError

__all__ = ["BusLoad", "bus_load", "check_bus_load", "frame_bits"]


def frame_bits(data_bytes: int) -> int:
    """Worst-case bits of one classic 11-bit-identifier frame with ``data_bytes`` bytes."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"a classic CAN frame carries 0..8 data bytes, not {data_bytes}")
    return 8 * data_bytes + 47 + (34 + 8 * data_bytes - 1) // 4


@dataclass(frozen=True)
class BusLoad:
    """Bits per cycle (on average over the TPDOs' transmission types) and the share of
    the bus they take at the SYNC rate."""

    frames: tuple[tuple[str, int, float], ...]  # (what, data bytes, frames per cycle)
    bits_per_cycle: float
    rate_hz: float
    bitrate: int

    @property
    def load(self) -> float:
        """Share of the bus's bits [0..]: above 1 the cycle cannot fit."""
        return self.bits_per_cycle * self.rate_hz / self.bitrate

    @property
    def ceiling_hz(self) -> float:
        """The highest SYNC rate these frames fit at."""
        return self.bitrate / self.bits_per_cycle


def bus_load(devices: BridgeDevices, sync_period_s: float, bitrate: int) -> BusLoad:
    """The cycle's frames and their load at ``1/sync_period_s`` on a ``bitrate`` bus."""
    if not (math.isfinite(sync_period_s) and sync_period_s > 0.0):
        raise ValueError(f"sync_period_s = {sync_period_s!r} s must be positive")
    if bitrate <= 0:
        raise ValueError(f"bitrate = {bitrate!r} bit/s must be positive")
    frames: list[tuple[str, int, float]] = [("SYNC", 0, 1.0)]
    for device in devices.all:
        for pdo in device.tpdo:
            if 1 <= pdo.transmission <= 240:  # synchronous: every transmission-th SYNC
                frames.append((f"{device.name} TPDO{pdo.number}", pdo.bits // 8,
                               1.0 / pdo.transmission))
    for pdo in devices.valve.rpdo:
        frames.append((f"{devices.valve.name} RPDO{pdo.number}", pdo.bits // 8, 1.0))
    bits = sum(frame_bits(n) * per_cycle for _, n, per_cycle in frames)
    return BusLoad(tuple(frames), bits, 1.0 / sync_period_s, bitrate)


def check_bus_load(devices: BridgeDevices, sync_period_s: float, bitrate: int) -> BusLoad:
    """:func:`bus_load`, refused (ConfigError, with the computed load) above the bus."""
    load = bus_load(devices, sync_period_s, bitrate)
    if load.load > 1.0:
        raise ConfigError(
            f"the cycle's frames would need {100 * load.load:.0f} % of the "
            f"{bitrate / 1e6:g} Mbit/s bus at {load.rate_hz:g} Hz ({load.bits_per_cycle:.0f} "
            f"bits a cycle, worst-case stuffing): at most {load.ceiling_hz:.0f} Hz, or "
            f"fewer mapped bytes, or CAN FD")
    return load
