"""The virtual rig's SYNC answer compiled: plant step, valve states, TPDOs; no GIL.

Every SYNC the devices of :class:`ehydraulic_sim.virtual_devices.VirtualDevices`
advance the plant one period with the spool command held since the last SYNC,
apply the valve's last control word (:mod:`ehydraulic_sim.valve_states`), take
the next spool command, and send their TPDOs. :func:`sync_step` and
:func:`answer_frames` are that work on arrays, one implementation for both
ways the devices run:

- over a python-can bus (``virtual``, ``udp_multicast``): canopen calls the
  Python device on each SYNC, which calls them and sends the frames;
- on a ``udp_frames`` bus with ideal sensors: :func:`serve` runs in a thread of
  its own without the interpreter, on sockets of its own, receiving SYNC and
  the set-point RPDO and answering at once, so that the benchmarks measure
  the controller and not its stand-in. canopen keeps SDO, NMT, heartbeats and
  EMCY; what the Python side changes (a fault, a reset, a cable break, NMT
  states, the PDO mappings) it posts in the device block, and the compiled
  side takes it at its next wake (at most ``IDLE_NS`` later).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ehydraulic_control.canopen.frames import (
    DATA_AT,
    FRAME_BYTES,
    put_header,
    raw_count,
    read_field,
    write_field,
)
from ehydraulic_control.core.integrator import integrate_hold, integrate_hold_by_regime
from ehydraulic_control.cycle import libc
from ehydraulic_sim.valve_states import (
    ACTIVE_CODE,
    INIT,
    NONE_RECEIVED,
    STATUS_BY_CODE,
    V_FAULT_CODE,
    V_RECEIVED,
    V_STATE,
    V_WORD,
    spool_command,
    valve_fault,
    valve_sync,
)

__all__ = ["DEVICE_BLOCK", "answer_frames", "new_device_block", "serve", "sync_step"]

#: the device block (int64): flags and counters the two sides share
DEVICE_BLOCK = ("stop", "running", "valve_on", "io_on", "encoder_on", "plant_started",
                "setpoint", "hold", "full_scale", "garbage", "broken", "busy", "syncs",
                "rpdo", "rpdo_wrong_length", "steps", "step", "last_sync_ns",
                "fault_request", "react_now", "reset_valve", "answer_max_ns", "answers")
(D_STOP, D_RUNNING, D_VALVE_ON, D_IO_ON, D_ENCODER_ON, D_PLANT_STARTED, D_SETPOINT, D_HOLD,
 D_FULL_SCALE, D_GARBAGE, D_BROKEN, D_BUSY, D_SYNCS, D_RPDO, D_RPDO_WRONG, D_STEPS, D_STEP,
 D_LAST_SYNC_NS, D_FAULT_REQUEST, D_REACT_NOW, D_RESET_VALVE, D_ANSWER_MAX,
 D_ANSWERS) = range(len(DEVICE_BLOCK))
#: the float block: the spool command, the period, the load, the rated current, the long step
PLANT = ("command", "dt", "F_L", "rated", "long_step")
P_COMMAND, P_DT, P_F_L, P_RATED, P_LONG_STEP = range(len(PLANT))
#: a TPDO table row: COB-ID, length, node (0 valve, 1 io, 2 encoder), first entry, entries
T_COB, T_LENGTH, T_NODE, T_FIRST, T_COUNT = range(5)
#: an entry row: byte offset, size, source (SRC_*, or a channel's index ≥ 0)
E_AT, E_SIZE, E_SOURCE = range(3)
SRC_ZERO, SRC_STATUS, SRC_SPOOL = -1, -2, -3
#: a channel row: role (0 x_p, 1 p_b, 2 p_t), scale, offset, lowest and highest count, live
CH_ROLE, CH_SCALE, CH_OFFSET, CH_LOW, CH_HIGH, CH_LIVE = range(6)
BROKEN_LINE_RAW = -8192  # 0 mA on the simulated module (4 mA = 0, 2048 counts per mA)
GARBAGE_ID = 0x7A5
IO_TPDO_DEFAULT = 0x282  # CiA 401's analogue inputs of node 2 (no TPDO mapped)
IDLE_NS = 5_000_000  # the compiled side's longest sleep: how late it takes a posted event
_POLL_BAD = libc.POLLERR | libc.POLLHUP | libc.POLLNVAL


def new_device_block() -> np.ndarray:
    block = np.zeros(len(DEVICE_BLOCK), np.int64)
    block[D_FULL_SCALE] = 16384
    return block


@njit(nogil=True, cache=True)
def sync_step(v, d, p, y, rig_vec, plant_vec, n_sub: int) -> bool:
    """A SYNC's plant and valve work; False when the devices do not answer it (neither
    the valve OPERATIONAL nor the plant started)."""
    if d[D_VALVE_ON] == 0 and d[D_PLANT_STARTED] == 0:
        return False
    d[D_SYNCS] += 1
    if d[D_PLANT_STARTED] != 0:  # one SYNC period of plant time
        dt = p[P_DT]
        t = d[D_STEP] * dt
        if p[P_LONG_STEP] > 0.0:
            y[:] = integrate_hold_by_regime(y, t, p[P_COMMAND], p[P_F_L], dt, n_sub,
                                            p[P_LONG_STEP], rig_vec, plant_vec)
        else:
            y[:] = integrate_hold(y, t, p[P_COMMAND], p[P_F_L], dt, n_sub, rig_vec,
                                  plant_vec)
        d[D_STEP] += 1
        d[D_STEPS] += 1
    if d[D_VALVE_ON] != 0:
        valve_sync(v)
    # the rig rests in its initial state until the valve first drives it: the start
    # sequence's SYNCs (three or more) leave the run's first sample alike
    if v[V_STATE] == ACTIVE_CODE:
        d[D_PLANT_STARTED] = 1
    p[P_COMMAND] = spool_command(v, d[D_SETPOINT], d[D_HOLD], p[P_RATED], d[D_FULL_SCALE])
    return True


@njit(nogil=True, cache=True)
def answer_frames(v, d, p, y, readings, tpdos, entries, channels, out) -> int:
    """The devices' TPDOs of this SYNC into ``out`` (rows of struct can_frame); how many.

    ``readings``: x_p, p_b, p_t as the sensors give them."""
    n = 0
    on = (d[D_VALVE_ON], d[D_IO_ON], d[D_ENCODER_ON], 0)  # the last: an unused row
    spool = round(y[4] / p[P_RATED] * d[D_FULL_SCALE])
    spool = max(-32767, min(32767, spool))
    for r in range(tpdos.shape[0]):
        if on[tpdos[r, T_NODE]] == 0:
            continue
        frame = out[n]
        put_header(frame, tpdos[r, T_COB], tpdos[r, T_LENGTH])
        for k in range(tpdos[r, T_FIRST], tpdos[r, T_FIRST] + tpdos[r, T_COUNT]):
            source = entries[k, E_SOURCE]
            value = 0
            if source == SRC_STATUS:
                value = STATUS_BY_CODE[v[V_STATE]]
            elif source == SRC_SPOOL:
                value = spool
            elif source >= 0:
                c = channels[source]
                reading = readings[int(c[CH_ROLE])]
                broken = False
                if c[CH_LIVE] != 0.0:
                    broken = (d[D_BROKEN] >> source) & 1 == 1 or reading != reading
                value = BROKEN_LINE_RAW if broken else raw_count(
                    reading, c[CH_OFFSET], c[CH_SCALE], int(c[CH_LOW]), int(c[CH_HIGH]))
            write_field(frame, DATA_AT + entries[k, E_AT], entries[k, E_SIZE], value)
        n += 1
    if d[D_GARBAGE] != 0:  # an unknown id, and the module's TPDO one byte long
        put_header(out[n], GARBAGE_ID, 4)
        out[n, DATA_AT] = 0xDE
        out[n, DATA_AT + 1] = 0xAD
        out[n, DATA_AT + 2] = 0xBE
        out[n, DATA_AT + 3] = 0xEF
        n += 1
        cob = IO_TPDO_DEFAULT
        for r in range(tpdos.shape[0]):
            if tpdos[r, T_NODE] == 1:
                cob = tpdos[r, T_COB]
                break
        put_header(out[n], cob, 1)
        out[n, DATA_AT] = 1
        n += 1
    return n


@njit(nogil=True, cache=True)
def receive_rpdo(v, d, frame, rpdo) -> None:
    """The set-point RPDO (``rpdo``: id, length, word at/size, set-point at/size; a size 0:
    not mapped): applied at the next SYNC."""
    if frame[4] != rpdo[1]:
        d[D_RPDO_WRONG] += 1
        return
    d[D_RPDO] += 1
    if rpdo[3] > 0:
        v[V_RECEIVED] = read_field(frame, DATA_AT + rpdo[2], rpdo[3], 0)
    if rpdo[5] > 0:
        d[D_SETPOINT] = read_field(frame, DATA_AT + rpdo[4], rpdo[5], 1)


@njit(nogil=True, cache=True)
def apply_events(v, d, p) -> None:
    """What the Python side posted: a valve reset (as after power-up), a fault, and the
    end of its reaction without a SYNC (none comes)."""
    if d[D_RESET_VALVE] != 0:
        d[D_RESET_VALVE] = 0
        v[V_STATE] = INIT
        v[V_WORD] = 0
        v[V_RECEIVED] = NONE_RECEIVED
        v[V_FAULT_CODE] = 0
        d[D_SETPOINT] = 0
        p[P_COMMAND] = 0.0
    if d[D_FAULT_REQUEST] != 0:
        valve_fault(v, d[D_FAULT_REQUEST])
        d[D_FAULT_REQUEST] = 0
        if d[D_REACT_NOW] != 0:
            d[D_REACT_NOW] = 0
            valve_sync(v)
            p[P_COMMAND] = spool_command(v, d[D_SETPOINT], d[D_HOLD], p[P_RATED],
                                         d[D_FULL_SCALE])


def warm_up(sim) -> None:
    """Compile (or load) the SYNC work before the first SYNC: on scratch arrays, the
    simulator's own vectors (its state untouched)."""
    rig_vec, plant_vec, n_sub, long_step = sim.kernel_settings()
    v, d, p = np.zeros(5, np.int64), new_device_block(), np.zeros(len(PLANT))
    p[P_DT], p[P_RATED], p[P_LONG_STEP] = sim.dt, 1.0, long_step
    d[D_PLANT_STARTED] = 1
    y = sim.state.copy()
    sync_step(v, d, p, y, rig_vec, plant_vec, n_sub)
    tpdos, entries = np.zeros((1, 5), np.int64), np.zeros((1, 3), np.int64)
    frames = np.zeros((3, FRAME_BYTES), np.uint8)
    answer_frames(v, d, p, y, np.zeros(3), tpdos, entries, np.zeros((1, 6)), frames)
    receive_rpdo(v, d, frames[0], np.zeros(6, np.int64))
    apply_events(v, d, p)


