"""CAN bridge and virtual CANopen rig in one process on python-can's virtual bus."""

from __future__ import annotations

import itertools
import shutil
import tempfile
import time
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

from ehydraulic_control.canopen.devices import ConfigError, load_devices
from ehydraulic_control.canopen.master import BusSettings, CanBridge
from ehydraulic_control.canopen.profiles.cia408 import ACTIVE, CW_DISABLED, current_to_setpoint
from ehydraulic_control.controller.checks import warm_up
from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.controller.supervisor import ControllerCore
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.tools.can_demo import simulated_device_file
from ehydraulic_sim.simulator import PlantSimulator
from ehydraulic_sim.virtual_devices import VirtualDevices

CONFIG = Path(__file__).resolve().parent.parent / "config"
HEARTBEAT_TIMEOUT_S = 1.0
RIG = default_rig()
_channels = itertools.count()


def _wait(condition, timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


class Chain:
    """Bridge + virtual rig + a controller core answering inside the sample callback."""

    def __init__(self, structure: str = "pid", delay: int = 0, control: bool = True,
                 device_file: str = "can_devices.yaml", sync_mode: str = "periodic",
                 heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S) -> None:
        # the virtual devices' heartbeats are Python threads on a loaded 2-core machine
        self.folder = Path(tempfile.mkdtemp(prefix="ehydraulic-can-"))
        self.devices = load_devices(simulated_device_file(
            self.folder, heartbeat_timeout_s, CONFIG / device_file))
        self.bus = BusSettings(interface="virtual", channel=f"test{next(_channels)}",
                               command_timeout_s=0.05, sync_mode=sync_mode)
        self.sim = PlantSimulator(RIG, 1e-3)
        # the valve's SYNC watch (0x1006 = 1 ms) at 10 s: a loaded machine stalls the
        # SYNC thread far longer than a real master may (the watch: test_cia408.py)
        self.virtual = VirtualDevices(self.devices, self.bus, self.sim,
                                      sync_loss_periods=10_000)
        self.virtual.open()
        settings = ControllerSettings(structure=structure, delay_samples=delay)
        warm_up(RIG, settings)  # as the node does: no compiler stall in the first cycles
        self.core = ControllerCore(RIG, settings)
        self.control = control
        self.rows: list[tuple[float, float, float, str]] = []
        self.samples = []
        self.bridge = CanBridge(self.devices, self.bus, self._on_sample)
        self.bridge.open()

    def _on_sample(self, s) -> None:
        self.samples.append(s)
        if not self.control:
            return
        if s.problems:
            reason = "; ".join(s.problems)
            i_v = self.core.bad_input(reason)
        else:
            # seconds since the start: exact 1 ms steps (epoch seconds resolve 0.24 µs)
            t = (s.stamp_ns - self.bridge.start_ns) * 1e-9
            r = self.core.step(t, s.x_p, None, s.p_b, s.p_t, wall_time=t)
            i_v = r.i_v
            if self.core.state == "DISABLED" and len(self.samples) > 5:
                self.core.enable()
                self.core.start()
            self.rows.append((t, r.values["x_d"], s.x_p, self.core.state))
        self.bridge.command(i_v, s.stamp_ns)

    def start(self) -> None:
        """Start, and wait for the valve's DISABLED → HOLD → ACTIVE (a few SYNCs)."""
        self.bridge.start()
        assert _wait(lambda: self.bridge.active or bool(self.bridge.fault), 5.0)
        assert self.bridge.active and not self.bridge.fault, self.bridge.fault

    def close(self) -> None:
        self.bridge.stop()
        self.bridge.close()
        self.virtual.close()
        shutil.rmtree(self.folder, ignore_errors=True)


@pytest.fixture
def chain():
    made = []

    def make(**kw) -> Chain:
        c = Chain(**kw)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


@pytest.mark.parametrize(("structure", "delay"), [("pid", 0), ("io_linearizing", 1)])
def test_chain_runs_the_law_on_periodic_sync(chain, structure, delay):
    """Periodic SYNC through CANopen: every RUN sample answered, the valve ACTIVE. How
    close it tracks depends on when the answers come, so benchmarks/can_chain.py
    measures it; lockstep, where it cannot, holds it to the offline model (below)."""
    c = chain(structure=structure, delay=delay)
    c.bridge.start()
    assert _wait(lambda: sum(r[3] == "RUN" for r in c.rows) >= 500, 10.0)
    assert c.bridge.counters.samples >= 500 and c.bridge.valve_state == ACTIVE
    # each RUN sample's answer went out (the one being answered may not have yet)
    running = sum(r[3] == "RUN" for r in c.rows)
    assert c.bridge.counters.commands >= running - 1, vars(c.bridge.counters)


@pytest.mark.parametrize("structure", ["pid", "io_linearizing"])
def test_lockstep_sync_makes_controller_stalls_harmless(chain, structure):
    """sync_mode lockstep: answers 2-30 ms late change no sample; the chain is its offline model."""
    import random
    import threading

    from ehydraulic_control.tools.can_demo import chain_counterpart

    def run(stalls: bool) -> np.ndarray:
        c = chain(structure=structure, delay=1, sync_mode="lockstep")
        if stalls:
            answer, pick = c.bridge.on_sample, random.Random(7).choice
            c.bridge.on_sample = lambda s: threading.Timer(
                pick([0.0, 0.0, 0.002, 0.01, 0.03]), answer, (s,)).start()
        c.bridge.start()
        assert _wait(lambda: sum(r[3] == "RUN" for r in c.rows) >= 300, 60.0)
        c.close()
        misses = c.bridge.counters.lockstep_misses
        assert misses <= 1, misses  # the first SYNC, before the devices are OPERATIONAL
        return np.array([x - xd for _, xd, x, state in c.rows if state == "RUN"][:300])

    steady, stalled = run(False), run(True)
    np.testing.assert_array_equal(stalled, steady)
    offline = chain_counterpart(structure, 1, 1000.0, 0.299)
    e_off = offline.error[offline.t >= 0.0]
    # measured: PID max 0.231 vs 0.231 mm; near-IO max 1.1535 vs 1.1537 mm, RMS 0.464 vs
    # 0.474 mm. Near-IO's RMS is that sensitive to the inputs' quantisation: offline, a
    # 4 ppm change of the pressure scale moves it between 0.468 and 0.474 mm (15 bits),
    # so its RMS is held to 4 %, the rest to 2 %
    rms_rel = 0.04 if structure == "io_linearizing" else 0.02
    assert np.max(np.abs(steady)) == pytest.approx(np.max(np.abs(e_off)), rel=0.02)
    assert np.sqrt(np.mean(steady**2)) == pytest.approx(np.sqrt(np.mean(e_off**2)),
                                                        rel=rms_rel)


def test_periodic_sync_counts_the_answers_that_come_after_the_next_sync(chain):
    import threading

    c = chain(structure="pid", delay=1)
    answer = c.bridge.on_sample
    applied: list[int | None] = []

    def late(sample) -> None:
        answer(sample)
        applied.append(c.bridge.applied_delay)

    c.bridge.on_sample = lambda s: threading.Timer(0.003, late, (s,)).start()
    c.bridge.start()
    assert _wait(lambda: c.bridge.counters.commands >= 200, 10.0)
    # every answer is three periods late: every SYNC goes out with the last one unanswered
    assert c.bridge.counters.late_answers > 190, vars(c.bridge.counters)
    assert c.bridge.counters.lockstep_misses == 0
    # the round trip of each answer is timed from its sample: at least the 3 ms delay
    trips = list(c.bridge.round_trips)
    assert len(trips) >= 190 and min(trips) >= 0.003
    # which SYNC applies each is reported for every answer; in periodic mode it counts
    # from the SYNCs begun when the sample formed, so a sample formed late on a loaded
    # machine reads low (the lockstep test below holds the exact count)
    known = [d for d in applied if d is not None]
    assert len(known) >= 190, applied[:20]


def test_lockstep_sync_applies_every_answer_at_the_next_sync(chain):
    """The bridge's report of the delay (/ehydraulic/servovalve_applied): in lockstep the
    next SYNC waits for the answer, so each is applied one SYNC after its sample."""
    c = chain(structure="pid", delay=1, sync_mode="lockstep")
    answer = c.bridge.on_sample
    applied: list[int | None] = []

    def record(sample) -> None:
        answer(sample)
        applied.append(c.bridge.applied_delay)

    c.bridge.on_sample = record
    c.bridge.start()
    assert _wait(lambda: len(applied) >= 200, 60.0)
    c.close()
    assert set(applied) == {1}, sorted(set(map(str, applied)))

def test_heartbeat_loss_and_emcy_latch_until_reset(chain):
    c = chain(control=False)
    c.start()
    for _ in range(50):
        c.bridge.command(1e-3)
        time.sleep(0.002)
    assert c.virtual.setpoint == current_to_setpoint(1e-3, 0.01)[0]
    c.virtual.stop_heartbeat()
    assert _wait(lambda: bool(c.bridge.check()) and "heartbeat" in c.bridge.fault,
                 5 * HEARTBEAT_TIMEOUT_S)
    assert "valve (node 1)" in c.bridge.fault
    assert _wait(lambda: c.virtual.setpoint == 0 and c.virtual.valve_sm.state == "DISABLED")
    n, syncs = c.bridge.counters.samples, c.bridge.counters.sync
    # 20 more SYNCs answered by the devices: none became a sample while faulted
    assert _wait(lambda: c.bridge.counters.sync >= syncs + 20)
    assert c.bridge.counters.samples == n  # no stale measurements while faulted
    assert not c.bridge.command(2e-3) and c.virtual.setpoint == 0
    ok, message = c.bridge.reset()
    assert not ok and "still silent" in message
    c.virtual.stop_heartbeat(False)
    assert _wait(lambda: c.bridge.reset()[0], 5 * HEARTBEAT_TIMEOUT_S)  # once heard again
    # DISABLED → HOLD → ACTIVE, each confirmed at a SYNC; the fault clears at the end
    assert c.bridge.wait_sequence(2.0) and not c.bridge.fault, c.bridge.last_sequence
    assert c.bridge.last_sequence.startswith("cleared: heartbeat of valve (node 1) lost")
    assert c.bridge.command(1e-3)
    assert _wait(lambda: c.virtual.valve_sm.state == ACTIVE and c.virtual.setpoint > 0)
    # EMCY: the valve goes to FAULT, the bridge latches the code
    c.virtual.emcy(0x5030)
    assert _wait(lambda: "EMCY" in c.bridge.fault)
    assert "code 0x5030" in c.bridge.fault and "valve (node 1)" in c.bridge.fault
    # the fault reaction of the device file (disable): FAULT_DISABLED, fail-safe spool
    assert _wait(lambda: c.virtual.valve_sm.state == "FAULT_DISABLED")
    assert c.virtual.command == 0.0 and c.bridge.valve_state == "FAULT_DISABLED"
    assert c.bridge.reset() == (True, "FAULT_DISABLED → DISABLED → HOLD → DEVICE_MODE_ACTIVE")
    assert c.bridge.wait_sequence(2.0) and not c.bridge.fault, c.bridge.last_sequence
    c.bridge.command(1e-3)
    assert _wait(lambda: c.virtual.valve_sm.state == ACTIVE and c.virtual.command > 0.0)


def test_command_timeout_clamp_cable_break_and_garbage(chain):
    c = chain(control=False)
    c.start()
    c.bridge.command(0.5)  # 50 times the rated current
    assert c.bridge.counters.clamped == 1
    assert _wait(lambda: c.virtual.setpoint == 16384)
    assert _wait(lambda: any("no command" in e for e in c.bridge.check()), 1.0)
    assert _wait(lambda: c.virtual.valve_sm.state == "HOLD" and c.virtual.setpoint == 0)
    assert c.virtual.command == 0.0  # HOLD: null spool
    c.virtual.cable_break = {"p_b"}
    assert _wait(lambda: c.samples and c.samples[-1].problems, 1.0)
    last = c.samples[-1]
    assert np.isnan(last.p_b) and "p_b: cable break" in last.problems[0]
    assert np.isfinite(last.x_p)
    c.virtual.cable_break = set()
    c.virtual.garbage = True
    assert _wait(lambda: c.bridge.counters.unknown_frames > 5
                 and c.bridge.counters.wrong_length > 5, 2.0)
    c.virtual.garbage = False
    assert not c.bridge.fault  # ignored, only counted


def test_deactivate_sends_zero_and_disable_last(chain):
    c = chain(control=False)
    spy = can.Bus(interface="virtual", channel=c.bus.channel)
    c.start()
    for _ in range(20):
        c.bridge.command(2e-3)
        time.sleep(0.002)
    c.bridge.stop()
    frames = []
    while (msg := spy.recv(0.05)) is not None:
        frames.append(msg)
    spy.shutdown()
    rpdo = [m for m in frames if m.arbitration_id == 0x201]
    assert rpdo and all(int.from_bytes(m.data[2:4], "little", signed=True) == 0
                        and int.from_bytes(m.data[0:2], "little") == CW_DISABLED
                        for m in rpdo[-2:])
    assert any(int.from_bytes(m.data[2:4], "little", signed=True) > 0 for m in rpdo)
    # no SYNC after the last disable (the recv above read until 50 ms passed without a
    # frame; the devices' heartbeats go on)
    assert c.bridge._sync_thread is None
    ids = [m.arbitration_id for m in frames]
    assert 0x080 in ids and 0x201 in ids
    assert max(i for i, cid in enumerate(ids) if cid == 0x080) < \
        max(i for i, cid in enumerate(ids) if cid == 0x201)
    assert c.virtual.valve_sm.state == "DISABLED" and c.virtual.setpoint == 0


def _broken(tmp_path, edit) -> Path:
    for f in CONFIG.glob("*.eds"):
        shutil.copy(f, tmp_path / f.name)
    data = yaml.safe_load((CONFIG / "can_devices.yaml").read_text())
    edit(data)
    path = tmp_path / "devices.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(("edit", "words"), [
    (lambda d: d["valve"]["tpdo"][1]["map"].append("0x6302.1"),
     "valve.tpdo.1.map[2]: object 0x6302 is not in the EDS"),
    (lambda d: d["io"]["tpdo"][2]["map"].extend(["0x6401.4"] * 2),
     "io.tpdo.2: 80 bits mapped do not fit in a CAN frame (64)"),
    (lambda d: d["io"]["channels"]["p_b"].pop("max"),
     "io.channels.p_b: a scaling needs its range (min and max)"),
    (lambda d: d["io"].__setitem__("node_id", 1), "io.node_id: 1 is the valve's node id"),
    (lambda d: d["valve"].__setitem__("eds", "missing.eds"), "valve.eds:"),
    (lambda d: d["valve"]["sdo"].__setitem__("0x60", 1), "valve.sdo.0x60"),
])
def test_config_errors_name_the_entry(tmp_path, edit, words):
    with pytest.raises(ConfigError) as info:
        load_devices(_broken(tmp_path, edit))
    assert words in str(info.value)


