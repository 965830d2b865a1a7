"""The paper's laws at a rig's sample rate and delay: predictor, sampled-data force loop.

Three additions around the continuous laws (which stay as they are in
:mod:`laws`), each optional:

- **Predictor** over a known transport delay of ``delay`` samples: the
  nominal model (ideal valve) is integrated from the delayed measurement
  over the commands already sent since it was taken, and the law acts on the
  predicted state (Smith-predictor style, with the nonlinear model).
- **Sampled-data force loop**: instead of inverting the instantaneous Ḟ_p
  (Eq. (18)), choose the current that makes the nominal model, integrated
  over the zero-order-hold interval, reach the inner loop's target force at
  the next sample: F_p(t+T) = F_p,d(t+T) + e^(−k_o T) (F_p(t) − F_p,d(t)),
  the exact sampled solution of (21); a few bounded secant steps from the
  continuous inversion.
- **Integral action** on the position error in the outer loop (31):
  F_p,d −= k_i ∫e, Ḟ_p,d −= k_i e, with conditional integration (paused while
  the current is saturated) and a clamp |k_i ∫e| ≤ ``integral_limit`` [N].

The friction-derivative guard (``friction_slope_max``) bounds dF_f/dv in the
Ḟ_f feedforward (:func:`laws.friction_rate`).

**Valve-aware**: with ``valve_bandwidth_hz`` > 0 the nominal model carries
the servovalve's second-order lag; the spool state is estimated from the
commands sent, through that model (exact when the model is), and enters the
prediction and the force loop. ``horizon`` > 0 replaces the one-step force
inversion by the force loop over that many samples through the valve
(:mod:`force_horizon`), with the rate penalty ``rate_penalty``.
"""

from __future__ import annotations

import functools
import math
from collections import deque

import numpy as np

from ehydraulic_control.core.force_horizon import (
    force_targets,
    horizon_current,
    horizon_weights,
)
from ehydraulic_control.core.integrator import PlantOptions, integrate_hold, substeps_for
from ehydraulic_control.core.laws import (
    SIGN_EXACT,
    CascadeGains,
    ControlOutput,
    GainError,
    IOGains,
    Measurement,
    ReferenceSample,
    cascade_force_demand,
    check_positive,
    g_floor,
    io_force_rate_target,
    linearizing_current,
)
from ehydraulic_control.core.limits import saturate
from ehydraulic_control.core.model import F_LOAD, P_R, P_S, g_F_branches, pressure_force
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_control.core.tuning import io_gains

__all__ = ["SAMPLED_STRUCTURES", "SampledController", "check_valve_horizon", "predict_state",
           "sampled_force_current"]

SAMPLED_STRUCTURES = ("io_linearizing", "cascade", "force")
#: Gauss-Newton iterations of the horizon force loop (the model is near linear
#: in the current over a few samples: two reach the fixed point to < 1e-6 N)
HORIZON_ITERATIONS = 2
#: the horizon's weights by (horizon, terminal_share): made once, not every cycle
_horizon_weights = functools.cache(horizon_weights)


@functools.cache
def _nominal_options(valve_bandwidth_hz: float = 0.0, valve_damping: float = 0.7
                     ) -> PlantOptions:
    """The nominal model's options (valve lag or ideal), made once per valve."""
    return PlantOptions(valve_bandwidth_hz=valve_bandwidth_hz, valve_damping=valve_damping)


def check_valve_horizon(dt: float, valve_bandwidth_hz: float, valve_damping: float,
                        horizon: int, horizon_moves: int, rate_penalty: float) -> None:
    """Refuse, with the reason, a nominal valve or horizon the law cannot run (GainError)."""
    if isinstance(horizon, bool) or not (isinstance(horizon, int) and 0 <= horizon <= 50):
        raise GainError(f"horizon = {horizon!r} samples must be an integer in 0..50")
    if isinstance(horizon_moves, bool) or not (isinstance(horizon_moves, int)
                                               and 1 <= horizon_moves <= 10):
        raise GainError(f"horizon_moves = {horizon_moves!r} must be an integer in 1..10")
    if not (math.isfinite(rate_penalty) and rate_penalty >= 0.0):
        raise GainError(f"rate_penalty = {rate_penalty} must be finite and ≥ 0")
    nyquist = 0.5 / check_positive("dt", dt, "s")
    if not (math.isfinite(valve_bandwidth_hz) and 0.0 <= valve_bandwidth_hz < nyquist):
        raise GainError(f"valve_bandwidth_hz = {valve_bandwidth_hz} Hz must be ≥ 0 (0 = "
                        f"ideal valve) and below the sample rate's Nyquist {nyquist:g} Hz: "
                        f"the spool estimate cannot follow a faster valve")
    if not (math.isfinite(valve_damping) and 0.05 <= valve_damping <= 5.0):
        raise GainError(f"valve_damping = {valve_damping} must be in 0.05..5")


