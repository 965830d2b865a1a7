"""A test program played as a node plays it: sample by sample, with hold, resume and stop
from outside, and the detectors on what the samples measured (docs/tests.md, "Playing a
test").

:class:`TestPlayer` is the reference a controller's core calls (``player(t)``, t since
the start, a :class:`~ehydraulic_control.core.laws.ReferenceSample`), so that a test runs
wherever a reference does. What it plays is one of three modes, each a function of time
with its first three derivatives:

- the program, at program time τ = t − shift (:meth:`TestPlayer.resume` moves the shift
  so that the program goes on from where it was held);
- a level, held;
- a blend of one into another over a time, x = a + s (b − a) with s the smoothstep
  (its derivatives by Leibniz's rule), which is how a hold (50 ms), a resume (50 ms) and a
  stop (the test's ``taper_time``, to its ``safe_level``) leave one mode for the next
  without a jump in the command or its derivatives' continuity at the ends.

The count is the program's: a hold freezes it at the hold's program time, and a resume
goes on from there, so a cycle begun before a hold is counted once.
"""

from __future__ import annotations

import math

import numpy as np

from ehydraulic_control.core.laws import ReferenceSample
from ehydraulic_control.core.reference import septic
from ehydraulic_control.sequence.cycles import (
    RAINFLOW_BINS,
    Crossings,
    CycleCapture,
    Reversals,
    rainflow_count,
)
from ehydraulic_control.sequence.definition import Cyclic, Sweep
from ehydraulic_control.sequence.detectors import DetectorBank, Trip, signals
from ehydraulic_control.sequence.program import Program

__all__ = ["BLEND_S", "BLOCK", "PLAYER_STATES", "TestPlayer"]

#: a hold's and a resume's blend [s]
BLEND_S = 0.05
#: the program's rows evaluated at once for the samples ahead (a second at 1 kHz)
BLOCK = 1000
#: running, held (or being held), stopping (the taper), then complete, stopped or tripped
PLAYER_STATES = ("running", "held", "stopping", "complete", "stopped", "tripped")
_BINOMIAL = ((1,), (1, 1), (1, 2, 1), (1, 3, 3, 1))


class _Play:
    """The program at τ = t − shift. A sample on the control grid (τ within 0.1 µs of a
    whole period) is read from a block of :data:`BLOCK` rows evaluated at once: a
    program's command costs ~0.1 ms a call for one sample (numpy's per-call work) and
    ~1 µs a sample in a block; off the grid it is evaluated alone."""

    def __init__(self, program: Program, shift: float) -> None:
        self.program, self.shift = program, shift
        self.dt = 1.0 / program.control_rate
        self._first, self._block = -1, np.zeros((0, 4))

    def rows(self, t: float) -> np.ndarray:
        tau = t - self.shift
        k = round(tau / self.dt)
        if abs(tau - k * self.dt) > 1e-7 or k < 0:
            return self.program.command(np.array([tau]))[0][0]
        if not self._first <= k < self._first + len(self._block):
            self._first = k
            self._block = self.program.command((k + np.arange(BLOCK)) * self.dt)[0]
        return self._block[k - self._first]


class _Level:
    def __init__(self, x: float) -> None:
        self.x = x

    def rows(self, t: float) -> np.ndarray:
        return np.array([self.x, 0.0, 0.0, 0.0])


class _Blend:
    """From mode ``a`` into mode ``b`` over [t0, t0 + T]: a + s (b − a)."""

    def __init__(self, a, b, t0: float, T: float) -> None:
        self.a, self.b, self.t0, self.T = a, b, t0, T

    def rows(self, t: float) -> np.ndarray:
        u = min(max((t - self.t0) / self.T, 0.0), 1.0)
        s = np.array(septic(u)) / self.T ** np.arange(4)  # s and its time derivatives
        a, b = self.a.rows(t), self.b.rows(t)
        g = b - a
        return a + np.array([sum(c * s[k] * g[n - k] for k, c in enumerate(_BINOMIAL[n]))
                             for n in range(4)])

    def done(self, t: float) -> bool:
        return t >= self.t0 + self.T


