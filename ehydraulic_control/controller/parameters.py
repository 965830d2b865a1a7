"""The controller's ROS parameters, made from the settings dataclasses (no rclpy).

Names and defaults come from the fields of :class:`ControllerSettings` (but
:data:`NODE_DEFAULTS`) and of its parts (``pid.*``, ``reference.*``, ``limits.*``; the cascade gains
k_o, k_p, k_v without prefix); the units, ranges and descriptions from
:data:`INFO`, one line per parameter; the choices from the lists that
validate them. :func:`settings_from_parameters` is the way back. A field
without an INFO line, or an INFO line without a field, is an error at import.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace

from ehydraulic_control.controller.settings import (
    ACTIONS,
    STRUCTURES,
    ControllerSettings,
    InterlockLimits,
    ReferenceSettings,
    default_gains,
)
from ehydraulic_control.core.estimation import ESTIMATORS
from ehydraulic_control.core.integrator import INTEGRATORS
from ehydraulic_control.core.law_registry import default_pid_gains
from ehydraulic_control.core.laws import (
    ANTI_WINDUP,
    DERIVATIVES,
    SIGN_RULES,
    CascadeGains,
    IOGains,
    PIDGains,
    SettingsError,
)
from ehydraulic_control.core.reference import REFERENCE_TYPES
from ehydraulic_control.core.rig import RigParameters, default_rig
from ehydraulic_control.core.tuning import cascade_decompositions, io_gains

__all__ = ["GAIN_SOURCES", "INFO", "NODE_DEFAULTS", "RIG_DEPENDENT", "ParamSpec",
           "parameter_specs", "parameter_values",
           "settings_from_parameters", "settings_from_values"]

GAIN_SOURCES = ("cascade", "io")
#: where a node's default differs from the settings': the settings describe the offline
#: loop, which applies each current at its sample; a node's loop always has at least the
#: sample a synchronous RPDO waits for (a realtime plant_sim, a CAN rig), and a loop on
#: topics is late now and then by a few more, which the PID covers (0..5 samples) and the
#: paper's laws do not (docs/tuning.md): a node starts on the PID until commissioned
NODE_DEFAULTS: dict[str, object] = {"delay_samples": 1, "delay_follow": True, "structure": "pid"}
#: the node's parameters that are no settings (ros.controller_node declares them)
NODE_ONLY = frozenset({"rig_file", "validate_gains", "autostart", "late_limit",
                       "status_idle_hz", "use_sim_time", "fifo_priority", "test_file"})
#: the parameters whose defaults are computed from the rig: the cascade gains and their
#: near-IO reading from m_p (Eq. (36), (35)), the PID's feedforward 1/K_q. A params file
#: that states them holds them to the rig it was written for.
RIG_DEPENDENT = frozenset({"k_o", "k_p", "k_v", "k1", "k2", "k3", "pid.ff"})
RENAMED = {"control_rate": "control_rate_hz"}  # field → parameter, where the unit is named
GROUPS = {"pid": PIDGains, "reference": ReferenceSettings, "limits": InterlockLimits}

#: parameter → (description with its unit, low, high); None: no range
INFO: dict[str, tuple[str, float | None, float | None]] = {
    "structure": ("Control structure (force: the inner loop (22) alone, tracking a force "
                  "reference).", None, None),
    "gains_source": ("Which gains are the truth: cascade (k_o, k_p, k_v; k1..k3 by Eq. (35)) "
                     "or io (k1, k2, k3; cascade gains by the inverse).", None, None),
    "k_o": ("Force loop gain k_o [1/s].", 1e-3, 1e6),
    "k_p": ("Position gain k_p [N/m].", 1e-3, 1e12),
    "k_v": ("Velocity gain k_v [N·s/m].", 1e-3, 1e9),
    "k1": ("Near-IO gain k1 [1/s³] (gains_source io).", 1e-3, 1e15),
    "k2": ("Near-IO gain k2 [1/s²] (gains_source io).", 1e-3, 1e12),
    "k3": ("Near-IO gain k3 [1/s] (gains_source io).", 1e-3, 1e6),
    "pid.p": ("PID P [A/m].", 0.0, 1e4),
    "pid.i": ("PID I [A/(m·s)].", 0.0, 1e6),
    "pid.d": ("PID D [A·s/m].", 0.0, 1e3),
    "pid.ff": ("PID velocity feedforward [A·s/m].", 0.0, 1e3),
    "pid.d_filter_hz": ("PID derivative filter [Hz].", 1e-3, 1e6),
    "pid.anti_windup": ("PID anti-windup.", None, None),
    "pid.tracking_time_s": ("PID back-calculation tracking time [s].", 1e-6, 1e3),
    "pid.aff": ("PID acceleration feedforward [A·s²/m] (0: off).", 0.0, 1e2),
    "pid.dp": ("PID ΔP stabilisation: gain on the high-passed load force F_p [A/N] "
               "(0: off).", 0.0, 1e-2),
    "pid.dp_highpass_hz": ("PID ΔP stabilisation high-pass cutoff [Hz].", 1e-3, 1e3),
    "sign_rule": ("g_F branch rule.", None, None),
    "derivative": ("Cascade F_p,d derivative.", None, None),
    "cutoff_hz": ("Numerical derivative cutoff [Hz].", 1e-3, 1e6),
    "control_rate_hz": ("Expected measurement rate; the laws' period is 1/rate [Hz].",
                        1.0, 1e6),
    "velocity_cutoff_hz": ("velocity_estimator difference: its low-pass [Hz].", 1e-3, 1e6),
    "velocity_estimator": ("v_p when the message has none: the filtered position "
                           "difference, or an observer driven by the model's acceleration "
                           "from the pressures.", None, None),
    "velocity_observer_hz": ("velocity_estimator observer: its error poles [Hz].",
                             1e-3, 1e6),
    "setpoint_bandwidth_hz": ("/controller/setpoint prefilter bandwidth [Hz].", 1e-3, 1e3),
    "delay_samples": ("Known transport delay the predictor covers [samples]; 0 = no "
                      "predictor.", 0, 20),
    "delay_follow": ("On topics, the predictor follows the measured delay: one that 35 of "
                     "the last 50 reports show, within 1..4 samples where the gain check "
                     "passes there (delay_samples is where it starts; /diagnostics "
                     "delay_samples is the one it uses).", None, None),
    "sampled_force_loop": ("Sampled-data force loop: the current that makes the nominal "
                           "model reach the force target at the next sample "
                           "(io_linearizing, cascade, force).", None, None),
    "k_i": ("Integral gain on the position error in the outer loop [N/(m·s)]; 0 = none.",
            0.0, 1e12),
    "integral_limit": ("Clamp of the integral force |k_i ∫e| [N].", 1e-3, 1e7),
    "friction_slope_max": ("Bound on dF_f/dv in the friction feedforward [N·s/m]; 0 = no "
                           "bound (the paper).", 0.0, 1e9),
    "valve_bandwidth_hz": ("Nominal servovalve bandwidth [Hz] for the spool estimate (the "
                           "rig file's identification, or the data sheet); 0 = ideal valve, "
                           "the paper.", 0.0, 1e5),
    "valve_damping": ("Nominal servovalve damping ratio.", 0.05, 5.0),
    "horizon": ("Force loop over this many samples through the valve (model-predictive); "
                "0 = the one-step force loop.", 0, 50),
    "horizon_moves": ("Horizon: current moves, each held horizon/moves samples.", 1, 10),
    "rate_penalty": ("Horizon: penalty on current steps, relative to g_F T (0 = none).",
                     0.0, 1e6),
    "horizon_integrator": ("Horizon: its model integrated by RK4 in the plant's steps, or "
                           "by regime (longer steps where the friction allows: about half "
                           "the law's time, its current within ~1 %).", None, None),
    "reference.type": ("Reference generator.", None, None),
    "reference.amplitude": ("Amplitude [m].", -0.2, 0.2),
    "reference.start_time": ("Tanh step centre after start [s].", 0.0, 1e4),
    "reference.rise_time": ("Tanh step 10-90 % rise [s].", 1e-4, 1e3),
    "reference.frequency": ("Sine / chirp start frequency [Hz].", 1e-4, 1e3),
    "reference.f1": ("Chirp end frequency [Hz].", 1e-4, 1e3),
    "reference.duration": ("Chirp duration [s].", 1e-3, 1e5),
    "reference.segments": ("Segments as a flat list [target_m, duration_s, ...] relative to "
                           "the start position (newtons relative to the start force for the "
                           "force structure).", None, None),
    "reference.force_amplitude": ("Force structure: step / sine amplitude [N].", -1e6, 1e6),
    "reference.excitation_f_lo": ("Excitation: lowest multisine tone [Hz].", 1e-3, 1e3),
    "reference.excitation_f_hi": ("Excitation: highest multisine tone [Hz] (below half "
                                  "the control rate).", 1e-3, 1e4),
    "reference.excitation_tones": ("Excitation: multisine tones, log-spaced.", 1, 200),
    "reference.excitation_seconds": ("Excitation: multisine length [s].", 1e-2, 600.0),
    "reference.excitation_velocity_max": ("Excitation: multisine peak velocity bound "
                                          "[m/s].", 1e-5, 2.0),
    "reference.excitation_ramp_velocity": ("Excitation: slowest ramp velocity [m/s] "
                                           "(then 4x, 16x, ...).", 1e-5, 1.0),
    "reference.excitation_ramp_speeds": ("Excitation: ramp speeds (0: no ramps).", 0, 6),
    "reference.excitation_ramp_travel": ("Excitation: ramp travel each way from the "
                                         "start [m].", 1e-5, 0.5),
    "reference.excitation_hold_s": ("Excitation: holds between the parts [s].", 0.0, 60.0),
    "limits.position_min": ("Interlock: lowest position [m].", None, None),
    "limits.position_max": ("Interlock: highest position [m].", None, None),
    "limits.position_action": ("Interlock action beyond the position limits.", None, None),
    "limits.pressure_min": ("Interlock: lowest chamber pressure [Pa].", None, None),
    "limits.pressure_max": ("Interlock: highest chamber pressure [Pa].", None, None),
    "limits.pressure_action": ("Interlock action beyond the pressure limits.", None, None),
    "limits.tracking_error_max": ("Interlock: largest |x_p − x_d| in RUN [m].", None, None),
    "limits.force_error_max": ("Interlock, force structure: largest |F_p − F_p,d| in RUN [N].",
                               None, None),
    "limits.tracking_action": ("Interlock action on a tracking or force error.", None, None),
    "limits.stale_periods": ("Stale-data interlock: periods without a measurement.", 1, 100000),
    "limits.stale_action": ("Interlock action on stale data.", None, None),
    "limits.input_action": ("Interlock action on malformed or non-finite input.", None, None),
    "limits.saturation_time_max": ("Interlock: longest time at the current limit [s].",
                                   None, None),
    "limits.saturation_action": ("Interlock action on a long saturation.", None, None),
    "limits.delay_periods": ("Delay interlock: commands, of the last twice as many, that "
                             "may be applied at a delay the law does not cover.", 1, 100000),
    "limits.delay_action": ("Interlock action on a transport delay the law does not cover.",
                            None, None),
}

CHOICES: dict[str, tuple[str, ...]] = {
    "structure": STRUCTURES, "gains_source": GAIN_SOURCES, "sign_rule": tuple(SIGN_RULES),
    "derivative": DERIVATIVES, "velocity_estimator": ESTIMATORS,
    "pid.anti_windup": ANTI_WINDUP, "reference.type": REFERENCE_TYPES,
    "horizon_integrator": INTEGRATORS,
    **{f"limits.{f.name}": ACTIONS for f in fields(InterlockLimits) if f.name.endswith("_action")},
}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default, description, range and choices."""

    name: str
    default: object
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()


