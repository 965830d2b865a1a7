"""The paper's tuning rule: poles → cascade gains → near-IO gains, and back.

Eq. (35): k1 = k_o k_p/m, k2 = (k_p + k_o k_v)/m, k3 = k_o + k_v/m.
Eq. (36): all poles at −a gives k_o = a, k_p = a² m, k_v = 2 a m.
The inverse of (35): k_o is a positive real root of s³ − k3 s² + k2 s − k1
(the magnitude of a real closed-loop pole), k_v = m (k3 − k_o),
k_p = m k2 − k_o k_v (docs/design.md, Physics).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ehydraulic_control.core.laws import CascadeGains, IOGains

__all__ = [
    "Decomposition",
    "TuningError",
    "cascade_decompositions",
    "cascade_gains",
    "describe",
    "io_gains",
    "io_gains_from_poles",
    "io_poles",
]

#: Roots closer than this (relative) are one repeated root.
ROOT_CLUSTER_TOLERANCE = 1e-4


class TuningError(ValueError):
    """No cascade gains reproduce the requested near-IO gains or poles."""


def _positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value <= 0.0:
        raise TuningError(f"{name} = {value!r} must be a positive finite number")
    return float(value)


def cascade_gains(a: float, m_p: float) -> CascadeGains:
    """Cascade gains with all three poles of Eq. (29) at s = −a, Eq. (36).

    Parameters
    ----------
    a : pole magnitude [rad/s]
    m_p : moving mass [kg]

    Examples
    --------
    >>> cascade_gains(250.0, 11.12)
    CascadeGains(k_o=250.0, k_p=695000.0, k_v=5560.0)
    """
    a = _positive("a", a)
    m_p = _positive("m_p", m_p)
    return CascadeGains(k_o=a, k_p=a * a * m_p, k_v=2.0 * a * m_p)


def io_gains(gains: CascadeGains, m_p: float) -> IOGains:
    """Near-IO gains k1, k2, k3 equivalent to cascade gains, Eq. (35)."""
    m_p = _positive("m_p", m_p)
    k_o, k_p, k_v = gains.k_o, gains.k_p, gains.k_v
    return IOGains(k1=k_o * k_p / m_p, k2=(k_p + k_o * k_v) / m_p, k3=k_o + k_v / m_p)


def io_gains_from_poles(poles: tuple[float, float, float] | list[float]) -> IOGains:
    """k1, k2, k3 placing the poles of Eq. (29) at −p_i (p_i > 0 [rad/s])."""
    if len(poles) != 3:
        raise TuningError(f"need three pole magnitudes, got {len(poles)}")
    p1, p2, p3 = (_positive(f"pole {i + 1}", p) for i, p in enumerate(poles))
    return IOGains(k1=p1 * p2 * p3, k2=p1 * p2 + p1 * p3 + p2 * p3, k3=p1 + p2 + p3)


def io_poles(gains: IOGains) -> np.ndarray:
    """Closed-loop poles of Eq. (29): roots of s³ + k3 s² + k2 s + k1 [rad/s]."""
    return np.roots([1.0, gains.k3, gains.k2, gains.k1])


@dataclass(frozen=True)
class Decomposition:
    """One cascade reading of a set of near-IO gains.

    ``inner_pole`` = −k_o; ``outer_poles`` are the roots of m s² + k_v s + k_p;
    ``omega_n`` [rad/s] and ``zeta`` describe that outer loop.
    """

    gains: CascadeGains
    io: IOGains
    inner_pole: float
    outer_poles: tuple[complex, complex]
    omega_n: float
    zeta: float

    def as_dict(self) -> dict[str, object]:
        """Machine-readable form (keys k_o, k_p, k_v, k1, k2, k3, ...)."""
        return {
            "k_o": self.gains.k_o, "k_p": self.gains.k_p, "k_v": self.gains.k_v,
            "k1": self.io.k1, "k2": self.io.k2, "k3": self.io.k3,
            "inner_pole": self.inner_pole,
            "outer_poles": [[p.real, p.imag] for p in self.outer_poles],
            "omega_n": self.omega_n, "zeta": self.zeta,
        }


def _real_root_clusters(coefficients: list[float]) -> list[float]:
    """Real roots of a polynomial, repeated roots merged by their mean.

    A root of multiplicity n is computed with an error of order ε^(1/n);
    the mean of its cluster is accurate to rounding.
    """
    roots = list(np.roots(coefficients))
    derivative = np.polyder(coefficients)
    clusters: list[list[complex]] = []
    for r in roots:
        for cluster in clusters:
            if abs(r - cluster[0]) <= ROOT_CLUSTER_TOLERANCE * max(abs(r), abs(cluster[0])):
                cluster.append(r)
                break
        else:
            clusters.append([r])
    reals = []
    for cluster in clusters:
        mean = complex(np.mean(cluster))
        if abs(mean.imag) <= ROOT_CLUSTER_TOLERANCE * abs(mean):
            root = mean.real
            if len(cluster) == 1:  # simple root: polish with Newton steps
                for _ in range(3):
                    slope = np.polyval(derivative, root)
                    if slope == 0.0:
                        break
                    root -= np.polyval(coefficients, root) / slope
            reals.extend([float(root)] * len(cluster))
    return reals


def describe(gains: CascadeGains, m_p: float) -> Decomposition:
    """The cascade reading of ``gains``: its near-IO gains (35), poles, ω_n and ζ."""
    m_p = _positive("m_p", m_p)
    outer = np.roots([m_p, gains.k_v, gains.k_p])
    return Decomposition(
        gains=gains, io=io_gains(gains, m_p), inner_pole=-gains.k_o,
        outer_poles=(complex(outer[0]), complex(outer[1])),
        omega_n=math.sqrt(gains.k_p / m_p),
        zeta=gains.k_v / (2.0 * math.sqrt(gains.k_p * m_p)))


def cascade_decompositions(io: IOGains, m_p: float) -> list[Decomposition]:
    """All cascade gain sets equivalent to ``io`` by Eq. (35), fastest k_o first.

    Up to three when the poles are real and distinct, one per positive real
    root; a repeated root counts once. Raises :class:`TuningError` when no
    positive real root gives k_p, k_v > 0.
    """
    m_p = _positive("m_p", m_p)
    k1, k2, k3 = io.k1, io.k2, io.k3
    candidates = sorted(set(_real_root_clusters([1.0, -k3, k2, -k1])), reverse=True)
    found: list[Decomposition] = []
    reasons: list[str] = []
    for k_o in candidates:
        if k_o <= 0.0:
            reasons.append(f"root k_o = {k_o:.4g} 1/s is not positive")
            continue
        k_v = m_p * (k3 - k_o)
        k_p = m_p * k2 - k_o * k_v
        if k_v <= 0.0 or k_p <= 0.0:
            reasons.append(f"k_o = {k_o:.4g} 1/s gives k_p = {k_p:.4g} N/m, "
                           f"k_v = {k_v:.4g} N·s/m")
            continue
        found.append(replace(describe(CascadeGains(k_o=k_o, k_p=k_p, k_v=k_v), m_p), io=io))
    if not found:
        why = "; ".join(reasons) if reasons else "s³ − k3 s² + k2 s − k1 has no real root"
        raise TuningError(
            f"no cascade gains reproduce k1 = {k1:.4g}, k2 = {k2:.4g}, k3 = {k3:.4g} "
            f"with m_p = {m_p:.4g} kg: {why}")
    return found
