"""What the compiled supervisor allocates per sample (test_kernel_allocations.py runs it).

numba's runtime counts its allocations when ``NUMBA_NRT_STATS=1`` is set before numba
starts, so this runs in a process of its own. For each law it builds the rig cycle's
settings block (:class:`RigCycle`, not started), enables, starts a small tanh step
from the reference table, and runs ``kernel.supervise`` n times inside one compiled
call (a call from Python allocates for its arguments; a loop inside does not), for two
n. One JSON line: per law, the allocations of each n and the state at the end.

    NUMBA_NRT_STATS=1 python kernel_allocations_check.py
"""

from __future__ import annotations

import json
import sys

import numpy as np
from numba import njit
from numba.core.runtime import rtsys

from ehydraulic_control.canopen.devices import default_device_file, load_devices
from ehydraulic_control.controller.settings import ControllerSettings, ReferenceSettings
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.cycle import blocks as b
from ehydraulic_control.cycle import kernel
from ehydraulic_control.cycle.rig_cycle import RigCycle

DT = 1e-3


@njit  # not cached: a cached caller keeps the callees it was compiled with
def _samples(S, K, Z, R, t0: float, n: int, out) -> None:
    """n samples from ``t0``, the piston where the last command aimed it (x_d)."""
    x = Z[b.Z_LAST_X]
    for k in range(n):
        kernel.supervise(S, K, Z, R, t0 + k * DT, x, 8e6, 8e6, out)
        x = out[0]


def measure(settings: ControllerSettings) -> dict[str, object]:
    """The allocations of 10 and of 1000 samples of ``settings``' law, RUN on a tanh."""
    cycle = RigCycle(load_devices(default_device_file()), default_rig(), settings, 0.01,
                     16384)
    try:
        blk = cycle.blocks
        S, K, Z, R = (blk[name] for name in ("settings", "counters", "state", "reference"))
        out = np.zeros(4)
        _samples(S, K, Z, R, 0.0, 1, out)  # compiled, and a sample to enable from
        S[b.S_REQUEST] = float(b.R_ENABLE)
        assert kernel.request(S, K, Z, True)
        assert cycle.prepare_run() == ""
        S[b.S_REQUEST] = float(b.R_START)
        assert kernel.request(S, K, Z, True)
        t, made = DT, {}
        for n in (10, 1000):
            before = rtsys.get_allocation_stats().alloc
            _samples(S, K, Z, R, t, n, out)
            made[n] = rtsys.get_allocation_stats().alloc - before
            t += n * DT
        return {"allocations": made, "state": int(K[b.K_STATE]), "cause": int(K[b.K_CAUSE])}
    finally:
        cycle.ring.release()


def main() -> int:
    reference = ReferenceSettings(amplitude=1e-4)
    laws = {"pid": ControllerSettings(structure="pid", delay_samples=1, reference=reference),
            "valve_aware": ControllerSettings(
                structure="cascade", delay_samples=1, sampled_force_loop=True,
                horizon=4, valve_bandwidth_hz=150.0, reference=reference)}
    print(json.dumps({name: measure(s) for name, s in laws.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
