"""Identification of the rig's parameters from a recorded run (commissioning).

A run records, every sample, the position x_p, the chamber pressures p_b, p_t
and the servovalve current i_v (and the supply pressure where it is measured).
The estimates come in stages that follow the physics, each a least-squares fit
by ``scipy.optimize.least_squares`` on the project's own model
(:mod:`core.model`):

1. **Pressures, valve and delay.** Eqs. (1)-(3), (11), (12) driven by the
   measured position (piecewise linear between samples: the volume change over
   a sample is exact) and by the command through the valve's second-order lag
   and a delay of D whole samples (the sensors' and the command's together).
   Over windows of ``window`` samples, each started from the measured
   pressures, the model runs free and is compared with the measured pressures.
   Free: β_e, C_v1..C_v4, C_L, i_v,off, the valve's bandwidth and damping, and
   what the paper's valve and sensors lack but a rig has (docs/plant.md): the
   spool's lap (a dead band, or an underlap's doubled gain, about the null), the
   play of its hysteresis, and each pressure transducer's offset; D is chosen as
   the delay of least cost among ``delays``.
2. **Friction.** The force balance of Eq. (9), F_f = F_p − m_p (a + g) − F_L,
   on the stretches of constant velocity (the excitation's ramps), where the
   acceleration is small and the friction curve is linear in F_c, F_s and σ
   (with v_s and v_ε kept). Fewer than two speeds: friction is not identified.

Standard errors come from the Jacobian at the optimum, with the covariance
robust to correlation within a window or a ramp (a sandwich summed by
cluster), since a window's residuals share its start's noise. Each parameter
the run cannot see (no ramps: friction; no fast content: the valve) is named
in ``warnings`` and keeps its start value.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit, prange
from scipy.linalg import expm
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from ehydraulic_control.core.integrator import (
    LAP,
    P_FLOOR,
    PlantOptions,
    plant_rhs,
    substeps_for,
    valve_opening,
)
from ehydraulic_control.core.integrator import RANGES as PLANT_RANGES
from ehydraulic_control.core.model import pressure_derivatives
from ehydraulic_control.core.rig import RigParameterError, RigParameters

__all__ = ["FREE", "OFFSETS", "VALVE_SHAPE", "Estimate", "Identification",
           "IdentificationError", "Recording", "identify"]

#: What identify estimates (rig keys, then the valve's); ``--fix`` takes these.
FREE = ("beta_e", "C_v1", "C_v2", "C_v3", "C_v4", "C_L", "i_v_off", "F_c", "F_s", "v_s",
        "sigma", "valve_bandwidth_hz", "valve_damping", "valve_lap_ratio",
        "valve_hysteresis_ratio", "pressure_offset_b", "pressure_offset_t")
_FRICTION = ("F_c", "F_s", "v_s", "sigma")
#: the valve's shape (PlantOptions' names) and the transducers' zeros (SensorOptions')
VALVE_SHAPE = ("valve_lap_ratio", "valve_hysteresis_ratio")
OFFSETS = ("pressure_offset_b", "pressure_offset_t")
_PRESSURE = ("beta_e", "C_v1", "C_v2", "C_v3", "C_v4", "C_L", "i_v_off",
             "valve_bandwidth_hz", "valve_damping", *VALVE_SHAPE, *OFFSETS)
# fitted as logarithms: positive, and a finite-difference step relative to the value
#: how far [log] a log parameter may go from its start value (a factor of 100)
LOG_SPAN = math.log(100.0)
_LOG = frozenset({"beta_e", "C_v1", "C_v2", "C_v3", "C_v4", "C_L", "valve_bandwidth_hz",
                  "F_c", "F_s", "v_s", "sigma"})
VALVE_MAX_HZ = 2000.0  # above this the fit calls the valve ideal at the run's rate
#: the largest pressure transducer offset [Pa] fitted: 5 % of a 20 MPa span is a broken
#: transducer, not one to correct
OFFSET_SPAN = 1.0e6


class IdentificationError(ValueError):
    """The run cannot give what is asked (too short, no motion, saturated, …)."""


@dataclass(frozen=True)
class Recording:
    """A run's samples at a fixed period ``dt`` [s]; a row with a NaN is skipped."""

    dt: float
    x_p: np.ndarray
    p_b: np.ndarray
    p_t: np.ndarray
    i_v: np.ndarray
    p_S: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        rows = [self.x_p, self.p_b, self.p_t, self.i_v]
        if self.p_S is not None:
            rows.append(self.p_S)
        return np.all(np.isfinite(np.vstack(rows)), axis=0)

    @property
    def skipped(self) -> int:
        """Samples with a NaN (never passed to a fit)."""
        return int(np.count_nonzero(~self.valid))


@dataclass(frozen=True)
class Estimate:
    """One parameter: its value, standard error, and whether the run identified it."""

    value: float
    std_error: float = math.nan
    identified: bool = True

    def as_dict(self) -> dict[str, object]:
        return {"value": self.value, "std_error": self.std_error,
                "identified": self.identified}


