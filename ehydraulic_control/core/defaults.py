"""Defaults shared by every layer, each written once (docs/testing.md: "One source for
each default"; a test fails on the same value typed as a default elsewhere)."""

from __future__ import annotations

__all__ = ["DEFAULT_FIFO_PRIORITY", "DEFAULT_POLE_RAD_S", "DEFAULT_RATE_HZ", "LOOP_FIFO_PRIORITY"]

#: the control and SYNC rate a node, a tool or a run takes unless told [Hz]
DEFAULT_RATE_HZ = 1000.0

#: the tuning rule's pole a [rad/s] unless told: all three poles of Eq. (29) at s = −a,
#: the gains computed for the rig's m_p by Eq. (36) (core.tuning.cascade_gains)
DEFAULT_POLE_RAD_S = 250.0

#: a node's SCHED_FIFO priority unless told (``fifo_priority``): the ordinary policy. A
#: realtime loop on topics costs about a core in Python on both sides, and at SCHED_FIFO
#: it would take that from every ordinary process: the files that start such a loop ask
#: for it (LOOP_FIFO_PRIORITY)
DEFAULT_FIFO_PRIORITY = 0
#: the priority config/controller.yaml, sim.launch.py and the README's quick start give
#: plant_sim and the controller on topics (1..98): below rig_controller's loop and the
#: kernel's interrupt threads (50), above every ordinary process
LOOP_FIFO_PRIORITY = 40
