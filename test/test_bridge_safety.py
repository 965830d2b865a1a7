"""The CAN bridge's command screening and watchdogs, decided without a bus.

The bridge's clock is a variable and its RPDO sender a list: every
decision (clamp, zero while faulted, command timeout → HOLD, heartbeat
loss, EMCY, a FAULT status word, reset) is checked frame by frame at
exact times. The same paths over a real (virtual) bus are in test_can.py.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import pytest

from ehydraulic_control.canopen.devices import (
    CW_ACTIVE,
    CW_DISABLED,
    CW_FAULT_RESET,
    CW_HOLD,
    load_devices,
)
from ehydraulic_control.canopen.master import BusSettings, CanBridge

CONFIG = Path(__file__).resolve().parent.parent / "config"
DEVICES = load_devices(CONFIG / "can_devices.yaml")
RATED = DEVICES.valve.rated_current
TIMEOUT = 0.05  # command timeout [s]


class Bridge:
    """A running bridge whose clock is ``now`` and whose frames land in ``sent``."""

    def __init__(self) -> None:
        self.now = 0.0  # the clock starts at 0: every limit below is hit exactly
        self.sent: list[tuple[int, int]] = []
        self.b = CanBridge(DEVICES, BusSettings(interface="virtual", channel="unused",
                                                command_timeout_s=TIMEOUT),
                           on_sample=lambda s: None, clock=lambda: self.now)
        self.b._send = lambda setpoint, word: self.sent.append((setpoint, word))
        self.b.running = True
        self.b.last_command_time = self.now
        self.b.heartbeat = {d.name: self.now for d in DEVICES.all}

    def advance(self, dt: float) -> None:
        """Time passes; every device keeps its heartbeat."""
        self.now += dt
        for d in DEVICES.all:
            self.b._on_heartbeat(d.name)

    def last(self) -> tuple[int, int]:
        return self.sent[-1]


@pytest.fixture
def br() -> Bridge:
    return Bridge()


def test_command_scales_clamps_and_counts(br):
    b = br.b
    assert b.command(RATED / 2)
    assert br.last() == (8192, CW_ACTIVE) and b.counters.commands == 1
    assert b.counters.clamped == 0
    for value, counts in ((5.0, 16384), (-5.0, -16384), (math.nan, 0), (math.inf, 0),
                          (-math.inf, 0)):
        assert b.command(value)
        assert br.last() == (counts, CW_ACTIVE), value
    assert b.counters.clamped == 5 and b.counters.commands == 6
    assert b.command(-RATED)
    assert br.last() == (-16384, CW_ACTIVE) and b.counters.clamped == 5


def test_no_command_while_stopped(br):
    br.b.running = False
    assert not br.b.command(RATED / 2)
    assert br.sent == [] and br.b.counters.commands == 0
    assert br.b.check() == []


def test_command_timeout_sends_zero_and_hold_once(br):
    b = br.b
    b.command(RATED / 4)
    br.advance(TIMEOUT)
    assert b.check() == [] and br.last() == (4096, CW_ACTIVE)  # on the limit: fine
    br.advance(1e-6)
    events = b.check()
    assert events == ["no command for 50 ms: set-point 0, valve HOLD"]
    assert br.last() == (0, CW_HOLD) and b.timed_out and b.counters.command_timeouts == 1
    n = len(br.sent)
    br.advance(1.0)
    assert b.check() == [] and len(br.sent) == n  # once, not every check
    assert b.command(RATED / 4) and not b.timed_out
    assert br.last() == (4096, CW_ACTIVE) and b.last_command_time == br.now
    br.advance(2 * TIMEOUT)
    assert b.check() and b.counters.command_timeouts == 2 and not b.fault


@pytest.mark.parametrize("device", ["valve", "io"])
def test_heartbeat_loss_latches_zero_and_names_the_device(br, device):
    b = br.b
    timeout = getattr(DEVICES, device).heartbeat_timeout_s
    node = getattr(DEVICES, device).node_id
    others = [d.name for d in DEVICES.all if d.name != device]
    br.now += timeout
    for name in others:
        b._on_heartbeat(name)
    b.command(RATED / 4)
    assert b.check() == [] and not b.fault  # exactly the timeout: not yet
    br.now += 1e-3
    for name in others:
        b._on_heartbeat(name)
    b.command(RATED / 4)
    events = b.check()
    assert len(events) == 1 and events[0] == b.fault
    assert b.fault.startswith(f"heartbeat of {device} (node {node}) lost: none for")
    assert br.last() == (0, CW_DISABLED) and b.counters.heartbeat_losses == 1
    assert not b.command(RATED / 4) and br.last() == (0, CW_DISABLED)
    assert b.counters.commands == 2  # the one refused while faulted is not counted
    br.now += 1.0  # everything silent now: the first cause stays, counted once
    first = b.fault
    assert b.check() == [] and b.fault == first and b.counters.heartbeat_losses == 1
    assert b.counters.command_timeouts == 0  # no HOLD over a latched fault


def test_trip_keeps_the_first_cause_and_zeroes_only_a_running_valve(br):
    b = br.b
    b._trip("first")
    assert b.fault == "first" and br.last() == (0, CW_DISABLED)
    b._trip("second")
    assert b.fault == "first" and len(br.sent) == 2
    stopped = Bridge()
    stopped.b.running = False
    stopped.b._trip("cause")
    assert stopped.b.fault == "cause" and stopped.sent == []


def test_emcy_trips_unless_it_is_an_error_reset(br):
    b = br.b
    b._on_emcy("io", SimpleNamespace(code=0, register=0))
    assert not b.fault and b.counters.emcy == 1 and br.sent == []
    b._on_emcy("valve", SimpleNamespace(code=0x5030, register=0x81))
    assert b.fault == (f"EMCY from valve (node {DEVICES.valve.node_id}): code 0x5030, "
                       f"register 0x81")
    assert br.last() == (0, CW_DISABLED) and b.counters.emcy == 2


class _Pdo:
    def __init__(self, word: int, actual: int, before: tuple[int, ...] = ()) -> None:
        """The valve's status TPDO; ``before``: indices mapped ahead of the actual value."""
        self.word = SimpleNamespace(index=0x6041, raw=word)
        self.map = [self.word, *(SimpleNamespace(index=i, raw=12345) for i in before),
                    SimpleNamespace(index=0x6301, raw=actual)]

    def __getitem__(self, index: int):
        assert index == 0x6041
        return self.word