@dataclass
class Identification:
    """What :func:`identify` found."""

    rig: RigParameters
    valve_bandwidth_hz: float
    valve_damping: float
    delay_samples: int
    estimates: dict[str, Estimate]
    residual_rms: dict[str, float]
    cost_by_delay: dict[int, float]
    warnings: list[str] = field(default_factory=list)
    skipped: int = 0

    @property
    def valve_shape(self) -> dict[str, float]:
        """The spool's lap and hysteresis found (PlantOptions' names)."""
        return {k: self.estimates[k].value for k in VALVE_SHAPE if k in self.estimates}

    @property
    def offsets(self) -> dict[str, float]:
        """The pressure transducers' offsets found [Pa] (SensorOptions' names)."""
        return {k: self.estimates[k].value for k in OFFSETS if k in self.estimates}

    def as_dict(self) -> dict[str, object]:
        return {"rig": self.rig.as_dict(),
                "plant": {"valve_bandwidth_hz": self.valve_bandwidth_hz,
                          "valve_damping": self.valve_damping} | self.valve_shape,
                "sensor": {"delay_samples": self.delay_samples} | self.offsets,
                "estimates": {k: e.as_dict() for k, e in self.estimates.items()},
                "residual_rms": self.residual_rms,
                "cost_by_delay": {str(k): v for k, v in self.cost_by_delay.items()},
                "warnings": self.warnings, "skipped_samples": self.skipped}


# ---------------------------------------------------------------- the valve


def spool_sequence(command: np.ndarray, delay: int, n_sub: int, dt: float,
                   bandwidth_hz: float, damping: float, play: float = 0.0) -> np.ndarray:
    """The spool current at every sub-step: the command held over each sample,
    ``delay`` samples late (the first command before), through the valve's play of
    width ``play`` [A] (hysteresis, as the plant has it: ``start_state_into``) and the
    second-order lag ï_s = ω² (u − i_s) − 2 ζ ω i̇_s, discretised exactly for the
    held input."""
    u = np.concatenate([np.full(delay, command[0]), command[:len(command) - delay]])
    if play > 0.0:
        u = _play(u, 0.5 * play)
    u_sub = np.repeat(u, n_sub)
    if bandwidth_hz >= VALVE_MAX_HZ:
        return np.concatenate([u_sub, u_sub[-1:]])
    w = 2.0 * math.pi * bandwidth_hz
    h = dt / n_sub
    a = np.array([[0.0, 1.0, 0.0], [-w * w, -2.0 * damping * w, w * w], [0.0, 0.0, 0.0]])
    m = expm(a * h)
    return _lag(u_sub, m[0, 0], m[0, 1], m[1, 0], m[1, 1], m[0, 2], m[1, 2])


@njit(cache=True)
def _play(u: np.ndarray, half: float) -> np.ndarray:
    """The play (backlash) operator: the output follows the input only when it is more
    than ``half`` away, from the first input on."""
    out = np.empty_like(u)
    y = u[0]
    for k in range(u.shape[0]):
        y = min(max(y, u[k] - half), u[k] + half)
        out[k] = y
    return out


@njit(cache=True)
def _lag(u: np.ndarray, f00: float, f01: float, f10: float, f11: float, g0: float,
         g1: float) -> np.ndarray:
    out = np.empty(u.shape[0] + 1)
    s0 = u[0]
    s1 = 0.0
    out[0] = s0
    for k in range(u.shape[0]):
        s0, s1 = f00 * s0 + f01 * s1 + g0 * u[k], f10 * s0 + f11 * s1 + g1 * u[k]
        out[k + 1] = s0
    return out


def valve_spool(command: np.ndarray, delay: int, n_sub: int, dt: float,
                values: dict[str, float], i_rated: float, plant: np.ndarray) -> np.ndarray:
    """:func:`spool_sequence` for the fit's ``values``, and ``plant``'s lap set from
    them (the orifices' opening in the free runs)."""
    plant[LAP] = values.get("valve_lap_ratio", 0.0)
    return spool_sequence(command, delay, n_sub, dt, values["valve_bandwidth_hz"],
                          values["valve_damping"],
                          values.get("valve_hysteresis_ratio", 0.0) * i_rated)


def offsets_of(values: dict[str, float]) -> tuple[float, float]:
    """The transducers' offsets [Pa] in ``values`` (0 where absent)."""
    return values.get("pressure_offset_b", 0.0), values.get("pressure_offset_t", 0.0)


# ---------------------------------------------------------------- the pressures


