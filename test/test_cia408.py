"""CiA 408 / CiA 301 conformance at frame level, on python-can's virtual bus.

Every expected word, code and sequence below is written from the profile's
tables (docs/can.md, "CiA 408 as the bridge speaks it", with their sources),
never taken from the code under test: the status words R M H D, the control
words D H M R, the transitions a real amplifier accepts, the heartbeat bytes,
the identity objects. The frames are read off the bus by a second bus
object, as a CAN analyser would.
"""

from __future__ import annotations

import itertools
import struct
import time
from pathlib import Path

import can
import canopen
import pytest
import yaml
from cia408_tables import (
    HEARTBEAT_ERROR,
    NMT_PRE_OPERATIONAL,
    NMT_START,
    OPERATIONAL,
    STATUS,
    D,
    H,
    M,
    R,
)
from test_can import CONFIG, Chain, _wait

from ehydraulic_control.canopen.devices import ConfigError, load_devices

VALVE_ID, IO_ID, MASTER_ID = 1, 2, 127
RPDO1, TPDO1 = 0x200 + VALVE_ID, 0x180 + VALVE_ID


class Spy:
    """A second node on the bus that keeps every frame, as an analyser does."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[can.Message] = []

    def read(self, quiet: float = 0.05, longest: float = 5.0) -> list[can.Message]:
        """Every frame until ``quiet`` s pass without one, or ``longest`` s (a SYNC runs)."""
        end = time.monotonic() + longest
        while time.monotonic() < end and (msg := self.bus.recv(quiet)) is not None:
            self.frames.append(msg)
        return self.frames

    def close(self) -> None:
        self.bus.shutdown()


def _rpdo_words(frames) -> list[int]:
    return [struct.unpack_from("<H", m.data)[0] for m in frames if m.arbitration_id == RPDO1]


def _sdo_downloads(frames, node_id: int) -> dict[tuple[int, int], int]:
    """Expedited SDO downloads to ``node_id``: (index, sub) → value."""
    out = {}
    for m in frames:
        if m.arbitration_id == 0x600 + node_id and m.data[0] & 0xE0 == 0x20 and m.data[0] & 0x2:
            size = 4 - ((m.data[0] >> 2) & 0x3) if m.data[0] & 0x1 else 4
            index, sub = struct.unpack_from("<HB", m.data, 1)
            out[(index, sub)] = int.from_bytes(m.data[4:4 + size], "little")
    return out


def _device_file(tmp_path: Path, edit, source: str = "can_devices.yaml") -> str:
    data = yaml.safe_load((CONFIG / source).read_text())
    for name, dev in data.items():
        if name != "master":
            dev["eds"] = str(CONFIG / dev["eds"])
    edit(data)
    path = tmp_path / "devices.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.fixture
def chain():
    made: list[Chain] = []

    def make(**kw) -> Chain:
        c = Chain(control=False, **kw)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


# ------------------------------------------------------------------ start-up on the bus


def test_start_up_sequence_on_the_bus(chain):
    c = chain(sync_mode="periodic")
    spy = Spy(c.bus.channel)
    try:
        c.start()
        frames = spy.read(longest=0.3)
    finally:
        spy.close()
    ids = [m.arbitration_id for m in frames]
    nmt = [bytes(m.data) for m in frames if m.arbitration_id == 0x000]
    # NMT: each device to PRE-OPERATIONAL for its set-up, then started
    for node in (VALVE_ID, IO_ID):
        assert bytes([NMT_PRE_OPERATIONAL, node]) in nmt and bytes([NMT_START, node]) in nmt
        assert nmt.index(bytes([NMT_PRE_OPERATIONAL, node])) < nmt.index(bytes([NMT_START,
                                                                                 node]))
    # SDO set-up of the valve: consumer heartbeat for the master, SYNC period, hold set-point
    valve = _sdo_downloads(frames, VALVE_ID)
    master = c.devices.master
    assert valve[(0x1016, 1)] == MASTER_ID << 16 | master.consumer_timeout_ms
    assert valve[(0x1006, 0)] == 1000  # µs: the 1 kHz SYNC
    assert valve[(0x6314, 1)] == 0 and valve[(0x6042, 0)] == 1 and valve[(0x6043, 0)] == 1
    # the analogue inputs' TPDO2 (0x280 + id) on, the digital inputs' TPDO1 off
    io = _sdo_downloads(frames, IO_ID)
    assert io[(0x1800, 1)] & 0x80000000 and io[(0x1801, 1)] == 0x282
    # every device watches the bridge and the SYNC, not the valve only
    assert io[(0x1016, 1)] == valve[(0x1016, 1)] and io[(0x1006, 0)] == 1000
    # the bridge's heartbeat: OPERATIONAL on 0x700 + its node id
    beats = [bytes(m.data) for m in frames if m.arbitration_id == 0x700 + MASTER_ID]
    assert beats and set(beats) == {bytes([OPERATIONAL])}
    # one control word per step, each sent only once the status word confirmed the last
    first_rpdo = ids.index(RPDO1)
    assert first_rpdo > max(i for i, m in enumerate(frames) if m.arbitration_id == 0x000)
    words, statuses, changes = [], [], []
    for m in frames:
        if m.arbitration_id == RPDO1:
            word = struct.unpack_from("<H", m.data)[0]
            if not words or word != words[-1]:
                changes.append((word, statuses[-1] if statuses else None))
            words.append(word)
        elif m.arbitration_id == TPDO1:
            statuses.append(struct.unpack_from("<H", m.data)[0] & 0xF)
    assert changes == [(D, None), (D | H, STATUS["DISABLED"]),
                       (D | H | M, STATUS["HOLD"])]
    assert statuses[-1] == STATUS["DEVICE_MODE_ACTIVE"]
    # a SYNC between every two words: one word per SYNC period
    rpdo_or_sync = [m.arbitration_id for m in frames if m.arbitration_id in (RPDO1, 0x080)]
    first_words = [i for i, cid in enumerate(rpdo_or_sync) if cid == RPDO1][:3]
    assert all(0x080 in rpdo_or_sync[a:b] for a, b in itertools.pairwise(first_words))


def test_lockstep_writes_no_sync_period(chain):
    """A lockstep SYNC has no period: 0x1006 = 0, the valve does not watch it."""
    c = chain(sync_mode="lockstep")
    spy = Spy(c.bus.channel)
    try:
        c.start()
        assert _sdo_downloads(spy.read(longest=0.3), VALVE_ID)[(0x1006, 0)] == 0
    finally:
        spy.close()


# ------------------------------------------------------------------ reset from each fault state


@pytest.mark.parametrize(("reaction", "fault_state", "reset_words"), [
    ("disable", "FAULT_DISABLED", [D | R, D | H, D | H | M]),
    ("hold", "FAULT_HOLD", [D | H | R, D | H | M]),
])
def test_reset_from_each_fault_state_on_the_bus(chain, tmp_path, reaction, fault_state,
                                                reset_words):
    def edit(d):
        d["valve"]["fault_reaction"] = reaction
        d["valve"]["hold_setpoint"] = 1000

    c = chain(device_file=_device_file(tmp_path, edit))
    c.start()
    c.virtual.emcy(0x5030)
    assert _wait(lambda: c.bridge.valve_state == fault_state and bool(c.bridge.fault))
    assert c.virtual.valve_sm.state == fault_state
    expected_spool = 1000 * c.devices.valve.rated_current / 16384 if reaction == "hold" else 0.0
    assert c.virtual.command == pytest.approx(expected_spool)  # 0x6314 in FAULT_HOLD
    spy = Spy(c.bus.channel)
    try:
        ok, message = c.bridge.reset()
        assert ok, message
        assert c.bridge.wait_sequence(3.0) and not c.bridge.fault, c.bridge.last_sequence
        words = _rpdo_words(spy.read(longest=0.3))
    finally:
        spy.close()
    changes = [w for k, w in enumerate(words) if k == 0 or w != words[k - 1]]
    assert changes == reset_words
    assert c.virtual.valve_sm.state == "DEVICE_MODE_ACTIVE" and c.virtual.valve_sm.fault_code == 0


def test_r_alone_does_not_reset_a_device(chain):
    """What the old bridge sent: R alone, then a burst, in one SYNC period."""
    c = chain()
    c.start()
    c.virtual.emcy(0x5030)
    assert _wait(lambda: c.virtual.valve_sm.state == "FAULT_DISABLED")
    for word in (R, D, D | H, D | H | M):
        c.bridge._send(0, word)
    syncs = c.virtual.counters["sync"]
    assert _wait(lambda: c.virtual.counters["sync"] > syncs + 5)
    assert c.virtual.valve_sm.state == "FAULT_DISABLED"


# ------------------------------------------------------------------ master loss


def _kill(bridge) -> None:
    """The bridge's process dies: no heartbeat, no SYNC, no last DISABLED."""
    bridge._stop_heartbeat()
    bridge.running = False
    bridge._sync_thread.join(1.0)
    bridge._sync_thread = None


