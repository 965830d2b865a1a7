"""The CAN bridge's command screening, watchdogs and valve states, decided without a bus.

The bridge's clock is a variable and its RPDO sender a list: every
decision (clamp, nothing sent unless ACTIVE, command timeout → HOLD,
heartbeat loss, a heartbeat that is not OPERATIONAL, EMCY, a fault status
word, the start and reset sequences and their timeouts) is checked frame by
frame at exact times. Status words and control words here are written from
the CiA 408 tables (docs/can.md), not taken from the code under test. The
same paths over a real (virtual) bus are in test_can.py and test_cia408.py.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest
from cia408_tables import STATUS, D, H, M, R

from ehydraulic_control.canopen.devices import load_devices
from ehydraulic_control.canopen.master import BusSettings, CanBridge

CONFIG = Path(__file__).resolve().parent.parent / "config"
DEVICES = load_devices(CONFIG / "can_devices.yaml")
RATED = DEVICES.valve.rated_current
TIMEOUT = 0.05  # command timeout [s]
STATE_TIMEOUT = 0.2  # [s]
INIT, DISABLED, HOLD, ACTIVE = (STATUS[s] for s in ("INIT", "DISABLED", "HOLD",
                                                     "DEVICE_MODE_ACTIVE"))
FAULT_DISABLED, FAULT_HOLD, FAULT_REACTION = (STATUS[s] for s in ("FAULT_DISABLED",
                                                                  "FAULT_HOLD",
                                                                  "FAULT_REACTION"))
VALVE = f"valve (node {DEVICES.valve.node_id})"


class Bridge:
    """A running bridge whose clock is ``now`` and whose frames land in ``sent``."""

    def __init__(self, active: bool = True) -> None:
        self.now = 0.0  # the clock starts at 0: every limit below is hit exactly
        self.sent: list[tuple[int, int]] = []
        self.b = CanBridge(DEVICES, BusSettings(interface="virtual", channel="unused",
                                                command_timeout_s=TIMEOUT,
                                                state_timeout_s=STATE_TIMEOUT),
                           on_sample=lambda s: None, clock=lambda: self.now)
        self.b._transmit = lambda setpoint, word: self.sent.append((setpoint, word))
        self.b.running = True
        self.b.last_command_time = self.now
        self.b.heartbeat = {d.name: self.now for d in DEVICES.all}
        for d in DEVICES.all:
            self.b._on_heartbeat(d.name, b"\x05")
        if active:  # as after a start whose sequence ended
            self.b.active = True
            self.status(ACTIVE)
            self.b.control_word = D | H | M

    def advance(self, dt: float) -> None:
        """Time passes; every device keeps its OPERATIONAL heartbeat."""
        self.now += dt
        for d in DEVICES.all:
            self.b._on_heartbeat(d.name, b"\x05")

    def status(self, word: int, actual: int = 0) -> None:
        """The valve's status TPDO arrives."""
        self.b._on_valve_pdo(_Pdo(word, actual))

    def confirm(self, word: int) -> None:
        """Two status TPDOs: the first after a new control word may be the SYNC's before
        the word was applied, so the bridge takes a step on the second."""
        self.status(word)
        self.status(word)

    def last(self) -> tuple[int, int]:
        return self.sent[-1]


@pytest.fixture
def br() -> Bridge:
    return Bridge()


class _Pdo:
    def __init__(self, word: int, actual: int, before: tuple[int, ...] = ()) -> None:
        """The valve's status TPDO; ``before``: indices mapped ahead of the actual value."""
        self.word = SimpleNamespace(index=0x6041, raw=word)
        self.map = [self.word, *(SimpleNamespace(index=i, raw=12345) for i in before),
                    SimpleNamespace(index=0x6301, raw=actual)]

    def __getitem__(self, index: int):
        assert index == 0x6041
        return self.word


# ------------------------------------------------------------------ commands


def test_command_scales_clamps_and_counts(br):
    b = br.b
    assert b.command(RATED / 2)
    assert br.last() == (8192, D | H | M) and b.counters.commands == 1
    assert b.counters.clamped == 0
    for value, counts in ((5.0, 16384), (-5.0, -16384), (math.nan, 0), (math.inf, 0),
                          (-math.inf, 0)):
        assert b.command(value)
        assert br.last() == (counts, D | H | M), value
    assert b.counters.clamped == 5 and b.counters.commands == 6
    assert b.command(-RATED)
    assert br.last() == (-16384, D | H | M) and b.counters.clamped == 5


def test_command_uses_the_valves_reference_value(br):
    """0x6311.1 = 10000 counts at 100 %: the set-point and the spool feedback use it."""
    br.b.full_scale = 10000
    assert br.b.command(RATED / 4) and br.last() == (2500, D | H | M)
    assert br.b.command(2 * RATED) and br.last() == (10000, D | H | M)
    br.status(ACTIVE, actual=-5000)
    assert br.b.spool_actual == -RATED / 2