def test_packaged_device_file_loads():
    devices = load_devices(CONFIG / "can_devices.yaml")
    assert devices.valve.rpdo[0].bits == 32 and devices.io.tpdo[0].bits == 48
    # CiA 401: the analogue inputs on TPDO2, 0x280 + node id
    assert devices.io.tpdo[0].number == 2 and devices.io.tpdo[0].cob_id == 0x282
    p_b = devices.channel("p_b")
    assert p_b.to_si(0x7FFF) == (pytest.approx(25.0e6, rel=1e-5), "")  # full scale: a reading
    assert p_b.to_si(-8192)[1].startswith("p_b: cable break (raw -8192")  # 0 mA
    # the live range's low end is a live line: a value, here below the plausible range
    assert p_b.to_si(-819)[1] == "p_b: -624866 outside [0, 2.5e+07]"
    assert p_b.to_si(-820)[1].startswith("p_b: cable break")
    value, problem = devices.channel("piston").to_si(0)  # 4 mA: one end of the stroke
    assert problem == "" and value == pytest.approx(-0.1)


def test_bus_errors_are_reported_and_the_bus_reopens(chain):
    import errno

    c = chain(control=False)
    c.start()
    assert _wait(lambda: c.bridge.counters.samples > 20)
    real_send = c.bridge.network.send_message

    def enobufs(*args, **kwargs):
        raise OSError(errno.ENOBUFS, "No buffer space available")

    c.bridge.network.send_message = enobufs
    c.bridge.command(1e-3)  # the send fails inside: counted, not raised
    assert _wait(lambda: c.bridge.counters.bus_errors > 0 and "No buffer space"
                 in c.bridge.last_bus_error, 1.0)
    c.bridge.network.send_message = real_send
    # what the node does with back-off: stop, close, open, start again
    c.bridge.stop()
    c.bridge.close()
    c.bridge.open()
    c.bridge.start()
    n = c.bridge.counters.samples
    assert _wait(lambda: c.bridge.counters.samples > n + 20)
    assert c.bridge.command(1e-3) and _wait(lambda: c.virtual.setpoint > 0)