@njit(parallel=True, cache=True)
def _pressure_windows(x: np.ndarray, p_b: np.ndarray, p_t: np.ndarray,
                      spool: np.ndarray, p_S: np.ndarray, p_R: float, dt: float,
                      n_sub: int, starts: np.ndarray, length: int,
                      rig_vec: np.ndarray, plant: np.ndarray, out: np.ndarray) -> None:
    """Each window's free run of Eqs. (1), (2) from its measured start (midpoint rule,
    ``n_sub`` steps a sample), the orifices opened as the spool's lap in ``plant`` has
    them (:func:`core.integrator.valve_opening`); ``out[w, j]`` = (p_b, p_t) at sample
    start + j + 1. The windows are independent: run in parallel (``numba.prange``)."""
    h = dt / n_sub
    for w in prange(starts.shape[0]):
        m0 = starts[w]
        pb = p_b[m0]
        pt = p_t[m0]
        for j in range(length):
            m = m0 + j
            xa = x[m]
            dx = x[m + 1] - xa
            v = dx / dt
            ps = p_S[m]
            for s in range(n_sub):
                k = m * n_sub + s
                i0 = valve_opening(spool[k], rig_vec, plant)
                im = valve_opening(0.5 * (spool[k] + spool[k + 1]), rig_vec, plant)
                d1b, d1t = pressure_derivatives(xa + dx * s / n_sub, v, pb, pt, i0, ps, p_R,
                                                rig_vec)
                pbm = max(pb + 0.5 * h * d1b, 1.0e4)
                ptm = max(pt + 0.5 * h * d1t, 1.0e4)
                d2b, d2t = pressure_derivatives(xa + dx * (s + 0.5) / n_sub, v, pbm, ptm, im,
                                                ps, p_R, rig_vec)
                pb = max(pb + h * d2b, 1.0e4)
                pt = max(pt + h * d2t, 1.0e4)
            out[w, j, 0] = pb
            out[w, j, 1] = pt


class _PressureFit:
    """Residuals of stage 1 for one delay, over the free parameters ``names``."""

    def __init__(self, rec: Recording, start: RigParameters, names: Sequence[str],
                 fixed: dict[str, float], delay: int, window: int, n_sub: int,
                 sigma_p: float) -> None:
        self.rec, self.start, self.names, self.fixed = rec, start, list(names), fixed
        self.delay, self.window, self.n_sub, self.sigma_p = delay, window, n_sub, sigma_p
        n = len(rec.x_p)
        valid = rec.valid
        starts = []
        for m0 in range(delay, n - window - 1, window):
            if valid[m0 - delay:m0 + window + 1].all():
                starts.append(m0)
        self.starts = np.array(starts, dtype=np.int64)
        self.p_S = rec.p_S if rec.p_S is not None else np.full(n, start.p_S)
        self.measured = np.stack([
            np.array([rec.p_b[s + 1:s + window + 1] for s in self.starts]),
            np.array([rec.p_t[s + 1:s + window + 1] for s in self.starts])], axis=-1) \
            if len(starts) else np.empty((0, window, 2))
        self.command = np.nan_to_num(rec.i_v, nan=0.0)
        self.plant = PlantOptions().vector()
        self.out = np.empty((len(starts), window, 2))

    def values(self, theta: np.ndarray) -> dict[str, float]:
        out = dict(self.fixed)
        for name, t in zip(self.names, theta, strict=True):
            out[name] = math.exp(t) if name in _LOG else float(t)
        return out

    def theta0(self, values: dict[str, float]) -> np.ndarray:
        return np.array([math.log(values[n]) if n in _LOG else values[n]
                         for n in self.names])

    def simulate(self, values: dict[str, float]) -> np.ndarray:
        """The windows' pressures as the transducers would read them (offsets added)."""
        rig_keys = {k: v for k, v in values.items() if k in RigParameters.__dataclass_fields__}
        rig = self.start.replace(**rig_keys)
        spool = valve_spool(self.command, self.delay, self.n_sub, self.rec.dt, values,
                            rig.i_rated, self.plant)
        off_b, off_t = offsets_of(values)
        _pressure_windows(self.rec.x_p, self.rec.p_b - off_b, self.rec.p_t - off_t, spool,
                          self.p_S, rig.p_R, self.rec.dt, self.n_sub, self.starts,
                          self.window, rig.vector(), self.plant, self.out)
        self.out[..., 0] += off_b
        self.out[..., 1] += off_t
        return self.out

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        try:
            sim = self.simulate(self.values(theta))
        except RigParameterError:  # a step outside the rig's rules: a large residual
            return np.full(self.measured.size, 1e6)
        r = (sim - self.measured) / self.sigma_p
        return np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6).ravel()


def _robust_covariance(jac: np.ndarray, resid: np.ndarray, clusters: np.ndarray
                       ) -> np.ndarray:
    """(JᵀJ)⁻¹ (Σ_c J_cᵀ r_c r_cᵀ J_c) (JᵀJ)⁻¹: residuals correlated within a cluster.

    Computed on the columns scaled to unit norm: a parameter in pascals beside one in
    logarithms would otherwise fall below the pseudo-inverse's cut-off, with a
    variance of zero."""
    norms = np.linalg.norm(jac, axis=0)
    norms[norms == 0.0] = 1.0
    jac = jac / norms
    bread = np.linalg.pinv(jac.T @ jac)
    meat = np.zeros_like(bread)
    for c in np.unique(clusters):
        g = jac[clusters == c].T @ resid[clusters == c]
        meat += np.outer(g, g)
    n, p = jac.shape
    clusters_n = len(np.unique(clusters))
    scale = clusters_n / max(clusters_n - 1, 1) * (n - 1) / max(n - p, 1)
    return scale * (bread @ meat @ bread) / np.outer(norms, norms)


