"""Simulated CANopen devices backed by the plant: a CiA 408 valve amplifier, a CiA 401 module.

Built on the ``canopen`` library's LocalNode (SDO server, NMT slave,
heartbeat and EMCY producers) with the same EDS files as the master. PDOs
follow what the master wrote by SDO (0x1400/0x1600, 0x1800+k/0x1A00+k; a
COB-ID with bit 31 set is off). The plant is locked to the SYNC: every SYNC
it advances one SYNC period with the spool command held since the last one;
then the valve applies the last control word received (a synchronous RPDO:
:class:`ValveStateMachine`, one step per SYNC, refusing what a real
amplifier refuses), the last set-point becomes the next command (ACTIVE
follows it; HOLD and FAULT_HOLD the hold set-point 0x6314.1; the other
states the fail-safe null), and every OPERATIONAL device sends its TPDOs
(status word and actual spool; position and chamber pressures as raw
counts). So the chain has exactly one sample of delay when the controller
answers within a period. The plant rests in its initial state until the
valve is first ACTIVE.

The valve watches its master as CiA 301 asks: with a consumer heartbeat time
0x1016.1 and once it has heard the master's heartbeat, none for that long
puts it in its fault reaction (EMCY 0x8130); with a communication cycle
period 0x1006 and once a SYNC came, none for ``sync_loss_periods`` periods
does too (EMCY 0x8100). It does so only in HOLD and ACTIVE: DISABLED is the
fail-safe state already. Without SYNC the plant does not advance.

Faults: heartbeat stop, an EMCY (the valve's fault reaction), a broken
sensor line (the channel reads 0 mA: -8192 counts on the simulated module,
below its live range), garbage frames (unknown ids and a wrong-length PDO
every SYNC), a device reset (the device forgets its set-up and boots again).
"""

from __future__ import annotations

import threading
import time

from ehydraulic_control.canopen.devices import (
    ACTIVE,
    CONSUMER_HEARTBEAT,
    CYCLE_PERIOD,
    HOLD_SETPOINT,
    REFERENCE_VALUE,
    BridgeDevices,
    ValveStateMachine,
)
from ehydraulic_control.canopen.frames import PdoLayout, layout_of, signed_in
from ehydraulic_control.canopen.master import BusSettings, widen_socket_buffers
from ehydraulic_sim.simulator import PlantSimulator

__all__ = ["BROKEN_LINE_RAW", "VirtualDevices"]

BROKEN_LINE_RAW = -8192  # 0 mA on the simulated module (4 mA = 0, 2048 counts per mA)
HEARTBEAT_LOST, SYNC_LOST = 0x8130, 0x8100  # CiA 301 EMCY: heartbeat error; communication


def _mapping(node, map_index: int, cob_id: int) -> tuple[list[tuple[int, int]], PdoLayout]:
    """The objects a PDO maps, as the master wrote them by SDO, and their layout."""
    count = node.sdo[map_index][0].raw
    keys, bits = [], []
    for sub in range(1, count + 1):
        value = node.sdo[map_index][sub].raw
        keys.append((value >> 16, (value >> 8) & 0xFF))
        bits.append(value & 0xFF)
    signed = [signed_in(node.object_dictionary, index, sub) for index, sub in keys]
    return keys, layout_of(cob_id, bits, signed)


