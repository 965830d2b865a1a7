"""``checks.warm_up`` leaves no numba kernel to compile in a controller's run.

A kernel compiled mid-run stalls a cycle for seconds on a cold cache (the
stale-data interlock trips, a lockstep answer waits). Each case runs in a
fresh interpreter: warm_up, then a run of the core, counting the
dispatcher signatures of the core's kernels that appear after warm_up (a new
signature is a compile, or a cache load, in the middle of the run). The
measurements are made up, not simulated: the plant's kernels would compile
the model's functions the law shares and hide a gap.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

PROBE = r"""
import dataclasses, json, math, sys
import numba
from ehydraulic_control.controller.checks import warm_up
from ehydraulic_control.controller.settings import ControllerSettings, ReferenceSettings
from ehydraulic_control.controller.supervisor import ControllerCore
from ehydraulic_control.core import estimation, laws, limits, model
from ehydraulic_control.core.rig import default_rig

structure, velocity, reference = sys.argv[1:4]
rig = default_rig()
settings = ControllerSettings(structure=structure, velocity_estimator=velocity,
                              reference=ReferenceSettings(type=reference))
warm_up(rig, settings)
kernels = {f"{m.__name__}.{n}": f for m in (estimation, laws, limits, model)
           for n, f in vars(m).items() if isinstance(f, numba.core.dispatcher.Dispatcher)}
before = {n: len(f.signatures) for n, f in kernels.items()}
core = ControllerCore(rig, settings)
p_b, p_t, _ = model.static_equilibrium(rig)
x_p = 0.0
for k in range(1500):  # the piston a sample behind the reference, the pressures moving
    t = k / settings.control_rate
    dp = 2e5 * math.sin(40.0 * t)
    result = core.step(t, x_p, None, p_b + dp, p_t - dp)
    if k == 0:
        core.enable()
        core.start()
    x_p = result.values["x_d"]
    if k == 700:  # the other estimator, chosen live (ros2 param set)
        other = next(m for m in estimation.ESTIMATORS if m != velocity)
        core.apply(dataclasses.replace(core.settings, velocity_estimator=other))
print(json.dumps({"state": core.state, "cause": core.fault_cause,
                  "new": sorted(n for n, f in kernels.items()
                                if len(f.signatures) > before[n])}))
"""


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="no JIT, no compile")
@pytest.mark.parametrize(("structure", "velocity", "reference"), [
    ("pid", "difference", "tanh_step"),
    ("cascade", "observer", "sine"),
    ("io_linearizing", "difference", "tanh_step"),
])
def test_no_kernel_compiles_after_warm_up(structure, velocity, reference):
    out = subprocess.run([sys.executable, "-c", PROBE, structure, velocity, reference],
                         capture_output=True, text=True, timeout=300, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["state"] == "RUN", result  # the loop ran the whole time
    assert result["new"] == [], result


SIM_PROBE = r"""
import json, sys
import numba
import numpy as np
from ehydraulic_control.core import integrator, model
from ehydraulic_control.core.rig import default_rig
from ehydraulic_sim.simulator import PlantSimulator

sim = PlantSimulator(default_rig(), 1e-3, integrator=sys.argv[1])
state, t, k = sim.state.copy(), sim.time, sim.step_index
sim.warm_up()
kernels = {f"{m.__name__}.{n}": f for m in (integrator, model)
           for n, f in vars(m).items() if isinstance(f, numba.core.dispatcher.Dispatcher)}
before = {n: len(f.signatures) for n, f in kernels.items()}
unchanged = bool(np.array_equal(sim.state, state)) and sim.time == t and sim.step_index == k
for _ in range(20):
    sim.step(1e-3)
sim.read()
print(json.dumps({"unchanged": unchanged,
                  "new": sorted(n for n, f in kernels.items()
                                if len(f.signatures) > before[n])}))
"""


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="no JIT, no compile")
@pytest.mark.parametrize("integrator", ["rk4", "regime"])
def test_plant_warm_up_leaves_the_state_and_nothing_to_compile(integrator):
    """``PlantSimulator.warm_up`` (plant_sim calls it before its first boundary) compiles
    the hold it will run and leaves the plant where it was."""
    out = subprocess.run([sys.executable, "-c", SIM_PROBE, integrator],
                         capture_output=True, text=True, timeout=300, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result == {"unchanged": True, "new": []}, result
