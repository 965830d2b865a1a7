"""The samples' rate from their stamps (controller.sample_times)."""

from __future__ import annotations

import numpy as np

from ehydraulic_control.controller.sample_times import RATE_MIN_INTERVALS, SampleTimes


def test_the_rate_is_the_median_interval_and_a_lost_sample_does_not_move_it():
    times = SampleTimes()
    assert times.rate() is None and times.problem(1000.0) == ""
    stamps = [k * 1_000_000 for k in range(200) if k % 7 != 3]  # every 7th lost
    for ns in stamps:
        times.add(ns)
    times.add(stamps[-1])  # a repeated stamp and an older one are no interval
    times.add(stamps[-5])
    assert times.rate() == 1000.0
    assert times.problem(1049.0) == "" and times.problem(952.5) == ""
    assert times.problem(1060.0) == ("control_rate_hz = 1060 Hz, but the samples come at "
                                     "1000 Hz (their stamps): set control_rate_hz to the "
                                     "rig's rate")


def test_no_rate_is_judged_before_enough_intervals():
    times = SampleTimes()
    for k in range(RATE_MIN_INTERVALS):  # one interval fewer than needed
        times.add(k * 2_000_000)
    assert times.rate() is None and times.problem(1000.0) == ""
    times.add(RATE_MIN_INTERVALS * 2_000_000)
    assert times.rate() == 500.0 and "come at 500 Hz" in times.problem(1000.0)


def test_a_stream_that_lost_many_samples_is_not_judged():
    times = SampleTimes()
    rng = np.random.default_rng(3)
    kept = np.flatnonzero(rng.random(400) < 0.5)  # half the samples lost, at random
    for k in kept:
        times.add(int(k) * 1_000_000)
    assert times.rate() is None and times.problem(500.0) == ""
    for k in range(400, 1500):  # then a regular 500 Hz rig
        times.add(k * 2_000_000)
    assert times.rate() == 500.0 and "come at 500 Hz" in times.problem(1000.0)
