"""A ring of cycles in shared memory: the rig loop's monitoring, handed to another process.

One writer (the rig loop's process) and one reader (the process that publishes
the cycles on ROS topics, :mod:`ros.monitor_process`), with no lock and no
call that can block either side (as realtime_tools' RealtimePublisher, which
drops rather than waits). The memory holds a small header and ``capacity``
rows; a row is one cycle:

    stamp_ns | x_p p_b p_t i_v | names id | n | status values (n of them)

The writer fills rows and only then advances ``written``; the reader takes
the rows between its own count and ``written``. When the reader falls more than
``capacity`` rows behind, the writer has overwritten the oldest ones: the
reader skips them and counts them (``dropped``), and checks again after its
copy that none of what it copied was overwritten meanwhile. The reader writes
its own counts (``published``, ``dropped``) to the header for the writer's
diagnostics. The status names of a row are a small table kept beside the ring
(``names id``), sent once per new set of names (another structure).

The memory is a file in ``/dev/shm`` mapped by both processes; the writer
removes the file once the reader has mapped it (:meth:`unlink`), so nothing is
left behind however either process ends.
"""

from __future__ import annotations

import mmap
import os
import tempfile
from collections.abc import Sequence

import numpy as np

__all__ = ["COUNT", "FIXED", "NAMES_ID", "VALUES", "CycleRing"]

FIXED = ("x_p", "p_b", "p_t", "i_v")  # the measurement and the command, every row
NAMES_ID, COUNT, VALUES = 4, 5, 6  # a row's columns after FIXED: names id, n, the values
_HEADER = 8  # int64 words: written, published, dropped, capacity, width, closed, 2 spare
_WRITTEN, _PUBLISHED, _DROPPED, _CAPACITY, _WIDTH, _CLOSED = range(6)


