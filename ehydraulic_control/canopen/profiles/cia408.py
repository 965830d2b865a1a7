"""The CiA 408 profile (device profile fluid power technology): its objects, its control
and status words, its device states and the transitions a master takes (no rclpy).

CiA 408 on both sides of the bus (docs/can.md has the tables and their
sources). Device control word 0x6040: bit 0 D, bit 1 H (hold enable), bit 2
M (device mode active enable), bit 3 R (fault reset, on its rising edge,
with D, or D and H). Status word 0x6041 bits 3..0 R M H D: bit 3 is Ready,
0 in the fault states (:data:`STATUS_WORDS`). A synchronous RPDO is applied
at the SYNC, the last word received before it; a device takes one step per
applied word (``ehydraulic_sim.valve_states``, the virtual valve), and the master confirms each
step in the status word before the next (:func:`path_to_active`).
Set-point 0x6300.1 and actual value 0x6301.1 are int16 with the reference
value 0x6311.1 (default 16384) = 100 %; what 100 % is (rated current or the
spool stroke) is the vendor's, stated in the device file.
"""

from __future__ import annotations

import math

__all__ = [
    "ACTIVE",
    "CW_ACTIVE",
    "CW_D",
    "CW_DISABLED",
    "CW_H",
    "CW_HOLD",
    "CW_M",
    "CW_R",
    "DEFAULT_FULL_SCALE",
    "FAULT_REACTIONS",
    "FAULT_STATES",
    "HOLD_SETPOINT",
    "REFERENCE_VALUE",
    "SETPOINT_MEANINGS",
    "STATUS_WORDS",
    "WORD_STATES",
    "current_to_setpoint",
    "path_to_active",
    "setpoint_to_current",
    "state_of_status",
]

DEFAULT_FULL_SCALE = 16384  # the profile's default reference value 0x6311.1: 100 %
CW_D, CW_H, CW_M, CW_R = 0x1, 0x2, 0x4, 0x8
CW_DISABLED = CW_D
CW_HOLD = CW_D | CW_H
CW_ACTIVE = CW_D | CW_H | CW_M
ACTIVE = "DEVICE_MODE_ACTIVE"
# CiA 408 device status word 0x6041, bits 3..0 R M H D (bit 3 Ready)
STATUS_WORDS = {"INIT": 0x8, "DISABLED": 0x9, "HOLD": 0xB, ACTIVE: 0xF,
                "FAULT_DISABLED": 0x1, "FAULT_HOLD": 0x3, "FAULT_REACTION": 0x7}
FAULT_STATES = ("FAULT_REACTION", "FAULT_HOLD", "FAULT_DISABLED")
WORD_STATES = {CW_HOLD: "HOLD", CW_ACTIVE: ACTIVE}  # the state a running word holds
FAULT_REACTIONS = {"disable": "FAULT_DISABLED", "hold": "FAULT_HOLD"}
SETPOINT_MEANINGS = ("current", "spool_stroke")  # what 100 % of 0x6300 is (the vendor's)
REFERENCE_VALUE = (0x6311, 1)  # the set-point at 100 %
HOLD_SETPOINT = (0x6314, 1)  # HOLD and FAULT_HOLD regulate to it


def current_to_setpoint(i_v: float, rated: float, full_scale: int = DEFAULT_FULL_SCALE
                        ) -> tuple[int, bool]:
    """Current [A] → set-point counts (``full_scale`` = 100 %), clamped to ±100 %."""
    if not math.isfinite(i_v):
        return 0, True
    counts = round(i_v / rated * full_scale)
    if counts > full_scale:
        return full_scale, True
    if counts < -full_scale:
        return -full_scale, True
    return counts, False


def setpoint_to_current(counts: int, rated: float, full_scale: int = DEFAULT_FULL_SCALE
                        ) -> float:
    return counts * rated / full_scale


def state_of_status(word: int) -> str:
    """The CiA 408 device state a status word 0x6041 reports (bits 3..0 R M H D)."""
    low = word & 0xF
    return next((state for state, code in STATUS_WORDS.items() if code == low),
                f"UNKNOWN ({low:#x})")


def path_to_active(state: str) -> tuple[tuple[int, str], ...]:
    """The control words, one per SYNC, from ``state`` to DEVICE_MODE_ACTIVE, each with
    the state that confirms it. A fault state is left by R with D (FAULT_DISABLED) or
    with D and H (FAULT_HOLD); INIT and FAULT_REACTION end by themselves: ValueError."""
    if state == "FAULT_DISABLED":
        return ((CW_DISABLED | CW_R, "DISABLED"), *path_to_active("DISABLED"))
    if state == "FAULT_HOLD":
        return ((CW_HOLD | CW_R, "HOLD"), *path_to_active("HOLD"))
    if state == "DISABLED":
        return ((CW_HOLD, "HOLD"), *path_to_active("HOLD"))
    if state == "HOLD":
        return ((CW_ACTIVE, ACTIVE),)
    if state == ACTIVE:
        return ()
    raise ValueError(f"no control word leaves {state}: wait for the device")