def test_no_command_while_stopped(br):
    br.b.running = False
    assert not br.b.command(RATED / 2)
    assert br.sent == [] and br.b.counters.commands == 0
    assert br.b.check() == []


def test_no_command_until_the_valve_is_active():
    """During the start sequence the words are the sequence's: commands send nothing."""
    br = Bridge(active=False)
    br.b._start_sequence()
    assert br.sent == [(0, D)]
    assert not br.b.command(RATED / 2) and br.sent == [(0, D)]
    br.advance(1.0)
    assert all("no command" not in e for e in br.b.check())  # no timeout before ACTIVE


def test_command_timeout_sends_zero_and_hold_once(br):
    b = br.b
    b.command(RATED / 4)
    br.advance(TIMEOUT)
    assert b.check() == [] and br.last() == (4096, D | H | M)  # on the limit: fine
    br.advance(1e-6)
    events = b.check()
    assert events == ["no command for 50 ms: set-point 0, valve HOLD"]
    assert br.last() == (0, D | H) and b.timed_out and b.counters.command_timeouts == 1
    br.status(ACTIVE)  # sent before the valve saw the HOLD word: no trip
    br.status(HOLD)
    assert not b.fault
    n = len(br.sent)
    br.advance(1.0)
    assert b.check() == [] and len(br.sent) == n  # once, not every check
    br.status(HOLD)
    assert not b.fault  # HOLD is what was asked
    assert b.command(RATED / 4) and not b.timed_out
    assert br.last() == (4096, D | H | M) and b.last_command_time == br.now
    br.status(HOLD)  # the word is applied at the next SYNC: still HOLD, no trip
    assert not b.fault
    br.status(ACTIVE)
    br.advance(2 * TIMEOUT)
    assert b.check() and b.counters.command_timeouts == 2 and not b.fault


def test_a_hold_read_late_after_the_next_command_is_no_trip(br):
    """A loaded bridge: a command timeout sends HOLD, the next command ACTIVE before the
    valve's statuses of the SYNCs in between are read; two old ACTIVE ones confirm the
    new ACTIVE word, then the HOLD the valve applied at the SYNC before it arrives. That
    is the valve following the words in order (a fresh-clone run latched "left
    DEVICE_MODE_ACTIVE by itself" here); it must still reach ACTIVE in time."""
    b = br.b
    b.command(RATED / 4)
    br.advance(TIMEOUT + 1e-3)
    assert b.check() == ["no command for 50 ms: set-point 0, valve HOLD"]
    assert b.command(RATED / 4) and br.last() == (4096, D | H | M)
    br.confirm(ACTIVE)  # read late: from the SYNCs before the HOLD word was applied
    br.status(HOLD)  # the HOLD word, applied before the ACTIVE word came
    assert not b.fault, b.fault
    br.advance(STATE_TIMEOUT / 2)
    br.status(ACTIVE)  # the ACTIVE word applied: confirmed
    br.advance(STATE_TIMEOUT)
    assert b.command(RATED / 4)
    assert b.check() == [] and not b.fault


def test_a_hold_that_stays_after_the_late_read_trips_in_time(br):
    """The same late HOLD, but the valve never comes back to ACTIVE: tripped, named, once
    the state timeout has passed since the ACTIVE word."""
    b = br.b
    b.command(RATED / 4)
    br.advance(TIMEOUT + 1e-3)
    b.check()
    assert b.command(RATED / 4)
    br.confirm(ACTIVE)
    br.status(HOLD)
    assert not b.fault
    br.advance(STATE_TIMEOUT + 1e-3)
    b.command(RATED / 4)
    br.status(HOLD)
    events = b.check()
    assert b.fault.startswith(f"{VALVE} did not reach DEVICE_MODE_ACTIVE within 200 ms"), \
        (b.fault, events)
    assert br.last()[0] == 0


def test_a_valve_that_leaves_active_with_no_word_owed_trips_at_once(br):
    """HOLD reported when nothing asked for it and no earlier word's state is owed."""
    b = br.b
    b.command(RATED / 4)
    br.status(HOLD)
    assert b.fault == (f"{VALVE} left DEVICE_MODE_ACTIVE by itself: status word "
                       f"{HOLD:#06x} (HOLD)"), b.fault