def test_master_loss_sends_the_valve_to_its_fault_reaction(chain):
    c = chain()
    c.start()
    for _ in range(20):
        c.bridge.command(2e-3)
        time.sleep(0.002)
    assert c.virtual.command > 0.0
    # CiA 301: a consumer watches from the first heartbeat it hears
    assert _wait(lambda: c.virtual._master_heard is not None)
    spy = Spy(c.bus.channel)
    try:
        _kill(c.bridge)
        killed = time.monotonic()
        consumer = c.devices.master.consumer_timeout_ms * 1e-3
        assert _wait(lambda: c.virtual.valve_sm.state == "FAULT_DISABLED", consumer + 3.0)
        reacted = time.monotonic() - killed
        frames = spy.read()
    finally:
        spy.close()
    assert c.virtual.command == 0.0  # the fail-safe null
    assert reacted >= consumer - c.devices.master.heartbeat_ms * 1e-3  # not before its time
    emcy = [m for m in frames if m.arbitration_id == 0x080 + VALVE_ID]
    assert emcy and struct.unpack_from("<H", emcy[0].data)[0] == HEARTBEAT_ERROR
    assert c.virtual.master_loss.startswith(f"heartbeat of the master (node {MASTER_ID}) lost")


def test_a_lost_sync_sends_the_valve_to_its_fault_reaction(chain):
    c = chain()
    c.virtual.sync_loss_periods = 50.0  # 50 ms at 1 kHz
    c.start()
    c.bridge.command(2e-3)
    c.bridge.running = False  # the SYNC stops; the heartbeat goes on
    assert _wait(lambda: c.virtual.valve_sm.state == "FAULT_DISABLED", 3.0)
    assert c.virtual.master_loss.startswith("SYNC lost: FAULT_DISABLED after")


