"""The simulated rig as one object: true plant, realism, sensors, command safety.

Shared by the offline runner and the ``plant_sim`` node, so both step the very
same way: read the sensors at t_k, hold a command until t_(k+1), integrate.
"""

from __future__ import annotations

import math

import numpy as np

from ehydraulic_control.core.integrator import (
    ACCUMULATOR,
    DEFAULT_MAX_STEP,
    LOAD_V,
    LOAD_X,
    PLAY,
    PlantOptions,
    check_integrator,
    initial_state,
    integrate_hold,
    integrate_hold_by_regime,
    plant_supply_pressure,
    regime_step_for,
    substeps_for,
    true_rig,
)
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_sim.sensors import Reading, SensorOptions, Sensors

__all__ = ["COMMAND_POLICIES", "CommandCheck", "PlantSimulator"]

COMMAND_POLICIES = ("hold_last", "zero")


class CommandCheck:
    """Outcome of screening one command: the value applied and why, if replaced."""

    __slots__ = ("applied", "problem")

    def __init__(self, applied: float, problem: str) -> None:
        self.applied = applied
        self.problem = problem


class PlantSimulator:
    """The rig: nominal rig + :class:`PlantOptions` mismatch, sensors, a period ``dt``.

    ``command_limit`` [A] is the hard bound beyond which a command is refused
    (held at the last good value or zero, by ``command_policy``).
    """

    def __init__(self, nominal: RigParameters, dt: float, *,
                 options: PlantOptions | None = None,
                 sensor_options: SensorOptions | None = None,
                 initial_position: float = 0.0, command_limit: float | None = None,
                 command_policy: str = "hold_last",
                 max_step: float = DEFAULT_MAX_STEP, integrator: str = "rk4") -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt = {dt!r} s must be positive")
        check_integrator(integrator, max_step)
        if command_policy not in COMMAND_POLICIES:
            raise ValueError(f"command_policy = {command_policy!r} must be one of "
                             f"{COMMAND_POLICIES}")
        self.nominal = nominal
        self.dt = float(dt)
        self.options = options or PlantOptions()
        self.rig = true_rig(nominal, self.options)
        self.sensors = Sensors(sensor_options or SensorOptions())
        self.command_limit = 2.0 * nominal.i_rated if command_limit is None else command_limit
        self.command_policy = command_policy
        self.max_step = max_step
        self.integrator = integrator
        self.initial_position = float(initial_position)
        self._rig_vector = self.rig.vector()
        self.set_options(self.options)
        self.reset()

    def set_options(self, options: PlantOptions) -> None:
        """Change realism or faults live (the true rig follows the scale factors). A
        state that an option switched on brings starts where the plant is: the load at
        rest on its spring, moving with the piston; the accumulator at p_S; the play at
        the last command."""
        before = getattr(self, "options", None)
        if before is not None and hasattr(self, "state"):
            y = self.state
            if options.load_mass > 0.0 and before.load_mass <= 0.0:
                y[LOAD_X] = y[0] - self.nominal.g / (2.0 * math.pi
                                                    * options.load_frequency_hz) ** 2
                y[LOAD_V] = y[1]
            if options.accumulator_gas_volume > 0.0 and before.accumulator_gas_volume <= 0.0:
                y[ACCUMULATOR] = self.nominal.p_S
            if not (before.valve_hysteresis_ratio or before.valve_threshold_ratio):
                y[PLAY] = self.last_command
        self.options = options
        self.rig = true_rig(self.nominal, options)
        self._rig_vector = self.rig.vector()
        self._plant_vector = options.vector()
        self.n_sub = substeps_for(self.dt, self.rig, options, self.max_step)
        # the regime integrator's long step; 0: RK4 at the short step throughout
        self.long_step = (regime_step_for(self.dt, self.rig, options)
                          if self.integrator == "regime" else 0.0)

    def reset(self) -> None:
        """Back to rest at the initial position, pressures in static equilibrium."""
        x0 = self.initial_position
        if not (math.isfinite(x0) and abs(x0) < self.rig.stroke):
            raise ValueError(f"initial position {x0!r} m must lie within ±stroke = "
                             f"±{self.rig.stroke} m")
        self.state = initial_state(self.rig, self.options, x0)
        self.step_index = 0
        self.last_command = 0.0
        self.sensors.reset()

    @property
    def time(self) -> float:
        """Simulated time t_k = k·dt [s]."""
        return self.step_index * self.dt

    def supply_pressure(self) -> float:
        """p_S at the valve now [Pa]."""
        return float(plant_supply_pressure(self.time, self.state, self._rig_vector,
                                           self._plant_vector))

    def read(self) -> Reading:
        """Sensor readings at t_k."""
        return self.sensors.read(self.state, self.supply_pressure(), self.rig.p_R)

    def screen(self, i_v: float) -> CommandCheck:
        """Refuse NaN, infinite or out-of-bound commands by the command policy."""
        problem = ""
        if not isinstance(i_v, (int, float)) or not math.isfinite(i_v):
            problem = f"non-finite command {i_v!r} A"
        elif abs(i_v) > self.command_limit:
            problem = f"command {i_v:.4g} A beyond the hard bound ±{self.command_limit:.4g} A"
        if not problem:
            return CommandCheck(float(i_v), "")
        fallback = self.last_command if self.command_policy == "hold_last" else 0.0
        return CommandCheck(fallback, problem)

    def kernel_settings(self) -> tuple[np.ndarray, np.ndarray, int, float]:
        """The true rig's and the options' vectors, the RK4 substeps and the regime's long
        step (0: RK4 throughout): what :meth:`step` integrates with, for compiled callers
        that step :attr:`state` in place (:mod:`ehydraulic_sim.device_cycle`)."""
        return self._rig_vector, self._plant_vector, self.n_sub, self.long_step

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the hold's integrator on a copy of the
        state, which stays as it was: a realtime caller's first period then costs what
        every other does, not the 0.3–0.4 s of the first call."""
        y = self.state.copy()
        if self.long_step > 0.0:
            integrate_hold_by_regime(y, self.time, self.last_command, self.rig.F_L, self.dt,
                                     self.n_sub, self.long_step, self._rig_vector,
                                     self._plant_vector)
        else:
            integrate_hold(y, self.time, self.last_command, self.rig.F_L, self.dt,
                           self.n_sub, self._rig_vector, self._plant_vector)
        self.supply_pressure()

    def step(self, i_v: float) -> None:
        """Hold ``i_v`` [A] (already screened) for one period and advance to t_(k+1)."""
        self.last_command = float(i_v)
        if self.long_step > 0.0:
            self.state = integrate_hold_by_regime(
                self.state, self.time, self.last_command, self.rig.F_L, self.dt, self.n_sub,
                self.long_step, self._rig_vector, self._plant_vector)
        else:
            self.state = integrate_hold(self.state, self.time, self.last_command,
                                        self.rig.F_L, self.dt, self.n_sub, self._rig_vector,
                                        self._plant_vector)
        self.step_index += 1