def test_a_valve_that_stays_in_hold_after_a_command_trips(br):
    b = br.b
    br.advance(TIMEOUT + 1e-3)
    b.check()
    br.status(HOLD)
    assert b.command(RATED / 4)
    br.advance(STATE_TIMEOUT)
    br.status(HOLD)
    b.command(RATED / 4)
    assert b.check() == [] and not b.fault  # on the limit
    br.advance(1e-3)
    b.command(RATED / 4)
    assert b.check() == [f"{VALVE} did not reach DEVICE_MODE_ACTIVE within 200 ms (status "
                         f"word 0x000b: HOLD)"]
    assert br.last() == (0, D)


# ------------------------------------------------------------------ heartbeats, EMCY


@pytest.mark.parametrize("device", ["valve", "io"])
def test_heartbeat_loss_latches_zero_and_names_the_device(br, device):
    b = br.b
    timeout = getattr(DEVICES, device).heartbeat_timeout_s
    node = getattr(DEVICES, device).node_id
    others = [d.name for d in DEVICES.all if d.name != device]
    br.now += timeout
    for name in others:
        b._on_heartbeat(name, b"\x05")
    b.command(RATED / 4)
    assert b.check() == [] and not b.fault  # exactly the timeout: not yet
    br.now += 1e-3
    for name in others:
        b._on_heartbeat(name, b"\x05")
    b.command(RATED / 4)
    events = b.check()
    assert len(events) == 1 and events[0] == b.fault
    assert b.fault.startswith(f"heartbeat of {device} (node {node}) lost: no OPERATIONAL "
                              f"one for")
    assert br.last() == (0, D) and b.counters.heartbeat_losses == 1
    n = len(br.sent)
    assert not b.command(RATED / 4) and len(br.sent) == n  # the trip's zero stands
    assert b.counters.commands == 2  # the one refused while faulted is not counted
    br.now += 1.0  # everything silent now: the first cause stays, counted once
    first = b.fault
    assert b.check() == [] and b.fault == first and b.counters.heartbeat_losses == 1
    assert b.counters.command_timeouts == 0  # no HOLD over a latched fault


def test_a_pre_operational_heartbeat_is_no_sign_of_life(br):
    """Only OPERATIONAL heartbeats keep a device alive (CiA 301 byte 0x05)."""
    b = br.b
    del b.nmt_state["io"]  # as at start: nothing heard yet
    for _ in range(10):
        br.now += 0.1
        b._on_heartbeat("valve", b"\x05")
        b._on_heartbeat("io", b"\x7f")  # pre-operational: before it was ever operational
    assert not b.fault.startswith("io (node 2) was reset")  # in flight from before
    assert b.fault.startswith("heartbeat of io (node 2) lost") or b.check()
    assert "its last said pre-operational" in b.fault


@pytest.mark.parametrize(("byte", "name"), [(0x00, "boot-up"), (0x7F, "pre-operational"),
                                            (0x04, "stopped"), (0x85, "operational")])
def test_a_device_that_leaves_operational_trips_and_needs_a_set_up(br, byte, name):
    b = br.b
    br.now += 0.1
    b._on_heartbeat("io", bytes([byte]))
    if byte == 0x85:  # bit 7 is the toggle bit of node guarding: still OPERATIONAL
        assert not b.fault and b.heartbeat["io"] == br.now
        return
    assert b.fault == (f"io (node 2) was reset or left OPERATIONAL: heartbeat says {name} "
                       f"({byte:#04x})")
    assert br.last() == (0, D) and b.needs_setup == "io"
    assert b.reset() == (False, "io (node 2) was reset and lost its set-up: deactivate and "
                                "activate the bridge to set it up again")


def test_a_boot_up_after_the_start_is_a_reset_even_before_operational(br):
    del br.b.nmt_state["valve"]  # as at start: nothing heard yet
    br.b._on_heartbeat("valve", b"\x00")
    assert br.b.fault.startswith("valve (node 1) was reset or left OPERATIONAL: heartbeat "
                                 "says boot-up (0x00)") and br.b.needs_setup == "valve"
    stopped = Bridge()
    stopped.b.running = False
    stopped.b._on_heartbeat("valve", b"\x00")
    assert not stopped.b.fault and stopped.sent == []


def test_trip_keeps_the_first_cause_and_zeroes_only_a_running_valve(br):
    b = br.b
    b._trip("first")
    assert b.fault == "first" and br.last() == (0, D)
    b._trip("second")
    assert b.fault == "first" and len(br.sent) == 2
    stopped = Bridge()
    stopped.b.running = False
    stopped.b._trip("cause")
    assert stopped.b.fault == "cause" and stopped.sent == []
    assert stopped.b.control_word == D | H | M  # nothing sent, nothing kept as sent


