"""The compiled rig cycle (ehydraulic_control.cycle) against the Python supervisor.

The kernel's per-sample work (``kernel.supervise``, ``kernel.request``,
``kernel.bad_input``) is held to :class:`ControllerCore` on the same sample
streams: the same states and causes at the same samples, zero current where
the core gives zero, and currents equal to 1e-12 of the rated current. The loop itself
(``kernel.run_cycles``) runs against a scripted device on a pair of datagram
sockets: missing samples, wrong lengths, a torn settings write, the front's
loss and a closed socket.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from busutil import SYNC_ID, answer, received
from numba import njit
from test_can import _wait

from ehydraulic_control.canopen.devices import default_device_file, load_devices
from ehydraulic_control.canopen.frames import decode_frame, encode_frame, pdo_layout
from ehydraulic_control.controller.cycle_ring import VALUES, CycleRing
from ehydraulic_control.controller.settings import (
    ControllerSettings,
    InterlockLimits,
    ReferenceSettings,
)
from ehydraulic_control.controller.supervisor import (
    CAUSE_CODES,
    STATE_CODES,
    STATES,
    ControllerCore,
)
from ehydraulic_control.controller.timing import TimingSettings
from ehydraulic_control.core.laws import PIDGains
from ehydraulic_control.cycle import blocks as b
from ehydraulic_control.cycle import kernel, libc
from ehydraulic_control.cycle.rig_cycle import (
    FILL_MARGIN_S,
    FRONT_TIMEOUT_S,
    RigCycle,
    kernel_problem,
    loop_process_command,
    reference_rows_for,
)

DEVICES = load_devices(default_device_file())
DT = 1e-3


def _cycle(rig, settings, reference_rows: int = 8192) -> RigCycle:
    # not warmed up: the twin calls the per-sample functions, which also run as Python
    # (the mutation run's NUMBA_DISABLE_JIT), while the loop's C calls need numba
    return RigCycle(DEVICES, rig, settings, valve_rated=0.01, full_scale=16384,
                    reference_rows=reference_rows)


class Twin:
    """A ControllerCore and the kernel's functions fed the same samples and requests."""

    def __init__(self, rig, settings: ControllerSettings, reference_rows: int = 8192) -> None:
        self.core = ControllerCore(rig, settings)
        self.cycle = _cycle(rig, settings, reference_rows)
        self.out = np.zeros(4)
        self.rows: list[tuple[str, int, float, float, int, int]] = []
        # per sample: the core's x_d, dx_d, e, i_unsat and the kernel's (its record)
        self.values: list[tuple[np.ndarray, np.ndarray]] = []
        self.at: dict[int, int] = {}  # sample number k → its row

    def request(self, name: str) -> tuple[bool, bool]:
        blk = self.cycle.blocks
        if name == "start":
            problem = self.cycle.prepare_run()
            ok_kernel = not problem and self._kernel_request(b.R_START)
        else:
            ok_kernel = self._kernel_request(b.REQUESTS.index(name))
        ok_core = getattr(self.core, name)()[0]
        del blk
        return ok_core, ok_kernel

    def _kernel_request(self, code: int) -> bool:
        s = self.cycle.blocks["settings"]
        s[b.S_REQUEST] = code
        return bool(kernel.request(s, self.cycle.blocks["counters"],
                                   self.cycle.blocks["state"], True))

    def apply(self, settings: ControllerSettings) -> None:
        self.core.apply(settings)
        self.cycle.apply(settings)

    def sample(self, k: int, x_p: float, p_b: float, p_t: float, bad: bool = False) -> float:
        """Both sides step; the core's x_d."""
        t = k / self.core.settings.control_rate
        blk = self.cycle.blocks
        args = (blk["settings"], blk["counters"], blk["state"])
        x_d = math.nan
        if bad:
            i_core = self.core.bad_input("a channel out of range")
            i_kernel = kernel.bad_input(*args)
        else:
            result = self.core.step(t, x_p, None, p_b, p_t, wall_time=t)
            i_core, x_d = result.i_v, result.values["x_d"]
            # the kernel's RUN index counts samples; the core's reference, t - t0
            i_kernel = kernel.supervise(*args, blk["reference"], t, x_p, p_b, p_t, self.out)
            v = result.values
            # and the velocity estimate each side took (the record's v_p)
            self.values.append((np.array([v["x_d"], v["dx_d"], v["e"], v["i_unsat"],
                                          v["v_p"]]),
                                np.r_[self.out, blk["state"][b.Z_LAST_V]]))
        counters = blk["counters"]
        self.at[k] = len(self.rows)
        self.rows.append((self.core.state, self.core.fault_code, i_core, i_kernel,
                          int(counters[b.K_STATE]), int(counters[b.K_CAUSE])))
        self.cycle.fill()
        return x_d


def _check(twin: Twin, exact: bool = False) -> None:
    """Same state and cause each sample; zero where the core gives zero; else the same
    current to 1e-12 of the rated current (the kernel's reference is taken at m·dt, the
    core's at t − t0: their last bits differ), or bit for bit when ``exact`` (a binary
    period, 2⁻¹⁰ s, makes both times exact)."""
    scale = 0.0 if exact else twin.core.rig.i_rated
    for n, (state, cause, i_core, i_kernel, k_state, k_cause) in enumerate(twin.rows):
        assert k_state == STATE_CODES[state] and k_cause == cause, (n, state, cause, k_state)
        if i_core == 0.0:
            assert i_kernel == 0.0, (n, i_kernel)
        else:
            assert abs(i_kernel - i_core) <= 1e-12 * scale, (n, i_core, i_kernel)
    # what the kernel records (x_d, ẋ_d, e, the unsaturated current, v_p) as the core has it
    tolerance = np.array([1e-12, 1e-9, 1e-12, 1e-9 * scale, 1e-12]) * (0.0 if exact else 1.0)
    for n, (core, kern) in enumerate(twin.values):
        assert np.all(np.abs(core - kern) <= tolerance), (n, core, kern)


