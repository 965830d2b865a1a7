"""Integration of the paper's actuator model plus the realism a rig has.

State vector ``[x_p, v_p, p_b, p_t, i_s, di_s, x_L, v_L, p_A, i_h]`` (m, m/s,
Pa, Pa, A, A/s, m, m/s, Pa, A): the paper's four states, Eqs. (1)-(3), (7)-(9),
(11), (12); the spool position expressed as an equivalent current i_s with its
rate; the load mass behind a compliant load path; the accumulator's pressure; and
the command after the valve's hysteresis and threshold. With the ideal valve (the
paper's assumption, ``valve_bandwidth_hz = 0``) i_s equals the held command;
otherwise i_s follows the command plus a null offset through a second-order lag
(bandwidth, damping). Also modelled, each switchable by :class:`PlantOptions`:
supply pressure dip and ripple, supply loss, a stuck spool, end stops at ±stroke
and a pressure floor; and what the law's model lacks (docs/plant.md): a compliant
load path, valve lap, hysteresis, threshold and saturation, line volumes, a
supply accumulator that sags with flow, and the oil warming over a run. A state
vector of the paper's six (as the tools that linearize the plant use) is stepped
as before, the options beyond them left out.

Fixed-step classical Runge-Kutta (RK4), compiled with numba, over each
zero-order-hold interval; the step stays below half of 2.78/|λ| of the
stiffest mode (the friction slope near v = 0, docs/design.md, Physics).
The ``regime`` integrator takes longer steps (by the accuracy on the hydraulic
mode and the valve) where the friction's regime allows: RK4 while |v| stays
outside the friction's stiff band, the exponential RK4 (the slope integrated
exactly) while the piston rests deep inside it; the short RK4 step where v
crosses the band, shorter still at end-stop contact.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np
from numba import njit

from ehydraulic_control.core.model import (
    A_B,
    A_T,
    BETA_E,
    C_LEAK,
    GRAVITY,
    I_RATED,
    I_V_OFF,
    M_P,
    P_R,
    P_S,
    SIGMA,
    STROKE,
    V_EPS,
    acceleration,
    chamber_volumes,
    friction_slope,
    orifice_flows,
    pressure_derivatives,
    static_equilibrium,
)
from ehydraulic_control.core.rig import RigParameters

__all__ = [
    "DEFAULT_MAX_STEP",
    "INTEGRATORS",
    "REGIME_MAX_STEP",
    "PlantOptionError",
    "PlantOptions",
    "advance_hold",
    "advance_hold_into",
    "check_integrator",
    "hydraulic_frequency",
    "initial_state",
    "integrate_hold",
    "integrate_hold_by_regime",
    "integrate_hold_by_regime_into",
    "integrate_hold_into",
    "max_stable_step",
    "oil_rig",
    "plant_rhs",
    "plant_supply_pressure",
    "regime_step_for",
    "start_state",
    "start_state_into",
    "substeps_for",
    "supply_pressure",
    "true_rig",
    "valve_opening",
]

#: Default upper bound on the RK4 step [s] (accuracy figures in benchmarks/), and the
#: largest accepted: at 250 µs the friction's stiff mode costs 237 µm (docs/results.md).
DEFAULT_MAX_STEP = 1.0e-4
#: The plant's integrators: RK4 at the short step everywhere (the reference), or by regime.
INTEGRATORS = ("rk4", "regime")
#: The regime integrator's longest step [s], and its bound on the hydraulic mode and the
#: valve: ω h ≤ 0.42 (250 µs at the default rig's 267 Hz, where it holds 199 nm).
REGIME_MAX_STEP = 2.5e-4
REGIME_OMEGA_H = 0.42
#: outside this many v_ε the friction's slope is at most ≈ F_s/v_ε · 0.01 + σ: not stiff
REGIME_OUTSIDE = 3.0
#: inside this many v_ε (at rest) the slope is within 9 % of its value at v = 0
REGIME_INSIDE = 0.3

N_STATE = 10
#: the states beyond the paper's and the spool's
LOAD_X, LOAD_V, ACCUMULATOR, PLAY = 6, 7, 8, 9


class PlantOptionError(ValueError):
    """A plant realism option breaks its rule."""


@dataclass(frozen=True)
class PlantOptions:
    """Realism of the simulated rig beyond the paper's model (SI units).

    Off by default where the paper assumes it away (ideal valve, constant
    supply); end stops and the pressure floor are always on, since a real
    piston stops at its ends and no absolute pressure goes below zero.

    valve_bandwidth_hz, valve_damping: second-order spool lag (0 Hz = ideal).
    spool_null_offset: current [A] added to the command at the spool.
    supply_dip_depth, supply_dip_start, supply_dip_duration: a raised-cosine
        dip of p_S [Pa, s, s]. supply_ripple_amplitude, supply_ripple_hz: a
        sinusoidal ripple on p_S [Pa, Hz].
    supply_scale: share of p_S − p_R available (1 = healthy, 0 = supply lost).
    valve_stuck: the spool stays where it is.
    end_stop_stiffness, end_stop_damping: contact at ±stroke [N/m, N·s/m].
    pressure_floor: lowest absolute chamber pressure [Pa].
    beta_e_scale, friction_scale, mass_scale: true/nominal factors for the plant.

    What the law's model lacks (off by default; each in its range, :data:`RANGES`;
    sources and typical values in docs/plant.md):

    load_mass [kg], load_frequency_hz, load_damping_ratio: the piston drives a mass
        through a spring-damper (the specimen or fixture); the frequency is the
        load's on a piston held still. On the oil column's spring the two masses
        have two modes, the lower one near that frequency while the oil is the
        stiffer spring. Gravity acts on the load too.
    valve_lap_ratio: spool lap as a share of the rated current: > 0 an overlap (a
        dead band of ± that share), < 0 an underlap (twice the flow gain within it).
    valve_hysteresis_ratio: the width of the spool's play on the command.
    valve_threshold_ratio: the smallest change of command that moves the spool.
    valve_saturation_ratio: the spool's stop (0 = none): no more flow than this
        share of the rated current gives (1 = the rated flow).
    line_volume_b, line_volume_t [m³]: hose and pipe volume between the valve and
        each chamber, beyond the rig file's.
    accumulator_gas_volume [m³] (0 = a stiff supply), pump_flow [m³/s],
        pump_pressure_droop [Pa]: p_S is an accumulator's pressure (isothermal gas,
        that volume at the nominal p_S), filled by a pressure-compensated pump
        (full flow this far below p_S) and drained by the valve.
    oil_temperature_rise [K], oil_warm_up_time [s], beta_e_temperature_coefficient,
        viscosity_temperature_coefficient [1/K]: the oil warms by the rise as
        1 − e^(−t/τ); β_e falls by its coefficient per kelvin, the viscosity by
        e^(−b ΔT): the leakage C_L grows as 1/viscosity, the viscous friction σ
        falls with it.
    """

    valve_bandwidth_hz: float = 0.0
    valve_damping: float = 0.7
    spool_null_offset: float = 0.0
    supply_dip_depth: float = 0.0
    supply_dip_start: float = 0.0
    supply_dip_duration: float = 0.05
    supply_ripple_amplitude: float = 0.0
    supply_ripple_hz: float = 0.0
    supply_scale: float = 1.0
    valve_stuck: bool = False
    end_stop_stiffness: float = 1.0e8
    end_stop_damping: float = 5.0e4
    pressure_floor: float = 1.0e4
    beta_e_scale: float = 1.0
    friction_scale: float = 1.0
    mass_scale: float = 1.0
    load_mass: float = 0.0
    load_frequency_hz: float = 100.0
    load_damping_ratio: float = 0.05
    valve_lap_ratio: float = 0.0
    valve_hysteresis_ratio: float = 0.0
    valve_threshold_ratio: float = 0.0
    valve_saturation_ratio: float = 0.0
    line_volume_b: float = 0.0
    line_volume_t: float = 0.0
    accumulator_gas_volume: float = 0.0
    pump_flow: float = 1.0e-3
    pump_pressure_droop: float = 1.0e6
    oil_temperature_rise: float = 0.0
    oil_warm_up_time: float = 600.0
    beta_e_temperature_coefficient: float = 0.005
    viscosity_temperature_coefficient: float = 0.03

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "valve_stuck":
                if not isinstance(value, bool):
                    raise PlantOptionError(f"valve_stuck = {value!r} must be true or false")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise PlantOptionError(f"{f.name} = {value!r} must be a finite number")
            object.__setattr__(self, f.name, float(value))
        for name in ("valve_bandwidth_hz", "supply_dip_depth", "supply_dip_start",
                     "supply_ripple_amplitude", "supply_ripple_hz", "end_stop_damping",
                     "pressure_floor"):
            if getattr(self, name) < 0.0:
                raise PlantOptionError(f"{name} = {getattr(self, name)} must not be negative")
        for name in ("valve_damping", "supply_dip_duration", "end_stop_stiffness",
                     "beta_e_scale", "mass_scale"):
            if getattr(self, name) <= 0.0:
                raise PlantOptionError(f"{name} = {getattr(self, name)} must be positive")
        if self.friction_scale < 0.0:
            raise PlantOptionError(f"friction_scale = {self.friction_scale} must not be negative")
        if not 0.0 <= self.supply_scale <= 1.0:
            raise PlantOptionError(f"supply_scale = {self.supply_scale} must lie in [0, 1]")
        for name, (low, high, unit) in RANGES.items():
            value = getattr(self, name)
            if name in OFF_AT_ZERO and value == 0.0:
                continue
            if not low <= value <= high:
                off = " (or 0, off)" if name in OFF_AT_ZERO else ""
                raise PlantOptionError(f"{name} = {value:g} must lie in [{low:g}, {high:g}]"
                                       f"{off} {unit}".rstrip())

    def vector(self) -> np.ndarray:
        """The options as a float array for the compiled kernels."""
        return np.array([float(getattr(self, name)) for name in PLANT_VECTOR_FIELDS])

    def as_dict(self) -> dict[str, float | bool]:
        return asdict(self)


#: the physical range of each option the law's model lacks: low, high, unit
RANGES: dict[str, tuple[float, float, str]] = {
    "load_mass": (0.0, 1000.0, "kg"),
    "load_frequency_hz": (5.0, 1000.0, "Hz"),
    "load_damping_ratio": (0.001, 2.0, ""),
    "valve_lap_ratio": (-0.2, 0.2, "of the rated current"),
    "valve_hysteresis_ratio": (0.0, 0.1, "of the rated current"),
    "valve_threshold_ratio": (0.0, 0.05, "of the rated current"),
    "valve_saturation_ratio": (0.5, 3.0, "of the rated current"),
    "line_volume_b": (0.0, 5.0e-3, "m³"),
    "line_volume_t": (0.0, 5.0e-3, "m³"),
    "accumulator_gas_volume": (1.0e-5, 0.1, "m³"),
    "pump_flow": (1.0e-5, 0.05, "m³/s"),
    "pump_pressure_droop": (1.0e4, 1.0e7, "Pa"),
    "oil_temperature_rise": (0.0, 60.0, "K"),
    "oil_warm_up_time": (1.0, 1.0e5, "s"),
    "beta_e_temperature_coefficient": (0.0, 0.02, "1/K"),
    "viscosity_temperature_coefficient": (0.0, 0.1, "1/K"),
}
#: options whose 0 means off, outside their range
OFF_AT_ZERO = ("valve_saturation_ratio", "accumulator_gas_volume")

PLANT_VECTOR_FIELDS = tuple(f.name for f in fields(PlantOptions))
VALVE_BW = PLANT_VECTOR_FIELDS.index("valve_bandwidth_hz")
VALVE_ZETA = PLANT_VECTOR_FIELDS.index("valve_damping")
NULL_OFFSET = PLANT_VECTOR_FIELDS.index("spool_null_offset")
DIP_DEPTH = PLANT_VECTOR_FIELDS.index("supply_dip_depth")
DIP_START = PLANT_VECTOR_FIELDS.index("supply_dip_start")
DIP_DURATION = PLANT_VECTOR_FIELDS.index("supply_dip_duration")
RIPPLE_AMP = PLANT_VECTOR_FIELDS.index("supply_ripple_amplitude")
RIPPLE_HZ = PLANT_VECTOR_FIELDS.index("supply_ripple_hz")
SUPPLY_SCALE = PLANT_VECTOR_FIELDS.index("supply_scale")
VALVE_STUCK = PLANT_VECTOR_FIELDS.index("valve_stuck")
STOP_K = PLANT_VECTOR_FIELDS.index("end_stop_stiffness")
STOP_C = PLANT_VECTOR_FIELDS.index("end_stop_damping")
P_FLOOR = PLANT_VECTOR_FIELDS.index("pressure_floor")
LOAD_MASS = PLANT_VECTOR_FIELDS.index("load_mass")
LOAD_HZ = PLANT_VECTOR_FIELDS.index("load_frequency_hz")
LOAD_ZETA = PLANT_VECTOR_FIELDS.index("load_damping_ratio")
LAP = PLANT_VECTOR_FIELDS.index("valve_lap_ratio")
HYSTERESIS = PLANT_VECTOR_FIELDS.index("valve_hysteresis_ratio")
THRESHOLD = PLANT_VECTOR_FIELDS.index("valve_threshold_ratio")
SATURATION = PLANT_VECTOR_FIELDS.index("valve_saturation_ratio")
GAS_VOLUME = PLANT_VECTOR_FIELDS.index("accumulator_gas_volume")
PUMP_FLOW = PLANT_VECTOR_FIELDS.index("pump_flow")
PUMP_DROOP = PLANT_VECTOR_FIELDS.index("pump_pressure_droop")
OIL_RISE = PLANT_VECTOR_FIELDS.index("oil_temperature_rise")
OIL_TAU = PLANT_VECTOR_FIELDS.index("oil_warm_up_time")
BETA_TC = PLANT_VECTOR_FIELDS.index("beta_e_temperature_coefficient")
VISCOSITY_TC = PLANT_VECTOR_FIELDS.index("viscosity_temperature_coefficient")


def true_rig(nominal: RigParameters, options: PlantOptions) -> RigParameters:
    """The plant's true parameters: the nominal rig with the mismatch factors and the
    line volumes applied."""
    return nominal.replace(
        V_b0=nominal.V_b0 + options.line_volume_b,
        V_t0=nominal.V_t0 + options.line_volume_t,
        beta_e=nominal.beta_e * options.beta_e_scale,
        m_p=nominal.m_p * options.mass_scale,
        F_c=nominal.F_c * options.friction_scale,
        F_s=nominal.F_s * options.friction_scale,
        sigma=nominal.sigma * options.friction_scale,
    )


def initial_state(rig: RigParameters, options: PlantOptions, x_p: float = 0.0) -> np.ndarray:
    """The plant at rest at ``x_p`` [m] (``rig`` the true one, :func:`true_rig`): the
    pressures and current that hold the piston and the load at rest
    (:func:`model.static_equilibrium`, the load's weight carried through the load path,
    whose spring it compresses), the accumulator at the nominal p_S."""
    weight = options.load_mass * rig.g
    p_b, p_t, i_eq = static_equilibrium(rig, F_L=rig.F_L + weight)
    y = np.zeros(N_STATE)
    y[:6] = (x_p, 0.0, p_b, p_t, i_eq, 0.0)
    sag = 0.0
    if options.load_mass > 0.0:
        sag = rig.g / (2.0 * math.pi * options.load_frequency_hz) ** 2
    y[LOAD_X] = x_p - sag
    y[ACCUMULATOR] = rig.p_S
    y[PLAY] = i_eq
    return y


@njit(cache=True)
def _supply(t: float, p_source: float, rig_vec: np.ndarray, plant: np.ndarray) -> float:
    """p_S at the valve [Pa] from the source's pressure: dip, ripple and supply loss."""
    p_S = p_source
    depth = plant[DIP_DEPTH]
    if depth > 0.0:
        u = (t - plant[DIP_START]) / plant[DIP_DURATION]
        if 0.0 < u < 1.0:
            p_S -= depth * 0.5 * (1.0 - math.cos(2.0 * math.pi * u))
    if plant[RIPPLE_AMP] > 0.0:
        p_S += plant[RIPPLE_AMP] * math.sin(2.0 * math.pi * plant[RIPPLE_HZ] * t)
    return rig_vec[P_R] + plant[SUPPLY_SCALE] * (p_S - rig_vec[P_R])


