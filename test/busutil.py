"""The scripted CAN devices' shared parts: frames received on a datagram socket, and
the valve status and input TPDO that answer a SYNC (the packaged device file's layouts)."""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterator

from ehydraulic_control.canopen.devices import default_device_file, load_devices
from ehydraulic_control.canopen.frames import decode_frame, encode_frame, pdo_layout

DEVICES = load_devices(default_device_file())
IO_TPDO, VALVE_TPDO, RPDO = DEVICES.io.tpdo[0], DEVICES.valve.tpdo[0], DEVICES.valve.rpdo[0]
SYNC_ID = 0x080
_CHANNELS = {c.name: c for c in DEVICES.io.channels}
_IO, _STATUS = pdo_layout(IO_TPDO), pdo_layout(VALVE_TPDO)


def received(sock: socket.socket, going: Callable[[], bool]) -> Iterator[tuple[int, bytes]]:
    """Each frame (COB-ID, data) that arrives on ``sock`` while ``going()``, looked at
    every 50 ms."""
    sock.settimeout(0.05)
    while going():
        try:
            yield decode_frame(sock.recv(64))
        except (TimeoutError, OSError):
            continue


def answer(x: float, shift: int = 0) -> list[bytes]:
    """A SYNC's answer: the valve's status (enabled, no fault) and the input TPDO with
    the position ``x`` [m] and mid-range pressures, at COB-IDs ``shift`` further on."""
    values = {"piston": x, "p_b": 8e6, "p_t": 8e6}
    raw = [_CHANNELS[name].to_raw(values[name]) for name in ("piston", "p_b", "p_t")]
    return [encode_frame(VALVE_TPDO.cob_id + shift, _STATUS.encode([0x0F, 0])),
            encode_frame(IO_TPDO.cob_id + shift, _IO.encode(raw))]
