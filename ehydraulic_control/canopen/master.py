"""CANopen master of the rig: valve amplifier (CiA 408), inputs (CiA 401, CiA 406); no rclpy.

Built on the ``canopen`` library over a python-can bus. :meth:`CanBridge.open`
opens the bus; :meth:`start` writes the SDO set-up and the PDO mappings of
the device file, starts the nodes (NMT), the SYNC producer and brings the
valve DISABLED → HOLD → ACTIVE; :meth:`stop` sends set-point 0 and DISABLED
before the SYNC stops; :meth:`close` closes the bus.

Every SYNC the devices answer with their TPDOs. The input module's TPDO (and
the encoder's, when the position comes from a CiA 406 encoder: the sample
waits for both of the same SYNC) becomes a :class:`Sample` (SI values, a NaN
and a reason for an invalid channel) passed to ``on_sample``.
:meth:`command` turns a current into the set-point RPDO (clamped to
±100 %). :meth:`check` (call it at ~100 Hz) runs the watchdogs: command
timeout → set-point 0 and HOLD; heartbeat lost or an EMCY from a device →
set-point 0, a latched fault naming the device and the code, samples no
longer passed on. :meth:`reset` clears it once the devices are back. Frames
with unknown ids or a wrong length are counted; bus errors are counted and
reported so that the node can reconnect. ``BusSettings.sync_mode`` "lockstep"
(a simulated rig only) sends each SYNC once the command answering the last
sample is on the bus; commands name the sample they answer by its stamp.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from ehydraulic_control.canopen.devices import (
    CW_ACTIVE,
    CW_DISABLED,
    CW_FAULT_RESET,
    CW_HOLD,
    BridgeDevices,
    ConfigError,
    current_to_setpoint,
    setpoint_to_current,
    state_of_status,
)

__all__ = ["SYNC_MODES", "BusSettings", "CanBridge", "Sample"]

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
    sync_period_s: float = 0.001
    command_timeout_s: float = 0.1
    sync_mode: str = "periodic"
    lockstep_timeout_s: float = 0.5

    def __post_init__(self) -> None:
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


@dataclass(frozen=True)
class Sample:
    """One measurement from the input module: SI values and the problems of bad channels.

    ``stamp_ns`` [ns since the epoch] is the SYNC grid: the start plus the
    sample's number times the SYNC period, in integer nanoseconds, so that
    samples are evenly spaced whatever the thread latencies (the controller
    differentiates the position with it; a lost TPDO shifts the grid by one
    period, counted in ``samples``).
    """

    stamp_ns: int
    x_p: float
    p_b: float
    p_t: float
    problems: tuple[str, ...] = ()

    @property
    def time(self) -> float:
        """The stamp [s since the epoch]."""
        return self.stamp_ns * 1e-9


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
    late_answers: int = 0  # periodic: SYNCs sent before the last sample's command came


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


class CanBridge:
    """Master of the two devices (module docstring)."""

    def __init__(self, devices: BridgeDevices, bus: BusSettings,
                 on_sample: Callable[[Sample], None],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.devices = devices
        self.bus_settings = bus
        self.on_sample = on_sample
        self.clock = clock
        self.counters = Counters()
        self.network = None
        self.fault = ""  # latched: device, cause, code
        self.last_bus_error = ""
        self.valve_state = "UNKNOWN"
        self.spool_actual = 0.0
        self.setpoint = 0
        self.control_word = CW_DISABLED
        self.running = False
        self.last_sync_time = 0.0
        self.start_ns = 0
        self.last_command_time = -math.inf
        self.timed_out = False
        self.heartbeat: dict[str, float] = {}
        self._inputs: dict[str, dict[tuple[int, int], int]] = {}
        self._input_counts: dict[str, int] = {}
        self._emitted = 0
        self._reset_at = -math.inf
        self.expected_lengths: dict[int, int] = {}
        self._lock = threading.Lock()
        self._nodes: dict[str, object] = {}
        # samples passed on before the last command: lockstep waits on it, periodic counts
        # the SYNCs that go out before the last sample was answered
        self._answered = 0
        self._answer = threading.Event()
        # when each of the last samples was passed on, to time the controller's answer
        self._passed_on: list[tuple[int, float]] = [(-1, 0.0)] * 256
        self.round_trips: deque[float] = deque(maxlen=10_000)  # [s], drained by the node
        self.ready: Callable[[], bool] | None = None  # lockstep: the first SYNC waits for it

    # ------------------------------------------------------------ bus

    def known_id(self, cid: int) -> bool:
        ids = {0x000, 0x080}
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
        for dev in self.devices.all:
            node = self.network.add_node(dev.node_id, str(dev.eds))
            self._nodes[dev.name] = node
            node.emcy.add_callback(lambda err, d=dev.name: self._on_emcy(d, err))
            self.network.subscribe(0x700 + dev.node_id,
                                   lambda cid, data, ts, d=dev.name: self._on_heartbeat(d))
        for dev in self.devices.all:
            for pdo in dev.tpdo:
                self.expected_lengths[pdo.cob_id] = pdo.bits // 8
        for pdo in self.devices.valve.rpdo:
            self.expected_lengths[pdo.cob_id] = pdo.bits // 8

    def close(self) -> None:
        if self.network is not None:
            try:
                self.network.disconnect()
            except Exception:  # a bus that failed may not close cleanly
                pass
        self.network = None
        self._nodes = {}
        self.expected_lengths = {}

    # ------------------------------------------------------------ devices

    def _setup_pdos(self, name: str, node, sdo_timeout: float) -> None:
        dev = getattr(self.devices, name)
        node.sdo.RESPONSE_TIMEOUT = sdo_timeout
        for index, sub, value in dev.sdo:
            target = node.sdo[index] if sub == 0 else node.sdo[index][sub]
            target.raw = value
        for kind, pdos in (("rpdo", dev.rpdo), ("tpdo", dev.tpdo)):
            maps = getattr(node, kind)
            maps.read(from_od=True)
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
        """SDO set-up, PDO mappings, NMT start, SYNC, valve to ACTIVE (module docstring)."""
        if self.network is None:
            raise ConnectionError("the CAN bus is not open")
        for name, node in self._nodes.items():
            try:
                node.nmt.state = "PRE-OPERATIONAL"
                self._setup_pdos(name, node, sdo_timeout)
            except ConfigError:
                raise
            except Exception as exc:
                dev = getattr(self.devices, name)
                raise ConnectionError(f"{name} (node {dev.node_id}) set-up failed: "
                                      f"{type(exc).__name__}: {exc}") from None
        now = self.clock()
        for name in self._nodes:
            self.heartbeat[name] = now  # grace: the first heartbeats are on their way
        for node in self._nodes.values():
            node.nmt.state = "OPERATIONAL"
        self.running = True
        self.start_ns = time.time_ns()
        self.counters.samples = 0
        self._answered = 0
        self._inputs, self._input_counts, self._emitted = {}, {}, 0
        self._sync_thread = threading.Thread(target=self._sync_loop, name="SYNC", daemon=True)
        self._sync_thread.start()
        self.last_command_time = now
        self._send(0, CW_HOLD)
        self._send(0, CW_ACTIVE)

    def stop(self) -> None:
        """Stop the SYNC loop; set-point 0 and DISABLED, one SYNC, and again as the last frame.

        The SYNC in between makes a device with synchronous RPDOs apply the
        zero set-point; the final frame leaves no SYNC after the disable.
        """
        if self.network is None:
            return
        was_running = self.running
        self.running = False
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

    def _send_sync(self) -> bool:
        try:
            self.last_sync_time = time.time()  # the instant the devices sample
            self.network.send_message(0x080, b"")
            self.counters.sync += 1
            return True
        except Exception as exc:  # CanError, OSError (ENOBUFS) …
            self.counters.bus_errors += 1
            self.last_bus_error = f"SYNC: {type(exc).__name__}: {exc}"
            return False

    def _sync_loop(self) -> None:
        """The SYNC producer: a deadline loop at the period (absolute deadlines, no drift)."""
        if self.bus_settings.sync_mode == "lockstep":
            self._lockstep_loop()
            return
        period = self.bus_settings.sync_period_s
        deadline = time.perf_counter()
        while self.running:
            deadline += period
            remaining = deadline - time.perf_counter()
            if remaining > 0.0:
                time.sleep(remaining)  # no spin: it would hold the GIL from the receivers
            if remaining < -5 * period:  # far behind (a stall): start afresh, no burst
                deadline = time.perf_counter()
            if 0 < self._answered < self.counters.samples and not self.fault:
                self.counters.late_answers += 1  # the valve holds the previous set-point
            if not self._send_sync():
                time.sleep(period)

    def _lockstep_loop(self) -> None:
        """Simulation: a SYNC once the last sample's command is sent (:class:`BusSettings`).

        The first SYNC waits until ``ready()`` (the node: enough subscribers of
        the measurements, so that a recorder hears the run from its first sample).
        """
        period = self.bus_settings.sync_period_s
        timeout = self.bus_settings.lockstep_timeout_s
        while self.running and self.ready is not None and not self.ready():
            time.sleep(0.01)
        while self.running:
            if self.fault:  # no samples are passed on: nothing to wait for
                time.sleep(period)
                self._send_sync()
                continue
            target = self.counters.samples + 1
            self._answer.clear()
            if not self._send_sync():
                time.sleep(period)
                continue
            deadline = time.perf_counter() + timeout
            while self.running and self._answered < target:
                left = deadline - time.perf_counter()
                if left <= 0.0 or not self._answer.wait(left):
                    self.counters.lockstep_misses += 1
                    break
                self._answer.clear()

    def _send(self, setpoint: int, word: int) -> None:
        node = self._nodes["valve"]
        pdo = node.rpdo[self.devices.valve.rpdo[0].number]
        with self._lock:
            self.setpoint, self.control_word = setpoint, word
            pdo[0x6040].raw = word
            pdo[0x6300].raw = setpoint
            try:
                pdo.transmit()
            except Exception as exc:  # CanError, OSError (ENOBUFS) …
                self.counters.bus_errors += 1
                self.last_bus_error = f"{type(exc).__name__}: {exc}"

    # ------------------------------------------------------------ cycle

    def command(self, i_v: float, stamp_ns: int = 0) -> bool:
        """Send the set-point for ``i_v`` [A]; False (and set-point 0) while faulted.

        ``stamp_ns``: the stamp of the sample this command answers (the
        controller copies it), which tells lockstep and the late-answer count
        which sample is answered; 0 (unknown) stands for the latest sample.
        """
        if not self.running:
            return False
        self.last_command_time = self.clock()
        if self.fault:
            self._send(0, CW_DISABLED)
            return False
        counts, clamped = current_to_setpoint(i_v, self.devices.valve.rated_current)
        if clamped:
            self.counters.clamped += 1
        self.counters.commands += 1
        self.timed_out = False
        self._send(counts, CW_ACTIVE)
        self._note_answer(stamp_ns)
        return True

    def _note_answer(self, stamp_ns: int) -> None:
        """Which sample a command answered: lockstep waits on it, the round trip is timed."""
        answered = self.counters.samples
        if stamp_ns:
            n = round((stamp_ns - self.start_ns) / (self.bus_settings.sync_period_s * 1e9))
            answered = n + 1 if 0 <= n < answered else 0  # another run's stamp: none
            index, passed_on = self._passed_on[n % len(self._passed_on)]
            if index == n and answered:
                self.round_trips.append(time.perf_counter() - passed_on)
        if answered > self._answered:
            self._answered = answered
            self._answer.set()

    def _on_input_pdo(self, name: str, pdo) -> None:
        """An input device's TPDO; a sample once every input device has sent this SYNC's."""
        if self.fault or not self.running:
            return  # no stale or untrusted measurements while faulted
        with self._lock:
            self._inputs[name] = {(v.index, v.subindex): int(v.raw) for v in pdo.map}
            self._input_counts[name] = self._input_counts.get(name, 0) + 1
            counts = [self._input_counts.get(d.name, 0) for d in self.devices.inputs]
            if min(counts) <= self._emitted:
                return  # the other device's TPDO of this SYNC is still on its way
            self._emitted = max(counts)
            raws = {key: v for d in self.devices.inputs
                    for key, v in self._inputs[d.name].items()}
        values = {}
        problems = []
        for channel in (c for d in self.devices.inputs for c in d.channels):
            value, problem = channel.to_si(raws[(channel.index, channel.subindex)])
            values[channel.name] = value
            if problem:
                problems.append(problem)
        if problems:
            self.counters.invalid_channels += 1
        # the n-th sample answers the n-th SYNC: stamped on the SYNC grid
        stamp = self.start_ns + round(self.counters.samples * self.bus_settings.sync_period_s
                                      * 1e9)
        n = self.counters.samples
        self.counters.samples += 1
        self._passed_on[n % len(self._passed_on)] = (n, time.perf_counter())
        self.on_sample(Sample(stamp, values["piston"], values["p_b"], values["p_t"],
                              tuple(problems)))

    def _on_valve_pdo(self, pdo) -> None:
        word = int(pdo[0x6041].raw)
        self.valve_state = state_of_status(word)
        actual = next(int(v.raw) for v in pdo.map if v.index == 0x6301)
        self.spool_actual = setpoint_to_current(actual, self.devices.valve.rated_current)
        # a status word sent before the valve saw the fault reset may still say FAULT
        recent_reset = self.clock() - self._reset_at < 0.05
        if self.valve_state == "FAULT" and not self.fault and not recent_reset:
            self._trip(f"valve (node {self.devices.valve.node_id}) reports FAULT "
                       f"(status word {word:#06x})")

    def _on_heartbeat(self, name: str) -> None:
        self.heartbeat[name] = self.clock()

    def _on_emcy(self, name: str, err) -> None:
        self.counters.emcy += 1
        dev = getattr(self.devices, name)
        if err.code == 0:  # "error reset / no error"
            return
        self._trip(f"EMCY from {name} (node {dev.node_id}): code {err.code:#06x}, "
                   f"register {err.register:#04x}")

    def _trip(self, cause: str) -> None:
        if not self.fault:
            self.fault = cause
        if self.running:
            self._send(0, CW_DISABLED)

    def check(self) -> list[str]:
        """Watchdogs (module docstring); returns the events of this call for logging."""
        events = []
        if not self.running:
            return events
        now = self.clock()
        for name, seen in self.heartbeat.items():
            dev = getattr(self.devices, name)
            if now - seen > dev.heartbeat_timeout_s and "heartbeat" not in self.fault:
                self.counters.heartbeat_losses += 1
                self._trip(f"heartbeat of {name} (node {dev.node_id}) lost: none for "
                           f"{(now - seen) * 1e3:.0f} ms (timeout "
                           f"{dev.heartbeat_timeout_s * 1e3:.0f} ms)")
                events.append(self.fault)
        if not self.fault and not self.timed_out and \
                now - self.last_command_time > self.bus_settings.command_timeout_s:
            self.timed_out = True
            self.counters.command_timeouts += 1
            self._send(0, CW_HOLD)
            events.append(f"no command for {self.bus_settings.command_timeout_s * 1e3:.0f} ms:"
                          f" set-point 0, valve HOLD")
        return events

    def reset(self) -> tuple[bool, str]:
        """Clear a latched fault once the devices are heard again; fault reset to the valve."""
        if not self.fault:
            return False, "no fault to reset"
        now = self.clock()
        for name, seen in self.heartbeat.items():
            dev = getattr(self.devices, name)
            if now - seen > dev.heartbeat_timeout_s:
                return False, f"{name} (node {dev.node_id}) is still silent"
        cause = self.fault
        self._reset_at = now
        self._send(0, CW_FAULT_RESET)
        self._send(0, CW_DISABLED)
        self._send(0, CW_HOLD)
        self.fault = ""
        self.last_command_time = now
        self._send(0, CW_ACTIVE)
        return True, f"cleared: {cause}"
