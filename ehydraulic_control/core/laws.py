"""Control laws of the paper: force loop (22), near-IO (30), cascade (31)+(22), PID.

Each law has one implementation: a compiled kernel of floats (used as is by
the batch simulator) and a small class that keeps its state (previous sign,
derivative filters, integrators) for the offline runner and the nodes.
Conventions: e = x_p − x_d, ī_v = i_v − i_v,off, SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from ehydraulic_control.core.limits import saturate
from ehydraulic_control.core.model import (
    GRAVITY,
    I_V_OFF,
    M_P,
    acceleration,
    f_F,
    friction,
    friction_slope,
    g_F_branches,
    pressure_force,
)
from ehydraulic_control.core.rig import RigParameters

__all__ = [
    "SIGN_RULES",
    "CascadeController",
    "CascadeGains",
    "ControlOutput",
    "ForceController",
    "IOGains",
    "Measurement",
    "NearIOController",
    "PIDController",
    "PIDGains",
    "ReferenceSample",
    "SettingsError",
    "cascade_force_demand",
    "filtered_derivative",
    "first_sample_derivative",
    "force_rate_target",
    "friction_rate",
    "highpass_alpha",
    "io_force_rate_target",
    "linearizing_current",
    "pid_current",
]

SIGN_EXACT = 0
SIGN_PREVIOUS = 1
SIGN_RULES: dict[str, int] = {"exact": SIGN_EXACT, "previous": SIGN_PREVIOUS}

#: g_F below this share of its mid-pressure value is treated as this share
#: (pressures outside p_R..p_S would otherwise make the inversion blow up).
G_F_FLOOR_SHARE = 1e-3


class SettingsError(ValueError):
    """A controller setting (a gain, a limit, an interlock's action, the sample-rate law's
    additions) breaks its rule."""


def check_positive(name: str, value: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SettingsError(f"{name} = {value!r} must be a number in {unit}")
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise SettingsError(f"{name} = {value} {unit} must be positive and finite")
    return value


@dataclass(frozen=True)
class CascadeGains:
    """Cascade gains: inner force loop k_o [1/s], outer loop k_p [N/m], k_v [N·s/m]."""

    k_o: float
    k_p: float
    k_v: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "k_o", check_positive("k_o", self.k_o, "1/s"))
        object.__setattr__(self, "k_p", check_positive("k_p", self.k_p, "N/m"))
        object.__setattr__(self, "k_v", check_positive("k_v", self.k_v, "N·s/m"))


@dataclass(frozen=True)
class IOGains:
    """Near-IO gains of Eq. (29): k1 [1/s³], k2 [1/s²], k3 [1/s]."""

    k1: float
    k2: float
    k3: float

    def __post_init__(self) -> None:
        for name, unit in (("k1", "1/s³"), ("k2", "1/s²"), ("k3", "1/s")):
            object.__setattr__(self, name, check_positive(name, getattr(self, name), unit))
        if self.k3 * self.k2 <= self.k1:
            raise SettingsError(
                f"k1 = {self.k1:.4g}, k2 = {self.k2:.4g}, k3 = {self.k3:.4g}: "
                f"e''' + k3 ë + k2 ė + k1 e = 0 is unstable (needs k3·k2 > k1)"
            )


class Measurement(NamedTuple):
    """One sample of the rig's sensors (SI units)."""

    x_p: float
    v_p: float
    p_b: float
    p_t: float
    p_S: float
    p_R: float


class ReferenceSample(NamedTuple):
    """Desired position and its first three time derivatives [m, m/s, m/s², m/s³]."""

    x: float
    dx: float
    ddx: float
    dddx: float


class ControlOutput(NamedTuple):
    """What a law computed in one cycle.

    ``i_v`` is the applied (saturated) current [A], ``i_unsat`` the law's
    value before saturation, ``w`` the commanded force rate Ḟ_p [N/s] of the
    linearised loop (v of Eq. (19)), ``F_pd``/``dF_pd`` the desired force and
    its rate (cascade and force loops; NaN otherwise), ``sign`` the g_F branch.
    """

    i_v: float
    i_unsat: float
    w: float
    F_pd: float
    dF_pd: float
    sign: float


