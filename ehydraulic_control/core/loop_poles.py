"""Discrete-time gain validation: closed-loop poles of a law at a rate and a delay.

The nominal model (ideal valve, or the law's nominal valve lag when it has
one: its spool states join the loop's) is linearised at two operating points, at rest
and moving steadily at 2 cm/s (where the friction slope is σ, not the
stiction-like F_s/v_ε of v = 0), together with the law as it runs: zero-order
hold over 1/rate, a transport
delay of whole samples on the measurement, and the law's own states (filters,
integrators, the predictor's command buffer). The closed-loop map
z[k+1] = Φ(z[k]) with z = [x_p, v_p, p_b, p_t at k, k−1, …, k−d; law states]
is differentiated by central differences around its fixed point; its
eigenvalues are the closed-loop poles in z.

The double-acting cylinder has one mode no position or force law acts on: the
pressure level (p_b and p_t rising together, δp_b : δp_t = A_t : A_b, F_p
unchanged), the internal dynamics of the input-output linearisation, which
only leakage damps (here below 1 rad/s). It is identified by its eigenvector,
reported, and only required not to grow.

Acceptance of the other poles, stated in continuous-time terms s = rate·ln z
so that it reads the same at every rate: every pole must decay at least at
``min_decay`` (0.5 rad/s, a 2 s time constant) and every oscillatory pole
must have a damping ratio of at least ``min_damping`` (0.05).
``largest_stable_pole`` scans the tuning rule (36) for the largest a that
passes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ehydraulic_control.core.integrator import PlantOptions, integrate_hold, substeps_for
from ehydraulic_control.core.laws import Measurement, ReferenceSample
from ehydraulic_control.core.model import static_equilibrium
from ehydraulic_control.core.rig import RigParameters

__all__ = ["LoopPoles", "closed_loop_poles", "judge", "largest_stable_pole", "loop_check"]

MIN_DECAY = 0.5
MOVING_VELOCITY = 0.02  # m/s: beyond the Stribeck range, friction slope ≈ σ
MIN_DAMPING = 0.05
STATE_SCALES = (1e-3, 1e-2, 1e5, 1e5)
SPOOL_SCALES = (1e-3, 1.0)  # i_s [A], di_s [A/s]


@dataclass(frozen=True)
class LoopPoles:
    """Closed-loop poles in z, their continuous equivalents, and the verdict."""

    z: np.ndarray
    s: np.ndarray
    radius: float
    problem: str  # empty when acceptable
    internal: complex = 0j  # the pressure-level mode (excluded from the rule)

    @property
    def ok(self) -> bool:
        return not self.problem


def judge(z: np.ndarray, rate: float, min_decay: float = MIN_DECAY,
          min_damping: float = MIN_DAMPING) -> tuple[np.ndarray, str]:
    """Continuous equivalents s = rate·ln z and why they fail the rule (empty: they pass)."""
    radius = float(np.max(np.abs(z))) if z.size else 0.0
    nonzero = z[np.abs(z) > 1e-12]
    s = np.log(nonzero.astype(complex)) * rate
    if radius >= 1.0:
        return s, f"unstable: a closed-loop pole at |z| = {radius:.4f} ≥ 1"
    slow = s[s.real > -min_decay]
    if slow.size:
        worst = slow[np.argmax(slow.real)]
        return s, (f"badly damped: a pole decays at {-worst.real:.3g} rad/s "
                   f"(|z| = {radius:.4f}), slower than {min_decay:g} rad/s")
    osc = s[np.abs(s.imag) > 1e-6 * np.abs(s)]
    if osc.size:
        zeta = -osc.real / np.abs(osc)
        k = int(np.argmin(zeta))
        if zeta[k] < min_damping:
            return s, (f"badly damped: a pole pair at {abs(osc[k].imag) / (2 * math.pi):.1f} "
                       f"Hz has damping {zeta[k]:.3f} < {min_damping:g}")
    return s, ""


def closed_loop_poles(law_factory: Callable[[RigParameters], object], rig: RigParameters,
                      rate: float, delay: int = 0, x_op: float = 0.0, v_op: float = 0.0,
                      valve: tuple[float, float] = (0.0, 0.7),
                      min_damping: float = MIN_DAMPING) -> LoopPoles:
    """Poles of ``law_factory()`` closing the loop on the nominal ``rig`` (module docstring).

    The operating point is rest at ``x_op`` (``v_op`` = 0) or a steady move at
    ``v_op`` [m/s] along the ramp x_d = x_op + v_op·t, where the state is taken
    relative to the ramp. The loop first runs 0.3 s on the operating
    trajectory, so that the plant and the law's states reach it (a loop that
    cannot hold it is reported unstable without linearising). Saturation is
    left out: ``law_factory(rig)`` gets the rig with a 10⁶ times larger
    rated current, so that nothing clamps near the operating point.
    ``valve``: the nominal servovalve (bandwidth [Hz], damping); 0 Hz = ideal.
    ``min_damping``: the damping ratio an oscillatory pole needs to pass.
    """
    if not (math.isfinite(rate) and rate > 0.0):
        raise ValueError(f"rate = {rate!r} Hz must be positive")
    if not (isinstance(delay, int) and 0 <= delay <= 20):
        raise ValueError(f"delay = {delay!r} samples must be an integer in 0..20")
    dt = 1.0 / rate
    options = PlantOptions(valve_bandwidth_hz=valve[0], valve_damping=valve[1])
    plant = options.vector()
    n_now = 6 if valve[0] > 0.0 else 4  # the plant's state now: with the spool
    n_sub = substeps_for(dt, rig, options)
    p_b, p_t, i_eq = static_equilibrium(rig)
    rig = rig.replace(i_rated=rig.i_rated * 1e6)
    rig_vec = rig.vector()
    law = law_factory(rig)

    tau = 0.03  # the move starts smoothly: ẋ_d = v_op (1 − e^(−t/τ))

    def ref(t: float) -> ReferenceSample:
        if v_op == 0.0:
            return ReferenceSample(x_op, 0.0, 0.0, 0.0)
        decay = math.exp(-t / tau)
        return ReferenceSample(x_op + v_op * (t - tau * (1.0 - decay)), v_op * (1.0 - decay),
                               v_op * decay / tau, -v_op * decay / tau ** 2)

    def measurement(x: np.ndarray) -> Measurement:
        return Measurement(float(x[0]), float(x[1]), float(x[2]), float(x[3]), rig.p_S,
                           rig.p_R)

    def relative(x: np.ndarray, t: float) -> np.ndarray:
        return np.array([x[0] - ref(t).x, x[1], x[2], x[3]])

    def absolute(r: np.ndarray, t: float) -> np.ndarray:
        return np.array([r[0] + ref(t).x, r[1], r[2], r[3]])

    # settle: 0.3 s of the closed loop itself on the operating trajectory; a loop
    # that cannot hold it (state leaves the sane region) is unstable outright
    n_settle = int(0.3 * rate)
    states = [np.array([x_op, 0.0, p_b, p_t])] * (delay + 1)
    y = np.array([x_op, 0.0, p_b, p_t, i_eq, 0.0])
    for k in range(n_settle):
        i_v = law.update(ref(k * dt), measurement(states[-1 - delay])).i_unsat
        spool = y[4:] if n_now == 6 else (i_v, 0.0)
        y = integrate_hold(np.array([*y[:4], *spool]), k * dt, float(i_v), rig.F_L, dt,
                           n_sub, rig_vec, plant)
        states.append(y[:4].copy())
        if not (np.all(np.isfinite(y)) and abs(y[0] - ref((k + 1) * dt).x) < 0.005
                and rig.p_R <= y[2] <= rig.p_S and rig.p_R <= y[3] <= rig.p_S):
            where = "at rest" if v_op == 0.0 else f"moving at {v_op:g} m/s"
            return LoopPoles(np.zeros(0), np.zeros(0), math.inf,
                             f"unstable: the nominal loop does not hold its operating point "
                             f"({where}; the error passed 5 mm or a pressure left "
                             f"p_R..p_S after {(k + 1) * dt * 1e3:.0f} ms)")
    t_k = n_settle * dt
    # z = [x_p, v_p, p_b, p_t (, i_s, di_s) now; x_p … p_t at k−1 … k−d; law states]
    n_x = n_now + 4 * delay
    c0 = np.asarray(law.law_state(), dtype=float)
    z0 = np.concatenate([relative(states[-1], t_k), y[4:n_now]]
                        + [relative(states[-1 - j], t_k - j * dt) for j in range(1, delay + 1)]
                        + [c0])

    def measured(z: np.ndarray, j: int) -> np.ndarray:  # the 4 measured states at k − j
        return z[:4] if j == 0 else z[n_now + 4 * (j - 1):n_now + 4 * j]

    def phi(z: np.ndarray) -> np.ndarray:
        law.set_law_state(z[n_x:])
        x_now = absolute(z[:4], t_k)
        seen = absolute(measured(z, delay), t_k - delay * dt)
        i_v = law.update(ref(t_k), measurement(seen)).i_unsat  # linear: no saturation
        spool = z[4:6] if n_now == 6 else (i_v, 0.0)
        y = integrate_hold(np.array([*x_now, *spool]), t_k, float(i_v), rig.F_L, dt,
                           n_sub, rig_vec, plant)
        nxt = relative(y[:4], t_k + dt)
        past = [z[:4], z[n_now:n_x - 4]] if delay else []  # each block one sample older
        return np.concatenate([nxt, y[4:n_now], *past, np.asarray(law.law_state(), dtype=float)])

    scales = np.concatenate([STATE_SCALES, SPOOL_SCALES[:n_now - 4],
                             np.tile(STATE_SCALES, delay), np.maximum(np.abs(c0), 1e-3)])
    n = z0.size
    jac = np.empty((n, n))
    for j in range(n):
        h = 1e-6 * scales[j]
        zp = z0.copy()
        zm = z0.copy()
        zp[j] += h
        zm[j] -= h
        jac[:, j] = (phi(zp) - phi(zm)) / (2.0 * h)
    # eigenvectors in scaled coordinates, so that the blocks compare
    z, vectors = np.linalg.eig(jac * scales[np.newaxis, :] / scales[:, np.newaxis])
    level = np.array([0.0, 0.0, rig.A_t, rig.A_b]) / np.array(STATE_SCALES)
    level /= np.linalg.norm(level)
    align = np.zeros(z.size)
    measured_rows = np.concatenate([np.arange(4), n_now + np.arange(4 * delay)])
    for k in range(z.size):
        v = vectors[measured_rows, k].reshape(delay + 1, 4)
        align[k] = float(np.sum(np.abs(v @ level)) / (np.sum(np.linalg.norm(v, axis=1))
                                                         + 1e-300))
    k_int = int(np.argmax(align))
    internal = complex(z[k_int]) if align[k_int] > 0.9 else 0j
    others = np.delete(z, k_int) if internal else z
    s, problem = judge(others, rate, min_damping=min_damping)
    if internal and abs(internal) > 1.0 + 1e-6:
        problem = problem or f"unstable pressure-level mode at |z| = {abs(internal):.6f}"
    if problem:
        where = "at rest" if v_op == 0.0 else f"moving at {v_op:g} m/s"
        problem = f"{problem} ({where})"
    return LoopPoles(others, s, float(np.max(np.abs(others))), problem, internal)


def loop_check(law_factory: Callable[[RigParameters], object], rig: RigParameters,
               rate: float, delay: int = 0, v_op: float = MOVING_VELOCITY,
               valve: tuple[float, float] = (0.0, 0.7),
               min_damping: float = MIN_DAMPING) -> LoopPoles:
    """:func:`closed_loop_poles` at rest and moving at ``v_op``; the failing one, else rest."""
    rest = closed_loop_poles(law_factory, rig, rate, delay, valve=valve,
                             min_damping=min_damping)
    if not rest.ok:
        return rest
    moving = closed_loop_poles(law_factory, rig, rate, delay, v_op=v_op, valve=valve,
                               min_damping=min_damping)
    return moving if not moving.ok else rest


def largest_stable_pole(make_law: Callable[[float, RigParameters], object],
                        rig: RigParameters, rate: float, delay: int = 0, low: float = 20.0,
                        high: float = 5000.0, valve: tuple[float, float] = (0.0, 0.7)
                        ) -> float:
    """Largest a (all poles at −a by rule (36)) whose loop passes :func:`judge`; 0 if none.

    ``make_law(a, rig)`` returns a fresh law for pole a on ``rig``. Scans a geometric grid
    from ``low`` to ``high``, then bisects between the largest passing point
    and the failing point above it.
    """
    grid = np.geomspace(low, high, 24)
    passing = [bool(loop_check(lambda r, a=a: make_law(a, r), rig, rate, delay,
                               valve=valve).ok) for a in grid]
    if not any(passing):
        return 0.0
    k = max(i for i, ok in enumerate(passing) if ok)
    if k == len(grid) - 1:
        return float(grid[-1])
    lo, hi = float(grid[k]), float(grid[k + 1])
    for _ in range(8):
        mid = math.sqrt(lo * hi)
        if loop_check(lambda r, a=mid: make_law(a, r), rig, rate, delay,
                      valve=valve).ok:
            lo = mid
        else:
            hi = mid
    return lo
