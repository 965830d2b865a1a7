"""Simulated CANopen devices backed by the plant: a CiA 408 valve amplifier, a CiA 401 module.

Built on the ``canopen`` library's LocalNode (SDO server, NMT slave,
heartbeat and EMCY producers) with the same EDS files as the master. PDOs
follow what the master wrote by SDO (0x1400/0x1600, 0x1800+k/0x1A00+k; a
COB-ID with bit 31 set is off). The plant is locked to the SYNC: every SYNC
it advances one SYNC period with the spool command held since the last one;
then the valve applies the last control word received (a synchronous RPDO:
:mod:`ehydraulic_sim.valve_states`, one step per SYNC, refusing what a
real amplifier refuses), the last set-point becomes the next command (ACTIVE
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

The SYNC's work is :mod:`ehydraulic_sim.device_cycle`'s, compiled. On a
``udp_frames`` bus with ideal sensors it also runs there, in a thread without
the interpreter that answers each SYNC at once (``compiled``); canopen keeps
SDO, NMT, heartbeats and EMCY, and this class posts what it changes.

Faults: heartbeat stop, an EMCY (the valve's fault reaction), a broken
sensor line (the channel reads 0 mA: -8192 counts on the simulated module,
below its live range), garbage frames (unknown ids and a wrong-length PDO
every SYNC), a device reset (the device forgets its set-up and boots again).
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np

from ehydraulic_control.canopen.devices import CONSUMER_HEARTBEAT, CYCLE_PERIOD, BridgeDevices
from ehydraulic_control.canopen.frames import (
    FRAME_BYTES,
    PdoLayout,
    decode_frame,
    layout_of,
    signed_in,
)
from ehydraulic_control.canopen.master import BusSettings, widen_socket_buffers
from ehydraulic_control.canopen.profiles.cia408 import HOLD_SETPOINT, REFERENCE_VALUE
from ehydraulic_sim import device_cycle as dc
from ehydraulic_sim.sensors import SensorOptions
from ehydraulic_sim.simulator import PlantSimulator
from ehydraulic_sim.valve_states import ACTIVE, ValveStateMachine

__all__ = ["BROKEN_LINE_RAW", "VirtualDevices"]

BROKEN_LINE_RAW = dc.BROKEN_LINE_RAW
HEARTBEAT_LOST, SYNC_LOST = 0x8130, 0x8100  # CiA 301 EMCY: heartbeat error; communication
MAX_TPDOS, MAX_ENTRIES = 24, 192  # the tables' rows (filled in place: the kernel holds them)
_NODES = ("valve", "io", "encoder")  # a TPDO row's node, in device_cycle's order
_SOURCES = {(0x6041, 0): dc.SRC_STATUS, (0x6301, 1): dc.SRC_SPOOL}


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
    """The devices on a python-can bus, the plant behind them (module docstring).

    ``compiled``: answer SYNCs in the compiled thread (None: whenever the bus is
    ``udp_frames`` and the sensors are ideal); ``fifo_priority`` (1–98, 0 off): that
    thread's SCHED_FIFO priority (:attr:`fifo` says what the OS made of it)."""

    def __init__(self, devices: BridgeDevices, bus: BusSettings, sim: PlantSimulator,
                 sync_loss_periods: float = 10.0, compiled: bool | None = None,
                 fifo_priority: int = 0) -> None:
        if not 0 <= fifo_priority <= 98:
            raise ValueError(f"fifo_priority = {fifo_priority!r} must be 0 (off) or 1..98")
        self.fifo_priority = fifo_priority
        self.fifo = "off"
        self.devices = devices
        self.bus_settings = bus
        self.sim = sim
        self.sync_loss_periods = sync_loss_periods
        ideal = sim.sensors.options == SensorOptions()
        self.compiled = (bus.interface == "udp_frames" and ideal) if compiled is None \
            else compiled
        if self.compiled and not (bus.interface == "udp_frames" and ideal):
            raise ValueError("the compiled SYNC answer needs a udp_frames bus and ideal "
                             "sensors")
        self.valve_sm = ValveStateMachine(devices.valve.fault_reaction)
        self.block = dc.new_device_block()
        self.plant = np.zeros(len(dc.PLANT))
        self.plant[dc.P_DT] = sim.dt
        self.plant[dc.P_F_L] = sim.rig.F_L
        self.plant[dc.P_RATED] = devices.valve.rated_current
        self.network = None
        self.cable_break: set[str] = set()  # channel names whose line is broken
        self.heartbeat_stopped = False
        self.master_loss = ""  # what the valve noticed of its master, and after how long
        self._master_losses = 0
        self._lock = threading.Lock()
        self._rpdo_ids: dict[int, tuple[list[tuple[int, int]], PdoLayout]] = {}
        self._tpdos: dict[int, list[tuple[list[tuple[int, int]], PdoLayout]]] = {}
        self._channels = [c for d in devices.inputs for c in d.channels]
        roles = {"piston": 0, "p_b": 1, "p_t": 2}
        self.channel_table = np.array([
            (roles[c.name], c.scale, c.offset, *c.raw_range, float(c.live is not None))
            for c in self._channels], np.float64).reshape(-1, 6)
        self.tpdo_table = np.zeros((MAX_TPDOS, 5), np.int64)
        self.tpdo_table[:, dc.T_NODE] = len(_NODES)  # an unused row: no node sends it
        self.entry_table = np.zeros((MAX_ENTRIES, 3), np.int64)
        self.rpdo_table = np.zeros(6, np.int64)
        self._out = np.zeros((MAX_TPDOS + 2, FRAME_BYTES), np.uint8)
        self._remapped = False
        self._consumer, self._cycle_us = (0, 0), 0
        self._master_heard: float | None = None
        self._sync_heard: float | None = None
        self._watching = False
        self._sockets = None
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------ shared state

    @property
    def setpoint(self) -> int:
        return int(self.block[dc.D_SETPOINT])

    @property
    def command(self) -> float:
        """The spool command [A] the plant holds until the next SYNC."""
        return float(self.plant[dc.P_COMMAND])

    @property
    def garbage(self) -> bool:
        return bool(self.block[dc.D_GARBAGE])

    @garbage.setter
    def garbage(self, on: bool) -> None:
        self.block[dc.D_GARBAGE] = int(bool(on))

    @property
    def counters(self) -> dict[str, int]:
        d = self.block
        return {"sync": int(d[dc.D_SYNCS]), "rpdo": int(d[dc.D_RPDO]),
                "rpdo_wrong_length": int(d[dc.D_RPDO_WRONG]), "steps": int(d[dc.D_STEPS]),
                "master_losses": self._master_losses,
                "answer_max_us": round(int(d[dc.D_ANSWER_MAX]) * 1e-3)}

    def _kernel_args(self) -> tuple:
        """sync_step's arrays: the plant's as the simulator has them now."""
        rig_vec, plant_vec, n_sub, long_step = self.sim.kernel_settings()
        self.plant[dc.P_LONG_STEP] = long_step
        self.plant[dc.P_F_L] = self.sim.rig.F_L
        return (self.valve_sm.block, self.block, self.plant, self.sim.state, rig_vec,
                plant_vec, n_sub)

    # ------------------------------------------------------------ bus

    def open(self) -> None:
        import canopen

        self.sim.reset()
        dc.warm_up(self.sim)  # compile (or load) the SYNC's kernels before the first SYNC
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
        self._subscribe()
        if self.compiled:
            self._start_compiled()
        else:
            self.network.subscribe(0x080, self._on_sync)
        self._watching = True
        self._watch_thread = threading.Thread(target=self._watch, name="valve watch",
                                              daemon=True)
        self._watch_thread.start()

    def _start_compiled(self) -> None:
        """The compiled SYNC answer on sockets of its own; the python-can bus drops the
        frames it owns (SYNC, the set-point RPDO, the devices' own TPDOs)."""
        from ehydraulic_control.canopen.udp_frames import FrameSockets

        self._sockets = FrameSockets(self.bus_settings.channel)
        self._filter()
        owned = {0x080} | {0x180 + n.id + 0x100 * k for n in self.nodes for k in range(4)} \
            | {0x200 + self.devices.valve.node_id + 0x100 * k for k in range(4)}
        self.network.bus.drop_ids = frozenset(owned)
        self._flags()
        self.block[dc.D_STOP] = 0
        args = (self._sockets.rx.fileno(), self._sockets.tx.fileno(), *self._kernel_args(),
                self.tpdo_table, self.entry_table, self.channel_table, self.rpdo_table)
        def answer() -> None:
            if self.fifo_priority:
                try:
                    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.fifo_priority))
                    self.fifo = f"SCHED_FIFO priority {self.fifo_priority}"
                except OSError as exc:
                    self.fifo = f"refused: {exc.strerror} (errno {exc.errno})"
            dc.serve(*args)

        self._thread = threading.Thread(target=answer, name="SYNC answer", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 120.0  # a first compile takes some seconds
        while not self.block[dc.D_RUNNING] and time.monotonic() < deadline:
            time.sleep(0.005)

    def __enter__(self) -> VirtualDevices:
        """``with VirtualDevices(…) as rig``: on the bus, and off it however the block ends."""
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.network is None:
            return
        self._watching = False
        self._watch_thread.join(1.0)
        if self._thread is not None:
            self.block[dc.D_STOP] = 1
            self._thread.join(1.0)
            self._thread = None
            self._sockets.close()
        for node in self.nodes:
            node.nmt.stop_heartbeat()
        self.network.disconnect()
        self.network = None

    def _subscribe(self) -> None:
        """(Re)read the set-up the master wrote by SDO; kept out of the SYNC path."""
        self.block[dc.D_BUSY] = 1
        for cid in list(self._rpdo_ids):
            if not self.compiled:
                self.network.unsubscribe(cid, self._on_rpdo)
        cob = self.valve.sdo[0x1400][1].raw
        self._rpdo_ids = {} if cob & 0x80000000 else {
            cob & 0x7FF: _mapping(self.valve, 0x1600, cob & 0x7FF)}
        for cid in self._rpdo_ids:
            if not self.compiled:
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
        self._fill_tables()
        if self._sockets is not None:
            self._filter()
        sdo = self.valve.sdo
        previous = self._consumer[0]
        consumer = sdo[CONSUMER_HEARTBEAT[0]][CONSUMER_HEARTBEAT[1]].raw
        self._consumer = ((consumer >> 16) & 0x7F, consumer & 0xFFFF)
        if previous and previous != self._consumer[0]:
            self.network.unsubscribe(0x700 + previous, self._on_master_heartbeat)
        if self._consumer[0] and previous != self._consumer[0]:
            self.network.subscribe(0x700 + self._consumer[0], self._on_master_heartbeat)
        self._cycle_us = sdo[CYCLE_PERIOD[0]].raw
        self.block[dc.D_HOLD] = sdo[HOLD_SETPOINT[0]][HOLD_SETPOINT[1]].raw
        self.block[dc.D_FULL_SCALE] = sdo[REFERENCE_VALUE[0]][REFERENCE_VALUE[1]].raw
        self.block[dc.D_BUSY] = 0

    def _fill_tables(self) -> None:
        """The mappings as device_cycle's tables (in place: the compiled side holds them)."""
        self.tpdo_table[:, dc.T_NODE] = len(_NODES)
        row = at = 0
        for kind, node, dev in zip(_NODES, (self.valve, self.io, self.encoder),
                                   (self.devices.valve, self.devices.io,
                                    self.devices.encoder), strict=True):
            if node is None:
                continue
            channels = {(c.index, c.subindex): self._channels.index(c)
                        for c in getattr(dev, "channels", ())}
            for keys, layout in self._tpdos[node.id]:
                self.tpdo_table[row] = (layout.cob_id, layout.length, _NODES.index(kind), at,
                                        len(keys))
                for key, offset, size in zip(keys, layout.offsets, layout.sizes, strict=True):
                    source = _SOURCES.get(key, dc.SRC_ZERO) if kind == "valve" else \
                        channels.get(key, dc.SRC_ZERO)
                    self.entry_table[at] = (offset, size, source)
                    at += 1
                row += 1
        rpdo = np.zeros(6, np.int64)
        for cid, (keys, layout) in self._rpdo_ids.items():
            rpdo[:2] = cid, layout.length
            for key, k in (((0x6040, 0), 2), ((0x6300, 1), 4)):
                if key in keys:
                    j = keys.index(key)
                    rpdo[k:k + 2] = layout.offsets[j], layout.sizes[j]
        self.rpdo_table[:] = rpdo

    def _filter(self) -> None:
        """The compiled side hears SYNC and the set-point RPDO only (a socket filter)."""
        rpdo = int(self.rpdo_table[0]) or self.devices.valve.rpdo[0].cob_id
        self._sockets.pass_only((0x080, rpdo))

    def _flags(self) -> None:
        """Which devices are OPERATIONAL and which lines are broken, for the SYNC's work."""
        broken = self.cable_break
        self.block[dc.D_BROKEN] = sum(1 << k for k, c in enumerate(self._channels)
                                      if c.name in broken) if broken else 0
        for k, node in zip((dc.D_VALVE_ON, dc.D_IO_ON, dc.D_ENCODER_ON),
                           (self.valve, self.io, self.encoder), strict=True):
            self.block[k] = int(node is not None and node.nmt.state == "OPERATIONAL")

    def _on_write(self, index, subindex, od, data) -> None:
        if index in (0x1400, 0x1600, 0x1006, 0x1016, 0x6311, 0x6314) or \
                0x1800 <= index <= 0x1BFF:
            self._remapped = True  # re-read at the next SYNC, after the writes have landed

    # ------------------------------------------------------------ bus traffic

    def _on_master_heartbeat(self, cob_id: int, data: bytearray, timestamp: float) -> None:
        self._master_heard = time.monotonic()

    def _on_rpdo(self, cob_id: int, data: bytearray, timestamp: float) -> None:
        if cob_id not in self._rpdo_ids or self.valve.nmt.state != "OPERATIONAL":
            return
        frame = np.zeros(FRAME_BYTES, np.uint8)
        frame[4] = len(data)
        frame[8:8 + len(data)] = np.frombuffer(bytes(data[:8]), np.uint8)
        with self._lock:
            dc.receive_rpdo(self.valve_sm.block, self.block, frame, self.rpdo_table)

    def _on_sync(self, cob_id: int, data: bytearray, timestamp: float) -> None:
        self._sync_heard = time.monotonic()
        self._flags()
        if self._remapped:
            self._remapped = False
            self._subscribe()
        with self._lock:
            if not dc.sync_step(*self._kernel_args()):
                return
            self.sim.step_index = int(self.block[dc.D_STEP])
            self.sim.last_command = self.command
        reading = self.sim.read()
        readings = np.array([reading.x_p, reading.p_b, reading.p_t])
        n = dc.answer_frames(self.valve_sm.block, self.block, self.plant, self.sim.state,
                             readings, self.tpdo_table, self.entry_table, self.channel_table,
                             self._out)
        frames = self._out[:n].tobytes()
        for k in range(n):
            self.network.send_message(*decode_frame(frames[k * FRAME_BYTES:(k + 1) * FRAME_BYTES]))

    # ------------------------------------------------------------ the valve's watch

    def _watch(self) -> None:
        while self._watching:
            time.sleep(0.005)
            if self.compiled:
                self._flags()
                if self._remapped:
                    self._remapped = False
                    self._subscribe()
                if self.block[dc.D_LAST_SYNC_NS]:
                    self._sync_heard = self.block[dc.D_LAST_SYNC_NS] * 1e-9
            self.check(time.monotonic())

    def _post(self, fault: int = 0, react_now: bool = False, reset: bool = False,
              wait: bool = True) -> None:
        """A fault (its reaction ending now, with no SYNC to end it) or a valve reset: to
        the compiled side's next wake (``wait``: until it took it), or at once."""
        with self._lock:
            d = self.block
            d[dc.D_RESET_VALVE] = int(reset) or d[dc.D_RESET_VALVE]
            d[dc.D_REACT_NOW] = int(react_now) or d[dc.D_REACT_NOW]
            d[dc.D_FAULT_REQUEST] = fault or d[dc.D_FAULT_REQUEST]
            if not self.compiled:
                dc.apply_events(self.valve_sm.block, d, self.plant)
        if self.compiled and wait:  # taken at its next wake
            deadline = time.monotonic() + 0.1
            while (d[dc.D_FAULT_REQUEST] or d[dc.D_RESET_VALVE]) and \
                    time.monotonic() < deadline:
                time.sleep(0.001)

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
        self._post(code, react_now=True)
        self._master_losses += 1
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
        self._post(code, wait=False)  # its EMCY as it enters the fault, as a device does
        self.valve.emcy.send(code, register=0x01)

    def reset_device(self, name: str) -> None:
        """A device resets (power dip, watchdog): it forgets what the master wrote (its
        PDO set-up, heartbeat time) and boots again (boot-up message, PRE-OPERATIONAL)."""
        node = {"valve": self.valve, "io": self.io, "encoder": self.encoder}[name]
        if node is None:
            raise ValueError(f"no {name} on this rig")
        node.data_store.clear()
        if node is self.valve:
            self._post(reset=True)
            self._master_heard = None
        node.nmt.stop_heartbeat()
        node.nmt.send_command(0x81)  # reset node: INITIALISING, boot-up message
        node.nmt.state = "PRE-OPERATIONAL"
        self._remapped = True