# ---------------------------------------------------------------- kernels


@njit(cache=True)
def linearizing_current(w: float, x_p: float, v_p: float, p_b: float, p_t: float,
                        p_S: float, p_R: float, sign_rule: int, prev_sign: float,
                        g_min: float, rig_vec: np.ndarray) -> tuple[float, float]:
    """Current i_v that makes Ḟ_p = w: Eq. (18), ī_v = (w − f_F)/g_F.

    ``sign_rule`` picks the g_F branch: exact, sgn(ī_v) = sgn(w − f_F)
    (both branches positive, docs/design.md, Physics), or previous, the paper's sign of
    the previous sample. Returns (i_v [A], sign of the ī_v computed).
    """
    drift = f_F(x_p, v_p, p_b, p_t, rig_vec)
    g_pos, g_neg = g_F_branches(x_p, p_b, p_t, p_S, p_R, rig_vec)
    if sign_rule == SIGN_EXACT:
        branch = 1.0 if w - drift >= 0.0 else -1.0
    else:
        branch = prev_sign
    g = g_pos if branch >= 0.0 else g_neg
    if g < g_min:
        g = g_min
    ibar = (w - drift) / g
    return ibar + rig_vec[I_V_OFF], (1.0 if ibar >= 0.0 else -1.0)


@njit(cache=True)
def force_rate_target(F_pd: float, dF_pd: float, k_o: float, p_b: float, p_t: float,
                      rig_vec: np.ndarray) -> float:
    """Force loop, Eq. (20): v = Ḟ_p,d − k_o (F_p − F_p,d) [N/s]."""
    return dF_pd - k_o * (pressure_force(p_b, p_t, rig_vec) - F_pd)


@njit(cache=True)
def friction_rate(v_p: float, a_p: float, slope_max: float, rig_vec: np.ndarray) -> float:
    """Ḟ_f = (dF_f/dv) ẍ_p with the slope bounded by ``slope_max`` [N·s/m] (inf: the paper).

    The smooth Coulomb/Stribeck term has the slope F_s/v_ε + σ at v = 0
    (1.5e5 N·s/m on the default rig_vec); bounded, it no longer injects a huge
    feedforward from a sampled or noisy ẍ_p near a velocity reversal.
    """
    slope = friction_slope(v_p, rig_vec)
    if slope > slope_max:
        slope = slope_max
    return slope * a_p


@njit(cache=True)
def io_force_rate_target(k1: float, k2: float, k3: float, x_d: float, dx_d: float,
                         ddx_d: float, dddx_d: float, x_p: float, v_p: float, p_b: float,
                         p_t: float, F_L: float, dF_L: float, rig_vec: np.ndarray,
                         slope_max: float = math.inf) -> float:
    """Near-IO position law, Eqs. (28), (30), as a force-rate target [N/s].

    w = m_p (x_d''' − k3 ë − k2 ė − k1 e) + Ḟ_f + Ḟ_L, so that (w − f_F)/g_F is
    Eq. (30). ẍ_p comes from the measured pressures (Eq. (9)) and
    Ḟ_f = (dF_f/dv) ẍ_p.
    """
    a_p = acceleration(v_p, p_b, p_t, F_L, rig_vec)
    e = x_p - x_d
    de = v_p - dx_d
    dde = a_p - ddx_d
    dF_f = friction_rate(v_p, a_p, slope_max, rig_vec)
    return rig_vec[M_P] * (dddx_d - k3 * dde - k2 * de - k1 * e) + dF_f + dF_L