def _stream(rig, n: int, seed: int = 1):
    """Sensor noise on the position (the piston follows the reference: :func:`_run`) and
    pressures that swing about the balance."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    x = 2e-6 * rng.standard_normal(n)
    p_b = 8e6 + 1e5 * np.sin(2 * math.pi * 5 * t)
    p_t = 8e6 * rig.A_b / rig.A_t - 1e5 * np.sin(2 * math.pi * 5 * t)
    return x, p_b, p_t


#: the laws the kernel runs besides the PID, as the tuned points use them: the valve-aware
#: law (near-IO, one sample of delay, the nominal valve, the force loop over a horizon with
#: a rate penalty and integral action) and the cascade's sampled force loop on the observer
SAMPLED_LAWS = {
    "valve_aware": dict(structure="io_linearizing", delay_samples=1, valve_bandwidth_hz=150.0,
                        horizon=4, horizon_moves=4, rate_penalty=0.1, k_i=2e6,
                        friction_slope_max=2e3),
    "cascade_sampled": dict(structure="cascade", delay_samples=2, sampled_force_loop=True,
                            velocity_estimator="observer"),
}
#: a live change of each at sample 600: gains (the state kept), or a new law (afresh)
SAMPLED_CHANGES = {"valve_aware": dict(rate_penalty=0.3, horizon=6),
                   "cascade_sampled": dict(delay_samples=1, velocity_cutoff_hz=100.0)}


@pytest.mark.parametrize("law", ["pid", *SAMPLED_LAWS])
@pytest.mark.parametrize("reference", ["tanh_step", "sine", "chirp", "excitation"])
def test_kernel_tracks_the_python_supervisor_through_every_interlock(rig, reference, law):
    pid = PIDGains(p=3.0, i=30.0, d=0.002, ff=0.018, aff=1e-5, dp=1e-8)
    settings = ControllerSettings(structure="pid", pid=pid,
                                  reference=ReferenceSettings(type=reference,
                                                              amplitude=0.004),
                                  limits=InterlockLimits(tracking_error_max=0.004,
                                                         saturation_time_max=0.02))
    if law != "pid":  # on a binary period: the same compiled law, bit for bit; these
        # pressures follow no plant, so the model-based laws saturate: a longer time allowed
        settings = replace(settings, control_rate=1024.0, **SAMPLED_LAWS[law],
                           limits=replace(settings.limits, saturation_time_max=0.5))
    # a reference table of 64 rows: the kernel's rows wrap many times in a run
    twin = Twin(rig, settings, reference_rows=64)
    x, p_b, p_t = _stream(rig, 1600)
    x[2] = 0.08  # beyond the limits while DISABLED: no interlock judges it
    p_b[3] = 30e6
    x[400:405] = 0.08  # beyond position_max (an offset on the follower): hold
    p_b[700] = 30e6  # beyond pressure_max: disable
    p_t[1450] = -2e5  # below pressure_min
    x[1000:1100] += 0.006  # a tracking error: hold
    bad = {1300}  # a channel out of range
    script = {5: "enable", 20: "start", 420: "reset", 430: "enable", 440: "start",
              720: "reset", 730: "enable", 740: "start", 900: "hold", 910: "start",
              1120: "reset", 1130: "enable", 1140: "start", 1320: "reset", 1330: "enable",
              1340: "start", 1500: "reset", 1550: "disable"}
    gains = {600: replace(settings, pid=replace(pid, p=5.0, i=10.0)) if law == "pid" else
             replace(settings, gains=replace(settings.gains, k_p=0.8 * settings.gains.k_p),
                     **SAMPLED_CHANGES[law])}
    refused = []
    follow = 0.0  # the piston one sample behind the reference
    lost = {250, 251, 252, 800, 1200}  # samples that never came: the grid goes on
    for k in range(x.size):
        if k in lost:
            continue
        if k in script:
            ok_core, ok_kernel = twin.request(script[k])
            assert ok_core == ok_kernel, (k, script[k])
            if not ok_core:
                refused.append(k)
        if k in gains:
            twin.apply(gains[k])
        x_d = twin.sample(k, follow + x[k], p_b[k], p_t[k], bad=k in bad)
        if twin.core.state in ("HOLD", "RUN"):  # (a fault's hold is where it tripped)
            follow = x_d
    _check(twin, exact=law != "pid")
    causes = {c for _, c, *_ in twin.rows}
    assert refused == [], refused
    for kind in ("position", "pressure", "tracking_error", "bad_input"):
        assert CAUSE_CODES[kind] in causes, kind
    assert twin.rows[twin.at[1450]][:2] == ("FAULT", CAUSE_CODES["pressure"])
    assert sum(r[0] == "RUN" for r in twin.rows) > 500
    assert refused == [], refused


def test_kernel_trips_on_saturation_and_refuses_as_the_core_does(rig):
    settings = ControllerSettings(structure="pid", pid=PIDGains(p=400.0),
                                  limits=InterlockLimits(tracking_error_max=0.05,
                                                         saturation_time_max=0.02))
    twin = Twin(rig, settings)
    x, p_b, p_t = _stream(rig, 200)
    for k in range(200):
        if k == 2:  # before any sample: both refuse
            assert twin.request("start") == (False, False)
            assert twin.request("reset") == (False, False)
        if k == 10:
            assert twin.request("enable") == (True, True)
            assert twin.request("enable") == (False, False)
        if k == 12:
            assert twin.request("start") == (True, True)
        twin.sample(k, x[k] - 0.01 if k > 30 else x[k], p_b[k], p_t[k])
    _check(twin)
    assert twin.core.fault_code == CAUSE_CODES["saturation"]


def test_every_limit_is_inclusive_on_both_sides_as_the_core_has_it(rig):
    """A sample exactly at a limit passes and one just beyond it, on either side, trips,
    in the kernel as in the core: position, both pressures, the tracking error, and the
    saturation time (its limit chosen so that t − t_sat equals it bit for bit)."""
    lo, hi, p_lo, p_hi = -0.0625, 0.0625, 1.0e6, 20.0e6  # exact in binary
    k_sat0, k_sat1 = 60, 75  # the saturation begins at k_sat0, reaches its limit at k_sat1
    sat_max = k_sat1 * DT - k_sat0 * DT
    settings = ControllerSettings(
        structure="pid", reference=ReferenceSettings(type="hold"),
        limits=InterlockLimits(position_min=lo, position_max=hi, pressure_min=p_lo,
                               pressure_max=p_hi, tracking_error_max=0.004,
                               saturation_time_max=sat_max))
    p_t0 = 8e6 * rig.A_b / rig.A_t
    beyond = {"position below": (math.nextafter(lo, -1.0), 8e6, p_t0),
              "position above": (math.nextafter(hi, 1.0), 8e6, p_t0),
              "p_b below": (0.0, math.nextafter(p_lo, 0.0), p_t0),
              "p_b above": (0.0, math.nextafter(p_hi, 1e9), p_t0),
              "p_t below": (0.0, 8e6, math.nextafter(p_lo, 0.0)),
              "p_t above": (0.0, 8e6, math.nextafter(p_hi, 1e9))}
    for name, (x, pb, pt) in beyond.items():
        twin = Twin(rig, settings)
        twin.sample(0, 0.0, 8e6, p_t0)
        assert twin.request("enable") == (True, True)
        k = 1
        for at in ((lo, 8e6, p_t0), (hi, 8e6, p_t0), (0.0, p_lo, p_t0), (0.0, p_hi, p_t0),
                   (0.0, 8e6, p_lo), (0.0, 8e6, p_hi)):  # each limit exactly: no trip
            twin.sample(k, *at)
            k += 1
        assert twin.core.state == "HOLD", (name, twin.core.fault_message)
        twin.sample(k, x, pb, pt)
        assert twin.core.state == "FAULT", name
        _check(twin)
    # the tracking error and the saturation time, in RUN on the hold reference at 0
    twin = Twin(rig, settings)
    twin.sample(0, 0.0, 8e6, p_t0)
    assert twin.request("enable") == (True, True)
    twin.sample(1, 0.0, 8e6, p_t0)
    assert twin.request("start") == (True, True)
    k = 2
    for x in (0.004, -0.004, 0.0):  # the tracking limit exactly: no trip
        twin.sample(k, x, 8e6, p_t0)
        # the periods since the start's sample: the row the front fills the table from
        assert twin.cycle.blocks["counters"][b.K_RUN_INDEX] == k - 1
        k += 1
    assert twin.core.state == "RUN"
    while k < k_sat0:
        twin.sample(k, 0.0, 8e6, p_t0)
        k += 1
    while k <= k_sat1:  # saturated from k_sat0 on, t − t_sat reaches the limit: no trip
        twin.sample(k, 0.0039, 8e6, p_t0)  # within the tracking limit, but saturating
        assert twin.core.state == "RUN", (k, twin.core.fault_message)
        k += 1
    twin.sample(k, 0.0039, 8e6, p_t0)
    assert twin.core.fault_code == CAUSE_CODES["saturation"]
    _check(twin)
    fresh = Twin(rig, settings)
    fresh.sample(0, 0.0, 8e6, p_t0)
    fresh.request("enable")
    fresh.sample(1, 0.0, 8e6, p_t0)
    fresh.request("start")
    fresh.sample(2, math.nextafter(0.004, 1.0), 8e6, p_t0)  # just beyond: trips
    assert fresh.core.fault_code == CAUSE_CODES["tracking_error"]
    _check(fresh)


@pytest.mark.parametrize("cause", ["tracking_error", "saturation"])
def test_a_trip_inside_a_driven_sample_with_the_disable_action_zeroes_that_sample(rig, cause):
    """Tracking and saturation are judged after the law ran: with their action disable,
    the sample that trips already sends zero, in the kernel as in the core."""
    # the tracking case moves (the trip's x_d is not where it was enabled)
    reference = ReferenceSettings(type="hold") if cause == "saturation" else \
        ReferenceSettings(type="sine", amplitude=0.002)
    settings = ControllerSettings(
        structure="pid", reference=reference,
        limits=InterlockLimits(tracking_error_max=0.004, tracking_action="disable",
                               saturation_time_max=0.005, saturation_action="disable"))
    p_t0 = 8e6 * rig.A_b / rig.A_t
    twin = Twin(rig, settings)
    twin.sample(0, 0.0, 8e6, p_t0)
    assert twin.request("enable") == (True, True)
    twin.sample(1, 0.0, 8e6, p_t0)
    assert twin.request("start") == (True, True)
    x = 0.005 if cause == "tracking_error" else 0.0039  # beyond, or saturating within
    k = 2
    while twin.core.state == "RUN" and k < 40:
        twin.sample(k, x, 8e6, p_t0)
        k += 1
    assert twin.core.fault_code == CAUSE_CODES[cause]
    assert twin.rows[-1][2] == 0.0  # the tripping sample's own current
    _check(twin)


def test_a_current_exactly_at_the_rating_counts_as_saturated(rig):
    """|u| equal to the rated current (p = 1 A/m, e = 10 mm: 0.01 A bit for bit) starts
    the saturation time as one beyond it does; it trips after saturation_time_max."""
    settings = ControllerSettings(structure="pid", pid=PIDGains(p=1.0, i=0.0, d=0.0,
                                                                 ff=0.0),
                                  limits=InterlockLimits(saturation_time_max=0.002,
                                                         tracking_error_max=0.05))
    p_t0 = 8e6 * rig.A_b / rig.A_t
    twin = Twin(rig, settings)
    twin.sample(0, 0.0, 8e6, p_t0)
    assert twin.request("enable") == (True, True)
    for k in range(1, 8):
        twin.sample(k, -0.01, 8e6, p_t0)
    assert twin.values[1][1][3] == rig.i_rated  # the kernel's u: the rating exactly
    assert twin.core.fault_code == CAUSE_CODES["saturation"]
    _check(twin)


def test_the_hold_of_a_stopped_front_has_no_acceleration_feedforward(rig):
    """The sample whose row the front has not written holds at rest: with the PID's
    acceleration feedforward on, its current is the next held sample's."""
    settings = ControllerSettings(structure="pid", pid=PIDGains(p=3.0, i=0.0, d=0.0,
                                                                 ff=0.018, aff=1e-3),
                                  reference=ReferenceSettings(type="sine",
                                                              amplitude=0.001))
    p_t0 = 8e6 * rig.A_b / rig.A_t
    twin = Twin(rig, settings, reference_rows=64)
    twin.sample(0, 0.0, 8e6, p_t0)
    twin.request("enable")
    twin.sample(1, 0.0, 8e6, p_t0)
    blk = twin.cycle.blocks
    assert twin.cycle.prepare_run() == ""
    blk["settings"][b.S_REQUEST] = b.R_START
    assert kernel.request(blk["settings"], blk["counters"], blk["state"], True) == 1
    blk["counters"][b.K_REF_WRITTEN] = 3
    out = np.zeros(4)
    currents = [kernel.supervise(blk["settings"], blk["counters"], blk["state"],
                                 blk["reference"], (2 + m) * DT, 1e-4, 8e6, p_t0, out)
                for m in range(6)]
    assert STATES[int(blk["counters"][b.K_STATE])] == "FAULT"
    assert currents[3] == currents[4] == currents[5], currents  # m = 3 held, then held