class TestPlayer:
    """Plays ``program`` from t = 0 (the start's sample); see the module docstring.

    ``observe`` takes each sample's measurements; every ``batch`` samples the detectors
    run over them (:class:`~.detectors.DetectorBank`, persistence counted in samples'
    own times), and a trip's action is taken at once: ``hold`` and ``stop`` here, and
    ``interlock`` is returned for the caller's supervisor to trip (as ``indicate`` is,
    to be said)."""

    __test__ = False

    def __init__(self, program: Program, A_b: float, A_t: float, batch: int = 20) -> None:
        self.program = program
        self.A_b, self.A_t = A_b, A_t
        self.batch = batch
        self.state = "running"
        self._play = _Play(program, 0.0)
        self._mode = self._play
        self._held_tau = math.nan  # the program time a hold froze
        self._held_x = math.nan
        self._bank = DetectorBank(program)
        self._silenced: set[int] = set()
        self._buffer: list[tuple[float, ...]] = []
        self.trips: list[Trip] = []
        self.last_t = 0.0  # the last time the command was asked for [s]
        # the captures (peaks and valleys of each counted cycle, level crossings), their
        # rows handed out once each (take_captures)
        self._peaks = CycleCapture()
        self._crossings = Crossings(program.test.level_crossings)
        self._given = (0, 0)
        self._last_tau = -1.0
        low, high = program.span()
        self._span = max(high - low, 1e-9)
        # the measured position's reversals for its rainflow count (cycles.Reversals)
        self._reversals = Reversals(gate=max(1e-7, 0.01 * self._span))
        self._counted = np.array([isinstance(g.step, Cyclic | Sweep)
                                  for g in program.segments])
        self._ends = np.array([g.t1 for g in program.segments])
        self._last_cycle = np.array([g.cycles_before + g.cycles for g in program.segments])

    # ------------------------------------------------------------ the reference

    def __call__(self, t: float) -> ReferenceSample:
        """The command at ``t`` [s since the start]. It changes nothing: a loop that fills
        its reference ahead (the rig cycle's table) may ask for it early; the test moves
        on as the samples it measured come in (:meth:`advance`)."""
        return ReferenceSample(*(float(v) for v in self._mode.rows(t)))

    def advance(self, t: float) -> None:
        """The test at ``t``, a sample's own time: a finished blend gives way to what it
        blended into, a stop's taper ends the test, the program's end completes it."""
        self.last_t = t
        while isinstance(self._mode, _Blend) and self._mode.done(t):
            self._mode = self._mode.b
        if self.state == "stopping" and not isinstance(self._mode, _Blend):
            self.state = "stopped"
        if self._mode is self._play and self.state == "running" \
                and t - self._play.shift >= self.program.duration:
            self.state = "complete"

    def program_time(self, t: float) -> float:
        """Where the program is [s]: frozen at the hold's time while held."""
        if self.state == "held":
            return self._held_tau
        return min(max(t - self._play.shift, 0.0), self.program.duration)

    def segment(self, t: float) -> int:
        """The program's segment at ``t`` (the one a hold froze, while held)."""
        return int(self.program.segment_of(np.array([self.program_time(t)]))[0])

    def cycles(self, t: float) -> int:
        """Counted cycles completed at ``t``."""
        return int(self.program.command(np.array([self.program_time(t)]))[2][0])

    # ------------------------------------------------------------ hold, resume, stop

    def hold(self, t: float) -> tuple[bool, str]:
        """Hold the command at its level at ``t`` (a 50 ms blend into it)."""
        if self.state != "running":
            return False, f"hold needs a running test, it is {self.state}"
        self._held_tau = self.program_time(t)
        self._held_x = float(self(t).x)
        self._mode = _Blend(self._mode, _Level(self._held_x), t, BLEND_S)
        self.state = "held"
        return True, (f"test held at {self._held_x:.6f} m, cycle "
                      f"{self.cycles(t)}, program time {self._held_tau:.3f} s")

    def resume(self, t: float) -> tuple[bool, str]:
        """Go on from the held program time, blending out of the held level."""
        if self.state != "held":
            return False, f"resume needs a held test, it is {self.state}"
        self._play = _Play(self.program, t - self._held_tau)
        self._mode = _Blend(_Level(self._held_x), self._play, t, BLEND_S)
        self.state = "running"
        return True, f"test resumed at program time {self._held_tau:.3f} s"

    def stop(self, t: float) -> tuple[bool, str]:
        """Taper to the test's safe level over its taper time, then end."""
        if self.state not in ("running", "held"):
            return False, f"stop needs a running or held test, it is {self.state}"
        test = self.program.test
        self._mode = _Blend(self._mode, _Level(test.safe_level), t, test.taper_time)
        self.state = "stopping"
        return True, (f"test stopping: tapering to {test.safe_level:g} m over "
                      f"{test.taper_time:g} s")

    # ------------------------------------------------------------ detectors

    def observe(self, t: float, x_p: float, x_d: float, p_b: float, p_t: float,
                i_v: float) -> list[Trip]:
        """One sample's measurements; the trips found when a batch is full (and their
        actions taken: see the class docstring), else []."""
        self.advance(t)
        self._buffer.append((t, x_p, x_d, p_b, p_t, i_v, self.program_time(t)))
        ended = self.state not in ("running", "held")  # captured to the end, not judged
        if len(self._buffer) < self.batch and not ended:
            return []
        rows = np.array(self._buffer)
        self._buffer.clear()
        t_, x_p_, x_d_, p_b_, p_t_, i_v_, tau = rows.T
        _, segment, completed = self.program.command(tau)
        # a held stretch (the program's time stands) is no part of a cycle: left out, it
        # neither closes the cycle it interrupts nor adds to it
        moving = np.diff(np.r_[self._last_tau, tau]) > 0
        self._last_tau = float(tau[-1])
        counted = self._counted[segment] & (tau < self._ends[segment] - 1e-12) & \
            (completed + 1 <= self._last_cycle[segment])  # a sweep's partial last: none
        if moving.any():  # an all-held batch leaves the cycle it interrupts open
            self._peaks.feed(t_[moving], x_p_[moving], x_d_[moving], completed[moving] + 1,
                             counted[moving])
        self._crossings.feed(t_, x_p_, completed)
        self._reversals.feed(x_p_)
        if ended:
            return []
        values = signals(x_p_, x_d_, p_b_, p_t_, i_v_, completed, self.A_b, self.A_t)
        found: list[Trip] = []
        pos = 0
        while pos < len(t_):
            k, hit = self._bank.first_trip(t_[pos:], {a: v[pos:] for a, v in values.items()},
                                           x_d_[pos:], segment[pos:], completed[pos:])
            if k < 0:
                break
            hit = [h for h in hit if id(h.detector) not in self._silenced]
            self._silenced |= {id(h.detector) for h in hit}
            found += hit
            pos += k + 1
        self.trips += found
        actions = {h.detector.action for h in found}
        now = float(t_[-1])
        if "interlock" in actions:
            self.state = "tripped"
        elif "stop" in actions and self.state in ("running", "held"):
            self.stop(now)
        elif "hold" in actions and self.state == "running":
            self.hold(now)
        return found

    def rainflow(self) -> list[tuple[float, float]]:
        """The rainflow count of the measured position so far: (range [m], cycles) in
        :data:`~.cycles.RAINFLOW_BINS` bins of the program's span, empty bins left out."""
        counts = rainflow_count(self._reversals.finish(), self._span / RAINFLOW_BINS)
        return [(r, c) for r, c in counts if c > 0]

    @property
    def pending(self) -> int:
        """Samples observed and not yet run through the detectors and captures."""
        return len(self._buffer)

    def take_captures(self, final: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The peak rows (:class:`~.cycles.CycleCapture`'s, times since the start) and
        crossing rows finished since the last call; ``final``: the cycle in progress too."""
        if final:
            self._peaks.finish()
        # only the rows since the last call: a long test's lists are not copied each time
        peaks, crossings = self._peaks.rows, self._crossings.rows
        new = (np.array(peaks[self._given[0]:], dtype=float).reshape(-1, 7),
               np.array(sorted(crossings[self._given[1]:], key=lambda r: r[1]),
                        dtype=float).reshape(-1, 4))
        self._given = (len(peaks), len(crossings))
        return new

    # ------------------------------------------------------------ status

    def status(self, t: float | None = None) -> dict[str, object]:
        """What /controller/test_status says: the state, the step, the count, the times;
        at ``t``, else at the last sample the test played."""
        t = self.last_t if t is None else t
        tau = self.program_time(t)
        seg = self.program.segments[int(self.program.segment_of(np.array([tau]))[0])]
        counted = self.rainflow() if self.state not in ("running", "held") else []
        return {"test": self.program.test.name, "state": self.state, "step": seg.path,
                **({"rainflow_cycles": sum(c for _, c in counted),
                    "rainflow_largest_range_m": max(r for r, _ in counted)}
                   if counted else {}),
                "step_name": seg.step.name, "cycles": self.cycles(t),
                "cycles_total": self.program.cycles, "program_s": tau,
                "remaining_s": self.program.duration - tau,
                "trips": [trip.line() for trip in self.trips]}
