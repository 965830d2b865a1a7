"""The frame codec (canopen/frames.py) against Python's own integers and Linux's layout.

The kernels read and write PDO fields with ``read_field``/``write_field`` at any byte
offset; these hold them to ``int.from_bytes``/``int.to_bytes`` at every offset and size,
and the 16-byte frame to the layout python-can's SocketCAN interface builds.
"""

from __future__ import annotations

import math
import socket
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ehydraulic_control.canopen import frames as f


@settings(deadline=None)  # the first example compiles the kernel
@given(at=st.integers(0, 8), size=st.integers(1, 8), signed=st.booleans(),
       data=st.binary(min_size=16, max_size=16))
def test_a_field_reads_as_python_reads_its_bytes(at, size, signed, data):
    size = min(size, 16 - at)
    buf = np.frombuffer(data, dtype=np.uint8)
    # eight bytes fill the int64 the kernel keeps: its bits, signed either way
    expected = int.from_bytes(data[at:at + size], "little", signed=signed or size == 8)
    assert f.read_field(buf, at, size, int(signed)) == expected


@settings(deadline=None)
@given(at=st.integers(0, 8), size=st.integers(1, 8), value=st.integers(-(1 << 63),
                                                                       (1 << 63) - 1))
def test_a_field_writes_its_low_bytes_and_nothing_else(at, size, value):
    size = min(size, 16 - at)
    buf = np.full(16, 0xA5, dtype=np.uint8)
    f.write_field(buf, at, size, value)
    low = (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")
    assert bytes(buf[at:at + size]) == low
    assert set(bytes(buf[:at]) + bytes(buf[at + size:])) <= {0xA5}  # the rest untouched
    assert f.read_field(buf, at, size, 1) == int.from_bytes(low, "little", signed=True)


def test_a_header_is_put_whole_over_an_old_frame():
    frame = np.full(f.FRAME_BYTES, 0xFF, dtype=np.uint8)
    f.put_header(frame, 0x181, 6)
    assert bytes(frame) == (0x181).to_bytes(4, "little") + bytes([6]) + bytes(11)


@pytest.mark.parametrize(("can_id", "extended"), [(0x000, False), (0x7FF, False),
                                                 (0x1234567, True)])
@pytest.mark.parametrize("data", [b"", b"\x01", bytes(range(1, 9))])
def test_frames_are_the_layout_linux_and_python_can_use(can_id, extended, data):
    import can
    from can.interfaces.socketcan.socketcan import build_can_frame

    theirs = build_can_frame(can.Message(arbitration_id=can_id, data=data,
                                         is_extended_id=extended))
    flagged = can_id | (f.EFF_FLAG if extended else 0)
    ours = f.encode_frame(flagged, data)
    # id, length and data as Linux's struct can_frame has them (byte 7, len8_dlc, is
    # python-can's copy of the length, unused for a classic frame)
    assert len(ours) == len(theirs) == f.FRAME_BYTES
    assert ours[:5] == theirs[:5] and ours[f.DATA_AT:] == theirs[f.DATA_AT:]
    assert f.decode_frame(theirs) == (flagged, data)
    assert f.decode_frame(ours) == (flagged, data)


def test_the_flags_are_linuxs():
    assert (f.EFF_FLAG, f.RTR_FLAG, f.ERR_FLAG) == (socket.CAN_EFF_FLAG, socket.CAN_RTR_FLAG,
                                                     socket.CAN_ERR_FLAG)


def test_what_is_no_frame_is_refused_in_one_line():
    assert f.encode_frame(0x100, bytes(8))  # eight bytes fit
    with pytest.raises(ValueError, match="holds 8 bytes, not 9"):
        f.encode_frame(0x100, bytes(9))
    for n in (15, 17):
        with pytest.raises(ValueError, match=f"is 16 bytes, not {n}"):
            f.decode_frame(bytes(n))
    eight = bytearray(f.encode_frame(0x100, bytes(8)))
    assert f.decode_frame(eight)[1] == bytes(8)
    eight[4] = 9
    with pytest.raises(ValueError, match=r"length is 0\.\.8, not 9"):
        f.decode_frame(eight)


def test_a_layout_packs_its_objects_in_order():
    # every CANopen size, 1..8 bytes
    assert f.layout_of(0x281, [64], [True]) == f.PdoLayout(0x281, 8, (0,), (8,), (True,))
    layout = f.layout_of(0x181, [8, 16, 32, 8], [False, True, False, True])
    assert (layout.length, layout.offsets, layout.sizes, layout.signed) == (
        8, (0, 1, 3, 7), (1, 2, 4, 1), (False, True, False, True))
    data = layout.encode([0xFE, -2, 0xDEADBEEF, -1])
    assert data == bytes([0xFE, 0xFE, 0xFF, 0xEF, 0xBE, 0xAD, 0xDE, 0xFF])
    assert layout.decode(data) == [0xFE, -2, 0xDEADBEEF, -1]
    for wrong in (data[:-1], data + b"\x00"):
        with pytest.raises(ValueError, match=f"{len(wrong)} bytes, the map has 8"):
            layout.decode(wrong)
    for values in ([1, 2, 3], [1, 2, 3, 4, 5]):  # a value for each object, no more, no fewer
        with pytest.raises(ValueError):
            layout.encode(values)


def test_a_raw_count_rounds_clamps_and_takes_nan_as_low():
    assert f.raw_count(0.5, 0.0, 0.1, -100, 100) == 5
    assert f.raw_count(0.46, 0.0, 0.1, -100, 100) == 5  # rounded, not cut
    assert f.raw_count(-0.46, 0.0, 0.1, -100, 100) == -5
    assert f.raw_count(1.0, 0.5, 0.1, -100, 100) == 5  # from the offset
    assert f.raw_count(100.0, 0.0, 0.1, -100, 100) == 100
    assert f.raw_count(-100.0, 0.0, 0.1, -100, 100) == -100
    assert f.raw_count(math.nan, 0.0, 0.1, -100, 100) == -100


def test_signedness_comes_from_the_eds_for_variables_records_and_arrays():
    import canopen

    config = Path(__file__).resolve().parent.parent / "config"
    valve = canopen.import_od(str(config / "valve_cia408.eds"), 1)
    io = canopen.import_od(str(config / "io_cia401.eds"), 2)
    assert f.signed_in(valve, 0x6041, 0) is False  # the status word: a variable, UNSIGNED16
    assert f.signed_in(valve, 0x6300, 1) is True  # the set-point: a record's INTEGER16
    assert f.signed_in(io, 0x6401, 1) is True  # an analogue input: an array's INTEGER16