def _noise_std(signal: np.ndarray) -> float:
    """White measurement noise of a smooth signal: from its third differences."""
    d = np.diff(signal[np.isfinite(signal)], 3)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(20.0))


# ---------------------------------------------------------------- the whole plant


@njit(parallel=True, cache=True)
def _plant_windows(x: np.ndarray, begin: np.ndarray,
                   spool: np.ndarray, dt: float, n_sub: int, starts: np.ndarray,
                   length: int, F_L: float, rig_vec: np.ndarray, plant: np.ndarray,
                   out: np.ndarray) -> None:
    """Each window's free run of the whole plant (Eqs. (1)-(3), (7)-(9), (11), (12),
    :func:`core.integrator.plant_rhs` with the spool as its input) from the measured
    position and the window's start velocity and pressures ``begin[w]``; RK4,
    ``n_sub`` steps a sample; ``out[w, j]`` = (x_p, p_b, p_t) at sample start + j + 1.
    The windows are independent: run in parallel (``numba.prange``), each with its own
    scratch."""
    h = dt / n_sub
    floor = plant[P_FLOOR]
    for w in prange(starts.shape[0]):
        y = np.empty(6)
        tmp = np.empty(6)
        k1 = np.empty(6)
        k2 = np.empty(6)
        k3 = np.empty(6)
        k4 = np.empty(6)
        m0 = starts[w]
        y[0] = x[m0]
        y[1] = begin[w, 0]
        y[2] = begin[w, 1]
        y[3] = begin[w, 2]
        y[4] = 0.0
        y[5] = 0.0
        for j in range(length):
            for s in range(n_sub):
                k = (m0 + j) * n_sub + s
                i0 = spool[k]
                i1 = spool[k + 1]
                im = 0.5 * (i0 + i1)
                plant_rhs(0.0, y, i0, F_L, rig_vec, plant, k1)
                for q in range(4):
                    tmp[q] = y[q] + 0.5 * h * k1[q]
                plant_rhs(0.0, tmp, im, F_L, rig_vec, plant, k2)
                for q in range(4):
                    tmp[q] = y[q] + 0.5 * h * k2[q]
                plant_rhs(0.0, tmp, im, F_L, rig_vec, plant, k3)
                for q in range(4):
                    tmp[q] = y[q] + h * k3[q]
                plant_rhs(0.0, tmp, i1, F_L, rig_vec, plant, k4)
                for q in range(4):
                    y[q] += h / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
                y[2] = max(y[2], floor)
                y[3] = max(y[3], floor)
            out[w, j, 0] = y[0]
            out[w, j, 1] = y[2]
            out[w, j, 2] = y[3]


class _PlantFit:
    """The joint refinement: every parameter at once on the whole plant's free run over
    windows. Each window's start velocity (not measured) and start pressures (measured
    with noise, which a free run through stick-slip would carry along) are parameters
    of their own, as offsets in mm/s and in the pressure noise's units."""

    def __init__(self, rec: Recording, start: RigParameters, names: Sequence[str],
                 fixed: dict[str, float], delay: int, window: int, n_sub: int,
                 sigma_x: float, sigma_p: float, max_windows: int = 200) -> None:
        self.rec, self.start, self.names, self.fixed = rec, start, list(names), fixed
        self.delay, self.window, self.n_sub = delay, window, n_sub
        n = len(rec.x_p)
        valid = rec.valid
        starts = [m0 for m0 in range(max(delay, 3), n - window - 4, window)
                  if valid[m0 - delay:m0 + window + 1].all() and valid[m0 - 3:m0 + 4].all()]
        if len(starts) > max_windows:  # evenly spread: the cost of one evaluation bounded
            starts = [starts[k] for k in np.linspace(0, len(starts) - 1, max_windows)
                      .round().astype(int)]
        self.starts = np.array(starts, dtype=np.int64)
        self.scale = np.array([sigma_x, sigma_p, sigma_p])
        self.measured = np.stack([np.array([a[s + 1:s + window + 1] for s in self.starts])
                                  for a in (rec.x_p, rec.p_b, rec.p_t)], axis=-1)
        x = rec.x_p
        self.v0 = np.array([(x[s - 3] - 9 * x[s - 2] + 45 * x[s - 1] - 45 * x[s + 1]
                             + 9 * x[s + 2] - x[s + 3]) / (-60.0 * rec.dt)
                            for s in self.starts])  # the 7-point central difference
        self.p0 = np.column_stack([rec.p_b[self.starts], rec.p_t[self.starts]]) \
            if len(self.starts) else np.empty((0, 2))
        self.command = np.nan_to_num(rec.i_v, nan=0.0)
        self.plant = PlantOptions().vector()
        self.out = np.empty((len(self.starts), window, 3))

    def split(self, theta: np.ndarray) -> tuple[dict[str, float], np.ndarray]:
        values = dict(self.fixed)
        g = len(self.names)
        for name, t in zip(self.names, theta[:g], strict=True):
            values[name] = math.exp(t) if name in _LOG else float(t)
        begin = np.column_stack([self.v0, self.p0 - np.array(offsets_of(values))])
        if theta.size > g:
            offsets = theta[g:].reshape(-1, 3)
            begin = begin + offsets * np.array([1e-3, self.scale[1], self.scale[1]])
        return values, begin

    def simulate(self, values: dict[str, float], begin: np.ndarray) -> np.ndarray:
        rig = self.start.replace(**{k: v for k, v in values.items()
                                    if k in RigParameters.__dataclass_fields__})
        spool = valve_spool(self.command, self.delay, self.n_sub, self.rec.dt, values,
                            rig.i_rated, self.plant)
        _plant_windows(self.rec.x_p, begin, spool, self.rec.dt,
                       self.n_sub, self.starts, self.window, rig.F_L, rig.vector(),
                       self.plant, self.out)
        off_b, off_t = offsets_of(values)
        self.out[..., 1] += off_b  # as the transducers read them
        self.out[..., 2] += off_t
        return self.out

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        try:
            sim = self.simulate(*self.split(theta))
        except RigParameterError:
            return np.full(self.measured.size, 1e6)
        r = (sim - self.measured) / self.scale
        return np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6).ravel()

    def sparsity(self):
        from scipy.sparse import lil_matrix

        g = len(self.names)
        rows = len(self.starts) * self.window * 3
        m = lil_matrix((rows, g + 3 * len(self.starts)), dtype=int)
        m[:, :g] = 1
        per = self.window * 3
        for w in range(len(self.starts)):
            m[w * per:(w + 1) * per, g + 3 * w:g + 3 * w + 3] = 1
        return m


