"""Sensor realism: noise, ADC quantisation, transport delay and sensor faults."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = ["POSITION_FAULTS", "PRESSURE_FAULTS", "SENSOR_RANGES", "Reading", "SensorOptions",
           "Sensors"]

POSITION_FAULTS = ("none", "stuck", "dropout", "noise_burst")
PRESSURE_FAULTS = ("none", "fail", "dropout")


class Reading(NamedTuple):
    """What the sensors report for one sample (SI units).

    ``position_valid`` (``pressures_valid``) is False while the position (the
    pressure) sensors drop out: the node then publishes nothing for them; a
    failed pressure sensor reads NaN.
    """

    x_p: float
    v_p: float
    p_b: float
    p_t: float
    p_S: float
    p_R: float
    position_valid: bool
    pressures_valid: bool = True


@dataclass(frozen=True)
class SensorOptions:
    """Sensor realism, all off by default (the paper's ideal measurements).

    position_noise_std [m], velocity_noise_std [m/s], pressure_noise_std [Pa]:
    white Gaussian noise. adc_bits: quantisation of position over
    ±position_range [m] and of pressures over 0..pressure_range [Pa]
    (0 = off). delay_samples: whole samples of transport delay. seed: noise
    generator seed (runs are reproducible). noise_burst_std [m]: extra
    position noise while the ``noise_burst`` fault is active.

    The transducers' own errors (docs/plant.md, with typical values):
    position_resolution [m]: the position sensor's step (0 = continuous).
    position_nonlinearity: its largest deviation from the straight line, as a share of
    position_range, a bow R·NL·sin(π x/R) (zero at the middle and the ends).
    pressure_offset_b, pressure_offset_t [Pa], pressure_gain_error_b,
    pressure_gain_error_t: each pressure transducer's zero and span errors,
    p (1 + gain error) + offset.
    """

    position_noise_std: float = 0.0
    velocity_noise_std: float = 0.0
    pressure_noise_std: float = 0.0
    adc_bits: int = 0
    position_range: float = 0.1
    pressure_range: float = 25.0e6
    delay_samples: int = 0
    seed: int = 0
    noise_burst_std: float = 1.0e-3
    position_resolution: float = 0.0
    position_nonlinearity: float = 0.0
    pressure_offset_b: float = 0.0
    pressure_offset_t: float = 0.0
    pressure_gain_error_b: float = 0.0
    pressure_gain_error_t: float = 0.0

    def __post_init__(self) -> None:
        for name in ("position_noise_std", "velocity_noise_std", "pressure_noise_std",
                     "noise_burst_std"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} = {value!r} must be a finite number ≥ 0")
        for name in ("position_range", "pressure_range"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value!r} must be positive")
        if not isinstance(self.adc_bits, int) or not 0 <= self.adc_bits <= 32:
            raise ValueError(f"adc_bits = {self.adc_bits!r} must be an integer in 0..32")
        for name, (low, high, unit) in SENSOR_RANGES.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or not low <= value <= high:
                raise ValueError(f"{name} = {value!r} must lie in [{low:g}, {high:g}] "
                                 f"{unit}".rstrip())
        if not isinstance(self.delay_samples, int) or not 0 <= self.delay_samples <= 1000:
            raise ValueError(f"delay_samples = {self.delay_samples!r} must be an integer "
                             f"in 0..1000")


#: the physical range of each transducer error: low, high, unit
SENSOR_RANGES: dict[str, tuple[float, float, str]] = {
    "position_resolution": (0.0, 1.0e-3, "m"),
    "position_nonlinearity": (0.0, 0.01, "of position_range"),
    "pressure_offset_b": (-1.0e6, 1.0e6, "Pa"),
    "pressure_offset_t": (-1.0e6, 1.0e6, "Pa"),
    "pressure_gain_error_b": (-0.05, 0.05, ""),
    "pressure_gain_error_t": (-0.05, 0.05, ""),
}


def _quantise(value: float, low: float, high: float, bits: int) -> float:
    if bits <= 0 or not math.isfinite(value):
        return value
    step = (high - low) / (2**bits - 1)
    clipped = min(max(value, low), high)
    return low + round((clipped - low) / step) * step


class Sensors:
    """Turns the true plant state into readings, with noise, ADC, delay and faults.

    Faults are attributes a node may change at any time: ``position_fault``
    (one of :data:`POSITION_FAULTS`) and ``pressure_fault`` (:data:`PRESSURE_FAULTS`).
    """

    def __init__(self, options: SensorOptions) -> None:
        self.options = options
        self.position_fault = "none"
        self.pressure_fault = "none"
        self.reset()

    def reset(self) -> None:
        """Restart the noise sequence and empty the delay line."""
        self._rng = np.random.default_rng(self.options.seed)
        self._line: deque[Reading] = deque()
        self._last_position: float | None = None

    def read(self, state: np.ndarray, p_S: float, p_R: float) -> Reading:
        """Readings for the true ``state`` [x_p, v_p, p_b, p_t, ...] and valve pressures."""
        o = self.options
        x, v, p_b, p_t = (float(state[0]), float(state[1]), float(state[2]), float(state[3]))
        if o.position_nonlinearity > 0.0:
            R = o.position_range
            x += R * o.position_nonlinearity * math.sin(math.pi * x / R)
        p_b = p_b * (1.0 + o.pressure_gain_error_b) + o.pressure_offset_b
        p_t = p_t * (1.0 + o.pressure_gain_error_t) + o.pressure_offset_t
        if o.position_noise_std > 0.0:
            x += o.position_noise_std * self._rng.standard_normal()
        if o.velocity_noise_std > 0.0:
            v += o.velocity_noise_std * self._rng.standard_normal()
        if o.pressure_noise_std > 0.0:
            p_b += o.pressure_noise_std * self._rng.standard_normal()
            p_t += o.pressure_noise_std * self._rng.standard_normal()
        x = _quantise(x, -o.position_range, o.position_range, o.adc_bits)
        if o.position_resolution > 0.0:
            x = round(x / o.position_resolution) * o.position_resolution
        p_b = _quantise(p_b, 0.0, o.pressure_range, o.adc_bits)
        p_t = _quantise(p_t, 0.0, o.pressure_range, o.adc_bits)
        reading = Reading(x, v, p_b, p_t, p_S, p_R, True)
        self._line.append(reading)
        if len(self._line) > o.delay_samples:
            reading = self._line.popleft()
        else:
            reading = self._line[0]
        return self._apply_faults(reading)

    def _apply_faults(self, r: Reading) -> Reading:
        if self.position_fault == "stuck":
            if self._last_position is None:
                self._last_position = r.x_p
            r = r._replace(x_p=self._last_position, v_p=0.0)
        else:
            self._last_position = r.x_p if self.position_fault == "none" else None
            if self.position_fault == "dropout":
                r = r._replace(position_valid=False)
            elif self.position_fault == "noise_burst":
                r = r._replace(x_p=r.x_p + self.options.noise_burst_std
                               * self._rng.standard_normal())
        if self.pressure_fault == "fail":
            r = r._replace(p_b=math.nan, p_t=math.nan)
        elif self.pressure_fault == "dropout":
            r = r._replace(pressures_valid=False)
        return r
