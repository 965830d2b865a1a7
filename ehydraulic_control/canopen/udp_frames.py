"""A python-can interface ``udp_frames``: SocketCAN's frame bytes over UDP multicast on lo.

For machines without a CAN interface (no vcan module): each frame is one
datagram of the 16 bytes of ``struct can_frame`` (:mod:`canopen.frames`), sent
to a multicast group that every bus in the network namespace has joined, so
that it behaves like a CAN bus: every other node gets every frame, in order
(loopback keeps the order of one sender's datagrams). The compiled rig cycle
speaks the same bytes on its own sockets (:class:`FrameSockets`), with no
Python per frame.

Compared with python-can's ``udp_multicast`` (a msgpack map of 11 keys per
frame), a frame costs no serialisation; ``drop_ids`` drops the loop's
per-cycle frames from the Python side before a ``Message`` is built (the
kernel handles them), as a raw socket's kernel filter would on a rig.

Multicast must not leave the machine: run it in a network namespace of its own
with lo up and a multicast route on lo (``tools.can_demo.in_netns``).

    can.Bus(interface="udp_frames", channel="239.74.163.2:43113")
"""

from __future__ import annotations

import socket
import struct
import time

import can

from ehydraulic_control.canopen.frames import (
    EFF_FLAG,
    ERR_FLAG,
    FRAME_BYTES,
    RTR_FLAG,
    decode_frame,
    encode_frame,
)

__all__ = ["DEFAULT_PORT", "FrameSockets", "UdpFrameBus", "attach_id_filter",
           "id_filter_program", "parse_channel"]

DEFAULT_PORT = 43113
LOOPBACK = "127.0.0.1"
BUFFER = 4 << 20  # a stalled reader of some seconds at 1 kHz (capped at rmem_max)


def parse_channel(channel: object) -> tuple[str, int]:
    """("group", port) of "group[:port]"; ValueError naming what is wrong."""
    text = str(channel)
    group, _, port_text = text.partition(":")
    try:
        address = socket.inet_aton(group)
    except OSError:
        raise ValueError(f"udp_frames channel {text!r}: {group!r} is no IPv4 address") from None
    if not 224 <= address[0] <= 239:
        raise ValueError(f"udp_frames channel {text!r}: {group} is no multicast group "
                         f"(224.0.0.0/4)")
    try:
        port = int(port_text) if port_text else DEFAULT_PORT
    except ValueError:
        raise ValueError(f"udp_frames channel {text!r}: port {port_text!r} is no "
                         f"number") from None
    if not 0 < port < 65536:
        raise ValueError(f"udp_frames channel {text!r}: port {port} outside 1..65535")
    return group, port


class FrameSockets:
    """A receiving socket joined to the group and a sending one, both on loopback.

    The sender is connected to the group, so that ``send(fd, frame, 16, 0)``
    needs no address (the kernel's call); ``own`` is its source port, by which
    a receiver knows its own frames (every socket in the group gets them back).
    """

    def __init__(self, channel: object) -> None:
        self.group, self.port = parse_channel(channel)
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        try:
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            rx.bind((self.group, self.port))
            rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                          socket.inet_aton(self.group) + socket.inet_aton(LOOPBACK))
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(LOOPBACK))
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)  # never routed
            tx.bind((LOOPBACK, 0))
            tx.connect((self.group, self.port))
            for sock, option in ((rx, socket.SO_RCVBUF), (tx, socket.SO_SNDBUF)):
                try:
                    sock.setsockopt(socket.SOL_SOCKET, option, BUFFER)
                except OSError:
                    pass  # the default stands
        except OSError:
            rx.close()
            tx.close()
            raise
        self.rx, self.tx = rx, tx
        self.own = tx.getsockname()[1]

    def pass_only(self, ids) -> None:
        """Receive only frames of these 11-bit COB-IDs: a socket filter in the OS, as a raw
        CAN socket's CAN_RAW_FILTER on a rig, so that other frames wake no one."""
        attach_id_filter(self.rx, tuple(ids))

    def close(self) -> None:
        self.rx.close()
        self.tx.close()


SO_ATTACH_FILTER = 26  # linux/asm-generic/socket.h
# classic BPF (linux/filter.h): ld|b|abs, ldx ... the opcodes the id filter uses
_LDB_ABS, _LSH_K, _TAX, _OR_X, _JEQ_K, _RET_K = 0x30, 0x64, 0x07, 0x4C, 0x15, 0x06


