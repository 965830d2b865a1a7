"""The rig cycle's supervisor and law on the model plant, offline and compiled.

:func:`run_samples` is the rig loop without a bus: each sample goes through
:func:`kernel.supervise` (the interlocks, the state machine, the reference table, the
law; the same compiled function the rig's kernel calls) and its current reaches the
plant a period later, as a synchronous RPDO takes the valve at the next SYNC. The plant
is :func:`core.integrator.advance_hold` with ideal sensors. All state lives in the
arrays it is given (the kernel's blocks, the plant's state, the current in force), so
that a long run goes chunk by chunk and a chunk can be run again from a copy
(:mod:`ehydraulic_control.sequence.run`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ehydraulic_control.core.integrator import advance_hold
from ehydraulic_control.cycle.blocks import K_CAUSE, K_STATE
from ehydraulic_control.cycle.kernel import supervise

__all__ = ["OFFLINE_RECORD", "run_samples"]

#: a row of :func:`run_samples`'s record
OFFLINE_RECORD = ("t", "x_d", "x_p", "v_p", "p_b", "p_t", "i_v", "state", "cause")


@njit(cache=True)
def run_samples(S, K, Z, R, y, in_force, t0: float, dt: float, n: int, F_L: float,
                n_sub: int, long_step: float, rig_vec, plant_vec, rec) -> None:
    """``n`` samples from time ``t0`` [s]: supervise the plant's state ``y`` (updated in
    place), record each into ``rec`` (:data:`OFFLINE_RECORD`), then advance the plant one
    period under ``in_force[0]``, the current the previous sample computed [A]."""
    out = np.empty(4)
    for k in range(n):
        t = t0 + k * dt
        i_v = supervise(S, K, Z, R, t, y[0], y[2], y[3], out)
        rec[k, 0] = t
        rec[k, 1] = out[0]
        rec[k, 2] = y[0]
        rec[k, 3] = y[1]
        rec[k, 4] = y[2]
        rec[k, 5] = y[3]
        rec[k, 6] = in_force[0]
        rec[k, 7] = K[K_STATE]
        rec[k, 8] = K[K_CAUSE]
        y[:] = advance_hold(y, t, in_force[0], F_L, dt, n_sub, long_step, rig_vec, plant_vec)
        in_force[0] = i_v
