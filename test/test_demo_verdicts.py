"""The demos' verdicts and a failed run's bag, without running the demos (their runs are
in ros/test_demo.py): the words a newcomer reads for a good run and for each kind of
bad one."""

from __future__ import annotations

import numpy as np
import pytest
from bagutil import JS, SHARE, joint_state_cdr

from ehydraulic_control.data.analysis import RunData
from ehydraulic_control.data.bag import BagWriter, message_definition
from ehydraulic_control.tools import ros_demo


def _run(states: list[float], causes: list[float] | None = None) -> RunData:
    n = len(states)
    status = {"state": np.array(states, float),
              "cause": np.array(causes if causes is not None else [0.0] * n, float)}
    return RunData("run.mcap", np.arange(n) * 1e-3 + 5.0, status, np.empty(0), {}, [], {},
                   False, "", [])


CLEAN = {"messages": 100, "dropped": 0, "lost": 0}


def test_a_complete_excitation_is_ok_and_says_what_it_judged():
    verdict, line = ros_demo._excitation_verdict(_run([1.0] + [2.0] * 2000), {"plant_sim": 0},
                                                 CLEAN, 2.0)
    assert verdict == "ok"
    assert line == ("ok: 2000 cycles of the 2.0 s excitation in RUN (of 2000); exit codes 0; "
                    "recorder 0 dropped, 0 lost")


@pytest.mark.parametrize("case", ["short", "exit", "fault", "recorder"])
def test_each_kind_of_degraded_excitation_is_named(case):
    states, causes = [2.0] * 2000, [0.0] * 2000
    codes, recorded = {"plant_sim": 0, "controller": 0}, dict(CLEAN)
    if case == "short":
        states = states[:1500]
        causes = causes[:1500]
    elif case == "exit":
        codes["controller"] = 1
    elif case == "fault":
        states[1200:] = [3.0] * 800
        causes[1200:] = [3.0] * 800
    else:
        recorded |= {"dropped": 574, "lost": 3}
    verdict, line = ros_demo._excitation_verdict(_run(states, causes), codes, recorded, 2.0)
    assert verdict == "degraded" and line.startswith("DEGRADED: "), line
    expected = {"short": "1500 of the excitation's 2000 cycles in RUN",
                "exit": "exit codes controller 1",
                "fault": "the controller went to FAULT at 1.200 s: tracking_error",
                "recorder": "the recorder dropped 574 and lost 3"}[case]
    assert expected in line, line


def test_a_fault_is_said_with_its_time_and_cause_in_words():
    assert ros_demo._fault_said(_run([2.0] * 10)) == ""
    run = _run([2.0] * 306 + [3.0] * 4, [0.0] * 306 + [3.0] * 4)
    assert ros_demo._fault_said(run) == "the controller went to FAULT at 0.306 s: tracking_error"
    unknown = _run([2.0, 3.0], [0.0, float("nan")])
    assert ros_demo._fault_said(unknown).endswith(": cause not recorded")


def _states_only(path):
    bag = BagWriter(path)
    bag.add_topic("/controller/status", JS, message_definition(JS, SHARE))
    bag.write("/controller/status", joint_state_cdr(0.0, ("state", "cause"), (0.0, 0.0)), 1)
    bag.close()
    return path


def test_a_failed_run_removes_a_bag_without_cycles_and_keeps_one_with_them(tmp_path):
    said: list[str] = []
    empty = _states_only(tmp_path / "excitation-1.mcap")
    with pytest.raises(ros_demo.DemoError), ros_demo._bag_on_failure(empty, said.append):
        raise ros_demo.DemoError("plant_sim ended")
    assert not empty.exists() and said == ["  no control cycle was recorded: "
                                           "excitation-1.mcap removed"], said
    kept = tmp_path / "demo-2.mcap"
    bag = BagWriter(kept)
    bag.add_topic("/controller/status", JS, message_definition(JS, SHARE))
    for k in range(5):
        bag.write("/controller/status", joint_state_cdr(
            k * 1e-3, ("x_d", "x_p", "e", "state", "cause"), (0.0, 0.0, 0.0, 2.0, 0.0)),
            k + 1)
    bag.close()
    said.clear()
    with pytest.raises(ros_demo.DemoError), ros_demo._bag_on_failure(kept, said.append):
        raise ros_demo.DemoError("timed out")
    assert kept.exists() and said == [f"  the run's bag up to the failure was kept: {kept}"]
    # a run that ends well touches nothing
    with ros_demo._bag_on_failure(kept, said.append):
        pass
    assert kept.exists() and len(said) == 1
