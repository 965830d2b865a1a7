"""One codec for the loop's CAN frames: SocketCAN's ``struct can_frame`` and the PDO maps.

A frame is the 16 bytes of Linux's ``struct can_frame`` (linux/can.h), in host
byte order: ``can_id`` u32, ``len`` u8, three bytes of padding and DLC, and
``data[8]``. The compiled rig cycle sends and receives exactly these bytes, on
a raw CAN socket or inside a UDP datagram (:mod:`canopen.udp_frames`).

A PDO's layout (:class:`PdoLayout`) is worked out once from the device file's
mapping and the EDS's data types: each mapped object's byte offset, size and
signedness. CANopen packs PDO data little-endian (CiA 301). The field readers
and writers are compiled (no GIL, no allocation), so that the cycle kernel and
the Python side (virtual_rig, tests) use the same code.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["FRAME_BYTES", "PdoLayout", "decode_frame", "encode_frame", "layout_of", "pdo_layout",
           "raw_count", "read_field", "signed_in", "write_field"]

FRAME_BYTES = 16
DATA_AT = 8  # the offset of data[0] in struct can_frame
EFF_FLAG, RTR_FLAG, ERR_FLAG = 0x80000000, 0x40000000, 0x20000000


@dataclass(frozen=True)
class PdoLayout:
    """Where each mapped object sits in a PDO's data: byte offset, size, signedness."""

    cob_id: int
    length: int  # bytes of data
    offsets: tuple[int, ...]
    sizes: tuple[int, ...]
    signed: tuple[bool, ...]

    def decode(self, data: bytes | bytearray) -> list[int]:
        """The raw values of a PDO's data (ValueError on a wrong length)."""
        if len(data) != self.length:
            raise ValueError(f"PDO {self.cob_id:#x}: {len(data)} bytes, the map has "
                             f"{self.length}")
        buf = np.frombuffer(bytes(data), dtype=np.uint8)
        return [int(read_field(buf, o, s, g)) for o, s, g in zip(
            self.offsets, self.sizes, self.signed, strict=True)]

    def encode(self, values) -> bytes:
        """A PDO's data for raw values in map order (the value's low bytes, as CANopen)."""
        buf = np.zeros(self.length, dtype=np.uint8)
        for o, s, v in zip(self.offsets, self.sizes, values, strict=True):
            write_field(buf, o, s, int(v))
        return buf.tobytes()


def layout_of(cob_id: int, bits, signed) -> PdoLayout:
    """The layout of a PDO mapping ``bits`` per object in order, each signed or not."""
    offsets, sizes = [], []
    at = 0
    for n in bits:
        offsets.append(at)
        sizes.append(n // 8)
        at += n // 8
    return PdoLayout(cob_id, at, tuple(offsets), tuple(sizes), tuple(bool(g) for g in signed))


def pdo_layout(pdo) -> PdoLayout:
    """The layout of a :class:`devices.PdoConfig` (its entries' sizes, its EDS types)."""
    return layout_of(pdo.cob_id, [b for _, _, b in pdo.entries], pdo.signed)


def signed_in(od, index: int, sub: int) -> bool:
    """Whether object ``index``.``sub`` of canopen's object dictionary ``od`` is signed."""
    from canopen.objectdictionary import SIGNED_TYPES

    entry = od[index]
    var = entry[sub] if hasattr(entry, "subindices") else entry
    return var.data_type in SIGNED_TYPES


@njit(nogil=True, cache=True)
def read_field(buf: np.ndarray, at: int, size: int, signed: int) -> int:
    """The little-endian integer of ``size`` bytes at ``buf[at]`` (two's complement when
    ``signed``)."""
    value = 0
    for k in range(size):
        value |= np.int64(buf[at + k]) << (8 * k)
    if signed and size < 8 and value >= (np.int64(1) << (8 * size - 1)):
        value -= np.int64(1) << (8 * size)
    return value


@njit(nogil=True, cache=True)
def write_field(buf: np.ndarray, at: int, size: int, value: int) -> None:
    """``value``'s low ``size`` bytes, little-endian, at ``buf[at]``."""
    for k in range(size):
        buf[at + k] = (value >> (8 * k)) & 0xFF


@njit(nogil=True, cache=True)
def put_header(frame: np.ndarray, can_id: int, length: int) -> None:
    """The header of a ``struct can_frame`` in host (little-endian) order; data zeroed."""
    write_field(frame, 0, 4, can_id)
    frame[4] = length
    frame[5] = 0
    frame[6] = 0
    frame[7] = 0
    for k in range(8):
        frame[DATA_AT + k] = 0


@njit(nogil=True, cache=True)
def raw_count(value: float, offset: float, scale: float, low: int, high: int) -> int:
    """The raw count of an SI value, value = offset + scale · raw, clamped to [low, high]
    (NaN: ``low``)."""
    if value != value:
        return low
    raw = round((value - offset) / scale)
    return max(low, min(high, raw))


def encode_frame(can_id: int, data: bytes | bytearray = b"") -> bytes:
    """The 16 bytes of a frame (an 11-bit id, or a 29-bit one with EFF_FLAG set)."""
    if len(data) > 8:
        raise ValueError(f"a classic CAN frame holds 8 bytes, not {len(data)}")
    frame = np.zeros(FRAME_BYTES, dtype=np.uint8)
    put_header(frame, can_id, len(data))
    frame[DATA_AT:DATA_AT + len(data)] = np.frombuffer(bytes(data), dtype=np.uint8)
    return frame.tobytes()


def decode_frame(raw: bytes | bytearray | memoryview) -> tuple[int, bytes]:
    """(can_id with its flag bits, data) of 16 bytes (ValueError when they are no frame)."""
    if len(raw) != FRAME_BYTES:
        raise ValueError(f"a CAN frame is {FRAME_BYTES} bytes, not {len(raw)}")
    can_id, length = struct.unpack_from("=IB", raw)  # the header, as put_header writes it
    if length > 8:
        raise ValueError(f"a CAN frame's length is 0..8, not {length}")
    return can_id, bytes(raw[DATA_AT:DATA_AT + length])
