"""Lockstep plant_sim + controller across processes equal the offline runner."""

from __future__ import annotations

import numpy as np
import pytest
from rosutil import spin_until
from sensor_msgs.msg import JointState

from ehydraulic_control.core.law_registry import make_position_law
from ehydraulic_control.core.reference import TanhStep
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_sim.runner import run_closed_loop

DURATION = 0.4


def _record(ros, topic: str, store: dict[int, float], field: str) -> None:
    node, _ = ros

    def on_msg(msg: JointState) -> None:
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        store[ns] = float(getattr(msg, field)[0])

    node.create_subscription(JointState, topic, on_msg, 1000)


@pytest.mark.parametrize(("structure", "integrator"), [("io_linearizing", "rk4"),
                                                      ("cascade", "rk4"),
                                                      ("io_linearizing", "regime")])
def test_lockstep_equals_offline_runner(ros, launch, structure, integrator):
    positions: dict[int, float] = {}
    currents: dict[int, float] = {}
    _record(ros, "/ehydraulic/joint_states", positions, "position")
    _record(ros, "/ehydraulic/servovalve_current", currents, "effort")
    node, executor = ros
    # lockstep applies each command at its own sample, as the offline runner: no delay
    ctl = launch("controller", "--ros-args", "-p", "autostart:=true", "-p",
                 "use_sim_time:=true", "-p", f"structure:={structure}",
                 "-p", "delay_samples:=0")
    # The probe must hear the controller before the simulated run begins.
    assert spin_until(executor, lambda: node.count_publishers(
        "/ehydraulic/servovalve_current") > 0, 30.0), ctl.log()
    spin_until(executor, lambda: False, 0.5)
    # The simulation starts once the controller and this probe both listen.
    launch("plant_sim", "--ros-args", "-p", "mode:=lockstep", "-p", "lockstep_timeout_s:=2.0",
           "-p", "lockstep_min_subscribers:=2", "-p", f"integrator:={integrator}")
    done = spin_until(executor, lambda: any(ns >= DURATION * 1e9 for ns in currents), 90.0)
    assert done, f"lockstep did not reach {DURATION} s; controller log:\n{ctl.log()}"
    # the positions come on their own reader, which a loaded machine serves later (a
    # fresh-clone run beside a mutation run had 37 of 400 when the currents were done)
    spin_until(executor, lambda: any(ns >= DURATION * 1e9 for ns in positions), 30.0)

    rig = default_rig()
    law = make_position_law(structure, rig, 1e-3, cascade=cascade_gains(250.0, rig.m_p))
    offline = run_closed_loop(law, TanhStep(), rig, duration=DURATION, control_rate=1000.0,
                              integrator=integrator)
    if integrator != "rk4":  # the node's parameter reached its plant
        law.reset()
        rk4 = run_closed_loop(law, TanhStep(), rig, duration=DURATION, control_rate=1000.0)
        assert np.max(np.abs(rk4.x_p - offline.x_p)) > 1e-12
    stamps = sorted(ns for ns in positions if ns <= DURATION * 1e9)
    assert len(stamps) > 0.9 * DURATION * 1000  # the probe saw nearly every sample
    k = np.array([round(ns / 1e6) for ns in stamps])
    x_ros = np.array([positions[ns] for ns in stamps])
    np.testing.assert_allclose(x_ros, offline.x_p[k], rtol=0, atol=1e-12)
    answered = [ns for ns in stamps if ns in currents]
    assert len(answered) > 0.9 * len(stamps)
    i_ros = np.array([currents[ns] for ns in answered])
    k_i = np.array([round(ns / 1e6) for ns in answered])
    np.testing.assert_allclose(i_ros, offline.i_v[k_i], rtol=0, atol=1e-15)
    assert offline.metrics().max_abs_error > 1e-4  # a real step was tracked
