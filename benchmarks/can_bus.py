"""CAN bridge cost per cycle and bus load at 1 kHz; prints JSON.

In one process on python-can's virtual bus: the bridge (canopen master) and
the virtual rig, a PID answering in the sample callback. Measured: the time
from the SYNC leaving the bridge to the sample reaching on_sample (the
bridge's receive path plus the rig's answer), the time command() takes to put
the set-point RPDO on the bus, frames per second by id, and the bus load they
would make on a 1 Mbit/s CAN bus (standard 11-bit frames: 47 + 8·DLC bits,
worst-case bit stuffing +20 %).

    .venv/bin/python benchmarks/can_bus.py [--seconds 3]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import Counter
from pathlib import Path

import can
import numpy as np

from ehydraulic_control.canopen.devices import load_devices
from ehydraulic_control.canopen.master import BusSettings, CanBridge
from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.controller.supervisor import ControllerCore
from ehydraulic_control.core.rig import default_rig
from ehydraulic_sim.simulator import PlantSimulator
from ehydraulic_sim.virtual_devices import VirtualDevices

CONFIG = Path(__file__).resolve().parent.parent / "config"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args()
    devices = load_devices(CONFIG / "can_devices.yaml")
    bus = BusSettings(interface="virtual", channel="bench")
    rig = default_rig()
    vr = VirtualDevices(devices, bus, PlantSimulator(rig, 1e-3))
    vr.open()
    core = ControllerCore(rig, ControllerSettings(structure="pid"))
    latency: list[float] = []
    command_cost: list[float] = []

    def on_sample(s) -> None:
        latency.append(time.time() - bridge.last_sync_time)
        r = core.step(s.time, s.x_p, None, s.p_b, s.p_t, wall_time=s.time)
        t0 = time.perf_counter()
        bridge.command(r.i_v, s.stamp_ns)
        command_cost.append(time.perf_counter() - t0)

    bridge = CanBridge(devices, bus, on_sample)
    spy = can.Bus(interface="virtual", channel="bench")
    bridge.open()
    bridge.start()
    core.enable()
    ids: Counter = Counter()
    sizes: Counter = Counter()
    end = time.monotonic() + args.seconds
    while time.monotonic() < end:
        msg = spy.recv(0.1)
        if msg is not None:
            ids[msg.arbitration_id] += 1
            sizes[msg.arbitration_id] = msg.dlc
    bridge.stop()
    bridge.close()
    vr.close()
    spy.shutdown()
    frames = {f"{cid:#05x}": n / args.seconds for cid, n in sorted(ids.items())}
    bits = sum(n / args.seconds * (47 + 8 * sizes[cid]) * 1.2 for cid, n in ids.items())
    lat = np.array(latency[100:]) * 1e3
    out = {"machine": platform.platform(), "seconds": args.seconds,
           "frames_per_s": frames, "frames_per_s_total": sum(frames.values()),
           "bus_bits_per_s": bits, "bus_load_at_1Mbit": bits / 1e6,
           "sync_to_sample_ms": {"p50": float(np.percentile(lat, 50)),
                                 "p99": float(np.percentile(lat, 99)),
                                 "max": float(lat.max())},
           "command_to_bus_us_p50": float(np.median(command_cost) * 1e6),
           "samples": len(latency), "sync_sent": bridge.counters.sync}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
