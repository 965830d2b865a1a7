"""CANopen master of the rig: valve amplifier (CiA 408), inputs (CiA 401, CiA 406); no rclpy.

Built on the ``canopen`` library over a python-can bus. :meth:`CanBridge.open`
opens the bus; :meth:`identify` checks each device's identity (0x1000,
0x1018) against the device file; :meth:`start` writes the SDO set-up (the
device file's, each device's consumer heartbeat 0x1016 for the bridge's own
heartbeat, the SYNC period 0x1006, the valve's hold set-point 0x6314, and
reads its reference value 0x6311 when asked to), the PDO mappings, starts
the nodes (NMT), the heartbeat and the SYNC producer, and brings the valve
DISABLED → HOLD → DEVICE_MODE_ACTIVE one control word per SYNC, each step
confirmed in the status word before the next (:func:`devices.path_to_active`)
within ``state_timeout_s``; :meth:`stop` sends set-point 0 and DISABLED
before the SYNC stops; :meth:`close` closes the bus.

Once the valve is ACTIVE, every SYNC's TPDOs of the input module (and of the
encoder, when the position comes from a CiA 406 encoder: the sample waits
for both of the same SYNC) become a :class:`Sample` (SI values, a NaN and a
reason for an invalid channel) passed to ``on_sample``. :meth:`command`
turns a current into the set-point RPDO (clamped to ±100 %). :meth:`check`
(call it at ~100 Hz) runs the watchdogs: command timeout → set-point 0 and
HOLD; a device's heartbeat lost, a heartbeat that is not OPERATIONAL (the
device was reset and lost its PDOs), an EMCY, a fault or not-ready status
word, or a state not confirmed in time → set-point 0, a latched fault naming
the device and the cause, samples no longer passed on. :meth:`reset` takes
the valve out of its fault state (R with D from FAULT_DISABLED, R with D and
H from FAULT_HOLD) and back to ACTIVE, each step confirmed; the fault clears
once the valve is ACTIVE. Frames with unknown ids or a wrong length are
counted; bus errors are counted and reported so that the node can reconnect.
``BusSettings.sync_mode`` "lockstep" (a simulated rig only) sends each SYNC
once the command answering the last sample is on the bus; commands name the
sample they answer by its stamp.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from ehydraulic_control.canopen.bus_load import bus_load, check_bus_load
from ehydraulic_control.canopen.devices import (
    CONSUMER_HEARTBEAT,
    CYCLE_PERIOD,
    BridgeDevices,
    ConfigError,
    Identity,
)
from ehydraulic_control.canopen.process_data import ProcessData, Sample
from ehydraulic_control.canopen.profiles.cia408 import (
    CW_DISABLED,
    DEFAULT_FULL_SCALE,
    HOLD_SETPOINT,
    REFERENCE_VALUE,
)
from ehydraulic_control.canopen.supervision import Supervision
from ehydraulic_control.canopen.sync_producer import SyncProducer
from ehydraulic_control.canopen.valve_control import ValveControl
from ehydraulic_control.core.defaults import DEFAULT_RATE_HZ

__all__ = ["SYNC_MODES", "UDP_SOCKET_BUFFER", "BusSettings", "CanBridge", "widen_socket_buffers"]

SYNC_MODES = ("periodic", "lockstep")


@dataclass(frozen=True)
class BusSettings:
    """python-can bus: ``interface`` (socketcan, udp_multicast, virtual, …), ``channel``.

    ``sync_mode`` "periodic" (a rig): SYNC every ``sync_period_s`` of wall time.
    "lockstep" (a simulated rig locked to the SYNC only): the next SYNC goes out
    once the command answering the last sample is on the bus, or after
    ``lockstep_timeout_s`` (counted as a miss), so that the chain has exactly
    one sample of delay whatever the processes' stalls.
    """

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    sync_period_s: float = 1.0 / DEFAULT_RATE_HZ
    command_timeout_s: float = 0.1
    sync_mode: str = "periodic"
    lockstep_timeout_s: float = 0.5
    state_timeout_s: float = 0.5  # a valve state requested and not confirmed: a fault
    #: False: the cycle's bus load is computed and not refused. For measuring the loop
    #: beyond the bus's ceiling on a stand-in bus, which has no bit rate (benchmarks);
    #: no node parameter sets it
    check_load: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.state_timeout_s) and self.state_timeout_s > 0.0):
            raise ValueError(f"state_timeout_s = {self.state_timeout_s!r} s must be positive")
        if self.sync_mode not in SYNC_MODES:
            raise ValueError(f"sync_mode = {self.sync_mode!r} must be one of {SYNC_MODES}")
        if not (math.isfinite(self.lockstep_timeout_s) and self.lockstep_timeout_s > 0.0):
            raise ValueError(f"lockstep_timeout_s = {self.lockstep_timeout_s!r} s must be "
                             f"positive")

    def bus_kwargs(self) -> dict[str, object]:
        kwargs: dict[str, object] = {"interface": self.interface, "channel": self.channel}
        if self.interface not in ("socketcan", "udp_multicast", "virtual"):
            kwargs["bitrate"] = self.bitrate  # socketcan: set by `ip link`, not here
        if self.interface == "udp_multicast":
            kwargs["receive_own_messages"] = False
        return kwargs


@dataclass
class Counters:
    sync: int = 0
    samples: int = 0
    commands: int = 0
    clamped: int = 0
    unknown_frames: int = 0
    wrong_length: int = 0
    bus_errors: int = 0
    invalid_channels: int = 0
    heartbeat_losses: int = 0
    emcy: int = 0
    command_timeouts: int = 0
    lockstep_misses: int = 0
    # periodic: SYNCs sent before the last sample's command came; lockstep: answers that
    # came after their wait had ended (a miss that was late, not lost)
    late_answers: int = 0
    longest_wait_ms: int = 0  # lockstep: the longest wait for an answer that came in time
    not_operational: int = 0  # heartbeats that said another NMT state than OPERATIONAL


#: udp_multicast's socket buffers [bytes]: the kernel's default (~208 KiB) holds a few
#: hundred datagrams, a stall of the receiving thread of some 50 ms at 1 kHz periodic;
#: a datagram that finds it full is dropped, a CAN frame lost (the kernel caps this at
#: net.core.rmem_max / wmem_max)
UDP_SOCKET_BUFFER = 4 << 20


def widen_socket_buffers(bus, size: int = UDP_SOCKET_BUFFER) -> int:
    """Enlarge the receive and send buffers of a python-can ``udp_multicast`` bus's
    socket; the receive buffer's size now (0: no such socket, as on SocketCAN)."""
    import socket

    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if not isinstance(sock, socket.socket):
        return 0
    for option in (socket.SO_RCVBUF, socket.SO_SNDBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, option, size)
        except OSError:
            pass  # the default stands
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def _frame_audit(bridge: CanBridge):
    """A python-can listener that counts what arrives: unknown ids, wrong lengths."""
    import can

    class FrameAudit(can.Listener):
        def on_message_received(self, msg) -> None:
            _audit(bridge, msg)

        def on_error(self, exc: Exception) -> None:
            bridge.counters.bus_errors += 1
            bridge.last_bus_error = f"{type(exc).__name__}: {exc}"

    return FrameAudit()


