"""The rig cycle's own process: the kernel and nothing else that takes the interpreter.

The front (``rig_controller``: its nodes, parameters, services, diagnostics and
publishing) starts this process at activation and talks to it only through
shared memory: the blocks of :mod:`cycle.blocks` (settings and requests in,
counters and state out), the reference table it fills, and the cycle ring
(:class:`controller.cycle_ring.CycleRing`) the kernel writes. The child
inherits the memory files and the loop's two sockets by descriptor
(``pass_fds``); one JSON line on its stdin says which, with the period, the
start, the PDO tables and the timing (:class:`controller.timing.TimingSettings`:
SCHED_FIFO, CPUs and mlockall for this process, not the front's DDS threads).
It answers one JSON line on stdout: what the OS granted (the front names it on
/diagnostics), then runs :func:`cycle.kernel.run_cycles` in its main thread
until the front sets ``stop``.

It is started in a session of its own: a Ctrl-C in the terminal reaches the
front, which stops the loop at a cycle boundary (zero and HOLD). If the front
dies, the loop goes on: its front watch trips ``front_action`` (HOLD by
default) after ``front_timeout_s`` without a beat, and it holds there until a
SIGTERM or SIGINT ends it the same way (one thread waits for those signals, as
the main thread is inside the kernel and runs no handler).

    python -m ehydraulic_control.cycle.loop_process   (spawned by RigCycle.start)
"""

from __future__ import annotations

import signal

if __name__ == "__main__":
    # blocked before anything starts a thread (numpy's BLAS starts some at import): a
    # thread with the signals open would take the default action, an exit without the
    # last frames; only the waiting thread takes them (_wait_for_stop)
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM, signal.SIGINT})

import json
import os
import sys
import threading

import numpy as np

from ehydraulic_control.controller.cycle_ring import CycleRing
from ehydraulic_control.controller.timing import Timing, TimingSettings
from ehydraulic_control.cycle import blocks as b
from ehydraulic_control.cycle import kernel

__all__ = ["TABLES", "main"]

#: the tables of run_cycles, in its order (rig_cycle.loop_tables)
TABLES = ("tpdo_ids", "tpdo_lengths", "channels", "valve", "rpdo")


def _wait_for_stop(blocks: dict[str, np.ndarray]) -> None:
    signal.sigwait({signal.SIGTERM, signal.SIGINT})
    # no front sends the valves anything after this one: held, the kernel's last cycle and
    # its exit send set-point 0 with HOLD (a stop by the front leaves that to the bridge)
    blocks["counters"][:, b.K_HELD] = 1
    blocks["bus"][b.B_STOP] = 1


def main() -> int:
    try:
        spec = json.loads(sys.stdin.readline())
    except ValueError as exc:
        print(f"loop_process: no start line on stdin: {exc}", file=sys.stderr)
        return 2
    _, blk = b.mapped_blocks(spec["blocks_fd"], spec["reference_rows"], spec["actuators"])
    rings = [CycleRing.from_fd(fd) for fd in spec["ring_fds"]]
    tables = [np.array(spec["tables"][name], np.float64 if name == "channels" else np.int64)
              for name in TABLES]
    threading.Thread(target=_wait_for_stop, args=(blk,), daemon=True).start()
    timing = Timing(TimingSettings(**(spec["timing"] | {"cpus": tuple(spec["timing"]["cpus"])})))
    timing.prepare_process()
    timing.prepare_thread("loop")
    print(json.dumps({"pid": os.getpid(), "timing": timing.report}), flush=True)
    kernel.run_cycles(spec["fd_rx"], spec["fd_tx"], spec["period_ns"], spec["start_ns"],
                      *(blk[name] for name in b.BLOCKS), *tables,
                      tuple(r.header for r in rings), tuple(r.stamps for r in rings),
                      tuple(r.rows for r in rings))
    return 0


if __name__ == "__main__":
    sys.exit(main())
