"""The bridge's SYNC producer (CiA 301 SYNC, COB-ID 0x080): periodic or lockstep; no rclpy.

Part of :class:`canopen.master.CanBridge`, which holds the state these methods share.
``periodic`` (a rig): a deadline loop at the SYNC period, absolute deadlines, no drift,
counting a SYNC that goes out before the last sample was answered as a late answer.
``lockstep`` (a simulated rig only): the next SYNC once the last sample's command is on
the bus, or after ``lockstep_timeout_s`` (a miss). The compiled rig cycle sends its own
SYNC and none of this runs.
"""

from __future__ import annotations

import time

__all__ = ["SyncProducer"]


class SyncProducer:
    """The SYNC thread's methods of :class:`~canopen.master.CanBridge` (module docstring)."""

    def _send_sync(self) -> bool:
        # counted before it goes: its TPDOs may be taken in the receiving thread before
        # send_message returns, and their sample must know the SYNC it came from
        self._syncs_started += 1
        try:
            self.last_sync_time = time.time()  # the instant the devices sample
            self.network.send_message(0x080, b"")
            self.counters.sync += 1
            return True
        except Exception as exc:  # CanError, OSError (ENOBUFS) …
            self.counters.bus_errors += 1
            self.last_bus_error = f"SYNC: {type(exc).__name__}: {exc}"
            return False

    def _sync_loop(self) -> None:
        """The SYNC producer: a deadline loop at the period (absolute deadlines, no drift)."""
        if self.thread_setup is not None:  # its priority and CPUs (the rig loop's)
            self.thread_setup("sync")
        if self.bus_settings.sync_mode == "lockstep":
            self._lockstep_loop()
            return
        period = self.bus_settings.sync_period_s
        deadline = time.perf_counter()
        while self.running:
            deadline += period
            remaining = deadline - time.perf_counter()
            if remaining > 0.0:
                time.sleep(remaining)  # no spin: it would hold the GIL from the receivers
            if remaining < -5 * period:  # far behind (a stall): start afresh, no burst
                deadline = time.perf_counter()
            if 0 < self._answered < self.counters.samples and self.passing_on:
                self.counters.late_answers += 1  # the valve holds the previous set-point
            if not self._send_sync():
                time.sleep(period)

    @property
    def unanswered(self) -> bool:
        """The last sample passed on has had no command yet."""
        return self.passing_on and self._answered < self.counters.samples

    @property
    def passing_on(self) -> bool:
        """Samples go to ``on_sample``: the valve is ACTIVE and nothing is latched."""
        return self.active and not self.fault

    def _lockstep_loop(self) -> None:
        """Simulation: a SYNC once the last sample's command is sent (:class:`BusSettings`).

        The first SYNC waits until ``ready()`` (the node: enough subscribers of
        the measurements, so that a recorder hears the run from its first
        sample). While no sample is passed on (the valve's start sequence, a
        fault) the SYNC runs at the period.
        """
        period = self.bus_settings.sync_period_s
        timeout = self.bus_settings.lockstep_timeout_s
        while self.running and self.ready is not None and not self.ready():
            time.sleep(0.01)
        self._step_since = self.clock()  # the start sequence's time runs from the 1st SYNC
        while self.running:
            if self._activating:  # between two SYNCs, every TPDO of the last one read
                self._activating = False
                self.active = True
            if not self.passing_on:  # nothing to wait for
                time.sleep(period)
                seen = self._tpdos_seen
                if self._send_sync() and self._sequence:
                    # a sequence step: this SYNC's TPDOs are read before the next SYNC, so
                    # the valve turns ACTIVE between two SYNCs and the run's first sample
                    # is always the next SYNC's
                    deadline = time.perf_counter() + timeout
                    while self._tpdos_seen < seen + 1 + len(self.devices.inputs) and \
                            time.perf_counter() < deadline and self.running:
                        time.sleep(0.0001)
                continue
            target = self.counters.samples + 1
            self._answer.clear()
            if not self._send_sync():
                time.sleep(period)
                continue
            sent = time.perf_counter()
            deadline = sent + timeout
            tpdos = self._tpdos_seen
            while self.running and self._answered < target:
                left = deadline - time.perf_counter()
                if left <= 0.0 or not self._answer.wait(left):
                    self.counters.lockstep_misses += 1
                    # what the miss was: no sample (a SYNC or TPDO lost), or no answer
                    self.last_miss = (
                        f"SYNC {self.counters.sync}: sample {target - 1} "
                        f"{'formed' if self.counters.samples >= target else 'not formed'}, "
                        f"{self._tpdos_seen - tpdos} TPDOs after it, answered up to "
                        f"{self._answered}")
                    break
                self._answer.clear()
            else:
                waited = round((time.perf_counter() - sent) * 1e3)
                self.counters.longest_wait_ms = max(self.counters.longest_wait_ms, waited)
