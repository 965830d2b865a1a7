"""A front that test_rig_cycle.py kills: a RigCycle whose kernel runs in its own process.

    python loop_front_check.py FD_RX FD_TX

The kernel's two socket ends are inherited. Once the loop holds (armed, enabled, the
front beating), one JSON line says the loop's pid and the ring's file; then it waits to
be killed.
"""

from __future__ import annotations

import json
import sys
import time

from ehydraulic_control.canopen.devices import default_device_file, load_devices
from ehydraulic_control.controller.settings import ControllerSettings, InterlockLimits
from ehydraulic_control.controller.timing import TimingSettings
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.cycle import blocks as b
from ehydraulic_control.cycle.rig_cycle import RigCycle


def main() -> None:
    fd_rx, fd_tx = int(sys.argv[1]), int(sys.argv[2])
    settings = ControllerSettings(structure="pid", limits=InterlockLimits(stale_periods=20))
    cycle = RigCycle(load_devices(default_device_file()), default_rig(), settings, 0.01,
                     16384, late_limit=10**9, front_timeout_s=0.2,
                     loop_process=TimingSettings())
    cycle.start(fd_rx, fd_tx)
    cycle.arm(True)
    deadline = time.monotonic() + 10.0
    while cycle.counters["samples"] < 50 and time.monotonic() < deadline:
        time.sleep(0.01)
    ok = cycle.request(b.R_ENABLE)
    print(json.dumps({"enabled": ok, "loop_pid": cycle.native_id,
                      "ring": cycle.ring.path}), flush=True)
    time.sleep(600.0)


if __name__ == "__main__":
    main()