@njit(cache=True)
def supply_pressure(t: float, rig_vec: np.ndarray, plant: np.ndarray) -> float:
    """Supply pressure at the valve p_S(t) [Pa] of a stiff supply: dip, ripple and
    supply loss (:func:`plant_supply_pressure` with an accumulator)."""
    return _supply(t, rig_vec[P_S], rig_vec, plant)


@njit(cache=True)
def plant_supply_pressure(t: float, state: np.ndarray, rig_vec: np.ndarray,
                          plant: np.ndarray) -> float:
    """p_S(t) at the valve [Pa] of the plant in ``state``: the accumulator's pressure
    when there is one, else the rig's."""
    if plant[GAS_VOLUME] > 0.0 and state.shape[0] > ACCUMULATOR:
        return _supply(t, state[ACCUMULATOR], rig_vec, plant)
    return _supply(t, rig_vec[P_S], rig_vec, plant)


@njit(cache=True)
def oil_rig(rig_vec: np.ndarray, plant: np.ndarray, t: float) -> np.ndarray:
    """The rig vector with the oil at its temperature at ``t`` [s]: ΔT = rise (1 −
    e^(−t/τ)), β_e (1 − a ΔT), C_L e^(b ΔT), σ e^(−b ΔT) (the leakage is laminar, as
    the viscous friction is: both go with the viscosity, ν ∝ e^(−b ΔT)); ``rig_vec``
    itself when the oil does not warm."""
    rise = plant[OIL_RISE]
    if rise <= 0.0:
        return rig_vec
    dT = rise * (1.0 - math.exp(-t / plant[OIL_TAU]))
    out = rig_vec.copy()
    out[BETA_E] = rig_vec[BETA_E] * (1.0 - plant[BETA_TC] * dT)
    thinning = math.exp(-plant[VISCOSITY_TC] * dT)
    out[C_LEAK] = rig_vec[C_LEAK] / thinning
    out[SIGMA] = rig_vec[SIGMA] * thinning
    return out


