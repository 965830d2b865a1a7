"""Checks of the controller's settings before they run: the discrete loop, the compilers."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ehydraulic_control.controller.delay import FOLLOW_MAX, DelayFollower
from ehydraulic_control.controller.settings import ControllerSettings, make_law
from ehydraulic_control.controller.supervisor import ControllerCore
from ehydraulic_control.core.estimation import ESTIMATORS, VelocityEstimator
from ehydraulic_control.core.loop_poles import MIN_DAMPING, largest_stable_pole, loop_check
from ehydraulic_control.core.model import static_equilibrium
from ehydraulic_control.core.rig import RigParameterError, RigParameters
from ehydraulic_control.core.tuning import cascade_gains

__all__ = [
    "covered_delays",
    "followed_delays",
    "following",
    "gain_check",
    "largest_stable_a",
    "margin_check",
    "settings_poles",
    "warm_up",
]

#: how far past the settings' delay the covered range is looked for [samples]
COVER_SEARCH = 6
#: the damping a pole pair needs for a delay to count as covered. Lower than the gain
#: check's 0.05, which is a design's margin at its own delay: a delay the loop only
#: passes through needs every mode to decay (0.02 at the 270 Hz oil column: within
#: 30 ms), with a margin for a plant damped less than the model. Near-IO set for 0
#: samples has 0.003-0.007 at rest at 1-3, and its moving loop diverges there.
HOLD_DAMPING = 0.02
#: how many standard errors of an identified parameter the law must hold (|error| ≤ 3 σ
#: is what identify's errors cover, docs/commissioning.md), and the relative spread below
#: which the loop is not checked: the comparison tunes for ±20 % in β_e and ±30 % in
#: friction, so 1 % is far inside what the law is built to hold
MARGIN_SIGMAS = 3.0
MARGIN_FLOOR = 0.01


def largest_stable_a(rig: RigParameters, settings: ControllerSettings,
                     delay: int | None = None) -> float:
    """The largest a (all poles at −a by (36)) whose loop passes at the settings' rate."""
    return largest_stable_pole(
        lambda a, r: make_law(r, replace(settings, gains=cascade_gains(a, rig.m_p))),
        rig, settings.control_rate, settings.delay_samples if delay is None else delay,
        valve=_valve(settings))


def _valve(settings: ControllerSettings) -> tuple[float, float]:
    """The law's nominal valve: the loop is checked through it."""
    return settings.valve_bandwidth_hz, settings.valve_damping


def settings_poles(rig: RigParameters, settings: ControllerSettings, delay: int | None = None,
               min_damping: float = MIN_DAMPING):
    """:func:`loop_poles.loop_check` of the settings' law; ``delay``: the loop's transport
    delay when it differs from the one the law predicts (``delay_samples``)."""
    return loop_check(lambda r: make_law(r, settings), rig, settings.control_rate,
                      settings.delay_samples if delay is None else delay,
                      valve=_valve(settings), min_damping=min_damping)