def test_a_request_of_no_known_code_is_refused_in_every_state(rig):
    """Codes 0 (none) and past the last are refused and change nothing."""
    settings = ControllerSettings(structure="pid", limits=InterlockLimits(
        tracking_error_max=0.004, tracking_action="hold"))
    p_t0 = 8e6 * rig.A_b / rig.A_t
    twin = Twin(rig, settings)
    twin.sample(0, 0.0, 8e6, p_t0)
    blk = twin.cycle.blocks
    k = 1
    for step in (None, "enable", "start", "track"):
        if step == "track":
            twin.sample(k, 0.01, 8e6, p_t0)
            k += 1
        elif step is not None:
            assert twin.request(step) == (True, True)
            twin.sample(k, 0.0, 8e6, p_t0)
            k += 1
        if twin.core.state == "HOLD":
            assert twin.cycle.prepare_run() == ""  # rows written: a start would be taken
        blk["counters"][b.K_REF_WRITTEN] = max(blk["counters"][b.K_REF_WRITTEN], 10)
        before = (blk["counters"].copy(), blk["state"].copy())
        for code in (b.R_NONE, len(b.REQUESTS), len(b.REQUESTS) + 5):
            blk["settings"][b.S_REQUEST] = code
            assert kernel.request(blk["settings"], blk["counters"], blk["state"], True) == 0
            np.testing.assert_array_equal(blk["counters"], before[0])
            np.testing.assert_array_equal(blk["state"], before[1])
        # a start straight to the kernel, rows written: taken in HOLD only
        trial = {name: part.copy() for name, part in blk.items()}
        trial["settings"][b.S_REQUEST] = b.R_START
        taken = kernel.request(trial["settings"], trial["counters"], trial["state"], True)
        assert taken == (twin.core.state == "HOLD"), (step, twin.core.state)