@njit(cache=True)
def valve_opening(i_spool: float, rig_vec: np.ndarray, plant: np.ndarray) -> float:
    """The equivalent current the orifices see for the spool at ``i_spool`` [A]: its
    stop (saturation), then its lap, both about the hydraulic null i_v,off."""
    if plant[SATURATION] <= 0.0 and plant[LAP] == 0.0:
        return i_spool  # the paper's valve, bit for bit
    rated = rig_vec[I_RATED]
    ibar = i_spool - rig_vec[I_V_OFF]
    stop = plant[SATURATION] * rated
    if stop > 0.0:
        ibar = min(max(ibar, -stop), stop)
    lap = plant[LAP] * rated
    if lap > 0.0:  # overlap: no opening within ±lap
        ibar = max(ibar - lap, 0.0) if ibar >= 0.0 else min(ibar + lap, 0.0)
    elif lap < 0.0:  # underlap: both edges open within ±|lap|, twice the gain
        if abs(ibar) < -lap:
            ibar = 2.0 * ibar
        else:
            ibar = ibar - lap if ibar >= 0.0 else ibar + lap
    return rig_vec[I_V_OFF] + ibar


@njit(cache=True)
def plant_rhs(t: float, state: np.ndarray, i_v: float, F_L: float, rig_vec: np.ndarray,
              plant: np.ndarray, out: np.ndarray) -> None:
    """Right-hand side d/dt of the state written into ``out`` (module docstring).

    Eqs. (8), (9) for the motion with end-stop contact, (1), (2) for the
    pressures with the valve flow of the spool current i_s, and the spool lag
    ï_s = ω² (u + offset − i_s) − 2 ζ ω i̇_s when the valve is not ideal (u the
    command after the play, :func:`start_state`). With a load path the spring-damper
    force k (x_p − x_L) + c (v_p − v_L) pulls the piston and drives the load; with an
    accumulator ṗ_A = (q_pump − q_S) p_A² / (V_g p_S,nom), q_S the flow the valve
    takes from the supply.
    """
    n = state.shape[0]
    x_p = state[0]
    v_p = state[1]
    p_b = state[2]
    p_t = state[3]
    ideal = plant[VALVE_BW] <= 0.0
    stuck = plant[VALVE_STUCK] != 0.0
    u = i_v
    if n > PLAY and (plant[HYSTERESIS] > 0.0 or plant[THRESHOLD] > 0.0):
        u = state[PLAY]
    i_spool = u + plant[NULL_OFFSET] if (ideal and not stuck) else state[4]
    i_open = valve_opening(i_spool, rig_vec, plant)
    p_S = plant_supply_pressure(t, state, rig_vec, plant)
    dp_b, dp_t = pressure_derivatives(x_p, v_p, p_b, p_t, i_open, p_S, rig_vec[P_R], rig_vec)
    if p_b <= plant[P_FLOOR] and dp_b < 0.0:
        dp_b = 0.0
    if p_t <= plant[P_FLOOR] and dp_t < 0.0:
        dp_t = 0.0
    accel = acceleration(v_p, p_b, p_t, F_L, rig_vec)
    stroke = rig_vec[STROKE]
    if x_p > stroke:
        contact = plant[STOP_K] * (x_p - stroke) + plant[STOP_C] * v_p
        if contact > 0.0:
            accel -= contact / rig_vec[M_P]
    elif x_p < -stroke:
        contact = plant[STOP_K] * (x_p + stroke) + plant[STOP_C] * v_p
        if contact < 0.0:
            accel -= contact / rig_vec[M_P]
    if n > LOAD_V:
        out[LOAD_X] = 0.0
        out[LOAD_V] = 0.0
        out[ACCUMULATOR] = 0.0
        out[PLAY] = 0.0
        m_L = plant[LOAD_MASS]
        if m_L > 0.0:
            w = 2.0 * math.pi * plant[LOAD_HZ]
            spring = (m_L * w * w * (x_p - state[LOAD_X])
                      + 2.0 * plant[LOAD_ZETA] * m_L * w * (v_p - state[LOAD_V]))
            accel -= spring / rig_vec[M_P]
            out[LOAD_X] = state[LOAD_V]
            out[LOAD_V] = spring / m_L - rig_vec[GRAVITY]
        if plant[GAS_VOLUME] > 0.0:
            q_b, q_t = orifice_flows(i_open, p_b, p_t, p_S, rig_vec[P_R], rig_vec)
            q_S = q_b if i_open >= rig_vec[I_V_OFF] else -q_t
            p_A = state[ACCUMULATOR]
            share = min(max((rig_vec[P_S] - p_A) / plant[PUMP_DROOP], 0.0), 1.0)
            out[ACCUMULATOR] = ((plant[PUMP_FLOW] * share - q_S) * p_A * p_A
                                / (plant[GAS_VOLUME] * rig_vec[P_S]))
    out[0] = v_p
    out[1] = accel
    out[2] = dp_b
    out[3] = dp_t
    if ideal or stuck:
        out[4] = 0.0
        out[5] = 0.0
    else:
        w = 2.0 * math.pi * plant[VALVE_BW]
        out[4] = state[5]
        out[5] = (w * w * (u + plant[NULL_OFFSET] - state[4])
                  - 2.0 * plant[VALVE_ZETA] * w * state[5])


