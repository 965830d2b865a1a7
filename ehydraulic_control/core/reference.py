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
    "Excitation",
    "Hold",
    "ReferenceError",
    "Segments",
    "SetpointPrefilter",
    "Sine",
    "TanhStep",
    "make_reference",
    "reach_problem",
    "septic",
    "septic_integral",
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


def septic(u: float) -> tuple[float, float, float, float]:
    """7th-order smoothstep s(u) on [0, 1] with zero 1st–3rd derivatives at both ends, and
    those derivatives; ``u`` a number or a numpy array (the test programs' commands)."""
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
                s, ds, dds, ddds = septic((t - start) / duration)
                delta = target - previous
                return ReferenceSample(previous + delta * s, delta * ds / duration,
                                       delta * dds / duration**2, delta * ddds / duration**3)
            previous = target
        return ReferenceSample(previous, 0.0, 0.0, 0.0)

    def span(self) -> tuple[float, float]:
        """The lowest and highest x_d [m]: the smoothstep never passes its ends."""
        points = [self.offset, *(target for target, _ in self.segments)]
        return min(points), max(points)


def septic_integral(u: float) -> float:
    """∫_0^u of the septic smoothstep (u in [0, 1]): 7u⁵ − 14u⁶ + 10u⁷ − 2.5u⁸; ½ at 1."""
    u5 = u ** 5
    return u5 * (7.0 - 14.0 * u + 10.0 * u * u - 2.5 * u ** 3)