def test_bad_input_trips_only_in_hold_and_run(rig):
    """A channel out of range while DISABLED changes nothing; in HOLD it trips with the
    input action; in FAULT the first cause stays (kernel and core alike)."""
    settings = ControllerSettings(structure="pid")
    p_t0 = 8e6 * rig.A_b / rig.A_t
    twin = Twin(rig, settings)
    twin.sample(0, 0.0, 8e6, p_t0)
    twin.sample(1, 0.0, 8e6, p_t0, bad=True)
    assert twin.core.state == "DISABLED" and twin.rows[-1][4] == STATE_CODES["DISABLED"]
    assert twin.request("enable") == (True, True)
    twin.sample(2, 0.0, 8e6, p_t0)
    twin.sample(3, 0.0, 8e6, p_t0, bad=True)
    assert twin.core.fault_code == CAUSE_CODES["bad_input"]
    twin.sample(4, 0.0, 8e6, p_t0, bad=True)
    _check(twin)


def test_start_needs_a_reference_row_and_a_front_that_keeps_up(rig):
    """Start needs one row of the reference written (exactly one is enough); in RUN a
    sample whose row the front has not written yet, or has written over already, holds
    with cause external; the last row written and the oldest still there run."""
    settings = ControllerSettings(structure="pid", reference=ReferenceSettings(
        type="sine", amplitude=0.001))
    p_t0 = 8e6 * rig.A_b / rig.A_t
    rows = 64
    for case in ("no row", "one row", "front stops", "front a table ahead"):
        twin = Twin(rig, settings, reference_rows=rows)
        twin.sample(0, 0.0, 8e6, p_t0)
        assert twin.request("enable") == (True, True)
        twin.sample(1, 0.0, 8e6, p_t0)
        blk = twin.cycle.blocks
        k = blk["counters"]
        assert twin.cycle.prepare_run() == ""
        if case in ("no row", "one row"):
            k[b.K_REF_WRITTEN] = 0 if case == "no row" else 1
            blk["settings"][b.S_REQUEST] = b.R_START
            taken = kernel.request(blk["settings"], k, blk["state"], True)
            assert taken == (case == "one row"), case
            continue
        blk["settings"][b.S_REQUEST] = b.R_START
        assert kernel.request(blk["settings"], k, blk["state"], True) == 1
        out = np.zeros(4)
        n = 2
        if case == "front stops":  # rows 0..9 written: m = 0..8 run, m = 11 holds
            k[b.K_REF_WRITTEN] = 10
            for m in (*range(9), 11):  # (9 and 10 never came: the time jumps past 10)
                kernel.supervise(blk["settings"], k, blk["state"], blk["reference"],
                                 (n + m) * DT, 0.0, 8e6, p_t0, out)
                expect = "RUN" if m < 10 else "FAULT"
                assert STATES[int(k[b.K_STATE])] == expect, (case, m)
            # it holds where it was enabled, at rest: x_d, and ẋ_d zero
            assert out[0] == blk["state"][b.Z_HOLD_X] and out[1] == 0.0
        else:  # the front wrote rows up to 200: m = 200 - rows still there, one less not
            k[b.K_REF_WRITTEN] = 200
            kernel.supervise(blk["settings"], k, blk["state"], blk["reference"],
                             (n + 200 - rows) * DT, 0.0, 8e6, p_t0, out)
            assert STATES[int(k[b.K_STATE])] == "RUN"
            kernel.supervise(blk["settings"], k, blk["state"], blk["reference"],
                             (n + 199 - rows) * DT, 0.0, 8e6, p_t0, out)
            assert STATES[int(k[b.K_STATE])] == "FAULT"
        assert int(k[b.K_CAUSE]) == CAUSE_CODES["external"], case


