"""The memory the rig cycle shares with the front: settings in, counters and state out.

Flat arrays, so that the kernel reads and writes them without the interpreter
and a front in another process can map them. Every block but the bus's has the
actuator as its first axis (one row per actuator on the bus, the same layout for
each; :func:`actuator_blocks` gives one actuator's views):

- the **settings block** (float64, :data:`SETTINGS`): gains, limits, actions,
  the valve's scaling, and one request (enable, start, hold, disable, reset,
  trip) with its sequence number. The front writes it whole under a sequence
  lock (:func:`write_settings`): ``seq`` odd while it writes, even once done.
  The kernel copies it at a cycle boundary and takes the copy only when
  ``seq`` was even and the same before and after, so a torn write is never
  applied (it is counted and taken at a later boundary).
- the **bus's counters** (int64, :data:`BUS_COUNTERS`, one set: the SYNCs, the
  samples, the late and lost ones, the frames refused): written by the kernel
  only, except ``stop`` and ``front_beat``, written by the front only.
- an **actuator's counters** (int64, :data:`COUNTERS`: its supervisor's state,
  its requests, its valve's status, its commands): written by the kernel only,
  except ``ref_written``, written by the front only.
- the **kernel state** (float64, :data:`STATE`): the law's and the
  supervisor's floats (the last sample, the hold position, the PID's state, the
  velocity estimate's), then the sampled law's state (:data:`Z_LAW`,
  :data:`sample_rate.LAW_STATE`).

The settings block ends with four regions the sampled law reads (the near-IO,
cascade and valve-aware laws, :func:`sample_rate.sampled_law_step`): its
parameter vector (:data:`S_LAW_Q`), the rig's vector (:data:`S_RIG`), the
nominal plant's (:data:`S_PLANT`) and the horizon's weights (:data:`S_WEIGHTS`).

The reference is the last block, ``reference`` (rows of x, ẋ, ẍ, x⃛): the
front evaluates the reference generator (:mod:`core.reference`, the same
objects as offline) for the samples ahead and advances ``ref_written``; row m is
the reference (m + 1) periods after the start's sample, and the kernel takes the
row of each sample's own time (a missing sample skips its row, as
``ControllerCore`` evaluates the reference at t − t0). A reference that runs dry (the
front stopped filling it) trips HOLD.
"""

from __future__ import annotations

import mmap
import os

import numpy as np

from ehydraulic_control.core.estimation import ESTIMATE
from ehydraulic_control.core.integrator import PLANT_VECTOR_FIELDS
from ehydraulic_control.core.rig import RIG_VECTOR_FIELDS
from ehydraulic_control.core.sample_rate import LAW_PARAMETERS, MAX_DELAY, law_state_size

__all__ = ["ACTION_CODES", "BLOCKS", "BUS_COUNTERS", "COUNTERS", "REQUESTS", "SETTINGS", "STATE",
           "actuator_blocks", "mapped_blocks", "new_blocks", "shared_blocks", "write_settings"]

#: the settings block's fields, in order (their indices are the constants below)
SETTINGS = ("seq", "p", "i", "d", "ff", "tau", "anti_windup", "tracking_time", "aff", "dp",
            "dp_alpha", "i_v_off", "i_rated", "dt", "A_b", "A_t", "position_min",
            "position_max", "position_action", "pressure_min", "pressure_max",
            "pressure_action", "tracking_error_max", "tracking_action", "saturation_time_max",
            "saturation_action", "stale_periods", "stale_action", "input_action",
            "late_limit", "valve_rated", "full_scale", "armed",
            "front_timeout_periods", "front_action", "request_seq", "request", "request_arg",
            "request_cause", "law", "law_epoch", "estimator", "v_tau", "v_omega", "F_L")
