"""The compiled rig cycle's own sockets: the loop's frames without python-can or canopen.

On a rig, a raw SocketCAN socket whose kernel filter passes only the loop's
COB-IDs (the input devices' and the valve's TPDOs); it sends SYNC and the
set-point RPDO. Without a CAN interface, the ``udp_frames`` bus's sockets
(:class:`canopen.udp_frames.FrameSockets`) with a socket filter that does the
same (the kernel's own SYNC and set-points, heartbeats and SDO wake it no
more). canopen and python-can keep SDO, NMT, EMCY and heartbeats on the
bridge's own bus.
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass

__all__ = ["LOOP_INTERFACES", "LoopSockets", "open_loop_sockets"]

LOOP_INTERFACES = ("socketcan", "udp_frames")
CAN_SFF_MASK = 0x7FF


@dataclass
class LoopSockets:
    """The file descriptors the kernel receives on and sends with, and their owners."""

    rx: int
    tx: int
    _owners: tuple

    def close(self) -> None:
        for owner in self._owners:
            owner.close()


def open_loop_sockets(interface: str, channel: str, ids: tuple[int, ...]) -> LoopSockets:
    """The loop's sockets on ``interface``:``channel``, receiving the COB-IDs ``ids``.

    ValueError for an interface the kernel cannot speak; OSError when the socket
    does not open (both name it)."""
    if interface == "udp_frames":
        from ehydraulic_control.canopen.udp_frames import FrameSockets

        frames = FrameSockets(channel)
        try:
            frames.pass_only(ids)
        except OSError:
            frames.close()
            raise
        return LoopSockets(frames.rx.fileno(), frames.tx.fileno(), (frames,))
    if interface == "socketcan":
        raw = socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        try:
            filters = b"".join(struct.pack("=II", cid, CAN_SFF_MASK) for cid in ids)
            raw.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, filters)
            raw.bind((channel,))
        except OSError:
            raw.close()
            raise
        return LoopSockets(raw.fileno(), raw.fileno(), (raw,))
    raise ValueError(f"the compiled rig cycle speaks {' or '.join(LOOP_INTERFACES)}, not "
                     f"interface {interface!r}")
