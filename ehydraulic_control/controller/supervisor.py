"""The controller's state machine, interlocks and reference handling, free of rclpy.

States (MTS-style): DISABLED (zero current) → ``enable`` → HOLD (hold the
present position) → ``start`` → RUN (track the reference, which begins at the
present position) ; ``hold`` returns to HOLD, ``disable`` to DISABLED. An
interlock latches FAULT with its action (hold the position or zero current)
until ``reset`` (→ DISABLED).

Structure ``force`` runs the paper's inner loop (22) alone: HOLD holds the
present pressure force F_p, RUN tracks the reference generator scaled to
newtons (``force_amplitude``) from the present F_p. Holding a force is no
safe state for a free piston, so a FAULT in force mode always zeroes the
current (the valve at null stops the piston).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

from ehydraulic_control.controller.settings import HORIZON_SETTINGS, ControllerSettings, make_law
from ehydraulic_control.core.laws import ControlOutput, Measurement, ReferenceSample
from ehydraulic_control.core.limits import saturate
from ehydraulic_control.core.reference import Hold, reach_problem
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_control.core.tuning import io_gains

__all__ = ["CAUSE_CODES", "FAULT_CAUSES", "STATES", "STATE_CODES", "ControllerCore", "StepResult",
           "law_kept", "same_law_settings"]

STATES = ("DISABLED", "HOLD", "RUN", "FAULT")
STATE_CODES = {name: n for n, name in enumerate(STATES)}
#: what latched FAULT; its index is the ``cause`` value of /controller/status
FAULT_CAUSES = ("none", "position", "pressure", "tracking_error", "force_error", "saturation",
                "stale_data", "bad_input", "external", "overrun", "delay")
CAUSE_CODES = {name: n for n, name in enumerate(FAULT_CAUSES)}


VELOCITY_SETTINGS = ("velocity_estimator", "velocity_cutoff_hz", "velocity_observer_hz")


def same_law_settings(old: ControllerSettings, new: ControllerSettings) -> bool:
    """Whether ``new`` differs from ``old`` only in what a running law takes without a
    fresh start: the gains, the reference, the limits, the velocity estimate, the
    horizon's settings (they keep the spool estimate and the commands in flight) and,
    for the PID, the nominal valve (only its gain check sees it)."""
    velocity = {name: getattr(new, name) for name in VELOCITY_SETTINGS}
    horizon = {name: getattr(new, name) for name in HORIZON_SETTINGS}
    valve = {name: getattr(new, name) for name in ("valve_bandwidth_hz", "valve_damping")
             } if new.structure == "pid" else {}
    return replace(old, gains=new.gains, pid=new.pid, reference=new.reference,
                   limits=new.limits, **velocity, **horizon, **valve) == new


def law_kept(old: ControllerSettings, new: ControllerSettings) -> bool:
    """Whether :meth:`ControllerCore.apply` keeps the law's state (the same law, and the
    sample-rate variant neither turned on nor off)."""
    return same_law_settings(old, new) and old.uses_sampled == new.uses_sampled


class _PrefilteredSetpoint:
    """A setpoint stream through :class:`SetpointPrefilter`, stepped once per cycle."""

    def __init__(self, prefilter) -> None:
        self.prefilter = prefilter
        self.target = prefilter.sample().x

    def __call__(self, t: float) -> ReferenceSample:
        return self.prefilter.step(self.target)


class StepResult(NamedTuple):
    """One control cycle: the applied current [A] and the named values for status."""

    i_v: float
    values: dict[str, float]


class ControllerCore:
    """State machine + interlocks + the chosen law; one call per measurement."""

    def __init__(self, rig: RigParameters, settings: ControllerSettings) -> None:
        self.rig = rig
        self.state = "DISABLED"
        self.fault_cause = ""
        self.fault_action = ""
        self.fault_code = 0  # CAUSE_CODES
        self._ref = None
        self._ref_t0 = 0.0
        self._hold_position = 0.0
        self._last_x: float | None = None
        self._last_t: float | None = None
        self._last_F = 0.0
        self._saturated_since: float | None = None
        self.last_measurement_time: float | None = None
        self.last_current = 0.0  # the last i_v sent (a predictor that starts takes it)
        self.settings = settings
        self.law = self._make_law(settings)
        self.velocity = settings.make_velocity_estimator(rig)

    # --------------------------------------------------------------- settings

    @property
    def force_mode(self) -> bool:
        return self.settings.structure == "force"

    def _make_law(self, s: ControllerSettings):
        return make_law(self.rig, s)

    def apply(self, settings: ControllerSettings) -> None:
        """Take new settings from the next cycle; gain-only changes keep the law's state."""
        old = self.settings
        if any(getattr(old, name) != getattr(settings, name) for name in VELOCITY_SETTINGS):
            estimator = settings.make_velocity_estimator(self.rig)
            estimator.continue_from(self.velocity)
            self.velocity = estimator
        same_law = same_law_settings(old, settings)
        if same_law and settings.uses_sampled and old.uses_sampled:
            self.law.gains = settings.gains
            for name in HORIZON_SETTINGS:
                setattr(self.law, name, getattr(settings, name))
        elif same_law and (settings.uses_sampled or old.uses_sampled):
            self.law = self._make_law(settings)  # the horizon turned the sampled law on/off
        elif same_law:
            if settings.structure == "io_linearizing":
                self.law.gains = io_gains(settings.gains, self.rig.m_p)
            elif settings.structure == "cascade":
                self.law.gains = settings.gains
            elif settings.structure == "force":
                self.law.k_o = settings.gains.k_o
            else:
                self.law.gains = settings.pid
        else:
            self.law = self._make_law(settings)
        self.settings = settings

    def follow_delay(self, delay: int) -> bool:
        """The predictor moves to ``delay`` samples (1..), its state kept
        (:meth:`SampledController.set_delay`); from the continuous law (delay 0) the
        predictor starts with the last current in flight. ``settings.delay_samples`` says
        so. False, and nothing changed, for the PID and the force structure."""
        s = self.settings
        if s.structure in ("pid", "force") or delay < 1 or delay == s.delay_samples:
            return False
        to = replace(s, delay_samples=delay)
        if hasattr(self.law, "set_delay"):
            self.law.set_delay(delay)
        else:
            self.law = self._make_law(to)
            self.law.hold_in_flight(self.last_current)
        self.settings = to
        return True

    # --------------------------------------------------------------- commands

    def enable(self, now: float | None = None) -> tuple[bool, str]:
        """DISABLED → HOLD at the present position; needs a fresh measurement at ``now``."""
        if self.state != "DISABLED":
            return False, f"enable needs DISABLED, state is {self.state}"
        if self._last_x is None:
            return False, "enable needs a position measurement first"
        if now is not None and self.last_measurement_time is not None:
            limit = self.settings.limits.stale_periods / self.settings.control_rate
            age = now - self.last_measurement_time
            if age > limit:
                return False, (f"enable needs fresh measurements: the last is "
                               f"{age * 1e3:.1f} ms old (limit {limit * 1e3:.1f} ms)")
        self._enter_hold(self._last_x)
        return True, f"HOLD at x_p = {self._hold_position:.6f} m"

    def start(self) -> tuple[bool, str]:
        if self.state != "HOLD":
            return False, f"start needs HOLD, state is {self.state}"
        assert self._last_x is not None and self._last_t is not None
        if self.force_mode:
            self._ref = self.settings.reference.build(self._last_F, force=True)
            where = f"F_p = {self._last_F:.1f} N"
        else:
            reference = self.settings.reference.build(self._last_x)
            lim = self.settings.limits
            where = f"x_p = {self._last_x:.6f} m"
            if problem := reach_problem(reference, lim.position_min, lim.position_max):
                return False, f"start refused from {where}: {problem}"
            self._ref = reference
        self._ref_t0 = self._last_t
        self.state = "RUN"
        return True, f"RUN {self.settings.reference.type} from {where}"

    def start_with(self, reference, label: str) -> tuple[bool, str]:
        """HOLD → RUN tracking ``reference`` (time since the start [s] → ReferenceSample,
        as the settings' references are: a test's player), from the present position."""
        if self.state != "HOLD":
            return False, f"start needs HOLD, state is {self.state}"
        if self.force_mode:
            return False, "a test runs in position control, not structure force"
        assert self._last_x is not None and self._last_t is not None
        self._ref = reference
        self._ref_t0 = self._last_t
        self.state = "RUN"
        return True, f"RUN {label} from x_p = {self._last_x:.6f} m"

    def run_time(self) -> float | None:
        """The last sample's time since RUN began [s] (the reference's own time); None
        outside RUN."""
        if self.state != "RUN" or self._last_t is None:
            return None
        return self._last_t - self._ref_t0

    @property
    def last_position(self) -> float | None:
        """The last sample's x_p [m] (None before one)."""
        return self._last_x

    @property
    def reference(self):
        """What the core tracks now (a reference, a hold, a test's player)."""
        return self._ref

    def hold(self) -> tuple[bool, str]:
        if self.state not in ("HOLD", "RUN"):
            return False, f"hold needs HOLD or RUN, state is {self.state}"
        assert self._last_x is not None
        self._enter_hold(self._last_x)
        return True, f"HOLD at x_p = {self._hold_position:.6f} m"

    def disable(self) -> tuple[bool, str]:
        if self.state == "FAULT":
            return False, f"FAULT latched ({self.fault_cause}): reset first"
        self.state = "DISABLED"
        return True, "DISABLED: zero current"

    def reset(self) -> tuple[bool, str]:
        if self.state != "FAULT":
            return False, f"nothing to reset, state is {self.state}"
        cause = self.fault_cause
        self.state = "DISABLED"
        self.fault_cause = ""
        self.fault_action = ""
        self.fault_code = 0
        self._saturated_since = None
        return True, f"fault cleared ({cause}): DISABLED"

    def status_values(self) -> dict[str, float]:
        """The status between measurements (a state change, or no input): state, cause,
        the last position, and the current the state allows without a new sample."""
        idle = self.state == "DISABLED" or self.state == "FAULT"
        return {"state": float(STATE_CODES[self.state]), "cause": float(self.fault_code),
                "x_p": math.nan if self._last_x is None else self._last_x,
                "i_v": 0.0 if idle else math.nan}

    def set_setpoint(self, x: float) -> None:
        """Track setpoints through the 4th-order prefilter (RUN, from the present position)."""
        from ehydraulic_control.core.reference import SetpointPrefilter

        if self.state != "RUN" or self.force_mode:
            return
        if not isinstance(self._ref, _PrefilteredSetpoint):
            start = self._last_x if self._last_x is not None else x
            self._ref = _PrefilteredSetpoint(SetpointPrefilter(
                self.settings.setpoint_bandwidth_hz, 1.0 / self.settings.control_rate, start))
            self._ref_t0 = 0.0
        self._ref.target = x

    def _enter_hold(self, x: float) -> None:
        self._hold_position = x
        self._ref = Hold(self._last_F if self.force_mode else x)
        self._ref_t0 = 0.0
        self.law.reset()
        self.state = "HOLD"

    def trip(self, cause: str, action: str, kind: str = "external") -> None:
        """Latch FAULT with ``action`` (hold the position or zero current); ``kind`` is one
        of :data:`FAULT_CAUSES`."""
        if self.state == "FAULT":
            return
        self.fault_cause = cause
        self.fault_code = CAUSE_CODES[kind]
        self.fault_action = "disable" if self.force_mode else action
        if self.fault_action == "hold" and self._last_x is not None:
            self._hold_position = self._last_x
            self._ref = Hold(self._last_x)
            self._ref_t0 = 0.0
        self.state = "FAULT"

    # --------------------------------------------------------------- cycle

    def check_stale(self, now: float) -> None:
        """Trip when no measurement came for ``stale_periods`` periods (a timer calls this)."""
        if self.last_measurement_time is None or self.state in ("DISABLED", "FAULT"):
            return
        limit = self.settings.limits.stale_periods / self.settings.control_rate
        age = now - self.last_measurement_time
        if age > limit:
            self.trip(f"stale sensor data: no measurement for {age * 1e3:.1f} ms "
                      f"(limit {limit * 1e3:.1f} ms)", self.settings.limits.stale_action,
                      "stale_data")

    def bad_input(self, reason: str) -> float:
        """A malformed or non-finite message: trip (unless disabled); current to output."""
        if self.state not in ("DISABLED", "FAULT"):
            self.trip(f"bad input: {reason}", self.settings.limits.input_action, "bad_input")
        return 0.0

    def step(self, t: float, x_p: float, v_p: float | None, p_b: float, p_t: float,
             p_S: float | None = None, p_R: float | None = None,
             wall_time: float | None = None) -> StepResult:
        """One control cycle for a measurement at time ``t`` [s] (stamp of the sample)."""
        s = self.settings
        lim = s.limits
        self.last_measurement_time = t if wall_time is None else wall_time
        v = self._velocity(t, x_p, v_p, p_b, p_t)
        F_p = self.rig.A_b * p_b - self.rig.A_t * p_t
        self._last_x, self._last_t, self._last_F = x_p, t, F_p
        if self.state not in ("DISABLED", "FAULT"):
            if not lim.position_min <= x_p <= lim.position_max:
                self.trip(f"position {x_p:.6f} m outside soft limits "
                          f"[{lim.position_min}, {lim.position_max}] m", lim.position_action,
                          "position")
            for name, p in (("p_b", p_b), ("p_t", p_t)):
                if not lim.pressure_min <= p <= lim.pressure_max:
                    self.trip(f"pressure {name} = {p:.4g} Pa outside "
                              f"[{lim.pressure_min:.4g}, {lim.pressure_max:.4g}] Pa",
                              lim.pressure_action, "pressure")
        m = Measurement(x_p, v, p_b, p_t, self.rig.p_S if p_S is None else p_S,
                        self.rig.p_R if p_R is None else p_R)
        ref = ReferenceSample(x_p, 0.0, 0.0, 0.0)
        out: ControlOutput | None = None
        active = self.state in ("HOLD", "RUN") or (self.state == "FAULT"
                                                    and self.fault_action == "hold")
        if active and self._ref is not None:
            ref = self._ref(t - self._ref_t0)
            # the error interlocks judge the reference before the law runs, so that a
            # hold action already holds on the sample that trips
            if self.state == "RUN" and self.force_mode:
                if abs(F_p - ref.x) > lim.force_error_max:
                    self.trip(f"force error {abs(F_p - ref.x):.1f} N beyond "
                              f"{lim.force_error_max:.1f} N", lim.tracking_action,
                              "force_error")
            elif self.state == "RUN" and abs(x_p - ref.x) > lim.tracking_error_max:
                self.trip(f"tracking error {abs(x_p - ref.x) * 1e3:.3f} mm beyond "
                          f"{lim.tracking_error_max * 1e3:.3f} mm", lim.tracking_action,
                          "tracking_error")
                if self.fault_action == "hold":
                    ref = self._ref(0.0)
            if self.force_mode:
                force_update = getattr(self.law, "update_force", self.law.update)
                out = force_update(ref.x, ref.dx, m)
            else:
                out = self.law.update(ref, m)
            if abs(out.i_unsat) >= self.rig.i_rated:
                if self._saturated_since is None:
                    self._saturated_since = t
                elif t - self._saturated_since > lim.saturation_time_max:
                    self.trip(f"current saturated for {t - self._saturated_since:.3f} s "
                              f"(limit {lim.saturation_time_max} s)", lim.saturation_action,
                              "saturation")
            else:
                self._saturated_since = None
        if self.state == "FAULT" and self.fault_action == "disable":
            out = None
        i_v = saturate(out.i_v, self.rig.i_rated) if out is not None else 0.0
        self.last_current = i_v
        if self.force_mode:  # the reference is a force: no x_d
            values = {"x_d": math.nan, "dx_d": math.nan, "ddx_d": math.nan,
                      "dddx_d": math.nan, "x_p": x_p, "v_p": v, "e": math.nan,
                      "e_F": F_p - out.F_pd if out is not None else math.nan}
        else:
            values = {"x_d": ref.x, "dx_d": ref.dx, "ddx_d": ref.ddx, "dddx_d": ref.dddx,
                      "x_p": x_p, "v_p": v, "e": x_p - ref.x}
        values |= {
            "F_p": F_p,
            "F_pd": out.F_pd if out is not None else math.nan,
            "i_unsat": out.i_unsat if out is not None else 0.0, "i_v": i_v,
            "state": float(STATE_CODES[self.state]), "cause": float(self.fault_code),
        }
        return StepResult(i_v, values)

    def _velocity(self, t: float, x: float, v: float | None, p_b: float, p_t: float) -> float:
        """Measured velocity, else the settings' estimate (:mod:`estimation`)."""
        if v is not None:
            self.velocity.measured(t, x, v)
            return v
        return self.velocity.update(t, x, p_b, p_t)