def predict_state(m: Measurement, commands, dt: float, n_sub: int, rig_vec: np.ndarray,
                  plant: np.ndarray, spool: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """The nominal state [x_p, v_p, p_b, p_t, i_s, di_s] after ``commands``, one per period.

    ``spool`` is the spool state at the measurement (used when the nominal
    valve has dynamics).
    """
    y = np.array([m.x_p, m.v_p, m.p_b, m.p_t, spool[0], spool[1]])
    for k, i_v in enumerate(commands):
        y = integrate_hold(y, k * dt, float(i_v), rig_vec[F_LOAD], dt, n_sub, rig_vec, plant)
    return y


def sampled_force_current(y: np.ndarray, F_target: float, i_start: float, i_limit: float,
                          dt: float, n_sub: int, rig_vec: np.ndarray, plant: np.ndarray,
                          iterations: int = 4, tolerance: float = 1e-6
                          ) -> tuple[float, float, int]:
    """Current held over ``dt`` that brings the nominal F_p to ``F_target`` [N].

    Secant steps on G(i) = F_p(t + dt; i) − F_target from ``i_start`` (the
    continuous inversion), each iterate clamped to ±``i_limit``; stops when
    |G| < ``tolerance`` N or after ``iterations`` model integrations beyond
    the first. Returns (current [A], final |G| [N], integrations used).
    """
    F_L = rig_vec[F_LOAD]

    def G(i: float) -> float:
        z = integrate_hold(y, 0.0, i, F_L, dt, n_sub, rig_vec, plant)
        return float(pressure_force(z[2], z[3], rig_vec)) - F_target

    i0 = min(max(i_start, -i_limit), i_limit)
    g0 = G(i0)
    used = 1
    if abs(g0) < tolerance:
        return i0, abs(g0), used
    step = max(1e-3 * abs(i0), 1e-7)  # the secant's first step [A]
    i1 = i0 + (step if g0 < 0.0 else -step)
    i1 = min(max(i1, -i_limit), i_limit)
    g1 = G(i1)
    used += 1
    while used <= iterations + 1 and abs(g1) >= tolerance and g1 != g0:
        i2 = i1 - g1 * (i1 - i0) / (g1 - g0)
        i2 = min(max(i2, -i_limit), i_limit)
        i0, g0 = i1, g1
        i1 = i2
        g1 = G(i1)
        used += 1
    return i1, abs(g1), used


class SampledController:
    """Near-IO, cascade or force loop with predictor, sampled-data force loop, integral.

    ``structure``: io_linearizing (gains by Eq. (35)), cascade, or force
    (``update_force``). ``delay``: known transport delay [samples] the
    predictor covers (0 = none). ``sampled``: the sampled-data force loop
    instead of the instantaneous inversion. ``k_i`` [N/(m·s)] integral gain
    (cascade-type structures), ``integral_limit`` [N]. ``friction_slope_max``
    [N·s/m] the Ḟ_f guard. ``valve_bandwidth_hz`` [Hz] and ``valve_damping``:
    the nominal valve (0 Hz = ideal); ``horizon`` [samples] and
    ``rate_penalty`` ρ: the force loop over a horizon (0 = one step);
    ``terminal_share``: the share of the horizon's last samples whose force
    error counts (1 = all; :func:`force_horizon.horizon_weights`). With
    delay 0, sampled False, k_i 0, an infinite slope bound, the ideal valve
    and horizon 0 it computes exactly the continuous law.
    """

    def __init__(self, rig: RigParameters, gains: CascadeGains, dt: float, *,
                 structure: str = "cascade", delay: int = 0, sampled: bool = True,
                 k_i: float = 0.0, integral_limit: float = 2000.0,
                 friction_slope_max: float = math.inf, iterations: int = 4,
                 valve_bandwidth_hz: float = 0.0, valve_damping: float = 0.7,
                 horizon: int = 0, rate_penalty: float = 0.0, horizon_moves: int = 4,
                 terminal_share: float = 1.0) -> None:
        if structure not in SAMPLED_STRUCTURES:
            raise GainError(f"structure = {structure!r} must be one of {SAMPLED_STRUCTURES}")
        if not (isinstance(delay, int) and 0 <= delay <= 50):
            raise GainError(f"delay = {delay!r} samples must be an integer in 0..50")
        if not (math.isfinite(k_i) and k_i >= 0.0):
            raise GainError(f"k_i = {k_i} N/(m·s) must be finite and ≥ 0")
        if not friction_slope_max > 0.0:
            raise GainError(f"friction_slope_max = {friction_slope_max} N·s/m must be > 0")
        check_valve_horizon(dt, valve_bandwidth_hz, valve_damping, horizon, horizon_moves,
                            rate_penalty)
        options = _nominal_options(valve_bandwidth_hz, valve_damping)
        self.rig = rig
        self.gains = gains
        self.dt = check_positive("dt", dt, "s")
        self.structure = structure
        self.delay = delay
        self.sampled = bool(sampled)
        self.k_i = float(k_i)
        self.integral_limit = check_positive("integral_limit", integral_limit, "N")
        self.friction_slope_max = float(friction_slope_max)
        self.iterations = int(iterations)
        self._rig_vector = rig.vector()
        self._plant = options.vector()
        self.valve_bandwidth_hz = float(valve_bandwidth_hz)
        self.valve_damping = float(valve_damping)
        self.horizon = horizon
        self.rate_penalty = float(rate_penalty)
        self.horizon_moves = horizon_moves
        if not 0.0 < terminal_share <= 1.0:
            raise GainError(f"terminal_share = {terminal_share} must be in (0, 1]")
        self.terminal_share = float(terminal_share)
        self._n_sub = substeps_for(self.dt, rig, options)
        self._g_min = g_floor(rig)
        self.last_residual = 0.0
        self.last_F_target = math.nan
        self.reset()

    @property
    def io(self) -> IOGains:
        return io_gains(self.gains, self.rig.m_p)

    def reset(self) -> None:
        """Forget the commands sent and the integral."""
        self._commands: deque[float] = deque([0.0] * self.delay, maxlen=max(self.delay, 1))
        # the nominal spool state at each of the last delay+1 samples (valve lag only)
        self._spools: deque[tuple[float, float]] = deque([(0.0, 0.0)] * (self.delay + 1),
                                                         maxlen=self.delay + 1)
        self.integral = 0.0
        self.last_command = 0.0  # u_{−1} of the horizon's rate penalty
        self.spool_estimate = (0.0, 0.0)  # the nominal spool at the present sample [A, A/s]

    # the closed-loop linearisation of loop_poles.py perturbs these
    def law_state(self) -> np.ndarray:
        """Commands in flight (the predictor's), the integral when k_i > 0, the nominal
        spool at the last delay + 1 samples when the valve has dynamics, the last
        command when the horizon penalises its rate."""
        integral = [self.integral] if self.k_i > 0.0 else []
        spool = [v for pair in self._spools for v in pair] if self.valve_bandwidth_hz > 0.0 \
            else []
        last = [self.last_command] if self.horizon > 0 else []
        return np.array([*list(self._commands)[:self.delay], *integral, *spool, *last])

    def set_law_state(self, values: np.ndarray) -> None:
        self._commands = deque([float(v) for v in values[:self.delay]],
                               maxlen=max(self.delay, 1))
        k = self.delay
        if self.k_i > 0.0:
            self.integral = float(values[k])
            k += 1
        if self.valve_bandwidth_hz > 0.0:
            n = self.delay + 1
            self._spools = deque([(float(values[k + 2 * j]), float(values[k + 2 * j + 1]))
                                  for j in range(n)], maxlen=n)
            k += 2 * n
        if self.horizon > 0:
            self.last_command = float(values[k])

    def _predicted(self, m: Measurement) -> tuple[Measurement, np.ndarray]:
        rig_vec = self._rig_vector.copy()
        rig_vec[P_S], rig_vec[P_R] = m.p_S, m.p_R
        self._y = predict_state(m, list(self._commands)[:self.delay], self.dt, self._n_sub,
                                rig_vec, self._plant, self._spools[0])
        self.spool_estimate = (float(self._y[4]), float(self._y[5]))  # i_s, di_s now
        if self.delay == 0:
            return m, rig_vec
        y = self._y
        return Measurement(float(y[0]), float(y[1]), float(y[2]), float(y[3]), m.p_S,
                           m.p_R), rig_vec

    def _finish(self, i_unsat: float, w: float, F_pd: float, dF_pd: float, sign: float,
                e: float) -> ControlOutput:
        i_v = saturate(i_unsat, self.rig.i_rated)
        if self.k_i > 0.0 and i_v == i_unsat:  # conditional integration
            limit = self.integral_limit / self.k_i
            self.integral = min(max(self.integral + e * self.dt, -limit), limit)
        if self.delay > 0:
            self._commands.append(i_v)
        self.last_command = i_v
        if self.valve_bandwidth_hz > 0.0:  # advance the nominal spool with the command
            z = integrate_hold(self._y, 0.0, i_v, self.rig.F_L, self.dt, self._n_sub,
                               self._pred_rig, self._plant)
            self._spools.append((float(z[4]), float(z[5])))
        return ControlOutput(i_v, i_unsat, w, F_pd, dF_pd, sign)

    def _current(self, m: Measurement, rig_vec: np.ndarray, w: float, F_target: float,
                 F_p: float = math.nan, F_pd: float = math.nan, dF_pd: float = math.nan
                 ) -> tuple[float, float]:
        i0, sign = linearizing_current(w, m.x_p, m.v_p, m.p_b, m.p_t, m.p_S, m.p_R,
                                       SIGN_EXACT, 1.0, self._g_min, rig_vec)
        y = self._y
        if self.horizon > 0:
            g_pos, g_neg = g_F_branches(m.x_p, m.p_b, m.p_t, m.p_S, m.p_R, rig_vec)
            g = max(0.5 * (g_pos + g_neg), self._g_min)  # smooth through ī_v = 0
            targets = force_targets(F_p, F_pd, dF_pd, self.gains.k_o, self.dt, self.horizon)
            self.last_F_target = float(targets[0])
            i, self.last_residual = horizon_current(
                y, targets, _horizon_weights(self.horizon, self.terminal_share),
                self.horizon_moves, self.last_command, i0,
                self.rate_penalty * (g * self.dt) ** 2, 2.0 * self.rig.i_rated, self.dt,
                self._n_sub, rig_vec, self._plant, HORIZON_ITERATIONS)
            self.last_residual = abs(self.last_residual)
            return i, (1.0 if i - self.rig.i_v_off >= 0.0 else -1.0)
        if not self.sampled:
            return i0, sign
        self.last_F_target = F_target
        i, self.last_residual, _ = sampled_force_current(
            y, F_target, i0, 2.0 * self.rig.i_rated, self.dt, self._n_sub, rig_vec,
            self._plant, self.iterations)
        return i, (1.0 if i - self.rig.i_v_off >= 0.0 else -1.0)

    def update(self, ref: ReferenceSample, m: Measurement) -> ControlOutput:
        """Current for the reference sample and the (delayed) measurement."""
        if self.structure == "force":
            raise GainError("the force structure takes update_force(F_pd, dF_pd, m)")
        p, rig_vec = self._predicted(m)
        self._pred_rig = rig_vec
        g = self.gains
        e = p.x_p - ref.x
        F_p = float(pressure_force(p.p_b, p.p_t, rig_vec))
        if self.structure == "io_linearizing" and self.k_i == 0.0:
            io = self.io
            w = io_force_rate_target(io.k1, io.k2, io.k3, ref.x, ref.dx, ref.ddx, ref.dddx,
                                     p.x_p, p.v_p, p.p_b, p.p_t, self.rig.F_L, 0.0, rig_vec,
                                     self.friction_slope_max)
            F_target = F_p + w * self.dt
            # for the record only: the equivalent cascade's F_p,d (35)-(36), as plotted
            F_pd, dF_pd = cascade_force_demand(g.k_p, g.k_v, ref.x, ref.dx, ref.ddx,
                                               ref.dddx, p.x_p, p.v_p, p.p_b, p.p_t,
                                               self.rig.F_L, 0.0, rig_vec,
                                               self.friction_slope_max)
        else:  # cascade (and near-IO with integral action, in its cascade form)
            F_pd, dF_pd = cascade_force_demand(g.k_p, g.k_v, ref.x, ref.dx, ref.ddx,
                                               ref.dddx, p.x_p, p.v_p, p.p_b, p.p_t,
                                               self.rig.F_L, 0.0, rig_vec,
                                               self.friction_slope_max)
            F_pd -= self.k_i * self.integral
            dF_pd -= self.k_i * e
            w = dF_pd - g.k_o * (F_p - F_pd)
            decay = math.exp(-g.k_o * self.dt)
            F_target = F_pd + dF_pd * self.dt + decay * (F_p - F_pd)
        i_unsat, sign = self._current(p, rig_vec, w, F_target, F_p, F_pd, dF_pd)
        return self._finish(i_unsat, w, F_pd, dF_pd, sign, e)

    def update_force(self, F_pd: float, dF_pd: float, m: Measurement) -> ControlOutput:
        """Force structure: current for the desired force F_p,d [N] and its rate [N/s]."""
        p, rig_vec = self._predicted(m)
        self._pred_rig = rig_vec
        F_p = float(pressure_force(p.p_b, p.p_t, rig_vec))
        w = dF_pd - self.gains.k_o * (F_p - F_pd)
        F_target = F_pd + dF_pd * self.dt + math.exp(-self.gains.k_o * self.dt) * (F_p - F_pd)
        i_unsat, sign = self._current(p, rig_vec, w, F_target, F_p, F_pd, dF_pd)
        return self._finish(i_unsat, w, F_pd, dF_pd, sign, 0.0)