(S_SEQ, S_P, S_I, S_D, S_FF, S_TAU, S_ANTI_WINDUP, S_TRACKING_TIME, S_AFF, S_DP, S_DP_ALPHA,
 S_I_OFF, S_I_RATED, S_DT, S_A_B, S_A_T, S_POS_MIN, S_POS_MAX, S_POS_ACTION, S_P_MIN,
 S_P_MAX, S_P_ACTION, S_TRACK_MAX, S_TRACK_ACTION, S_SAT_MAX, S_SAT_ACTION, S_STALE_PERIODS,
 S_STALE_ACTION, S_INPUT_ACTION, S_LATE_LIMIT, S_VALVE_RATED, S_FULL_SCALE, S_ARMED,
 S_FRONT_TIMEOUT, S_FRONT_ACTION, S_REQUEST_SEQ, S_REQUEST, S_REQUEST_ARG,
 S_REQUEST_CAUSE, S_LAW, S_LAW_EPOCH, S_ESTIMATOR, S_V_TAU, S_V_OMEGA,
 S_F_L) = range(len(SETTINGS))
#: the law the kernel runs (``law``): the PID family, or the sampled law
LAW_PID, LAW_SAMPLED = 0.0, 1.0
#: the largest horizon [samples] (sample_rate.check_valve_horizon)
MAX_HORIZON = 50
#: where the sampled law's regions start in the settings block, and its length
S_LAW_Q = len(SETTINGS)
S_RIG = S_LAW_Q + len(LAW_PARAMETERS)
S_PLANT = S_RIG + len(RIG_VECTOR_FIELDS)
S_WEIGHTS = S_PLANT + len(PLANT_VECTOR_FIELDS)
SETTINGS_LENGTH = S_WEIGHTS + MAX_HORIZON

#: the bus's counters (kernel-written, but ``stop`` and ``front_beat``): one set a bus
BUS_COUNTERS = ("stop", "front_beat", "running", "syncs", "samples", "late", "late_in_a_row",
                "missing", "wrong_length", "send_errors", "bus_down", "latency_max_ns",
                "start_ns", "exit", "unknown_frames", "front_lost", "lost", "work_ns")
(B_STOP, B_FRONT_BEAT, B_RUNNING, B_SYNCS, B_SAMPLES, B_LATE, B_LATE_ROW, B_MISSING,
 B_WRONG_LENGTH, B_SEND_ERRORS, B_BUS_DOWN, B_LATENCY_MAX, B_START_NS, B_EXIT, B_UNKNOWN,
 B_FRONT_LOST, B_LOST, B_WORK_NS) = range(len(BUS_COUNTERS))
#: an actuator's counters (kernel-written, but ``ref_written``): one row an actuator
COUNTERS = ("ref_written", "state", "cause", "action", "request_done", "request_result",
            "settings_seq", "torn", "status_word", "spool_actual", "run_index", "commands",
            "clamped", "invalid_samples", "held")
(K_REF_WRITTEN, K_STATE, K_CAUSE, K_ACTION, K_REQUEST_DONE, K_REQUEST_RESULT,
 K_SETTINGS_SEQ, K_TORN, K_STATUS_WORD, K_SPOOL, K_RUN_INDEX, K_COMMANDS, K_CLAMPED,
 K_INVALID, K_HELD) = range(len(COUNTERS))

#: the kernel's floats
STATE = ("have_x", "last_x", "last_t", "last_F", "hold_x", "ref_mode", "sat_since",
         "integral", "d_term", "e_prev", "dp_term", "F_prev", "run_t0", "law_epoch",
         "last_v", *(f"estimate.{name}" for name in ESTIMATE))
(Z_HAVE_X, Z_LAST_X, Z_LAST_T, Z_LAST_F, Z_HOLD_X, Z_REF_MODE, Z_SAT_SINCE, Z_INTEGRAL,
 Z_D_TERM, Z_E_PREV, Z_DP_TERM, Z_F_PREV, Z_RUN_T0, Z_LAW_EPOCH,
 Z_LAST_V) = range(len(STATE) - len(ESTIMATE))
#: the velocity estimate's state (estimation.ESTIMATE), then the sampled law's
Z_ESTIMATE = STATE.index("estimate.v")
Z_LAW = len(STATE)
STATE_LENGTH = Z_LAW + law_state_size(MAX_DELAY)

