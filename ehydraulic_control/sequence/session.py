"""A controller's test: load, run, hold, resume, stop, and what each sample does to it;
what the controller node's ``~/test/*`` services and ``~/test_status`` adapt (no rclpy).

:class:`TestSession` holds the loaded test and, once it runs, its
:class:`~.player.TestPlayer`, which the core tracks as its reference
(:meth:`ControllerCore.start_with`). After each of the core's samples
:meth:`TestSession.after_step` feeds the player the sample and acts on what it says: a
detector's trip is returned to be said (and to go into the bag, on /diagnostics), an
``interlock`` trips the supervisor, and a test that ended (complete, or stopped after its
taper) leaves the core in HOLD at its last level. A parameter set changes the law under
a running test and leaves the test as it is: the player is the core's reference, which a
set keeps.
"""

from __future__ import annotations

from pathlib import Path

from ehydraulic_control.controller.settings import ControllerSettings
from ehydraulic_control.controller.supervisor import ControllerCore
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_control.sequence.definition import TestDefinition, TestFileError, load_test
from ehydraulic_control.sequence.detectors import Trip
from ehydraulic_control.sequence.player import TestPlayer
from ehydraulic_control.sequence.program import RigLimits, layout

__all__ = ["TestSession"]


class TestSession:
    """The test a controller has loaded, and the one it plays (module docstring)."""

    __test__ = False

    def __init__(self, rig: RigParameters) -> None:
        self.rig = rig
        self.test: TestDefinition | None = None
        self.player: TestPlayer | None = None
        self.last_message = "no test loaded"
        #: the captures the last sample finished: peak rows, crossing rows (player's)
        self.captures: tuple = ()
        self._segment = -1  # the segment whose gains are in force
        self._before: dict[str, float] = {}  # what a step's gains replaced

    def load(self, path: str, settings: ControllerSettings, level: float) -> tuple[bool, str]:
        """Read and check the test file ``path``, laid out from ``level`` [m] (the present
        position) against ``settings``; refused with the file's one line."""
        if self.player is not None and self.player.state in ("running", "held", "stopping"):
            return False, f"a test is {self.player.state}: stop it before loading another"
        if not path:
            return False, "test_file is empty: set it to a test file first"
        try:
            test = load_test(Path(path))
            program = layout(test, level, RigLimits.of(self.rig, settings))
        except TestFileError as exc:
            return False, str(exc)
        self.test, self.player = test, None
        self.last_message = (f"test {test.name!r} loaded: {len(program.segments)} steps, "
                             f"{program.duration:.6g} s, {program.cycles} counted cycles")
        return True, self.last_message

    def run(self, core: ControllerCore) -> tuple[bool, str]:
        """Start the loaded test from the present position (HOLD → RUN)."""
        if self.test is None:
            return False, "no test loaded: ~/test/load first"
        if self.player is not None and self.player.state in ("running", "held", "stopping"):
            return False, f"the test is {self.player.state} already"
        if core.state != "HOLD" or core.last_position is None:
            return False, f"a test starts from HOLD, state is {core.state}"
        try:
            program = layout(self.test, core.last_position,
                             RigLimits.of(self.rig, core.settings))
        except TestFileError as exc:
            return False, f"test refused from x_p = {core.last_position:.6f} m: {exc}"
        player = TestPlayer(program, self.rig.A_b, self.rig.A_t)
        ok, message = core.start_with(player, f"test {self.test.name!r}")
        if ok:
            self.player = player
        return ok, message

    def _running(self, core: ControllerCore) -> tuple[TestPlayer | None, float | None, str]:
        if self.player is None or core.reference is not self.player:
            return None, None, "no test is running"
        return self.player, core.run_time(), ""

    def hold(self, core: ControllerCore) -> tuple[bool, str]:
        player, t, why = self._running(core)
        return (False, why) if player is None or t is None else player.hold(t)

    def resume(self, core: ControllerCore) -> tuple[bool, str]:
        player, t, why = self._running(core)
        return (False, why) if player is None or t is None else player.resume(t)

    def stop(self, core: ControllerCore) -> tuple[bool, str]:
        player, t, why = self._running(core)
        return (False, why) if player is None or t is None else player.stop(t)

    def after_step(self, core: ControllerCore, values: dict[str, float], p_b: float,
                   p_t: float) -> list[Trip]:
        """What the sample the core just stepped does to the test: the trips found."""
        player, t, _ = self._running(core)
        if player is None or t is None:
            return []
        trips = player.observe(t, values["x_p"], values["x_d"], p_b, p_t, values["i_v"])
        self.captures = ()
        if not player.pending:  # a batch was taken: what it finished
            self.captures = player.take_captures(
                final=player.state not in ("running", "held", "stopping"))
        if any(trip.detector.action == "interlock" for trip in trips):
            trip = next(tr for tr in trips if tr.detector.action == "interlock")
            core.trip(trip.line(), "disable", "external")
        elif player.state in ("complete", "stopped"):
            core.hold()  # the test ended: HOLD where it left the rig
        return trips

    def gain_changes(self, core: ControllerCore, current) -> dict[str, float]:
        """The controller parameters to set now (name → value) so that the step playing
        has its own ``gains`` and the others the values they replaced; ``current(name)``
        reads a parameter. After the test, everything it replaced, back."""
        player, t, _ = self._running(core)
        if player is None or t is None:
            if self._segment == -1 and not self._before:
                return {}
            wanted: dict[str, float] = {}
            self._segment = -1
        else:
            if self._segment >= 0:  # still in the same step: nothing to look up
                seg = player.program.segments[self._segment]
                if seg.t0 <= player.program_time(t) < seg.t1:
                    return {}
            index = player.segment(t)
            if index == self._segment:
                return {}
            self._segment = index
            wanted = dict(player.program.segments[index].step.gains)
        for name in wanted:
            self._before.setdefault(name, float(current(name)))
        changes = {name: value for name, value in wanted.items()
                   if float(current(name)) != value}
        for name in [n for n in self._before if n not in wanted]:
            value = self._before.pop(name)
            if float(current(name)) != value:
                changes[name] = value
        return changes

    def status(self, core: ControllerCore) -> dict[str, object]:
        """The test's status (``~/test_status``)."""
        if self.player is None:
            return {"state": "loaded" if self.test is not None else "none",
                    "test": self.test.name if self.test is not None else "",
                    "message": self.last_message}
        t = core.run_time() if core.reference is self.player else None
        status = self.player.status(t)  # None: where it was last played
        if t is None and self.player.state in ("running", "held", "stopping"):
            status["state"] = f"ended with the controller in {core.state}"
        return status
