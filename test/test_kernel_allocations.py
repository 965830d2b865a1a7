"""What the compiled supervisor allocates per sample (kernel_allocations_check.py).

The rig cycle's kernel must not allocate on the cycle's path. numba's runtime counts
its allocations (``NUMBA_NRT_STATS=1``, set before numba starts: a process of its
own). The PID's sample allocates nothing; the valve-aware law's allocates only its
horizon's scratch, once a sample (before the in-place integrator each of its ~34 holds
allocated its own RK4 stages: 250 a sample).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def test_the_pid_allocates_nothing_a_sample_and_the_valve_aware_law_only_its_scratch():
    env = os.environ | {"NUMBA_NRT_STATS": "1",
                        "PYTHONPATH": os.pathsep.join([str(HERE.parent),
                                                       os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, str(HERE / "kernel_allocations_check.py")],
                          capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    said = json.loads(done.stdout.splitlines()[-1])
    pid, law = said["pid"], said["valve_aware"]
    assert pid["state"] == 2  # RUN: the law drove every sample
    # the same allocations for 10 samples as for 1000: those of the call's arguments
    assert pid["allocations"]["10"] == pid["allocations"]["1000"]
    per_sample = (law["allocations"]["1000"] - law["allocations"]["10"]) / 990
    assert 0 < per_sample <= 40, law
