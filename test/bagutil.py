"""Helpers for tests that write bags themselves: a JointState as CDR bytes, its definition."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore

__all__ = ["JS", "SHARE", "joint_state_cdr"]

SHARE = [Path(sys.prefix) / "share"]  # where the venv's ROS message definitions are
JS = "sensor_msgs/msg/JointState"
TYPES = get_typestore(Stores.ROS2_JAZZY)


def joint_state_cdr(t: float, names, values, field: str = "position") -> bytes:
    """A JointState stamped ``t`` [s] with ``values`` in ``field``, as a recorder writes it."""
    ty = TYPES.types
    sec, nanosec = divmod(round(t * 1e9), 1_000_000_000)
    arrays = {"position": np.zeros(0), "velocity": np.zeros(0), "effort": np.zeros(0)}
    arrays[field] = np.array(values, dtype=float)
    msg = ty[JS](header=ty["std_msgs/msg/Header"](
        stamp=ty["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=""),
        name=list(names), **arrays)
    return bytes(TYPES.serialize_cdr(msg, JS))