@njit(cache=True)
def start_state(state: np.ndarray, i_v: float, rig_vec: np.ndarray,
                plant: np.ndarray) -> np.ndarray:
    """A copy of ``state`` to step a hold of ``i_v`` from (every integrator of the
    plant starts a hold here): :func:`start_state_into` on the copy."""
    y = state.copy()
    start_state_into(y, i_v, rig_vec, plant)
    return y


@njit(cache=True)
def start_state_into(y: np.ndarray, i_v: float, rig_vec: np.ndarray,
                     plant: np.ndarray) -> None:
    """The state ``y``, in place, ready to step a hold of ``i_v`` from: the command
    through the valve's play (hysteresis: the output stays within half the width of
    the command) and threshold (it moves only for a change of at least that), then,
    with the ideal valve, the spool where the command puts it."""
    u = i_v
    if y.shape[0] > PLAY and (plant[HYSTERESIS] > 0.0 or plant[THRESHOLD] > 0.0):
        rated = rig_vec[I_RATED]
        half = 0.5 * plant[HYSTERESIS] * rated
        target = min(max(y[PLAY], i_v - half), i_v + half)
        if abs(target - y[PLAY]) >= plant[THRESHOLD] * rated:
            y[PLAY] = target
        u = y[PLAY]
    if plant[VALVE_BW] <= 0.0 and plant[VALVE_STUCK] == 0.0:
        y[4] = u + plant[NULL_OFFSET]
        y[5] = 0.0