def test_emcy_trips_unless_it_is_an_error_reset(br):
    b = br.b
    b._on_emcy("io", SimpleNamespace(code=0, register=0))
    assert not b.fault and b.counters.emcy == 1 and br.sent == []
    b._on_emcy("valve", SimpleNamespace(code=0x5030, register=0x81))
    assert b.fault == f"EMCY from {VALVE}: code 0x5030, register 0x81"
    # the valve is in its own fault reaction: set-point 0, H kept (FAULT_HOLD stays)
    assert br.last() == (0, D | H) and b.counters.emcy == 2
    other = Bridge()
    other.b._on_emcy("io", SimpleNamespace(code=0x5030, register=0x81))
    assert other.last() == (0, D)


# ------------------------------------------------------------------ status words


@pytest.mark.parametrize(("word", "state"), [(FAULT_DISABLED, "FAULT_DISABLED"),
                                             (FAULT_HOLD, "FAULT_HOLD"),
                                             (FAULT_REACTION, "FAULT_REACTION"),
                                             (0xFF00 | FAULT_HOLD, "FAULT_HOLD")])
def test_a_fault_status_word_trips(br, word, state):
    br.status(word)
    assert br.b.valve_state == state
    assert br.b.fault == f"{VALVE} reports {state} (status word {word:#06x})"
    assert br.last() == (0, D | H)


def test_ready_is_no_fault(br):
    """Bit 3 is Ready: ACTIVE (0xF), HOLD asked for, the high byte set: no trip."""
    for word in (ACTIVE, 0x7F00 | ACTIVE):
        br.status(word, actual=-8192)
        assert br.b.valve_state == "DEVICE_MODE_ACTIVE" and not br.b.fault
    assert br.b.spool_actual == -RATED / 2


@pytest.mark.parametrize(("word", "state"), [(DISABLED, "DISABLED"), (INIT, "INIT"),
                                             (HOLD, "HOLD"), (0x0, "UNKNOWN (0x0)")])
def test_a_valve_that_leaves_active_by_itself_trips(br, word, state):
    br.status(word)
    assert br.b.fault == (f"{VALVE} left DEVICE_MODE_ACTIVE by itself: status word "
                          f"{word:#06x} ({state})")
    assert br.last() == (0, D)


def test_the_spool_feedback_is_found_by_its_index(br):
    br.b._on_valve_pdo(_Pdo(ACTIVE, 4096, before=(0x6402, 0x6100)))
    assert br.b.spool_actual == RATED / 4


# ------------------------------------------------------------------ start and reset


def test_start_takes_one_confirmed_step_per_status():
    br = Bridge(active=False)
    b = br.b
    b._start_sequence()
    assert br.sent == [(0, D)]
    br.status(INIT)  # initialising: wait
    assert br.sent == [(0, D)] and not b.active
    br.status(DISABLED)
    assert br.sent == [(0, D), (0, D | H)]
    br.status(DISABLED)  # the word is applied at the next SYNC: no second word
    assert len(br.sent) == 2
    br.status(HOLD)
    assert br.sent[-1] == (0, D | H | M) and not b.active
    br.status(HOLD)
    assert len(br.sent) == 3 and not b.active
    br.status(ACTIVE)
    assert b.active and not b.fault and b.last_sequence == "valve ACTIVE"
    assert len(br.sent) == 3


def test_start_from_hold_or_active_skips_what_is_done():
    br = Bridge(active=False)
    br.b._start_sequence()
    br.status(DISABLED)  # the status of the SYNC before D: not yet an answer
    assert br.sent == [(0, D)]
    br.status(HOLD)
    assert br.sent == [(0, D), (0, D | H | M)]
    again = Bridge(active=False)
    again.b._start_sequence()
    again.confirm(ACTIVE)
    assert again.b.active and again.sent == [(0, D)]


def test_start_times_out_naming_the_state_it_waits_for():
    br = Bridge(active=False)
    b = br.b
    b._start_sequence()
    br.confirm(DISABLED)
    br.advance(STATE_TIMEOUT)
    br.status(DISABLED)
    assert b.check() == [] and not b.fault
    br.advance(1e-3)
    events = b.check()
    assert events == [f"{VALVE} did not reach HOLD within 200 ms (start; status word "
                      f"0x0009: DISABLED)"] and b.fault == events[0]
    assert br.last() == (0, D) and not b.active
    assert b.last_sequence.startswith("start failed: ")
    br.status(HOLD)  # too late: the sequence is over, nothing more is sent
    assert br.last() == (0, D) and not b.active


def test_start_without_any_status_times_out():
    br = Bridge(active=False)
    br.b._start_sequence()
    br.advance(STATE_TIMEOUT + 1e-3)
    assert br.b.check()[0].startswith(f"{VALVE} did not reach a known state within 200 ms")


