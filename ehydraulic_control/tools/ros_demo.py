"""The ROS demo (``make demo``): plant_sim (lockstep) + controller + recorder as processes.

1. Start ``recorder`` and ``controller`` (simulated time, autostart, the paper's
   tanh step at poles −250), then ``plant_sim`` in lockstep once both listen.
2. When the step has settled, set k_p through the parameter service (the
   SetParameters request ``ros2 param set /controller k_p …`` sends), then
   hold and start a step back with the new gain.
3. Stop every process by PID (SIGINT), read the bag back, print the tracking
   metrics of each segment and where the bag is.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ehydraulic_control.core.defaults import DEFAULT_POLE_RAD_S, DEFAULT_RATE_HZ
from ehydraulic_control.data.analysis import (
    RunData,
    Segment,
    load_run,
    recorder_counts,
    segments,
)
from ehydraulic_control.data.topics import JOINT_STATES_TOPIC, SERVOVALVE_TOPIC, STATUS_TOPIC
from ehydraulic_control.tools.processes import (
    NodeProcess,
    domain_id,
    node_group,
    ros_probe,
    spin_until,
)

__all__ = ["DemoError", "DemoResult", "ExcitationResult", "run_excitation_demo", "run_ros_demo"]


class DemoError(RuntimeError):
    """A demo step did not happen in time; the message says which, and where the logs are."""


@dataclass
class DemoResult:
    bag: Path
    run: RunData
    segments: list[Segment]  # analysis.segments: the pieces analyze prints
    k_p_before: float
    k_p_after: float
    exit_codes: dict[str, int]
    verdict: str = "ok"  # or "degraded" (the verdict line says why)


@dataclass
class ExcitationResult:
    bag: Path
    verdict: str = "ok"  # or "degraded" (the verdict line says why)


def _wait(executor, condition, timeout: float, what: str, logs: Path) -> None:
    if not spin_until(executor, condition, timeout):
        raise DemoError(f"timed out after {timeout:g} s waiting for {what}; logs in {logs}")


#: lockstep applies each command from its own sample, as the offline runner does: the
#: first step's x_p agrees with it to rounding, far inside this band [m]
OFFLINE_BAND_M = 1e-9


def _verdict(run: RunData, rig, gains, step: float, settle_time: float,
             codes: dict[str, int], recorded: dict[str, int] | None) -> tuple[str, str]:
    """("ok" or "degraded", the line) of the ROS demo: its first step against the offline
    runner's of the same law, the exit codes, a FAULT, the recorder's losses."""
    from ehydraulic_control.controller.settings import ControllerSettings, make_law
    from ehydraulic_control.core.reference import TanhStep
    from ehydraulic_sim.runner import run_closed_loop

    problems, said = [], []
    before = settle_time - 0.05  # the first step, before the live change
    rate = DEFAULT_RATE_HZ  # plant_sim's, in lockstep
    law = make_law(rig, ControllerSettings(structure="io_linearizing", gains=gains,
                                           control_rate=rate))
    offline = run_closed_loop(law,
                              TanhStep(amplitude=step), rig, duration=before,
                              control_rate=rate)
    t = run.status_t
    first = t <= before + 1e-9
    k = np.round(t[first] * rate).astype(int)
    if first.any() and k.max() < offline.x_p.size:
        worst = float(np.max(np.abs(run.status["x_p"][first] - offline.x_p[k])))
        said.append(f"the first step equals the offline model (largest difference "
                    f"{worst:.1e} m, band ≤ {OFFLINE_BAND_M:g} m)")
        if not worst <= OFFLINE_BAND_M:
            problems.append(f"the first step is {worst:.3g} m off the offline model")
    else:
        problems.append("the bag holds no first step to judge")
    return _judged(problems, said, run, codes, recorded)


def _fault_said(run: RunData) -> str:
    """"the controller went to FAULT at 0.306 s: tracking_error", or "" without one."""
    from ehydraulic_control.controller.supervisor import FAULT_CAUSES

    state = run.status.get("state")
    if state is None or not np.any(state == 3.0):
        return ""
    k = int(np.argmax(state == 3.0))
    cause = run.status.get("cause", np.full(state.size, np.nan))[k]
    known = np.isfinite(cause) and 0 < int(cause) < len(FAULT_CAUSES)
    return (f"the controller went to FAULT at {run.status_t[k] - run.status_t[0]:.3f} s: "
            f"{FAULT_CAUSES[int(cause)] if known else 'cause not recorded'}")


def _excitation_verdict(run: RunData, codes: dict[str, int], recorded: dict[str, int] | None,
                        duration: float, rate: float = DEFAULT_RATE_HZ) -> tuple[str, str]:
    """("ok" or "degraded", the line) of the excitation run: its cycles in RUN against the
    excitation's length, the exit codes, a FAULT, the recorder's losses."""
    problems, said = [], []
    running = int(np.sum(run.status["state"] == 2.0)) if "state" in run.status else 0
    expected = round(duration * rate)
    said.append(f"{running} cycles of the {duration:.1f} s excitation in RUN (of {expected})")
    if running < expected:
        problems.append(f"{running} of the excitation's {expected} cycles in RUN")
    return _judged(problems, said, run, codes, recorded,
                   ": identify names the missing cycles")


def _judged(problems: list[str], said: list[str], run: RunData, codes: dict[str, int],
            recorded: dict[str, int] | None, losses_note: str = "") -> tuple[str, str]:
    """Both demos' verdict from what each judged, plus what they share: the exit codes, a
    FAULT, the recorder's losses (``losses_note`` after them)."""
    bad = {name: code for name, code in codes.items() if code != 0}
    said.append("exit codes 0")
    if bad:
        problems.append("exit codes " + ", ".join(f"{n} {c}" for n, c in bad.items()))
    if fault := _fault_said(run):
        problems.append(fault)
    if recorded is not None:
        said.append(f"recorder {recorded['dropped']} dropped, {recorded['lost']} lost")
        if recorded["dropped"] or recorded["lost"]:
            problems.append(f"the recorder dropped {recorded['dropped']} and lost "
                            f"{recorded['lost']}{losses_note}")
    if problems:
        return "degraded", "DEGRADED: " + "; ".join(problems)
    return "ok", "ok: " + "; ".join(said)