class CycleRing:
    """The shared ring (module docstring); :meth:`create` by the writer, :meth:`attach`
    by the reader."""

    def __init__(self, path: str, owner: bool, fd: int | None = None) -> None:
        self.path = path
        self.owner = owner
        #: the writer's open file, which a loop process of its own maps (:meth:`from_fd`)
        #: once the file is unlinked; None for a reader
        self.fd = os.open(path, os.O_RDWR) if owner and fd is None else fd
        if fd is None and not owner:
            with open(path, "r+b") as f:
                self.memory = mmap.mmap(f.fileno(), 0)
        else:
            self.memory = mmap.mmap(self.fd, 0)
        buf = self.memory
        self.header = np.ndarray((_HEADER,), np.int64, buf, 0)
        self.capacity = int(self.header[_CAPACITY])
        self.width = int(self.header[_WIDTH])  # status values a row can hold
        offset = _HEADER * 8
        self.stamps = np.ndarray((self.capacity,), np.int64, buf, offset)
        offset += self.capacity * 8
        self.rows = np.ndarray((self.capacity, VALUES + self.width), np.float64,
                               buf, offset)
        self._read = int(self.header[_PUBLISHED] + self.header[_DROPPED])  # reader's count

    @classmethod
    def create(cls, capacity: int = 16384, width: int = 64,
               folder: str | None = None) -> CycleRing:
        """A new ring of ``capacity`` cycles with room for ``width`` status values, in
        ``folder`` (``/dev/shm`` where there is one)."""
        if capacity < 1 or width < 0:
            raise ValueError(f"capacity = {capacity} and width = {width}: need capacity "
                             f">= 1 and width >= 0")
        size = 8 * (_HEADER + capacity + capacity * (VALUES + width))
        if folder is None:
            folder = "/dev/shm" if os.path.isdir("/dev/shm") else None
        fd, path = tempfile.mkstemp(prefix="ehydraulic-cycles-", dir=folder)
        try:
            os.ftruncate(fd, size)  # zeros: an empty ring
            header = np.array([0] * _HEADER, np.int64)
            header[_CAPACITY], header[_WIDTH] = capacity, width
            os.pwrite(fd, header.tobytes(), 0)
        finally:
            os.close(fd)
        return cls(path, owner=True)

    @classmethod
    def attach(cls, path: str) -> CycleRing:
        """The ring another process made (its :attr:`path`)."""
        return cls(path, owner=False)

    @classmethod
    def from_fd(cls, fd: int) -> CycleRing:
        """The writer's ring in a process that inherited its :attr:`fd` (the rig cycle's
        loop process, :mod:`cycle.loop_process`): it writes, and removes nothing."""
        return cls(f"/proc/self/fd/{fd}", owner=False, fd=fd)

    # ------------------------------------------------------------ the writer

    def write(self, stamps: Sequence[int], fixed: Sequence[Sequence[float]], names_id: int,
              values: Sequence[Sequence[float]]) -> None:
        """Append cycles: their stamps, (x_p, p_b, p_t, i_v) and status values (one set
        of names, ``names_id``). Never waits: the oldest rows go when the reader is
        behind."""
        n = len(stamps)
        if n == 0:  # (the rest would write nothing)
            return
        if n > self.capacity:  # more than the ring holds: only the newest fit
            skip = n - self.capacity
            stamps, fixed, values = stamps[skip:], fixed[skip:], values[skip:]
            self.header[_WRITTEN] += skip
            n = self.capacity
        width = len(values[0])
        if width > self.width:
            raise ValueError(f"{width} status values: the ring holds {self.width}")
        start = int(self.header[_WRITTEN])
        index = (start + np.arange(n)) % self.capacity
        self.stamps[index] = stamps
        self.rows[index, :NAMES_ID] = fixed
        self.rows[index, NAMES_ID] = names_id
        self.rows[index, COUNT] = width
        if width:
            self.rows[index, VALUES:VALUES + width] = values
        self.header[_WRITTEN] = start + n  # last: the rows are complete before they count

    def close_writer(self) -> None:
        """Tell the reader no more cycles come (it publishes what is left and ends)."""
        self.header[_CLOSED] = 1

    @property
    def written(self) -> int:
        return int(self.header[_WRITTEN])

    @property
    def published(self) -> int:
        """Cycles the reader has taken (as it reports)."""
        return int(self.header[_PUBLISHED])

    @property
    def dropped(self) -> int:
        """Cycles overwritten before the reader took them (as it reports)."""
        return int(self.header[_DROPPED])

    @property
    def closed(self) -> bool:
        return bool(self.header[_CLOSED])

    # ------------------------------------------------------------ the reader

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """The cycles written since the last read (copies: stamps, rows), oldest first.

        Rows the writer overwrote before or during the copy are skipped and added
        to ``dropped``; the caller reports the ones it publishes with
        :meth:`taken`."""
        written = int(self.header[_WRITTEN])
        lost = max(0, written - self.capacity - self._read)
        first = self._read + lost
        index = np.arange(first, written) % self.capacity
        stamps, rows = self.stamps[index].copy(), self.rows[index].copy()
        # overwritten while we copied: the writer is now at a later count
        overwritten = max(0, int(self.header[_WRITTEN]) - self.capacity - first)
        overwritten = min(overwritten, written - first)
        lost += overwritten
        self._read = written
        if lost:
            self.lost(lost)
        return stamps[overwritten:], rows[overwritten:]

    def lost(self, n: int) -> None:
        """``n`` cycles read but not published (counted as dropped)."""
        self.header[_DROPPED] += n

    def taken(self, n: int) -> None:
        """``n`` cycles published (for the writer's diagnostics)."""
        self.header[_PUBLISHED] += n

    # ------------------------------------------------------------ both

    def unlink(self) -> None:
        """Remove the file (the mappings stay): once the reader has attached."""
        if self.owner:
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass

    def release(self) -> None:
        """Drop this process's view; the writer's also removes the file."""
        del self.header, self.stamps, self.rows
        self.memory.close()
        if self.owner and self.fd is not None:
            os.close(self.fd)
            self.fd = None
        self.unlink()
