"""ehydraulic montecarlo: cases on Dask, the same bits whatever the workers."""

from __future__ import annotations

import numpy as np
import pytest

from ehydraulic_control.core.law_registry import default_pid_gains
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_control.tools.montecarlo import MISMATCH, draw, montecarlo, run_chunk

RIG = default_rig()
GAINS = cascade_gains(250.0, RIG.m_p)


def test_a_case_is_drawn_from_its_seed_and_number_alone():
    assert draw(1, 5) == draw(1, 5) and draw(1, 5) != draw(1, 6) and draw(2, 5) != draw(1, 5)
    for k in range(50):
        options = draw(3, k)
        for name, (low, high) in MISMATCH.items():
            assert low <= getattr(options, name) <= high
    # a chunk's rows do not depend on which chunk a case is in
    whole = run_chunk("cascade", RIG, GAINS, 3, range(0, 4), "tanh_step", 0.05, 1000.0)
    split = np.vstack([run_chunk("cascade", RIG, GAINS, 3, range(0, 1), "tanh_step", 0.05,
                                 1000.0),
                       run_chunk("cascade", RIG, GAINS, 3, range(1, 4), "tanh_step", 0.05,
                                 1000.0)])
    assert np.array_equal(whole, split)


def test_one_worker_and_two_give_the_same_bits():
    runs = [montecarlo("io_linearizing", RIG, GAINS, cases=6, seed=7, duration=0.05,
                       workers=n, chunk=2) for n in (1, 2)]
    assert [r.workers for r in runs] == [1, 2]
    assert np.array_equal(runs[0].metrics, runs[1].metrics)
    assert runs[0].metrics.shape == (6, 5) and runs[0].stable.all()
    table = runs[0].table()
    assert table["max_abs_error_mm"]["p5"] <= table["max_abs_error_mm"]["p50"] \
        <= table["max_abs_error_mm"]["max"]


def test_a_diverging_case_is_a_row_not_an_exception():
    """Poles at -3000 at 1 kHz: the sampled loop oscillates with the valve railed; the
    end stops keep the state finite, so the row says so by its saturation and error."""
    fast = cascade_gains(3000.0, RIG.m_p)
    rows = run_chunk("io_linearizing", RIG, fast, 1, range(0, 2), "tanh_step", 0.3, 1000.0)
    assert rows.shape == (2, 5)
    assert (rows[:, 2] > 90.0).all() and (rows[:, 0] > 1.0).all()  # % railed, mm


def test_the_regime_integrator_gives_the_same_table_to_its_accuracy():
    """The PID: near-IO rings through most drawn valves at 1 kHz, and a ringing loop's
    trace follows the smallest difference (docs/results.md, the regime integrator)."""
    pid = default_pid_gains(RIG)
    runs = {name: montecarlo("pid", RIG, pid, cases=4, seed=7, duration=0.2,
                             workers=1, integrator=name) for name in ("rk4", "regime")}
    rk4, regime = (runs[name].metrics for name in ("rk4", "regime"))
    assert not np.array_equal(rk4, regime)  # the option reached the batch
    # max |e| and RMS [mm] within 10 nm of RK4's (measured 0.24 nm and 0.02 nm)
    np.testing.assert_allclose(regime[:, :2], rk4[:, :2], rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="integrator = 'euler' must be one of rk4, regime"):
        montecarlo("io_linearizing", RIG, GAINS, cases=1, workers=1, integrator="euler")