def _audit(b: CanBridge, msg) -> None:
    if msg.is_error_frame:
        b.counters.bus_errors += 1
        b.last_bus_error = "error frame on the bus"
        return
    cid = msg.arbitration_id
    expected = b.expected_lengths.get(cid)
    if expected is None and not b.known_id(cid):
        b.counters.unknown_frames += 1
    elif expected is not None and msg.dlc != expected:
        b.counters.wrong_length += 1


class CanBridge(SyncProducer, ProcessData, ValveControl, Supervision):
    """Master of the devices (module docstring): the set-up and the lifecycle here; the
    SYNC, the process data, the valve's states and the watchdogs in their modules, along
    the canopen library's own lines (:mod:`canopen.sync_producer`,
    :mod:`canopen.process_data`, :mod:`canopen.valve_control`, :mod:`canopen.supervision`)."""

    def __init__(self, devices: BridgeDevices, bus: BusSettings,
                 on_sample: Callable[[Sample], None],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.devices = devices
        self.bus_settings = bus
        # a cycle that cannot fit on the bus is refused here, with its load (ConfigError)
        self.bus_load = (check_bus_load if bus.check_load else bus_load)(
            devices, bus.sync_period_s, bus.bitrate)
        self.on_sample = on_sample
        self.thread_setup: Callable[[str], object] | None = None  # run by the SYNC thread
        self.last_miss = ""  # lockstep: what the last miss was
        self.clock = clock
        self.counters = Counters()
        self.network = None
        self.fault = ""  # latched: device, cause, code
        self.last_bus_error = ""
        self.valve_state = "UNKNOWN"
        self.status_word = -1
        self.spool_actual = 0.0
        self.setpoint = 0
        self.control_word = CW_DISABLED
        self.full_scale = devices.valve.full_scale or DEFAULT_FULL_SCALE
        self.running = False  # SYNC, heartbeat and watchdogs on
        self.active = False  # the valve confirmed ACTIVE: samples are passed on
        self._activating = False  # lockstep: ACTIVE confirmed, on at the next SYNC
        self._tpdos_seen = 0  # the devices' TPDOs read, passed on or not
        self._statuses = 0  # the valve's status TPDOs read while running
        self._word_statuses = 0  # _statuses when the last new control word went out
        self._word_since = -math.inf  # when the last new control word went out [clock s]
        self._word_state_seen = False  # a status has shown its state since
        self._owed: str | None = None  # the state of the word before it, not shown yet
        self.last_sync_time = 0.0
        self.start_ns = 0
        self.last_command_time = -math.inf
        self._command_sync = 0  # the SYNC count at the last command (lockstep's clock)
        self.timed_out = False
        self.heartbeat: dict[str, float] = {}  # the last OPERATIONAL heartbeat [clock s]
        self.nmt_state: dict[str, int] = {}  # the last heartbeat's NMT state
        self.needs_setup = ""  # a device reset: its PDOs are lost until start() again
        # the valve's state sequence: the control words still to send, each with the state
        # that confirms it; what it is for ("start", "reset"), since when the step waits
        self._steps: list[tuple[int, str]] = []
        self._sequence = ""
        self._step_since = 0.0
        self._expect: tuple[str, float] | None = None  # a state asked for outside a sequence
        self.last_sequence = ""  # how the last start or reset ended, for the node's log
        self._sequence_done = threading.Event()
        self._inputs: dict[str, dict[tuple[int, int], int]] = {}
        self._input_counts: dict[str, int] = {}
        self._emitted = 0
        self.expected_lengths: dict[int, int] = {}
        # RLock: a status handler that trips sends under it, and a word and the state it
        # expects change together (the CAN thread reads both)
        self._lock = threading.RLock()
        self._nodes: dict[str, object] = {}
        self._heartbeat_task = None
        # samples passed on before the last command: lockstep waits on it, periodic counts
        # the SYNCs that go out before the last sample was answered
        self._answered = 0
        self._answer = threading.Event()
        # when each of the last samples was passed on, to time the controller's answer, and
        # the SYNCs sent by then, to tell which SYNC applies the answer
        self._passed_on: list[tuple[int, float, int]] = [(-1, 0.0, 0)] * 256
        #: SYNCs from the last answered sample's to the one that applies its command (1:
        #: answered before the next SYNC); None when the answer named no sample of this run
        self.applied_delay: int | None = None
        self._syncs_started = 0  # SYNCs begun, sent or not (applied_delay counts by them)
        self.round_trips: deque[float] = deque(maxlen=10_000)  # [s], drained by the node
        self.ready: Callable[[], bool] | None = None  # lockstep: the first SYNC waits for it
        #: the compiled rig cycle (cycle.rig_cycle.RigCycle), set before open(): it sends
        #: SYNC, takes the samples and sends the set-points on sockets of its own; the
        #: bridge keeps the set-up, the valve's states, the watchdogs and the trips
        self.cycle = None
        self._loop_sockets = None

    def counter_values(self) -> dict[str, int]:
        """The counters for diagnostics: with the compiled cycle its SYNCs, samples,
        commands, late answers and frame faults, the bridge's own for the rest."""
        values = dict(vars(self.counters))
        if self.cycle is not None:
            k = self.cycle.counters
            values |= {"sync": k["syncs"], "samples": k["samples"],
                       "commands": k["commands"], "late_answers": k["late"],
                       "clamped": values["clamped"] + k["clamped"],
                       "wrong_length": values["wrong_length"] + k["wrong_length"],
                       "unknown_frames": values["unknown_frames"] + k["unknown_frames"],
                       "missing_samples": k["missing"], "lost_samples": k["lost"],
                       "send_errors": k["send_errors"], "torn_settings": k["torn"]}
        return values

    # ------------------------------------------------------------ bus

    def known_id(self, cid: int) -> bool:
        ids = {0x000, 0x080, 0x700 + self.devices.master.node_id}
        for dev in self.devices.all:
            n = dev.node_id
            ids |= {0x080 + n, 0x580 + n, 0x600 + n, 0x700 + n}
        return cid in ids

    def open(self) -> None:
        """Open the bus (python-can) and the canopen network; errors as ConnectionError."""
        import canopen

        self.network = canopen.Network()
        self.network.listeners.append(_frame_audit(self))
        try:
            self.network.connect(**self.bus_settings.bus_kwargs())
        except Exception as exc:  # python-can raises CanError, OSError, ValueError …
            self.network = None
            raise ConnectionError(f"cannot open CAN bus {self.bus_settings.interface}:"
                                  f"{self.bus_settings.channel}: {exc}") from None
        widen_socket_buffers(self.network.bus)
        if self.cycle is not None:
            self._open_loop_sockets()
        for dev in self.devices.all:
            node = self.network.add_node(dev.node_id, str(dev.eds))
            self._nodes[dev.name] = node
            node.emcy.add_callback(lambda err, d=dev.name: self._on_emcy(d, err))
            self.network.subscribe(0x700 + dev.node_id,
                                   lambda cid, data, ts, d=dev.name: self._on_heartbeat(d, data))
        for dev in self.devices.all:
            for pdo in dev.tpdo:
                self.expected_lengths[pdo.cob_id] = pdo.bits // 8
        for pdo in self.devices.valve.rpdo:
            self.expected_lengths[pdo.cob_id] = pdo.bits // 8

    def _open_loop_sockets(self) -> None:
        """The cycle's sockets; the bridge's bus stops taking the frames the cycle owns."""
        from ehydraulic_control.canopen.loop_socket import open_loop_sockets

        inputs = tuple(d.tpdo[0].cob_id for d in self.devices.inputs)
        owned = (0x080, self.devices.valve.rpdo[0].cob_id, *inputs)
        try:
            self._loop_sockets = open_loop_sockets(
                self.bus_settings.interface, self.bus_settings.channel,
                (*inputs, self.devices.valve.tpdo[0].cob_id))
        except (ValueError, OSError) as exc:
            self.close()
            raise ConnectionError(f"the rig cycle's sockets do not open: {exc}") from None
        if hasattr(self.network.bus, "drop_ids"):  # udp_frames: a socket filter drops them
            self.network.bus.drop_ids = frozenset(owned)
        try:  # compiled before anything starts: a start sequence must not wait for it
            self.cycle.warm_up()
        except RuntimeError as exc:
            self.close()
            raise ConfigError(str(exc)) from None

    def __enter__(self) -> CanBridge:
        """``with CanBridge(…) as bridge``: opened, and closed however the block ends (as
        python-can's bus); a bridge that was started is stopped first."""
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.stop()  # nothing to do when it never ran
        finally:
            self.close()

    def close(self) -> None:
        if self._loop_sockets is not None:
            self._loop_sockets.close()
            self._loop_sockets = None
        self._stop_heartbeat()
        if self.network is not None:
            try:
                self.network.disconnect()
            except Exception:  # a bus that failed may not close cleanly
                pass
        self.network = None
        self._nodes = {}
        self.expected_lengths = {}

    def _stop_heartbeat(self) -> None:
        if self._heartbeat_task is not None:
            try:
                self._heartbeat_task.stop()
            except Exception:  # a broken bus
                pass
            self._heartbeat_task = None

    # ------------------------------------------------------------ devices

    def _label(self, name: str) -> str:
        return f"{name} (node {getattr(self.devices, name).node_id})"

    def identify(self, sdo_timeout: float = 0.5) -> None:
        """Check each device's 0x1000 and 0x1018.1/.2 against the device file.

        ConnectionError when a device does not answer, ConfigError on a
        mismatch; both name the device.
        """
        if self.network is None:
            raise ConnectionError("the CAN bus is not open")
        for name, node in self._nodes.items():
            node.sdo.RESPONSE_TIMEOUT = sdo_timeout
            try:
                seen = Identity(*(int.from_bytes(node.sdo.upload(index, sub)[:4], "little")
                                  for index, sub in ((0x1000, 0), (0x1018, 1), (0x1018, 2))))
            except Exception as exc:  # SdoCommunicationError, SdoAbortedError, bus errors
                raise ConnectionError(f"{self._label(name)} identity not read: "
                                      f"{type(exc).__name__}: {exc}") from None
            wrong = getattr(self.devices, name).identity.mismatch(seen)
            if wrong:
                raise ConfigError(f"{self._label(name)} is not the device of the device "
                                  f"file: {wrong}")

    def _setup(self, name: str, node, sdo_timeout: float) -> None:
        """The SDO set-up and the PDO mappings of one device (module docstring)."""
        dev = getattr(self.devices, name)
        node.sdo.RESPONSE_TIMEOUT = sdo_timeout
        master = self.devices.master
        writes = list(dev.sdo)
        if dev.has(CONSUMER_HEARTBEAT):
            writes.append((*CONSUMER_HEARTBEAT,
                           master.node_id << 16 | master.consumer_timeout_ms))
        if dev.has(CYCLE_PERIOD):  # a lockstep SYNC has no period: 0, not watched
            period_us = 0 if self.bus_settings.sync_mode == "lockstep" else \
                round(self.bus_settings.sync_period_s * 1e6)
            writes.append((*CYCLE_PERIOD, period_us))
        if name == "valve":
            writes.append((*HOLD_SETPOINT, dev.hold_setpoint))
        for index, sub, value in writes:
            target = node.sdo[index] if sub == 0 else node.sdo[index][sub]
            target.raw = value
        if name == "valve":
            if dev.full_scale is None:
                self.full_scale = int(node.sdo[REFERENCE_VALUE[0]][REFERENCE_VALUE[1]].raw)
                if not 0 < self.full_scale <= 32767:
                    raise ConfigError(f"{self._label(name)}: reference value 0x6311.1 = "
                                      f"{self.full_scale}, not a positive count")
            else:
                self.full_scale = dev.full_scale
        for kind, pdos, base in (("rpdo", dev.rpdo, 0x1400), ("tpdo", dev.tpdo, 0x1800)):
            maps = getattr(node, kind)
            maps.read(from_od=True)
            used = {pdo.number for pdo in pdos}
            for number in range(1, 513):  # the EDS's other PDOs: off
                if number not in used and dev.has((base + number - 1, 1)):
                    record = node.sdo[base + number - 1][1]
                    record.raw = record.od.default | 0x80000000
            for pdo in pdos:
                m = maps[pdo.number]
                m.clear()
                for index, sub, _ in pdo.entries:
                    m.add_variable(index, sub)
                m.cob_id = pdo.cob_id
                m.trans_type = pdo.transmission
                m.enabled = True
                m.save()
        if name == "valve":
            node.tpdo[dev.tpdo[0].number].add_callback(self._on_valve_pdo)
        else:
            node.tpdo[dev.tpdo[0].number].add_callback(
                lambda pdo, n=name: self._on_input_pdo(n, pdo))

    def start(self, sdo_timeout: float = 0.5) -> None:
        """Set-up, NMT start, heartbeat, SYNC, valve to ACTIVE (module docstring).

        Returns once the SYNC runs; the valve's start sequence goes on with the
        SYNCs (:meth:`wait_sequence`).
        """
        if self.network is None:
            raise ConnectionError("the CAN bus is not open")
        if self.cycle is not None and self.bus_settings.sync_mode != "periodic":
            raise ConfigError("the compiled rig cycle runs on the periodic SYNC, not "
                              f"{self.bus_settings.sync_mode}")
        for name, node in self._nodes.items():
            try:
                node.nmt.state = "PRE-OPERATIONAL"
                self._setup(name, node, sdo_timeout)
            except ConfigError:
                raise
            except Exception as exc:
                raise ConnectionError(f"{self._label(name)} set-up failed: "
                                      f"{type(exc).__name__}: {exc}") from None
        now = self.clock()
        self.fault = ""
        self.needs_setup = ""
        self.valve_state, self.status_word = "UNKNOWN", -1
        self.active = False
        self.nmt_state.clear()  # what each device said since this start
        for name in self._nodes:
            self.heartbeat[name] = now  # grace: the first heartbeats are on their way
        self._stop_heartbeat()
        master = self.devices.master
        try:
            self._heartbeat_task = self.network.send_periodic(
                0x700 + master.node_id, [0x05], master.heartbeat_ms * 1e-3)
        except Exception as exc:
            raise ConnectionError(f"the bridge's heartbeat does not start: {exc}") from None
        for node in self._nodes.values():
            node.nmt.state = "OPERATIONAL"
        self.running = True
        self.start_ns = time.time_ns()
        self.counters.samples = 0
        self._answered = 0
        self._inputs, self._input_counts, self._emitted = {}, {}, 0
        self.last_command_time = now
        self._command_sync = self.counters.sync
        self._start_sequence()
        if self.cycle is not None:  # its kernel sends the SYNCs from the next period
            self.cycle.set_full_scale(self.full_scale)
            self.cycle.start(self._loop_sockets.rx, self._loop_sockets.tx, self.start_ns)
            return
        self._sync_thread = threading.Thread(target=self._sync_loop, name="SYNC", daemon=True)
        self._sync_thread.start()

    def stop(self) -> None:
        """Stop the SYNC loop; set-point 0 and DISABLED, one SYNC, and again as the last frame.

        The SYNC in between makes a device with synchronous RPDOs apply the
        zero set-point; the final frame leaves no SYNC after the disable. The
        heartbeat goes on until :meth:`close`: the valve is DISABLED, so its
        watch on the bridge has nothing left to do.
        """
        if self.network is None:
            return
        was_running = self.running
        self.running = False
        self.active = self._activating = False
        self._steps, self._sequence = [], ""
        if self.cycle is not None and self.cycle.running:
            self.cycle.arm(False)
            self.cycle.stop()
            was_running = True
        elif self.cycle is not None:  # ended on its own: its process (if any) is reaped
            self.cycle.stop()
        thread = getattr(self, "_sync_thread", None)
        if thread is not None:
            thread.join(1.0)
            self._sync_thread = None
        if not was_running and thread is None:
            return
        self._send(0, CW_DISABLED)
        try:
            self.network.send_message(0x080, b"")
        except Exception as exc:  # a broken bus: the valve's own watchdog takes over
            self.last_bus_error = f"SYNC: {type(exc).__name__}: {exc}"
        self._send(0, CW_DISABLED)