def _to_parameter(name: str, value: object) -> object:
    """A settings value as a ROS parameter holds it."""
    if name == "friction_slope_max" and math.isinf(value):
        return 0.0  # 0 = no bound
    if name == "reference.segments":
        return [float(x) for pair in value for x in pair] or [0.0]
    return value


def parameter_values(s: ControllerSettings, m_p: float) -> dict[str, object]:
    """The parameters that describe ``s`` on a rig of mass ``m_p``, in declaration order
    (the way back of :func:`settings_from_parameters`; the cascade gains as the truth)."""
    out: dict[str, object] = {}
    for f in fields(ControllerSettings):
        if f.name == "gains":
            out["gains_source"] = "cascade"
            out |= {g.name: getattr(s.gains, g.name) for g in fields(CascadeGains)}
            io = io_gains(s.gains, m_p)  # their near-IO reading
            out |= {"k1": io.k1, "k2": io.k2, "k3": io.k3}
        elif f.name in GROUPS:
            part = getattr(s, f.name)
            out |= {f"{f.name}.{g.name}": getattr(part, g.name) for g in fields(GROUPS[f.name])}
        else:
            out[RENAMED.get(f.name, f.name)] = getattr(s, f.name)
    return {name: _to_parameter(name, value) for name, value in out.items()}


