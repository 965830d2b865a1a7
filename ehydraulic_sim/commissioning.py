"""Commissioning runs on a simulated rig whose truth is known: for identification's tests
and benchmark.

:func:`draw_rig` draws a true rig around a nominal one (the spreads of the
identification issue: β_e ±25 %, C_v ±20 % per land, friction ±40 %, a valve of
80–300 Hz with damping 0.5–0.9, 0–2 samples of sensor delay);
:func:`record_excitation` records an excitation run on it with the PID, as a
rig engineer would (:class:`core.reference.Excitation`), through the offline
runner with sensor noise and 16-bit inputs, and returns what a bag would hold.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ehydraulic_control.core.defaults import DEFAULT_RATE_HZ
from ehydraulic_control.core.identification import OFFSETS, VALVE_SHAPE, Recording
from ehydraulic_control.core.integrator import PlantOptions
from ehydraulic_control.core.law_registry import default_pid_gains, make_law
from ehydraulic_control.core.reference import Excitation
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_sim.runner import SimulationResult, run_closed_loop
from ehydraulic_sim.sensors import SensorOptions

__all__ = ["TrueRig", "draw_rig", "record_excitation"]


@dataclass(frozen=True)
class TrueRig:
    """A drawn rig: its parameters, its valve and its sensors' delay."""

    rig: RigParameters
    valve_bandwidth_hz: float
    valve_damping: float
    delay_samples: int

    def truth(self, plant: dict | None = None, sensors: dict | None = None
              ) -> dict[str, float]:
        """The values identify estimates, by name; the valve's lap and hysteresis and the
        transducers' offsets from the ``plant`` / ``sensors`` options the run was recorded
        with (:func:`record_excitation`), 0 without them."""
        out = {k: getattr(self.rig, k) for k in ("beta_e", "C_v1", "C_v2", "C_v3", "C_v4",
                                                 "C_L", "i_v_off", "F_c", "F_s", "v_s",
                                                 "sigma")}
        more = (plant or {}) | (sensors or {})
        return out | {"valve_bandwidth_hz": self.valve_bandwidth_hz,
                      "valve_damping": self.valve_damping} | {
            k: float(more.get(k, 0.0)) for k in (*VALVE_SHAPE, *OFFSETS)}


def draw_rig(nominal: RigParameters, seed: int) -> TrueRig:
    """A true rig around ``nominal`` (module docstring), reproducible from ``seed``."""
    rng = np.random.default_rng(seed)

    def spread(share: float) -> float:
        return float(1.0 + rng.uniform(-share, share))

    rig = nominal.replace(beta_e=nominal.beta_e * spread(0.25),
                          **{k: getattr(nominal, k) * spread(0.20)
                             for k in ("C_v1", "C_v2", "C_v3", "C_v4")})
    f_c, f_s, sigma = (nominal.F_c * spread(0.4), nominal.F_s * spread(0.4),
                       nominal.sigma * spread(0.4))
    rig = rig.replace(F_c=f_c, F_s=max(f_s, f_c), sigma=sigma)
    return TrueRig(rig, float(rng.uniform(80.0, 300.0)), float(rng.uniform(0.5, 0.9)),
                   int(rng.integers(0, 3)))


def record_excitation(true: TrueRig, nominal: RigParameters, *, rate: float = DEFAULT_RATE_HZ,
                      reference: Excitation | None = None, pid_p: float = 1.5,
                      position_noise: float = 1e-6, pressure_noise: float = 1e4,
                      adc_bits: int = 16, seed: int = 0, plant: dict | None = None,
                      sensors: dict | None = None
                      ) -> tuple[Recording, SimulationResult]:
    """An excitation run on ``true`` with the PID tuned for ``nominal``: what the law saw
    (the noisy, quantised, delayed readings) and the command, plus the whole result.
    ``plant`` / ``sensors``: more of the true rig's :class:`PlantOptions` and
    :class:`SensorOptions` (the dynamics the law's model lacks, docs/plant.md)."""
    reference = reference or Excitation(ramp_velocity=0.0025, ramp_travel=0.008)
    law = make_law("pid", nominal, 1.0 / rate,
                   pid=replace(default_pid_gains(nominal), p=pid_p))
    sensors = SensorOptions(position_noise_std=position_noise,
                            pressure_noise_std=pressure_noise, adc_bits=adc_bits,
                            delay_samples=true.delay_samples, seed=seed,
                            **(sensors or {}))
    options = PlantOptions(valve_bandwidth_hz=true.valve_bandwidth_hz,
                           valve_damping=true.valve_damping, **(plant or {}))
    result = run_closed_loop(law, reference, true.rig, duration=reference.duration,
                             control_rate=rate, options=options, sensor_options=sensors)
    m = result.info["measured"]
    return Recording(1.0 / rate, m["x_p"], m["p_b"], m["p_t"], result.i_v.copy()), result