@contextmanager
def _bag_on_failure(bag: Path, log):
    """A run that fails (its processes stopped): its bag is removed when it holds no
    control cycle (nothing to analyse or identify, and a glob over the runs would take
    it), else kept and named."""
    from ehydraulic_control.data.bag import BagError

    try:
        yield
    except Exception:
        if bag.exists():
            try:
                load_run(bag)
            except (BagError, OSError, ValueError):
                bag.unlink()
                log(f"  no control cycle was recorded: {bag.name} removed")
            else:
                log(f"  the run's bag up to the failure was kept: {bag}")
        raise


def _say_recorder(bag: Path, log) -> None:
    """The recorder's written, dropped and lost counts, from its last report in the bag."""
    counts = recorder_counts(bag)
    if counts is None:
        log("  recorder: no report of its own in the bag")
        return
    log(f"  recorder: {counts['messages']} messages written, {counts['dropped']} dropped, "
        f"{counts['lost']} lost (its last report, up to a second before the end)"
        + ("" if counts["dropped"] == counts["lost"] == 0 else
           "; the run's data has gaps: ehydraulic analyze and identify name them"))


def port_free(port: int) -> bool:
    """Whether a server could listen on 127.0.0.1:``port`` now (the station's address)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


#: how long a demo looks for another controller on its domain before it starts [s]
LOOK_AROUND_S = 1.0


def _controllers(node) -> int:
    """How many nodes named ``controller`` in the root namespace ``node`` sees."""
    return sum(name == "controller" and ns == "/"
               for name, ns in node.get_node_names_and_namespaces())


def _shared_domain(domain: int) -> DemoError:
    return DemoError(f"a controller already runs on ROS_DOMAIN_ID {domain}; stop it, "
                     f"or give the demo another --domain")


def refuse_a_running_controller(domain: int) -> None:
    """DemoError when a node named ``controller`` already answers on ``domain``: the
    demo's own would share its topics and services with it, and its services answer
    one or the other. Looked for ``LOOK_AROUND_S`` before anything is made; one that
    discovery shows later is caught by the run's own watch (``_lockstep_chain``)."""
    with ros_probe(domain, "ehydraulic_demo_look") as (node, executor):
        if spin_until(executor, lambda: _controllers(node) > 0, LOOK_AROUND_S, 0.05):
            raise _shared_domain(domain)


