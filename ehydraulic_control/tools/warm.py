"""Compile numba's kernels into its cache once, at install (``make venv``).

A node compiles (or loads) its kernels before it subscribes, so that the first cycle
costs what every other does. Cold, the rig cycle's kernel with its laws takes about
30 s to compile, and several processes starting at once each compile their own: a
rig's first start, or a test that starts one, would wait out its timeouts. Run once
after the install, with ``NUMBA_CACHE_DIR`` as the nodes will see it, every later
process loads them from the cache in well under a second.

    .venv/bin/python -m ehydraulic_control.tools.warm
"""

from __future__ import annotations

import time

__all__ = ["main", "warm"]


def warm() -> dict[str, float]:
    """Compile the shipped laws, the rig cycle's kernel and the simulator's; seconds each."""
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
        timed(name, lambda s=settings: warm_up(rig, s))
    cycle = RigCycle(load_devices(default_device_file()), rig,
                     ControllerSettings(structure="pid"), 0.01, 16384)
    timed("the rig cycle's kernel", cycle.warm_up)
    sim = PlantSimulator(rig, 1e-3)
    timed("the simulator", sim.warm_up)
    timed("virtual_rig's SYNC work", lambda: device_cycle.warm_up(sim))
    return spent


def main() -> None:
    spent = warm()
    print("numba's kernels compiled or loaded: " + ", ".join(
        f"{name} {seconds:.1f} s" for name, seconds in spent.items()))


if __name__ == "__main__":
    main()
