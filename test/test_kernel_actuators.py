"""Two actuators in one compiled rig cycle: the blocks' actuator axis (cycle.blocks).

One kernel (``kernel.run_cycles``) serves two actuators on one bus: one SYNC, each
actuator's input TPDO and valve status, each actuator's set-point RPDO, its own
settings block, requests, supervisor, ring. A scripted bus on datagram sockets
answers every SYNC for both. What the layout must give: each actuator is enabled,
started and tripped on its own, records its own samples, and commands its own valve;
two actuators fed the same samples with the same settings command the same currents.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from busutil import SYNC_ID, answer, received
from test_can import _wait

from ehydraulic_control.canopen.devices import default_device_file, load_devices
from ehydraulic_control.canopen.frames import pdo_layout
from ehydraulic_control.controller.cycle_ring import VALUES, CycleRing
from ehydraulic_control.controller.settings import (
    ControllerSettings,
    InterlockLimits,
    ReferenceSettings,
)
from ehydraulic_control.controller.supervisor import CAUSE_CODES, STATES
from ehydraulic_control.cycle import blocks as b
from ehydraulic_control.cycle import kernel
from ehydraulic_control.cycle.rig_cycle import loop_tables, pack_law, settings_fields

DEVICES = load_devices(default_device_file())
RPDO = DEVICES.valve.rpdo[0]
#: the second actuator's devices: the same layouts at COB-IDs of their own
SECOND = 0x10
PERIOD_NS = 1_000_000


def _tables() -> dict[str, np.ndarray]:
    """The packaged device file's tables for actuator 0, and a copy for actuator 1 whose
    TPDOs and RPDO are ``SECOND`` further on."""
    one = loop_tables(DEVICES)
    two = one["channels"].copy()
    two[:, kernel.C_TPDO] += one["tpdo_ids"].shape[0]
    two[:, kernel.C_ACTUATOR] = 1
    shifted = [one[name].copy() for name in ("valve", "rpdo")]
    for table in shifted:
        table[:, 0] += SECOND
    return {"tpdo_ids": np.concatenate([one["tpdo_ids"], one["tpdo_ids"] + SECOND]),
            "tpdo_lengths": np.concatenate([one["tpdo_lengths"]] * 2),
            "channels": np.concatenate([one["channels"], two]),
            "valve": np.concatenate([one["valve"], shifted[0]]),
            "rpdo": np.concatenate([one["rpdo"], shifted[1]])}


class Bus(threading.Thread):
    """Both actuators' devices: each SYNC gets actuator a's status and input TPDO at
    position ``x[a]``; the set-points are kept per RPDO id."""

    def __init__(self, sock: socket.socket, out: socket.socket) -> None:
        super().__init__(daemon=True)
        self.sock, self.out = sock, out
        self.x = [0.001, 0.001]
        self.setpoints: dict[int, list[tuple[int, int]]] = {RPDO.cob_id: [],
                                                           RPDO.cob_id + SECOND: []}
        self.running = True

    def run(self) -> None:
        command = pdo_layout(RPDO)
        for cid, data in received(self.sock, lambda: self.running):
            if cid in self.setpoints:
                self.setpoints[cid].append(tuple(command.decode(data)))
                continue
            if cid != SYNC_ID:
                continue
            for a, shift in enumerate((0, SECOND)):
                try:
                    for frame in answer(self.x[a], shift):
                        self.out.send(frame)
                except OSError:
                    pass


class Front:
    """What RigCycle does for one actuator, for each of two: settings rows, requests."""

    def __init__(self, rig, blocks: dict[str, np.ndarray], settings: ControllerSettings):
        self.blocks = blocks
        self.values = np.zeros((2, b.SETTINGS_LENGTH))
        fixed = {"valve_rated": 0.01, "full_scale": 16384.0, "late_limit": 1e9,
                 "front_action": 0.0, "front_timeout_periods": 0.0}
        for a in range(2):
            for name, value in settings_fields(rig, settings, 0.0, fixed).items():
                self.values[a, b.SETTINGS.index(name)] = value
            pack_law(self.values[a], rig, settings)
            b.write_settings(blocks["settings"][a], self.values[a])

    def write(self, a: int, **values: float) -> None:
        for name, value in values.items():
            self.values[a, b.SETTINGS.index(name)] = value
        b.write_settings(self.blocks["settings"][a], self.values[a])

    def request(self, a: int, code: int) -> bool:
        seq = self.values[a, b.S_REQUEST_SEQ] + 1.0
        self.write(a, request_seq=seq, request=float(code))
        k = self.blocks["counters"][a]
        assert _wait(lambda: k[b.K_REQUEST_DONE] == int(seq), 10.0)
        return bool(k[b.K_REQUEST_RESULT])

    def state(self, a: int) -> str:
        return STATES[int(self.blocks["counters"][a, b.K_STATE])]


@pytest.fixture
def two(rig):
    """The kernel in a thread with two actuators' blocks, tables and rings, on a Bus."""
    # stale data after a second of silence: the Bus is a Python thread, which a loaded
    # machine (a compile beside it) stalls for tens of SYNCs; this test is not about that
    settings = ControllerSettings(
        structure="pid", limits=InterlockLimits(stale_periods=1000, position_action="disable"),
        reference=ReferenceSettings(amplitude=1e-4))
    blocks = b.new_blocks(64, actuators=2)
    front = Front(rig, blocks, settings)
    rings = [CycleRing.create(capacity=4096, width=len(kernel.RECORD)) for _ in range(2)]
    tables = _tables()
    to_kernel, from_bus = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    from_kernel, to_bus = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    bus = Bus(to_bus, from_bus)
    bus.start()
    rest = (*(tables[name] for name in ("tpdo_ids", "tpdo_lengths", "channels", "valve",
                                         "rpdo")),
            tuple(r.header for r in rings), tuple(r.stamps for r in rings),
            tuple(r.rows for r in rings))
    # compiled here first, on blocks told to stop (it returns at once, sends nothing), so
    # that the wait below is the start's and not the compiler's, however busy the machine
    scratch = {name: blocks[name].copy() for name in b.BLOCKS}
    scratch["bus"][b.B_STOP] = 1
    kernel.run_cycles(to_kernel.fileno(), from_kernel.fileno(), PERIOD_NS, 0,
                      *(scratch[name] for name in b.BLOCKS), *rest)
    thread = threading.Thread(target=kernel.run_cycles, daemon=True, args=(
        to_kernel.fileno(), from_kernel.fileno(), PERIOD_NS, time.time_ns(),
        *(blocks[name] for name in b.BLOCKS), *rest))
    thread.start()
    assert _wait(lambda: blocks["bus"][b.B_RUNNING] == 1, 60.0)
    yield front, bus, rings
    blocks["bus"][b.B_STOP] = 1
    thread.join(5.0)
    bus.running = False
    bus.join(1.0)
    for s in (to_kernel, from_bus, from_kernel, to_bus):
        s.close()
    for ring in rings:
        ring.release()


