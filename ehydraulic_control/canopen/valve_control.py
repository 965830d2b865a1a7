"""The bridge's side of the valve's CiA 408 device states: the start and reset sequences,
one control word per SYNC, each confirmed in the status word; no rclpy.

Part of :class:`canopen.master.CanBridge`, which holds the state these methods share.
The words and the paths are the profile's (:mod:`canopen.profiles.cia408`); a state
that is not confirmed within ``state_timeout_s`` is the watchdogs' to trip
(:mod:`canopen.supervision`).
"""

from __future__ import annotations

from ehydraulic_control.canopen.profiles.cia408 import (
    ACTIVE,
    CW_DISABLED,
    CW_HOLD,
    FAULT_STATES,
    WORD_STATES,
    path_to_active,
)

__all__ = ["ValveControl"]


class ValveControl:
    """The valve-state methods of :class:`~canopen.master.CanBridge` (module docstring)."""

    def _start_sequence(self) -> None:
        """DISABLED until the valve says where it is; then one step per SYNC to ACTIVE."""
        self.active = self._activating = False
        self._begin("start", [])
        self._send(0, CW_DISABLED)
        self._word_statuses = self._statuses  # even if D was the last word already

    def _begin(self, sequence: str, steps: list[tuple[int, str]]) -> None:
        """A state sequence: its first word goes out now, the rest as each is confirmed."""
        self._sequence_done.clear()
        self._sequence, self._steps = sequence, list(steps)
        self._step_since = self.clock()
        self._expect = None
        if self._steps:
            self._send(0, self._steps[0][0])

    def _advance(self, state: str) -> None:
        """The valve reported ``state``: confirm the waiting step, send the next word."""
        if self._sequence == "start" and not self._steps:
            try:
                self._begin("start", list(path_to_active(state)))
            except ValueError:  # INIT: the device initialises by itself
                return
            if not self._steps:
                self._end("valve ACTIVE", ok=True)
            return
        if not self._steps or state != self._steps[0][1]:
            return
        self._steps.pop(0)
        self._step_since = self.clock()
        if self._steps:
            self._send(0, self._steps[0][0])
            return
        if self._sequence == "reset":
            self._end(f"cleared: {self.fault}", ok=True)
            self.fault = ""
        else:
            self._end("valve ACTIVE", ok=True)

    def _end(self, how: str, ok: bool) -> None:
        self._sequence, self._steps = "", []
        self.last_sequence = how
        if ok:
            # lockstep: the SYNC loop turns it on between two SYNCs (_lockstep_loop)
            if self.bus_settings.sync_mode == "lockstep" and self.running:
                self._activating = True
            else:
                self.active = True
            if self.cycle is not None:
                self.cycle.arm(True)
            self.timed_out = False
            self.last_command_time = self.clock()
            self._command_sync = self.counters.sync
        self._sequence_done.set()

    def wait_sequence(self, timeout: float) -> bool:
        """Wait until the running start or reset sequence has ended; True if it has."""
        return not self._sequence or self._sequence_done.wait(timeout)

    def reset(self) -> tuple[bool, str]:
        """Start the way out of a latched fault (module docstring); (started, why).

        The fault clears when the valve confirms ACTIVE (:meth:`wait_sequence`,
        :attr:`last_sequence`).
        """
        if not self.fault:
            return False, "no fault to reset"
        if not self.running:
            return False, "not running: activate the bridge"
        if self.needs_setup:
            return False, (f"{self._label(self.needs_setup)} was reset and lost its set-up: "
                           f"deactivate and activate the bridge to set it up again")
        if self._sequence:
            return False, f"a {self._sequence} is in progress"
        now = self.clock()
        for name, seen in self.heartbeat.items():
            dev = getattr(self.devices, name)
            if now - seen > dev.heartbeat_timeout_s:
                return False, f"{self._label(name)} is still silent"
        state = self.valve_state
        try:
            steps = path_to_active(state)
        except ValueError as exc:
            return False, f"{self._label('valve')}: {exc}"
        if not steps:  # every trip sends the valve out of ACTIVE: this status is old
            return False, f"{self._label('valve')} still reports {state}: try again"
        self.active = self._activating = False
        self._begin("reset", list(steps))
        return True, " → ".join([state, *(s for _, s in steps)])

    def _on_valve_status(self, state: str, word: int) -> None:
        self._statuses += 1
        # periodic: the first status after a new word may be the SYNC's before it was
        # applied, only the second one on tells what the word did; lockstep reads every
        # TPDO of a SYNC before the next goes out, so its first is the answer already
        fresh = self._statuses - self._word_statuses >= \
            (1 if self.bus_settings.sync_mode == "lockstep" else 2)
        if fresh and self._expect is not None and state == self._expect[0]:
            self._expect = None
        if state == WORD_STATES.get(self.control_word):
            self._word_state_seen = True
        # the word before the last one, applied at a SYNC before the last came and read
        # only now (statuses that waited in the receiving thread count as fresh): the
        # valve follows the words in order, and once it has shown that state it owes none
        late = state == self._owed
        if late:
            self._owed = None
        if self.fault:
            if self._sequence == "reset" and fresh:
                self._advance(state)
            return
        if state in FAULT_STATES:  # during a start: a fault from before it, reset it
            self._trip(f"{self._label('valve')} reports {state} (status word {word:#06x})"
                       + (": reset it" if self._sequence == "start" else ""), CW_HOLD)
        elif self._sequence:
            if fresh:
                self._advance(state)
        elif fresh and self.active and self._expect is None and \
                state != (wanted := WORD_STATES.get(self.control_word, ACTIVE)):
            if late:  # it must still reach the last word's state in time (check)
                self._expect = (wanted, self._word_since)
                return
            # nothing asked for it: an enable input dropped, the device re-initialised …
            self._trip(f"{self._label('valve')} left {wanted} by itself: "
                       f"status word {word:#06x} ({state})")
