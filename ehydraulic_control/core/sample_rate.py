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

import numpy as np
from numba import njit

from ehydraulic_control.core.force_horizon import (
    force_targets,
    horizon_current,
    horizon_weights,
)
from ehydraulic_control.core.integrator import (
    INTEGRATORS,
    PlantOptions,
    integrate_hold,
    integrate_hold_into,
    regime_step_for,
    substeps_for,
)
from ehydraulic_control.core.laws import (
    SIGN_EXACT,
    CascadeGains,
    ControlOutput,
    IOGains,
    Measurement,
    ReferenceSample,
    SettingsError,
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

__all__ = ["LAW_PARAMETERS", "LAW_STATE", "MAX_DELAY", "SAMPLED_STRUCTURES", "SampledController",
           "check_horizon_integrator", "check_valve_horizon", "law_state_size",
           "predict_state", "sampled_force_current", "sampled_law_step"]

SAMPLED_STRUCTURES = ("io_linearizing", "cascade", "force")
IO_CODE, CASCADE_CODE, FORCE_CODE = range(len(SAMPLED_STRUCTURES))
#: the largest delay [samples] the predictor covers
MAX_DELAY = 50
#: the law's settings as one float vector (:func:`sampled_law_step`; the rig cycle's
#: kernel holds a copy in its settings block)
LAW_PARAMETERS = ("structure", "k_o", "k_p", "k_v", "k1", "k2", "k3", "k_i", "integral_limit",
                  "friction_slope_max", "delay", "sampled", "valve", "horizon",
                  "horizon_moves", "rate_penalty", "iterations", "n_sub", "g_min", "i_rated",
                  "i_v_off", "dt", "F_L", "long_step")
(Q_STRUCTURE, Q_K_O, Q_K_P, Q_K_V, Q_K1, Q_K2, Q_K3, Q_K_I, Q_INTEGRAL_LIMIT,
 Q_FRICTION_SLOPE_MAX, Q_DELAY, Q_SAMPLED, Q_VALVE, Q_HORIZON, Q_HORIZON_MOVES,
 Q_RATE_PENALTY, Q_ITERATIONS, Q_N_SUB, Q_G_MIN, Q_I_RATED, Q_I_V_OFF, Q_DT,
 Q_F_L, Q_LONG_STEP) = range(len(LAW_PARAMETERS))
#: the law's state: these, then the ``delay`` commands in flight (oldest first), then
#: the nominal spool (i_s, di_s) at the last delay + 1 samples (oldest first)
LAW_STATE = ("integral", "last_command", "i_s", "di_s", "residual", "F_target")
L_INTEGRAL, L_LAST_COMMAND, L_I_S, L_DI_S, L_RESIDUAL, L_F_TARGET = range(len(LAW_STATE))
L_COMMANDS = len(LAW_STATE)


def law_state_size(delay: int) -> int:
    """The length of the law's state for ``delay`` samples (:data:`LAW_STATE`)."""
    return L_COMMANDS + delay + 2 * (delay + 1)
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
    """Refuse, with the reason, a nominal valve or horizon the law cannot run (SettingsError)."""
    if isinstance(horizon, bool) or not (isinstance(horizon, int) and 0 <= horizon <= 50):
        raise SettingsError(f"horizon = {horizon!r} samples must be an integer in 0..50")
    if isinstance(horizon_moves, bool) or not (isinstance(horizon_moves, int)
                                               and 1 <= horizon_moves <= 10):
        raise SettingsError(f"horizon_moves = {horizon_moves!r} must be an integer in 1..10")
    if not (math.isfinite(rate_penalty) and rate_penalty >= 0.0):
        raise SettingsError(f"rate_penalty = {rate_penalty} must be finite and ≥ 0")
    nyquist = 0.5 / check_positive("dt", dt, "s")
    if not (math.isfinite(valve_bandwidth_hz) and 0.0 <= valve_bandwidth_hz < nyquist):
        raise SettingsError(f"valve_bandwidth_hz = {valve_bandwidth_hz} Hz must be ≥ 0 (0 = "
                        f"ideal valve) and below the sample rate's Nyquist {nyquist:g} Hz: "
                        f"the spool estimate cannot follow a faster valve")
    if not (math.isfinite(valve_damping) and 0.05 <= valve_damping <= 5.0):
        raise SettingsError(f"valve_damping = {valve_damping} must be in 0.05..5")


def check_horizon_integrator(name: str) -> None:
    """Refuse a horizon integrator that is not one of :data:`integrator.INTEGRATORS`."""
    if name not in INTEGRATORS:
        raise SettingsError(f"horizon_integrator = {name!r} must be one of "
                            f"{', '.join(INTEGRATORS)}")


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


@njit(cache=True)
def _force_miss(y: np.ndarray, i: float, F_target: float, dt: float, n_sub: int,
                rig_vec: np.ndarray, plant: np.ndarray) -> float:
    """G(i) = F_p(t + dt; i) − F_target [N] (:func:`sampled_force_current`)."""
    z = integrate_hold(y, 0.0, i, rig_vec[F_LOAD], dt, n_sub, rig_vec, plant)
    return pressure_force(z[2], z[3], rig_vec) - F_target


@njit(cache=True)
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
    i0 = min(max(i_start, -i_limit), i_limit)
    g0 = _force_miss(y, i0, F_target, dt, n_sub, rig_vec, plant)
    used = 1
    if abs(g0) < tolerance:
        return i0, abs(g0), used
    step = max(1e-3 * abs(i0), 1e-7)  # the secant's first step [A]
    i1 = i0 + (step if g0 < 0.0 else -step)
    i1 = min(max(i1, -i_limit), i_limit)
    g1 = _force_miss(y, i1, F_target, dt, n_sub, rig_vec, plant)
    used += 1
    while used <= iterations + 1 and abs(g1) >= tolerance and g1 != g0:
        i2 = i1 - g1 * (i1 - i0) / (g1 - g0)
        i2 = min(max(i2, -i_limit), i_limit)
        i0, g0 = i1, g1
        i1 = i2
        g1 = _force_miss(y, i1, F_target, dt, n_sub, rig_vec, plant)
        used += 1
    return i1, abs(g1), used


@njit(cache=True)
def sampled_law_step(Q: np.ndarray, L: np.ndarray, rig_vec: np.ndarray, plant: np.ndarray,
                     weights: np.ndarray, x_d: float, dx_d: float, ddx_d: float,
                     dddx_d: float, x_p: float, v_p: float, p_b: float, p_t: float,
                     p_S: float, p_R: float, out: np.ndarray) -> None:
    """One sample of :class:`SampledController`: its parameters ``Q`` (:data:`LAW_PARAMETERS`),
    its state ``L`` (:data:`LAW_STATE`, then the commands in flight and the spools),
    updated in place; ``out`` = i_v, ī_v, w, F_p,d, Ḟ_p,d, sign (:class:`ControlOutput`).

    The force structure takes F_p,d and Ḟ_p,d as ``x_d`` and ``dx_d``. Compiled, so that
    the rig cycle's kernel runs the same law as the offline runner, sample for sample.
    """
    delay = int(Q[Q_DELAY])
    dt = Q[Q_DT]
    n_sub = int(Q[Q_N_SUB])
    structure = int(Q[Q_STRUCTURE])
    k_o, k_i = Q[Q_K_O], Q[Q_K_I]
    F_L = Q[Q_F_L]
    vec = rig_vec.copy()
    vec[P_S] = p_S
    vec[P_R] = p_R
    spools = L_COMMANDS + delay  # the spool at the last delay + 1 samples, oldest first
    # the predictor (Eq. (9)-(12) integrated over the commands in flight)
    y = np.empty(6)
    work = np.empty((5, 6))  # the integrator's scratch, once a sample
    y[0], y[1], y[2], y[3] = x_p, v_p, p_b, p_t
    y[4], y[5] = L[spools], L[spools + 1]
    for k in range(delay):
        integrate_hold_into(y, k * dt, L[L_COMMANDS + k], vec[F_LOAD], dt, n_sub, vec, plant,
                            work)
    L[L_I_S], L[L_DI_S] = y[4], y[5]
    if delay > 0:
        x_p, v_p, p_b, p_t = y[0], y[1], y[2], y[3]
    F_p = pressure_force(p_b, p_t, vec)
    e = 0.0
    if structure == FORCE_CODE:
        F_pd, dF_pd = x_d, dx_d
        w = dF_pd - k_o * (F_p - F_pd)
        F_target = F_pd + dF_pd * dt + math.exp(-k_o * dt) * (F_p - F_pd)
    else:
        e = x_p - x_d
        F_pd, dF_pd = cascade_force_demand(Q[Q_K_P], Q[Q_K_V], x_d, dx_d, ddx_d, dddx_d, x_p,
                                           v_p, p_b, p_t, F_L, 0.0, vec,
                                           Q[Q_FRICTION_SLOPE_MAX])
        if structure == IO_CODE and k_i == 0.0:
            w = io_force_rate_target(Q[Q_K1], Q[Q_K2], Q[Q_K3], x_d, dx_d, ddx_d, dddx_d,
                                     x_p, v_p, p_b, p_t, F_L, 0.0, vec,
                                     Q[Q_FRICTION_SLOPE_MAX])
            F_target = F_p + w * dt
        else:  # cascade (and near-IO with integral action, in its cascade form)
            F_pd -= k_i * L[L_INTEGRAL]
            dF_pd -= k_i * e
            w = dF_pd - k_o * (F_p - F_pd)
            F_target = F_pd + dF_pd * dt + math.exp(-k_o * dt) * (F_p - F_pd)
    # the force loop: the continuous inversion, then over the hold or the horizon
    i_rated, g_min = Q[Q_I_RATED], Q[Q_G_MIN]
    i_unsat, sign = linearizing_current(w, x_p, v_p, p_b, p_t, p_S, p_R, SIGN_EXACT, 1.0,
                                        g_min, vec)
    horizon = int(Q[Q_HORIZON])
    if horizon > 0:
        g_pos, g_neg = g_F_branches(x_p, p_b, p_t, p_S, p_R, vec)
        g = max(0.5 * (g_pos + g_neg), g_min)  # smooth through ī_v = 0
        targets = force_targets(F_p, F_pd, dF_pd, k_o, dt, horizon)
        L[L_F_TARGET] = targets[0]
        i_unsat, residual = horizon_current(
            y, targets, weights[:horizon], int(Q[Q_HORIZON_MOVES]), L[L_LAST_COMMAND],
            i_unsat, Q[Q_RATE_PENALTY] * (g * dt) ** 2, 2.0 * i_rated, dt, n_sub,
            Q[Q_LONG_STEP], vec, plant, HORIZON_ITERATIONS)
        L[L_RESIDUAL] = abs(residual)
        sign = 1.0 if i_unsat - Q[Q_I_V_OFF] >= 0.0 else -1.0
    elif Q[Q_SAMPLED] != 0.0:
        L[L_F_TARGET] = F_target
        i_unsat, L[L_RESIDUAL], _ = sampled_force_current(
            y, F_target, i_unsat, 2.0 * i_rated, dt, n_sub, vec, plant, int(Q[Q_ITERATIONS]))
        sign = 1.0 if i_unsat - Q[Q_I_V_OFF] >= 0.0 else -1.0
    # what the next sample needs: the integral, the command in flight, the spool
    i_v = saturate(i_unsat, i_rated)
    if k_i > 0.0 and i_v == i_unsat:  # conditional integration
        limit = Q[Q_INTEGRAL_LIMIT] / k_i
        L[L_INTEGRAL] = min(max(L[L_INTEGRAL] + e * dt, -limit), limit)
    if delay > 0:
        for k in range(delay - 1):
            L[L_COMMANDS + k] = L[L_COMMANDS + k + 1]
        L[L_COMMANDS + delay - 1] = i_v
    L[L_LAST_COMMAND] = i_v
    if Q[Q_VALVE] != 0.0:  # advance the nominal spool with the command
        z = y.copy()
        integrate_hold_into(z, 0.0, i_v, F_L, dt, n_sub, vec, plant, work)
        for k in range(spools, spools + 2 * delay):
            L[k] = L[k + 2]
        L[spools + 2 * delay] = z[4]
        L[spools + 2 * delay + 1] = z[5]
    out[0], out[1], out[2], out[3], out[4], out[5] = i_v, i_unsat, w, F_pd, dF_pd, sign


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
                 terminal_share: float = 1.0, horizon_integrator: str = "rk4") -> None:
        if structure not in SAMPLED_STRUCTURES:
            raise SettingsError(f"structure = {structure!r} must be one of {SAMPLED_STRUCTURES}")
        if not (isinstance(delay, int) and 0 <= delay <= MAX_DELAY):
            raise SettingsError(f"delay = {delay!r} samples must be an integer in 0..{MAX_DELAY}")
        if not (math.isfinite(k_i) and k_i >= 0.0):
            raise SettingsError(f"k_i = {k_i} N/(m·s) must be finite and ≥ 0")
        if not friction_slope_max > 0.0:
            raise SettingsError(f"friction_slope_max = {friction_slope_max} N·s/m must be > 0")
        check_valve_horizon(dt, valve_bandwidth_hz, valve_damping, horizon, horizon_moves,
                            rate_penalty)
        options = _nominal_options(valve_bandwidth_hz, valve_damping)
        self.rig = rig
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
        if not 0.0 < terminal_share <= 1.0:
            raise SettingsError(f"terminal_share = {terminal_share} must be in (0, 1]")
        self.terminal_share = float(terminal_share)
        self._n_sub = substeps_for(self.dt, rig, options)
        check_horizon_integrator(horizon_integrator)
        self.horizon_integrator = horizon_integrator
        # the horizon's holds: RK4 in n_sub steps, or by regime in steps up to this
        self._long_step = (regime_step_for(self.dt, rig, options)
                           if horizon_integrator == "regime" else self.dt / self._n_sub)
        self._g_min = g_floor(rig)
        self._q = np.zeros(len(LAW_PARAMETERS))
        self._weights = np.zeros(1)
        self._out = np.zeros(6)
        self._gains = gains
        self._horizon = horizon
        self._horizon_moves = horizon_moves
        self._rate_penalty = float(rate_penalty)
        self._pack()
        self.reset()

    def _pack(self) -> None:
        """The parameter vector and the horizon's weights from the attributes."""
        q, g, io = self._q, self._gains, io_gains(self._gains, self.rig.m_p)
        values = {"structure": SAMPLED_STRUCTURES.index(self.structure), "k_o": g.k_o,
                  "k_p": g.k_p, "k_v": g.k_v, "k1": io.k1, "k2": io.k2, "k3": io.k3,
                  "k_i": self.k_i, "integral_limit": self.integral_limit,
                  "friction_slope_max": self.friction_slope_max, "delay": self.delay,
                  "sampled": float(self.sampled), "valve": float(self.valve_bandwidth_hz > 0.0),
                  "horizon": self._horizon, "horizon_moves": self._horizon_moves,
                  "rate_penalty": self._rate_penalty, "iterations": self.iterations,
                  "n_sub": self._n_sub, "g_min": self._g_min, "i_rated": self.rig.i_rated,
                  "i_v_off": self.rig.i_v_off, "dt": self.dt, "F_L": self.rig.F_L,
                  "long_step": self._long_step}
        for k, name in enumerate(LAW_PARAMETERS):
            q[k] = values[name]
        self._weights = _horizon_weights(self._horizon, self.terminal_share) \
            if self._horizon > 0 else np.zeros(1)

    def parameters(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What :func:`sampled_law_step` takes besides the state and the sample: the
        parameter vector, the rig's vector, the nominal plant's and the horizon's weights."""
        return self._q, self._rig_vector, self._plant, self._weights

    # the live settings (ControllerCore.apply): the state stays
    gains = property(lambda self: self._gains,
                     lambda self, v: (setattr(self, "_gains", v), self._pack()))
    horizon = property(lambda self: self._horizon,
                       lambda self, v: (setattr(self, "_horizon", v), self._pack()))
    horizon_moves = property(lambda self: self._horizon_moves,
                             lambda self, v: (setattr(self, "_horizon_moves", v),
                                              self._pack()))
    rate_penalty = property(lambda self: self._rate_penalty,
                            lambda self, v: (setattr(self, "_rate_penalty", float(v)),
                                             self._pack()))

    @property
    def io(self) -> IOGains:
        return io_gains(self.gains, self.rig.m_p)

    def hold_in_flight(self, command: float) -> None:
        """The commands in flight and the last one sent are all ``command`` (a law that
        takes over a running loop: the valve holds what the one before it sent)."""
        self.state[L_COMMANDS:L_COMMANDS + self.delay] = command
        self.state[L_LAST_COMMAND] = command

    def set_delay(self, delay: int) -> None:
        """Predict over ``delay`` samples from the next update on, the state kept: the
        commands in flight are the newest ``delay`` sent, the oldest repeated where
        fewer were kept (a longer delay holds the oldest longer), and so the spools."""
        if not (isinstance(delay, int) and 0 <= delay <= MAX_DELAY):
            raise SettingsError(f"delay = {delay!r} samples must be an integer in 0..{MAX_DELAY}")
        old, d = self.state, self.delay
        if delay == d:
            return
        new = np.zeros(law_state_size(delay))
        new[:L_COMMANDS] = old[:L_COMMANDS]
        # oldest first: pad at the old end with the oldest kept (or the last command)
        commands = old[L_COMMANDS:L_COMMANDS + d] if d else old[L_LAST_COMMAND:L_LAST_COMMAND + 1]
        new[L_COMMANDS:L_COMMANDS + delay] = np.concatenate(
            (np.full(max(0, delay - len(commands)), commands[0]), commands))[-delay:] \
            if delay else []
        spools = old[L_COMMANDS + d:].reshape(-1, 2)
        new[L_COMMANDS + delay:] = np.concatenate(
            (np.repeat(spools[:1], max(0, delay + 1 - len(spools)), axis=0),
             spools))[-(delay + 1):].ravel()
        self.delay = delay
        self.state = new
        self._pack()

    def reset(self) -> None:
        """Forget the commands sent, the spool estimate and the integral."""
        self.state = np.zeros(law_state_size(self.delay))

    # what the telemetry and the tests read
    integral = property(lambda self: float(self.state[L_INTEGRAL]))
    last_command = property(lambda self: float(self.state[L_LAST_COMMAND]))
    last_residual = property(lambda self: float(self.state[L_RESIDUAL]))
    last_F_target = property(lambda self: float(self.state[L_F_TARGET]))
    spool_estimate = property(lambda self: (float(self.state[L_I_S]),
                                            float(self.state[L_DI_S])))  # [A, A/s] now

    # the closed-loop linearisation of loop_poles.py perturbs these
    def law_state(self) -> np.ndarray:
        """Commands in flight (the predictor's), the integral when k_i > 0, the nominal
        spool at the last delay + 1 samples when the valve has dynamics, the last
        command when the horizon penalises its rate."""
        s, d = self.state, self.delay
        integral = [s[L_INTEGRAL]] if self.k_i > 0.0 else []
        spool = list(s[L_COMMANDS + d:]) if self.valve_bandwidth_hz > 0.0 else []
        last = [s[L_LAST_COMMAND]] if self.horizon > 0 else []
        return np.array([*s[L_COMMANDS:L_COMMANDS + d], *integral, *spool, *last])

    def set_law_state(self, values: np.ndarray) -> None:
        s, d = self.state, self.delay
        s[L_COMMANDS:L_COMMANDS + d] = values[:d]
        k = d
        if self.k_i > 0.0:
            s[L_INTEGRAL] = values[k]
            k += 1
        if self.valve_bandwidth_hz > 0.0:
            n = 2 * (d + 1)
            s[L_COMMANDS + d:] = values[k:k + n]
            k += n
        if self.horizon > 0:
            s[L_LAST_COMMAND] = values[k]

    def _step(self, x_d: float, dx_d: float, ddx_d: float, dddx_d: float,
              m: Measurement) -> ControlOutput:
        out = self._out
        sampled_law_step(self._q, self.state, self._rig_vector, self._plant, self._weights,
                         x_d, dx_d, ddx_d, dddx_d, m.x_p, m.v_p, m.p_b, m.p_t, m.p_S, m.p_R,
                         out)
        return ControlOutput(float(out[0]), float(out[1]), float(out[2]), float(out[3]),
                             float(out[4]), float(out[5]))

    def update(self, ref: ReferenceSample, m: Measurement) -> ControlOutput:
        """Current for the reference sample and the (delayed) measurement."""
        if self.structure == "force":
            raise SettingsError("the force structure takes update_force(F_pd, dF_pd, m)")
        return self._step(ref.x, ref.dx, ref.ddx, ref.dddx, m)

    def update_force(self, F_pd: float, dF_pd: float, m: Measurement) -> ControlOutput:
        """Force structure: current for the desired force F_p,d [N] and its rate [N/s]."""
        return self._step(F_pd, dF_pd, 0.0, 0.0, m)
