"""A test's steps laid out in time from a start level, checked against the rig, and the
command of any run of samples (x_d, ẋ_d, ẍ_d, x⃛_d, as the laws take it).

:func:`layout` walks the steps (repeats unrolled) into :class:`Segment`\\ s in continuous
time, each starting at the level the one before ends at, and refuses with one line
(:class:`~.definition.TestFileError`, naming the step) a step that jumps, leaves the
soft limits, reaches Nyquist or asks for more velocity than the valve gives.
:meth:`Program.command` evaluates any run of samples at once (numpy), so that a run
of 10⁵ cycles is generated chunk by chunk and nothing of it is held whole.

Shapes (docs/tests.md): a ramp and each profile leg follow the 7th-order smoothstep
(``core.reference.septic``: zero velocity, acceleration and jerk at both ends); a cycle
is ``mean + a(t) A q(φ)`` with φ the phase in cycles and a(t) the amplitude's ramp-in
and ramp-out (the smoothstep over those cycles); the square's edges and the triangle's
corners are rounded over :data:`EDGE` of a cycle by the same smoothstep, the triangle
scaled so that its peaks are ±A exactly; a time history is a quintic spline through its
samples (scipy's ``make_interp_spline``), exact at each of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ehydraulic_control.core.reference import septic, septic_integral
from ehydraulic_control.sequence.definition import (
    Cyclic,
    Detector,
    Dwell,
    Profile,
    Ramp,
    Repeat,
    Step,
    Sweep,
    TestDefinition,
    TestFileError,
    TimeHistory,
)

__all__ = ["EDGE", "MAX_SEGMENTS", "Program", "RigLimits", "Segment", "layout"]

#: the square's edges and the triangle's corners, as a share of a cycle
EDGE = 0.05
#: steps after the repeats are unrolled; a longer test is one cyclic step with a count
MAX_SEGMENTS = 1_000_000
#: a step may start this far [m] from where the one before ends
JUMP_TOLERANCE = 1e-9
#: the triangle's peak with rounded corners, 1 − (8 ∫_0^½ s) EDGE, scaled back to 1
_TRIANGLE_SCALE = 1.0 / (1.0 - 8.0 * septic_integral(0.5) * EDGE)
#: ∫_0^{w/2} of the rounded edge E, per unit w (the triangle's position at its corners)
_EDGE_AREA = 2.0 * (septic_integral(1.0) - septic_integral(0.5)) - 0.5
#: peak |ds/du| of the smoothstep (at u = ½): a ramp's top speed over its mean
SEPTIC_PEAK_RATE = 35.0 / 16.0


@dataclass(frozen=True)
class RigLimits:
    """What the layout checks the steps against: the control rate [Hz], the soft limits
    [m] and the valve's top speed [m/s] (its velocity gain times the rated current; inf:
    unknown), its bandwidth [Hz] (0: unknown)."""

    control_rate: float
    position_min: float
    position_max: float
    velocity_max: float = math.inf
    valve_bandwidth_hz: float = 0.0

    @classmethod
    def of(cls, rig, settings) -> RigLimits:
        """From a :class:`~ehydraulic_control.core.rig.RigParameters` and
        :class:`~ehydraulic_control.controller.settings.ControllerSettings`: the no-load
        speed K_q i_rated, K_q = C_v1 √((p_S − p_R)/2) / A_b (the PID's ff is 1/K_q)."""
        k_q = rig.C_v1 * math.sqrt((rig.p_S - rig.p_R) / 2.0) / rig.A_b
        return cls(settings.control_rate, settings.limits.position_min,
                   settings.limits.position_max, k_q * rig.i_rated,
                   settings.valve_bandwidth_hz)


@dataclass(frozen=True)
class Segment:
    """One step's stretch of the program: from ``t0`` for ``duration`` [s], from level
    ``start`` to ``end`` [m]; ``cycles``: the counted cycles it holds (cyclic, sweep),
    ``cycles_before``: those of every segment before it."""

    index: int  # in the program
    path: str  # the step's key in the file, e.g. steps[1].repeat[3].steps[0]
    step: Step
    t0: float
    duration: float
    start: float
    end: float
    cycles: int = 0
    cycles_before: int = 0
    spline: object = field(default=None, compare=False, repr=False)  # time histories

    @property
    def t1(self) -> float:
        return self.t0 + self.duration

    def mean(self) -> float:
        s = self.step
        if isinstance(s, Cyclic | Sweep):
            if not math.isnan(s.mean):
                return s.mean
            return self.start + s.amplitude if getattr(s, "waveform", "") == "haversine" \
                else self.start
        return self.start


def _cyclic_shape(waveform: str, phi: np.ndarray) -> tuple[np.ndarray, ...]:
    """q(φ) and its first three derivatives in φ [per cycle^n], for φ in cycles."""
    u = phi - np.floor(phi)
    if waveform == "sine":
        w = 2.0 * math.pi
        s, c = np.sin(w * u), np.cos(w * u)
        return s, w * c, -w * w * s, -w ** 3 * c
    if waveform == "haversine":  # −cos: from the valley up and back each cycle
        w = 2.0 * math.pi
        s, c = np.sin(w * u), np.cos(w * u)
        return -c, w * s, w * w * c, -w ** 3 * s
    if waveform == "square":  # rising edge centred at 0, falling at ½
        x = np.where(u < 0.25, u, np.where(u < 0.75, u - 0.5, u - 1.0))
        sign = np.where((u >= 0.25) & (u < 0.75), -1.0, 1.0)
        e = _edge(x)
        return tuple(sign * part for part in e)
    # triangle: the velocity is a rounded square of ±4 (edges at ¼ and ¾), scaled
    first = u < 0.5
    v = np.where(first, u, u - 0.5)  # each half from its own start
    x = v - 0.25
    e, de, dde, _ = _edge(x)
    position = 4.0 * (_EDGE_INTEGRAL_AT_QUARTER - _edge_integral(x))
    sign = np.where(first, 1.0, -1.0) * _TRIANGLE_SCALE
    return (sign * position, sign * -4.0 * e, sign * -4.0 * de, sign * -4.0 * dde)


def _edge(x: np.ndarray) -> tuple[np.ndarray, ...]:
    """The rounded unit edge E(x) = 2 s(x/EDGE + ½) − 1 within |x| < EDGE/2, sign(x)
    outside, and its derivatives in x."""
    inside = np.abs(x) < 0.5 * EDGE
    u = np.clip(x / EDGE + 0.5, 0.0, 1.0)
    s, ds, dds, ddds = septic(u)
    e = np.where(inside, 2.0 * s - 1.0, np.sign(x))
    return (e, np.where(inside, 2.0 * ds / EDGE, 0.0),
            np.where(inside, 2.0 * dds / EDGE ** 2, 0.0),
            np.where(inside, 2.0 * ddds / EDGE ** 3, 0.0))


def _edge_integral(x: np.ndarray) -> np.ndarray:
    """F(x) = ∫_0^x E: even in x, |x| − EDGE/2 + EDGE·_EDGE_AREA beyond the edge."""
    a = np.abs(x)
    u = np.clip(a / EDGE + 0.5, 0.5, 1.0)
    inside = EDGE * 2.0 * (septic_integral(u) - septic_integral(0.5)) - a
    return np.where(a < 0.5 * EDGE, inside, a - 0.5 * EDGE + EDGE * _EDGE_AREA)


_EDGE_INTEGRAL_AT_QUARTER = float(_edge_integral(np.array([0.25]))[0])


def _peak_velocity(seg: Segment) -> float:
    """The segment's top |ẋ_d| [m/s]."""
    s = seg.step
    if isinstance(s, Ramp | Profile):
        if isinstance(s, Ramp):
            return SEPTIC_PEAK_RATE * abs(seg.end - seg.start) / seg.duration
        legs = zip(s.times, s.levels, s.times[1:], s.levels[1:], strict=False)
        return max(SEPTIC_PEAK_RATE * abs(y1 - y0) / (t1 - t0) for t0, y0, t1, y1 in legs)
    if isinstance(s, Cyclic):
        f = s.frequency
        per_cycle = {"sine": 2.0 * math.pi, "haversine": 2.0 * math.pi,
                     "triangle": 4.0 * _TRIANGLE_SCALE,
                     "square": 2.0 * SEPTIC_PEAK_RATE / EDGE}[s.waveform]
        return s.amplitude * per_cycle * f
    if isinstance(s, Sweep):
        return s.amplitude * 2.0 * math.pi * max(s.f_start, s.f_end)
    if isinstance(s, TimeHistory):
        t = np.linspace(0.0, seg.duration, max(2, int(seg.duration * 2000.0) + 1))
        return float(np.max(np.abs(seg.spline(t, 1))))
    return 0.0


def _span(seg: Segment) -> tuple[float, float]:
    s = seg.step
    if isinstance(s, Cyclic | Sweep):
        m = seg.mean()
        return m - s.amplitude, m + s.amplitude
    if isinstance(s, Profile):
        return min(s.levels), max(s.levels)
    if isinstance(s, TimeHistory):
        t = np.linspace(0.0, seg.duration, max(2, int(seg.duration * 2000.0) + 1))
        y = seg.spline(t)
        return float(np.min(y)), float(np.max(y))
    return min(seg.start, seg.end), max(seg.start, seg.end)


def _check(seg: Segment, rig: RigLimits) -> None:
    key = f"test.{seg.path}"
    low, high = _span(seg)
    if low < rig.position_min or high > rig.position_max:
        worst = high if high > rig.position_max else low
        raise TestFileError(f"{key}: reaches {worst:g} m, beyond the soft limits "
                            f"[{rig.position_min:g}, {rig.position_max:g}] m")
    nyquist = 0.5 * rig.control_rate
    s = seg.step
    frequency = s.frequency if isinstance(s, Cyclic) else \
        max(s.f_start, s.f_end) if isinstance(s, Sweep) else 0.0
    if frequency >= nyquist:
        raise TestFileError(f"{key}: {frequency:g} Hz reaches Nyquist ({nyquist:g} Hz at "
                            f"{rig.control_rate:g} Hz)")
    if isinstance(s, Cyclic) and s.waveform in ("square", "triangle") \
            and EDGE / s.frequency < 4.0 / rig.control_rate:
        raise TestFileError(f"{key}: the {s.waveform}'s rounding takes {EDGE:g} of a cycle, "
                            f"{EDGE / s.frequency * rig.control_rate:.2g} samples at "
                            f"{s.frequency:g} Hz; it needs at least 4 (a lower frequency)")
    if rig.valve_bandwidth_hz > 0.0 and frequency > rig.valve_bandwidth_hz:
        raise TestFileError(f"{key}: {frequency:g} Hz is beyond the valve's bandwidth "
                            f"({rig.valve_bandwidth_hz:g} Hz)")
    if isinstance(s, TimeHistory):
        rate = (len(s.times) - 1) / s.times[-1]
        if rate > rig.control_rate * 1.001:
            raise TestFileError(f"{key}.file: sampled at {rate:.6g} Hz, faster than the "
                                f"control rate {rig.control_rate:g} Hz (filter and "
                                f"resample it first: what lies above Nyquist would alias)")
    v = _peak_velocity(seg)
    if v > rig.velocity_max:
        raise TestFileError(f"{key}: needs {v:.4g} m/s, beyond the valve's "
                            f"{rig.velocity_max:.4g} m/s at the rated current")


def _segments(steps, prefix: str, start: float, t0: float, cycles: int,
              out: list[Segment]) -> tuple[float, float, int]:
    """Append the segments of ``steps``; the level, time and cycle count after them."""
    from scipy.interpolate import make_interp_spline

    level = start
    for n, step in enumerate(steps):
        path = f"{prefix}[{n}]"
        if isinstance(step, Repeat):
            for r in range(step.count):
                level, t0, cycles = _segments(step.steps, f"{path}.repeat[{r}].steps", level,
                                              t0, cycles, out)
            continue
        if len(out) >= MAX_SEGMENTS:
            raise TestFileError(f"test.{path}: more than {MAX_SEGMENTS} steps once the "
                                f"repeats are unrolled (a longer test is one cyclic step "
                                f"with its count)")
        spline, n_cycles = None, 0
        if isinstance(step, Ramp):
            end = level + step.level if step.relative else step.level
            duration = step.time if not math.isnan(step.time) else \
                max(abs(end - level) / step.rate, 1e-9)
            first = level
        elif isinstance(step, Dwell):
            end, duration, first = level, step.time, level
        elif isinstance(step, Cyclic):
            mean = step.mean if not math.isnan(step.mean) else \
                level + step.amplitude if step.waveform == "haversine" else level
            first = mean - step.amplitude if step.waveform == "haversine" else mean
            end, duration, n_cycles = first, step.count / step.frequency, step.count
        elif isinstance(step, Sweep):
            mean = step.mean if not math.isnan(step.mean) else level
            first = mean
            phase = _sweep_phase(step, np.array([step.time]))[0][0]
            end, duration, n_cycles = mean + step.amplitude * math.sin(2 * math.pi * phase), \
                step.time, math.floor(phase + 1e-9)
        elif isinstance(step, Profile):
            first, end, duration = step.levels[0], step.levels[-1], step.times[-1]
        elif isinstance(step, TimeHistory):
            times = np.asarray(step.times)
            levels = np.asarray(step.levels) + (level if step.relative else 0.0)
            k = min(5, len(times) - 1)
            spline = make_interp_spline(times, levels, k=k)
            first, end, duration = float(levels[0]), float(levels[-1]), float(times[-1])
        else:  # pragma: no cover - the definition has no other kind
            raise TestFileError(f"test.{path}: unknown step {step!r}")
        if abs(first - level) > JUMP_TOLERANCE:
            raise TestFileError(f"test.{path}: starts at {first:g} m where the step before "
                                f"ends at {level:g} m (a ramp between them joins them)")
        out.append(Segment(len(out), path, step, t0, duration, level, end, n_cycles, cycles,
                           spline))
        level, t0, cycles = end, t0 + duration, cycles + n_cycles
    return level, t0, cycles


def _sweep_phase(s: Sweep, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                      np.ndarray]:
    """φ(τ) [cycles] of the sweep and its first three derivatives in τ."""
    f0, f1, T = s.f_start, s.f_end, s.time
    if s.spacing == "linear" or f0 == f1:
        k = (f1 - f0) / T
        return f0 * tau + 0.5 * k * tau ** 2, f0 + k * tau, np.full_like(tau, k), \
            np.zeros_like(tau)
    lam = math.log(f1 / f0) / T
    e = np.exp(lam * tau)
    return f0 * (e - 1.0) / lam, f0 * e, f0 * lam * e, f0 * lam * lam * e


@dataclass
class Program:
    """The laid-out test: its segments, duration [s] and counted cycles (:func:`layout`)."""

    test: TestDefinition
    segments: list[Segment]
    start: float
    duration: float
    cycles: int
    control_rate: float
    _starts: np.ndarray = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self._starts = np.array([s.t0 for s in self.segments])

    @property
    def samples(self) -> int:
        """Samples from the start (program time 0) to the end, both included."""
        return math.floor(self.duration * self.control_rate + 1e-9) + 1

    def segment_of(self, t: np.ndarray) -> np.ndarray:
        """The segment index of each program time (the last one past the end)."""
        return np.clip(np.searchsorted(self._starts, t, side="right") - 1, 0,
                       len(self.segments) - 1)

    def detectors_of(self, index: int) -> tuple[Detector, ...]:
        """The detectors in force in segment ``index``: the test's and its step's."""
        return self.test.detectors + self.segments[index].step.detectors

    def command(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The command at program times ``t`` [s]: rows of (x, ẋ, ẍ, x⃛) [m, m/s, …],
        each sample's segment, and the cycles completed by then (counted cycles of cyclic
        and sweep steps). Past the end the last level holds."""
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, 4))
        index = self.segment_of(t)
        completed = np.zeros(t.size, dtype=np.int64)
        for j in np.unique(index):
            seg = self.segments[int(j)]
            mask = index == j
            tau = np.clip(t[mask] - seg.t0, 0.0, seg.duration)
            rows, done = _evaluate(seg, tau)
            after = t[mask] > seg.t1
            rows[after, 1:] = 0.0
            out[mask] = rows
            completed[mask] = seg.cycles_before + np.where(after, seg.cycles, done)
        return out, index, completed

    def span(self) -> tuple[float, float]:
        spans = [_span(s) for s in self.segments]
        return min(a for a, _ in spans), max(b for _, b in spans)


def _evaluate(seg: Segment, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows (x, ẋ, ẍ, x⃛) at times ``tau`` into the segment, and the cycles done."""
    s = seg.step
    rows = np.zeros((tau.size, 4))
    done = np.zeros(tau.size, dtype=np.int64)
    if isinstance(s, Ramp):
        T = seg.duration
        a, da, dda, ddda = septic(np.clip(tau / T, 0.0, 1.0))
        delta = seg.end - seg.start
        rows[:, 0] = seg.start + delta * a
        rows[:, 1] = delta * da / T
        rows[:, 2] = delta * dda / T ** 2
        rows[:, 3] = delta * ddda / T ** 3
    elif isinstance(s, Dwell):
        rows[:, 0] = seg.start
    elif isinstance(s, Profile):
        times = np.asarray(s.times)
        levels = np.asarray(s.levels)
        leg = np.clip(np.searchsorted(times, tau, side="right") - 1, 0, len(times) - 2)
        T = times[leg + 1] - times[leg]
        delta = levels[leg + 1] - levels[leg]
        a, da, dda, ddda = septic(np.clip((tau - times[leg]) / T, 0.0, 1.0))
        rows[:, 0] = levels[leg] + delta * a
        rows[:, 1] = delta * da / T
        rows[:, 2] = delta * dda / T ** 2
        rows[:, 3] = delta * ddda / T ** 3
    elif isinstance(s, TimeHistory):
        for n in range(4):
            rows[:, n] = seg.spline(tau, n) if n <= seg.spline.k else 0.0
    elif isinstance(s, Cyclic):
        f = s.frequency
        phi = tau * f
        q, dq, ddq, dddq = _cyclic_shape(s.waveform, phi)
        # the phase's derivatives in time: q_t^(n) = f^n q^(n)
        dq, ddq, dddq = dq * f, ddq * f ** 2, dddq * f ** 3
        a, da, dda, ddda = _envelope(s, tau)
        A = s.amplitude
        m = seg.mean()
        if s.waveform == "haversine":  # the amplitude grows from the valley, not the mean
            m, q = m - A, q + 1.0
        rows[:, 0] = m + A * a * q
        rows[:, 1] = A * (da * q + a * dq)
        rows[:, 2] = A * (dda * q + 2.0 * da * dq + a * ddq)
        rows[:, 3] = A * (ddda * q + 3.0 * dda * dq + 3.0 * da * ddq + a * dddq)
        done = np.minimum(np.floor(phi + 1e-9).astype(np.int64), s.count)
    elif isinstance(s, Sweep):
        phi, d1, d2, d3 = _sweep_phase(s, tau)
        w = 2.0 * math.pi
        th1, th2, th3 = w * d1, w * d2, w * d3
        sn, cs = np.sin(w * phi), np.cos(w * phi)
        A = s.amplitude
        rows[:, 0] = seg.mean() + A * sn
        rows[:, 1] = A * cs * th1
        rows[:, 2] = A * (-sn * th1 ** 2 + cs * th2)
        rows[:, 3] = A * (-cs * th1 ** 3 - 3.0 * sn * th1 * th2 + cs * th3)
        done = np.minimum(np.floor(phi + 1e-9).astype(np.int64), seg.cycles)
    return rows, done


def _envelope(s: Cyclic, tau: np.ndarray) -> tuple[np.ndarray, ...]:
    """The amplitude's factor a(τ) over a cyclic step (ramp-in, full, ramp-out), and its
    first three derivatives in τ."""
    ones, zeros = np.ones_like(tau), np.zeros_like(tau)
    a, da, dda, ddda = ones, zeros, zeros, zeros
    T = s.count / s.frequency
    for cycles, rising in ((s.ramp_in, True), (s.ramp_out, False)):
        if cycles == 0:
            continue
        length = cycles / s.frequency
        u = tau / length if rising else (T - tau) / length
        inside = (u >= 0.0) & (u < 1.0)
        r, dr, ddr, dddr = septic(np.clip(u, 0.0, 1.0))
        sign = 1.0 if rising else -1.0
        a = np.where(inside, r, a)
        da = np.where(inside, sign * dr / length, da)
        dda = np.where(inside, ddr / length ** 2, dda)
        ddda = np.where(inside, sign * dddr / length ** 3, ddda)
    return a, da, dda, ddda


def layout(test: TestDefinition, start: float, rig: RigLimits) -> Program:
    """The steps of ``test`` in time from the level ``start`` [m], each checked against
    ``rig``; raises :class:`TestFileError` naming the first step that breaks a rule."""
    if not rig.position_min <= start <= rig.position_max:
        raise TestFileError(f"the test starts at {start:g} m, outside the soft limits "
                            f"[{rig.position_min:g}, {rig.position_max:g}] m")
    segments: list[Segment] = []
    _, end, cycles = _segments(test.steps, "steps", start, 0.0, 0, segments)
    seen: set[tuple[int, ...]] = set()
    for seg in segments:  # a repeat's copies share their shape: each checked once
        key = (id(seg.step), round(seg.start * 1e9))
        if key not in seen:
            seen.add(key)
            _check(seg, rig)
    if not rig.position_min <= test.safe_level <= rig.position_max:
        raise TestFileError(f"test.safe_level = {test.safe_level:g} m: outside the soft "
                            f"limits [{rig.position_min:g}, {rig.position_max:g}] m")
    return Program(test, segments, start, end, cycles, rig.control_rate)
