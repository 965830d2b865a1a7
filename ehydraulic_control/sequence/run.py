"""A test run offline: the program through the rig cycle's supervisor and law, on the
model plant, chunk by chunk (``ehydraulic simulate --test``).

Each chunk's command rows go into the kernel's reference table (as the rig's front fills
it), :func:`cycle.offline.run_samples` runs them compiled, and the chunk's samples feed
the detectors and the captures (:mod:`.detectors`, :mod:`.cycles`); then they are
dropped, but for the cycles recorded in full. A detector that trips with an action that
changes the command (hold, stop, interlock) has its chunk run again from a copy of the
state up to the tripping sample, and the command changes from the next one:

- ``indicate``: named and counted, the run goes on;
- ``hold``: the command blends over :data:`HOLD_BLEND_S` to the level it had at the trip
  and holds it (offline no one resumes: the run ends after :data:`AFTER_S`);
- ``stop``: the command tapers to the test's safe level over its ``taper_time``, along
  the smoothstep (x = (1 − s) x_program + s x_safe), then the run ends;
- ``interlock``: the supervisor trips (zero current, FAULT), as its own limits do.

A trip of the supervisor's own interlocks (its limits, the tracking error) ends the run
at that chunk with the supervisor's cause.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ehydraulic_control.controller.parameters import parameter_values, settings_from_parameters
from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.controller.supervisor import FAULT_CAUSES, STATES
from ehydraulic_control.core.integrator import (
    DEFAULT_MAX_STEP,
    PlantOptions,
    initial_state,
    regime_step_for,
    substeps_for,
)
from ehydraulic_control.core.integrator import true_rig as make_true_rig
from ehydraulic_control.core.reference import septic
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_control.cycle import blocks as b
from ehydraulic_control.cycle import kernel
from ehydraulic_control.cycle.offline import run_samples
from ehydraulic_control.cycle.rig_cycle import kernel_problem, pack_law, settings_fields
from ehydraulic_control.sequence.cycles import (
    RAINFLOW_BINS,
    Crossings,
    CycleCapture,
    Reversals,
    full_cycle,
    rainflow_count,
)
from ehydraulic_control.sequence.definition import Cyclic, Sweep, TestFileError
from ehydraulic_control.sequence.detectors import DetectorBank, Trip, signals
from ehydraulic_control.sequence.program import Program

__all__ = ["AFTER_S", "FULL_RECORD", "HOLD_BLEND_S", "TestRun", "run_test"]

#: a hold's blend from the moving command to the level it had at the trip [s]
HOLD_BLEND_S = 0.05
#: what an offline run records after it is held, stopped or tripped [s]
AFTER_S = 0.2
#: a row of a cycle recorded in full
FULL_RECORD = ("t", "cycle", "x_d", "x_p", "p_b", "p_t", "i_v")


@dataclass
class TestRun:
    """What an offline test run did (:func:`run_test`)."""

    __test__ = False

    program: Program
    end: str  # complete, stopped, held, interlock, or fault: <cause>
    samples: int  # run samples (RUN onward)
    duration: float  # [s] of program time run
    cycles: int  # counted cycles completed
    trips: list[Trip]
    peaks: np.ndarray  # CycleCapture rows
    crossings: np.ndarray
    rainflow: list[tuple[float, float]]
    full: np.ndarray  # FULL_RECORD rows of the cycles recorded in full
    max_error: float  # max |x_p − x_d| over the run [m]
    wall_s: float
    final_command: float = math.nan  # x_d of the last sample [m]
    final_position: float = math.nan  # x_p of the last sample [m]
    cause: str = ""  # the supervisor's, when it tripped
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, object]:
        peaks = self.peaks
        counted = peaks[:, 0] > 0 if peaks.size else np.zeros(0, bool)
        return {"test": self.program.test.name, "end": self.end, "cause": self.cause,
                "program_cycles": self.program.cycles, "cycles": self.cycles,
                "program_s": self.program.duration, "run_s": self.duration,
                "samples": self.samples, "max_error_mm": self.max_error * 1e3,
                "final_command_m": self.final_command,
                "final_position_m": self.final_position,
                "peaks": int(counted.sum()), "crossings": len(self.crossings),
                "full_rows": len(self.full),
                "trips": [t.line() for t in self.trips], "wall_s": self.wall_s}


class _Command:
    """The command rows the kernel is given: the program's, or a hold's or stop's blend
    of it towards a level from a program time on."""

    def __init__(self, program: Program) -> None:
        self.program = program
        self.blend_from = math.nan  # program time the blend starts at
        self.blend_time = 1.0
        self.target = 0.0

    def rows(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rows, segment, cycles = self.program.command(tau)
        if math.isnan(self.blend_from):
            return rows, segment, cycles
        T = self.blend_time
        u = np.clip((tau - self.blend_from) / T, 0.0, 1.0)
        s, ds, dds, ddds = septic(u)
        ds, dds, ddds = ds / T, dds / T ** 2, ddds / T ** 3
        p = rows.copy()
        gap = self.target - p[:, 0]
        rows[:, 0] = p[:, 0] + s * gap
        rows[:, 1] = (1 - s) * p[:, 1] + ds * gap
        rows[:, 2] = (1 - s) * p[:, 2] - 2 * ds * p[:, 1] + dds * gap
        rows[:, 3] = (1 - s) * p[:, 3] - 3 * ds * p[:, 2] - 3 * dds * p[:, 1] + ddds * gap
        return rows, segment, cycles


def _settings_block(rig: RigParameters, s: ControllerSettings) -> np.ndarray:
    values = np.zeros(b.SETTINGS_LENGTH)
    pack_law(values, rig, s)
    fixed = {"valve_rated": rig.i_rated, "full_scale": 1.0, "late_limit": 10.0,
             "front_action": 0.0, "front_timeout_periods": 0.0, "armed": 1.0}
    for name, value in settings_fields(rig, s, 0.0, fixed).items():
        values[b.SETTINGS.index(name)] = value
    return values


def _request(S, K, Z, code: int, arg: float = 0.0, cause: int = 0) -> bool:
    S[b.S_REQUEST], S[b.S_REQUEST_ARG], S[b.S_REQUEST_CAUSE] = float(code), arg, float(cause)
    return bool(kernel.request(S, K, Z, True))


def run_test(program: Program, rig: RigParameters, settings: ControllerSettings, *,
             options: PlantOptions | None = None, chunk_seconds: float = 10.0,
             max_step: float = DEFAULT_MAX_STEP, integrator: str = "rk4",
             on_chunk=None) -> TestRun:
    """Run ``program`` on the model of ``rig`` (+ ``options``) with ``settings`` (the
    PID or a sample-rate law, as the compiled rig cycle runs them; the program's control
    rate is theirs). ``on_chunk(run_s, cycles)`` after each chunk (a progress bar)."""
    if problem := kernel_problem(settings):
        raise TestFileError(f"the test runs in the compiled rig cycle: {problem}")
    if abs(settings.control_rate - program.control_rate) > 1e-9:
        raise TestFileError(f"the program was laid out at {program.control_rate:g} Hz, "
                            f"the controller runs at {settings.control_rate:g} Hz")
    wall = time.perf_counter()
    options = options or PlantOptions()
    dt = 1.0 / settings.control_rate
    n_chunk = max(1, round(chunk_seconds / dt))
    blocks = b.actuator_blocks(b.new_blocks(2 * n_chunk + 2), 0)
    S, K, Z, R = blocks["settings"], blocks["counters"], blocks["state"], blocks["reference"]
    S[:] = _settings_block(rig, settings)
    true = make_true_rig(rig, options)
    rig_vec, plant_vec = true.vector(), options.vector()
    y = initial_state(true, options, program.start)
    n_sub = substeps_for(dt, true, options, max_step)
    long_step = regime_step_for(dt, true, options) if integrator == "regime" else 0.0
    in_force = np.zeros(1)
    rec = np.empty((n_chunk, 9))
    F_L = true.F_L
    # a sample in DISABLED, enable (HOLD at it), one sample in HOLD: then RUN
    run_samples(S, K, Z, R, y, in_force, 0.0, dt, 1, F_L, n_sub, long_step, rig_vec,
                plant_vec, rec)
    if not _request(S, K, Z, b.R_ENABLE):
        raise RuntimeError("the supervisor refused enable on the model plant")
    run_samples(S, K, Z, R, y, in_force, dt, dt, 1, F_L, n_sub, long_step, rig_vec,
                plant_vec, rec)
    t_start = dt  # the start sample: program time 0
    command = _Command(program)
    counted_kinds = np.array([isinstance(s.step, Cyclic | Sweep) for s in program.segments])
    segment_end = np.array([s.t1 for s in program.segments])
    # the last counted cycle of each segment: a sweep's partial last cycle is none
    last_cycle = np.array([s.cycles_before + s.cycles for s in program.segments])
    gains_of = [s.step.gains for s in program.segments]
    # each segment's gains as a number (segments with equal gains share one): a chunk
    # ends where it changes
    kinds: dict[tuple, int] = {}
    gains_key = np.array([kinds.setdefault(tuple(sorted(g.items())), len(kinds))
                          for g in gains_of])
    bank = DetectorBank(program)
    peaks, crossings = CycleCapture(), Crossings(program.test.level_crossings)
    low, high = program.span()
    reversals = Reversals(gate=max(1e-7, 0.01 * (high - low)))
    full_rows: list[np.ndarray] = []
    trips: list[Trip] = []
    silenced: set[int] = set()
    end, cause, max_error = "complete", "", 0.0
    final = (math.nan, math.nan)
    end_m = program.samples - 1  # the last run sample's row (program time = end)
    stop_at_m: int | None = None  # after a hold, stop or interlock: the run's last row
    written = 0
    m0 = 0
    applied_gains: dict[str, float] = {}
    base_values = parameter_values(settings, rig.m_p)

    # beside the reference table, each row's segment and cycles done: the command is
    # evaluated once, ahead, and its chunk's samples read them back
    seg_ring = np.zeros(R.shape[0], dtype=np.int64)
    done_ring = np.zeros(R.shape[0], dtype=np.int64)

    def fill(upto: int) -> None:
        nonlocal written
        m = np.arange(written, upto)
        if m.size:
            at = m % R.shape[0]
            R[at], seg_ring[at], done_ring[at] = command.rows((m + 1) * dt)
            written = upto
            K[b.K_REF_WRITTEN] = written

    fill(min(n_chunk, end_m + 1))
    if not _request(S, K, Z, b.R_START):
        raise RuntimeError("the supervisor refused start on the model plant")
    last = end_m if stop_at_m is None else stop_at_m
    while m0 <= last:
        n = min(n_chunk, last - m0 + 1)
        tau = (np.arange(m0, m0 + n) + 1) * dt
        # a step's own gains from its first sample: a chunk ends where they change
        seg_first = int(program.segment_of(tau[:1])[0])
        wanted = gains_of[seg_first]
        if wanted != applied_gains:
            values = base_values | wanted
            s_now = settings_from_parameters(values.__getitem__, rig.m_p)
            S[:] = _settings_block(rig, replace(s_now, control_rate=settings.control_rate))
            applied_gains = dict(wanted)
        change = np.flatnonzero(gains_key[program.segment_of(tau)] != gains_key[seg_first])
        if change.size:
            n = int(change[0])
            tau = tau[:n]
        fill(min(m0 + 2 * n_chunk, last + 1))
        saved = (K.copy(), Z.copy(), y.copy(), in_force.copy())
        run_samples(S, K, Z, R, y, in_force, t_start + tau[0], dt, n, F_L, n_sub,
                    long_step, rig_vec, plant_vec, rec)
        chunk = rec[:n]
        x_d, x_p, p_b, p_t, i_v = chunk[:, 1], chunk[:, 2], chunk[:, 4], chunk[:, 5], chunk[:, 6]
        at = np.arange(m0, m0 + n) % R.shape[0]
        segment, completed = seg_ring[at], done_ring[at]
        values = signals(x_p, x_d, p_b, p_t, i_v, completed, rig.A_b, rig.A_t)
        taken = n
        if stop_at_m is None:
            pos = 0
            while pos < n:
                k, hit = bank.first_trip(tau[pos:], {a: v[pos:] for a, v in values.items()},
                                         x_d[pos:], segment[pos:], completed[pos:])
                if k < 0:
                    break
                hit = [h for h in hit if id(h.detector) not in silenced]
                for h in hit:
                    silenced.add(id(h.detector))
                trips += hit
                actions = {h.detector.action for h in hit}
                j = pos + k
                if actions <= {"indicate"}:
                    pos = j + 1
                    continue
                # run the chunk again up to the tripping sample; the command changes after
                K[:], Z[:], y[:], in_force[:] = saved
                run_samples(S, K, Z, R, y, in_force, t_start + tau[0], dt, j + 1, F_L,
                            n_sub, long_step, rig_vec, plant_vec, rec)
                taken = j + 1
                level = float(x_d[j])
                if "interlock" in actions:
                    _request(S, K, Z, b.R_TRIP, float(b.ACTION_CODES["disable"]),
                             kernel.EXTERNAL)
                    end, after = "interlock", AFTER_S
                elif "stop" in actions:
                    command.blend_from, command.blend_time = float(tau[j]), \
                        program.test.taper_time
                    command.target = program.test.safe_level
                    end, after = "stopped", program.test.taper_time + AFTER_S
                else:
                    command.blend_from, command.blend_time = float(tau[j]), HOLD_BLEND_S
                    command.target = level
                    end, after = "held", HOLD_BLEND_S + AFTER_S
                stop_at_m = m0 + j + round(after / dt)
                last = stop_at_m
                written = m0 + j + 1  # the rows after the trip are the blend's
                fill(min(m0 + j + 1 + 2 * n_chunk, last + 1))
                break
        chunk = rec[:taken]
        final = (float(chunk[-1, 1]), float(chunk[-1, 2]))
        tau_t, seg_t, done_t = tau[:taken], segment[:taken], completed[:taken]
        x_p_t = chunk[:, 2]
        max_error = max(max_error, float(np.max(np.abs(x_p_t - chunk[:, 1]))))
        cycle_no = done_t + 1
        counted = counted_kinds[seg_t] & (tau_t < segment_end[seg_t] - 1e-12) & \
            (cycle_no <= last_cycle[seg_t])
        peaks.feed(tau_t, x_p_t, chunk[:, 1], cycle_no, counted)
        crossings.feed(tau_t, x_p_t, done_t)
        reversals.feed(x_p_t)
        every, per_decade = program.test.full_cycles_every, program.test.full_cycles_per_decade
        if every or per_decade:
            chosen = {int(c) for c in np.unique(cycle_no[counted])
                      if full_cycle(int(c), every, per_decade)}
            if chosen:
                mask = counted & np.isin(cycle_no, list(chosen))
                full_rows.append(np.column_stack([tau_t[mask], cycle_no[mask],
                                                  chunk[mask, 1], chunk[mask, 2],
                                                  chunk[mask, 4], chunk[mask, 5],
                                                  chunk[mask, 6]]))
        states = chunk[:, 7]
        if np.any(states == kernel.FAULT) and end not in ("interlock",):
            first = int(np.flatnonzero(states == kernel.FAULT)[0])
            cause = FAULT_CAUSES[int(chunk[first, 8])]
            end = f"fault: {cause}"
            m0 += taken
            break
        m0 += taken
        if on_chunk is not None:
            on_chunk(m0 * dt, int(done_t[-1]))
    final_cycles = int(command.rows(np.array([m0 * dt]))[2][0]) if m0 else 0
    if end == "complete":
        final_cycles = program.cycles
    full = np.concatenate(full_rows) if full_rows else np.zeros((0, len(FULL_RECORD)))
    span = max(high - low, 1e-9)
    run = TestRun(program, end, m0, m0 * dt, final_cycles, trips, peaks.finish(),
                  crossings.finish(), rainflow_count(reversals.finish(), span / RAINFLOW_BINS),
                  full, max_error, time.perf_counter() - wall, *final, cause)
    state = STATES[int(K[b.K_STATE])]
    run.notes.append(f"supervisor {state} at the end")
    return run