def test_start_with_a_faulted_valve_asks_for_a_reset():
    br = Bridge(active=False)
    br.b._start_sequence()
    br.status(FAULT_DISABLED)
    assert br.b.fault == f"{VALVE} reports FAULT_DISABLED (status word 0x0001): reset it"
    assert not br.b.active and br.last() == (0, D | H)


@pytest.mark.parametrize(("fault_word", "words", "states"), [
    (FAULT_DISABLED, [D | R, D | H, D | H | M], [DISABLED, HOLD, ACTIVE]),
    (FAULT_HOLD, [D | H | R, D | H | M], [HOLD, ACTIVE]),
])
def test_reset_from_each_fault_state(br, fault_word, words, states):
    b = br.b
    br.status(fault_word)
    assert b.fault
    cause = b.fault
    br.sent.clear()
    ok, message = b.reset()
    assert ok and message.startswith(b.valve_state + " → ")
    assert message.endswith("DEVICE_MODE_ACTIVE")
    for k, (word, state) in enumerate(zip(words, states, strict=True)):
        assert br.sent[-1] == (0, word) and len(br.sent) == k + 1
        br.status(fault_word if k == 0 else states[k - 1])  # the old status: no step
        assert len(br.sent) == k + 1 and b.fault == cause  # latched until ACTIVE
        assert not b.command(RATED / 2) and len(br.sent) == k + 1
        br.status(state)
    assert not b.fault and b.active and b.last_sequence == f"cleared: {cause}"
    assert b.wait_sequence(0.0)
    assert b.command(RATED / 4) and br.last() == (4096, D | H | M)


def test_reset_times_out_and_keeps_the_fault(br):
    b = br.b
    br.status(FAULT_DISABLED)
    cause = b.fault
    assert b.reset()[0]
    br.advance(STATE_TIMEOUT + 1e-3)
    br.status(FAULT_DISABLED)  # R refused, say: the device stays
    events = b.check()
    assert events and events[0].startswith(f"{VALVE} did not reach DISABLED within 200 ms "
                                           f"(reset; status word 0x0001: FAULT_DISABLED)")
    assert b.fault == cause and not b.active  # the first cause stays latched
    assert b.last_sequence.startswith("reset failed: ") and b.wait_sequence(0.0)
    assert b.reset()[0]  # and may be tried again


def test_reset_needs_a_fault_and_live_devices(br):
    b = br.b
    assert b.reset() == (False, "no fault to reset")
    b._trip("heartbeat of io lost")
    br.status(DISABLED)
    br.now += DEVICES.io.heartbeat_timeout_s + 1e-3
    b._on_heartbeat("valve", b"\x05")
    ok, message = b.reset()
    assert not ok and message == f"io (node {DEVICES.io.node_id}) is still silent"
    assert b.fault == "heartbeat of io lost"
    b._on_heartbeat("io", b"\x05")
    br.sent.clear()
    assert b.reset() == (True, "DISABLED → HOLD → DEVICE_MODE_ACTIVE")
    assert br.sent == [(0, D | H)] and b.fault == "heartbeat of io lost"
    assert b.reset() == (False, "a reset is in progress")


def test_reset_refuses_while_the_status_still_says_active(br):
    br.b._trip("io said so")  # the D word is on its way; the last status said ACTIVE
    assert br.b.reset() == (False, f"{VALVE} still reports DEVICE_MODE_ACTIVE: try again")


def test_reset_waits_for_a_fault_reaction_to_end(br):
    br.status(FAULT_REACTION)
    ok, message = br.b.reset()
    assert not ok and message == (f"{VALVE}: no control word leaves FAULT_REACTION: wait for "
                                  f"the device")


def test_reset_with_a_device_exactly_at_its_timeout_is_allowed(br):
    b = br.b
    b._trip("x")
    br.status(DISABLED)
    br.now += min(d.heartbeat_timeout_s for d in DEVICES.all)
    for d in DEVICES.all:
        if d.heartbeat_timeout_s > min(x.heartbeat_timeout_s for x in DEVICES.all):
            b._on_heartbeat(d.name, b"\x05")
    assert b.reset()[0]


def test_a_device_silent_since_long_ago_blocks_the_reset(br):
    b = br.b
    b._trip("x")
    br.status(DISABLED)
    br.now = 10.0
    for d in DEVICES.all:
        b._on_heartbeat(d.name, b"\x05")
    b.heartbeat["io"] = 1.0  # silent for 9 s
    assert b.reset() == (False, f"io (node {DEVICES.io.node_id}) is still silent")


def test_a_command_without_a_stamp_answers_the_latest_sample(br):
    b = br.b
    b.counters.samples = 5
    assert b.command(RATED / 4)
    assert b._answered == 5 and b._answer.is_set()


def test_heartbeat_records_the_clock(br):
    br.now = 123.5
    br.b._on_heartbeat("io", b"\x05")
    assert br.b.heartbeat["io"] == 123.5


