"""Any argv to any ``ehydraulic`` command: exit 0 or 2, never a traceback (hypothesis).

Argv are drawn from each command's own options and values, good and bad, with
junk between. The slow engines behind a valid command (the ROS demo, the paper's
figures, the sweep, the Monte Carlo's cluster, a node's parameter and Trigger services) are
replaced by fast stand-ins that keep their argument checks; simulate and compare
run for real, on 20 ms.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from unittest import mock

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehydraulic_control.tools import processes
from ehydraulic_control.tools.cli import main

ROOT = Path(__file__).resolve().parents[1]
FILES = [str(ROOT / "config" / "rig.yaml"), str(ROOT / "README.md"), str(ROOT / "config"),
         "/nonexistent/file.mcap"]
JUNK = ["--nope", "-x", "abc", "", "--", "-1", "1e400", "nan", "inf", "=", "--help"]
NUMBERS = ["0", "-5", "1e9", "abc", "nan", "0.001", "1", "250"]
SIM = ["--structure", "pid", "cascade", "io_linearizing", "--pole", "--k-o", "--k-p", "--k-v",
       "--pid-p", "--pid-i", "--anti-windup", "none", "--sign-rule", "previous",
       "--derivative", "numerical", "--cutoff-hz", "--reference", "sine", "chirp", "hold",
       "segments", "tanh_step", "--segments", "0.01:0.01", "0.01", "x:y", "0.01:-1",
       "--amplitude", "0.005", "10", "--offset", "0.2", "--start-time", "0.01",
       "--rise-time", "0.005", "--frequency", "5", "600", "--f1", "--chirp-duration",
       "--initial-position", "--duration", "0.02", "--control-rate", "1000", "2000",
       "--rig", "--plant-rig", *FILES, *NUMBERS]
VOCABULARY = {
    "tune": ["--pole", "--poles", "100", "200", "300", "--k1", "--k2", "--k3", "--k-o",
             "--k-p", "--k-v", "--mass", "11.12", "--rig", *FILES, "--rate", "1000",
             "--delay", "1", "30", "--structure", "cascade", "fuzzy", "--sampled",
             "--no-predictor", "--k-i", "--json", *NUMBERS],
    "simulate": [*SIM, "--out"],
    "compare": [*SIM, "--out-dir", "--plot"],
    "demo": ["--domain", "500", "12", "-3", "232", "--pole", "--k-p-factor", "--out-dir",
             "--excitation", "--plant-rig", *FILES, "--plant-param",
             "plant.valve_bandwidth_hz:=150", "k_p:=1", "plant.x", *NUMBERS],
    "identify": [*FILES, "--fix", "beta_e", "F_c", "beta", "--out", "--plot", "--json",
                 "--rig"],
    "analyze": [*FILES, "--plot", "--json", "--rig"],
    "paper": ["--out", "--rate", "1000", "1e6", "--duration", "--rig", *FILES, *NUMBERS],
    "sweep": ["--pole", "100:400:25", "100:200:50", "-100:200:50", "1:1e9:1", "a:b:c",
              "--vary", "k_o", "k_x", "--factors", "0.5:2:0.5", "--rate", "--realistic",
              "--structure", "cascade", "--duration", "--out", "--rig", "--workers", "0",
              "--scheduler", "nowhere", *NUMBERS],
    "recover": [*FILES, "-o", "--out"],
    "montecarlo": ["--structure", "pid", "cascade", "--pole", "--pid-p", "--pid-dp",
                   "--cases", "10", "0", "2000000", "--seed", "--reference", "sine",
                   "--duration", "--rate", "--workers", "65", "--scheduler",
                   "tcp://127.0.0.1:1", "nowhere", "--json", "--out", "--integrator",
                   "regime", "euler", *NUMBERS],
    "call": ["/controller", "controller", "/plant_sim", "enable", "start", "hold", "disable",
             "reset", "stop", "--domain", "500", "--timeout", *NUMBERS],
    "param": ["list", "get", "set", "/controller", "controller", "k_p", "0.5", "[1, a]",
              "{a: 1}", "true", "--domain", "500", "--timeout", *NUMBERS],
}


@contextlib.contextmanager
def _no_ros(domain: int, name: str = "probe"):
    raise OSError("no ROS graph in this test")
    yield  # a context manager's shape


def _montecarlo(structure, rig, gains, *, cases, **kwargs):  # no cluster: the rows' shape
    from ehydraulic_control.tools.montecarlo import MonteCarloResult

    return MonteCarloResult(np.ones((cases, 5)), 1)


def _demo(out_dir, *, domain=None, **kwargs):  # the real one checks the domain first
    from types import SimpleNamespace

    processes.domain_id(domain, "--domain")
    return SimpleNamespace(verdict="ok")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(command=st.sampled_from(sorted(VOCABULARY)), data=st.data())
def test_any_argv_exits_0_or_2_without_a_traceback(command, data, tmp_path_factory):
    words = VOCABULARY[command] + JUNK
    tail = data.draw(st.lists(st.sampled_from(words), max_size=8), label="argv")
    folder = tmp_path_factory.mktemp("argv")
    # outputs go to a fresh folder; a simulation is 20 ms unless the argv says otherwise
    tail = [str(folder / "out") if w in ("", "out") and i and tail[i - 1] in (
        "--out", "-o", "--out-dir", "--plot") else w for i, w in enumerate(tail)]
    head = ["--duration", "0.02"] if command in ("simulate", "compare") else []
    argv = [command, *head, *tail]
    err = io.StringIO()
    with mock.patch("ehydraulic_control.tools.ros_demo.run_ros_demo", _demo), \
            mock.patch("ehydraulic_control.tools.ros_demo.run_excitation_demo", _demo), \
            mock.patch("ehydraulic_control.tools.paper.reproduce",
                       lambda *a, **k: {"table": [], "fig3_max_difference_m": 0.0,
                                        "files": []}), \
            mock.patch("ehydraulic_control.tools.sweep.sweep", lambda *a, **k: []), \
            mock.patch("ehydraulic_control.tools.montecarlo.montecarlo", _montecarlo), \
            mock.patch.object(processes, "ros_probe", _no_ros), \
            contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # --help and --version end there, as argparse does
            code = exc.code
    text = err.getvalue()
    assert code in (0, 2), (argv, code, text)
    assert "Traceback" not in text and "internal error" not in text, (argv, text)
    if code == 2:
        assert text.count("\n") == 1 and text.startswith(f"ehydraulic {command}"), (argv, text)