@njit(cache=True)
def cascade_force_demand(k_p: float, k_v: float, x_d: float, dx_d: float, ddx_d: float,
                         dddx_d: float, x_p: float, v_p: float, p_b: float, p_t: float,
                         F_L: float, dF_L: float, rig_vec: np.ndarray,
                         slope_max: float = math.inf) -> tuple[float, float]:
    """Outer loop, Eq. (31): F_p,d [N] and its analytic rate Ḟ_p,d [N/s].

    F_p,d = m_p ẍ_d − k_v ė − k_p e + F_L + F_f + m_p g;
    Ḟ_p,d = m_p x_d''' − k_v ë − k_p ė + Ḟ_L + Ḟ_f with ẍ_p from the pressures.
    """
    m = rig_vec[M_P]
    a_p = acceleration(v_p, p_b, p_t, F_L, rig_vec)
    e = x_p - x_d
    de = v_p - dx_d
    dde = a_p - ddx_d
    F_pd = m * ddx_d - k_v * de - k_p * e + F_L + friction(v_p, rig_vec) + m * rig_vec[GRAVITY]
    dF_pd = m * dddx_d - k_v * dde - k_p * de + dF_L + friction_rate(v_p, a_p, slope_max, rig_vec)
    return F_pd, dF_pd


@njit(cache=True)
def filtered_derivative(value: float, previous: float, filtered: float, tau: float,
                        dt: float) -> float:
    """Backward difference through a first-order low-pass, s/(τ s + 1), backward Euler."""
    return (tau * filtered + value - previous) / (tau + dt)


@njit(cache=True)
def first_sample_derivative(value: float, previous: float, filtered: float, tau: float,
                            dt: float) -> float:
    """:func:`filtered_derivative` whose first sample (``previous`` NaN) gives no kick."""
    if previous != previous:
        previous = value
    return filtered_derivative(value, previous, filtered, tau, dt)


ANTI_WINDUP_CODES = {"back_calculation": 0, "conditional": 1, "none": 2}


@njit(cache=True)
def pid_current(e: float, e_prev: float, dx_d: float, integral: float, d_term: float,
                p: float, i: float, d: float, ff: float, tau: float, dt: float,
                i_off: float, i_rated: float, anti_windup: int, tracking_time: float,
                ddx_d: float = 0.0, aff: float = 0.0, F_p: float = 0.0,
                F_prev: float = math.nan, dp_term: float = 0.0, dp: float = 0.0,
                dp_alpha: float = 0.0) -> tuple[float, float, float, float, float]:
    """PID baseline step: (i_v [A], u unsaturated [A], new integral, new D term,
    new ΔP term).

    u = p e + ∫ + D + ff ẋ_d + aff ẍ_d − dp·HP(F_p) + i_v,off with e = x_d − x_p,
    the D term filtered by τ; anti-windup 0 back-calculation, 1 conditional, 2
    none. The ΔP stabilisation feeds back the load force F_p = A_b p_b − A_t p_t
    through a first-order high-pass (y_k = α (y_(k−1) + F_k − F_(k−1))): it damps
    the oil column and ignores a static load. ``e_prev`` (``F_prev``) NaN, the
    first sample, is taken as ``e`` (``F_p``): no derivative kick.
    """
    if e_prev != e_prev:
        e_prev = e
    if F_prev != F_prev:
        F_prev = F_p
    d_term = (tau * d_term + d * (e - e_prev)) / (tau + dt)
    dp_term = dp_alpha * (dp_term + F_p - F_prev)
    u = p * e + integral + d_term + ff * dx_d + aff * ddx_d - dp * dp_term + i_off
    i_v = saturate(u, i_rated)
    if anti_windup == 0:
        integral += dt * (i * e + (i_v - u) / tracking_time)
    elif anti_windup == 1:
        if i_v == u or (u > i_v and e < 0.0) or (u < i_v and e > 0.0):
            integral += dt * i * e
    else:
        integral += dt * i * e
    return i_v, u, integral, d_term, dp_term


def highpass_alpha(cutoff_hz: float, dt: float) -> float:
    """α of the first-order high-pass of ``cutoff_hz`` sampled at ``dt``: τ/(τ + dt)."""
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    return tau / (tau + dt)


# ---------------------------------------------------------------- classes


