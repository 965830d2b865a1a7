"""Run inside a network namespace (test_udp_frames.py): the udp_frames bus, and the compiled
rig cycle against the compiled virtual rig over it. Prints one JSON line of what it saw."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import can
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from test_can import _wait  # noqa: E402 (the tests' folder: this script's own)

CHANNEL = "239.74.163.2:43117"


def bus_check() -> dict:
    import socket

    a = can.Bus(interface="udp_frames", channel=CHANNEL)
    b = can.Bus(interface="udp_frames", channel=CHANNEL, drop_ids=(0x181,))
    try:
        a.send(can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False))
        a.send(can.Message(arbitration_id=0x282, data=b"\x01\x02\x03", is_extended_id=False))
        got = b.recv(2.0)
        own = a.recv(0.2)  # a bus does not hear itself
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.sendto(b"\x00" * 5, (CHANNEL.split(":")[0], int(CHANNEL.split(":")[1])))
        a.send(can.Message(arbitration_id=0x700, data=b"\x05", is_extended_id=False))
        after = b.recv(2.0)
        raw.close()
        filtered = _filtered(a)
        return {"got": [got.arbitration_id, bytes(got.data).hex()], "own": own is not None,
                "dropped": b.dropped, "os_filtered": b.os_filtered, "malformed": b.malformed,
                "after": after.arbitration_id,
                "filtered": filtered}
    finally:
        a.shutdown()
        b.shutdown()


def _filtered(sender) -> list[int]:
    """The ids a socket filtered to 0x181 and 0x282 receives of six frames sent."""
    import struct

    from ehydraulic_control.canopen.udp_frames import FrameSockets

    sockets = FrameSockets(CHANNEL)
    try:
        sockets.pass_only((0x181, 0x282))
        for cid in (0x080, 0x181, 0x201, 0x282, 0x701, 0x581):
            sender.send(can.Message(arbitration_id=cid, data=b"\x01", is_extended_id=False))
        sockets.rx.settimeout(0.5)
        seen = []
        try:
            while True:
                seen.append(struct.unpack_from("=I", sockets.rx.recv(64))[0])
        except TimeoutError:
            return seen
    finally:
        sockets.close()


#: the valve-aware law as the tuned points run it (near-IO, one sample of delay, the nominal
#: valve, the force loop over a 4-sample horizon with a rate penalty and integral action)
VALVE_AWARE = dict(structure="io_linearizing", delay_samples=1, valve_bandwidth_hz=150.0,
                   horizon=4, horizon_moves=4, rate_penalty=0.1, k_i=2e6)


def chain_check(law: dict | None = None) -> dict:
    from ehydraulic_control.canopen.devices import load_devices
    from ehydraulic_control.canopen.master import BusSettings, CanBridge
    from ehydraulic_control.controller.settings import ControllerSettings, ReferenceSettings
    from ehydraulic_control.core.rig import default_rig
    from ehydraulic_control.cycle import blocks as b
    from ehydraulic_control.cycle.kernel import RECORD
    from ehydraulic_control.cycle.rig_cycle import RigCycle
    from ehydraulic_control.tools.can_demo import simulated_device_file
    from ehydraulic_sim.simulator import PlantSimulator
    from ehydraulic_sim.virtual_devices import VirtualDevices

    rig = default_rig()
    folder = Path(tempfile.mkdtemp())
    devices = load_devices(simulated_device_file(folder, 2.0, ROOT / "config" /
                                                 "can_devices.yaml"))
    bus = BusSettings(interface="udp_frames", channel=CHANNEL, state_timeout_s=5.0)
    virtual = VirtualDevices(devices, bus, PlantSimulator(rig, 1e-3), sync_loss_periods=10_000)
    bridge = CanBridge(devices, bus, lambda s: None)
    settings = ControllerSettings(**(law or {"structure": "pid"}),
                                  reference=ReferenceSettings(amplitude=1e-3))
    cycle = RigCycle(devices, rig, settings, devices.valve.rated_current, 16384,
                     late_limit=10**9, front_timeout_s=60.0)
    bridge.cycle = cycle
    out: dict[str, object] = {"compiled": virtual.compiled}
    # (both as context managers: off the bus however the run ends, the bridge stopped)
    with virtual, bridge:
        bridge.identify()
        bridge.start()
        out["active"] = bridge.wait_sequence(20.0) and bridge.active
        out["enabled"] = _wait(lambda: cycle.counters["samples"] > 20, 20.0) and \
            cycle.request(b.R_ENABLE, timeout=5.0)
        out["started"] = cycle.start_reference(timeout=5.0)[0]
        out["ran"] = _wait(lambda: cycle.counters["samples"] > 600, 20.0)
        virtual.emcy(0x5000)  # the valve's own fault: the bridge trips, and the kernel
        out["bridge_fault"] = _wait(lambda: bool(bridge.fault), 20.0) and bridge.fault
        out["kernel_state"] = _wait(lambda: cycle.state == "FAULT", 20.0) and cycle.state
        out["valve_state"] = _wait(lambda: virtual.valve_sm.state == "FAULT_DISABLED",
                                   20.0) and \
            virtual.valve_sm.state
        k = cycle.counters
        _, rows = cycle.ring.read()
        e = rows[:, 6 + list(RECORD).index("e")]
        out["law"] = float(cycle.blocks["settings"][b.S_LAW])
        out["rms_e_mm"] = float(np.sqrt(np.nanmean(e ** 2)) * 1e3) if e.size else None
        out |= {"samples": k["samples"], "syncs": k["syncs"], "commands": k["commands"],
                "wrong_length": k["wrong_length"], "answers": int(virtual.block[-1]),
                "cause": k["cause"], "rpdo": virtual.counters["rpdo"]}
    return out


def socket_check() -> dict:
    """The kernel's receiving socket closed under it: the kernel ends with zero and HOLD,
    and the bridge's watchdog trips naming it."""
    from ehydraulic_control.canopen.devices import load_devices
    from ehydraulic_control.canopen.master import BusSettings, CanBridge
    from ehydraulic_control.controller.settings import ControllerSettings
    from ehydraulic_control.core.rig import default_rig
    from ehydraulic_control.cycle.rig_cycle import RigCycle
    from ehydraulic_control.tools.can_demo import simulated_device_file
    from ehydraulic_sim.simulator import PlantSimulator
    from ehydraulic_sim.virtual_devices import VirtualDevices

    rig = default_rig()
    devices = load_devices(simulated_device_file(Path(tempfile.mkdtemp()), 2.0,
                                                 ROOT / "config" / "can_devices.yaml"))
    bus = BusSettings(interface="udp_frames", channel=CHANNEL, state_timeout_s=5.0)
    virtual = VirtualDevices(devices, bus, PlantSimulator(rig, 1e-3), sync_loss_periods=10_000)
    virtual.open()
    bridge = CanBridge(devices, bus, lambda s: None)
    cycle = RigCycle(devices, rig, ControllerSettings(structure="pid"),
                     devices.valve.rated_current, 16384, late_limit=10**9, front_timeout_s=60.0)
    bridge.cycle = cycle
    out: dict[str, object] = {}
    try:
        bridge.open()
        bridge.identify()
        bridge.start()
        out["active"] = bridge.wait_sequence(20.0) and bridge.active
        out["ran"] = _wait(lambda: cycle.counters["samples"] > 20, 20.0)
        bridge._loop_sockets._owners[0].rx.close()  # the kernel's receiving socket
        out["ended"] = _wait(lambda: not cycle.running, 10.0)
        bridge.check()
        out["bridge_fault"] = bridge.fault
        out["bus_down"] = cycle.counters["bus_down"]
    finally:
        bridge.stop()
        bridge.close()
        virtual.close()
    return out


if __name__ == "__main__":
    print(json.dumps({"bus": bus_check(), "chain": chain_check(),
                      "valve_aware": chain_check(VALVE_AWARE), "socket": socket_check()}))