def test_bus_settings_refuse_a_bad_state_timeout():
    with pytest.raises(ValueError, match=r"state_timeout_s = 0\.0 s must be positive"):
        BusSettings(state_timeout_s=0.0)
    assert replace(BusSettings(), state_timeout_s=1.0).state_timeout_s == 1.0


# ------------------------------------------------------------------ edges the mutants found


def test_heartbeat_counts_and_a_malformed_one():
    br = Bridge()
    b = br.b
    n = b.counters.not_operational
    seen = b.heartbeat["io"]
    br.now += 0.1
    b._on_heartbeat("io", b"")  # no state byte
    assert b.counters.not_operational == n + 1 and b.heartbeat["io"] == seen
    assert not b.fault and b.nmt_state["io"] == 0x05  # not a state change either
    b._on_heartbeat("io", b"\x7f")
    assert b.counters.not_operational == n + 2 and b.fault  # after OPERATIONAL: a trip


def test_states_other_than_operational_before_it_do_not_trip():
    """Stopped, then pre-operational, before the device was ever OPERATIONAL."""
    br = Bridge()
    b = br.b
    del b.nmt_state["io"]
    b._on_heartbeat("io", b"\x04")
    b._on_heartbeat("io", b"\x7f")
    assert not b.fault and b.counters.not_operational == 2
    br.advance(0.0)
    assert not b.fault  # OPERATIONAL now; what it says next counts


def test_the_last_nmt_state_is_named_in_a_heartbeat_loss():
    br = Bridge()
    b = br.b
    br.now += 10.0
    for name in ("valve", "io"):
        b._on_heartbeat(name, b"\x05") if name == "valve" else None
    assert b.check() and b.fault.endswith("(timeout 300 ms)")  # the last said operational


def test_timeouts_count_from_their_start_not_from_zero():
    br = Bridge(active=False)
    br.advance(100.0)  # the clock far from 0
    b = br.b
    b._start_sequence()
    assert b.check() == []  # the sequence has just begun
    br.confirm(DISABLED)
    br.advance(STATE_TIMEOUT - 1e-3)  # (100.2 - 100 is not exactly 0.2 in binary)
    assert b.check() == [] and not b.fault
    br.advance(2e-3)
    assert b.check() and b.fault.startswith(f"{VALVE} did not reach HOLD")


def test_an_expected_state_is_not_checked_before_its_time(br):
    b = br.b
    br.advance(100.0)
    b.command(RATED / 4)
    br.advance(TIMEOUT + 1e-3)
    b.check()  # HOLD asked for
    assert b.check() == [] and not b.fault  # and at once: not late
    br.status(HOLD)
    assert b.command(RATED / 4)  # ACTIVE asked for
    assert b.check() == [] and not b.fault


def test_the_start_ends_with_the_command_timeout_armed():
    br = Bridge(active=False)
    b = br.b
    b._start_sequence()
    for word in (DISABLED, HOLD, ACTIVE):
        br.confirm(word)
    assert b.active and not b.timed_out
    br.advance(TIMEOUT + 1e-3)
    assert b.check() == ["no command for 50 ms: set-point 0, valve HOLD"]


def test_lockstep_turns_active_between_two_syncs():
    br = Bridge(active=False)
    b = br.b
    # the mode as a ROS parameter gives it: a string of its own, not the interned literal
    # (an `is` in place of == would take it for periodic)
    b.bus_settings = BusSettings(interface="virtual", channel="unused",
                                 sync_mode="".join(["lock", "step"]),
                                 state_timeout_s=STATE_TIMEOUT)
    b._start_sequence()
    for word in (DISABLED, HOLD, ACTIVE):  # lockstep: the first status after a word
        br.status(word)                     # answers it (every TPDO read between SYNCs)
    assert b._activating and not b.active  # the SYNC loop turns it on
    periodic = Bridge(active=False)
    periodic.b._start_sequence()
    for word in (DISABLED, HOLD, ACTIVE):
        periodic.confirm(word)
    assert periodic.b.active and not periodic.b._activating


def test_wait_sequence_tells_running_from_done():
    br = Bridge(active=False)
    assert br.b.wait_sequence(0.0)  # nothing ever started: nothing to wait for
    br.b._start_sequence()
    assert not br.b.wait_sequence(0.0)
    for word in (DISABLED, HOLD, ACTIVE):
        br.confirm(word)
    assert br.b.wait_sequence(0.0)


def test_reset_needs_a_running_bridge(br):
    br.b._trip("x")
    br.b.running = False
    assert br.b.reset() == (False, "not running: activate the bridge")