def _sign_rule_code(sign_rule: str) -> int:
    if sign_rule not in SIGN_RULES:
        raise SettingsError(f"sign_rule = {sign_rule!r} must be one of {sorted(SIGN_RULES)}")
    return SIGN_RULES[sign_rule]


def g_floor(rig: RigParameters) -> float:
    mid = 0.5 * (rig.p_S + rig.p_R)
    g_pos, g_neg = g_F_branches(0.0, mid, mid, rig.p_S, rig.p_R, rig.vector())
    return G_F_FLOOR_SHARE * min(g_pos, g_neg)


def _check_dt(dt: float) -> float:
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0.0):
        raise SettingsError(f"dt = {dt!r} s must be positive and finite")
    return float(dt)


class _LinearizingLaw:
    """Shared state of the laws that invert Eq. (15): rig, sign rule, saturation."""

    def __init__(self, rig: RigParameters, dt: float, sign_rule: str) -> None:
        self.rig = rig
        self.dt = _check_dt(dt)
        self._rig_vector = rig.vector()
        self._sign_rule = _sign_rule_code(sign_rule)
        self.sign_rule = sign_rule
        self._g_min = g_floor(rig)
        self._prev_sign = math.nan

    def reset(self) -> None:
        """Forget the previous sample (sign memory, filters)."""
        self._prev_sign = math.nan

    def law_state(self) -> np.ndarray:
        """The law's continuous internal states (what a linearisation perturbs)."""
        return np.zeros(0)

    def set_law_state(self, values: np.ndarray) -> None:
        """Set what :meth:`law_state` returns."""

    def _current(self, w: float, m: Measurement) -> tuple[float, float, float]:
        # The first sample has no previous sign: it takes the exact one.
        rule = SIGN_EXACT if self._prev_sign != self._prev_sign else self._sign_rule
        i_unsat, sign = linearizing_current(
            w, m.x_p, m.v_p, m.p_b, m.p_t, m.p_S, m.p_R, rule,
            self._prev_sign, self._g_min, self._rig_vector)
        self._prev_sign = sign
        return saturate(i_unsat, self.rig.i_rated), i_unsat, sign


class ForceController(_LinearizingLaw):
    """Near-IO pressure-force tracking controller, Eq. (22).

    ī_v = (Ḟ_p,d − k_o e_F − f_F)/g_F with e_F = F_p − F_p,d; the force error
    then obeys ė_F + k_o e_F = 0 (Eq. (21)).
    """

    def __init__(self, rig: RigParameters, k_o: float, dt: float,
                 sign_rule: str = "exact") -> None:
        super().__init__(rig, dt, sign_rule)
        self.k_o = check_positive("k_o", k_o, "1/s")

    def update(self, F_pd: float, dF_pd: float, m: Measurement) -> ControlOutput:
        """Current for the desired force F_p,d [N] and its rate Ḟ_p,d [N/s]."""
        w = force_rate_target(F_pd, dF_pd, self.k_o, m.p_b, m.p_t, self._rig_vector)
        i_v, i_unsat, sign = self._current(w, m)
        return ControlOutput(i_v, i_unsat, w, F_pd, dF_pd, sign)


class NearIOController(_LinearizingLaw):
    """Near input-output linearising position controller, Eq. (30).

    The error obeys e''' + k3 ë + k2 ė + k1 e = 0 (Eq. (29)). Gains are best
    set from cascade gains by Eq. (35) (:func:`ehydraulic_control.core.tuning.io_gains`).
    """

    def __init__(self, rig: RigParameters, gains: IOGains, dt: float,
                 sign_rule: str = "exact", equivalent: CascadeGains | None = None) -> None:
        super().__init__(rig, dt, sign_rule)
        self.gains = gains
        self.equivalent = equivalent  # the cascade of (35), for F_p,d in the record

    def update(self, ref: ReferenceSample, m: Measurement) -> ControlOutput:
        """Current for the reference sample and the measurement; F_p,d is the equivalent
        cascade's (31) when ``equivalent`` is known (it does not enter the current)."""
        g = self.gains
        rig = self.rig
        w = io_force_rate_target(g.k1, g.k2, g.k3, ref.x, ref.dx, ref.ddx, ref.dddx,
                                 m.x_p, m.v_p, m.p_b, m.p_t, rig.F_L, 0.0,
                                 self._rig_vector)
        i_v, i_unsat, sign = self._current(w, m)
        F_pd = dF_pd = math.nan
        if self.equivalent is not None:
            F_pd, dF_pd = cascade_force_demand(self.equivalent.k_p, self.equivalent.k_v,
                                               ref.x, ref.dx, ref.ddx, ref.dddx, m.x_p,
                                               m.v_p, m.p_b, m.p_t, rig.F_L, 0.0,
                                               self._rig_vector)
        return ControlOutput(i_v, i_unsat, w, F_pd, dF_pd, sign)