@pytest.mark.skipif(__import__("numba").config.DISABLE_JIT,
                    reason="the kernels run as Python (the mutation run)")
def test_the_per_sample_functions_compile_without_the_gil_and_cached():
    """The loop's thread must never take the interpreter: each per-sample function is a
    nopython dispatcher with nogil and an on-disk cache (the mutation run executes them
    as Python, where a decorator's options cannot show; this test holds them)."""
    for fn in (kernel._trip, kernel._enter_hold, kernel.request, kernel.supervise,
               kernel.bad_input):
        assert fn.targetoptions.get("nogil") is True, fn
        assert fn.targetoptions.get("nopython") is True, fn
        assert type(fn._cache).__name__ == "FunctionCache", fn  # NullCache without cache


#: how to reach each state: the samples' (x_p, p_b) offsets and the requests before them
STATES_REACHED = {
    "DISABLED before any sample": None,
    "DISABLED": [],
    "HOLD": ["enable"],
    "RUN": ["enable", "start"],
    "FAULT, holding": ["enable", "start", "track"],  # tracking error: tracking_action hold
    "FAULT, disabled": ["enable", "start", "pressure"],  # pressure: pressure_action disable
}


@pytest.mark.parametrize("request_name", ["enable", "start", "hold", "disable", "reset"])
@pytest.mark.parametrize("where", list(STATES_REACHED))
def test_every_request_in_every_state_is_taken_or_refused_as_the_core_does(rig, where,
                                                                          request_name):
    settings = ControllerSettings(structure="pid", limits=InterlockLimits(
        tracking_error_max=0.004, tracking_action="hold", pressure_action="disable"))
    twin = Twin(rig, settings)
    x, p_b, p_t = _stream(rig, 40)
    k = 0
    steps = STATES_REACHED[where]
    if steps is not None:
        twin.sample(k, x[k], p_b[k], p_t[k])
        for step in steps:
            k += 1
            if step in ("track", "pressure"):
                twin.sample(k, x[k] + (0.01 if step == "track" else 0.0),
                            30e6 if step == "pressure" else p_b[k], p_t[k])
            else:
                assert twin.request(step) == (True, True), step
                twin.sample(k, x[k], p_b[k], p_t[k])
    state = twin.core.state
    assert where.startswith(state), (where, state)
    ok_core, ok_kernel = twin.request(request_name)
    assert ok_kernel == ok_core, (where, request_name)
    for n in range(k + 1, k + 6):  # what each side does after it
        twin.sample(n, x[n], p_b[n], p_t[n])
    _check(twin)
    k_state = STATES[int(twin.cycle.blocks["counters"][b.K_STATE])]
    assert k_state == twin.core.state, (where, request_name, k_state, twin.core.state)


def test_enable_needs_a_fresh_sample_on_both_sides(rig):
    settings = ControllerSettings(structure="pid", limits=InterlockLimits(stale_periods=5))
    twin = Twin(rig, settings)
    twin.sample(0, 0.0, 8e6, 8e6 * rig.A_b / rig.A_t)
    late = 6 * DT + 1e-6  # past stale_periods since that sample
    assert not twin.core.enable(now=late)[0]
    s = twin.cycle.blocks["settings"]
    s[b.S_REQUEST] = b.R_ENABLE
    blk = twin.cycle.blocks
    assert kernel.request(s, blk["counters"], blk["state"], False) == 0
    assert kernel.request(s, blk["counters"], blk["state"], True) == 1


def test_a_trip_request_latches_its_cause_and_action_as_the_core_does(rig):
    for action in ("hold", "disable"):
        twin = Twin(rig, ControllerSettings(structure="pid"))
        twin.sample(0, 0.001, 8e6, 8e6 * rig.A_b / rig.A_t)
        assert twin.request("enable") == (True, True)
        twin.sample(1, 0.001, 8e6, 8e6 * rig.A_b / rig.A_t)
        twin.core.trip("the bridge tripped", action, "external")
        s, blk = twin.cycle.blocks["settings"], twin.cycle.blocks
        s[b.S_REQUEST], s[b.S_REQUEST_ARG] = b.R_TRIP, b.ACTION_CODES[action]
        s[b.S_REQUEST_CAUSE] = CAUSE_CODES["external"]
        assert kernel.request(s, blk["counters"], blk["state"], True) == 1
        k = blk["counters"]
        assert (k[b.K_STATE], k[b.K_CAUSE], k[b.K_ACTION]) == (
            STATE_CODES["FAULT"], CAUSE_CODES["external"], b.ACTION_CODES[action])
        for n in range(2, 8):  # a hold action holds where it tripped, disable gives zero
            twin.sample(n, 0.001 + 1e-4 * n, 8e6, 8e6 * rig.A_b / rig.A_t)
        _check(twin)
        k[b.K_HELD] = 3  # a reset clears the cause, the action and the held count
        s[b.S_REQUEST] = b.R_RESET
        assert kernel.request(s, blk["counters"], blk["state"], True) == 1
        assert (k[b.K_STATE], k[b.K_CAUSE], k[b.K_ACTION], k[b.K_HELD]) == (
            STATE_CODES["DISABLED"], 0, 0, 0)


def test_the_kernel_refuses_the_laws_it_does_not_run(rig):
    # the continuous near-IO (no sample of delay) and the force loop run in Python only
    assert "not its continuous form" in kernel_problem(ControllerSettings())
    with pytest.raises(ValueError, match="runs io_linearizing as the sample-rate law"):
        RigCycle(DEVICES, rig, ControllerSettings(), valve_rated=0.01, full_scale=16384)
    assert "not structure 'force'" in kernel_problem(
        ControllerSettings(structure="force", delay_samples=1))
    for structure in ("pid", "io_linearizing", "cascade"):
        assert kernel_problem(ControllerSettings(structure=structure, delay_samples=1)) == ""
    c = RigCycle(DEVICES, rig, ControllerSettings(structure="pid"), 0.01, 16384)
    with pytest.raises(ValueError, match="SYNC period"):
        c.apply(ControllerSettings(structure="pid", control_rate=2000.0))