def gain_check(rig: RigParameters, settings: ControllerSettings,
               delay: int | None = None) -> str:
    """Why the settings would make a bad loop at their rate and delay; empty when fine.

    ``delay``: the loop's delay [samples] where it has been measured and differs
    from the one the settings assume (``delay_samples``).

    Position structures: the closed-loop poles of the nominal model linearised
    at rest and moving, with ZOH, the delay and the law's states
    (:mod:`loop_poles`); a refusal names the bad pole and the largest a (all
    poles at −a by (36)) that passes at this rate and delay. Force structure:
    the sampled pole of (21), 1 − k_o/rate, must stay in [0.5, 1).
    """
    rate = settings.control_rate
    if settings.structure == "force":
        if settings.gains.k_o / rate > 0.5:
            return (f"k_o = {settings.gains.k_o:g} 1/s is too fast for {rate:g}"
                    f" Hz: the sampled force loop pole 1 - k_o/rate = "
                    f"{1 - settings.gains.k_o / rate:.2f} must be >= 0.5 "
                    f"(k_o <= {0.5 * rate:g} 1/s)")
        return ""
    delay = settings.delay_samples if delay is None else delay
    measured = "" if delay == settings.delay_samples else \
        f" (measured; the law predicts {settings.delay_samples})"
    try:
        poles = settings_poles(rig, settings, delay)
    except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
        return f"cannot linearise the loop: {exc}"
    if poles.ok:
        return ""
    if settings.structure == "pid":
        return f"{poles.problem} at {rate:g} Hz with {delay} sample(s) of delay{measured}"
    if measured:
        return (f"{poles.problem} at {rate:g} Hz with {delay} sample(s) of delay"
                f"{measured}: set delay_samples to the loop's delay")
    best = largest_stable_a(rig, settings)
    hint = (f"; the largest a that passes here is {best:.0f} rad/s (all poles at -a by "
            f"(36): ehydraulic tune --pole {best:.0f} --rate {rate:g} --delay {delay})"
            if best > 0 else "; no a on the rule (36) passes here")
    return f"{poles.problem} at {rate:g} Hz with {delay} sample(s) of delay{hint}"


def margin_check(rig: RigParameters, settings: ControllerSettings,
                 std_errors: dict[str, float]) -> list[str]:
    """The identified parameters whose uncertainty the law cannot hold, one line each.

    ``rig``: the identified rig the law is built on; ``std_errors``: the standard errors
    ``identify`` wrote with it. For each parameter whose ``MARGIN_SIGMAS`` σ exceeds
    ``MARGIN_FLOOR`` of its value, the law of ``rig`` is closed on a plant with the
    parameter at ± that many σ (:func:`loop_poles.loop_check`, the settings' rate, delay
    and valve); a loop that fails its rule flags the parameter, as does a spread that
    takes it past its own bounds (a positive parameter to zero)."""
    if settings.structure == "force":
        return []
    flags = []
    values = rig.as_dict()
    for name, se in sorted(std_errors.items()):
        value = values.get(name)
        if value is None or value == 0.0 or not (isinstance(se, (int, float))
                                                 and math.isfinite(se) and se > 0.0):
            continue
        spread = MARGIN_SIGMAS * se
        if spread <= MARGIN_FLOOR * abs(value):
            continue
        share = f"{name} = {value:.4g} ± {MARGIN_SIGMAS:g} σ ({spread / abs(value):.1%})"
        for side in (-1.0, 1.0):
            try:
                plant = rig.replace(**{name: value + side * spread})
            except RigParameterError as exc:
                flags.append(f"{share}: at {value + side * spread:.4g} the rig breaks its "
                             f"rules ({exc})")
                break
            try:
                poles = loop_check(lambda _plant: make_law(rig, settings), plant,
                                   settings.control_rate, settings.delay_samples,
                                   valve=_valve(settings))
            except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
                flags.append(f"{share}: the loop cannot be linearised at "
                             f"{value + side * spread:.4g} ({exc})")
                break
            if not poles.ok:
                flags.append(f"{share}: the law's loop fails on a rig at "
                             f"{value + side * spread:.4g}: {poles.problem}")
                break
    return flags


def covers_delay(rig: RigParameters, settings: ControllerSettings, delay: int) -> bool:
    """Whether the settings hold a loop with ``delay`` [samples]: its poles all decay with
    damping ``HOLD_DAMPING`` (:func:`settings_poles`); the force structure, its own only."""
    if settings.structure == "force":
        return delay == settings.delay_samples
    try:
        return settings_poles(rig, settings, delay, min_damping=HOLD_DAMPING).ok
    except (ValueError, FloatingPointError, np.linalg.LinAlgError):
        return False