def test_position_from_a_cia406_encoder(chain):
    """The piston position from a CiA 406 encoder (int32), pressures from the CiA 401."""
    c = chain(structure="pid", device_file="can_devices_encoder.yaml")
    assert c.devices.encoder is not None and c.devices.channel("piston").bits == 32
    c.bridge.start()
    assert _wait(lambda: sum(r[3] == "RUN" for r in c.rows) >= 300, 10.0)
    run = [r for r in c.rows if r[3] == "RUN"]
    e = np.array([x - xd for _, xd, x, _ in run])
    assert np.max(np.abs(e)) < 1e-3  # the PID tracks the step through the encoder
    assert c.bridge.counters.samples >= 300 and not c.bridge.fault
    assert abs(c.samples[-1].x_p - c.sim.read().x_p) < 5e-4  # µm counts, one SYNC behind
    assert c.virtual.encoder is not None
    c.virtual.encoder.nmt.stop_heartbeat()
    assert _wait(lambda: bool(c.bridge.check()) and "encoder (node 3)" in c.bridge.fault, 2.0)


def test_bus_settings_refuse_an_unknown_sync_mode():
    with pytest.raises(ValueError, match="sync_mode = 'free' must be one of"):
        BusSettings(sync_mode="free")
    with pytest.raises(ValueError, match="lockstep_timeout_s"):
        BusSettings(sync_mode="lockstep", lockstep_timeout_s=0.0)