DERIVATIVES = ("analytic", "numerical")


class CascadeController(_LinearizingLaw):
    """Cascade: outer position loop (31) feeding the force loop (22).

    ``derivative='analytic'`` differentiates F_p,d through the model (ẍ_p from
    measured pressures, docs/design.md, Physics): identical to :class:`NearIOController`
    with gains from Eq. (35). ``'numerical'`` is the paper's practical
    variant: a backward difference of F_p,d through a first-order low-pass
    with cutoff ``cutoff_hz`` (Ḟ_p,d ≈ s/(τ s + 1) F_p,d, τ = 1/(2π f_c),
    backward Euler).
    """

    def __init__(self, rig: RigParameters, gains: CascadeGains, dt: float,
                 derivative: str = "analytic", cutoff_hz: float = 200.0,
                 sign_rule: str = "exact") -> None:
        super().__init__(rig, dt, sign_rule)
        if derivative not in DERIVATIVES:
            raise SettingsError(f"derivative = {derivative!r} must be one of {DERIVATIVES}")
        self.gains = gains
        self.derivative = derivative
        self.cutoff_hz = check_positive("cutoff_hz", cutoff_hz, "Hz")
        self._tau = 1.0 / (2.0 * math.pi * self.cutoff_hz)
        self._F_pd_prev = math.nan
        self._dF_pd_filtered = 0.0

    def reset(self) -> None:
        super().reset()
        self._F_pd_prev = math.nan
        self._dF_pd_filtered = 0.0

    def law_state(self) -> np.ndarray:
        if self.derivative != "numerical":
            return np.zeros(0)
        return np.array([self._F_pd_prev, self._dF_pd_filtered])

    def set_law_state(self, values: np.ndarray) -> None:
        if self.derivative == "numerical":
            self._F_pd_prev, self._dF_pd_filtered = float(values[0]), float(values[1])

    def update(self, ref: ReferenceSample, m: Measurement) -> ControlOutput:
        """Current for the reference sample and the measurement."""
        g = self.gains
        rig = self.rig
        F_pd, dF_pd = cascade_force_demand(g.k_p, g.k_v, ref.x, ref.dx, ref.ddx, ref.dddx,
                                           m.x_p, m.v_p, m.p_b, m.p_t, rig.F_L, 0.0,
                                           self._rig_vector)
        if self.derivative == "numerical":
            self._dF_pd_filtered = first_sample_derivative(F_pd, self._F_pd_prev,
                                                           self._dF_pd_filtered, self._tau,
                                                           self.dt)
            self._F_pd_prev = F_pd
            dF_pd = self._dF_pd_filtered
        w = force_rate_target(F_pd, dF_pd, g.k_o, m.p_b, m.p_t, self._rig_vector)
        i_v, i_unsat, sign = self._current(w, m)
        return ControlOutput(i_v, i_unsat, w, F_pd, dF_pd, sign)


ANTI_WINDUP = ("back_calculation", "conditional", "none")