def test_each_actuator_is_armed_enabled_started_and_tripped_on_its_own(two):
    front, bus, rings = two
    bus_counters = front.blocks["bus"]
    front.write(0, armed=1.0)
    assert _wait(lambda: bus_counters[b.B_SAMPLES] > 30, 10.0)
    assert front.request(0, b.R_ENABLE) and front.state(0) == "HOLD"
    # actuator 1's valve is not ACTIVE: it records nothing and cannot be enabled
    assert rings[1].read()[0].size == 0
    assert not front.request(1, b.R_ENABLE) and front.state(1) == "DISABLED"
    front.write(1, armed=1.0)
    bus.x[1] = 0.002
    assert _wait(lambda: rings[1].written > 30, 10.0)
    assert front.request(1, b.R_ENABLE) and front.state(1) == "HOLD"
    rows = rings[1].read()[1]
    assert np.all(rows[-20:, 0] == pytest.approx(0.002, abs=2e-5))  # its own position
    assert np.all(rings[0].read()[1][-20:, 0] == pytest.approx(0.001, abs=2e-5))
    # actuator 1 beyond its position limit trips (disable: zero current); 0 holds on
    bus.x[1] = 0.08  # within its channel's range, beyond position_max
    assert _wait(lambda: front.state(1) == "FAULT", 10.0)
    assert int(front.blocks["counters"][1, b.K_CAUSE]) == CAUSE_CODES["position"]
    assert front.state(0) == "HOLD"
    n = len(bus.setpoints[RPDO.cob_id + SECOND])
    assert _wait(lambda: len(bus.setpoints[RPDO.cob_id + SECOND]) > n + 20, 10.0)
    assert {counts for _, counts in bus.setpoints[RPDO.cob_id + SECOND][n + 5:]} == {0}
    assert front.request(1, b.R_RESET) and front.state(1) == "DISABLED"
    assert front.state(0) == "HOLD"


def test_two_actuators_fed_the_same_samples_command_the_same_currents(two):
    front, bus, rings = two
    for a in range(2):
        front.write(a, armed=1.0)
    assert _wait(lambda: min(r.written for r in rings) > 30, 10.0)
    for a in range(2):
        assert front.request(a, b.R_ENABLE)
    bus.x[0] = bus.x[1] = 0.0012  # both away from their hold: both command
    assert _wait(lambda: min(r.written for r in rings) > 300, 10.0)
    (s0, r0), (s1, r1) = rings[0].read(), rings[1].read()
    common, i0, i1 = np.intersect1d(s0, s1, return_indices=True)
    assert common.size > 200
    i_v = VALUES + kernel.RECORD.index("i_v")
    assert np.any(r0[i0, i_v] != 0.0)
    assert np.array_equal(r0[i0, i_v], r1[i1, i_v])  # bit for bit
    assert np.array_equal(r0[i0, 0], r1[i1, 0])
    # each valve got a set-point per sample, the two the same: once the kernel has ended
    front.blocks["bus"][b.B_STOP] = 1
    assert _wait(lambda: front.blocks["bus"][b.B_EXIT] == 1, 10.0)
    ids = (RPDO.cob_id, RPDO.cob_id + SECOND)
    assert _wait(lambda: len(bus.setpoints[ids[0]]) == len(bus.setpoints[ids[1]]), 5.0)
    first, second = (bus.setpoints[i][-200:] for i in ids)
    assert len(first) == 200 and {counts for _, counts in first} != {0}
    assert first == second
