"""The rig loop's monitoring, published from a process of its own.

In ``rig_controller`` the loop shares its interpreter with whatever else runs in
the process. Publishing four messages a cycle (a thousand times a second) is
the largest share of that: serialising and handing bytes to DDS holds the
interpreter the loop's thread needs. Here the loop's process only copies each
cycle into a ring in shared memory (:class:`controller.cycle_ring.CycleRing`,
never blocking); a child process, with an rclpy context and a node of its own
(``controller_monitor``), reads the ring at 100 Hz and publishes every cycle
with its sample's stamp on the topics the two nodes would have used:
/ehydraulic/joint_states, /ehydraulic/pressures, /ehydraulic/servovalve_current
and /controller/status (the names as the parent resolved them, remappings
included). When it falls more than the ring's length behind, the oldest cycles
are counted as dropped, not waited for.

The child ends when the parent closes the ring (after it has published what is
left and its subscribers have acknowledged it) or when the parent is gone. It
ignores SIGINT: a Ctrl-C reaches the whole process group, and the child must
outlive the parent's last cycles. It runs at a lower priority (``nice`` +5) so
that the loop's process gets a core first on a busy machine.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from collections.abc import Mapping, Sequence

from ehydraulic_control.controller.cycle_ring import COUNT, NAMES_ID, VALUES, CycleRing

__all__ = ["DEFAULT_MONITOR_MODE", "MONITOR_MODES", "MonitorProcess", "serve"]

MONITOR_MODES = ("process", "thread")  # rig_controller's loop_monitor parameter
DEFAULT_MONITOR_MODE = MONITOR_MODES[0]  # its default
_ATTACHED = 6  # the ring's header word where the child writes its pid once attached
NICE = 5


class MonitorProcess:
    """The parent's side: the ring, the child, and the table of status names."""

    def __init__(self, topics: Mapping[str, str], domain_id: int, namespace: str = "/",
                 capacity: int = 16384, width: int = 64, start_timeout_s: float = 30.0
                 ) -> None:
        """``topics``: the resolved names of ``joints``, ``pressures``, ``current`` and
        ``status``. Waits until the child has mapped the ring (RuntimeError if not)."""
        self.ring = CycleRing.create(capacity, width)
        context = multiprocessing.get_context("spawn")  # a fresh interpreter: no rclpy state
        receiver, self._names = context.Pipe(duplex=False)
        self.process = context.Process(
            target=serve, name="controller_monitor", daemon=True,
            args=(self.ring.path, dict(topics), domain_id, namespace, receiver, os.getpid()))
        self.process.start()
        receiver.close()
        deadline = time.monotonic() + start_timeout_s
        while not self.ring.header[_ATTACHED]:
            if not self.process.is_alive() or time.monotonic() > deadline:
                self.ring.release()
                raise RuntimeError(f"the monitoring process did not start (exit code "
                                   f"{self.process.exitcode})")
            time.sleep(0.01)
        self.ring.unlink()  # both have it mapped: no file is left however we end
        self._ids: dict[tuple[str, ...], int] = {}

    @property
    def handed(self) -> int:
        """The cycles written to the ring (by write, or by a compiled loop's kernel)."""
        return self.ring.written

    def names_id(self, names: tuple[str, ...]) -> int:
        """The id of a row's status ``names``; a new set is told to the child once, before
        its rows (a compiled loop declares its :data:`cycle.kernel.RECORD` first: id 0)."""
        names_id = self._ids.get(names)
        if names_id is None:
            names_id = self._ids[names] = len(self._ids)
            self._names.send((names_id, names))
        return names_id

    def write(self, cycles: Sequence, extra: Mapping[str, float]) -> None:
        """The loop's cycles (``RigLoop.drain``) into the ring, ``extra`` after each
        status (the gains): one write per run of cycles with the same names."""
        k = 0
        while k < len(cycles):
            own = tuple(cycles[k].status)
            end = k + 1
            while end < len(cycles) and tuple(cycles[end].status) == own:
                end += 1
            run = cycles[k:end]
            names_id = self.names_id((*own, *extra))
            tail = tuple(extra.values())
            self.ring.write([c.stamp_ns for c in run],
                            [(c.x_p, c.p_b, c.p_t, c.i_v) for c in run], names_id,
                            [(*c.status.values(), *tail) for c in run])
            k = end

    @property
    def alive(self) -> bool:
        return self.process.is_alive()

    def close(self, timeout_s: float = 5.0) -> None:
        """No more cycles: the child publishes what is left and ends."""
        self.ring.close_writer()
        self.process.join(timeout_s)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(1.0)
        self._names.close()
        self.ring.release()


def serve(path: str, topics: dict[str, str], domain_id: int, namespace: str, names,
          parent_pid: int) -> None:
    """The child: map the ring, publish its cycles until the parent closes it or ends."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        os.nice(NICE)
    except OSError:
        pass
    ring = CycleRing.attach(path)
    ring.header[_ATTACHED] = os.getpid()
    import rclpy
    from rclpy.duration import Duration
    from sensor_msgs.msg import JointState

    from ehydraulic_control.ros.io import CYCLE_HISTORY, JointStateBytes

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id, args=[])
    node = rclpy.create_node("controller_monitor", namespace=namespace, context=context)
    # a burst of one 10 ms hand-over (up to a few hundred cycles) is kept until a slow
    # subscriber has it, as a depth of 10 would not (reliable, keep last)
    publishers = {key: node.create_publisher(JointState, name, CYCLE_HISTORY)
                  for key, name in topics.items()}
    joints = JointStateBytes(("piston",), "position")
    pressures = JointStateBytes(("p_b", "p_t"), "effort")
    current = JointStateBytes(("servovalve",), "effort")
    status: dict[int, JointStateBytes] = {}
    pub_j, pub_p, pub_c, pub_s = (publishers[k].publish for k in
                                  ("joints", "pressures", "current", "status"))
    try:
        while True:
            ending = ring.closed or os.getppid() != parent_pid
            try:
                while names.poll():
                    names_id, each = names.recv()
                    status[names_id] = JointStateBytes(each)
            except (EOFError, OSError):  # the parent is gone
                ending = True
            stamps, rows = ring.read()
            published = 0
            for stamp, row in zip(stamps.tolist(), rows.tolist(), strict=True):
                template = status.get(int(row[NAMES_ID]))
                if template is None:  # names not told: cannot be published
                    ring.lost(1)
                    continue
                pub_j(joints(stamp, row[0:1]))
                pub_p(pressures(stamp, row[1:3]))
                pub_c(current(stamp, row[3:4]))
                pub_s(template(stamp, row[VALUES:VALUES + int(row[COUNT])]))
                published += 1
            ring.taken(published)
            if ending and ring.written == ring.published + ring.dropped:
                break
            time.sleep(0.01)
        for publisher in publishers.values():  # let the recorder have the last ones
            publisher.wait_for_all_acked(Duration(seconds=1.0))
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        ring.release()
