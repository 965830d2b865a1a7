"""Defaults shared by every layer, each written once (docs/testing.md: "One source for
each default"; a test fails on the same value typed as a default elsewhere)."""

from __future__ import annotations

__all__ = ["DEFAULT_FIFO_PRIORITY", "DEFAULT_RATE_HZ"]

#: the control and SYNC rate a node, a tool or a run takes unless told [Hz]
DEFAULT_RATE_HZ = 1000.0

#: the SCHED_FIFO priority of a loop on topics in real time, plant_sim's and the
#: controller's processes (1..98; 0 = the ordinary policy): below rig_controller's loop
#: and the kernel's interrupt threads (50), above every ordinary process
DEFAULT_FIFO_PRIORITY = 40
