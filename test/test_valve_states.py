"""The CiA 408 device state machine on both sides, against the profile's tables.

The virtual valve's :class:`ValveStateMachine` (what a real amplifier accepts and
refuses), the master's decoding of the status word and its way to ACTIVE
(:func:`path_to_active`), and the identity comparison. Pure functions, no bus:
the frames on a bus are in test_cia408.py.
"""

from __future__ import annotations

import re

import pytest
from cia408_tables import STATUS, TRANSITIONS, D, H, M, R

from ehydraulic_control.canopen.devices import Identity
from ehydraulic_control.canopen.profiles.cia408 import path_to_active, state_of_status
from ehydraulic_sim.valve_states import ValveStateMachine


def _machine(state: str, reaction: str = "disable") -> ValveStateMachine:
    sm = ValveStateMachine(reaction)
    sm.state = state
    return sm


@pytest.mark.parametrize(("state", "word", "after"), TRANSITIONS)
def test_device_transitions_one_step_per_sync(state, word, after):
    sm = _machine(state)
    sm.receive(word)
    assert sm.state == state  # nothing before the SYNC
    sm.sync()
    assert sm.state == after and sm.status_word == STATUS[after]


def test_the_last_word_before_the_sync_is_the_one_applied():
    sm = _machine("DISABLED")
    for word in (R, D, D | H | M, D | H):  # the old bridge's burst: only D | H counts
        sm.receive(word)
    sm.sync()
    assert sm.state == "HOLD"
    sm.sync()  # no new word: the last one stays applied
    assert sm.state == "HOLD"


def test_reset_acts_on_the_rising_edge_of_r():
    sm = _machine("FAULT_DISABLED")
    sm.word = D | R  # R already high at the fault
    sm.receive(D | R)
    sm.sync()
    assert sm.state == "FAULT_DISABLED"
    sm.receive(D)
    sm.sync()
    sm.receive(D | R)
    sm.sync()
    assert sm.state == "DISABLED" and sm.fault_code == 0


@pytest.mark.parametrize(("reaction", "ends"), [("disable", "FAULT_DISABLED"),
                                                ("hold", "FAULT_HOLD")])
def test_fault_reaction_then_the_files_fault_state(reaction, ends):
    sm = _machine("DEVICE_MODE_ACTIVE", reaction)
    sm.fault(0x5030)
    assert sm.state == "FAULT_REACTION" and sm.status_word == 0x7 and sm.fault_code == 0x5030
    sm.fault(0x1234)  # the first code stays
    sm.receive(D | H | M)
    sm.sync()
    assert sm.state == ends and sm.fault_code == 0x5030
    # the spool: the hold set-point in FAULT_HOLD, the fail-safe null in FAULT_DISABLED
    assert sm.spool_command(16384, 4096, 0.01) == (0.0025 if reaction == "hold" else 0.0)


def test_spool_commands_by_state():
    for state, expected in (("DEVICE_MODE_ACTIVE", -0.005), ("HOLD", 0.0025),
                            ("DISABLED", 0.0), ("INIT", 0.0), ("FAULT_REACTION", 0.0)):
        assert _machine(state).spool_command(-8192, 4096, 0.01) == expected, state
    assert _machine("DEVICE_MODE_ACTIVE").spool_command(5000, 0, 0.01, 10000) == 0.005


def test_an_unknown_fault_reaction_is_refused():
    with pytest.raises(ValueError, match="fault_reaction 'stop' must be one of disable, hold"):
        ValveStateMachine("stop")


@pytest.mark.parametrize(("state", "word"), list(STATUS.items()))
def test_status_words_decode_by_the_low_nibble(state, word):
    assert state_of_status(word) == state
    assert state_of_status(0xA5F0 | word) == state  # the high bits are the vendor's


@pytest.mark.parametrize("word", [0x0, 0x2, 0x4, 0x5, 0x6, 0xA, 0xC, 0xD, 0xE])
def test_other_status_words_are_unknown(word):
    assert state_of_status(word) == f"UNKNOWN ({word:#x})"