# ---------------------------------------------------------------- friction


def _friction_fit(rec: Recording, rig: RigParameters, fixed: dict[str, float],
                  smooth: int) -> tuple[dict[str, Estimate], float, list[str]]:
    """Stage 2: F_c, F_s, σ from the force balance on the constant-velocity stretches."""
    names = [n for n in ("F_c", "F_s", "sigma") if n not in fixed]
    valid = rec.valid
    x = np.interp(np.arange(len(rec.x_p)), np.flatnonzero(valid), rec.x_p[valid])
    p_b = np.interp(np.arange(len(rec.x_p)), np.flatnonzero(valid), rec.p_b[valid])
    p_t = np.interp(np.arange(len(rec.x_p)), np.flatnonzero(valid), rec.p_t[valid])
    v = savgol_filter(x, smooth, 3, deriv=1, delta=rec.dt)
    a = savgol_filter(x, smooth, 3, deriv=2, delta=rec.dt)
    f_p = savgol_filter(rig.A_b * p_b - rig.A_t * p_t, smooth, 3)
    # steady over a whole smoothing window: the velocity nearly constant, no acceleration
    # (the excitation's ramps, not the multisine's turning points), no skipped sample
    span = np.lib.stride_tricks.sliding_window_view
    pad = smooth // 2
    v_lo = np.pad(span(v, smooth).min(axis=1), pad, mode="edge")
    v_hi = np.pad(span(v, smooth).max(axis=1), pad, mode="edge")
    a_max = np.pad(span(np.abs(a), smooth).max(axis=1), pad, mode="edge")
    steady = (np.abs(v) > max(3.0 * rig.v_eps, 1e-3)) & (a_max < 0.02) \
        & (v_hi - v_lo < 0.05 * np.abs(v) + 2e-4) & valid
    bad = np.convolve((~valid).astype(float), np.ones(smooth), mode="same") > 0
    steady &= ~bad
    out: dict[str, Estimate] = {}
    warnings: list[str] = []
    speeds = np.unique(np.round(np.log2(np.abs(v[steady]) / 1e-3))) if steady.any() \
        else np.array([])
    if len(speeds) < 2 or np.count_nonzero(steady) < 200:
        for n in ("F_c", "F_s", "sigma"):
            out[n] = Estimate(fixed.get(n, getattr(rig, n)), math.nan, False)
        warnings.append("friction not identified: the run has no constant-velocity ramps "
                        "at two speeds or more (use reference.type: excitation); F_c, F_s "
                        "and sigma keep their start values")
        return out, math.nan, warnings
    vs = v[steady]
    force = f_p[steady] - rig.m_p * (a[steady] + rig.g) - rig.F_L
    # the friction of the velocity as it is, oscillation included (a loop ringing at its
    # hydraulic mode moves ±10 mm/s about a 4 mm/s ramp), smoothed as F_p is: the force
    # balance holds for the smoothed signals since the filter is linear
    v_now = savgol_filter(x, 5, 3, deriv=1, delta=rec.dt)
    th = np.tanh(v_now / rig.v_eps)
    decay = np.exp(-(v_now / rig.v_s) ** 2)
    columns = {name: savgol_filter(c, smooth, 3)[steady] for name, c in
               (("F_c", th * (1.0 - decay)), ("F_s", th * decay), ("sigma", v_now))}
    rhs = force - sum(columns[n] * fixed[n] for n in fixed if n in columns)
    design = np.column_stack([columns[n] for n in names])
    coef, *_ = np.linalg.lstsq(design, rhs, rcond=None)
    resid = rhs - design @ coef
    # a ramp's samples share its pressure noise's slow part: clustered by ramp
    index = np.flatnonzero(steady)
    clusters = np.cumsum(np.diff(index, prepend=index[0]) > 1)
    cov = _robust_covariance(design, resid, clusters)
    for k, n in enumerate(names):
        out[n] = Estimate(float(coef[k]), float(math.sqrt(max(cov[k, k], 0.0))))
    for n in fixed:
        if n in columns:
            out[n] = Estimate(fixed[n], math.nan, True)
    if np.count_nonzero(np.abs(vs) < 2.0 * rig.v_s) < 50:
        warnings.append("F_s poorly identified: no ramp slower than 2 v_s")
    # v_s shapes the curve only below a few v_s: with fewer than two ramp speeds there it
    # trades against F_s (measured: both off by 3-5 standard errors), so it is kept
    slow = np.unique(np.round(np.log2(np.abs(vs[np.abs(vs) < 2.0 * rig.v_s]) / 1e-3)))
    out["v_s"] = Estimate(fixed.get("v_s", rig.v_s), math.nan, len(slow) >= 2)
    if len(slow) < 2 and "v_s" not in fixed:
        warnings.append("v_s kept: the ramps have fewer than two speeds below 2 v_s "
                        f"({2e3 * rig.v_s:.3g} mm/s), where the Stribeck curve shows it")
    return out, float(np.sqrt(np.mean(resid ** 2))), warnings