def test_a_valve_that_leaves_hold_by_itself_trips(br):
    b = br.b
    br.advance(TIMEOUT + 1e-3)
    b.check()
    br.confirm(HOLD)  # HOLD asked for and confirmed
    assert not b.fault
    br.status(DISABLED)  # an enable input dropped
    assert b.fault == f"{VALVE} left HOLD by itself: status word 0x0009 (DISABLED)"


def test_each_tpdo_read_is_counted(br):
    n = br.b._tpdos_seen
    br.status(ACTIVE)
    assert br.b._tpdos_seen == n + 1


def test_a_heartbeat_loss_names_the_last_state_heard():
    br = Bridge()
    b = br.b
    del b.nmt_state["io"]
    b._on_heartbeat("io", b"\x04")  # stopped, before it was ever OPERATIONAL: no trip
    br.now += DEVICES.io.heartbeat_timeout_s + 1e-3
    b._on_heartbeat("valve", b"\x05")
    assert b.check() and b.fault.startswith("heartbeat of io (node 2) lost")
    assert b.fault.endswith("; its last said stopped")


def test_the_state_is_the_heartbeats_first_byte(br):
    """CiA 301: one byte; a longer frame is read by its first (a device adding bytes)."""
    br.now += 0.1
    br.b._on_heartbeat("io", b"\x05\x00")
    assert not br.b.fault and br.b.heartbeat["io"] == br.now


def test_an_old_status_does_not_confirm_a_return_to_active(br):
    """The race the benchmark found: HOLD asked, then ACTIVE again, and the status of the
    SYNC before the HOLD (ACTIVE) arrives: it confirms nothing; the HOLD that follows
    is the device catching up, not a valve leaving ACTIVE by itself."""
    b = br.b
    br.advance(TIMEOUT + 1e-3)
    b.check()  # HOLD asked for
    assert b.command(RATED / 4)  # and ACTIVE again before any status came
    br.status(ACTIVE)  # the SYNC before the HOLD word: old
    br.status(HOLD)  # the HOLD word applied at a SYNC before the ACTIVE word came
    assert not b.fault
    br.status(ACTIVE)
    br.status(HOLD)  # now fresh: HOLD while ACTIVE was confirmed → a real trip
    assert b.fault == f"{VALVE} left DEVICE_MODE_ACTIVE by itself: status word 0x000b (HOLD)"


def test_a_state_the_valve_showed_is_owed_no_more(br):
    """HOLD asked and shown, then ACTIVE asked and confirmed: a HOLD after that is the
    valve leaving ACTIVE by itself, tripped at once, not the HOLD word read late (which
    it would be had no status shown HOLD before the ACTIVE word went out)."""
    b = br.b
    br.advance(TIMEOUT + 1e-3)
    b.check()  # HOLD asked for
    br.confirm(HOLD)  # and shown
    assert b.command(RATED / 4)  # ACTIVE again: nothing is owed
    br.confirm(ACTIVE)
    assert not b.fault
    br.status(HOLD)
    assert b.fault == f"{VALVE} left DEVICE_MODE_ACTIVE by itself: status word 0x000b (HOLD)"


def test_a_start_after_hold_waits_for_the_disable_to_land():
    """The valve still HOLD from before: the first status after D is the old one."""
    br = Bridge(active=False)
    br.b._start_sequence()
    br.status(HOLD)  # old
    assert br.sent == [(0, D)]  # no plan from it
    br.status(DISABLED)
    assert br.sent == [(0, D), (0, D | H)]
    # the same on a bridge that has read the valve's statuses before (a start after an
    # earlier run): the count runs from the start's D, not from the bridge's first status
    again = Bridge(active=False)
    for _ in range(5):
        again.status(HOLD)
    again.b._start_sequence()
    again.status(HOLD)  # old
    assert again.sent == [(0, D)]
    again.status(DISABLED)
    assert again.sent == [(0, D), (0, D | H)]


def test_a_refused_step_is_waited_for_not_taken():
    """Fresh statuses that are not the step's state (the valve refused, or re-initialised)
    take no step and re-plan nothing: the step times out, naming the state."""
    br = Bridge(active=False)
    b = br.b
    b._start_sequence()
    br.confirm(INIT)  # initialising: no plan yet, and no error
    assert br.sent == [(0, D)] and not b.fault
    br.confirm(DISABLED)
    assert br.sent == [(0, D), (0, D | H)]
    for word in (DISABLED, INIT, DISABLED):  # fresh, but not HOLD
        br.confirm(word)
    assert br.sent == [(0, D), (0, D | H)] and not b.active
    br.advance(STATE_TIMEOUT + 1e-3)
    assert b.check() == [f"{VALVE} did not reach HOLD within 200 ms (start; status word "
                         f"0x0009: DISABLED)"]


