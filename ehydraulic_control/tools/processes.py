"""Start the package's nodes as separate processes, stop them by PID (demo, tests, benchmarks).

Every child runs the console script of the same venv (its Python re-executes
itself once for the wheels' paths), on a given ROS_DOMAIN_ID, with discovery
kept on this machine unless the caller chose otherwise.
"""

from __future__ import annotations

import os
import resource
import signal as signals
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["DOMAIN_MAX", "NodeProcess", "child_pids", "cpu_seconds", "domain_id",
           "lifecycle_transitions", "node_group", "ros_env", "ros_probe", "spin_until"]

#: The largest ROS_DOMAIN_ID DDS can map to ports (a larger one fails in Fast DDS's port
#: arithmetic); above 101 a domain's ports can meet Linux's ephemeral range (32768+).
DOMAIN_MAX = 232
#: a demo's exit when the run worked and is outside its bands (its verdict line)
DEGRADED_EXIT = 3
DOMAIN_SAFE_MAX = 101

BIN = Path(sys.executable).parent


def domain_id(value: str | int | None, source: str = "--domain") -> int:
    """The ROS domain ID ``value`` (None: $ROS_DOMAIN_ID, else 1 + PID mod 100), checked.

    Raises ValueError naming ``source``, the value and the rule; above the safe
    range it warns on stderr.
    """
    if value is None:
        value = os.environ.get("ROS_DOMAIN_ID")
        source = "ROS_DOMAIN_ID"
        if value is None or not str(value).strip():
            return 1 + os.getpid() % 100
    try:
        domain = int(str(value).strip())
    except ValueError:
        raise ValueError(f"{source} {value!r} is not an integer (a ROS domain ID is "
                         f"0..{DOMAIN_SAFE_MAX})") from None
    if not 0 <= domain <= DOMAIN_MAX:
        raise ValueError(f"{source} {domain} is outside 0..{DOMAIN_MAX}, the domain IDs DDS "
                         f"can map to ports (0..{DOMAIN_SAFE_MAX} are safe on Linux)")
    if domain > DOMAIN_SAFE_MAX:
        print(f"warning: {source} {domain} is above {DOMAIN_SAFE_MAX}: its ports can meet "
              f"Linux's ephemeral range (0..{DOMAIN_SAFE_MAX} are safe)", file=sys.stderr)
    return domain


def ros_env(domain: int) -> dict[str, str]:
    """The environment for a node on ``domain``: localhost discovery, this venv's ament index."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(
        dict.fromkeys([sys.prefix, *filter(None, env.get("AMENT_PREFIX_PATH", "").split(
            os.pathsep))]))
    env["PYTHONUNBUFFERED"] = "1"
    return env


class NodeProcess:
    """A node started from the venv's console scripts, its output in ``log_dir``."""

    def __init__(self, executable: str, *args: str, domain: int, log_dir: Path,
                 cwd: Path | None = None, file_size_limit: int | None = None,
                 prefix: tuple[str, ...] = ()) -> None:
        """``file_size_limit`` [bytes]: RLIMIT_FSIZE of the process, so that a write past it
        fails with EFBIG as on a full disk (Python ignores SIGXFSZ). ``prefix``: a command
        that runs the node (``setpriv …`` to take privileges away)."""
        # a console script of the venv, or a Python script by its path (benchmarks)
        script = executable.endswith(".py")
        self.name = Path(executable).stem if script else executable
        command = [sys.executable, executable] if script else [str(BIN / executable)]
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f"{self.name}-{time.monotonic_ns()}.log"
        self._log = open(self.log_path, "w")
        limit = None
        if file_size_limit is not None:
            def limit() -> None:
                resource.setrlimit(resource.RLIMIT_FSIZE, (file_size_limit, file_size_limit))
        self.proc = subprocess.Popen([*prefix, *command, *args], env=ros_env(domain),
                                     stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True, cwd=cwd, preexec_fn=limit)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def running(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, sig)

    def stop(self, timeout: float = 10.0, sig: int = signals.SIGINT) -> int:
        """``sig`` (SIGINT), then SIGKILL after ``timeout``; returns the exit code."""
        self.signal(sig)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.signal(signals.SIGKILL)
            self.proc.wait(5)
        self._log.close()
        return self.proc.returncode

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()