def _defaults(rig: RigParameters) -> dict[str, object]:
    """Every parameter's default on ``rig``, in declaration order: ``ControllerSettings()``'s
    but for those computed from the rig (:data:`RIG_DEPENDENT`) and :data:`NODE_DEFAULTS`."""
    d = replace(ControllerSettings(), gains=default_gains(rig.m_p),  # the pole on its mass
                pid=default_pid_gains(rig))  # ff = 1/K_q of this rig
    return parameter_values(d, rig.m_p) | {name: _to_parameter(name, value)
                                            for name, value in NODE_DEFAULTS.items()}


def parameter_specs(rig: RigParameters) -> list[ParamSpec]:
    """The controller's parameters on ``rig`` (its gains' and ``pid.ff``'s defaults)."""
    specs = []
    for name, default in _defaults(rig).items():
        description, low, high = INFO[name]
        specs.append(ParamSpec(name, default, description, low, high, CHOICES.get(name, ())))
    return specs


def settings_from_parameters(value: Callable[[str], object], m_p: float) -> ControllerSettings:
    """The settings the parameters describe (``value(name)``); a bad one raises SettingsError."""
    if value("gains_source") == "io":
        io = IOGains(value("k1"), value("k2"), value("k3"))
        gains = cascade_decompositions(io, m_p)[0].gains
    else:
        gains = CascadeGains(*(value(g.name) for g in fields(CascadeGains)))
    parts: dict[str, object] = {}
    for group, cls in GROUPS.items():
        kwargs = {g.name: value(f"{group}.{g.name}") for g in fields(cls)}
        if group == "reference":
            flat = list(kwargs["segments"])
            if len(flat) % 2 == 1 and flat != [0.0]:
                raise SettingsError("reference.segments must hold pairs "
                                    "[target_m, duration_s, ...]")
            kwargs["segments"] = tuple((float(flat[i]), float(flat[i + 1]))
                                       for i in range(0, len(flat) - 1, 2))
        parts[group] = cls(**kwargs)
    plain = {f.name: value(RENAMED.get(f.name, f.name)) for f in fields(ControllerSettings)
             if f.name != "gains" and f.name not in GROUPS}
    plain["friction_slope_max"] = plain["friction_slope_max"] or math.inf
    return ControllerSettings(gains=gains, **parts, **plain)


def settings_from_values(values: Mapping[str, object],
                         rig: RigParameters) -> ControllerSettings:
    """The settings a node on ``rig`` started with ``values`` (a params file's
    ros__parameters) runs, its defaults for the rest; a name it does not have raises
    SettingsError."""
    defaults = _defaults(rig)
    unknown = set(values) - set(defaults) - NODE_ONLY
    if unknown:
        raise SettingsError(f"not controller settings: {sorted(unknown)}")
    return settings_from_parameters(lambda name: values.get(name, defaults[name]), rig.m_p)


_missing = set(_defaults(default_rig())) ^ set(INFO)
if _missing:  # a field without its line, or a line without its field
    raise RuntimeError(f"controller parameters without INFO or field: {sorted(_missing)}")