def test_a_valve_that_stays_active_when_hold_is_asked_times_out(br):
    b = br.b
    br.advance(TIMEOUT + 1e-3)
    b.check()  # HOLD asked for
    br.confirm(ACTIVE)  # fresh: it did not go
    assert not b.fault  # waiting, not "left HOLD by itself"
    br.advance(STATE_TIMEOUT + 1e-3)
    assert b.check() == [f"{VALVE} did not reach HOLD within 200 ms (status word 0x000f: "
                         f"DEVICE_MODE_ACTIVE)"]


def test_lockstep_counts_the_command_timeout_in_sync_periods(br):
    """Lockstep's time is the SYNCs': a wait for a stalled controller is no time for the rig,
    and SYNCs without a command are, whatever the wall clock says."""
    b = br.b
    # the mode as a parameter gives it: a string of its own, not the literal
    b.bus_settings = BusSettings(interface="virtual", channel="unused",
                                 sync_mode="".join(["lock", "step"]), sync_period_s=0.001,
                                 command_timeout_s=TIMEOUT, state_timeout_s=STATE_TIMEOUT)
    # SYNCs before this command: the count is a difference (30, fewer than the 50 of the
    # limit: a remainder 80 % 30 would not reach it either)
    b.counters.sync = 30
    b.command(RATED / 4)
    br.advance(10.0)  # ten seconds of wall time, no SYNC: no timeout
    assert b.check() == [] and not b.timed_out
    b.counters.sync += 50  # 50 ms of simulated time: on the limit
    assert b.check() == [] and not b.timed_out
    b.counters.sync += 1
    assert b.check() == ["no command for 50 ms: set-point 0, valve HOLD"]
    assert br.last() == (0, D | H) and b.timed_out
    b.command(RATED / 4)  # a command restarts the count from the SYNC it came at
    b.counters.sync += 50
    assert b.check() == [] and br.last() == (4096, D | H | M)


def test_hold_sends_zero_and_hold_once_and_a_command_returns_to_active(br):
    """The rig loop's overrun: set-point 0 and HOLD at once, confirmed like a timeout's."""
    b = br.b
    b.command(RATED / 4)
    assert b.hold() and br.last() == (0, D | H) and b.timed_out
    assert not b.hold() and len([f for f in br.sent if f == (0, D | H)]) == 1  # once
    br.confirm(HOLD)
    assert not b.fault and b._expect is None
    assert b.command(RATED / 4) and br.last() == (4096, D | H | M)
    stopped = Bridge(active=False)
    assert not stopped.b.hold() and stopped.sent == []  # not ACTIVE: nothing sent


class _Cycle:
    """The compiled rig cycle as the bridge sees it: what it was told, its counters."""

    def __init__(self) -> None:
        self.armed: list[tuple[bool, str]] = []
        self.counters = {"exit": 0, "bus_down": 0, "send_errors": 0}
        self.process_ended = ""  # its process, where it runs in one, is there

    def arm(self, armed: bool, trip: str = "") -> None:
        self.armed.append((armed, trip))


def test_the_compiled_cycle_is_armed_by_a_start_and_tripped_with_the_bridge():
    bridge = Bridge(active=False)
    cycle = bridge.b.cycle = _Cycle()
    bridge.b._end("start done", ok=True)  # the valve confirmed ACTIVE
    assert cycle.armed[-1] == (True, "")
    bridge.b._trip("EMCY from the valve")
    assert cycle.armed[-1] == (False, "EMCY from the valve")  # disarmed, tripped with it


def test_a_compiled_cycle_that_ended_trips_the_bridge_naming_it():
    bridge = Bridge()
    cycle = bridge.b.cycle = _Cycle()
    bridge.b.check()
    assert bridge.b.fault == ""  # running: nothing to say
    cycle.counters |= {"exit": 1, "bus_down": 1}
    bridge.b.check()
    assert bridge.b.fault == ("the rig cycle stopped: its socket failed (1 bus down, 0 send "
                              "errors)")
    assert bridge.last() == (0, D | H)  # zero and HOLD, as the kernel's own last frames


def test_a_loop_process_that_ended_unannounced_trips_the_bridge_which_sends_zero_and_hold():
    """Killed, the loop's process sent no last frames: the bridge names it and sends them."""
    bridge = Bridge()
    cycle = bridge.b.cycle = _Cycle()
    bridge.b.check()
    assert bridge.b.fault == ""
    cycle.process_ended = "the rig cycle's loop process ended (exit code -9)"
    bridge.b.check()
    assert bridge.b.fault == ("the rig cycle's loop process ended (exit code -9): set-point "
                              "0, valve HOLD")
    assert bridge.last() == (0, D | H)
    assert cycle.armed[-1][0] is False
