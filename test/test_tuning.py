"""The paper's tuning rule (35), (36) and its inverse."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ehydraulic_control.core.laws import CascadeGains, IOGains, SettingsError
from ehydraulic_control.core.tuning import (
    TuningError,
    cascade_decompositions,
    cascade_gains,
    io_gains,
    io_gains_from_poles,
    io_poles,
)

M = 11.12


def test_paper_gains_poles_250():
    g = cascade_gains(250.0, M)
    assert g.k_o == 250.0
    assert g.k_p == pytest.approx(6.95e5)
    assert g.k_v == pytest.approx(5560.0)


def test_paper_gains_poles_202():
    # The paper prints k_p = 4.45E5 and k_v = 4490 for a = 202 (Fig. 4): k_v
    # matches 2·202·11.12 = 4492; its k_p is 200²·11.12 = 4.448e5, ours 4.537e5.
    g = cascade_gains(202.0, M)
    assert g.k_o == 202.0
    assert g.k_v == pytest.approx(4490.0, rel=1e-3)
    assert g.k_p == pytest.approx(202.0**2 * M)
    assert g.k_p == pytest.approx(4.45e5, rel=0.025)


def test_triple_pole_gives_s_plus_a_cubed():
    a = 250.0
    io = io_gains(cascade_gains(a, M), M)
    np.testing.assert_allclose([io.k3, io.k2, io.k1], [3 * a, 3 * a**2, a**3], rtol=1e-14)
    np.testing.assert_allclose(io_poles(io).real, [-a] * 3, rtol=1e-4)


def test_triple_pole_inverse_is_exact():
    a = 250.0
    g = cascade_gains(a, M)
    (d,) = cascade_decompositions(io_gains(g, M), M)
    np.testing.assert_allclose([d.gains.k_o, d.gains.k_p, d.gains.k_v],
                               [g.k_o, g.k_p, g.k_v], rtol=1e-9)
    assert d.zeta == pytest.approx(1.0, rel=1e-6)
    assert d.omega_n == pytest.approx(a, rel=1e-6)


def test_three_distinct_real_poles_give_three_decompositions():
    ds = cascade_decompositions(io_gains_from_poles([100.0, 200.0, 300.0]), M)
    assert [round(d.gains.k_o) for d in ds] == [300, 200, 100]
    for d in ds:
        outer = sorted(-p.real for p in d.outer_poles)
        expected = sorted({100.0, 200.0, 300.0} - {round(d.gains.k_o, 6)})
        np.testing.assert_allclose(outer, expected, rtol=1e-9)
        io = io_gains(d.gains, M)
        np.testing.assert_allclose([io.k1, io.k2, io.k3], [6e6, 1.1e5, 600.0], rtol=1e-12)


def test_complex_outer_poles_give_one_decomposition():
    # Real pole at -400, outer pair at -100 ± 150j.
    poles = np.array([-400.0, -100 + 150j, -100 - 150j])
    c = np.real(np.poly(poles))
    (d,) = cascade_decompositions(IOGains(k1=c[3], k2=c[2], k3=c[1]), M)
    assert d.gains.k_o == pytest.approx(400.0)
    assert d.zeta == pytest.approx(100.0 / np.hypot(100.0, 150.0))


def test_unstable_gains_have_no_decomposition():
    with pytest.raises(SettingsError, match="unstable"):
        IOGains(k1=1e9, k2=1.0, k3=1.0)


def test_bad_mass_is_refused():
    # Every stable cubic has a real pole, so a valid IOGains always decomposes;
    # unstable k1..k3 are refused by IOGains itself (test above).
    with pytest.raises(TuningError, match=r"m_p = -1\.0 must be a positive finite number"):
        cascade_decompositions(io_gains_from_poles([1.0, 2.0, 3.0]), -1.0)


@pytest.mark.parametrize("bad", [0.0, -250.0, float("nan"), float("inf")])
def test_bad_pole(bad):
    with pytest.raises(TuningError, match="must be a positive finite number"):
        cascade_gains(bad, M)


@settings(max_examples=300, deadline=None)
@given(k_o=st.floats(1.0, 5e3), k_p=st.floats(1e2, 1e8), k_v=st.floats(1.0, 1e6),
       m_p=st.floats(0.1, 1e3))
def test_round_trip_random_gains(k_o, k_p, k_v, m_p):
    g = CascadeGains(k_o, k_p, k_v)
    outer = np.roots([m_p, k_v, k_p])
    # Well-separated poles (near-repeated ones are merged: tested above with (36)).
    assume(all(abs(p + k_o) > 0.01 * k_o for p in outer))
    assume(abs(outer[0] - outer[1]) > 0.01 * abs(outer[0]))
    # Pole magnitudes within three decades (a rig's range; wider spreads lose
    # digits to cancellation in k_p = m k2 − k_o k_v, inherent to (35)).
    magnitudes = [k_o, *np.abs(outer)]
    assume(max(magnitudes) < 1e3 * min(magnitudes))
    ds = cascade_decompositions(io_gains(g, m_p), m_p)
    best = min(ds, key=lambda d: abs(d.gains.k_o - k_o) / k_o)
    np.testing.assert_allclose([best.gains.k_o, best.gains.k_p, best.gains.k_v],
                               [k_o, k_p, k_v], rtol=1e-6)
    for d in ds:  # every decomposition reproduces the near-IO gains
        io, io2 = io_gains(g, m_p), io_gains(d.gains, m_p)
        np.testing.assert_allclose([io2.k1, io2.k2, io2.k3], [io.k1, io.k2, io.k3],
                                   rtol=1e-6)


@settings(max_examples=200, deadline=None)
@given(a=st.floats(1.0, 5e3), m_p=st.floats(0.1, 1e3))
def test_round_trip_rule_36(a, m_p):
    g = cascade_gains(a, m_p)
    (d,) = cascade_decompositions(io_gains(g, m_p), m_p)
    np.testing.assert_allclose([d.gains.k_o, d.gains.k_p, d.gains.k_v],
                               [g.k_o, g.k_p, g.k_v], rtol=1e-9)