# ---------------------------------------------------------------- the whole


def identify(rec: Recording, start: RigParameters, fix: Iterable[str] = (),
             delays: Iterable[int] = range(4), window: int = 50, n_sub: int = 4,
             valve_start_hz: float = 150.0, valve_start_damping: float = 0.7,
             smooth: int = 41, joint: bool = True) -> Identification:
    """Estimate the rig from ``rec`` (module docstring), starting from ``start``;
    the keys in ``fix`` keep their start values."""
    fix = list(fix)
    unknown = [k for k in fix if k not in FREE]
    if unknown:
        raise IdentificationError(f"--fix {unknown[0]}: not a parameter identify estimates "
                                  f"(one of {', '.join(FREE)})")
    valid = rec.valid
    if not (math.isfinite(rec.dt) and rec.dt > 0.0):
        raise IdentificationError(f"sample period {rec.dt!r} s: not a positive number")
    if np.count_nonzero(valid) * rec.dt < 2.0:
        raise IdentificationError(f"the run has {np.count_nonzero(valid) * rec.dt:.2f} s of "
                                  f"valid samples; identification needs at least 2 s")
    travel = np.ptp(rec.x_p[valid])
    if travel < 2e-4:
        raise IdentificationError(f"the piston moved {travel * 1e3:.3f} mm: no motion to "
                                  f"identify from (record an excitation run)")
    saturated = np.mean(np.abs(rec.i_v[valid]) >= 0.995 * start.i_rated)
    if saturated > 0.5:
        raise IdentificationError(f"the current is at its limit ±i_rated in "
                                  f"{saturated:.0%} of the run: the valve's coefficients "
                                  f"cannot be seen through saturation")
    values = {k: float(getattr(start, k)) for k in FREE if hasattr(start, k)}
    values["valve_bandwidth_hz"] = valve_start_hz
    values["valve_damping"] = valve_start_damping
    values |= dict.fromkeys((*VALVE_SHAPE, *OFFSETS), 0.0)  # the paper's valve and sensors
    fixed = {k: values[k] for k in fix}
    warnings: list[str] = []
    sigma_p = max(_noise_std(rec.p_b), _noise_std(rec.p_t), 1.0e3)
    # ---- stage 1, per delay
    free = [k for k in _PRESSURE if k not in fixed]
    lower = {"valve_damping": 0.1, "i_v_off": -0.5 * start.i_rated,
             "valve_bandwidth_hz": math.log(10.0)}
    upper = {"valve_damping": 3.0, "i_v_off": 0.5 * start.i_rated,
             "valve_bandwidth_hz": math.log(VALVE_MAX_HZ)}
    for name in VALVE_SHAPE:  # the plant's own ranges (docs/plant.md)
        lower[name], upper[name] = PLANT_RANGES[name][:2]
    for name in OFFSETS:
        lower[name], upper[name] = -OFFSET_SPAN, OFFSET_SPAN
    best = None
    costs: dict[int, float] = {}
    for delay in delays:
        fit = _PressureFit(rec, start, free, {k: values[k] for k in _PRESSURE
                                              if k in fixed}, delay, window, n_sub, sigma_p)
        if len(fit.starts) < 10:
            raise IdentificationError(f"the run has {len(fit.starts)} windows of {window} "
                                      f"valid samples; identification needs 10")
        theta0 = fit.theta0(values)
        # a log parameter within a factor LOG_SPAN of its start: no physical rig is further
        # off its data sheet, and a step past it would overflow exp on a poor fit
        lo = np.array([lower.get(k, t - LOG_SPAN if k in _LOG else -np.inf)
                       for k, t in zip(free, theta0, strict=True)])
        hi = np.array([upper.get(k, t + LOG_SPAN if k in _LOG else np.inf)
                       for k, t in zip(free, theta0, strict=True)])
        theta0 = np.clip(theta0, lo + 1e-9, hi - 1e-9)
        result = least_squares(fit.residuals, theta0, bounds=(lo, hi), x_scale="jac",
                               method="trf", max_nfev=200)
        costs[delay] = float(2.0 * result.cost / max(result.fun.size, 1))
        if best is None or result.cost < best[1].cost:
            best = (fit, result)
    fit, result = best
    found = fit.values(result.x)
    clusters = np.repeat(np.arange(len(fit.starts)), 2 * window)
    cov = _robust_covariance(result.jac, result.fun, clusters)
    estimates: dict[str, Estimate] = {}
    for k, name in enumerate(free):
        se = math.sqrt(max(cov[k, k], 0.0))
        value = found[name]
        estimates[name] = Estimate(value, value * se if name in _LOG else se)
    for name in _PRESSURE:
        if name in fixed:
            estimates[name] = Estimate(fixed[name], math.nan, True)
    if found["valve_bandwidth_hz"] > 0.98 * VALVE_MAX_HZ or \
            estimates.get("valve_bandwidth_hz", Estimate(0.0)).std_error > \
            0.5 * found["valve_bandwidth_hz"]:
        estimates["valve_bandwidth_hz"] = Estimate(found["valve_bandwidth_hz"], math.nan,
                                                   False)
        warnings.append("valve not identified: the run has no content fast enough to see "
                        "its lag (add tones near the valve's bandwidth, or sample faster)")
    simulated = fit.simulate(found)
    resid_p = simulated - fit.measured
    rms = {"p_b": float(np.sqrt(np.mean(resid_p[..., 0] ** 2))),
           "p_t": float(np.sqrt(np.mean(resid_p[..., 1] ** 2))),
           "pressure_noise": sigma_p}
    # ---- stage 2
    rig_keys = {k: v for k, v in found.items() if k in RigParameters.__dataclass_fields__}
    rig = start.replace(**rig_keys)
    off_b, off_t = offsets_of(found)  # the force balance on the pressures as they are
    zeroed = replace(rec, p_b=rec.p_b - off_b, p_t=rec.p_t - off_t)
    friction, friction_rms, more = _friction_fit(zeroed, rig, {k: fixed[k] for k in fixed if
                                                               k in _FRICTION}, smooth)
    if "v_s" not in friction:  # friction not identified at all
        friction["v_s"] = Estimate(fixed.get("v_s", start.v_s), math.nan, False)
    estimates.update(friction)
    rms["friction_force"] = friction_rms
    try:
        rig = rig.replace(**{k: e.value for k, e in friction.items() if k != "v_s"})
    except RigParameterError as exc:
        more.append(f"friction estimate refused by the rig's rules ({exc}); kept the "
                    f"start values")
        rig = rig.replace(F_c=start.F_c, F_s=start.F_s, sigma=start.sigma)
    friction_seen = all(friction[k].identified for k in ("F_c", "F_s", "sigma"))
    v_s_seen = friction["v_s"].identified
    refused = [m for m in more if m.startswith("friction estimate refused")]
    warnings += [m for m in more if m not in refused]
    # ---- the joint refinement on the whole plant
    if not joint:
        warnings += refused
    else:
        found |= {k: getattr(rig, k) for k in _FRICTION}
        seen = [k for k in FREE if k not in fixed and (friction_seen or k not in _FRICTION)
                and (v_s_seen or k != "v_s")]
        sigma_x = max(_noise_std(rec.x_p), 1e-7)
        refined = _refine(rec, rig, seen, {k: found[k] for k in FREE if k not in seen},
                          fit.delay, found, sigma_x, sigma_p, lower, upper, start)
        if refined is None:
            warnings += refused
            warnings.append("the joint refinement did not improve on the staged estimates; "
                            "they are reported as they are")
        else:
            found, estimates_joint, rms_joint = refined
            estimates.update(estimates_joint)
            rms |= rms_joint
            rig = start.replace(**{k: v for k, v in found.items()
                                   if k in RigParameters.__dataclass_fields__})
    return Identification(rig, found["valve_bandwidth_hz"], found["valve_damping"],
                          fit.delay, estimates, rms, costs, warnings, rec.skipped)


