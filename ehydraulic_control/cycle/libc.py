"""The C library calls the rig cycle makes without the interpreter.

Declared as numba external functions: compiled code calls the C symbol
directly (libc is in every Python process), so the kernel reads the clock,
waits and moves frames without a Python object, and numba can cache it (a
ctypes function pointer cannot be cached). An argument ``voidptr`` takes an
array's ``.ctypes``: ``struct timespec`` is a 2-element int64 array, ``struct
pollfd`` two int32 (fd; events | revents << 16).

The kernel waits with ``ppoll`` to the absolute deadline, its timeout worked
out from CLOCK_MONOTONIC at each wake, so the period does not drift; it must
receive while it waits, which ``clock_nanosleep`` could not. ``memcpy`` is also
its compiler barrier: an opaque call that may read or write any memory the
kernel has handed out, so that a sequence lock's loads stay on their side.
"""

from __future__ import annotations

from numba import types

__all__ = ["CLOCK_MONOTONIC", "MSG_DONTWAIT", "POLLERR", "POLLHUP", "POLLIN", "POLLNVAL",
           "clock_gettime", "memcpy", "ppoll", "recv", "send"]

CLOCK_MONOTONIC = 1
MSG_DONTWAIT = 0x40
POLLIN, POLLERR, POLLHUP, POLLNVAL = 0x001, 0x008, 0x010, 0x020

_int, _ptr = types.int32, types.voidptr
clock_gettime = types.ExternalFunction("clock_gettime", _int(_int, _ptr))
send = types.ExternalFunction("send", types.int64(_int, _ptr, types.uint64, _int))
recv = types.ExternalFunction("recv", types.int64(_int, _ptr, types.uint64, _int))
ppoll = types.ExternalFunction("ppoll", _int(_ptr, types.uint64, _ptr, _ptr))
memcpy = types.ExternalFunction("memcpy", _ptr(_ptr, _ptr, types.uint64))
