"""The bridge's supervision: heartbeats (CiA 301 error control), EMCY, the watchdogs and
the trips they latch; no rclpy.

Part of :class:`canopen.master.CanBridge`, which holds the state these methods share.
:meth:`Supervision.check` (call it at ~100 Hz): command timeout → set-point 0 and HOLD;
a device's heartbeat lost, a heartbeat that is not OPERATIONAL (the device was reset and
lost its PDOs), an EMCY, a fault or not-ready status word, a state not confirmed in
time, or the compiled rig cycle ended → set-point 0, a latched fault naming the device
and the cause, samples no longer passed on.
"""

from __future__ import annotations

from ehydraulic_control.canopen.devices import NMT_NAMES
from ehydraulic_control.canopen.profiles.cia408 import CW_DISABLED, CW_HOLD

__all__ = ["Supervision"]


class Supervision:
    """The watchdog methods of :class:`~canopen.master.CanBridge` (module docstring)."""

    def _on_heartbeat(self, name: str, data: bytes | bytearray) -> None:
        if not data:  # no state byte: a malformed heartbeat, no sign of life
            self.counters.not_operational += 1
            return
        state = data[0] & 0x7F  # bit 7: node guarding's toggle bit
        previous = self.nmt_state.get(name)
        self.nmt_state[name] = state
        if state == 0x05:
            self.heartbeat[name] = self.clock()
            return
        self.counters.not_operational += 1
        # a boot-up after the start, or anything else once a device was OPERATIONAL: it was
        # reset or stopped, its PDO mapping (held in RAM) may be gone, its outputs left
        # their set-points. (Before, a pre-operational heartbeat may still be in flight.)
        if self.running and (previous == 0x05 or state == 0x00):
            self.needs_setup = name
            self._trip(f"{self._label(name)} was reset or left OPERATIONAL: heartbeat says "
                       f"{NMT_NAMES.get(state, hex(state))} ({state:#04x})", CW_DISABLED)

    def _on_emcy(self, name: str, err) -> None:
        self.counters.emcy += 1
        if err.code == 0:  # "error reset / no error"
            return
        # the valve's EMCY: it is in its own fault reaction; keep H, as it does
        self._trip(f"EMCY from {self._label(name)}: code {err.code:#06x}, register "
                   f"{err.register:#04x}", CW_HOLD if name == "valve" else CW_DISABLED)

    def _trip(self, cause: str, word: int = CW_DISABLED) -> None:
        """Latch the first cause; set-point 0. ``word``: DISABLED for a cause outside the
        valve, D+H for the valve's own fault (its fault reaction, HOLD or DISABLED, stays)."""
        if not self.fault:
            self.fault = cause
        if self.cycle is not None:  # the trip's set-point below is the last one
            self.cycle.arm(False, trip=cause)
        self._expect = None
        if self._sequence:
            self._end(f"{self._sequence} failed: {cause}", ok=False)
        if self.running:
            self._send(0, word)

    def _to_hold(self, now: float) -> None:
        """Set-point 0 and HOLD, to be confirmed; the next command returns to ACTIVE."""
        self.timed_out = True
        self._send(0, CW_HOLD)
        self._expect = ("HOLD", now)

    def hold(self) -> bool:
        """Set-point 0 and HOLD now (the rig loop's overrun), as after a command timeout;
        False (nothing sent) unless ACTIVE."""
        with self._lock:
            if not (self.running and self.passing_on) or self.timed_out:
                return False
            self._to_hold(self.clock())
            return True

    def _since_command(self, now: float) -> float:
        """Time since the last command [s]: lockstep counts the simulated time, the SYNCs
        since (a wait for a stalled controller is no time for the rig)."""
        if self.bus_settings.sync_mode == "lockstep":
            return (self.counters.sync - self._command_sync) * self.bus_settings.sync_period_s
        return now - self.last_command_time

    def check(self) -> list[str]:
        """Watchdogs (module docstring); returns the events of this call for logging."""
        events = []
        if not self.running:
            return events
        now = self.clock()
        k = self.cycle.counters if self.cycle is not None else None
        if k is not None and k["exit"] and not self.fault:
            # the kernel ended on its own: a socket error or a closed socket (it sent zero
            # and HOLD as its last frames)
            self._trip(f"the rig cycle stopped: its socket failed ({k['bus_down']} bus "
                       f"down, {k['send_errors']} send errors)", CW_HOLD)
            events.append(self.fault)
        elif k is not None and not self.fault and (ended := self.cycle.process_ended):
            # its process is gone without its last frames (killed): the bridge sends them
            self._trip(f"{ended}: set-point 0, valve HOLD", CW_HOLD)
            events.append(self.fault)
        for name, seen in self.heartbeat.items():
            dev = getattr(self.devices, name)
            if now - seen > dev.heartbeat_timeout_s and "heartbeat" not in self.fault:
                self.counters.heartbeat_losses += 1
                state = self.nmt_state.get(name)
                last = "" if state is None or state == 0x05 else \
                    f"; its last said {NMT_NAMES.get(state, hex(state))}"
                self._trip(f"heartbeat of {self._label(name)} lost: no OPERATIONAL one for "
                           f"{(now - seen) * 1e3:.0f} ms (timeout "
                           f"{dev.heartbeat_timeout_s * 1e3:.0f} ms){last}")
                events.append(self.fault)
        timeout = self.bus_settings.state_timeout_s
        waiting = self._steps[0][1] if self._steps else \
            "a known state" if self._sequence == "start" else ""
        if waiting and now - self._step_since > timeout:
            cause = (f"{self._label('valve')} did not reach {waiting} within "
                     f"{timeout * 1e3:.0f} ms ({self._sequence}; status word "
                     f"{self.status_word:#06x}: {self.valve_state})")
            self._trip(cause)
            events.append(cause)
        if self._expect is not None and now - self._expect[1] > timeout:
            cause = (f"{self._label('valve')} did not reach {self._expect[0]} within "
                     f"{timeout * 1e3:.0f} ms (status word {self.status_word:#06x}: "
                     f"{self.valve_state})")
            self._trip(cause)
            events.append(cause)
        with self._lock:  # (the cycle's own stale and front watches stand in for it)
            timed_out = self.cycle is None and self.passing_on and not self.timed_out and \
                self._since_command(now) > self.bus_settings.command_timeout_s
            if timed_out:
                self.counters.command_timeouts += 1
                self._to_hold(now)
        if timed_out:
            events.append(f"no command for {self.bus_settings.command_timeout_s * 1e3:.0f} ms:"
                          f" set-point 0, valve HOLD")
        return events