class VirtualDevices:
    """The devices on a python-can bus, the plant behind them (module docstring)."""

    def __init__(self, devices: BridgeDevices, bus: BusSettings, sim: PlantSimulator,
                 sync_loss_periods: float = 10.0) -> None:
        self.devices = devices
        self.bus_settings = bus
        self.sim = sim
        self.sync_loss_periods = sync_loss_periods
        self.valve_sm = ValveStateMachine(devices.valve.fault_reaction)
        self.setpoint = 0
        self.command = 0.0
        self.network = None
        self.cable_break: set[str] = set()
        self.garbage = False
        self.heartbeat_stopped = False
        self.master_loss = ""  # what the valve noticed of its master, and after how long
        self.counters = {"sync": 0, "rpdo": 0, "rpdo_wrong_length": 0, "steps": 0,
                         "master_losses": 0}
        self._lock = threading.Lock()
        self._rpdo_ids: dict[int, tuple[list[tuple[int, int]], PdoLayout]] = {}
        self._tpdos: dict[int, list[tuple[list[tuple[int, int]], PdoLayout]]] = {}
        self._remapped = False
        self._plant_started = False
        self._hold, self._full_scale, self._consumer, self._cycle_us = 0, 16384, (0, 0), 0
        self._master_heard: float | None = None
        self._sync_heard: float | None = None
        self._watching = False

    def open(self) -> None:
        import canopen

        self.sim.step(0.0)  # compile (or load) the plant kernels before the first SYNC
        self.sim.reset()
        self.network = canopen.Network()
        self.network.connect(**self.bus_settings.bus_kwargs())
        widen_socket_buffers(self.network.bus)
        self.valve = canopen.LocalNode(self.devices.valve.node_id, str(self.devices.valve.eds))
        self.io = canopen.LocalNode(self.devices.io.node_id, str(self.devices.io.eds))
        enc = self.devices.encoder
        self.encoder = canopen.LocalNode(enc.node_id, str(enc.eds)) if enc else None
        self.nodes = [n for n in (self.valve, self.io, self.encoder) if n is not None]
        for node in self.nodes:
            self.network.add_node(node)
            node.add_write_callback(self._on_write)
            node.nmt.state = "PRE-OPERATIONAL"  # boot-up message, heartbeat starts
        self.network.subscribe(0x080, self._on_sync)
        self._subscribe()
        self._watching = True
        self._watch_thread = threading.Thread(target=self._watch, name="valve watch",
                                              daemon=True)
        self._watch_thread.start()

    def close(self) -> None:
        if self.network is None:
            return
        self._watching = False
        self._watch_thread.join(1.0)
        for node in self.nodes:
            node.nmt.stop_heartbeat()
        self.network.disconnect()
        self.network = None

    def _subscribe(self) -> None:
        """(Re)read the set-up the master wrote by SDO; kept out of the SYNC path."""
        for cid in list(self._rpdo_ids):
            self.network.unsubscribe(cid, self._on_rpdo)
        cob = self.valve.sdo[0x1400][1].raw
        self._rpdo_ids = {} if cob & 0x80000000 else {
            cob & 0x7FF: _mapping(self.valve, 0x1600, cob & 0x7FF)}
        for cid in self._rpdo_ids:
            self.network.subscribe(cid, self._on_rpdo)
        for node in self.nodes:
            tpdos = []
            for k in range(512):
                if 0x1800 + k not in node.object_dictionary:
                    continue
                cob = node.sdo[0x1800 + k][1].raw
                if not cob & 0x80000000:
                    tpdos.append(_mapping(node, 0x1A00 + k, cob & 0x7FF))
            self._tpdos[node.id] = tpdos
        sdo = self.valve.sdo
        previous = self._consumer[0]
        consumer = sdo[CONSUMER_HEARTBEAT[0]][CONSUMER_HEARTBEAT[1]].raw
        self._consumer = ((consumer >> 16) & 0x7F, consumer & 0xFFFF)
        if previous and previous != self._consumer[0]:
            self.network.unsubscribe(0x700 + previous, self._on_master_heartbeat)
        if self._consumer[0] and previous != self._consumer[0]:
            self.network.subscribe(0x700 + self._consumer[0], self._on_master_heartbeat)
        self._cycle_us = sdo[CYCLE_PERIOD[0]].raw
        self._hold = sdo[HOLD_SETPOINT[0]][HOLD_SETPOINT[1]].raw
        self._full_scale = sdo[REFERENCE_VALUE[0]][REFERENCE_VALUE[1]].raw

    def _on_write(self, index, subindex, od, data) -> None:
        if index in (0x1400, 0x1600, 0x1006, 0x1016, 0x6311, 0x6314) or \
                0x1800 <= index <= 0x1BFF:
            self._remapped = True  # re-read at the next SYNC, after the writes have landed

    # ------------------------------------------------------------ bus traffic

    def _on_master_heartbeat(self, cob_id: int, data: bytearray, timestamp: float) -> None:
        self._master_heard = time.monotonic()

    def _on_rpdo(self, cob_id: int, data: bytearray, timestamp: float) -> None:
        mapped = self._rpdo_ids.get(cob_id)
        if mapped is None or self.valve.nmt.state != "OPERATIONAL":
            return
        keys, layout = mapped
        if len(data) != layout.length:
            self.counters["rpdo_wrong_length"] += 1
            return
        values = dict(zip(keys, layout.decode(data), strict=True))
        with self._lock:
            self.counters["rpdo"] += 1
            if (0x6040, 0) in values:
                self.valve_sm.receive(values[(0x6040, 0)])  # applied at the next SYNC
            if (0x6300, 1) in values:
                self.setpoint = values[(0x6300, 1)]

    def _on_sync(self, cob_id: int, data: bytearray, timestamp: float) -> None:
        self._sync_heard = time.monotonic()
        valve_on = self.valve.nmt.state == "OPERATIONAL"
        if self._remapped:
            self._remapped = False
            self._subscribe()
        if not (valve_on or self._plant_started):
            return
        rated = self.devices.valve.rated_current
        with self._lock:
            self.counters["sync"] += 1
            if self._plant_started:
                self.sim.step(self.command)  # one SYNC period of plant time
                self.counters["steps"] += 1
            if valve_on:
                self.valve_sm.sync()
            # the rig rests in its initial state until the valve first drives it: the
            # start sequence's SYNCs (three or more) leave the run's first sample alike
            self._plant_started = self._plant_started or self.valve_sm.state == ACTIVE
            self.command = self.valve_sm.spool_command(self.setpoint, self._hold, rated,
                                                       self._full_scale)
            status = self.valve_sm.status_word
        reading = self.sim.read()
        spool = max(-32767, min(32767, round(self.sim.state[4] / rated * self._full_scale)))
        if valve_on:
            self._send_tpdos(self.valve, {(0x6041, 0): status, (0x6301, 1): spool})
        signals = {"piston": reading.x_p, "p_b": reading.p_b, "p_t": reading.p_t}
        for node, dev in ((self.io, self.devices.io), (self.encoder, self.devices.encoder)):
            if node is None or node.nmt.state != "OPERATIONAL":
                continue
            raw = {}
            for channel in dev.channels:
                value = signals[channel.name]
                broken = channel.live is not None and (
                    channel.name in self.cable_break or value != value)
                raw[(channel.index, channel.subindex)] = (
                    BROKEN_LINE_RAW if broken else channel.to_raw(value))
            self._send_tpdos(node, raw)
        if self.garbage:
            self.network.send_message(0x7A5, b"\xde\xad\xbe\xef")
            tpdos = self._tpdos.get(self.io.id)  # and a TPDO one byte long
            self.network.send_message(tpdos[0][1].cob_id if tpdos else 0x282, b"\x01")

    def _send_tpdos(self, node, values: dict[tuple[int, int], int]) -> None:
        for keys, layout in self._tpdos[node.id]:
            self.network.send_message(layout.cob_id,
                                      layout.encode([values.get(key, 0) for key in keys]))

    # ------------------------------------------------------------ the valve's watch

    def _watch(self) -> None:
        while self._watching:
            time.sleep(0.005)
            self.check(time.monotonic())

    def check(self, now: float) -> str:
        """The valve's watch on its master (module docstring); the cause when it reacts."""
        if self.valve_sm.state not in ("HOLD", ACTIVE):
            return ""
        node_id, consumer_ms = self._consumer
        cause = ""
        if consumer_ms and self._master_heard is not None and \
                now - self._master_heard > consumer_ms * 1e-3:
            cause, code, since = (f"heartbeat of the master (node {node_id}) lost",
                                  HEARTBEAT_LOST, self._master_heard)
        elif self._cycle_us and self._sync_heard is not None and \
                now - self._sync_heard > self._cycle_us * 1e-6 * self.sync_loss_periods:
            cause, code, since = "SYNC lost", SYNC_LOST, self._sync_heard
        if not cause:
            return ""
        with self._lock:
            self.valve_sm.fault(code)
            self.valve_sm.sync()  # the reaction ends without a SYNC: none comes
            self.command = self.valve_sm.spool_command(self.setpoint, self._hold,
                                                       self.devices.valve.rated_current,
                                                       self._full_scale)
        self.counters["master_losses"] += 1
        self.master_loss = (f"{cause}: {self.valve_sm.state} after "
                            f"{(now - since) * 1e3:.0f} ms")
        self.valve.emcy.send(code, register=0x11)  # generic + communication
        return cause

    # ------------------------------------------------------------ faults

    def stop_heartbeat(self, stop: bool = True) -> None:
        self.heartbeat_stopped = stop
        if stop:
            self.valve.nmt.stop_heartbeat()
        else:
            self.valve.nmt.start_heartbeat(self.valve.sdo[0x1017].raw)

    def emcy(self, code: int = 0x5000) -> None:
        """The valve amplifier reports an error and starts its fault reaction."""
        with self._lock:
            self.valve_sm.fault(code)
        self.valve.emcy.send(code, register=0x01)

    def reset_device(self, name: str) -> None:
        """A device resets (power dip, watchdog): it forgets what the master wrote (its
        PDO set-up, heartbeat time) and boots again (boot-up message, PRE-OPERATIONAL)."""
        node = {"valve": self.valve, "io": self.io, "encoder": self.encoder}[name]
        if node is None:
            raise ValueError(f"no {name} on this rig")
        with self._lock:
            node.data_store.clear()
            if node is self.valve:
                self.valve_sm = ValveStateMachine(self.devices.valve.fault_reaction)
                self.setpoint, self.command = 0, 0.0
                self._master_heard = None
        node.nmt.stop_heartbeat()
        node.nmt.send_command(0x81)  # reset node: INITIALISING, boot-up message
        node.nmt.state = "PRE-OPERATIONAL"
        self._remapped = True