@njit(cache=True)
def _rk4_step(y: np.ndarray, ts: float, h: float, i_v: float, F_L: float,
              rig_vec: np.ndarray, plant: np.ndarray, k1: np.ndarray, k2: np.ndarray,
              k3: np.ndarray, k4: np.ndarray, tmp: np.ndarray) -> None:
    """One RK4 step of ``h`` from ``y`` in place, ``k1`` the rhs at (ts, y) already;
    then the pressure floor."""
    n = y.shape[0]
    for j in range(n):
        tmp[j] = y[j] + 0.5 * h * k1[j]
    plant_rhs(ts + 0.5 * h, tmp, i_v, F_L, rig_vec, plant, k2)
    for j in range(n):
        tmp[j] = y[j] + 0.5 * h * k2[j]
    plant_rhs(ts + 0.5 * h, tmp, i_v, F_L, rig_vec, plant, k3)
    for j in range(n):
        tmp[j] = y[j] + h * k3[j]
    plant_rhs(ts + h, tmp, i_v, F_L, rig_vec, plant, k4)
    for j in range(n):
        y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    floor = plant[P_FLOOR]
    if y[2] < floor:
        y[2] = floor
    if y[3] < floor:
        y[3] = floor


@njit(cache=True)
def integrate_hold(state: np.ndarray, t: float, i_v: float, F_L: float, dt: float,
                   n_sub: int, rig_vec: np.ndarray, plant: np.ndarray) -> np.ndarray:
    """Advance ``state`` by ``dt`` [s] with the command ``i_v`` held, in ``n_sub`` RK4 steps
    (the oil's temperature that of the hold's start: it drifts over minutes); a new
    array (:func:`integrate_hold_into` on a copy)."""
    y = state.copy()
    integrate_hold_into(y, t, i_v, F_L, dt, n_sub, rig_vec, plant,
                        np.empty((5, state.shape[0])))
    return y