def test_an_orderly_stop_leaves_the_valve_disabled_not_faulted(chain):
    c = chain()
    c.start()
    c.bridge.stop()
    c.bridge.close()  # the heartbeat ends too
    time.sleep(c.devices.master.consumer_timeout_ms * 1e-3 + 0.3)
    assert c.virtual.valve_sm.state == "DISABLED" and not c.virtual.master_loss


# ------------------------------------------------------------------ device reset mid-run


def test_a_device_reset_mid_run_latches_and_a_set_up_restores_it(chain):
    c = chain()
    c.start()
    c.virtual.reset_device("valve")
    assert _wait(lambda: "was reset or left OPERATIONAL" in c.bridge.fault)
    assert c.bridge.fault == ("valve (node 1) was reset or left OPERATIONAL: heartbeat says "
                              "boot-up (0x00)")
    assert not c.bridge.reset()[0]  # its PDOs are gone: a set-up is needed
    n = c.bridge.counters.samples
    time.sleep(0.05)
    assert c.bridge.counters.samples == n  # nothing passed on meanwhile
    c.bridge.stop()  # deactivate, activate: the set-up again
    c.start()
    assert not c.bridge.fault and c.virtual.valve_sm.state == "DEVICE_MODE_ACTIVE"
    assert c.bridge.command(1e-3) and _wait(lambda: c.virtual.command > 0.0)
    n = c.bridge.counters.samples
    assert _wait(lambda: c.bridge.counters.samples > n + 20)


# ------------------------------------------------------------------ identity


@pytest.mark.parametrize(("key", "value", "words"), [
    ("vendor_id", 0x12345678, "vendor id 0x00000e4c, the device file expects 0x12345678"),
    ("product_code", 0x409, "product code 0x00000408, the device file expects 0x00000409"),
    ("device_type", 0x00000196, "device type 0x00000198, the device file expects 0x00000196"),
])
def test_a_wrong_identity_fails_naming_the_node(chain, tmp_path, key, value, words):
    c = chain(device_file=_device_file(tmp_path, lambda d: d["valve"].__setitem__(
        "identity", {key: value})))
    with pytest.raises(ConfigError) as info:
        c.bridge.identify()
    assert str(info.value) == f"valve (node 1) is not the device of the device file: {words}"


def test_the_right_identity_passes_and_a_silent_node_is_named(chain, tmp_path):
    c = chain()
    c.bridge.identify()  # the EDS defaults, as the simulated devices report them
    c2 = chain(device_file=_device_file(tmp_path, lambda d: d["io"].__setitem__(
        "identity", {"device_type": 0x00040191})))
    c2.bridge.identify()
    c2.virtual.network.nodes.pop(IO_ID).remove_network()  # the io module is unplugged
    with pytest.raises(ConnectionError, match=r"^io \(node 2\) identity not read: "):
        c2.bridge.identify(sdo_timeout=0.05)


# ------------------------------------------------------------------ live ranges


@pytest.mark.parametrize("channel", ["piston", "p_b", "p_t"])
def test_each_sensors_broken_line_is_flagged(chain, channel):
    c = chain()
    c.start()
    c.virtual.cable_break = {channel}
    assert _wait(lambda: bool(c.samples) and bool(c.samples[-1].problems))
    last = c.samples[-1]
    values = {"piston": last.x_p, "p_b": last.p_b, "p_t": last.p_t}
    assert last.problems == (f"{channel}: cable break (raw -8192 outside the live range "
                             f"-819..32767)",)
    assert values.pop(channel) != values.get(channel)  # NaN
    assert all(v == v for v in values.values())