@njit(nogil=True, cache=True)
def _now(ts) -> int:
    libc.clock_gettime(libc.CLOCK_MONOTONIC, ts.ctypes)
    return ts[0] * 1_000_000_000 + ts[1]


@njit(nogil=True, cache=True)
def serve(fd_rx: int, fd_tx: int, v, d, p, y, rig_vec, plant_vec, n_sub: int, tpdos,
          entries, channels, rpdo) -> int:
    """Answer SYNCs and take set-points until ``stop`` (module docstring); SYNCs answered.

    Ideal sensors: the readings are the plant's own x_p, p_b, p_t."""
    ts = np.zeros(2, np.int64)
    poll = np.zeros(2, np.int32)
    poll_ts = np.zeros(2, np.int64)
    poll_ts[1] = IDLE_NS
    rx = np.zeros(64, np.uint8)
    out = np.zeros((tpdos.shape[0] + 2, FRAME_BYTES), np.uint8)
    readings = np.zeros(3)
    poll[0] = fd_rx
    d[D_RUNNING] = 1
    answered = 0
    while d[D_STOP] == 0:
        poll[1] = libc.POLLIN
        ready = libc.ppoll(poll.ctypes, 1, poll_ts.ctypes, 0)
        if ready > 0 and (poll[1] >> 16) & _POLL_BAD:
            break
        apply_events(v, d, p)
        if ready <= 0:
            continue
        while True:
            got = libc.recv(fd_rx, rx.ctypes, 64, libc.MSG_DONTWAIT)
            if got < 0:
                break
            if got != FRAME_BYTES:
                continue
            cid = read_field(rx, 0, 4, 0)
            if cid == 0x080:
                start = _now(ts)
                d[D_LAST_SYNC_NS] = start
                if d[D_BUSY] != 0 or not sync_step(v, d, p, y, rig_vec, plant_vec, n_sub):
                    continue
                readings[0] = y[0]
                readings[1] = y[2]
                readings[2] = y[3]
                n = answer_frames(v, d, p, y, readings, tpdos, entries, channels, out)
                for k in range(n):
                    libc.send(fd_tx, out[k].ctypes, FRAME_BYTES, libc.MSG_DONTWAIT)
                took = _now(ts) - start
                if took > d[D_ANSWER_MAX]:
                    d[D_ANSWER_MAX] = took
                answered += 1
                d[D_ANSWERS] = answered
            elif cid == rpdo[0] and d[D_VALVE_ON] != 0 and d[D_BUSY] == 0:
                receive_rpdo(v, d, rx, rpdo)
    d[D_RUNNING] = 0
    return answered