@njit(cache=True)
def integrate_hold_into(y: np.ndarray, t: float, i_v: float, F_L: float, dt: float,
                        n_sub: int, rig_vec: np.ndarray, plant: np.ndarray,
                        work: np.ndarray) -> None:
    """:func:`integrate_hold` in place: ``y`` advanced, ``work`` (5 rows of the state's
    length) its scratch, so that a caller stepping many holds (the law's horizon, each
    sample) allocates nothing per hold."""
    rig_vec = oil_rig(rig_vec, plant, t)
    start_state_into(y, i_v, rig_vec, plant)
    k1, k2, k3, k4, tmp = work[0], work[1], work[2], work[3], work[4]
    h = dt / n_sub
    for step in range(n_sub):
        ts = t + step * h
        plant_rhs(ts, y, i_v, F_L, rig_vec, plant, k1)
        _rk4_step(y, ts, h, i_v, F_L, rig_vec, plant, k1, k2, k3, k4, tmp)


@njit(cache=True)
def hydraulic_frequency(x_p: float, rig_vec: np.ndarray) -> float:
    """The oil column's natural frequency at x_p [rad/s]:
    ω_h² = β_e (A_b²/V_b + A_t²/V_t)/m_p, the volumes of Eqs. (1), (2)."""
    V_b, V_t = chamber_volumes(x_p, rig_vec)
    return math.sqrt(rig_vec[BETA_E] * (rig_vec[A_B] ** 2 / V_b + rig_vec[A_T] ** 2 / V_t)
                     / rig_vec[M_P])