def test_valve_status_word_and_spool_feedback(br):
    b = br.b
    b._on_valve_pdo(_Pdo(CW_ACTIVE, -8192))
    assert b.valve_state == "ACTIVE" and b.spool_actual == -RATED / 2 and not b.fault
    b._on_valve_pdo(_Pdo(CW_HOLD, 16384))
    assert b.valve_state == "HOLD" and b.spool_actual == RATED
    b._on_valve_pdo(_Pdo(0x8, 0))
    assert b.valve_state == "FAULT"
    assert b.fault == f"valve (node {DEVICES.valve.node_id}) reports FAULT (status word 0x0008)"
    assert br.last() == (0, CW_DISABLED)


def test_the_spool_feedback_is_found_by_its_index(br):
    br.b._on_valve_pdo(_Pdo(CW_ACTIVE, 4096, before=(0x6402, 0x6100)))
    assert br.b.spool_actual == RATED / 4


def test_a_fault_status_right_after_a_reset_is_the_old_word(br):
    b = br.b
    b._trip("cause")
    assert b.reset()[0]
    br.now += 0.049
    b._on_valve_pdo(_Pdo(0x8, 0))  # sent before the valve saw the reset
    assert not b.fault
    br.now += 0.002
    b._on_valve_pdo(_Pdo(0x8, 0))
    assert b.fault


def test_reset_needs_a_fault_and_live_devices(br):
    b = br.b
    assert b.reset() == (False, "no fault to reset")
    b._trip("heartbeat of io lost")
    br.now += DEVICES.io.heartbeat_timeout_s + 1e-3
    b._on_heartbeat("valve")
    ok, message = b.reset()
    assert not ok and message == f"io (node {DEVICES.io.node_id}) is still silent"
    assert b.fault == "heartbeat of io lost"
    b._on_heartbeat("io")
    br.sent.clear()
    ok, message = b.reset()
    assert ok and message == "cleared: heartbeat of io lost" and b.fault == ""
    assert br.sent == [(0, CW_FAULT_RESET), (0, CW_DISABLED), (0, CW_HOLD), (0, CW_ACTIVE)]
    assert b.last_command_time == br.now and b._reset_at == br.now
    assert b.command(RATED / 4) and br.last() == (4096, CW_ACTIVE)


def test_reset_with_a_device_exactly_at_its_timeout_is_allowed(br):
    b = br.b
    b._trip("x")
    br.now += min(d.heartbeat_timeout_s for d in DEVICES.all)
    for d in DEVICES.all:
        if d.heartbeat_timeout_s > min(x.heartbeat_timeout_s for x in DEVICES.all):
            b._on_heartbeat(d.name)
    assert b.reset()[0]


def test_a_device_silent_since_long_ago_blocks_the_reset(br):
    b = br.b
    b._trip("x")
    br.now = 10.0
    for d in DEVICES.all:
        b._on_heartbeat(d.name)
    b.heartbeat["io"] = 1.0  # silent for 9 s
    assert b.reset() == (False, f"io (node {DEVICES.io.node_id}) is still silent")


def test_the_fault_status_grace_after_a_reset_ends_at_50_ms(br):
    b = br.b
    b._trip("cause")
    assert b.reset()[0] and b._reset_at == 0.0
    br.now = 0.05  # exactly 50 ms later: no longer the old word
    b._on_valve_pdo(_Pdo(0x8, 0))
    assert b.fault.startswith("valve (node")


def test_a_command_without_a_stamp_answers_the_latest_sample(br):
    b = br.b
    b.counters.samples = 5
    assert b.command(RATED / 4)
    assert b._answered == 5 and b._answer.is_set()


def test_heartbeat_records_the_clock(br):
    br.now = 123.5
    br.b._on_heartbeat("io")
    assert br.b.heartbeat["io"] == 123.5