def test_a_kernel_that_does_not_compile_refuses_to_start_naming_the_law(rig, monkeypatch):
    c = RigCycle(DEVICES, rig, ControllerSettings(structure="pid"), 0.01, 16384)

    def broken(*args):
        raise TypeError("Failed in nopython mode pipeline\nmore lines")

    monkeypatch.setattr(kernel, "supervise", broken)
    with pytest.raises(RuntimeError) as err:
        c.start(0, 0)
    assert str(err.value) == ("the rig cycle's kernel for law pid does not compile: "
                              "TypeError: Failed in nopython mode pipeline")
    assert not c.running


def test_the_codec_agrees_with_canopen_on_every_pdo_of_the_device_file():
    import canopen

    for dev in DEVICES.all:
        node = canopen.RemoteNode(dev.node_id, str(dev.eds))
        for kind, pdos in (("tpdo", dev.tpdo), ("rpdo", dev.rpdo)):
            for pdo in pdos:
                m = getattr(node, kind)[pdo.number]
                m.clear()
                for index, sub, _ in pdo.entries:
                    m.add_variable(index, sub)
                for values in ([1, -1, 300][:len(pdo.entries)],
                               [-32768 if g else 65535 for g in pdo.signed]):
                    for var, v in zip(m.map, values, strict=True):
                        var.raw = v
                    layout = pdo_layout(pdo)
                    assert layout.encode(values) == bytes(m.data)
                    assert layout.decode(m.data) == [int(v.raw) for v in m.map]
    assert decode_frame(encode_frame(0x181, b"\x01\x02")) == (0x181, b"\x01\x02")
    with pytest.raises(ValueError, match="16 bytes"):
        decode_frame(b"\x00" * 15)


# ---------------------------------------------------------------- the loop on sockets

IO_TPDO = DEVICES.io.tpdo[0]
VALVE_TPDO = DEVICES.valve.tpdo[0]
RPDO = DEVICES.valve.rpdo[0]


class Device(threading.Thread):
    """The input module and the valve on datagram sockets: every SYNC gets a TPDO of each
    (the position ``x`` [m], mid-range pressures) unless ``silent``; ``garbage`` adds a
    TPDO one byte long. Keeps the set-point frames it receives."""

    STEP, WRAP = 1e-4, 500  # numbered: [m] per SYNC (16 counts), the count wraps at 50 mm

    def __init__(self, sock: socket.socket, out: socket.socket) -> None:
        super().__init__(daemon=True)
        self.sock, self.out = sock, out
        self.x = 0.001
        self.silent = False
        self.garbage = False
        self.hold_back = 0  # n > 0: every n-th SYNC's answer goes out with the next one's
        self.skip = 0  # the next this many SYNCs get no answer at all
        self.numbered = False  # position = the SYNC's number × STEP (which SYNC it answers)
        self.held_back = 0
        self._held: list[bytes] = []
        self.syncs = 0
        self.setpoints: list[tuple[int, int]] = []  # (control word, counts)
        self.running = True

    def run(self) -> None:
        command = pdo_layout(RPDO)
        for cid, data in received(self.sock, lambda: self.running):
            if cid == RPDO.cob_id:
                self.setpoints.append(tuple(command.decode(data)))
                continue
            if cid != SYNC_ID:
                continue
            self.syncs += 1
            if self.silent:
                continue
            if self.skip:
                self.skip -= 1
                continue
            frames = answer(self.syncs % self.WRAP * self.STEP if self.numbered else self.x)
            if self.garbage:
                frames.append(encode_frame(IO_TPDO.cob_id, b"\x01"))
            if self.hold_back and self.syncs % self.hold_back == 0:
                self._held, self.held_back = frames, self.held_back + 1
                continue
            try:
                for frame in [*self._held, *frames]:
                    self.out.send(frame)
            except OSError:
                pass
            self._held = []


@pytest.fixture
def loop(rig):
    """A RigCycle on two datagram socket pairs with a :class:`Device` on the far ends."""
    made = []

    def make(settings: ControllerSettings | None = None, serve: bool = True, **kw):
        # stale data after a second of silence: the Device is a Python thread, which a
        # loaded machine stalls for tens of SYNCs (a silence test waits for it)
        settings = settings or ControllerSettings(
            structure="pid", limits=InterlockLimits(stale_periods=1000),
            reference=ReferenceSettings(amplitude=1e-4))
        c = RigCycle(DEVICES, rig, settings, 0.01, 16384, **({"late_limit": 10**9} | kw))
        to_kernel, from_device = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        from_kernel, to_device = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        device = Device(to_device, from_device)
        device.start()
        c.start(to_kernel.fileno(), from_kernel.fileno(), serve=serve)
        made.append((c, device, (to_kernel, from_device, from_kernel, to_device)))
        return c, device, to_kernel

    yield make
    for c, device, sockets in made:
        c.stop()
        device.running = False
        device.join(1.0)
        for s in sockets:
            s.close()
        c.ring.release()


def test_the_loop_answers_every_sample_and_records_it(loop):
    c, device, _ = loop()
    assert _wait(lambda: c.counters["syncs"] > 20, 10.0)
    assert c.counters["samples"] == 0  # not armed: nothing is passed on
    c.arm(True)
    assert _wait(lambda: c.counters["samples"] > 50, 10.0)
    assert c.request(b.R_ENABLE) and c.state == "HOLD"
    ok, why = c.start_reference()
    assert ok, str((why, {k: v for k, v in c.counters.items() if v}))  # the trip's cause
    assert _wait(lambda: c.counters["samples"] > 400, 10.0)
    c.arm(False)
    time.sleep(0.05)
    k = c.counters
    assert k["wrong_length"] == 0 and k["status_word"] == 0x0F
    # every sample answered with the law's current under CW_ACTIVE, and recorded
    active = [s for s in device.setpoints if s[0] == kernel.CW_ACTIVE]
    assert len(active) == k["commands"] == k["samples"]
    assert c.ring.written == k["samples"]
    stamps, rows = c.ring.read()
    assert np.all(np.diff(stamps) % c.period_ns == 0)  # on the SYNC grid
    assert np.all(rows[:, 0] == pytest.approx(device.x, abs=1e-5))
    assert c.state == "RUN", c.counters