FRICTION_GRID = (0.6, 0.8, 1.0, 1.25, 1.6)  # × the start rig's F_c, F_s; σ: 0.6, 1, 1.6


def _friction_grid(fit: _PlantFit, theta0: np.ndarray, names: list[str],
                   start: RigParameters) -> np.ndarray:
    """The start of the joint refinement with the best friction of a grid about the start
    rig's (the cost through stick-slip has local minima: the staged estimate can sit in
    the wrong one when the loop rings)."""
    where = {n: names.index(n) for n in ("F_c", "F_s", "sigma") if n in names}
    if len(where) < 3:
        return theta0
    best, best_cost = theta0, float(np.sum(fit.residuals(theta0) ** 2))
    for a in FRICTION_GRID:
        for b in FRICTION_GRID:
            if b * start.F_s < a * start.F_c:
                continue
            for c in (0.6, 1.0, 1.6):
                theta = theta0.copy()
                theta[where["F_c"]] = math.log(a * start.F_c)
                theta[where["F_s"]] = math.log(b * start.F_s)
                theta[where["sigma"]] = math.log(c * start.sigma)
                cost = float(np.sum(fit.residuals(theta) ** 2))
                if cost < best_cost:
                    best, best_cost = theta, cost
    return best


def _refine(rec: Recording, rig: RigParameters, names: list[str], fixed: dict[str, float],
            delay: int, start_values: dict[str, float], sigma_x: float, sigma_p: float,
            lower: dict[str, float], upper: dict[str, float], about: RigParameters,
            window: int = 50):
    """The joint refinement (:class:`_PlantFit`): the estimates, their standard errors
    (the start velocities profiled out) and the residual RMS per signal; None when the
    refinement does not lower the cost of its start."""
    # RK4 steps as the plant's rule (core.integrator.substeps_for) with room for a
    # stiffer friction than the start's: the free run is as accurate as the plant
    n_sub = max(10, substeps_for(rec.dt, about.replace(F_s=1.5 * max(about.F_s, rig.F_s))))
    fit = _PlantFit(rec, rig, names, fixed, delay, window, n_sub, sigma_x, sigma_p)
    if len(fit.starts) < 10:
        return None
    lo_g = lower
    theta0 = np.concatenate([
        [math.log(start_values[n]) if n in _LOG else start_values[n] for n in names],
        np.zeros(3 * len(fit.starts))])
    g = len(names)
    lo = np.concatenate([[lo_g.get(n, t - LOG_SPAN if n in _LOG else -np.inf)
                          for n, t in zip(names, theta0, strict=False)],
                         np.full(3 * len(fit.starts), -np.inf)])
    hi = np.concatenate([[upper.get(n, t + LOG_SPAN if n in _LOG else np.inf)
                          for n, t in zip(names, theta0, strict=False)],
                         np.full(3 * len(fit.starts), np.inf)])
    theta0 = np.clip(theta0, lo + 1e-9, hi - 1e-9)
    theta0 = _friction_grid(fit, theta0, names, about)
    r0 = fit.residuals(theta0)
    result = least_squares(fit.residuals, theta0, jac_sparsity=fit.sparsity(),
                           bounds=(lo, hi), x_scale="jac", method="trf", tr_solver="lsmr",
                           max_nfev=25)
    if not result.cost < 0.5 * float(r0 @ r0):
        return None
    values, begin = fit.split(result.x)
    jac = result.jac.tocsc()
    j_g = jac[:, :g].toarray()
    per = window * 3
    # Frisch-Waugh: each window's rows without the part its start state explains
    for w in range(len(fit.starts)):
        rows = slice(w * per, (w + 1) * per)
        own = jac[rows, g + 3 * w:g + 3 * w + 3].toarray()
        coef, *_ = np.linalg.lstsq(own, j_g[rows], rcond=None)
        j_g[rows] -= own @ coef
    clusters = np.repeat(np.arange(len(fit.starts)), per)
    cov = _robust_covariance(j_g, result.fun, clusters)
    estimates = {}
    for k, name in enumerate(names):
        se = math.sqrt(max(cov[k, k], 0.0))
        estimates[name] = Estimate(values[name], values[name] * se if name in _LOG else se)
    sim = fit.simulate(values, begin)
    resid = sim - fit.measured
    rms = {"x_p": float(np.sqrt(np.mean(resid[..., 0] ** 2))),
           "p_b": float(np.sqrt(np.mean(resid[..., 1] ** 2))),
           "p_t": float(np.sqrt(np.mean(resid[..., 2] ** 2))), "position_noise": sigma_x}
    return values, estimates, rms


