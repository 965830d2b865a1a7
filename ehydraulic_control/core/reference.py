"""Reference generators with analytic derivatives up to the third, and a prefilter.

Every generator maps time t [s] to a :class:`ReferenceSample`
(x_d, ẋ_d, ẍ_d, x_d''') in metres and seconds, as the near-IO law (30)
needs x_d''' and the cascade (31) ẍ_d.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from ehydraulic_control.core.laws import ReferenceSample

__all__ = [
    "Chirp",
    "Hold",
    "ReferenceError",
    "Segments",
    "SetpointPrefilter",
    "Sine",
    "TanhStep",
    "make_reference",
    "reach_problem",
]

#: 10–90 % rise time of ½(1 + tanh(u)) in units of its time constant: 2 artanh(0.8).
TANH_RISE_FACTOR = 2.0 * math.atanh(0.8)


class ReferenceError(ValueError):
    """A reference setting breaks its rule."""


def _finite(name: str, value: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value):
        raise ReferenceError(f"{name} = {value!r} must be a finite number in {unit}")
    return float(value)


def _positive(name: str, value: float, unit: str) -> float:
    value = _finite(name, value, unit)
    if value <= 0.0:
        raise ReferenceError(f"{name} = {value} {unit} must be positive")
    return value


@dataclass(frozen=True)
class Hold:
    """Constant position ``offset`` [m]."""

    offset: float = 0.0

    def __post_init__(self) -> None:
        _finite("offset", self.offset, "m")

    def __call__(self, t: float) -> ReferenceSample:
        return ReferenceSample(self.offset, 0.0, 0.0, 0.0)

    def span(self) -> tuple[float, float]:
        """The lowest and highest x_d [m]."""
        return self.offset, self.offset


@dataclass(frozen=True)
class TanhStep:
    """The paper's smooth step: x_d = offset + A/2 (1 + tanh((t − t_0)/τ)).

    ``rise_time`` is the 10–90 % rise time [s]; τ = rise_time / (2 artanh 0.8).
    """

    amplitude: float = 0.01
    start_time: float = 0.1
    rise_time: float = 0.05
    offset: float = 0.0

    def __post_init__(self) -> None:
        _finite("amplitude", self.amplitude, "m")
        _finite("start_time", self.start_time, "s")
        _positive("rise_time", self.rise_time, "s")
        _finite("offset", self.offset, "m")

    def __call__(self, t: float) -> ReferenceSample:
        tau = self.rise_time / TANH_RISE_FACTOR
        s = math.tanh((t - self.start_time) / tau)
        c = 1.0 - s * s
        half = 0.5 * self.amplitude
        return ReferenceSample(
            self.offset + half * (1.0 + s),
            half * c / tau,
            half * (-2.0 * s * c) / tau**2,
            half * c * (6.0 * s * s - 2.0) / tau**3,
        )

    def span(self) -> tuple[float, float]:
        """The lowest and highest x_d [m]: the offset and offset + A."""
        return min(self.offset, self.offset + self.amplitude), \
            max(self.offset, self.offset + self.amplitude)


@dataclass(frozen=True)
class Chirp:
    """Linear chirp x_d = offset + A sin φ(t), f from ``f0`` to ``f1`` over ``duration``.

    φ = 2π (f0 t + ½ k t²) + phase with k = (f1 − f0)/duration; after
    ``duration`` the frequency stays at f1. Derivatives are exact.
    """

    amplitude: float = 0.005
    f0: float = 0.5
    f1: float = 10.0
    duration: float = 5.0
    offset: float = 0.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        _finite("amplitude", self.amplitude, "m")
        _finite("f0", self.f0, "Hz")
        _finite("f1", self.f1, "Hz")
        _positive("duration", self.duration, "s")
        _finite("offset", self.offset, "m")
        _finite("phase", self.phase, "rad")
        if self.f0 < 0.0 or self.f1 < 0.0:
            raise ReferenceError(f"f0 = {self.f0} Hz and f1 = {self.f1} Hz must be ≥ 0")

    def __call__(self, t: float) -> ReferenceSample:
        k = (self.f1 - self.f0) / self.duration
        if t <= self.duration:
            phi = 2.0 * math.pi * (self.f0 * t + 0.5 * k * t * t) + self.phase
            dphi = 2.0 * math.pi * (self.f0 + k * t)
            ddphi = 2.0 * math.pi * k
        else:
            T = self.duration
            phi = (2.0 * math.pi * (self.f0 * T + 0.5 * k * T * T + self.f1 * (t - T))
                   + self.phase)
            dphi = 2.0 * math.pi * self.f1
            ddphi = 0.0
        a = self.amplitude
        s, c = math.sin(phi), math.cos(phi)
        return ReferenceSample(
            self.offset + a * s,
            a * c * dphi,
            -a * s * dphi**2 + a * c * ddphi,
            -a * c * dphi**3 - 3.0 * a * s * dphi * ddphi,
        )

    def span(self) -> tuple[float, float]:
        """The lowest and highest x_d [m]: offset ± |A|."""
        return self.offset - abs(self.amplitude), self.offset + abs(self.amplitude)


@dataclass(frozen=True)
class Sine:
    """x_d = offset + A sin(2π f t + phase): a chirp of constant frequency."""

    amplitude: float = 0.01
    frequency: float = 2.0
    offset: float = 0.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        _positive("frequency", self.frequency, "Hz")
        object.__setattr__(self, "_chirp", Chirp(self.amplitude, self.frequency,
                                                 self.frequency, 1.0, self.offset,
                                                 self.phase))

    def __call__(self, t: float) -> ReferenceSample:
        return self._chirp(t)  # type: ignore[attr-defined]

    def span(self) -> tuple[float, float]:
        """The lowest and highest x_d [m]: offset ± |A|."""
        return self._chirp.span()  # type: ignore[attr-defined]


def _septic(u: float) -> tuple[float, float, float, float]:
    """7th-order smoothstep s(u) on [0, 1] with zero 1st–3rd derivatives at both ends."""
    u2 = u * u
    u3 = u2 * u
    s = u3 * u * (35.0 - 84.0 * u + 70.0 * u2 - 20.0 * u3)
    ds = 140.0 * u3 * (1.0 - u) ** 3
    dds = 420.0 * u2 * (1.0 - u) ** 2 * (1.0 - 2.0 * u)
    ddds = 840.0 * u * (1.0 - u) * (1.0 - 5.0 * u + 5.0 * u2)
    return s, ds, dds, ddds


@dataclass(frozen=True)
class Segments:
    """Piecewise reference: a list of (target [m], duration [s]) moves from ``offset``.

    Each segment moves from the previous target to its own over its duration
    along a 7th-order smoothstep (a "ramp" with zero velocity, acceleration and
    jerk at both ends); a segment whose target equals the previous one holds.
    After the last segment the last target holds.
    """

    segments: tuple[tuple[float, float], ...] = ((0.01, 0.1), (0.01, 0.2), (0.0, 0.1))
    offset: float = 0.0
    _starts: tuple[float, ...] = field(default=(), repr=False, compare=False)

    def __post_init__(self) -> None:
        _finite("offset", self.offset, "m")
        if not self.segments:
            raise ReferenceError("segments must hold at least one (target, duration) pair")
        clean = []
        for n, seg in enumerate(self.segments):
            if len(seg) != 2:
                raise ReferenceError(f"segment {n} = {seg!r} must be (target m, duration s)")
            clean.append((_finite(f"segment {n} target", seg[0], "m"),
                          _positive(f"segment {n} duration", seg[1], "s")))
        object.__setattr__(self, "segments", tuple(clean))
        starts = np.concatenate([[0.0], np.cumsum([d for _, d in clean])])
        object.__setattr__(self, "_starts", tuple(float(s) for s in starts))

    def __call__(self, t: float) -> ReferenceSample:
        previous = self.offset
        for (target, duration), start in zip(self.segments, self._starts, strict=False):
            if t < start + duration:
                if t < start:
                    return ReferenceSample(previous, 0.0, 0.0, 0.0)
                s, ds, dds, ddds = _septic((t - start) / duration)
                delta = target - previous
                return ReferenceSample(previous + delta * s, delta * ds / duration,
                                       delta * dds / duration**2, delta * ddds / duration**3)
            previous = target
        return ReferenceSample(previous, 0.0, 0.0, 0.0)

    def span(self) -> tuple[float, float]:
        """The lowest and highest x_d [m]: the smoothstep never passes its ends."""
        points = [self.offset, *(target for target, _ in self.segments)]
        return min(points), max(points)


class SetpointPrefilter:
    """Critically damped 4th-order prefilter ω⁴/(s + ω)⁴ of a setpoint stream.

    Turns arbitrary setpoints r [m] (held between samples) into x_d and its
    first three derivatives. Discretised exactly for a zero-order hold on r
    with period ``dt`` (matrix exponential of the companion form).
    """

    def __init__(self, bandwidth_hz: float, dt: float, initial: float = 0.0) -> None:
        self.bandwidth_hz = _positive("bandwidth_hz", bandwidth_hz, "Hz")
        self.dt = _positive("dt", dt, "s")
        w = 2.0 * math.pi * self.bandwidth_hz
        a = np.zeros((4, 4))
        a[0, 1] = a[1, 2] = a[2, 3] = 1.0
        a[3] = (-w**4, -4.0 * w**3, -6.0 * w**2, -4.0 * w)
        b = np.array([0.0, 0.0, 0.0, w**4])
        m = np.zeros((5, 5))
        m[:4, :4] = a * self.dt
        m[:4, 4] = b * self.dt
        e = expm(m)
        self._phi = e[:4, :4]
        self._gamma = e[:4, 4]
        self.reset(initial)

    def reset(self, position: float) -> None:
        """Rest at ``position`` [m]."""
        self._state = np.array([_finite("position", position, "m"), 0.0, 0.0, 0.0])

    def sample(self) -> ReferenceSample:
        """The present output, without advancing."""
        x = self._state
        return ReferenceSample(float(x[0]), float(x[1]), float(x[2]), float(x[3]))

    def step(self, setpoint: float) -> ReferenceSample:
        """Advance one period with ``setpoint`` held; returns the new sample."""
        setpoint = _finite("setpoint", setpoint, "m")
        self._state = self._phi @ self._state + self._gamma * setpoint
        return self.sample()


REFERENCE_TYPES = ("tanh_step", "sine", "chirp", "hold", "segments")


def make_reference(kind: str, *, amplitude: float = 0.01, offset: float = 0.0,
                   start_time: float = 0.1, rise_time: float = 0.05,
                   frequency: float = 2.0, f1: float = 10.0, duration: float = 5.0,
                   segments: tuple[tuple[float, float], ...] = ()
                   ) -> Hold | TanhStep | Sine | Chirp | Segments:
    """Build a reference by name, the settings the CLI and the controller node share."""
    if kind == "tanh_step":
        return TanhStep(amplitude, start_time, rise_time, offset)
    if kind == "sine":
        return Sine(amplitude, frequency, offset)
    if kind == "chirp":
        return Chirp(amplitude, frequency, f1, duration, offset)
    if kind == "hold":
        return Hold(offset)
    if kind == "segments":
        return Segments(tuple(segments), offset) if segments else Segments(offset=offset)
    raise ReferenceError(f"reference type {kind!r} must be one of {REFERENCE_TYPES}")


def reach_problem(reference: Hold | TanhStep | Sine | Chirp | Segments, low: float,
                  high: float, what: str = "the soft limits") -> str:
    """Why ``reference`` would leave [low, high] [m]; empty when it stays inside.

    The one check of a reference's reach, for the command line and the
    controller; a value far out that fits once read as millimetres gets that
    hint.
    """
    lowest, highest = reference.span()
    if low <= lowest and highest <= high:
        return ""
    worst = highest if highest > high else lowest
    hint = ""
    if abs(worst) > 5.0 * max(abs(low), abs(high)) and low <= lowest * 1e-3 \
            and highest * 1e-3 <= high:  # far out, and it fits as millimetres
        hint = f"; positions are in metres ({worst:g} mm is {worst * 1e-3:g} m)"
    return (f"x_d reaches {worst:g} m, beyond {what} [{low:g}, {high:g}] m{hint}")