def test_the_loop_in_a_process_of_its_own_answers_records_and_ends_with_zero_and_hold(loop):
    """The kernel in its own process (cycle.loop_process): the front's requests, settings
    and reference reach it through the shared blocks, its cycles come back in the ring,
    and a stop ends it at a boundary with zero and HOLD."""
    c, device, _ = loop(loop_process=TimingSettings())
    pid = c.native_id
    assert pid and pid != os.getpid() and os.path.exists(f"/proc/{pid}")
    assert c.loop_report["fifo_loop"] == "off"  # what the child's OS granted, handed back
    c.arm(True)
    assert _wait(lambda: c.counters["samples"] > 50, 10.0)
    assert c.request(b.R_ENABLE) and c.state == "HOLD"
    ok, why = c.start_reference()
    assert ok, why
    c.apply(replace(c.settings, pid=replace(c.settings.pid, p=c.settings.pid.p * 2)))
    assert _wait(lambda: c.counters["samples"] > 400, 10.0)
    assert c.state == "RUN", c.counters
    stamps, rows = c.ring.read()
    assert len(stamps) > 300 and np.all(np.diff(stamps) % c.period_ns == 0)
    p_column = VALUES + kernel.RECORD.index("pid.p")
    assert rows[-1, p_column] == c.settings.pid.p  # the live change reached it
    process = c._process
    c.stop()
    assert process.returncode == 0 and not c.running and c.counters["exit"] == 1
    syncs = device.syncs
    time.sleep(0.05)
    assert device.syncs == syncs  # no SYNC after it (the bridge sends the disable)


def test_the_front_killed_the_loop_holds_and_its_record_stays_readable(rig):
    """SIGKILL of the front (loop_front_check.py, whose loop runs in its own process):
    the loop goes on, its front watch trips HOLD (cause external, action hold), the
    ring holds every cycle up to and past the kill, and a SIGTERM ends the orphan with
    set-point 0 and HOLD."""
    to_kernel, from_device = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    from_kernel, to_device = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    device = Device(to_device, from_device)
    device.start()
    front = subprocess.Popen([sys.executable, str(Path(__file__).with_name(
        "loop_front_check.py")), str(to_kernel.fileno()), str(from_kernel.fileno())],
        stdout=subprocess.PIPE, text=True, pass_fds=(to_kernel.fileno(), from_kernel.fileno()))
    said = {}
    try:
        said = json.loads(front.stdout.readline())
        assert said["enabled"], said
        ring = CycleRing.attach(said["ring"])
        state, cause = (VALUES + kernel.RECORD.index(n) for n in ("state", "cause"))
        front.kill()
        front.wait()
        before = len(device.setpoints)
        assert _wait(lambda: len(device.setpoints) > before + 500, 10.0)  # it goes on
        stamps, rows = ring.read()
        assert np.all(np.diff(stamps) > 0)  # every cycle: DISABLED, HOLD, then FAULT
        states = rows[:, state]
        held = np.flatnonzero(states == STATE_CODES["HOLD"])
        faulted = np.flatnonzero(states == STATE_CODES["FAULT"])
        assert held.size and faulted.size and held[-1] < faulted[0] and \
            faulted[-1] == len(states) - 1, states
        assert rows[-1, cause] == CAUSE_CODES["external"]
        assert device.setpoints[-1][0] == kernel.CW_ACTIVE  # held by the law, not dropped
        os.kill(said["loop_pid"], signal.SIGTERM)
        assert _wait(lambda: not os.path.exists(f"/proc/{said['loop_pid']}/stat") or
                     open(f"/proc/{said['loop_pid']}/stat").read().split(")")[1].split()[0]
                     == "Z", 10.0)
        assert _wait(lambda: device.setpoints[-1] == (kernel.CW_HOLD, 0), 10.0)
    finally:
        front.kill()
        if "loop_pid" in said and os.path.exists(f"/proc/{said['loop_pid']}"):
            os.kill(said["loop_pid"], signal.SIGKILL)
        if "ring" in said and os.path.exists(said["ring"]):
            os.unlink(said["ring"])  # its owner was killed before it could
        device.running = False
        device.join(1.0)
        for s in (to_kernel, from_device, from_kernel, to_device):
            s.close()


def test_a_late_sample_keeps_its_own_stamp(loop):
    """Every 7th SYNC's TPDOs come after the next SYNC: each is late, and answers its own
    SYNC (stamped on the grid without a gap), not the next one."""
    c, device, _ = loop()
    c.arm(True)
    assert _wait(lambda: c.counters["samples"] > 10, 10.0)
    device.hold_back = 7
    assert _wait(lambda: device.held_back > 60, 10.0)
    device.hold_back = 0
    held = device.held_back
    syncs = c.counters["syncs"]
    # the last held one answered
    assert _wait(lambda: c.counters["syncs"] > syncs + 20, 10.0)
    c.arm(False)
    k = c.counters
    stamps, _ = c.ring.read()
    gaps = int(np.sum(np.diff(stamps) != c.period_ns))
    assert gaps <= k["lost"]  # a gap only where a sample was counted lost
    assert k["lost"] <= held // 4  # one SYNC late is no loss (a loaded machine adds some)
    assert k["late"] >= held - 2 * k["lost"]


