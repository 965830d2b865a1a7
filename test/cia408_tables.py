"""The CiA 408 / CiA 301 facts the protocol tests check against (docs/can.md, with sources).

Written from the profile's tables, not from the code under test.
"""

# device status word 0x6041, bits 3..0 R M H D (bit 3 Ready)
STATUS = {"INIT": 0x8, "DISABLED": 0x9, "HOLD": 0xB, "DEVICE_MODE_ACTIVE": 0xF,
          "FAULT_DISABLED": 0x1, "FAULT_HOLD": 0x3, "FAULT_REACTION": 0x7}
# device control word 0x6040: bit 0 D, 1 H (hold enable), 2 M (device mode active), 3 R
D, H, M, R = 0x1, 0x2, 0x4, 0x8
# (state, control word applied at a SYNC) → state: one step per SYNC, R on its rising edge
# with D (FAULT_DISABLED) or with D and H (FAULT_HOLD)
TRANSITIONS = [
    ("INIT", 0, "DISABLED"), ("INIT", D | H | M, "DISABLED"),
    ("DISABLED", D, "DISABLED"), ("DISABLED", D | H, "HOLD"),
    ("DISABLED", D | H | M, "DISABLED"),  # two steps in one word: refused
    ("HOLD", D | H | M, "DEVICE_MODE_ACTIVE"), ("HOLD", D, "DISABLED"), ("HOLD", 0, "DISABLED"),
    ("HOLD", D | H, "HOLD"), ("HOLD", H | M, "DISABLED"),
    ("DEVICE_MODE_ACTIVE", D | H, "HOLD"), ("DEVICE_MODE_ACTIVE", D, "DISABLED"),
    ("DEVICE_MODE_ACTIVE", 0, "DISABLED"), ("DEVICE_MODE_ACTIVE", D | H | M, "DEVICE_MODE_ACTIVE"),
    ("DEVICE_MODE_ACTIVE", D | M, "DISABLED"),
    ("FAULT_DISABLED", D | R, "DISABLED"), ("FAULT_DISABLED", R, "FAULT_DISABLED"),
    ("FAULT_DISABLED", D | H | R, "FAULT_DISABLED"),
    ("FAULT_DISABLED", D | H | M, "FAULT_DISABLED"),
    ("FAULT_HOLD", D | H | R, "HOLD"), ("FAULT_HOLD", R, "FAULT_DISABLED"),
    ("FAULT_HOLD", D | R, "FAULT_DISABLED"), ("FAULT_HOLD", D | H, "FAULT_HOLD"),
    ("FAULT_HOLD", D | H | M, "FAULT_HOLD"), ("FAULT_HOLD", D | H | M | R, "FAULT_HOLD"),
]
# CiA 301
NMT_START, NMT_PRE_OPERATIONAL = 0x01, 0x80  # NMT command specifiers
OPERATIONAL, BOOT_UP, PRE_OPERATIONAL, STOPPED = 0x05, 0x00, 0x7F, 0x04  # heartbeat bytes
HEARTBEAT_ERROR = 0x8130  # EMCY: life guard or heartbeat error
