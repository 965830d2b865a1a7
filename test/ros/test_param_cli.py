"""``ehydraulic param`` against a running controller: the pip-only user tunes live too."""

from __future__ import annotations

import subprocess
import sys
import time

from ehydraulic_control.tools.processes import ros_env


def _param(domain: int, *argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ehydraulic_control.tools.cli", "param",
                           *argv, "--timeout", "20"], capture_output=True, text=True,
                          env=ros_env(domain), timeout=120)


def test_param_lists_gets_sets_and_shows_the_nodes_refusal(launch, ros_domain):
    proc = launch("controller", "--ros-args", "-p", "structure:=cascade")
    deadline = time.monotonic() + 60.0
    listed = _param(ros_domain, "list", "/controller")
    while listed.returncode != 0 and time.monotonic() < deadline and proc.running():
        listed = _param(ros_domain, "list", "/controller")  # numba may still be compiling
    assert listed.returncode == 0, listed.stderr
    names = listed.stdout.split()
    assert {"k_o", "k_p", "k_v", "structure", "reference.amplitude"} <= set(names)
    got = _param(ros_domain, "get", "/controller", "k_p")
    assert got.returncode == 0 and got.stdout.startswith("Double value is: "), got
    before = float(got.stdout.split(":")[1])
    done = _param(ros_domain, "set", "/controller", "k_p", f"{before * 0.5!r}")
    assert done.returncode == 0 and done.stdout.strip() == "Set parameter successful", done
    assert float(_param(ros_domain, "get", "controller", "k_p").stdout.split(":")[1]) \
        == before * 0.5  # the node's name with or without its slash
    # the node's own validation, its reason shown as ros2 param shows it; nothing changed
    refused = _param(ros_domain, "set", "/controller", "k_o", "-1")
    assert refused.returncode == 2, refused
    assert refused.stderr.startswith("Setting parameter failed: "), refused.stderr
    assert "k_o" in refused.stderr, refused.stderr
    assert _param(ros_domain, "get", "/controller", "k_o").stdout.startswith(
        "Double value is: 250"), "k_o changed"
    wrong_type = _param(ros_domain, "set", "/controller", "structure", "3")
    assert wrong_type.returncode == 2 and "Setting parameter failed" in wrong_type.stderr
    missing = _param(ros_domain, "get", "/controller", "no_such_parameter")
    assert missing.returncode == 2 and missing.stderr.strip() == (
        "ehydraulic param: /controller has no parameter 'no_such_parameter'"), missing
    # a name mistyped (the case, a letter): one line with the names meant, nothing set
    for action in (("get", "kp"), ("set", "k_P", "3e5")):
        typo = _param(ros_domain, action[0], "/controller", *action[1:])
        assert typo.returncode == 2 and typo.stdout == "", typo
        assert typo.stderr.count("\n") == 1 and typo.stderr.startswith(
            f"ehydraulic param: /controller has no parameter {action[1]!r}; did you mean "), typo
        assert "k_p" in typo.stderr.split("did you mean")[1], typo.stderr
    # a reader that stops early (| head): here it has gone before the first line, so
    # every write meets a closed pipe; no traceback, no error line, exit 0
    head = subprocess.Popen([sys.executable, "-m", "ehydraulic_control.tools.cli", "param",
                             "list", "/controller", "--timeout", "20"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ros_env(ros_domain))
    head.stdout.close()
    err = head.stderr.read()
    assert head.wait(timeout=120) == 0 and err == "", err
    assert proc.running()
    gone = subprocess.run([sys.executable, "-m", "ehydraulic_control.tools.cli", "param",
                           "list", "/nobody", "--timeout", "1"], capture_output=True, text=True,
                          env=ros_env(ros_domain), timeout=60)
    assert gone.returncode == 1 and "no node /nobody answers" in gone.stderr, gone


def _call(domain: int, *argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ehydraulic_control.tools.cli", "call",
                           *argv], capture_output=True, text=True, env=ros_env(domain),
                          timeout=120)


def test_call_enables_and_shows_the_nodes_refusal(launch, ros_domain):
    """``ehydraulic call``: the quick start's ``ros2 service call`` with only the venv."""
    launch("plant_sim")  # enable needs a measurement
    proc = launch("controller")
    refused = _call(ros_domain, "/controller", "start", "--timeout", "60")  # not enabled
    assert refused.returncode == 2 and refused.stdout == "", refused
    assert refused.stderr.startswith("/controller/start refused: "), refused.stderr
    deadline = time.monotonic() + 60.0
    done = _call(ros_domain, "controller", "enable", "--timeout", "20")
    while done.returncode != 0 and time.monotonic() < deadline:  # the first measurement
        time.sleep(0.5)
        done = _call(ros_domain, "controller", "enable", "--timeout", "20")
    assert done.returncode == 0 and done.stdout.startswith("/controller/enable: "), done
    assert proc.running()
    gone = _call(ros_domain, "/nobody", "reset", "--timeout", "1")
    assert gone.returncode == 1 and "no service /nobody/reset answers" in gone.stderr, gone