@pytest.mark.parametrize(("state", "words"), [
    ("FAULT_DISABLED", [(D | R, "DISABLED"), (D | H, "HOLD"), (D | H | M, "DEVICE_MODE_ACTIVE")]),
    ("FAULT_HOLD", [(D | H | R, "HOLD"), (D | H | M, "DEVICE_MODE_ACTIVE")]),
    ("DISABLED", [(D | H, "HOLD"), (D | H | M, "DEVICE_MODE_ACTIVE")]),
    ("HOLD", [(D | H | M, "DEVICE_MODE_ACTIVE")]),
    ("DEVICE_MODE_ACTIVE", []),
])
def test_path_to_active_follows_the_profile(state, words):
    assert list(path_to_active(state)) == words


def test_path_to_active_drives_the_device_there():
    """Each word, applied at a SYNC, gives the state that confirms it."""
    for start in ("FAULT_DISABLED", "FAULT_HOLD", "DISABLED", "HOLD"):
        sm = _machine(start)
        sm.word = D  # the word a trip leaves
        for word, state in path_to_active(start):
            sm.receive(word)
            sm.sync()
            assert sm.state == state, (start, word)


@pytest.mark.parametrize("state", ["INIT", "FAULT_REACTION", "UNKNOWN (0x0)"])
def test_no_word_leaves_a_state_the_device_ends_by_itself(state):
    with pytest.raises(ValueError, match=re.escape(f"no control word leaves {state}:")):
        path_to_active(state)


def test_identity_mismatch_names_each_difference():
    want = Identity(0x198, 0xE4C, 0x408)
    assert want.mismatch(Identity(0x198, 0xE4C, 0x408)) == ""
    assert want.mismatch(Identity(0x191, 0xE4C, 0x408)) == \
        "device type 0x00000191, the device file expects 0x00000198"
    assert want.mismatch(Identity(0x198, 0x1, 0x2)) == (
        "vendor id 0x00000001, the device file expects 0x00000e4c; "
        "product code 0x00000002, the device file expects 0x00000408")



def test_identity_mismatch_compares_values_not_objects():
    want = Identity(int("198", 16), int("e4c", 16), int("408", 16))
    seen = Identity(int("198", 16), int("e4c", 16), int("408", 16))
    assert want.mismatch(seen) == ""
    assert want.mismatch(Identity(0x199, 0xE4D, 0x409)) == (
        "device type 0x00000199, the device file expects 0x00000198; "
        "vendor id 0x00000e4d, the device file expects 0x00000e4c; "
        "product code 0x00000409, the device file expects 0x00000408")


def test_a_fresh_device_and_its_first_reset():
    sm = ValveStateMachine()
    assert sm.state == "INIT" and sm.fault_code == 0 and sm.word == 0
    sm.sync()
    sm.fault(0x5030)
    sm.sync()
    sm.receive(D | R)  # the first R this device sees rises
    sm.sync()
    assert sm.state == "DISABLED" and sm.fault_code == 0


def test_fault_hold_reset_clears_the_code():
    sm = _machine("DEVICE_MODE_ACTIVE", "hold")
    sm.fault(0x5030)
    sm.sync()
    sm.receive(D | H | R)
    sm.sync()
    assert sm.state == "HOLD" and sm.fault_code == 0


def test_r_is_bit_3_only():
    """Bits above R are not R: 0x10 | D neither resets nor counts as R high before."""
    sm = _machine("FAULT_DISABLED")
    sm.receive(0x10 | D)
    sm.sync()
    assert sm.state == "FAULT_DISABLED"
    sm.receive(D | R)  # the word before had no R: this one rises
    sm.sync()
    assert sm.state == "DISABLED"


def test_a_received_zero_word_is_a_word():
    """Control word 0 after D+H+M: the valve goes DISABLED (0 is a word received, not the
    absence of one, which keeps the last word applied)."""
    sm = _machine("DEVICE_MODE_ACTIVE")
    sm.word = D | H | M
    sm.receive(0)
    sm.sync()
    assert sm.state == "DISABLED" and sm.word == 0


@pytest.mark.parametrize("reaction", ["disable", "hold"])
def test_a_fault_in_a_fault_state_changes_nothing(reaction):
    """A second fault while FAULT_DISABLED or FAULT_HOLD: no new reaction, the first code."""
    sm = _machine("DEVICE_MODE_ACTIVE", reaction)
    sm.fault(0x5030)
    sm.sync()
    ends = sm.state
    sm.fault(0x1234)
    assert sm.state == ends and sm.fault_code == 0x5030