def test_a_skipped_answer_is_counted_lost_and_the_next_ones_answer_their_own_sync(loop):
    """The device skips one SYNC, five times, and answers every other one at once with
    the SYNC's number in its position: each skip is counted lost, and afterwards the
    samples are stamped with their own SYNC again (without the recovery they kept
    answering the SYNC before theirs, four of them behind after five skips)."""
    c, device, _ = loop()
    device.numbered = True
    c.arm(True)
    assert _wait(lambda: c.counters["samples"] > 20, 10.0)
    for _ in range(5):
        before = c.counters
        device.skip = 1
        assert _wait(lambda b0=before: c.counters["samples"] > b0["samples"] + 40, 10.0)
    lost = c.counters["lost"]
    assert lost >= 5, c.counters
    c.ring.read()  # from here on
    n = c.counters["samples"]
    assert _wait(lambda: c.counters["samples"] > n + 60, 10.0)
    stamps, rows = c.ring.read()
    # the SYNC each row answered (the device's count) against the one it was stamped with
    answered = np.round(rows[-50:, 0] / Device.STEP).astype(int)
    stamped = (stamps[-50:] - c.counters["start_ns"]) // c.period_ns + 1
    offset = (answered - stamped + Device.WRAP // 2) % Device.WRAP - Device.WRAP // 2
    # a loaded machine can make the device lag for a while: most rows, not all
    assert np.mean(offset == np.median(offset)) > 0.5 and np.median(offset) == 0, offset


def test_wrong_lengths_are_counted_and_silence_trips_with_zero_current(loop):
    c, device, _ = loop()
    device.garbage = True
    c.arm(True)
    assert _wait(lambda: c.counters["samples"] > 30, 10.0)
    assert c.request(b.R_ENABLE)
    assert _wait(lambda: c.counters["wrong_length"] > 30, 10.0)
    assert c.counters["samples"] <= c.counters["syncs"]  # a short TPDO is no sample
    device.silent = True
    assert _wait(lambda: c.state == "FAULT", 10.0)
    assert c.counters["cause"] == CAUSE_CODES["stale_data"]
    assert _wait(lambda: device.setpoints[-1] == (kernel.CW_ACTIVE, 0), 10.0)


def test_a_silent_front_trips_hold(loop):
    c, _, _ = loop(front_timeout_s=0.05, serve=False)
    c.arm(True)
    assert _wait(lambda: c.counters["samples"] > 10, 10.0)
    c.beat()
    assert c.request(b.R_ENABLE)
    assert _wait(lambda: c.state == "FAULT", 10.0)  # no beat for 50 ms
    k = c.counters
    assert k["cause"] == CAUSE_CODES["external"] and k["front_lost"] == 1
    assert k["action"] == b.ACTION_CODES["hold"]


def test_a_stalled_front_trips_its_watch_before_the_reference_runs_dry(loop):
    """The front fills the reference past its watch: a front that stops (no beat, no
    fill) is named by the watch, with the run's reference still in the table."""
    c, _, _ = loop(front_timeout_s=0.2, serve=False)
    assert c.fill_ahead_s > 0.2
    assert c.blocks["reference"].shape[0] >= (c.fill_ahead_s + 1.0) / DT
    c.arm(True)
    assert _wait(lambda: c.counters["samples"] > 10, 10.0)
    c.beat()
    assert c.request(b.R_ENABLE)
    ok, why = c.start_reference()  # fills ahead once; nothing fills or beats after it
    assert ok, why
    assert _wait(lambda: c.state == "FAULT", 10.0)
    k = c.counters
    assert k["cause"] == CAUSE_CODES["external"] and k["front_lost"] == 1
    assert k["run_index"] < k["ref_written"]  # not dry: the watch tripped first


def test_the_loop_process_runs_the_fronts_own_copy_of_the_package(tmp_path):
    """Whatever folder the front was started in: another ``ehydraulic_control`` there
    (a checkout, when the front is the installed copy) is not the one the loop imports,
    which would run other code from another numba cache (a cold one: a compile in the
    start-up's time)."""
    fake = tmp_path / "ehydraulic_control"
    fake.mkdir()
    (fake / "__init__.py").write_text("raise ImportError('the copy in the working folder')\n")
    argv, env = loop_process_command()
    assert argv[-2:] == ["-m", "ehydraulic_control.cycle.loop_process"]
    done = subprocess.run([*argv[:-2], "-c", "import ehydraulic_control, sys; "
                           "print(ehydraulic_control.__file__)"], env=env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-500:]
    assert Path(done.stdout.strip()).parent == Path(b.__file__).resolve().parent.parent


def test_the_reference_table_holds_the_fill_ahead_at_any_rate(rig):
    for rate in (1000.0, 2000.0, 5000.0):
        for timeout in (FRONT_TIMEOUT_S, 10.0):
            rows = reference_rows_for(rate, timeout)
            assert rows >= (timeout + FILL_MARGIN_S + 1.0) * rate


def test_a_closed_socket_sends_zero_and_hold_and_ends_the_loop(loop):
    c, device, to_kernel = loop()
    c.arm(True)
    assert _wait(lambda: c.counters["samples"] > 10, 10.0)
    assert c.request(b.R_ENABLE)
    to_kernel.close()  # the kernel's receiving socket
    assert _wait(lambda: not c.running, 10.0)
    k = c.counters
    assert k["bus_down"] == 1 and k["state"] == STATE_CODES["FAULT"]
    assert _wait(lambda: device.setpoints[-1] == (kernel.CW_HOLD, 0), 10.0)


@njit(nogil=True)
def _hammer(block, scratch, n: int) -> None:
    """n writes of the value v to every field, field by field, under the lock's protocol
    (memcpy of nothing: the compiler keeps the seq stores where they are)."""
    for v in range(1, n + 1):
        block[0] += 1.0
        libc.memcpy(scratch.ctypes, block.ctypes, 0)
        for j in range(1, block.shape[0]):
            block[j] = v
        libc.memcpy(scratch.ctypes, block.ctypes, 0)
        block[0] += 1.0


@njit(nogil=True)
def _reader(block, applied, scratch, counters, last: float) -> tuple[int, int]:
    """Takes until the copy holds the write whose sequence is ``last``; (taken, mixed:
    copies holding two writes)."""
    taken = mixed = 0
    while applied[0] != last:
        if kernel._take_settings(block, applied, scratch, counters):
            taken += 1
            for j in range(2, applied.shape[0]):
                if applied[j] != applied[1]:
                    mixed += 1
                    break
    return taken, mixed


def test_a_torn_settings_write_is_never_taken():
    """A compiled writer and the kernel's reader on both cores at once: no copy the
    reader takes mixes two writes. The reader runs until it holds the last write, not
    for a count of takes: on a loaded machine the writer's thread may start late."""
    blk = b.actuator_blocks(b.new_blocks(4), 0)
    s, k = blk["settings"], blk["counters"]
    applied, scratch, spare = (np.zeros(b.SETTINGS_LENGTH) for _ in range(3))
    _hammer(s, spare, 1)
    _reader(s, applied, scratch, k, s[b.S_SEQ])  # compiled before the race
    writes = 3_000_000
    last = s[b.S_SEQ] + 2 * writes
    writer = threading.Thread(target=_hammer, args=(s, spare, writes), daemon=True)
    writer.start()
    taken, mixed = _reader(s, applied, scratch, k, last)
    writer.join()
    assert mixed == 0, (mixed, taken)
    assert taken > 0 and applied[1] == writes
