"""Simulated CANopen devices backed by the plant: a CiA 408 valve amplifier, a CiA 401 module.

Built on the ``canopen`` library's LocalNode (SDO server, NMT slave,
heartbeat and EMCY producers) with the same EDS files as the master. PDOs
follow the mapping the master wrote by SDO (0x1400/0x1600, 0x1800/0x1A00).
The plant is locked to the SYNC: every SYNC, while OPERATIONAL, it advances
one SYNC period with the spool command held since the last one, the
set-point received in between becomes the next command (synchronous RPDO:
ACTIVE follows the set-point; HOLD, DISABLED and FAULT hold the null, the
fail-safe position), and both devices send their TPDOs (status word and
actual spool; position and chamber pressures as raw counts). So the chain
has exactly one sample of delay when the controller answers within a
period, and one more for each period it is late, whatever the thread
jitter of the processes (with the bridge's lockstep SYNC: always one).

Faults: heartbeat stop, an EMCY (the valve goes to FAULT), a broken sensor
cable (the channel reads 0x7FFF), garbage frames (unknown ids and a
wrong-length PDO every SYNC).
"""

from __future__ import annotations

import struct
import threading

from ehydraulic_control.canopen.devices import BridgeDevices, ValveStateMachine
from ehydraulic_control.canopen.master import BusSettings
from ehydraulic_sim.simulator import PlantSimulator

__all__ = ["VirtualDevices"]

FORMATS = {8: "b", 16: "h", 32: "i"}
UNSIGNED = {(0x6040, 0), (0x6041, 0)}


def _mapping(node, map_index: int) -> list[tuple[int, int, int]]:
    count = node.sdo[map_index][0].raw
    out = []
    for sub in range(1, count + 1):
        value = node.sdo[map_index][sub].raw
        out.append((value >> 16, (value >> 8) & 0xFF, value & 0xFF))
    return out


def _pack(entries, values: dict[tuple[int, int], int]) -> bytes:
    data = b""
    for index, sub, bits in entries:
        fmt = FORMATS[bits]
        if (index, sub) in UNSIGNED:
            fmt = fmt.upper()
        data += struct.pack("<" + fmt, values.get((index, sub), 0))
    return data


class VirtualDevices:
    """The two devices on a python-can bus, the plant behind them (module docstring)."""

    def __init__(self, devices: BridgeDevices, bus: BusSettings, sim: PlantSimulator) -> None:
        self.devices = devices
        self.bus_settings = bus
        self.sim = sim
        self.valve_sm = ValveStateMachine()
        self.setpoint = 0
        self.command = 0.0
        self.network = None
        self.cable_break: set[str] = set()
        self.garbage = False
        self.heartbeat_stopped = False
        self.counters = {"sync": 0, "rpdo": 0, "rpdo_wrong_length": 0, "steps": 0}
        self._lock = threading.Lock()
        self._rpdo_ids: dict[int, list[tuple[int, int, int]]] = {}
        self._remapped = False

    def open(self) -> None:
        import canopen

        self.sim.step(0.0)  # compile (or load) the plant kernels before the first SYNC
        self.sim.reset()
        self.network = canopen.Network()
        self.network.connect(**self.bus_settings.bus_kwargs())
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
        self._subscribe_rpdos()

    def close(self) -> None:
        if self.network is None:
            return
        for node in self.nodes:
            node.nmt.stop_heartbeat()
        self.network.disconnect()
        self.network = None

    def _subscribe_rpdos(self) -> None:
        """(Re)read the PDO set-up the master wrote by SDO; kept out of the SYNC path."""
        for cid in list(self._rpdo_ids):
            self.network.unsubscribe(cid, self._on_rpdo)
        cob = self.valve.sdo[0x1400][1].raw & 0x7FF
        self._rpdo_ids = {cob: _mapping(self.valve, 0x1600)}
        self.network.subscribe(cob, self._on_rpdo)
        self._tpdos = {}
        for node in self.nodes:
            cob = node.sdo[0x1800][1].raw
            self._tpdos[node.id] = (None if cob & 0x80000000 else cob & 0x7FF,
                                    _mapping(node, 0x1A00))

    def _on_write(self, index, subindex, od, data) -> None:
        if index in (0x1400, 0x1600, 0x1800, 0x1A00):
            self._remapped = True  # re-read at the next SYNC, after the writes have landed

    # ------------------------------------------------------------ bus traffic

    def _on_rpdo(self, cob_id: int, data: bytearray, timestamp: float) -> None:
        entries = self._rpdo_ids.get(cob_id)
        if entries is None:
            return
        if len(data) != sum(b for _, _, b in entries) // 8:
            self.counters["rpdo_wrong_length"] += 1
            return
        offset = 0
        values = {}
        for index, sub, bits in entries:
            fmt = FORMATS[bits].upper() if (index, sub) in UNSIGNED else FORMATS[bits]
            (values[(index, sub)],) = struct.unpack_from("<" + fmt, data, offset)
            offset += bits // 8
        with self._lock:
            self.counters["rpdo"] += 1
            if (0x6040, 0) in values:
                self.valve_sm.control(values[(0x6040, 0)])
            if (0x6300, 1) in values:
                self.setpoint = values[(0x6300, 1)]

    def _on_sync(self, cob_id: int, data: bytearray, timestamp: float) -> None:
        if self.valve.nmt.state != "OPERATIONAL":
            return
        if self._remapped:
            self._remapped = False
            self._subscribe_rpdos()
        with self._lock:
            self.counters["sync"] += 1
            self.sim.step(self.command)  # one SYNC period of plant time
            self.counters["steps"] += 1
            self.command = self.valve_sm.spool_command(self.setpoint,
                                                       self.devices.valve.rated_current)
            status = self.valve_sm.status_word
        reading = self.sim.read()
        rated = self.devices.valve.rated_current
        spool = max(-32767, min(32767, round(self.sim.state[4] / rated * 16384)))
        valve_values = {(0x6041, 0): status, (0x6301, 1): spool}
        signals = {"piston": reading.x_p, "p_b": reading.p_b, "p_t": reading.p_t}
        self._send_tpdos(self.valve, valve_values)
        for node, dev in ((self.io, self.devices.io), (self.encoder, self.devices.encoder)):
            if node is None or node.nmt.state != "OPERATIONAL":
                continue
            raw = {}
            for channel in dev.channels:
                value = signals[channel.name]
                broken = channel.name in self.cable_break or value != value
                raw[(channel.index, channel.subindex)] = (
                    (1 << (channel.bits - 1)) - 1 if broken else channel.to_raw(value))
            self._send_tpdos(node, raw)
        if self.garbage:
            self.network.send_message(0x7A5, b"\xde\xad\xbe\xef")
            cob = self._tpdos[self.io.id][0] or 0x182
            self.network.send_message(cob, b"\x01")  # a TPDO one byte long

    def _send_tpdos(self, node, values: dict[tuple[int, int], int]) -> None:
        cob, entries = self._tpdos[node.id]
        if cob is not None:  # None: PDO disabled
            self.network.send_message(cob, _pack(entries, values))

    # ------------------------------------------------------------ faults

    def stop_heartbeat(self, stop: bool = True) -> None:
        self.heartbeat_stopped = stop
        if stop:
            self.valve.nmt.stop_heartbeat()
        else:
            self.valve.nmt.start_heartbeat(self.valve.sdo[0x1017].raw)

    def emcy(self, code: int = 0x5000) -> None:
        """The valve amplifier reports an error and goes to FAULT (fail-safe spool)."""
        with self._lock:
            self.valve_sm.fault(code)
        self.valve.emcy.send(code, register=0x01)
