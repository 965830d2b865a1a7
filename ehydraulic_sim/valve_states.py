"""A CiA 408 valve amplifier's device states, compiled (the virtual rig's side).

One implementation for both ways the virtual valve runs: the Python device
(:class:`ValveStateMachine`, over a python-can bus) and the compiled SYNC
answer (:mod:`ehydraulic_sim.device_cycle`) call the same functions on the
same small array, ``[state, word, received, reaction, fault code]``:

:func:`valve_sync` applies the last control word received (a synchronous
RPDO) and takes at most one step: INIT → DISABLED once initialised; DISABLED
→ HOLD on D+H; HOLD → ACTIVE on D+H+M; a word without D, or without H, to
DISABLED; without M, from ACTIVE to HOLD. A word that asks for two steps is
refused (the state stays). A fault (:func:`valve_fault`) goes to
FAULT_REACTION and at the next SYNC to the device file's fault reaction
(FAULT_DISABLED or FAULT_HOLD). FAULT_DISABLED is left by a rising R with D
only, FAULT_HOLD by a rising R with D and H; FAULT_HOLD without D+H falls to
FAULT_DISABLED. R alone, or R still high from the word before, does nothing.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ehydraulic_control.canopen.profiles.cia408 import (
    ACTIVE,
    CW_ACTIVE,
    CW_DISABLED,
    CW_HOLD,
    CW_R,
    DEFAULT_FULL_SCALE,
    FAULT_REACTIONS,
    STATUS_WORDS,
)

__all__ = ["STATES", "ValveStateMachine", "spool_command", "valve_fault", "valve_sync"]

STATES = ("INIT", "DISABLED", "HOLD", ACTIVE, "FAULT_REACTION", "FAULT_HOLD", "FAULT_DISABLED")
INIT, DISABLED, HOLD, ACTIVE_CODE, REACTION, FAULT_HOLD, FAULT_DISABLED = range(len(STATES))
STATUS_BY_CODE = np.array([STATUS_WORDS[s] for s in STATES], np.int64)
V_STATE, V_WORD, V_RECEIVED, V_REACTION, V_FAULT_CODE = range(5)
NONE_RECEIVED = -1


@njit(nogil=True, cache=True)
def valve_sync(v: np.ndarray) -> None:
    """A SYNC: apply the last control word received, one step at most."""
    word = v[V_WORD] if v[V_RECEIVED] == NONE_RECEIVED else v[V_RECEIVED]
    v[V_RECEIVED] = NONE_RECEIVED
    rising_r = (word & CW_R) != 0 and (v[V_WORD] & CW_R) == 0
    v[V_WORD] = word
    bits = word & CW_ACTIVE
    state = v[V_STATE]
    if state == INIT:
        v[V_STATE] = DISABLED
    elif state == REACTION:
        v[V_STATE] = v[V_REACTION]
    elif state == FAULT_DISABLED:
        if rising_r and bits == CW_DISABLED:
            v[V_STATE] = DISABLED
            v[V_FAULT_CODE] = 0
    elif state == FAULT_HOLD:
        if rising_r and bits == CW_HOLD:
            v[V_STATE] = HOLD
            v[V_FAULT_CODE] = 0
        elif bits & CW_HOLD != CW_HOLD:
            v[V_STATE] = FAULT_DISABLED
    elif bits & CW_HOLD != CW_HOLD:
        v[V_STATE] = DISABLED
    elif state == DISABLED:
        if bits == CW_HOLD:
            v[V_STATE] = HOLD
    elif state == HOLD:
        if bits == CW_ACTIVE:
            v[V_STATE] = ACTIVE_CODE
    elif bits == CW_HOLD:  # ACTIVE without M
        v[V_STATE] = HOLD


@njit(nogil=True, cache=True)
def valve_fault(v: np.ndarray, code: int) -> None:
    """The device detects a fault: its fault reaction starts (kept: the first code)."""
    if v[V_STATE] < REACTION:
        v[V_STATE] = REACTION
        v[V_FAULT_CODE] = code


@njit(nogil=True, cache=True)
def spool_command(v: np.ndarray, setpoint: int, hold_setpoint: int, rated: float,
                  full_scale: int) -> float:
    """The spool's command [A]: the set-point when ACTIVE, the hold set-point in HOLD and
    FAULT_HOLD, else the fail-safe position (null)."""
    state = v[V_STATE]
    if state == ACTIVE_CODE:
        return setpoint * rated / full_scale
    if state == HOLD or state == FAULT_HOLD:
        return hold_setpoint * rated / full_scale
    return 0.0


class ValveStateMachine:
    """The valve's states over an array that the compiled SYNC answer may share."""

    def __init__(self, fault_reaction: str = "disable", block: np.ndarray | None = None) -> None:
        if fault_reaction not in FAULT_REACTIONS:
            raise ValueError(f"fault_reaction {fault_reaction!r} must be one of "
                             f"{', '.join(FAULT_REACTIONS)}")
        self.fault_reaction = fault_reaction
        self.block = np.zeros(5, np.int64) if block is None else block
        self.reset()

    def reset(self) -> None:
        """INIT, no word: as after power-up."""
        v = self.block
        v[V_STATE], v[V_WORD], v[V_RECEIVED], v[V_FAULT_CODE] = INIT, 0, NONE_RECEIVED, 0
        v[V_REACTION] = STATES.index(FAULT_REACTIONS[self.fault_reaction])

    @property
    def state(self) -> str:
        return STATES[int(self.block[V_STATE])]

    @state.setter
    def state(self, name: str) -> None:
        self.block[V_STATE] = STATES.index(name)

    @property
    def word(self) -> int:
        """The control word applied at the last SYNC."""
        return int(self.block[V_WORD])

    @word.setter
    def word(self, value: int) -> None:
        self.block[V_WORD] = value

    @property
    def fault_code(self) -> int:
        return int(self.block[V_FAULT_CODE])

    def receive(self, word: int) -> None:
        self.block[V_RECEIVED] = word

    def sync(self) -> None:
        valve_sync(self.block)

    def fault(self, code: int) -> None:
        valve_fault(self.block, code)

    @property
    def status_word(self) -> int:
        return int(STATUS_BY_CODE[self.block[V_STATE]])

    def spool_command(self, setpoint: int, hold_setpoint: int, rated: float,
                      full_scale: int = DEFAULT_FULL_SCALE) -> float:
        return spool_command(self.block, setpoint, hold_setpoint, rated, full_scale)