def test_udp_multicast_socket_buffers_are_widened():
    """A stalled receiver drops what its socket buffer cannot hold: the bus's buffers
    are enlarged (python-can leaves the kernel's ~208 KiB); a bus without a socket is
    left alone."""
    import socket
    from types import SimpleNamespace

    from ehydraulic_control.canopen.master import UDP_SOCKET_BUFFER, widen_socket_buffers

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        received = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        sent = sock.getsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF)
        bus = SimpleNamespace(_multicast=SimpleNamespace(_socket=sock))
        size = widen_socket_buffers(bus)
        assert size == sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        # Linux doubles the request (its bookkeeping), up to twice rmem_max (4 MiB here)
        cap = int(Path("/proc/sys/net/core/rmem_max").read_text())
        assert size >= min(2 * UDP_SOCKET_BUFFER, 2 * cap) and size > received
        assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF) > sent
    assert widen_socket_buffers(SimpleNamespace()) == 0  # SocketCAN, virtual: no socket


def _demo_result(**changes) -> dict:
    """A demo-can result as run_can_demo makes it: a good periodic run."""
    result = {"sync": "periodic", "sync_frames": 2000, "late_answers": 1,
              "lockstep_misses": 0, "max_abs_error_mm": 0.233,
              "offline_max_abs_error_mm": 0.231, "rms_error_mm": 0.058,
              "offline_rms_error_mm": 0.058, "controller_trip": None, "bridge_fault": ""}
    return result | changes