#: the requests (``request``), the supervisor's commands
REQUESTS = ("none", "enable", "start", "hold", "disable", "reset", "trip")
(R_NONE, R_ENABLE, R_START, R_HOLD, R_DISABLE, R_RESET, R_TRIP) = range(len(REQUESTS))
ACTION_CODES = {"hold": 0, "disable": 1}
REF_HOLD, REF_TABLE = 0.0, 1.0  # Z_REF_MODE: hold Z_HOLD_X, or the reference table


#: each block's dtype and its shape for ``actuators`` and ``rows`` (the reference's)
_LAYOUT = (("bus", np.int64, lambda n, rows: (len(BUS_COUNTERS),)),
           ("settings", np.float64, lambda n, rows: (n, SETTINGS_LENGTH)),
           ("counters", np.int64, lambda n, rows: (n, len(COUNTERS))),
           ("state", np.float64, lambda n, rows: (n, STATE_LENGTH)),
           ("reference", np.float64, lambda n, rows: (n, rows, 4)))


#: the blocks in :func:`kernel.run_cycles`'s order
BLOCKS = tuple(name for name, _, _ in _LAYOUT)


def new_blocks(reference_rows: int = 8192, actuators: int = 1) -> dict[str, np.ndarray]:
    """Fresh blocks in this process's memory: the bus's counters, and per actuator (the
    first axis) its settings, counters, state and reference."""
    if actuators < 1:
        raise ValueError(f"actuators = {actuators}: need at least one")
    out = {name: np.zeros(shape(actuators, reference_rows), dtype)
           for name, dtype, shape in _LAYOUT}
    state = out["state"]
    state[:, Z_SAT_SINCE] = np.nan
    state[:, Z_E_PREV] = state[:, Z_F_PREV] = np.nan
    return out


def actuator_blocks(blocks: dict[str, np.ndarray], a: int) -> dict[str, np.ndarray]:
    """Actuator ``a``'s views of ``blocks`` (its settings, counters, state and reference,
    one axis fewer) beside the bus's counters: what one actuator's front reads and writes."""
    return {"bus": blocks["bus"]} | {name: blocks[name][a] for name in
                                     ("settings", "counters", "state", "reference")}


def _blocks_size(reference_rows: int, actuators: int) -> int:
    return sum(8 * int(np.prod(shape(actuators, reference_rows))) for _, _, shape in _LAYOUT)


def mapped_blocks(fd: int, reference_rows: int,
                  actuators: int = 1) -> tuple[mmap.mmap, dict[str, np.ndarray]]:
    """The blocks in the memory file ``fd`` (:func:`shared_blocks`), as views of its
    mapping: the front and the loop process each map the same one."""
    memory = mmap.mmap(fd, _blocks_size(reference_rows, actuators))
    at, out = 0, {}
    for name, dtype, shape in _LAYOUT:
        out[name] = np.ndarray(shape(actuators, reference_rows), dtype, memory, at)
        at += out[name].nbytes
    return memory, out


def shared_blocks(reference_rows: int = 8192, actuators: int = 1,
                  ) -> tuple[int, mmap.mmap, dict[str, np.ndarray]]:
    """Fresh blocks in an anonymous memory file (``memfd_create``: no path, so nothing is
    left behind however the processes end) that a child inherits by its descriptor; as
    :func:`new_blocks` has them."""
    fd = os.memfd_create("ehydraulic-rig-cycle")
    os.ftruncate(fd, _blocks_size(reference_rows, actuators))  # zeros
    memory, out = mapped_blocks(fd, reference_rows, actuators)
    for name, fresh in new_blocks(1, actuators).items():
        if name != "reference":
            out[name][:] = fresh
    return fd, memory, out


def write_settings(block: np.ndarray, values: np.ndarray) -> None:
    """Write ``values`` (everything but ``seq``) under the sequence lock (module docstring).

    One writer: the front's thread that holds its own lock around this call.
    """
    seq = block[S_SEQ]
    block[S_SEQ] = seq + 1.0  # odd: a write in progress
    block[1:] = values[1:]
    block[S_SEQ] = seq + 2.0