@contextmanager
def node_group() -> Iterator[dict[str, NodeProcess]]:
    """A dict to start nodes into; any still running when the block ends is stopped.

    A SIGTERM to this process ends the block too (as SystemExit), so that its nodes
    are stopped rather than left running (in the main thread; elsewhere Python
    cannot take signals)."""
    procs: dict[str, NodeProcess] = {}
    previous = None
    if threading.current_thread() is threading.main_thread():
        def _terminated(signum, frame):
            raise SystemExit(128 + signum)

        previous = signals.signal(signals.SIGTERM, _terminated)
    try:
        yield procs
    finally:
        for p in procs.values():
            if p.running():
                p.stop()
        if previous is not None:
            signals.signal(signals.SIGTERM, previous)


@contextmanager
def ros_probe(domain: int, name: str = "probe"):
    """An rclpy context of its own on ``domain``, a node and its executor; all shut down after."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from ehydraulic_control.ros.io import clear_stale_segments

    clear_stale_segments()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far [s] (/proc/PID/stat); 0 once gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def child_pids(pid: int) -> list[int]:
    """The children of process ``pid`` (/proc/PID/task/*/children); [] once gone."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return out


# the state each lifecycle transition leads to (the design of managed nodes)
_TRANSITION_GOALS = {"configure": "inactive", "activate": "active",
                     "deactivate": "inactive", "cleanup": "unconfigured",
                     "shutdown": "finalized"}
_PRIMARY_STATES = frozenset(_TRANSITION_GOALS.values())  # the others are transitions


def lifecycle_transitions(node, executor, target: str, *transitions: str,
                          timeout: float = 30.0, answer_timeout: float = 5.0) -> str:
    """Drive the lifecycle node ``target`` (``configure``, ``activate`` …) as ``ros2
    lifecycle set`` does; "" when each succeeded, else what failed.

    Fast DDS drops a service's answer when the server has not matched the client's
    reply reader within 100 ms of the request, which a loaded machine exceeds. So a
    transition with no answer in ``answer_timeout`` s is settled by the node's state
    (``get_state``): reached, it counts as done; not reached, it is sent again."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    change = node.create_client(ChangeState, f"{target}/change_state")
    get = node.create_client(GetState, f"{target}/get_state")

    def answer(client, request, deadline: float):
        future = client.call_async(request)
        wait = min(answer_timeout, max(0.0, deadline - time.monotonic()))
        return future.result() if spin_until(executor, future.done, wait) else None

    try:
        deadline = time.monotonic() + timeout
        if not spin_until(executor, lambda: change.service_is_ready()
                          and get.service_is_ready(), timeout):
            return f"{target}/change_state is not available"
        for name in transitions:
            request = ChangeState.Request()
            request.transition.id = getattr(Transition, f"TRANSITION_{name.upper()}")
            while True:
                result = answer(change, request, deadline)
                if result is not None:
                    if not result.success:
                        return f"{target}: {name} failed"
                    break
                label = None  # the state, once get_state answers with a settled one
                while label is None and time.monotonic() < deadline:
                    state = answer(get, GetState.Request(), deadline)
                    if state is not None and state.current_state.label in _PRIMARY_STATES:
                        label = state.current_state.label
                if label == _TRANSITION_GOALS.get(name):
                    break  # it took effect; its answer was lost
                if time.monotonic() >= deadline:
                    return f"{target}: {name} failed (no answer in {timeout:g} s)"
        return ""
    finally:
        node.destroy_client(change)
        node.destroy_client(get)


def spin_until(executor, condition: Callable[[], bool], timeout: float,
               period: float = 0.02) -> bool:
    """Spin ``executor`` until ``condition()`` or ``timeout`` seconds (a bounded poll)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        executor.spin_once(timeout_sec=period)
    return condition()