@njit(cache=True)
def _etd_rk4_step(y: np.ndarray, ts: float, h: float, lam: float, i_v: float, F_L: float,
                  rig_vec: np.ndarray, plant: np.ndarray, k1: np.ndarray, ka: np.ndarray,
                  kb: np.ndarray, kc: np.ndarray, a: np.ndarray, b: np.ndarray,
                  c: np.ndarray) -> None:
    """One exponential RK4 step (Cox and Matthews 2002, ETDRK4) of ``h`` in place: the
    friction's slope at rest, v̇ ≈ −lam v, integrated exactly, the rest of v̇ and the
    other states by the scheme's stages; ``k1`` the rhs at (ts, y), lam h ≥ 1."""
    n = y.shape[0]
    z = -lam * h
    E, E2 = math.exp(z), math.exp(0.5 * z)
    Q = (E2 - 1.0) / -lam
    z3 = z * z * z
    f1 = h * (-4.0 - z + E * (4.0 - 3.0 * z + z * z)) / z3
    f2 = h * (2.0 + z + E * (z - 2.0)) / z3
    f3 = h * (-4.0 - 3.0 * z - z * z + E * (4.0 - z)) / z3
    N0 = k1[1] + lam * y[1]  # v̇ without its linear part
    for j in range(n):
        a[j] = y[j] + 0.5 * h * k1[j]
    a[1] = E2 * y[1] + Q * N0
    plant_rhs(ts + 0.5 * h, a, i_v, F_L, rig_vec, plant, ka)
    Na = ka[1] + lam * a[1]
    for j in range(n):
        b[j] = y[j] + 0.5 * h * ka[j]
    b[1] = E2 * y[1] + Q * Na
    plant_rhs(ts + 0.5 * h, b, i_v, F_L, rig_vec, plant, kb)
    Nb = kb[1] + lam * b[1]
    for j in range(n):
        c[j] = a[j] + 0.5 * h * (2.0 * kb[j] - k1[j])
    c[1] = E2 * a[1] + Q * (2.0 * Nb - N0)
    plant_rhs(ts + h, c, i_v, F_L, rig_vec, plant, kc)
    Nc = kc[1] + lam * c[1]
    v_new = E * y[1] + f1 * N0 + 2.0 * f2 * (Na + Nb) + f3 * Nc
    for j in range(n):
        y[j] += h / 6.0 * (k1[j] + 2.0 * ka[j] + 2.0 * kb[j] + kc[j])
    y[1] = v_new
    floor = plant[P_FLOOR]
    if y[2] < floor:
        y[2] = floor
    if y[3] < floor:
        y[3] = floor


@njit(cache=True)
def integrate_hold_by_regime(state: np.ndarray, t: float, i_v: float, F_L: float,
                             dt: float, n_sub: int, long_step: float, rig_vec: np.ndarray,
                             plant: np.ndarray) -> np.ndarray:
    """Advance ``state`` by ``dt`` [s] in steps of ``long_step`` where the friction's
    regime allows (:func:`integrate_hold_by_regime_into`); a new array."""
    y = state.copy()
    integrate_hold_by_regime_into(y, t, i_v, F_L, dt, n_sub, long_step, rig_vec, plant,
                                  np.empty((7, state.shape[0])))
    return y


@njit(cache=True)
def integrate_hold_by_regime_into(y: np.ndarray, t: float, i_v: float, F_L: float,
                                  dt: float, n_sub: int, long_step: float,
                                  rig_vec: np.ndarray, plant: np.ndarray,
                                  work: np.ndarray) -> None:
    """Advance ``y`` in place by ``dt`` [s] in steps of ``long_step`` (and ω_h h ≤
    ``REGIME_OMEGA_H`` at the step's position) where the friction's regime allows:
    RK4 while |v| stays above ``REGIME_OUTSIDE`` v_ε over the step, the exponential
    RK4 at rest while |v| stays below ``REGIME_INSIDE`` v_ε; else RK4 at ``dt / n_sub``,
    and a quarter of that in end-stop contact or when the step would reach it. ``work``:
    7 rows of the state's length, its scratch.

    How far v can move within a step h is bounded from the step's start by
    h |v̇| + h²/2 |Ḟ_p|/m_p (Eq. (9) with the force's rate from (1), (2)).
    """
    rig_vec = oil_rig(rig_vec, plant, t)
    start_state_into(y, i_v, rig_vec, plant)
    k1, k2, k3, k4, tmp, a, b = work[0], work[1], work[2], work[3], work[4], work[5], work[6]
    short = dt / n_sub
    outside = REGIME_OUTSIDE * rig_vec[V_EPS]
    inside = REGIME_INSIDE * rig_vec[V_EPS]
    m = rig_vec[M_P]
    elapsed = 0.0
    while dt - elapsed > 1e-9 * dt:
        ts = t + elapsed
        plant_rhs(ts, y, i_v, F_L, rig_vec, plant, k1)
        left = dt - elapsed
        x = min(max(y[0], -rig_vec[STROKE]), rig_vec[STROKE])
        h = min(long_step, REGIME_OMEGA_H / hydraulic_frequency(x, rig_vec), left)
        reach = h * abs(k1[1]) + 0.5 * h * h * abs(rig_vec[A_B] * k1[2]
                                                    - rig_vec[A_T] * k1[3]) / m
        lam = 0.0
        if abs(y[0]) + h * abs(y[1]) > rig_vec[STROKE]:
            # in contact, or reaching it within the step: the contact force's kink
            # costs first order in the step that holds it; a quarter of the short step
            h = min(0.25 * short, left)
        elif abs(y[1]) + reach < inside:
            lam = friction_slope(y[1], rig_vec) / m
            if lam * h < 1.0:  # not stiff here: no need, and the weights would cancel
                lam = 0.0
                h = min(short, left)
        elif abs(y[1]) - reach < outside:
            h = min(short, left)
        if left - h < 0.125 * short:  # no sliver at the period's end
            h = left
        if lam > 0.0:
            _etd_rk4_step(y, ts, h, lam, i_v, F_L, rig_vec, plant, k1, k2, k3, k4, tmp, a,
                          b)
        else:
            _rk4_step(y, ts, h, i_v, F_L, rig_vec, plant, k1, k2, k3, k4, tmp)
        elapsed += h