# ------------------------------------------------------------------ the device files


def test_device_file_errors_name_the_entry(tmp_path):
    cases = [
        (lambda d: d["valve"].pop("setpoint_meaning"), "valve.setpoint_meaning: missing"),
        (lambda d: d["valve"].__setitem__("fault_reaction", "stop"),
         "valve.fault_reaction: 'stop' must be one of disable, hold"),
        (lambda d: d["valve"].__setitem__("full_scale", 0),
         "valve.full_scale: 0 must be an integer in 1..32767"),
        (lambda d: d["master"].__setitem__("node_id", 1),
         "master.node_id: 1 is a device's node id too"),
        (lambda d: d["master"].__setitem__("consumer_timeout_ms", 100),
         "master.consumer_timeout_ms: 100 must exceed heartbeat_ms 100"),
        (lambda d: d["io"]["channels"]["p_b"].__setitem__("live", [5, 1]),
         "io.channels.p_b.live: [5, 1] must be [low, high] raw counts"),
        (lambda d: d["io"]["channels"]["p_b"].__setitem__("live", [0, 40000]),
         "io.channels.p_b.live: [0, 40000] must be [low, high] raw counts"),
        (lambda d: d["valve"].__setitem__("identity", {"vendor_id": -1}),
         "valve.identity.vendor_id: -1 must be an integer"),
    ]
    for k, (edit, words) in enumerate(cases):
        folder = tmp_path / str(k)
        folder.mkdir()
        with pytest.raises(ConfigError) as info:
            load_devices(_device_file(folder, edit))
        assert str(info.value).startswith(words), (words, str(info.value))


def test_full_scale_stated_is_used_without_reading(tmp_path):
    devices = load_devices(_device_file(tmp_path, lambda d: d["valve"].__setitem__(
        "full_scale", 10000)))
    assert devices.valve.full_scale == 10000
    assert load_devices(CONFIG / "can_devices.yaml").valve.full_scale is None  # read


def test_full_scale_is_read_from_the_valve(chain):
    c = chain()
    c.virtual.valve.sdo[0x6311][1].raw = 8192  # this amplifier's 100 %
    c.start()
    assert c.bridge.full_scale == 8192
    c.bridge.command(c.devices.valve.rated_current / 2)
    assert _wait(lambda: c.virtual.setpoint == 4096)


EDS_FILES = sorted(CONFIG.glob("*.eds"))


def _sections(path: Path) -> dict[str, list[int]]:
    import configparser

    eds = configparser.RawConfigParser()
    eds.optionxform = str
    eds.read(path)
    return {name: [int(eds[name][str(k)], 0) for k in
                   range(1, int(eds[name]["SupportedObjects"]) + 1)]
            for name in ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects")}


@pytest.mark.parametrize("path", EDS_FILES, ids=lambda p: p.name)
def test_eds_sections_are_cia306(path):
    """CiA 306: 0x1000, 0x1001, 0x1018 mandatory; 0x2000-0x5FFF manufacturer; the rest
    (0x1xxx communication, 0x6000-0x9FFF device profile) optional."""
    sections = _sections(path)
    assert sections["MandatoryObjects"] == [0x1000, 0x1001, 0x1018]
    assert all(0x2000 <= i <= 0x5FFF for i in sections["ManufacturerObjects"])
    assert not any(0x2000 <= i <= 0x5FFF for i in sections["OptionalObjects"])
    od = canopen.import_od(str(path), 1)
    assert sorted(od.keys()) == sorted(itertools.chain(*sections.values()))
    assert [od[0x1018][sub].name for sub in range(1, 5)] == \
        ["Vendor-ID", "Product code", "Revision number", "Serial number"]


@pytest.mark.parametrize("path", EDS_FILES, ids=lambda p: p.name)
def test_eds_round_trips_through_canopens_export(path, tmp_path):
    out = tmp_path / path.name
    od = canopen.import_od(str(path), 1)
    canopen.export_od(od, str(out), doc_type="eds")
    again = canopen.import_od(str(out), 1)

    def objects(d):
        rows = {}
        for index in d:
            entry = d[index]
            subs = entry.subindices.values() if hasattr(entry, "subindices") else [entry]
            for v in subs:
                rows[(index, v.subindex)] = (v.name, v.data_type, v.access_type, v.default,
                                             bool(v.pdo_mappable))
        return rows

    assert objects(again) == objects(od)
    assert _sections(out) == _sections(path)  # canopen sorts the sections as we do
    for key in ("vendor_number", "product_number", "revision_number"):
        assert getattr(again.device_information, key) == getattr(od.device_information, key)