@dataclass(frozen=True)
class Excitation:
    """A reference for identifying the rig (commissioning): it starts and ends at rest.

    In order, from ``offset`` [m]: a hold of ``hold`` s; a multisine of ``tones``
    log-spaced tones over [``f_lo``, ``f_hi``] Hz (Schroeder phases, a low crest
    factor) for ``seconds`` s, faded in and out over a quarter of it at most 1 s by
    the septic smoothstep, scaled so that its peak is at most ``amplitude`` [m]
    and its peak velocity at most ``velocity_max`` [m/s]; a hold; then, for each of
    ``ramp_speeds`` speeds ``ramp_velocity``·4^j [m/s], constant-velocity ramps to
    +``ramp_travel``, to −``ramp_travel`` and back to the offset, with holds
    between (the friction curve in both directions). Each ramp accelerates along
    the septic smoothstep of velocity over at most 0.1 s. Derivatives up to the
    third are exact.
    """

    amplitude: float = 0.005
    offset: float = 0.0
    f_lo: float = 1.0
    f_hi: float = 80.0
    tones: int = 16
    seconds: float = 6.0
    velocity_max: float = 0.1
    ramp_velocity: float = 0.002
    ramp_speeds: int = 3
    ramp_travel: float = 0.02
    hold: float = 0.5
    _pieces: tuple = field(default=(), repr=False, compare=False)
    duration: float = field(default=0.0, init=False, compare=False)  # to the end's rest [s]

    def __post_init__(self) -> None:
        _positive("amplitude", self.amplitude, "m")
        _finite("offset", self.offset, "m")
        _positive("f_lo", self.f_lo, "Hz")
        if not _positive("f_hi", self.f_hi, "Hz") > self.f_lo:
            raise ReferenceError(f"f_hi = {self.f_hi} Hz must be above f_lo = {self.f_lo} Hz")
        if isinstance(self.tones, bool) or not isinstance(self.tones, int) \
                or not 1 <= self.tones <= 200:
            raise ReferenceError(f"tones = {self.tones!r} must be an integer 1..200")
        _positive("seconds", self.seconds, "s")
        _positive("velocity_max", self.velocity_max, "m/s")
        _positive("ramp_velocity", self.ramp_velocity, "m/s")
        if isinstance(self.ramp_speeds, bool) or not isinstance(self.ramp_speeds, int) \
                or not 0 <= self.ramp_speeds <= 6:
            raise ReferenceError(f"ramp_speeds = {self.ramp_speeds!r} must be an integer 0..6")
        _positive("ramp_travel", self.ramp_travel, "m")
        if _finite("hold", self.hold, "s") < 0.0:
            raise ReferenceError(f"hold = {self.hold} s must not be negative")
        k = np.arange(self.tones)
        freqs = self.f_lo * (self.f_hi / self.f_lo) ** (k / max(self.tones - 1, 1))
        omega = 2.0 * np.pi * freqs
        phase = -np.pi * k * (k + 1) / self.tones  # Schroeder
        grid = np.arange(0.0, self.seconds, 1.0 / (80.0 * self.f_hi))
        peak = np.max(np.abs(np.sin(np.outer(grid, omega) + phase).sum(axis=1)))
        peak_rate = np.max(np.abs((np.cos(np.outer(grid, omega) + phase) * omega).sum(axis=1)))
        fade = min(1.0, 0.25 * self.seconds)
        # 2 % over the sampled peaks (a peak between two samples); the fades add at most
        # max|dw/dt| · |x| = 2.1875/fade · |x| to the velocity
        peak, peak_rate = 1.02 * peak, 1.02 * peak_rate
        scale = min(self.amplitude / peak,
                    self.velocity_max / (peak_rate + 2.1875 * peak / fade))
        pieces: list[tuple] = []
        t = self.hold
        pieces.append(("sines", t, t + self.seconds, 0.0, (omega, phase, scale, fade)))
        t += self.seconds + self.hold
        x = 0.0
        for j in range(self.ramp_speeds):
            v = self.ramp_velocity * 4.0 ** j
            for target in (self.ramp_travel, -self.ramp_travel, 0.0):
                distance = target - x
                speed = math.copysign(v, distance)
                ta = min(0.1, 0.25 * abs(distance) / v)
                tc = abs(distance) / v - ta
                pieces.append(("ramp", t, t + 2.0 * ta + tc, x, (speed, ta, tc)))
                t += 2.0 * ta + tc + self.hold
                x = target
        object.__setattr__(self, "_pieces", tuple(pieces))
        object.__setattr__(self, "duration", t)

    def __call__(self, t: float) -> ReferenceSample:
        for kind, t0, t1, base, data in self._pieces:
            if t < t0:
                return ReferenceSample(self.offset + base, 0.0, 0.0, 0.0)
            if t < t1:
                return self._sines(t - t0, data) if kind == "sines" else \
                    self._ramp(t - t0, base, data)
        return ReferenceSample(self.offset, 0.0, 0.0, 0.0)

    def _sines(self, tau: float, data) -> ReferenceSample:
        omega, phase, scale, fade = data
        arg = omega * tau + phase
        s_, c_ = np.sin(arg), np.cos(arg)
        x = scale * float(s_.sum())
        dx = scale * float((c_ * omega).sum())
        ddx = -scale * float((s_ * omega**2).sum())
        dddx = -scale * float((c_ * omega**3).sum())
        # the window w: up over [0, fade], 1, down over the last fade
        if tau < fade:
            w, dw, ddw, dddw = septic(tau / fade)
        elif tau > self.seconds - fade:
            w, dw, ddw, dddw = septic((self.seconds - tau) / fade)
            dw, dddw = -dw, -dddw
        else:
            w, dw, ddw, dddw = 1.0, 0.0, 0.0, 0.0
        dw, ddw, dddw = dw / fade, ddw / fade**2, dddw / fade**3
        return ReferenceSample(self.offset + w * x, dw * x + w * dx,
                               ddw * x + 2.0 * dw * dx + w * ddx,
                               dddw * x + 3.0 * ddw * dx + 3.0 * dw * ddx + w * dddx)

    def _ramp(self, tau: float, base: float, data) -> ReferenceSample:
        """Velocity V (S(τ/Ta) − S((τ − Ta − Tc)/Ta)): accelerate, cruise, stop."""
        speed, ta, tc = data

        def part(u: float) -> tuple[float, float, float, float]:
            if u <= 0.0:
                return 0.0, 0.0, 0.0, 0.0
            if u >= 1.0:
                return 0.5 + (u - 1.0), 1.0, 0.0, 0.0
            s_, ds, dds, _ = septic(u)
            return septic_integral(u), s_, ds, dds

        a = part(tau / ta)
        b = part((tau - ta - tc) / ta)
        return ReferenceSample(self.offset + base + speed * ta * (a[0] - b[0]),
                               speed * (a[1] - b[1]), speed * (a[2] - b[2]) / ta,
                               speed * (a[3] - b[3]) / ta**2)

    def span(self) -> tuple[float, float]:
        """The lowest and highest x_d [m]: the multisine's ±amplitude, the ramps' travel."""
        reach = max(self.amplitude, self.ramp_travel if self.ramp_speeds else 0.0)
        return self.offset - reach, self.offset + reach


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


REFERENCE_TYPES = ("tanh_step", "sine", "chirp", "hold", "segments", "excitation")


def make_reference(kind: str, *, amplitude: float = 0.01, offset: float = 0.0,
                   start_time: float = 0.1, rise_time: float = 0.05,
                   frequency: float = 2.0, f1: float = 10.0, duration: float = 5.0,
                   segments: tuple[tuple[float, float], ...] = (),
                   excitation: dict[str, float] | None = None
                   ) -> Hold | TanhStep | Sine | Chirp | Segments | Excitation:
    """Build a reference by name, the settings the CLI and the controller node share;
    ``excitation``: :class:`Excitation`'s settings besides amplitude and offset."""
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
    if kind == "excitation":
        return Excitation(amplitude, offset, **(excitation or {}))
    raise ReferenceError(f"reference type {kind!r} must be one of {REFERENCE_TYPES}")


def reach_problem(reference: Hold | TanhStep | Sine | Chirp | Segments | Excitation, low: float,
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