@njit(cache=True)
def advance_hold(state: np.ndarray, t: float, i_v: float, F_L: float, dt: float,
                 n_sub: int, long_step: float, rig_vec: np.ndarray,
                 plant: np.ndarray) -> np.ndarray:
    """The plant over one hold: RK4 (``long_step`` ≤ the short step) or by regime."""
    if long_step * n_sub > dt * (1.0 + 1e-9):
        return integrate_hold_by_regime(state, t, i_v, F_L, dt, n_sub, long_step,
                                        rig_vec, plant)
    return integrate_hold(state, t, i_v, F_L, dt, n_sub, rig_vec, plant)


@njit(cache=True)
def advance_hold_into(y: np.ndarray, t: float, i_v: float, F_L: float, dt: float,
                      n_sub: int, long_step: float, rig_vec: np.ndarray, plant: np.ndarray,
                      work: np.ndarray) -> None:
    """:func:`advance_hold` in place, ``work`` (7 rows of the state's length) its
    scratch."""
    if long_step * n_sub > dt * (1.0 + 1e-9):
        integrate_hold_by_regime_into(y, t, i_v, F_L, dt, n_sub, long_step, rig_vec, plant,
                                      work)
    else:
        integrate_hold_into(y, t, i_v, F_L, dt, n_sub, rig_vec, plant, work)


def max_stable_step(rig: RigParameters, options: PlantOptions | None = None) -> float:
    """Largest RK4 step [s] stable on the stiffest mode.

    The friction slope at v = 0 is about F_s/v_ε + σ, an eigenvalue
    λ ≈ −(F_s/v_ε + σ)/m_p; the end stop adds √(k/m) and c/m. RK4 is stable
    on the real axis for |λ| h < 2.78 (and on the imaginary axis up to 2.83).
    """
    lam = (rig.F_s / rig.v_eps + rig.sigma) / rig.m_p
    if options is not None:
        lam = max(lam, options.end_stop_damping / rig.m_p,
                  math.sqrt(options.end_stop_stiffness / rig.m_p), _fast_modes(rig, options))
    return 2.78 / lam


def _fast_modes(rig: RigParameters, options: PlantOptions) -> float:
    """|λ| of the options' own modes [1/s]: the load path's spring on the two masses,
    √(k_L/m_L + k_L/m_p) (its damping's part added; the oil column's own mode is far
    inside the step's bound), and the accumulator's refill, (q_pump/droop) p_S/V_g at
    the nominal p_S."""
    lam = 0.0
    if options.load_mass > 0.0:
        w = 2.0 * math.pi * options.load_frequency_hz
        lam = w * math.sqrt(1.0 + options.load_mass / rig.m_p) \
            * (1.0 + options.load_damping_ratio)
    if options.accumulator_gas_volume > 0.0:
        lam = max(lam, options.pump_flow / options.pump_pressure_droop * rig.p_S
                  / options.accumulator_gas_volume)
    return lam


def substeps_for(dt: float, rig: RigParameters, options: PlantOptions | None = None,
                 max_step: float = DEFAULT_MAX_STEP) -> int:
    """RK4 sub-steps per control period ``dt`` [s]: within ``max_step`` and stable."""
    h = min(max_step, 0.5 * max_stable_step(rig, options))
    return max(1, math.ceil(dt / h - 1e-9))


def regime_step_for(dt: float, rig: RigParameters, options: PlantOptions | None = None,
                    regime_step: float = REGIME_MAX_STEP) -> float:
    """The regime integrator's long step [s] within the period ``dt``: ``regime_step``,
    held to ω h ≤ ``REGIME_OMEGA_H`` on the valve's lag (the kernel holds it on the
    hydraulic mode at each step's position, :func:`hydraulic_frequency`)."""
    h = min(regime_step, dt)
    if options is not None and options.valve_bandwidth_hz > 0.0:
        h = min(h, REGIME_OMEGA_H / (2.0 * math.pi * options.valve_bandwidth_hz))
    if options is not None and _fast_modes(rig, options) > 0.0:
        h = min(h, REGIME_OMEGA_H / _fast_modes(rig, options))
    return h


def check_integrator(integrator: str, max_step: float) -> None:
    """Refuse an unknown integrator or a short step above the accuracy bound (ValueError)."""
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator = {integrator!r} must be one of {', '.join(INTEGRATORS)}")
    if isinstance(max_step, bool) or not isinstance(max_step, (int, float)) \
            or not math.isfinite(max_step) or max_step <= 0.0:
        raise ValueError(f"max_step = {max_step!r} s must be a positive number")
    if max_step > DEFAULT_MAX_STEP * (1.0 + 1e-12):
        raise ValueError(f"max_step = {max_step:g} s is above the accuracy bound "
                         f"{DEFAULT_MAX_STEP:g} s: the friction's stiff mode near v = 0 "
                         f"then costs far more than 1 µm (docs/results.md)")
