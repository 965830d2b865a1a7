"""Compile numba's kernels into its cache once, at install (``make venv``).

A node compiles (or loads) its kernels before it subscribes, so that the first cycle
costs what every other does. Cold, the rig cycle's kernel with its laws takes about
30 s to compile, and several processes starting at once each compile their own: a
rig's first start, or a test that starts one, would wait out its timeouts. Run once
after the install, with ``NUMBA_CACHE_DIR`` as the nodes will see it, every later
process loads them from the cache in well under a second.

It first empties the cache when the package's sources changed since it was filled
(:func:`fresh_cache`): numba checks a cached function against its own file only, and a
kernel compiled with the laws it calls keeps their old code when only their files
change (a ``git pull`` that edits ``core/`` and not ``cycle/kernel.py``).

    .venv/bin/python -m ehydraulic_control.tools.warm
"""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from pathlib import Path

__all__ = ["GROUPS", "fresh_cache", "main", "sources_digest", "warm", "warm_in_parallel"]

#: the packages whose numba kernels the cache holds
PACKAGES = ("ehydraulic_control", "ehydraulic_sim")
#: the file in the cache that names the sources it was filled from
STAMP = "sources.sha256"
#: what :func:`warm` compiles, in two groups of about the same time: the laws of the
#: Python path, and the compiled loops (the rig cycle's kernel, the simulator, virtual_rig)
GROUPS = ("laws", "loops")


def sources_digest(roots: list[Path]) -> str:
    """One digest of every ``.py`` file under ``roots`` (their paths and contents)."""
    digest = hashlib.sha256()
    for root in roots:
        for path in sorted(root.rglob("*.py")):
            digest.update(str(path.relative_to(root.parent)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def fresh_cache(cache: Path, roots: list[Path]) -> bool:
    """Empty numba's cache folder ``cache`` unless its stamp names the sources under
    ``roots`` as they are; True when it held something and was emptied. The stamp is
    written either way."""
    digest = sources_digest(roots)
    stamp = cache / STAMP
    if stamp.is_file() and stamp.read_text().strip() == digest:
        return False
    held = cache.is_dir() and any(p.name != STAMP for p in cache.iterdir())
    if cache.is_dir():
        shutil.rmtree(cache)
    cache.mkdir(parents=True)
    stamp.write_text(digest + "\n")
    return held


def warm(groups: tuple[str, ...] = GROUPS) -> dict[str, float]:
    """Compile the shipped laws, the rig cycle's kernel and the simulator's (``groups`` of
    :data:`GROUPS`); seconds each."""
    from dataclasses import replace

    from ehydraulic_control.canopen.devices import default_device_file, load_devices
    from ehydraulic_control.controller.checks import warm_up
    from ehydraulic_control.controller.settings import ControllerSettings
    from ehydraulic_control.core.rig import default_rig
    from ehydraulic_control.cycle.rig_cycle import RigCycle
    from ehydraulic_sim import device_cycle
    from ehydraulic_sim.simulator import PlantSimulator

    rig = default_rig()
    spent: dict[str, float] = {}

    def timed(name: str, fn) -> None:
        t0 = time.perf_counter()
        fn()
        spent[name] = time.perf_counter() - t0

    node = ControllerSettings()  # the controller node's defaults: near-IO, one sample
    for name, settings in (("laws: pid", ControllerSettings(structure="pid")),
                           ("laws: near-IO, sampled", replace(node, delay_samples=1)),
                           ("laws: valve-aware", replace(node, delay_samples=1,
                                                         valve_bandwidth_hz=150.0,
                                                         horizon=4, rate_penalty=0.1))):
        if "laws" in groups:
            timed(name, lambda s=settings: warm_up(rig, s))
    if "loops" not in groups:
        return spent
    cycle = RigCycle(load_devices(default_device_file()), rig,
                     ControllerSettings(structure="pid"), 0.01, 16384)
    try:
        timed("the rig cycle's kernel", cycle.warm_up)
    finally:
        cycle.ring.release()  # its shared-memory file, which nothing will read
    sim = PlantSimulator(rig, 1e-3)
    timed("the simulator", sim.warm_up)
    timed("virtual_rig's SYNC work", lambda: device_cycle.warm_up(sim))
    return spent


def warm_in_parallel() -> dict[str, float]:
    """:func:`warm`, its loops compiled in a child process while this one compiles the
    laws: numba compiles on one core, and the two groups take about as long. The child
    imports what this process does (the same ``-P`` and ``PYTHONPATH``); a child that
    fails is a RuntimeError with the end of what it said."""
    import json
    import subprocess
    import sys

    code = ("import json; from ehydraulic_control.tools.warm import warm; "
            "print(json.dumps(warm(('loops',))))")
    child = subprocess.Popen([sys.executable, *(["-P"] if sys.flags.safe_path else []),
                              "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        spent = warm(("laws",))
    finally:
        out, err = child.communicate()
    if child.returncode != 0 or not out.strip():
        raise RuntimeError(f"warming the compiled loops failed (exit {child.returncode}): "
                           f"{err.strip().splitlines()[-1:] or out.strip()}")
    return spent | json.loads(out.strip().splitlines()[-1])


def main() -> None:
    import importlib

    roots = [Path(importlib.import_module(name).__file__).parent for name in PACKAGES]
    if cache := os.environ.get("NUMBA_CACHE_DIR"):
        if fresh_cache(Path(cache), roots):
            print(f"numba's cache {cache} emptied: the sources changed since it was filled")
    spent = warm_in_parallel()
    print("numba's kernels compiled or loaded: " + ", ".join(
        f"{name} {seconds:.1f} s" for name, seconds in spent.items()))


if __name__ == "__main__":
    main()
