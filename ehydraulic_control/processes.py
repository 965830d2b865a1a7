"""Start the package's nodes as separate processes, stop them by PID (demo, tests, benchmarks).

Every child runs the console script of the same venv (its Python re-executes
itself once for the wheels' paths), on a given ROS_DOMAIN_ID, with discovery
kept on this machine unless the caller chose otherwise.
"""

from __future__ import annotations

import os
import signal as signals
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["NodeProcess", "ros_env"]

BIN = Path(sys.executable).parent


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
                 cwd: Path | None = None) -> None:
        self.name = executable
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f"{executable}-{time.monotonic_ns()}.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen([str(BIN / executable), *args], env=ros_env(domain),
                                     stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True, cwd=cwd)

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
