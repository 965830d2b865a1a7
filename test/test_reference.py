"""References: analytic derivatives against finite differences; the prefilter."""

import numpy as np
import pytest

from ehydraulic_control.core.reference import (
    Chirp,
    ReferenceError,
    Segments,
    SetpointPrefilter,
    Sine,
    TanhStep,
    make_reference,
)


def _check_derivatives(ref, times, h=1e-6):
    """Each derivative against a central difference of the one below it."""
    exact = np.array([ref(t) for t in times])
    ahead = np.array([ref(t + h) for t in times])
    behind = np.array([ref(t - h) for t in times])
    fd = (ahead - behind) / (2 * h)
    for order in range(3):
        scale = np.max(np.abs(exact[:, order + 1]))
        np.testing.assert_allclose(fd[:, order], exact[:, order + 1], rtol=0,
                                   atol=1e-5 * scale)


@pytest.mark.parametrize("ref", [
    TanhStep(0.01, 0.1, 0.05),
    Sine(0.01, 2.0),
    Chirp(0.005, 1.0, 20.0, 2.0),
    Segments(((0.01, 0.1), (0.01, 0.05), (-0.02, 0.2))),
])
def test_derivatives_are_consistent(ref):
    _check_derivatives(ref, np.linspace(0.013, 0.37, 23))


def test_tanh_step_rise_time_and_ends():
    step = TanhStep(amplitude=0.01, start_time=0.2, rise_time=0.05)
    t = np.linspace(0, 0.5, 50001)
    x = np.array([step(tk).x for tk in t])
    t10 = t[np.argmax(x >= 0.001)]
    t90 = t[np.argmax(x >= 0.009)]
    assert t90 - t10 == pytest.approx(0.05, abs=2e-5)
    assert step(0.2).x == pytest.approx(0.005)
    assert step(10.0).x == pytest.approx(0.01)


def test_segments_hold_and_finish():
    seg = Segments(((0.01, 0.1), (0.01, 0.1), (0.0, 0.1)), offset=0.0)
    assert seg(0.0).x == 0.0
    assert seg(0.1).x == pytest.approx(0.01)
    assert seg(0.15) == (0.01, 0.0, 0.0, 0.0)
    assert seg(0.5).x == 0.0


def test_prefilter_reaches_setpoint_smoothly():
    f = SetpointPrefilter(bandwidth_hz=20.0, dt=1e-3, initial=0.0)
    samples = [f.step(0.01) for _ in range(1000)]
    assert samples[-1].x == pytest.approx(0.01, rel=1e-6)
    x = np.array([s.x for s in samples])
    assert np.all(np.diff(x) >= -1e-15)  # critically damped: no overshoot
    # derivative outputs are consistent with the position output
    dx = np.array([s.dx for s in samples])
    np.testing.assert_allclose(np.gradient(x, 1e-3)[5:-5], dx[5:-5], rtol=0,
                               atol=1e-2 * np.max(np.abs(dx)))


@pytest.mark.parametrize(("kind", "kwargs", "message"), [
    ("tanh_step", {"rise_time": 0.0}, "rise_time = 0.0 s must be positive"),
    ("sine", {"frequency": -1.0}, "frequency = -1.0 Hz must be positive"),
    ("square", {}, "reference type 'square' must be one of"),
    ("tanh_step", {"amplitude": float("nan")}, "amplitude = nan must be a finite number"),
])
def test_bad_reference_settings(kind, kwargs, message):
    with pytest.raises(ReferenceError, match=message):
        make_reference(kind, **kwargs)


# ---------------------------------------------------------------- excitation (commissioning)

def test_excitation_starts_and_ends_at_rest_and_its_derivatives_are_exact():
    from ehydraulic_control.core.reference import Excitation

    e = Excitation(offset=0.01)
    for t in (0.0, e.duration, e.duration + 3.0):
        assert tuple(e(t)) == (0.01, 0.0, 0.0, 0.0), t
    rng = np.random.default_rng(3)
    h = 1e-6
    for t in rng.uniform(0.0, e.duration, 400):
        a, b, c = e(t - h), e(t), e(t + h)
        assert (c.x - a.x) / (2 * h) == pytest.approx(b.dx, rel=1e-4, abs=1e-7)
        assert (c.dx - a.dx) / (2 * h) == pytest.approx(b.ddx, rel=1e-4, abs=1e-4)
        assert (c.ddx - a.ddx) / (2 * h) == pytest.approx(b.dddx, rel=1e-3, abs=0.5)


def test_excitation_keeps_its_bounds_and_runs_its_ramps_at_constant_speeds():
    from ehydraulic_control.core.reference import Excitation

    e = Excitation(amplitude=0.004, velocity_max=0.05, ramp_velocity=0.003, ramp_speeds=2,
                   ramp_travel=0.01, hold=0.2)
    t = np.arange(0.0, e.duration, 2e-4)
    samples = np.array([tuple(e(tt)) for tt in t])
    low, high = e.span()
    assert low - 1e-12 <= samples[:, 0].min() and samples[:, 0].max() <= high + 1e-12
    assert (low, high) == (-0.01, 0.01)
    sines = t < 0.2 + 6.0 + 1e-9
    assert np.max(np.abs(samples[sines, 0])) <= 0.004 + 1e-12
    assert np.max(np.abs(samples[sines, 1])) <= 0.05 + 1e-9
    # the plateaus of velocity: ±v and ±4v, each direction, each long
    v = samples[~sines, 1]
    for speed in (0.003, 0.012):
        for sign in (1.0, -1.0):
            plateau = np.abs(v - sign * speed) < 1e-9
            assert plateau.sum() * 2e-4 > 0.2, (speed, sign)


@pytest.mark.parametrize("bad", [{"f_hi": 0.5}, {"tones": 0}, {"ramp_travel": -0.01},
                                 {"ramp_speeds": 7}, {"hold": -1.0}, {"amplitude": 0.0},
                                 {"tones": 2.5}])
def test_bad_excitation_settings_are_refused(bad):
    from ehydraulic_control.core.reference import Excitation

    with pytest.raises(ReferenceError):
        Excitation(**bad)


def test_the_controller_takes_an_excitation_within_its_rate_and_limits():
    from ehydraulic_control.controller.settings import ControllerSettings, ReferenceSettings
    from ehydraulic_control.core.laws import SettingsError

    ok = ControllerSettings(reference=ReferenceSettings(type="excitation"))
    assert ok.reference.build(0.0).span() == (-0.02, 0.02)
    with pytest.raises(SettingsError, match="below half the control rate"):
        ControllerSettings(control_rate=100.0,
                           reference=ReferenceSettings(type="excitation"))
    with pytest.raises(SettingsError, match="more than the soft limits allow"):
        ControllerSettings(reference=ReferenceSettings(type="excitation",
                                                       excitation_ramp_travel=0.1))