def id_filter_program(ids: tuple[int, ...],
                      listed: bool = True) -> list[tuple[int, int, int, int]]:
    """A classic BPF program that passes a datagram whose frame's 11-bit id is in ``ids``
    (``listed``), or whose id is not in them (not ``listed``).

    A UDP socket's filter sees the packet from the UDP header (8 bytes) on; the frame's
    can_id is little-endian there, so the id is byte 8 | byte 9 << 8 (ids < 0x800)."""
    program = [(_LDB_ABS, 0, 0, 9), (_LSH_K, 0, 0, 8), (_TAX, 0, 0, 0), (_LDB_ABS, 0, 0, 8),
               (_OR_X, 0, 0, 0)]
    n = len(ids)
    for k, cid in enumerate(ids):  # a match jumps to the last instruction
        program.append((_JEQ_K, n - k, 0, cid))
    match, other = (0xFFFF, 0) if listed else (0, 0xFFFF)
    return [*program, (_RET_K, 0, 0, other), (_RET_K, 0, 0, match)]


def attach_id_filter(sock: socket.socket, ids: tuple[int, ...], listed: bool = True) -> None:
    """Attach :func:`id_filter_program` to ``sock`` (replacing any filter it had)."""
    import ctypes

    program = id_filter_program(ids, listed)
    code = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *op) for op in program))
    sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER,
                    struct.pack("HL", len(program), ctypes.addressof(code)))


class UdpFrameBus(can.BusABC):
    """python-can bus over :class:`FrameSockets` (module docstring)."""

    def __init__(self, channel: object = f"239.74.163.2:{DEFAULT_PORT}",
                 receive_own_messages: bool = False, drop_ids=(), **kwargs) -> None:
        try:
            self._sockets = FrameSockets(channel)
        except (ValueError, OSError) as exc:
            raise can.CanInitializationError(f"udp_frames: {exc}") from None
        self.channel_info = f"udp_frames {channel}"
        self._receive_own = bool(receive_own_messages)
        self.dropped = 0  # frames dropped by id here, before a Message was built
        self.os_filtered = False  # the OS drops drop_ids' frames: none of them wakes us
        self.drop_ids = frozenset(int(i) for i in drop_ids)
        self.malformed = 0  # datagrams that were no frame
        self._sockets.rx.settimeout(None)
        super().__init__(channel=channel, **kwargs)

    @property
    def drop_ids(self) -> frozenset[int]:
        """The 11-bit ids this bus never passes on (the compiled cycle's own frames):
        dropped by a socket filter in the OS, else here before a Message is built."""
        return self._drop_ids

    @drop_ids.setter
    def drop_ids(self, ids) -> None:
        self._drop_ids = frozenset(int(i) for i in ids)
        try:
            attach_id_filter(self._sockets.rx, tuple(sorted(self._drop_ids)), listed=False)
            self.os_filtered = True
        except OSError:  # no filter: the check in _recv_internal drops them
            self.os_filtered = False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        can_id = msg.arbitration_id | (EFF_FLAG if msg.is_extended_id else 0) | \
            (RTR_FLAG if msg.is_remote_frame else 0)
        try:
            self._sockets.tx.send(encode_frame(can_id, bytes(msg.data[:msg.dlc])))
        except OSError as exc:
            raise can.CanOperationError(f"udp_frames send: {exc}") from None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        rx = self._sockets.rx
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            rx.settimeout(left)
            try:
                raw, (_, port) = rx.recvfrom(64)
            except TimeoutError:
                return None, False
            except OSError as exc:
                raise can.CanOperationError(f"udp_frames receive: {exc}") from None
            if port == self._sockets.own and not self._receive_own:
                continue
            if len(raw) == FRAME_BYTES and self.drop_ids and \
                    (raw_id := struct.unpack_from("=I", raw)[0]) & EFF_FLAG == 0 and \
                    raw_id & 0x7FF in self.drop_ids:
                self.dropped += 1
                continue
            try:
                can_id, data = decode_frame(raw)
            except ValueError:
                self.malformed += 1
                continue
            return can.Message(timestamp=time.time(), arbitration_id=can_id & 0x1FFFFFFF,
                               is_extended_id=bool(can_id & EFF_FLAG),
                               is_remote_frame=bool(can_id & RTR_FLAG),
                               is_error_frame=bool(can_id & ERR_FLAG), data=data,
                               dlc=len(data), channel=self.channel_info), False

    def fileno(self) -> int:
        return self._sockets.rx.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._sockets.close()

