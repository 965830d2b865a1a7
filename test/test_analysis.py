"""ehydraulic analyze: segment metrics from a bag equal the offline figures; bad bags."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from bagutil import JS, SHARE, joint_state_cdr

from ehydraulic_control.core.law_registry import make_position_law
from ehydraulic_control.core.metrics import step_metrics
from ehydraulic_control.core.reference import Segments
from ehydraulic_control.core.rig import default_rig
from ehydraulic_control.core.tuning import cascade_gains
from ehydraulic_control.data.analysis import load_run, report
from ehydraulic_control.data.bag import BagWriter, message_definition
from ehydraulic_control.tools.cli import main as cli_main
from ehydraulic_sim.runner import run_closed_loop

RIG = default_rig()


@pytest.fixture(scope="module")
def offline():
    law = make_position_law("io_linearizing", RIG, 1e-3, cascade=cascade_gains(250.0, RIG.m_p))
    ref = Segments(((0.0, 0.05), (0.008, 0.08), (0.008, 0.3), (0.002, 0.2), (0.002, 0.37)))
    return run_closed_loop(law, ref, RIG, duration=1.0, control_rate=1000.0)


def _bag(path: Path, r, cut: int | None = None) -> Path:
    bag = BagWriter(path)
    for topic in ("/controller/status", "/ehydraulic/pressures"):
        bag.add_topic(topic, JS, message_definition(JS, SHARE))
    names = ("x_d", "dx_d", "x_p", "e", "F_p", "i_v", "i_unsat", "state")
    for k, t in enumerate(r.t):
        values = (r.x_d[k], r.dx_d[k], r.x_p[k], r.x_p[k] - r.x_d[k], r.F_p[k], r.i_v[k],
                  r.i_unsat[k], 2.0)
        bag.write("/controller/status", joint_state_cdr(1000.0 + t, names, values), k)
        bag.write("/ehydraulic/pressures", joint_state_cdr(1000.0 + t, ("p_b", "p_t"),
                                                           (r.p_b[k], r.p_t[k]), "effort"), k)
        if k % 200 == 199:
            bag.flush()
    if cut is None:
        bag.close()
    else:
        bag._file.flush()
        data = path.read_bytes()
        path.write_bytes(data[:cut])
    return path


def test_step_metrics_on_a_known_response():
    t = np.linspace(0.0, 1.0, 1001)
    x_d = np.where(t >= 0.1, 1.0, 0.0)
    x_p = np.where(t >= 0.1, 1.0 - np.exp(-(t - 0.1) / 0.05), 0.0)
    m = step_metrics(t, x_d, x_p)
    assert m.rise_time == pytest.approx(0.05 * np.log(9.0), abs=2e-3)  # 10-90 % of 1st order
    assert m.settling_time == pytest.approx(0.05 * np.log(50.0), abs=2e-3)
    assert m.overshoot == 0.0 and abs(m.steady_state_error) < 1e-6
    with pytest.raises(ValueError, match="x_d to move"):
        step_metrics(t, np.zeros_like(t), x_p)


def test_step_metrics_of_a_second_order_response():
    """ζ = 0.5, ω_n = 60 rad/s: overshoot exp(−πζ/√(1−ζ²)) = 16.3 %, 2 % settling ≈ 4/(ζ ω_n)."""
    zeta, wn = 0.5, 60.0
    t = np.linspace(0.0, 1.0, 20001)
    wd = wn * np.sqrt(1 - zeta**2)
    x_p = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta**2)
                                        * np.sin(wd * t))
    x_d = np.ones_like(t)
    x_d[0] = 0.0
    m = step_metrics(t, x_d, x_p)
    assert m.overshoot == pytest.approx(np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2)),
                                        abs=1e-4)
    assert m.settling_time == pytest.approx(4.0 / (zeta * wn), rel=0.15)
    assert 0.0 < m.rise_time < 1.8 / wn  # 10-90 % of an underdamped response


def test_analyze_finds_the_steps_and_their_metrics(tmp_path, offline, capsys):
    path = _bag(tmp_path / "run.mcap", offline)
    run = load_run(path)
    data = report(run, RIG.i_rated)
    steps = [s for s in data["segments"] if s["kind"] == "step"]
    assert len(steps) == 1  # one piece of RUN: up, hold, down, hold ends at rest
    np.testing.assert_allclose(steps[0]["max_abs_error"], offline.metrics().max_abs_error,
                               rtol=1e-9)
    assert data["peak_p_b_Pa"] == pytest.approx(float(np.max(offline.p_b)))
    code = cli_main(["analyze", str(path), "--plot", str(tmp_path / "run.png")])
    out = capsys.readouterr().out
    assert code == 0 and "step" in out and "rise (10-90 %)" in out
    assert (tmp_path / "run.png").stat().st_size > 20_000
    assert cli_main(["analyze", str(path), "--json"]) == 0
    parsed = json.loads(capsys.readouterr().out)
    assert parsed["segments"][0]["kind"] == "step" and not parsed["truncated"]


def test_analyze_bad_bags(tmp_path, offline, capsys):
    assert cli_main(["analyze", str(tmp_path / "none.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    empty = BagWriter(tmp_path / "empty.mcap")
    empty.add_topic("/ehydraulic/joint_states", JS, message_definition(JS, SHARE))
    empty.write("/ehydraulic/joint_states", joint_state_cdr(1.0, ("piston",), (0.0,)), 1)
    empty.close()
    assert cli_main(["analyze", str(tmp_path / "empty.mcap")]) == 2
    err = capsys.readouterr().err
    assert "no /controller/status messages" in err and "/ehydraulic/joint_states" in err
    # a run that failed before its first cycle: the controller's states, none a cycle
    states = BagWriter(tmp_path / "states.mcap")
    states.add_topic("/controller/status", JS, message_definition(JS, SHARE))
    for k, (state, cause) in enumerate([(0.0, 0.0), (1.0, 0.0), (3.0, 6.0)]):
        states.write("/controller/status",
                     joint_state_cdr(0.1 * k, ("state", "cause"), (state, cause)), k + 1)
    states.close()
    assert cli_main(["analyze", str(tmp_path / "states.mcap")]) == 2
    err = capsys.readouterr().err
    assert "3 state message(s) and no control cycle" in err, err
    assert "last state FAULT (stale_data)" in err and "topics found" not in err, err
    size = _bag(tmp_path / "full.mcap", offline).stat().st_size
    cut = _bag(tmp_path / "cut.mcap", offline, cut=size // 2)
    assert cli_main(["analyze", str(cut)]) == 0
    assert "the bag is cut" in capsys.readouterr().out
    assert load_run(cut).truncated


def test_paper_figures(tmp_path, capsys):
    assert cli_main(["paper", "--out", str(tmp_path), "--rate", "2000",
                     "--duration", "0.3"]) == 0
    out = capsys.readouterr().out
    for name in ("fig3.png", "fig4.png", "fig5.png", "metrics.md"):
        assert (tmp_path / name).stat().st_size > 500, name
    assert "largest |Δx_p| near-IO vs cascade = 0.00e+00 m" in out  # the analytic cascade
    table = (tmp_path / "metrics.md").read_text().splitlines()
    assert len(table) == 2 + 2 + 4 + 4
    errors = [float(line.split("|")[3]) for line in table if "k_o =" in line]
    assert errors == sorted(errors, reverse=True)  # a faster force loop tracks better


def test_sweep(tmp_path, capsys):
    assert cli_main(["sweep", "--pole", "150:650:250", "--duration", "0.3",
                     "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "practical range: pole 150...400" in out
    rows = (tmp_path / "sweep.csv").read_text().splitlines()
    assert rows[0].startswith("pole,factor,k_o,k_p,k_v,max_abs_error_mm") and len(rows) == 4
    assert (tmp_path / "sweep.png").stat().st_size > 10_000
    last = dict(zip(rows[0].split(","), rows[3].split(","), strict=True))
    assert last["accepted"] == "False"  # poles at -650 at 1 kHz: refused
    assert cli_main(["sweep", "--pole", "400:100:25"]) == 2


def test_sweep_one_gain_around_the_rule(tmp_path, capsys):
    assert cli_main(["sweep", "--pole", "202", "--vary", "k_o", "--factors", "0.5:2:0.5",
                     "--duration", "0.3", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    rows = (tmp_path / "sweep.csv").read_text().splitlines()
    head = rows[0].split(",")
    k_o = [float(dict(zip(head, r.split(","), strict=True))["k_o"]) for r in rows[1:]]
    assert k_o == pytest.approx([101.0, 202.0, 303.0, 404.0])
    assert "k_o" in out.splitlines()[0]
    assert cli_main(["sweep", "--pole", "202", "--vary", "k_x"]) == 2


def test_a_reference_at_rest_between_two_gain_changes_is_no_segment():
    """The demo's two parameter sets may land 20+ samples apart while x_d rests."""
    from ehydraulic_control.core.reference import TanhStep
    from ehydraulic_control.data.analysis import GainChange, RunData, segments

    law = make_position_law("io_linearizing", RIG, 1e-3, cascade=cascade_gains(250.0, RIG.m_p))
    r = run_closed_loop(law, TanhStep(), RIG, duration=0.6, control_rate=1000.0)
    status = {"x_d": r.x_d, "dx_d": r.dx_d, "x_p": r.x_p, "i_v": r.i_v,
              "state": np.full(r.t.size, 2.0)}
    # the tanh step rests (|dx_d| tiny but not 0) after 0.3 s: cuts at 0.4 and 0.5 s
    run = RunData("synthetic", r.t, status, r.t, {},
                  gain_changes=[GainChange(0.4, "k_p", 1.0), GainChange(0.5, "k_v", 1.0)])
    kinds = [(round(s.t0, 3), s.kind) for s in segments(run, RIG.i_rated)]
    assert kinds == [(0.0, "step")], kinds


