"""The rig cycle compiled: SYNC, sample, supervisor, law, set-point, record; no GIL.

:func:`run_cycles` is one call that runs for as long as the rig runs, in a
thread of its own that never takes the interpreter (``nogil``; every call
inside is compiled or libc's, :mod:`cycle.libc`). Each period it

1. waits for the absolute deadline (``ppoll``, receiving meanwhile), takes a
   new settings block and runs the pending request at the boundary
   (:mod:`cycle.blocks`), and sends SYNC;
2. receives frames until the next deadline (``ppoll``): an input device's TPDO
   is decoded through the device file's layout (:mod:`canopen.frames`); once
   every input device has sent its TPDO of a SYNC the sample is complete and
   :func:`supervise` runs at once: interlocks, state machine, reference, the
   law; the set-point RPDO goes out and the cycle's record goes into the ring.

The sample answers the oldest SYNC still owed (the devices answer in order, as
:class:`canopen.master.CanBridge` counts them) and is stamped on the grid; one
``LOST_AFTER`` SYNCs overdue is counted lost.
A sample answered after the next SYNC went out is ``late`` (its set-point is
applied a SYNC later); ``late_limit`` in a row trip the supervisor (overrun)
and send zero and HOLD until a reset. No sample for ``stale_periods`` SYNCs
trips with zero current; a frame of a loop id with the wrong length is counted
and is no sample; a socket error or a closed socket is counted (``bus_down``)
and trips with zero and HOLD.

:func:`supervise` is the per-sample work of
:meth:`controller.supervisor.ControllerCore.step` for the PID family (the law
is :func:`core.laws.pid_current`, the same compiled function), so that a test
holds the two to the same states, trips and currents.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ehydraulic_control.canopen.frames import (
    DATA_AT,
    FRAME_BYTES,
    put_header,
    read_field,
    write_field,
)
from ehydraulic_control.core.estimation import ESTIMATE, estimate_velocity
from ehydraulic_control.core.laws import pid_current
from ehydraulic_control.core.limits import saturate
from ehydraulic_control.core.model import P_R, P_S
from ehydraulic_control.core.sample_rate import Q_K_I, Q_K_O, Q_K_P, Q_K_V, sampled_law_step
from ehydraulic_control.cycle import libc
from ehydraulic_control.cycle.blocks import (
    B_BUS_DOWN,
    B_EXIT,
    B_FRONT_BEAT,
    B_FRONT_LOST,
    B_LATE,
    B_LATE_ROW,
    B_LATENCY_MAX,
    B_LOST,
    B_MISSING,
    B_RUNNING,
    B_SAMPLES,
    B_SEND_ERRORS,
    B_START_NS,
    B_STOP,
    B_SYNCS,
    B_UNKNOWN,
    B_WORK_NS,
    B_WRONG_LENGTH,
    K_ACTION,
    K_CAUSE,
    K_CLAMPED,
    K_COMMANDS,
    K_HELD,
    K_INVALID,
    K_REF_WRITTEN,
    K_REQUEST_DONE,
    K_REQUEST_RESULT,
    K_RUN_INDEX,
    K_SETTINGS_SEQ,
    K_SPOOL,
    K_STATE,
    K_STATUS_WORD,
    K_TORN,
    LAW_SAMPLED,
    R_DISABLE,
    R_ENABLE,
    R_HOLD,
    R_RESET,
    R_START,
    R_TRIP,
    REF_HOLD,
    REF_TABLE,
    S_A_B,
    S_A_T,
    S_AFF,
    S_ANTI_WINDUP,
    S_ARMED,
    S_D,
    S_DP,
    S_DP_ALPHA,
    S_DT,
    S_ESTIMATOR,
    S_F_L,
    S_FF,
    S_FRONT_ACTION,
    S_FRONT_TIMEOUT,
    S_FULL_SCALE,
    S_I,
    S_I_OFF,
    S_I_RATED,
    S_INPUT_ACTION,
    S_LATE_LIMIT,
    S_LAW,
    S_LAW_EPOCH,
    S_LAW_Q,
    S_P,
    S_P_ACTION,
    S_P_MAX,
    S_P_MIN,
    S_PLANT,
    S_POS_ACTION,
    S_POS_MAX,
    S_POS_MIN,
    S_REQUEST,
    S_REQUEST_ARG,
    S_REQUEST_CAUSE,
    S_REQUEST_SEQ,
    S_RIG,
    S_SAT_ACTION,
    S_SAT_MAX,
    S_SEQ,
    S_STALE_ACTION,
    S_STALE_PERIODS,
    S_TAU,
    S_TRACK_ACTION,
    S_TRACK_MAX,
    S_TRACKING_TIME,
    S_V_OMEGA,
    S_V_TAU,
    S_VALVE_RATED,
    S_WEIGHTS,
    Z_D_TERM,
    Z_DP_TERM,
    Z_E_PREV,
    Z_ESTIMATE,
    Z_F_PREV,
    Z_HAVE_X,
    Z_HOLD_X,
    Z_INTEGRAL,
    Z_LAST_F,
    Z_LAST_T,
    Z_LAST_V,
    Z_LAST_X,
    Z_LAW,
    Z_LAW_EPOCH,
    Z_REF_MODE,
    Z_RUN_T0,
    Z_SAT_SINCE,
)

__all__ = ["RECORD", "run_cycles", "supervise"]

DISABLED, HOLD, RUN, FAULT = 0, 1, 2, 3  # controller.supervisor.STATES
# controller.supervisor.CAUSE_CODES
POSITION, PRESSURE, TRACKING, SATURATION, STALE, BAD_INPUT, EXTERNAL, OVERRUN = \
    1, 2, 3, 5, 6, 7, 8, 9
HOLD_ACTION, DISABLE_ACTION = 0, 1  # blocks.ACTION_CODES
#: a sample this many SYNCs overdue is counted lost. Until then a sample answers the
#: oldest SYNC still owed, as the devices answer in order: a late sample keeps its own
#: stamp and reference row (taking it for the newer SYNC put the reference a period off).
#: So is the oldest owed sample once this many periods in a row each brought a sample but
#: ended one behind: a device that skipped one SYNC (a lost frame, a busy device) answers
#: the next ones on time, and without this every later sample would count late and be
#: stamped a period early, until late_limit trips overrun
LOST_AFTER = 4
CW_ACTIVE, CW_HOLD = 0x7, 0x3  # canopen.devices: D H M, D H
#: a ring row's status values, after the fixed x_p p_b p_t i_v (controller.cycle_ring)
#: (x_p and i_v again, so that a status carries them as ControllerCore's does; the gains
#: the cycle ran with, so that a live change shows at the cycle that took it)
RECORD = ("x_d", "dx_d", "e", "i_unsat", "state", "cause", "late", "latency_us", "answer_us",
          "x_p", "i_v", "pid.p", "pid.i", "pid.d", "pid.ff", "k_o", "k_p", "k_v", "k_i", "v_p")
_RECORDED = float(len(RECORD))
_NAMES_ID, _COUNT, _VALUES = 4, 5, 6  # controller.cycle_ring's columns
_WRITTEN = 0  # controller.cycle_ring's header: rows written
_POLL_MASK_BAD = libc.POLLERR | libc.POLLHUP | libc.POLLNVAL
# channel table columns (cycle.rig_cycle.channel_table)
C_TPDO, C_AT, C_SIZE, C_SIGNED, C_SCALE, C_OFFSET, C_LOW, C_HIGH, C_LIVE_LO, C_LIVE_HI, \
    C_HAS_LIVE, C_ROLE, C_ACTUATOR = range(13)


@njit(nogil=True, cache=True)
def _trip(K, Z, action: int, cause: int) -> None:
    """ControllerCore.trip: the first cause latches; a hold action holds the last x."""
    if K[K_STATE] == FAULT:
        return
    K[K_CAUSE] = cause
    K[K_ACTION] = action
    if action == HOLD_ACTION and Z[Z_HAVE_X] != 0.0:
        Z[Z_HOLD_X] = Z[Z_LAST_X]
        Z[Z_REF_MODE] = REF_HOLD
    K[K_STATE] = FAULT


@njit(nogil=True, cache=True)
def _reset_law(Z) -> None:
    """The law afresh (its ``reset``, or a new law): the PID's state and the sampled law's."""
    Z[Z_INTEGRAL] = 0.0
    Z[Z_D_TERM] = 0.0
    Z[Z_E_PREV] = np.nan
    Z[Z_DP_TERM] = 0.0
    Z[Z_F_PREV] = np.nan
    Z[Z_LAW:] = 0.0


@njit(nogil=True, cache=True)
def _enter_hold(K, Z) -> None:
    Z[Z_HOLD_X] = Z[Z_LAST_X]
    Z[Z_REF_MODE] = REF_HOLD
    _reset_law(Z)
    K[K_STATE] = HOLD


@njit(nogil=True, cache=True)
def request(S, K, Z, fresh: bool) -> int:
    """Run the request of settings ``S`` (a new ``request_seq``); 1 done, 0 refused.

    ``fresh``: the last sample is within ``stale_periods`` (enable needs it)."""
    code = int(S[S_REQUEST])
    state = K[K_STATE]
    if code == R_ENABLE:
        if state != DISABLED or Z[Z_HAVE_X] == 0.0 or not fresh:
            return 0
        _enter_hold(K, Z)
    elif code == R_START:
        if state != HOLD or K[K_REF_WRITTEN] < 1:
            return 0
        K[K_RUN_INDEX] = 0
        Z[Z_RUN_T0] = Z[Z_LAST_T]
        Z[Z_REF_MODE] = REF_TABLE
        K[K_STATE] = RUN
    elif code == R_HOLD:
        if state != HOLD and state != RUN:
            return 0
        _enter_hold(K, Z)
    elif code == R_DISABLE:
        if state == FAULT:
            return 0
        K[K_STATE] = DISABLED
    elif code == R_RESET:
        if state != FAULT:
            return 0
        K[K_STATE] = DISABLED
        K[K_CAUSE] = 0
        K[K_ACTION] = 0
        K[K_HELD] = 0
        Z[Z_SAT_SINCE] = np.nan
    elif code == R_TRIP:
        _trip(K, Z, int(S[S_REQUEST_ARG]), int(S[S_REQUEST_CAUSE]))
    else:
        return 0
    return 1


@njit(nogil=True, cache=True)
def supervise(S, K, Z, R, t: float, x_p: float, p_b: float, p_t: float,
              out: np.ndarray) -> float:
    """One sample through the supervisor and the law (ControllerCore.step); the current.

    The law is the PID family (:func:`core.laws.pid_current`) or the sampled law
    (:func:`core.sample_rate.sampled_law_step`: near-IO, cascade, valve-aware), the
    same compiled functions ControllerCore's laws call. ``out`` gets x_d, ẋ_d, e
    and the unsaturated current (:data:`RECORD`'s first four).
    """
    if S[S_LAW_EPOCH] != Z[Z_LAW_EPOCH]:  # a new law (ControllerCore.apply): afresh
        _reset_law(Z)
        Z[Z_LAW_EPOCH] = S[S_LAW_EPOCH]
    rig = S[S_RIG:S_PLANT]
    v = estimate_velocity(Z[Z_ESTIMATE:Z_ESTIMATE + len(ESTIMATE)], S[S_ESTIMATOR] != 0.0,
                          S[S_V_TAU], S[S_V_OMEGA], t, x_p, p_b, p_t, S[S_F_L], rig)
    Z[Z_LAST_V] = v
    F_p = S[S_A_B] * p_b - S[S_A_T] * p_t
    Z[Z_LAST_X] = x_p
    Z[Z_LAST_T] = t
    Z[Z_LAST_F] = F_p
    Z[Z_HAVE_X] = 1.0
    if K[K_STATE] == HOLD or K[K_STATE] == RUN:
        if not S[S_POS_MIN] <= x_p <= S[S_POS_MAX]:
            _trip(K, Z, int(S[S_POS_ACTION]), POSITION)
        if not S[S_P_MIN] <= p_b <= S[S_P_MAX]:
            _trip(K, Z, int(S[S_P_ACTION]), PRESSURE)
        if not S[S_P_MIN] <= p_t <= S[S_P_MAX]:
            _trip(K, Z, int(S[S_P_ACTION]), PRESSURE)
    state = K[K_STATE]
    x_d, dx_d, ddx_d, dddx_d = x_p, 0.0, 0.0, 0.0
    i_law, u = 0.0, 0.0
    driven = False
    if state == HOLD or state == RUN or (state == FAULT and K[K_ACTION] == HOLD_ACTION):
        if Z[Z_REF_MODE] == REF_TABLE:
            # the row of this sample's time: (m + 1) periods after the start's sample
            m = max(0, round((t - Z[Z_RUN_T0]) / S[S_DT]) - 1)
            rows = R.shape[0]
            if m >= K[K_REF_WRITTEN] or m < K[K_REF_WRITTEN] - rows:
                # the front stopped filling the reference (or fell a table behind): hold
                _trip(K, Z, HOLD_ACTION, EXTERNAL)
                x_d, dx_d, ddx_d = Z[Z_HOLD_X], 0.0, 0.0
            else:
                row = m % rows
                x_d, dx_d, ddx_d, dddx_d = R[row, 0], R[row, 1], R[row, 2], R[row, 3]
            K[K_RUN_INDEX] = m + 1
        else:
            x_d = Z[Z_HOLD_X]
        if K[K_STATE] == RUN and abs(x_p - x_d) > S[S_TRACK_MAX]:
            _trip(K, Z, int(S[S_TRACK_ACTION]), TRACKING)
            if K[K_ACTION] == HOLD_ACTION:
                x_d, dx_d, ddx_d, dddx_d = Z[Z_HOLD_X], 0.0, 0.0, 0.0
        if S[S_LAW] == LAW_SAMPLED:
            law = np.empty(6)  # i_v, ī_v, w, F_p,d, Ḟ_p,d, sign
            sampled_law_step(S[S_LAW_Q:S_RIG], Z[Z_LAW:], rig, S[S_PLANT:S_WEIGHTS],
                             S[S_WEIGHTS:], x_d, dx_d, ddx_d, dddx_d, x_p, v, p_b, p_t,
                             rig[P_S], rig[P_R], law)
            i_law, u = law[0], law[1]
        else:
            e = x_d - x_p
            i_law, u, Z[Z_INTEGRAL], Z[Z_D_TERM], Z[Z_DP_TERM] = pid_current(
                e, Z[Z_E_PREV], dx_d, Z[Z_INTEGRAL], Z[Z_D_TERM], S[S_P], S[S_I], S[S_D],
                S[S_FF], S[S_TAU], S[S_DT], S[S_I_OFF], S[S_I_RATED], int(S[S_ANTI_WINDUP]),
                S[S_TRACKING_TIME], ddx_d, S[S_AFF], F_p, Z[Z_F_PREV], Z[Z_DP_TERM], S[S_DP],
                S[S_DP_ALPHA])
            Z[Z_E_PREV] = e
            Z[Z_F_PREV] = F_p
        driven = True
        if abs(u) >= S[S_I_RATED]:
            if Z[Z_SAT_SINCE] != Z[Z_SAT_SINCE]:
                Z[Z_SAT_SINCE] = t
            elif t - Z[Z_SAT_SINCE] > S[S_SAT_MAX]:
                _trip(K, Z, int(S[S_SAT_ACTION]), SATURATION)
        else:
            Z[Z_SAT_SINCE] = np.nan
    if K[K_STATE] == FAULT and K[K_ACTION] == DISABLE_ACTION:
        driven = False
    out[0] = x_d
    out[1] = dx_d
    out[2] = x_p - x_d
    out[3] = u if driven else 0.0
    return saturate(i_law, S[S_I_RATED]) if driven else 0.0


@njit(nogil=True, cache=True)
def bad_input(S, K, Z) -> float:
    """ControllerCore.bad_input: trip unless DISABLED or FAULT; zero current."""
    if K[K_STATE] != DISABLED and K[K_STATE] != FAULT:
        _trip(K, Z, int(S[S_INPUT_ACTION]), BAD_INPUT)
    return 0.0


@njit(nogil=True, cache=True)
def _now(ts) -> int:
    libc.clock_gettime(libc.CLOCK_MONOTONIC, ts.ctypes)
    return ts[0] * 1_000_000_000 + ts[1]


@njit(nogil=True, cache=True)
def _send(fd: int, frame, B) -> bool:
    if libc.send(fd, frame.ctypes, FRAME_BYTES, libc.MSG_DONTWAIT) != FRAME_BYTES:
        B[B_SEND_ERRORS] += 1
        return False
    return True


@njit(nogil=True, cache=True)
def _setpoint(S, K, frame, rpdo, i_v: float, word: int) -> None:
    """The set-point RPDO of ``i_v`` [A] (canopen.devices.current_to_setpoint) and ``word``."""
    full = S[S_FULL_SCALE]
    if i_v != i_v:
        counts = 0
        K[K_CLAMPED] += 1
    else:
        counts = round(i_v / S[S_VALVE_RATED] * full)
        if counts > full:
            counts = full
            K[K_CLAMPED] += 1
        elif counts < -full:
            counts = -full
            K[K_CLAMPED] += 1
    put_header(frame, rpdo[0], rpdo[1])
    write_field(frame, DATA_AT + rpdo[2], rpdo[3], word)
    write_field(frame, DATA_AT + rpdo[4], rpdo[5], int(counts))


@njit(nogil=True, cache=True)
def _record(ring_header, ring_stamps, ring_rows, stamp: int, x_p: float, p_b: float,
            p_t: float, i_v: float, out, state: int, cause: int, late: int,
            latency_ns: int, answer_ns: int, A, v_p: float) -> None:
    cap = ring_stamps.shape[0]
    w = ring_header[_WRITTEN]
    k = w % cap
    ring_stamps[k] = stamp
    ring_rows[k, 0] = x_p
    ring_rows[k, 1] = p_b
    ring_rows[k, 2] = p_t
    ring_rows[k, 3] = i_v
    ring_rows[k, _NAMES_ID] = 0.0
    ring_rows[k, _COUNT] = _RECORDED
    ring_rows[k, _VALUES] = out[0]
    ring_rows[k, _VALUES + 1] = out[1]
    ring_rows[k, _VALUES + 2] = out[2]
    ring_rows[k, _VALUES + 3] = out[3]
    ring_rows[k, _VALUES + 4] = state
    ring_rows[k, _VALUES + 5] = cause
    ring_rows[k, _VALUES + 6] = late
    ring_rows[k, _VALUES + 7] = latency_ns * 1e-3
    ring_rows[k, _VALUES + 8] = answer_ns * 1e-3
    ring_rows[k, _VALUES + 9] = x_p
    ring_rows[k, _VALUES + 10] = i_v
    ring_rows[k, _VALUES + 11] = A[S_P]
    ring_rows[k, _VALUES + 12] = A[S_I]
    ring_rows[k, _VALUES + 13] = A[S_D]
    ring_rows[k, _VALUES + 14] = A[S_FF]
    ring_rows[k, _VALUES + 15] = A[S_LAW_Q + Q_K_O]
    ring_rows[k, _VALUES + 16] = A[S_LAW_Q + Q_K_P]
    ring_rows[k, _VALUES + 17] = A[S_LAW_Q + Q_K_V]
    ring_rows[k, _VALUES + 18] = A[S_LAW_Q + Q_K_I]
    ring_rows[k, _VALUES + 19] = v_p


@njit(nogil=True, cache=True)
def _take_settings(S, A, local, K) -> bool:
    """Copy the settings block ``S`` into ``A`` if it changed and was not torn."""
    seq = S[S_SEQ]
    if seq == A[S_SEQ] or int(seq) % 2 == 1:
        return False
    libc.memcpy(local.ctypes, S.ctypes, S.shape[0] * 8)  # also the compiler's barrier
    if local[S_SEQ] != seq or S[S_SEQ] != seq:
        K[K_TORN] += 1  # written meanwhile: taken at a later boundary
        return False
    A[:] = local
    K[K_SETTINGS_SEQ] = int(seq)
    return True


@njit(nogil=True, cache=True)
def run_cycles(fd_rx: int, fd_tx: int, period_ns: int, start_ns: int, B, S, K, Z, R,
               tpdo_ids, tpdo_lengths, channels, valve, rpdo, ring_headers, ring_stamps,
               ring_rows) -> int:
    """The loop (module docstring) until ``B[stop]``; returns the SYNCs sent.

    ``B``: the bus's counters; ``S``, ``K``, ``Z``, ``R``: the settings, counters,
    state and reference of each actuator (the first axis, :mod:`cycle.blocks`);
    ``tpdo_ids``/``tpdo_lengths``: the input devices' TPDOs; ``channels``: one
    row per measured channel (the C_* columns, its actuator among them); ``valve``:
    per actuator its valve's status TPDO (id, length, status word at/size, actual
    spool at/size); ``rpdo``: per actuator its set-point RPDO (id, length, control
    word at/size, set-point at/size); the ring's header, stamps and rows: a tuple of
    one each per actuator. ``start_ns``: the epoch stamp of the first SYNC (the grid
    the samples are stamped on). Every actuator runs on every sample of the bus.
    """
    n_act = S.shape[0]
    ts = np.zeros(2, np.int64)
    poll = np.zeros(2, np.int32)  # struct pollfd: fd, events | revents << 16
    poll_ts = np.zeros(2, np.int64)
    frame = np.zeros(FRAME_BYTES, np.uint8)
    rx = np.zeros(64, np.uint8)
    sync = np.zeros(FRAME_BYTES, np.uint8)
    put_header(sync, 0x080, 0)
    A = np.zeros(S.shape)  # the settings in force
    local = np.zeros(S.shape[1])
    n_tpdo = tpdo_ids.shape[0]
    counts = np.zeros(n_tpdo, np.int64)
    raw = np.zeros(channels.shape[0], np.int64)
    out = np.zeros(4)
    values = np.zeros((n_act, 3))
    emitted = 0  # complete TPDO sets so far
    owed = 0  # SYNCs sent while armed whose sample has not come
    quiet = 0  # boundaries in a row without the last SYNC's sample
    behind = 0  # boundaries in a row that had a sample but still owed one (LOST_AFTER)
    came = 0  # samples in this period
    armed = False  # some actuator's valve is ACTIVE: the bus's samples are passed on
    front_seen = B[B_FRONT_BEAT]
    front_since = 0
    for a in range(n_act):
        _take_settings(S[a], A[a], local, K[a])
        A[a, S_REQUEST_SEQ] = S[a, S_REQUEST_SEQ]  # requests from before the start do not run
        K[a, K_REQUEST_DONE] = int(A[a, S_REQUEST_SEQ])
    B[B_START_NS] = start_ns
    B[B_RUNNING] = 1
    poll[0] = fd_rx
    poll[1] = libc.POLLIN
    deadline = _now(ts)
    syncs = 0
    sync_sent = 0  # when the last SYNC went out [ns]: a sample's answer time runs from it
    bus_ok = True
    while B[B_STOP] == 0:
        # ---- the boundary: wait for the deadline, receiving meanwhile
        deadline += period_ns
        while True:
            now = _now(ts)
            left = deadline - now
            if left <= 0:
                break
            poll_ts[0] = left // 1_000_000_000
            poll_ts[1] = left % 1_000_000_000
            poll[1] = libc.POLLIN
            ready = libc.ppoll(poll.ctypes, 1, poll_ts.ctypes, 0)
            revents = poll[1] >> 16
            if ready > 0 and revents & _POLL_MASK_BAD:
                bus_ok = False
                break
            if ready <= 0:
                continue
            while True:  # every frame that is there
                got = libc.recv(fd_rx, rx.ctypes, 64, libc.MSG_DONTWAIT)
                if got < 0:
                    break
                if got != FRAME_BYTES:
                    B[B_UNKNOWN] += 1
                    continue
                cid = read_field(rx, 0, 4, 0)
                length = rx[4]
                status = -1
                for a in range(n_act):
                    if cid == valve[a, 0]:
                        status = a
                if status >= 0:
                    if length == valve[status, 1]:
                        K[status, K_STATUS_WORD] = read_field(
                            rx, DATA_AT + valve[status, 2], valve[status, 3], 0)
                        K[status, K_SPOOL] = read_field(
                            rx, DATA_AT + valve[status, 4], valve[status, 5], 1)
                    else:
                        B[B_WRONG_LENGTH] += 1
                    continue
                which = -1
                for j in range(n_tpdo):
                    if cid == tpdo_ids[j]:
                        which = j
                if which < 0:
                    continue  # SYNC, RPDO, heartbeats, SDO: the front's or our own
                if length != tpdo_lengths[which]:
                    B[B_WRONG_LENGTH] += 1  # no sample: counted, missing
                    continue
                for c in range(channels.shape[0]):
                    if channels[c, C_TPDO] == which:
                        raw[c] = read_field(rx, DATA_AT + int(channels[c, C_AT]),
                                            int(channels[c, C_SIZE]),
                                            int(channels[c, C_SIGNED]))
                counts[which] += 1
                complete = counts[0]
                for j in range(1, n_tpdo):
                    complete = min(complete, counts[j])
                if complete <= emitted:
                    continue  # another device's TPDO of this SYNC is on its way
                emitted = complete
                if not armed or owed == 0:
                    continue  # no valve ACTIVE, or a SYNC's from before: not passed on
                arrived = _now(ts)
                # ---- a sample: each actuator's supervisor and law, at once
                late = 1 if owed >= 2 else 0  # another SYNC went out after its own
                index = syncs - owed  # the SYNC it answers, counted from the first
                owed -= 1
                quiet = 0
                came += 1
                B[B_SAMPLES] += 1
                stamp = start_ns + index * period_ns
                t = (stamp - start_ns) * 1e-9
                if late:
                    B[B_LATE] += 1
                    B[B_LATE_ROW] += 1
                else:
                    B[B_LATE_ROW] = 0
                began = arrived
                for a in range(n_act):
                    Aa, Ka, Za = A[a], K[a], Z[a]
                    if Aa[S_ARMED] == 0.0:
                        continue  # its valve is not ACTIVE
                    valid = True
                    for c in range(channels.shape[0]):
                        if int(channels[c, C_ACTUATOR]) != a:
                            continue
                        r = raw[c]
                        value = channels[c, C_OFFSET] + channels[c, C_SCALE] * r
                        if channels[c, C_HAS_LIVE] != 0.0 and not (
                                channels[c, C_LIVE_LO] <= r <= channels[c, C_LIVE_HI]):
                            valid = False
                        elif not channels[c, C_LOW] <= value <= channels[c, C_HIGH]:
                            valid = False
                        values[a, int(channels[c, C_ROLE])] = value
                    if valid:
                        i_v = supervise(Aa, Ka, Za, R[a], t, values[a, 0], values[a, 1],
                                        values[a, 2], out)
                    else:
                        Ka[K_INVALID] += 1
                        i_v = bad_input(Aa, Ka, Za)
                        out[0] = np.nan
                        out[1] = np.nan
                        out[2] = np.nan
                        out[3] = 0.0
                    if B[B_LATE_ROW] >= Aa[S_LATE_LIMIT] and Ka[K_STATE] != FAULT and \
                            Ka[K_STATE] != DISABLED:
                        _trip(Ka, Za, DISABLE_ACTION, OVERRUN)
                        Ka[K_HELD] = 1
                        i_v = 0.0
                    if Ka[K_HELD] != 0:
                        _setpoint(Aa, Ka, frame, rpdo[a], 0.0, CW_HOLD)
                        sending = _now(ts)
                        _send(fd_tx, frame, B)
                    else:
                        _setpoint(Aa, Ka, frame, rpdo[a], i_v, CW_ACTIVE)
                        sending = _now(ts)
                        if _send(fd_tx, frame, B):
                            Ka[K_COMMANDS] += 1
                    sent = _now(ts)
                    latency = sent - arrived
                    if latency > B[B_LATENCY_MAX]:
                        B[B_LATENCY_MAX] = latency
                    _record(ring_headers[a], ring_stamps[a], ring_rows[a], stamp,
                            values[a, 0], values[a, 1], values[a, 2], i_v, out, Ka[K_STATE],
                            Ka[K_CAUSE], late, latency, arrived - sync_sent, Aa, Za[Z_LAST_V])
                    # the rows first, then the count (an opaque call between them)
                    recorded = _now(ts)
                    ring_headers[a][_WRITTEN] += 1
                    # the cycle's own work, without the OS's: from the sample (or the last
                    # actuator's record) to the set-point frame, and the record
                    # (work_ns: where the kernel's CPU goes)
                    B[B_WORK_NS] += (sending - began) + (recorded - sent)
                    began = _now(ts)
        # ---- the boundary's work: bus, front, settings, request, stale, SYNC
        if not bus_ok:
            B[B_BUS_DOWN] += 1
            for a in range(n_act):
                _trip(K[a], Z[a], DISABLE_ACTION, EXTERNAL)
                K[a, K_HELD] = 1
            break
        if B[B_FRONT_BEAT] != front_seen:
            front_seen = B[B_FRONT_BEAT]
            front_since = 0
        else:
            front_since += 1
            for a in range(n_act):
                if A[a, S_FRONT_TIMEOUT] > 0 and front_since == int(A[a, S_FRONT_TIMEOUT]) \
                        and K[a, K_STATE] != DISABLED:
                    B[B_FRONT_LOST] += 1
                    _trip(K[a], Z[a], int(A[a, S_FRONT_ACTION]), EXTERNAL)
        for a in range(n_act):
            if _take_settings(S[a], A[a], local, K[a]) and \
                    A[a, S_REQUEST_SEQ] != K[a, K_REQUEST_DONE]:
                fresh = quiet <= A[a, S_STALE_PERIODS]
                K[a, K_REQUEST_RESULT] = request(A[a], K[a], Z[a], fresh)
                K[a, K_REQUEST_DONE] = int(A[a, S_REQUEST_SEQ])
        if armed and owed >= 1:
            B[B_MISSING] += 1  # the last SYNC's sample is not complete
            quiet += 1
            behind = behind + 1 if came > 0 else 0
            if owed > LOST_AFTER or behind >= LOST_AFTER:
                owed -= 1  # the oldest is lost: the samples to come answer the later SYNCs
                B[B_LOST] += 1
                behind = 0
            for a in range(n_act):
                if A[a, S_ARMED] != 0.0 and quiet > A[a, S_STALE_PERIODS] and \
                        K[a, K_STATE] != DISABLED and K[a, K_STATE] != FAULT:
                    _trip(K[a], Z[a], int(A[a, S_STALE_ACTION]), STALE)
                    if K[a, K_ACTION] == DISABLE_ACTION:
                        _setpoint(A[a], K[a], frame, rpdo[a], 0.0, CW_ACTIVE)
                        _send(fd_tx, frame, B)
        else:
            behind = 0
        came = 0
        now_armed = False
        for a in range(n_act):
            if A[a, S_ARMED] != 0.0:
                now_armed = True
        if not now_armed or not armed:
            owed = 0  # nothing is owed before a valve is ACTIVE
            quiet = 0
        armed = now_armed
        sync_sent = _now(ts)
        if _send(fd_tx, sync, B):
            syncs += 1
            B[B_SYNCS] = syncs
            if armed:
                owed += 1
        if _now(ts) - deadline > 5 * period_ns:  # far behind (a stall): afresh, no burst
            deadline = _now(ts)
    for a in range(n_act):
        if K[a, K_HELD] != 0 or not bus_ok:
            _setpoint(A[a], K[a], frame, rpdo[a], 0.0, CW_HOLD)
            _send(fd_tx, frame, B)
    B[B_RUNNING] = 0
    B[B_EXIT] = 1
    return syncs