def fit_traces(rec: Recording, result: Identification, first: int, count: int,
               window: int = 50) -> dict[str, np.ndarray]:
    """The model against the run over samples ``first`` .. ``first + count``: the free
    run over windows of ``window`` samples and the one-step prediction, each started
    from the measured state, for x_p, p_b, p_t (for the fit's plot)."""
    out: dict[str, np.ndarray] = {}
    for name, length in (("free_run", window), ("one_step", 1)):
        known = {"valve_bandwidth_hz": result.valve_bandwidth_hz,
                 "valve_damping": result.valve_damping} | result.valve_shape | result.offsets
        fit = _PlantFit(rec, result.rig, [], known, result.delay_samples, length, 10, 1.0,
                        1.0, max_windows=10**9)
        keep = (fit.starts >= first) & (fit.starts < first + count)
        fit.starts, fit.v0, fit.p0 = fit.starts[keep], fit.v0[keep], fit.p0[keep]
        fit.out = np.empty((len(fit.starts), length, 3))
        sim = fit.simulate(*fit.split(np.zeros(0)))
        index = (fit.starts[:, None] + 1 + np.arange(length)[None, :]).ravel()
        trace = np.full((count + window + 1, 3), np.nan)
        trace[index - first] = sim.reshape(-1, 3)
        out[name] = trace[:count]
    return out
