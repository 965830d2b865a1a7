"""The bridge's process data (CiA 301 PDOs): the inputs' TPDOs become samples, a current
becomes the valve's set-point RPDO, the valve's TPDO its state; no rclpy.

Part of :class:`canopen.master.CanBridge`, which holds the state these methods share.
Every SYNC's TPDOs of the input module (and of the encoder, when the position comes
from a CiA 406 encoder: the sample waits for both of the same SYNC) become a
:class:`Sample` passed to ``on_sample``; :meth:`ProcessData.command` clamps a current
into the set-point RPDO and names the sample it answers by its stamp.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from ehydraulic_control.canopen.profiles.cia408 import (
    ACTIVE,
    CW_ACTIVE,
    WORD_STATES,
    current_to_setpoint,
    setpoint_to_current,
    state_of_status,
)

__all__ = ["ProcessData", "Sample"]


@dataclass(frozen=True)
class Sample:
    """One measurement from the input module: SI values and the problems of bad channels.

    ``stamp_ns`` [ns since the epoch] is the SYNC grid: the start plus the
    sample's number times the SYNC period, in integer nanoseconds, so that
    samples are evenly spaced whatever the thread latencies (the controller
    differentiates the position with it; a lost TPDO shifts the grid by one
    period, counted in ``samples``).
    """

    stamp_ns: int
    x_p: float
    p_b: float
    p_t: float
    problems: tuple[str, ...] = ()

    @property
    def time(self) -> float:
        """The stamp [s since the epoch]."""
        return self.stamp_ns * 1e-9


class ProcessData:
    """The PDO methods of :class:`~canopen.master.CanBridge` (module docstring)."""

    def _send(self, setpoint: int, word: int) -> None:
        """The valve's RPDO: set-point and control word (kept as the last ones sent)."""
        with self._lock:
            if word != self.control_word:
                self._word_statuses = self._statuses
                # the state of the word before, if no status has shown it yet: the valve
                # may still apply it, and its status is owed before this word's
                self._owed = None if self._word_state_seen else \
                    WORD_STATES.get(self.control_word)
                self._word_state_seen, self._word_since = False, self.clock()
            self.setpoint, self.control_word = setpoint, word
            self._transmit(setpoint, word)

    def _transmit(self, setpoint: int, word: int) -> None:
        pdo = self._nodes["valve"].rpdo[self.devices.valve.rpdo[0].number]
        pdo[0x6040].raw = word
        pdo[0x6300].raw = setpoint
        try:
            pdo.transmit()
        except Exception as exc:  # CanError, OSError (ENOBUFS) …
            self.counters.bus_errors += 1
            self.last_bus_error = f"{type(exc).__name__}: {exc}"

    def command(self, i_v: float, stamp_ns: int = 0) -> bool:
        """Send the set-point for ``i_v`` [A]; False (and nothing sent) unless ACTIVE.

        While faulted the trip's set-point 0 stands; during a start or reset the
        sequence owns the control word. ``stamp_ns``: the stamp of the sample
        this command answers (the controller copies it), which tells lockstep
        and the late-answer count which sample is answered; 0 (unknown) stands
        for the latest sample.
        """
        if not self.running:
            return False
        self.last_command_time = self.clock()
        self._command_sync = self.counters.sync
        if not self.passing_on:
            return False
        counts, clamped = current_to_setpoint(i_v, self.devices.valve.rated_current,
                                              self.full_scale)
        if clamped:
            self.counters.clamped += 1
        self.counters.commands += 1
        with self._lock:
            if self.timed_out:  # from HOLD: one step back to ACTIVE, to be confirmed
                self.timed_out = False
                self._expect = (ACTIVE, self.clock())
            self._send(counts, CW_ACTIVE)
        self._note_answer(stamp_ns)
        return True

    def _note_answer(self, stamp_ns: int) -> None:
        """Which sample a command answered: lockstep waits on it, the round trip is timed."""
        answered = self.counters.samples
        if stamp_ns:
            n = round((stamp_ns - self.start_ns) / (self.bus_settings.sync_period_s * 1e9))
            answered = n + 1 if 0 <= n < answered else 0  # another run's stamp: none
            index, passed_on, syncs = self._passed_on[n % len(self._passed_on)]
            if index == n and answered:
                self.round_trips.append(time.perf_counter() - passed_on)
                # the sample came from the syncs-th SYNC started; the next one applies this
                self.applied_delay = self._syncs_started - syncs + 1
            else:
                self.applied_delay = None
        if answered > self._answered:
            if self.bus_settings.sync_mode == "lockstep" and answered < self.counters.samples:
                self.counters.late_answers += 1  # its SYNC's wait had ended already
            self._answered = answered
            self._answer.set()

    def _on_input_pdo(self, name: str, pdo) -> None:
        """An input device's TPDO; a sample once every input device has sent this SYNC's."""
        self._tpdos_seen += 1
        if not self.passing_on or not self.running or self.cycle is not None:
            return  # no stale or untrusted measurements while faulted or not ACTIVE
        with self._lock:
            self._inputs[name] = {(v.index, v.subindex): int(v.raw) for v in pdo.map}
            self._input_counts[name] = self._input_counts.get(name, 0) + 1
            counts = [self._input_counts.get(d.name, 0) for d in self.devices.inputs]
            if min(counts) <= self._emitted:
                return  # the other device's TPDO of this SYNC is still on its way
            self._emitted = max(counts)
            raws = {key: v for d in self.devices.inputs
                    for key, v in self._inputs[d.name].items()}
        values = {}
        problems = []
        for channel in (c for d in self.devices.inputs for c in d.channels):
            value, problem = channel.to_si(raws[(channel.index, channel.subindex)])
            values[channel.name] = value
            if problem:
                problems.append(problem)
        if problems:
            self.counters.invalid_channels += 1
        # the n-th sample answers the n-th SYNC: stamped on the SYNC grid
        stamp = self.start_ns + round(self.counters.samples * self.bus_settings.sync_period_s
                                      * 1e9)
        n = self.counters.samples
        self.counters.samples += 1
        self._passed_on[n % len(self._passed_on)] = (n, time.perf_counter(),
                                                     self._syncs_started)
        self.on_sample(Sample(stamp, values["piston"], values["p_b"], values["p_t"],
                              tuple(problems)))

    def _on_valve_pdo(self, pdo) -> None:
        self._tpdos_seen += 1
        word = int(pdo[0x6041].raw)
        state = state_of_status(word)
        self.valve_state, self.status_word = state, word
        actual = next(int(v.raw) for v in pdo.map if v.index == 0x6301)
        self.spool_actual = setpoint_to_current(actual, self.devices.valve.rated_current,
                                                self.full_scale)
        if not self.running:
            return
        with self._lock:  # the word sent, the state expected and this status: one view
            self._on_valve_status(state, word)