def covered_delays(rig: RigParameters, settings: ControllerSettings) -> tuple[int, int]:
    """The loop delays [samples] the settings cover: the range around ``delay_samples``
    over which every delay keeps the loop's poles decaying with damping
    ``HOLD_DAMPING`` (:func:`covers_delay`), both ends included; (d, d) when only their
    own does, and so for the force structure."""
    d = settings.delay_samples
    if settings.structure == "force":
        return d, d

    def passes(delay: int) -> bool:
        return covers_delay(rig, settings, delay)

    low = d
    while low > 0 and passes(low - 1):
        low -= 1
    high = d
    while high < min(d + COVER_SEARCH, 20) and passes(high + 1):
        high += 1
    return low, high


def followed_delays(rig: RigParameters, settings: ControllerSettings,
                    validate: bool = True, own: tuple[int, int] | None = None
                    ) -> dict[int, tuple[int, int]]:
    """The delays [samples] a predictor with ``delay_follow`` may take, each with the
    range it then covers (:func:`covered_delays`): its own, and 1..``FOLLOW_MAX`` where the
    settings at that delay pass the gain check there (all of them unless ``validate``).
    From 0, the continuous law, it may move to 1.., never back (:meth:`ControllerCore.
    follow_delay`). ``own``: the settings' covered range when the caller has it. Empty
    when nothing follows: ``delay_follow`` off, the PID (no predictor), the force
    structure."""
    if not settings.delay_follow or settings.structure in ("pid", "force"):
        return {}
    out = {settings.delay_samples: own or covered_delays(rig, settings)}
    for delay in range(1, FOLLOW_MAX + 1):
        at = replace(settings, delay_samples=delay)
        if delay != settings.delay_samples and (not validate or not gain_check(rig, at, delay)):
            out[delay] = covered_delays(rig, at)
    return dict(sorted(out.items()))


class _FollowingLaw:
    """The law a core runs now (a followed predictor may be a new one), as the runner
    takes a law: ``dt`` and ``update``."""

    def __init__(self, core: ControllerCore) -> None:
        self.core = core
        self.dt = core.law.dt

    def update(self, ref, m):
        out = self.core.law.update(ref, m)
        self.core.last_current = out.i_v
        return out


def following(rig: RigParameters, settings: ControllerSettings
              ) -> tuple[object, Callable[[int], None] | None]:
    """Offline, the law as the node runs it on topics: with ``delay_follow``, a law and
    a callback for :func:`~ehydraulic_sim.runner.run_closed_loop`'s ``on_applied`` that
    moves its predictor as :class:`DelayFollower` says (:meth:`ControllerCore.
    follow_delay`, the node's own); else the settings' law and None."""
    followed = followed_delays(rig, settings)
    if not followed:
        return make_law(rig, settings), None
    follower = DelayFollower(settings.delay_samples, tuple(d for d in followed if d > 0))
    core = ControllerCore(rig, settings)

    def on_applied(delay: int) -> None:
        if (to := follower.report(delay)) is not None:
            core.follow_delay(to)
    return _FollowingLaw(core), on_applied


def warm_up(rig: RigParameters, settings: ControllerSettings) -> None:
    """Run a throw-away core through a few cycles so that numba compiles (or loads) its kernels.

    A node calls this before it subscribes: the first real cycle must not
    stall for the compiler (a stall trips the stale-data interlock).
    """
    p_b, p_t, _ = static_equilibrium(rig)
    for structure in {settings.structure, "io_linearizing"}:
        core = ControllerCore(rig, replace(settings, structure=structure))
        core.step(0.0, 0.0, 0.0, p_b, p_t)
        core.enable()
        core.start()
        for k in range(1, 4):
            core.step(k / settings.control_rate, 0.0, None, p_b, p_t)
    for mode in ESTIMATORS:  # either may be chosen live
        estimator = VelocityEstimator(rig, mode)
        for k in range(3):
            estimator.update(k / settings.control_rate, 0.0, p_b, p_t)