def _run_files(out_dir: str | os.PathLike, prefix: str) -> tuple[Path, Path]:
    """The run's bag and log folder in ``out_dir`` (made), named by the UTC time."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    return out / f"{prefix}-{stamp}.mcap", out / f"{prefix}-{stamp}-logs"


@contextmanager
def _lockstep_chain(domain: int, logs: Path, bag: Path, controller_args: list[str],
                    plant_args: list[str], station_port: int | None, log, ready_extra):
    """recorder, controller (simulated time, autostart, ``controller_args``) and the
    station, then plant_sim in lockstep (``plant_args``) once they all listen and
    ``ready_extra(node)``; yields (probe node, executor, processes, [simulated time],
    alive(), the station or None, exit codes); every process is stopped after."""
    from sensor_msgs.msg import JointState

    with ros_probe(domain, "ehydraulic_demo") as (node, executor), node_group() as procs:
        sim_time = [0.0]
        # the simulated time from the samples' stamps: plant_sim's lockstep waits for this
        # subscription (lockstep_min_subscribers), so the probe sees the run from its first
        # sample; a /clock subscription could match seconds late on a busy machine
        node.create_subscription(JointState, JOINT_STATES_TOPIC, lambda m: (
            sim_time.__setitem__(0, m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)), 10)
        codes: dict[str, int] = {}
        procs["recorder"] = NodeProcess("recorder", "--ros-args", "-p", f"output:={bag}",
                                        domain=domain, log_dir=logs)
        procs["controller"] = NodeProcess(
            # lockstep applies each command from its own sample: no delay to predict
            "controller", "--ros-args", "-p", "use_sim_time:=true", "-p", "autostart:=true",
            "-p", "delay_samples:=0", *controller_args, domain=domain, log_dir=logs)
        if station_port is not None and not port_free(station_port):
            log(f"  station: port {station_port} on 127.0.0.1 is taken (another demo's "
                f"station?); this demo runs without one (--station-port N for another)")
            station_port = None
        if station_port is not None:
            station = procs["station"] = NodeProcess(
                "station", "--ros-args", "-p", f"port:={station_port}", "-p",
                "bridge_node:=''", domain=domain, log_dir=logs)
            log(f"  station: ws://127.0.0.1:{station_port} (Foxglove: open connection, "
                f"Foxglove WebSocket; layout config/foxglove/station.json)")
        else:
            station = None

        def alive() -> None:
            for name, p in procs.items():
                if not p.running() and name != "station":  # a bystander
                    raise DemoError(f"{name} exited with {p.proc.returncode}:\n{p.log()}")
            # discovery on a loaded machine can show another one only after the look
            # before the start: two answer the same services, so the run ends
            if _controllers(node) > 1:
                raise _shared_domain(domain)

        def ready() -> bool:
            alive()
            return (ready_extra(node)
                    and _controllers(node) >= 1  # its own, not only another's readers
                    and node.count_subscribers(STATUS_TOPIC) >= 1
                    and node.count_subscribers(SERVOVALVE_TOPIC) >= 1
                    # the controller, the recorder and this probe
                    and node.count_subscribers(JOINT_STATES_TOPIC) >= 3
                    # the station up too (or gone): its start-up must not slow the run
                    and (station is None or not station.running()
                         or node.count_subscribers(JOINT_STATES_TOPIC) >= 4))

        _wait(executor, ready, 60.0, "the controller and the recorder", logs)
        procs["plant_sim"] = NodeProcess(
            "plant_sim", "--ros-args", "-p", "mode:=lockstep", "-p",
            # the controller, the recorder, this probe, and the station when it serves
            f"lockstep_min_subscribers:={3 + (station is not None and station.running())}",
            "-p", "lockstep_timeout_s:=2.0", *plant_args,
            domain=domain, log_dir=logs)
        yield node, executor, procs, sim_time, alive, station, codes


def _run_on(executor, alive, log) -> None:
    """The rig runs on until SIGINT or SIGTERM (``--keep-running``); a node that dies
    ends it as in the scripted part (``alive`` raises)."""
    log("  running on until Ctrl-C: tune it live with `ehydraulic param set /controller "
        "k_p 347500.0`, `ehydraulic call /controller hold`, or the station")
    stop = []
    # both by hand: a shell's background job starts with SIGINT ignored, and Python then
    # raises no KeyboardInterrupt for it
    previous = {sig: signal.signal(sig, lambda *_: stop.append(True))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not stop:
            alive()
            executor.spin_once(timeout_sec=0.1)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    log("  stopping")


def demo_gain_problem(pole: float, k_p_factor: float) -> str:
    """Why the controller would refuse the demo's gains (the poles at −``pole``, then k_p
    times ``k_p_factor`` live), as its gain check does at 1 kHz with no delay (lockstep);
    empty when both pass. Run before anything starts."""
    from dataclasses import replace

    from ehydraulic_control.controller.checks import gain_check
    from ehydraulic_control.controller.settings import ControllerSettings
    from ehydraulic_control.core.rig import default_rig
    from ehydraulic_control.core.tuning import cascade_gains

    rig = default_rig()
    gains = cascade_gains(pole, rig.m_p)
    for option, value, tried in (("--pole", pole, gains),
                                 ("--k-p-factor", k_p_factor,
                                  replace(gains, k_p=gains.k_p * k_p_factor))):
        problem = gain_check(rig, ControllerSettings(structure="io_linearizing", gains=tried,
                                                     delay_samples=0))
        if problem:
            return f"{option} {value:g}: the controller's gain check refuses it: {problem}"
    return ""


def run_ros_demo(out_dir: str | os.PathLike = "runs", *, domain: int | str | None = None,
                 pole: float = DEFAULT_POLE_RAD_S, k_p_factor: float = 0.5, step: float = 0.01,
                 settle_time: float = 0.5, station_port: int | None = 8765,
                 keep_running: bool = False, log=print) -> DemoResult:
    """Run the demo; returns the bag, its metrics per segment and the exit codes.

    ``station_port``: the Foxglove station's port (None: no station). The
    station is a bystander: if it cannot serve (a port in use), the demo runs on.
    ``keep_running``: after the scripted part, the rig runs on (simulated time
    advancing, the controller holding the last reference) until Ctrl-C (SIGINT) or
    SIGTERM, so that the station, ``ehydraulic param`` and ``ehydraulic call`` can be
    used on it; then it stops and reports as usual.
    """
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from std_srvs.srv import Trigger

    from ehydraulic_control.core.rig import default_rig
    from ehydraulic_control.core.tuning import cascade_gains

    rig = default_rig()
    gains = cascade_gains(pole, rig.m_p)
    k_p_after = gains.k_p * k_p_factor
    domain = domain_id(domain, "--domain")
    refuse_a_running_controller(domain)
    bag, logs = _run_files(out_dir, "demo")
    log(f"ROS demo on ROS_DOMAIN_ID {domain}: plant_sim (lockstep, 1 kHz) + controller "
        f"(io_linearizing, poles -{pole:g}) + recorder, as separate processes")

    controller_args = ["-p", "structure:=io_linearizing", "-p", f"k_o:={gains.k_o!r}",
                       "-p", f"k_p:={gains.k_p!r}", "-p", f"k_v:={gains.k_v!r}",
                       "-p", "reference.type:=tanh_step", "-p",
                       f"reference.amplitude:={step!r}"]
    clients: dict[str, object] = {}

    def make_clients(node) -> bool:
        if not clients:
            clients["params"] = AsyncParameterClient(node, "/controller")
            clients["hold"] = node.create_client(Trigger, "/controller/hold")
            clients["start"] = node.create_client(Trigger, "/controller/start")
        return (clients["params"].services_are_ready() and clients["hold"].service_is_ready()
                and clients["start"].service_is_ready())

    with _bag_on_failure(bag, log), _lockstep_chain(domain, logs, bag, controller_args, [],
                                                   station_port, log, make_clients) as chain:
        _, executor, procs, sim_time, alive, station, codes = chain
        params, hold, start = clients["params"], clients["hold"], clients["start"]
        wall0 = time.monotonic()

        def at(t: float):
            def reached() -> bool:
                alive()
                return sim_time[0] >= t
            return reached

        def call(future, what: str):
            _wait(executor, future.done, 20.0, what, logs)
            return future.result()

        _wait(executor, at(settle_time), 60.0, f"simulated time {settle_time} s", logs)
        result = call(params.set_parameters([Parameter("k_p", Parameter.Type.DOUBLE,
                                                       k_p_after)]), "the k_p change")
        if not result.results[0].successful:
            raise DemoError(f"k_p = {k_p_after:g} refused: {result.results[0].reason}")
        t_change = sim_time[0]
        log(f"  t = {t_change:.3f} s: k_p {gains.k_p:.4g} -> {k_p_after:.4g} N/m by "
            f"SetParameters (as `ros2 param set /controller k_p {k_p_after:.1f}`)")
        call(params.set_parameters([Parameter("reference.amplitude", Parameter.Type.DOUBLE,
                                              -step)]), "the reference change")
        for client, what in ((hold, "hold"), (start, "start")):
            response = call(client.call_async(Trigger.Request()), what)
            if not response.success:
                raise DemoError(f"{what} refused: {response.message}")
        t_end = sim_time[0] + settle_time
        _wait(executor, at(t_end), 60.0, f"simulated time {t_end:.2f} s", logs)
        if keep_running:
            _run_on(executor, alive, log)
            t_end = sim_time[0]
        wall = time.monotonic() - wall0
        for name in ("plant_sim", "controller", "recorder"):
            if name == "recorder":
                time.sleep(0.3)  # the last samples in flight reach the recorder
            codes[name] = procs[name].stop(sig=signal.SIGINT)
        if station is not None:
            if station.running():
                station.stop(sig=signal.SIGINT)
            else:
                log(f"  the station did not serve: {station.log().strip().splitlines()[-1:]}")

    run = load_run(bag)
    pieces = segments(run, rig.i_rated)  # as ehydraulic analyze splits the bag
    log(f"  {t_end:.2f} s simulated in {wall:.1f} s wall time; exit codes "
        + ", ".join(f"{k} {v}" for k, v in codes.items()))
    labels = [f"step 0 -> {step * 1e3:g} mm, k_p = {gains.k_p:.4g}",
              f"step back,     k_p = {k_p_after:.4g}"]
    for label, piece in zip(labels, pieces, strict=False):
        m = piece.tracking
        log(f"  {label:<34} [{piece.t0 - run.status_t[0]:5.3f}, "
            f"{piece.t1 - run.status_t[0]:5.3f}] s  max|e| = {m.max_abs_error * 1e3:6.3f} mm  "
            f"RMS e = {m.rms_error * 1e3:6.3f} mm  saturated {m.saturated_share * 100:4.1f} %")
    changes = ", ".join(f"{c.name}={c.value:.6g} at {c.t:.3f} s" if isinstance(c.value, float)
                        else f"{c.name}={c.value} at {c.t:.3f} s" for c in run.gain_changes)
    log(f"  gain changes in the bag: {changes or 'none'}")
    total = sum(run.counts.values())
    _say_recorder(bag, log)
    log(f"bag: {bag} ({total} messages of the run; logs in {logs})")
    verdict, line = _verdict(run, rig, gains, step, settle_time, codes, recorder_counts(bag))
    log(f"  verdict: {line}")
    log(f"next: ehydraulic analyze {bag} --plot run.png")
    return DemoResult(bag, run, pieces, gains.k_p, k_p_after, codes, verdict)


def run_excitation_demo(out_dir: str | os.PathLike = "runs", *,
                        domain: int | str | None = None, plant_rig: str | None = None,
                        plant_params: Sequence[str] = (), amplitude: float = 0.005,
                        ramp_velocity: float = 0.0025, ramp_travel: float = 0.008,
                        pid_p: float = 1.5, log=print) -> ExcitationResult:
    """A commissioning run on plant_sim (lockstep): the PID tracks the excitation
    reference (:class:`core.reference.Excitation`) on the plant ``plant_rig`` (the
    rig file of the truth; default: the packaged one) with ``plant_params``
    (``plant.valve_bandwidth_hz:=150``, ``sensors.position_noise_std:=1e-6`` …),
    while the controller knows only the packaged rig; returns the bag and the verdict."""
    from ehydraulic_control.core.reference import Excitation

    reference = Excitation(amplitude=amplitude, ramp_velocity=ramp_velocity,
                           ramp_travel=ramp_travel)
    domain = domain_id(domain, "--domain")
    refuse_a_running_controller(domain)
    bag, logs = _run_files(out_dir, "excitation")
    log(f"excitation run on ROS_DOMAIN_ID {domain}: plant_sim (lockstep, 1 kHz"
        f"{', rig ' + str(plant_rig) if plant_rig else ''}) + controller (pid, reference "
        f"excitation, {reference.duration:.1f} s) + recorder")
    controller_args = ["-p", "structure:=pid", "-p", f"pid.p:={pid_p!r}",
                       "-p", "reference.type:=excitation",
                       "-p", f"reference.amplitude:={amplitude!r}",
                       "-p", f"reference.excitation_ramp_velocity:={ramp_velocity!r}",
                       "-p", f"reference.excitation_ramp_travel:={ramp_travel!r}"]
    plant_args = [arg for p in plant_params for arg in ("-p", p)]
    if plant_rig:
        plant_args += ["-p", f"rig_file:={Path(plant_rig).resolve()}"]
    with _bag_on_failure(bag, log), _lockstep_chain(domain, logs, bag, controller_args,
                                                   plant_args, None, log,
                                                   lambda node: True) as chain:
        _, executor, procs, sim_time, alive, _, codes = chain
        wall0 = time.monotonic()
        t_end = reference.duration + 0.5

        def done() -> bool:
            alive()
            return sim_time[0] >= t_end

        _wait(executor, done, 30.0 + 20.0 * t_end, f"simulated time {t_end:.1f} s", logs)
        wall = time.monotonic() - wall0
        for name in ("plant_sim", "controller", "recorder"):
            if name == "recorder":
                time.sleep(0.3)  # the last samples in flight reach the recorder
            codes[name] = procs[name].stop(sig=signal.SIGINT)
    log(f"  {t_end:.1f} s simulated in {wall:.1f} s wall time; exit codes "
        + ", ".join(f"{k} {v}" for k, v in codes.items()))
    _say_recorder(bag, log)
    log(f"bag: {bag} (logs in {logs})")
    verdict, line = _excitation_verdict(load_run(bag), codes, recorder_counts(bag),
                                        reference.duration)
    log(f"  verdict: {line}")
    log(f"next: ehydraulic identify {bag} --out identified.yaml")
    return ExcitationResult(bag, verdict)
