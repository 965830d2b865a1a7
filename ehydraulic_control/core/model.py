"""The paper's actuator model: hydraulics, friction and their derivatives.

Pure, compiled (numba) functions of floats and the rig vector
(:meth:`RigParameters.vector`), shared by the control laws, the plant
integrator and the tests. Coordinates: x_p upward, x_p = 0 at mid stroke,
bottom chamber under the piston. Equation numbers refer to the paper; sign
corrections are those of docs/design.md, Physics.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ehydraulic_control.core.rig import RIG_VECTOR_FIELDS, RigParameters

__all__ = [
    "acceleration",
    "chamber_volumes",
    "f_F",
    "friction",
    "friction_slope",
    "g_F",
    "g_F_branches",
    "leakage_flow",
    "orifice_flows",
    "pressure_derivatives",
    "pressure_force",
    "pressure_force_rate",
    "static_equilibrium",
]

# Indices into the rig vector (compile-time constants for numba).
M_P = RIG_VECTOR_FIELDS.index("m_p")
A_B = RIG_VECTOR_FIELDS.index("A_b")
A_T = RIG_VECTOR_FIELDS.index("A_t")
STROKE = RIG_VECTOR_FIELDS.index("stroke")
V_B0 = RIG_VECTOR_FIELDS.index("V_b0")
V_T0 = RIG_VECTOR_FIELDS.index("V_t0")
BETA_E = RIG_VECTOR_FIELDS.index("beta_e")
P_S = RIG_VECTOR_FIELDS.index("p_S")
P_R = RIG_VECTOR_FIELDS.index("p_R")
C_V1 = RIG_VECTOR_FIELDS.index("C_v1")
C_V2 = RIG_VECTOR_FIELDS.index("C_v2")
C_V3 = RIG_VECTOR_FIELDS.index("C_v3")
C_V4 = RIG_VECTOR_FIELDS.index("C_v4")
I_RATED = RIG_VECTOR_FIELDS.index("i_rated")
I_V_OFF = RIG_VECTOR_FIELDS.index("i_v_off")
C_LEAK = RIG_VECTOR_FIELDS.index("C_L")
F_C = RIG_VECTOR_FIELDS.index("F_c")
F_S = RIG_VECTOR_FIELDS.index("F_s")
V_S = RIG_VECTOR_FIELDS.index("v_s")
SIGMA = RIG_VECTOR_FIELDS.index("sigma")
V_EPS = RIG_VECTOR_FIELDS.index("v_eps")
GRAVITY = RIG_VECTOR_FIELDS.index("g")
F_LOAD = RIG_VECTOR_FIELDS.index("F_L")


@njit(cache=True)
def _signed_sqrt(dp: float) -> float:
    """sgn(Δp)·√|Δp|, the turbulent-orifice pressure term of Eqs. (11), (12)."""
    if dp >= 0.0:
        return math.sqrt(dp)
    return -math.sqrt(-dp)


@njit(cache=True)
def chamber_volumes(x_p: float, rig_vec: np.ndarray) -> tuple[float, float]:
    """Chamber volumes V_b = V_b0 + A_b x_p and V_t = V_t0 − A_t x_p [m³].

    Eqs. (1), (2) with the sign of (14), (16), (17) (docs/design.md, Physics).
    """
    return rig_vec[V_B0] + rig_vec[A_B] * x_p, rig_vec[V_T0] - rig_vec[A_T] * x_p


@njit(cache=True)
def leakage_flow(p_b: float, p_t: float, rig_vec: np.ndarray) -> float:
    """Internal leakage q_i = C_L (p_t − p_b) from top to bottom [m³/s], Eq. (3)."""
    return rig_vec[C_LEAK] * (p_t - p_b)


@njit(cache=True)
def orifice_flows(i_v: float, p_b: float, p_t: float, p_S: float, p_R: float,
                  rig_vec: np.ndarray) -> tuple[float, float]:
    """Valve flows q_b (into bottom) and q_t (out of top) [m³/s], Eqs. (11), (12).

    ``i_v`` is the servovalve current [A]; ī_v = i_v − i_v,off selects the lands.
    """
    ibar = i_v - rig_vec[I_V_OFF]
    if ibar >= 0.0:
        q_b = rig_vec[C_V1] * ibar * _signed_sqrt(p_S - p_b)
        q_t = rig_vec[C_V3] * ibar * _signed_sqrt(p_t - p_R)
    else:
        q_b = rig_vec[C_V2] * ibar * _signed_sqrt(p_b - p_R)
        q_t = rig_vec[C_V4] * ibar * _signed_sqrt(p_S - p_t)
    return q_b, q_t


@njit(cache=True)
def pressure_derivatives(x_p: float, v_p: float, p_b: float, p_t: float, i_v: float,
                         p_S: float, p_R: float, rig_vec: np.ndarray) -> tuple[float, float]:
    """Chamber pressure rates ṗ_b, ṗ_t [Pa/s], Eqs. (1), (2) (corrected V_t).

    ṗ_b = β_e/V_b (q_b − A_b v + q_i),  ṗ_t = β_e/V_t (−q_t + A_t v − q_i).
    """
    V_b, V_t = chamber_volumes(x_p, rig_vec)
    q_b, q_t = orifice_flows(i_v, p_b, p_t, p_S, p_R, rig_vec)
    q_i = leakage_flow(p_b, p_t, rig_vec)
    dp_b = rig_vec[BETA_E] / V_b * (q_b - rig_vec[A_B] * v_p + q_i)
    dp_t = rig_vec[BETA_E] / V_t * (-q_t + rig_vec[A_T] * v_p - q_i)
    return dp_b, dp_t


@njit(cache=True)
def pressure_force(p_b: float, p_t: float, rig_vec: np.ndarray) -> float:
    """Pressure force F_p = A_b p_b − A_t p_t [N], Eq. (7)."""
    return rig_vec[A_B] * p_b - rig_vec[A_T] * p_t


@njit(cache=True)
def pressure_force_rate(x_p: float, v_p: float, p_b: float, p_t: float, i_v: float,
                        p_S: float, p_R: float, rig_vec: np.ndarray) -> float:
    """Ḟ_p = A_b ṗ_b − A_t ṗ_t [N/s] through the pressure dynamics, Eq. (14)."""
    dp_b, dp_t = pressure_derivatives(x_p, v_p, p_b, p_t, i_v, p_S, p_R, rig_vec)
    return rig_vec[A_B] * dp_b - rig_vec[A_T] * dp_t


@njit(cache=True)
def f_F(x_p: float, v_p: float, p_b: float, p_t: float, rig_vec: np.ndarray) -> float:
    """Drift term f_F of Ḟ_p = f_F + g_F ī_v [N/s], Eq. (16) (corrected V_t)."""
    V_b, V_t = chamber_volumes(x_p, rig_vec)
    beta = rig_vec[BETA_E]
    A_b = rig_vec[A_B]
    A_t = rig_vec[A_T]
    return (-v_p * beta * (A_b * A_b / V_b + A_t * A_t / V_t)
            + beta * rig_vec[C_LEAK] * (p_t - p_b) * (A_b / V_b + A_t / V_t))


@njit(cache=True)
def g_F_branches(x_p: float, p_b: float, p_t: float, p_S: float, p_R: float,
                 rig_vec: np.ndarray) -> tuple[float, float]:
    """Input gains g_F for ī_v ≥ 0 and for ī_v < 0 [N/(s·A)], Eq. (17).

    Per-land coefficients: C_v1, C_v3 open for ī_v ≥ 0; C_v2, C_v4 for ī_v < 0.
    Both are positive while p_R < p_b, p_t < p_S.
    """
    V_b, V_t = chamber_volumes(x_p, rig_vec)
    kb = rig_vec[A_B] * rig_vec[BETA_E] / V_b
    kt = rig_vec[A_T] * rig_vec[BETA_E] / V_t
    g_pos = (kb * rig_vec[C_V1] * _signed_sqrt(p_S - p_b)
             + kt * rig_vec[C_V3] * _signed_sqrt(p_t - p_R))
    g_neg = (kb * rig_vec[C_V2] * _signed_sqrt(p_b - p_R)
             + kt * rig_vec[C_V4] * _signed_sqrt(p_S - p_t))
    return g_pos, g_neg


@njit(cache=True)
def g_F(x_p: float, p_b: float, p_t: float, p_S: float, p_R: float, sign: float,
        rig_vec: np.ndarray) -> float:
    """g_F(x_p, p_b, p_t, sgn ī_v) of Eq. (17) for the branch ``sign`` (±1)."""
    g_pos, g_neg = g_F_branches(x_p, p_b, p_t, p_S, p_R, rig_vec)
    return g_pos if sign >= 0.0 else g_neg


@njit(cache=True)
def friction(v_p: float, rig_vec: np.ndarray) -> float:
    """Friction force F_f(v) [N]: Stribeck + Coulomb (tanh-smoothed) + viscous.

    F_f = (F_c + (F_s − F_c) exp(−(v/v_s)²)) tanh(v/v_ε) + σ v  (docs/design.md, Physics).
    """
    stribeck = rig_vec[F_C] + (rig_vec[F_S] - rig_vec[F_C]) * math.exp(-(v_p / rig_vec[V_S]) ** 2)
    return stribeck * math.tanh(v_p / rig_vec[V_EPS]) + rig_vec[SIGMA] * v_p


@njit(cache=True)
def friction_slope(v_p: float, rig_vec: np.ndarray) -> float:
    """dF_f/dv [N·s/m]; Ḟ_f = (dF_f/dv)·v̇ enters Eqs. (24), (31), (34)."""
    v_s = rig_vec[V_S]
    v_eps = rig_vec[V_EPS]
    decay = math.exp(-(v_p / v_s) ** 2)
    stribeck = rig_vec[F_C] + (rig_vec[F_S] - rig_vec[F_C]) * decay
    dstribeck = (rig_vec[F_S] - rig_vec[F_C]) * decay * (-2.0 * v_p / (v_s * v_s))
    th = math.tanh(v_p / v_eps)
    return dstribeck * th + stribeck * (1.0 - th * th) / v_eps + rig_vec[SIGMA]


@njit(cache=True)
def acceleration(v_p: float, p_b: float, p_t: float, F_L: float, rig_vec: np.ndarray) -> float:
    """Piston acceleration v̇ = (F_p − F_L − F_f − m_p g)/m_p [m/s²], Eq. (9)."""
    return (pressure_force(p_b, p_t, rig_vec) - F_L - friction(v_p, rig_vec)
            - rig_vec[M_P] * rig_vec[GRAVITY]) / rig_vec[M_P]


def static_equilibrium(rig: RigParameters, F_L: float | None = None,
                       p_S: float | None = None, p_R: float | None = None
                       ) -> tuple[float, float, float]:
    """Chamber pressures and valve current holding the piston at rest [Pa, Pa, A].

    Zero acceleration, F_p = m_p g + F_L (Eq. (9) at v = 0, where F_f = 0), and
    zero pressure rates: the valve flow of each chamber balances the leakage
    (Eqs. (1)-(3), (11), (12)). Independent of x_p. Raises ``ValueError`` when
    the load cannot be held between p_R and p_S.
    """
    F_L = rig.F_L if F_L is None else F_L
    p_S = rig.p_S if p_S is None else p_S
    p_R = rig.p_R if p_R is None else p_R
    force = rig.m_p * rig.g + F_L
    if not (rig.A_b * p_R - rig.A_t * p_S < force < rig.A_b * p_S - rig.A_t * p_R):
        raise ValueError(f"load m_p·g + F_L = {force:.4g} N cannot be held with "
                         f"p_R = {p_R:.4g} Pa and p_S = {p_S:.4g} Pa")

    def balance(c_b: float, c_t: float, branch_pos: bool) -> tuple[float, float]:
        # c_b² (Δp_b) = c_t² (Δp_t) with both flows at the same current, plus force.
        # positive branch: C_v1²(p_S − p_b) = C_v3²(p_t − p_R)
        # negative branch: C_v2²(p_b − p_R) = C_v4²(p_S − p_t)
        mat = np.empty((2, 2))
        rhs = np.empty(2)
        mat[0] = (rig.A_b, -rig.A_t)
        rhs[0] = force
        if branch_pos:
            mat[1] = (c_b * c_b, c_t * c_t)
            rhs[1] = c_b * c_b * p_S + c_t * c_t * p_R
        else:
            mat[1] = (c_b * c_b, c_t * c_t)
            rhs[1] = c_b * c_b * p_R + c_t * c_t * p_S
        p_b, p_t = np.linalg.solve(mat, rhs)
        return float(p_b), float(p_t)

    # Leakage runs from top to bottom when p_t > p_b; the valve must then drain
    # the bottom (ī_v < 0), else fill it (ī_v ≥ 0).
    p_b, p_t = balance(rig.C_v1, rig.C_v3, True)
    q_i = rig.C_L * (p_t - p_b)
    if q_i <= 0.0:
        ibar = -q_i / (rig.C_v1 * math.sqrt(p_S - p_b))
    else:
        p_b, p_t = balance(rig.C_v2, rig.C_v4, False)
        q_i = rig.C_L * (p_t - p_b)
        ibar = -q_i / (rig.C_v2 * math.sqrt(p_b - p_R))
    return p_b, p_t, ibar + rig.i_v_off