@dataclass(frozen=True)
class PIDGains:
    """PID baseline in the style of ros2_control's pid_controller.

    u = p e + i ∫e + d ė_f + ff ẋ_d + aff ẍ_d − dp HP(F_p) with e = x_d − x_p
    (note: the opposite sign of the paper's e), derivative filtered by a
    first-order low-pass of cutoff ``d_filter_hz``. Units: p [A/m],
    i [A/(m·s)], d [A·s/m], ff [A·s/m] (velocity feedforward; 1/K_q for a
    valve of flow gain K_q), aff [A·s²/m] (acceleration feedforward), dp [A/N]
    (ΔP stabilisation, MTS style: the load force F_p through a high-pass of
    ``dp_highpass_hz``, which damps the oil column). aff and dp are 0 (off) by
    default.
    ``anti_windup``: back_calculation (integrator tracks the clamp with time
    constant ``tracking_time_s``), conditional (integration paused while the
    output is clamped and the error pushes further into the clamp), or none.
    """

    p: float
    i: float = 0.0
    d: float = 0.0
    ff: float = 0.0
    d_filter_hz: float = 500.0
    anti_windup: str = "back_calculation"
    tracking_time_s: float = 0.01
    aff: float = 0.0
    dp: float = 0.0
    dp_highpass_hz: float = 2.0

    def __post_init__(self) -> None:
        for name in ("p", "i", "d", "ff", "aff", "dp"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value < 0.0:
                raise SettingsError(f"PID gain {name} = {value!r} must be finite and ≥ 0")
            object.__setattr__(self, name, float(value))
        object.__setattr__(self, "d_filter_hz",
                           check_positive("d_filter_hz", self.d_filter_hz, "Hz"))
        object.__setattr__(self, "tracking_time_s",
                           check_positive("tracking_time_s", self.tracking_time_s, "s"))
        object.__setattr__(self, "dp_highpass_hz",
                           check_positive("dp_highpass_hz", self.dp_highpass_hz, "Hz"))
        if self.anti_windup not in ANTI_WINDUP:
            raise SettingsError(f"anti_windup = {self.anti_windup!r} must be one of {ANTI_WINDUP}")


class PIDController:
    """Position PID baseline with derivative filter, feedforward and anti-windup."""

    def __init__(self, rig: RigParameters, gains: PIDGains, dt: float) -> None:
        self.rig = rig
        self.gains = gains
        self.dt = _check_dt(dt)
        self.reset()

    def reset(self) -> None:
        """Clear the integrator, the derivative filter and the ΔP high-pass."""
        self.integral = 0.0
        self._e_prev = math.nan
        self._d_term = 0.0
        self._F_prev = math.nan
        self._dp_term = 0.0

    def law_state(self) -> np.ndarray:
        """Integral, filtered D term, previous error, ΔP high-pass and its previous
        F_p (what a linearisation perturbs)."""
        return np.array([self.integral, self._d_term, self._e_prev, self._dp_term,
                         self._F_prev])

    def set_law_state(self, values: np.ndarray) -> None:
        (self.integral, self._d_term, self._e_prev, self._dp_term,
         self._F_prev) = (float(v) for v in values)

    def update(self, ref: ReferenceSample, m: Measurement) -> ControlOutput:
        """Current for the reference sample and the measurement."""
        g = self.gains
        e = ref.x - m.x_p
        F_p = self.rig.A_b * m.p_b - self.rig.A_t * m.p_t
        i_v, u, self.integral, self._d_term, self._dp_term = pid_current(
            e, self._e_prev, ref.dx, self.integral, self._d_term, g.p, g.i, g.d, g.ff,
            1.0 / (2.0 * math.pi * g.d_filter_hz), self.dt, self.rig.i_v_off,
            self.rig.i_rated, ANTI_WINDUP_CODES[g.anti_windup], g.tracking_time_s,
            ref.ddx, g.aff, F_p, self._F_prev, self._dp_term, g.dp,
            highpass_alpha(g.dp_highpass_hz, self.dt))
        self._e_prev = e
        self._F_prev = F_p
        return ControlOutput(i_v, u, math.nan, math.nan, math.nan, 1.0 if u >= 0 else -1.0)
