"""``ehydraulic montecarlo``: one structure and its gains on random rigs → percentiles.

Each case draws the true rig's mismatch against the nominal one (β_e, friction,
mass, the valve's bandwidth; :data:`MISMATCH`) from its own generator, seeded by
(seed, case number), so a case is the same whoever runs it. The cases run in
chunks as Dask tasks (``dask.distributed``): a LocalCluster on this machine by
default (bound to 127.0.0.1, no dashboard), or the scheduler at ``--scheduler
tcp://host:8786``. Each chunk is one :func:`ehydraulic_sim.batch.run_batch`, so
the numbers do not depend on the workers: 1 or 2 give the same bits
(``test_montecarlo.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehydraulic_control.core.defaults import DEFAULT_RATE_HZ
from ehydraulic_control.core.integrator import DEFAULT_MAX_STEP, PlantOptions, check_integrator
from ehydraulic_control.core.laws import CascadeGains, PIDGains
from ehydraulic_control.core.reference import Sine, TanhStep
from ehydraulic_control.core.rig import RigParameters

__all__ = ["METRICS", "MISMATCH", "MonteCarloResult", "draw", "montecarlo", "run_chunk"]

#: The true/nominal mismatch each case draws, uniform in [low, high].
MISMATCH = {"beta_e_scale": (0.7, 1.3), "friction_scale": (0.7, 1.5),
            "mass_scale": (0.9, 1.2), "valve_bandwidth_hz": (80.0, 300.0)}
METRICS = ("max_abs_error_mm", "rms_error_mm", "saturated_pct", "overshoot_pct")
REFERENCES = {"tanh_step": TanhStep, "sine": lambda: Sine(amplitude=0.005, frequency=2.0)}


def draw(seed: int, case: int) -> PlantOptions:
    """The plant options of ``case``: its own generator, seeded by (seed, case)."""
    rng = np.random.default_rng([seed, case])
    return PlantOptions(**{name: float(rng.uniform(low, high))
                           for name, (low, high) in MISMATCH.items()})


def run_chunk(structure: str, rig: RigParameters, gains: CascadeGains | PIDGains,
              seed: int, cases: range, reference: str, duration: float,
              rate: float, integrator: str = "rk4") -> np.ndarray:
    """The metrics of ``cases`` (rows: METRICS, then 1.0 stable / 0.0 diverged)."""
    from ehydraulic_sim.batch import run_batch

    options = [draw(seed, k) for k in cases]
    kw = {"pid": [gains] * len(options)} if structure == "pid" else \
        {"cascade": [gains] * len(options)}
    r = run_batch(structure, rig, REFERENCES[reference](), duration=duration,
                  control_rate=rate, options=options, integrator=integrator, **kw)
    return np.column_stack([r.max_abs_error * 1e3, r.rms_error * 1e3,
                            r.saturated_share * 100.0, r.overshoot * 100.0,
                            r.stable.astype(float)])


@dataclass
class MonteCarloResult:
    """Per-case metrics (rows in case order) and their percentiles over the stable runs."""

    metrics: np.ndarray
    workers: int

    @property
    def stable(self) -> np.ndarray:
        return self.metrics[:, -1] > 0.5

    def table(self) -> dict[str, dict[str, float]]:
        """For each metric: p5, p50, p95 and max over the stable runs."""
        ok = self.metrics[self.stable]
        out = {}
        for j, name in enumerate(METRICS):
            col = ok[:, j]
            out[name] = ({q: float(np.percentile(col, v)) for q, v in
                          (("p5", 5), ("p50", 50), ("p95", 95))} | {"max": float(col.max())}
                         if col.size else {"p5": math.nan, "p50": math.nan, "p95": math.nan,
                                           "max": math.nan})
        return out


def montecarlo(structure: str, rig: RigParameters, gains: CascadeGains | PIDGains, *,
               cases: int, seed: int = 1, reference: str = "tanh_step",
               duration: float = 0.5, rate: float = DEFAULT_RATE_HZ, workers: int = 2,
               scheduler: str | None = None, chunk: int = 64,
               integrator: str = "rk4") -> MonteCarloResult:
    """Run ``cases`` random rigs as Dask tasks of ``chunk`` cases each
    (:func:`tools.cluster.run_tasks`); the plant by ``integrator`` (rk4 or regime)."""
    from ehydraulic_control.tools.cluster import run_tasks

    if reference not in REFERENCES:
        raise ValueError(f"reference {reference!r} must be one of {tuple(REFERENCES)}")
    check_integrator(integrator, DEFAULT_MAX_STEP)
    chunks = [range(a, min(a + chunk, cases)) for a in range(0, cases, chunk)]
    parts, n_workers = run_tasks(run_chunk, [(structure, rig, gains, seed, c, reference,
                                              duration, rate, integrator) for c in chunks],
                                 workers, scheduler)
    return MonteCarloResult(np.vstack(parts), n_workers)