def test_a_demo_run_is_judged_against_its_bands():
    from ehydraulic_control.tools.can_demo import verdict

    ok, line = verdict(_demo_result())
    assert ok == "ok" and line == ("ok: late SYNCs 0.05 % (band ≤ 0.1 %); tracking within "
                                   "0.9 % of the offline model (band ≤ 2 %)"), line
    # at the edges: 2 late of 2000 is in, 3 is out; 1.9 % beyond offline is in
    assert verdict(_demo_result(late_answers=2))[0] == "ok"
    assert verdict(_demo_result(max_abs_error_mm=0.231 * 1.019))[0] == "ok"
    ok, line = verdict(_demo_result(late_answers=3))
    assert ok == "degraded" and line == "DEGRADED: late SYNCs 0.15 % > 0.1 %", line
    ok, line = verdict(_demo_result(rms_error_mm=0.07))
    assert ok == "degraded" and "tracking 20.7 % beyond the offline model" in line, line
    ok, line = verdict(_demo_result(controller_trip=[0.121, "tracking_error"],
                                    bridge_fault="EMCY from valve (node 1)"))
    assert line == ("DEGRADED: the controller tripped on tracking_error 0.121 s into RUN; "
                    "the bridge faulted: EMCY from valve (node 1)"), line
    ok, line = verdict(_demo_result(sync="lockstep", late_answers=500, lockstep_misses=0))
    assert ok == "ok" and "lockstep misses 0" in line
    assert verdict(_demo_result(sync="lockstep", lockstep_misses=2))[0] == "degraded"