def test_analyze_names_each_state_change_and_a_faults_cause(tmp_path, capsys):
    """A run that latched FAULT: analyze says when, and why (the cause the status
    announced between cycles), in words."""
    path = tmp_path / "fault.mcap"
    bag = BagWriter(path)
    bag.add_topic("/controller/status", JS, message_definition(JS, SHARE))
    names = ("x_d", "x_p", "i_v", "state")
    for k in range(300):
        t = 1000.0 + k * 1e-3
        state = 1.0 if k < 50 else (2.0 if k < 200 else 3.0)
        if k == 200:  # announced between cycles: the state and its cause (tracking error)
            bag.write("/controller/status", joint_state_cdr(t, ("state", "cause"),
                                                           (3.0, 3.0)), 1000 + k)
        bag.write("/controller/status", joint_state_cdr(t, names, (0.0, 0.0, 0.0, state)), k)
    bag.close()
    code = cli_main(["analyze", str(path)])
    out = capsys.readouterr().out
    assert code == 0, out
    lines = [line.strip() for line in out.splitlines() if line.strip().startswith("state at")]
    assert lines == ["state at 0.000 s: HOLD", "state at 0.050 s: RUN",
                     "state at 0.200 s: FAULT (tracking_error)"], out
    data = report(load_run(path))
    assert [c["state"] for c in data["state_changes"]] == [1.0, 2.0, 3.0]


def test_the_law_line_gives_the_structure_the_poles_and_the_rate():
    from ehydraulic_control.core.tuning import io_gains
    from ehydraulic_control.data.analysis import GainChange, RunData, law_line

    io = io_gains(cascade_gains(250.0, RIG.m_p), RIG.m_p)
    n = 100
    status = {"k1": np.full(n, io.k1), "k2": np.full(n, io.k2), "k3": np.full(n, io.k3)}
    run = RunData("run.mcap", np.arange(n) * 5e-4, status, np.empty(0), {},
                  structure="io_linearizing")
    assert law_line(run) == "io_linearizing, poles -250.0, -250.0, -250.0 rad/s, 2000 Hz"
    # a live change of structure is the one that ran last; the PID has no such poles
    run.gain_changes.append(GainChange(0.01, "structure", "pid"))
    assert law_line(run) == "pid, 2000 Hz"
    bare = RunData("run.mcap", np.arange(3) * 1e-3, {}, np.empty(0), {})
    assert law_line(bare) == "structure not recorded, 1000 Hz"

