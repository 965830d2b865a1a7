"""The front's side of the compiled rig cycle: tables, settings, requests, the reference.

:class:`RigCycle` builds what :func:`cycle.kernel.run_cycles` needs from the
device file (the TPDO and RPDO layouts, each channel's scaling and live
range) and from :class:`controller.settings.ControllerSettings` (the settings
block), compiles and warms the kernel up before anything starts (a kernel
that does not compile refuses to start, in one line naming the law), and runs
it in a thread of its own. From other threads it

- takes new settings (:meth:`apply`: validated by ``ControllerSettings``
  already, written under the sequence lock) and requests (:meth:`request`:
  the kernel runs them at the next cycle boundary and says done or refused);
- fills the reference ahead of the kernel (:meth:`fill`): the reference
  generator of ``core.reference``, the same object the offline runner uses,
  evaluated at the samples to come;
- beats for the kernel's front watch (:meth:`beat`): no beat for
  ``front_timeout_s`` trips the supervisor with ``front_action`` (hold by
  default).

The kernel runs the PID family and the sample-rate law (near-IO or cascade with
its predictor, sampled force loop, integral, nominal valve and horizon: the
valve-aware law); the force structure and the continuous forms still run in
:class:`controller.rig_loop.RigLoop`, and a setting for them is refused here.
"""

from __future__ import annotations

import json
import math
import os
import select
import subprocess
import sys
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ehydraulic_control.canopen.devices import BridgeDevices
from ehydraulic_control.canopen.frames import pdo_layout
from ehydraulic_control.controller.cycle_ring import CycleRing
from ehydraulic_control.controller.settings import ControllerSettings, make_law
from ehydraulic_control.controller.supervisor import law_kept
from ehydraulic_control.controller.timing import TimingSettings
from ehydraulic_control.core.laws import ANTI_WINDUP_CODES, highpass_alpha
from ehydraulic_control.core.reference import reach_problem
from ehydraulic_control.core.rig import RigParameters
from ehydraulic_control.core.sample_rate import Q_K_I, Q_K_O, Q_K_P, Q_K_V
from ehydraulic_control.cycle import blocks as b
from ehydraulic_control.cycle import kernel
from ehydraulic_control.cycle.loop_process import TABLES

__all__ = ["FILL_MARGIN_S", "FRONT_TIMEOUT_S", "KERNEL_STRUCTURES", "RigCycle", "channel_table",
           "kernel_problem", "loop_process_command", "loop_tables", "pack_law",
           "reference_rows_for", "settings_fields"]

KERNEL_STRUCTURES = ("pid", "io_linearizing", "cascade")
ROLES = ("piston", "p_b", "p_t")  # the kernel's x_p, p_b, p_t
#: the loop process's start [s]: Python and the modules, then the kernel from the cache
PROCESS_START_S = 60.0
#: the front watch [s]: no beat from the front this long trips ``front_action``. A loaded
#: machine can stall a Python front for half a second (a CI run did), and the kernel keeps
#: every interlock meanwhile, so the watch is for a front that is gone, not a slow one
FRONT_TIMEOUT_S = 2.0
#: how much further ahead [s] than the front watch the front fills the reference, so that
#: a stalled front trips the watch (named: the front) before the reference runs dry
FILL_MARGIN_S = 0.5


def reference_rows_for(rate_hz: float, front_timeout_s: float = FRONT_TIMEOUT_S) -> int:
    """The reference table's rows at ``rate_hz``: the fill ahead and a second more."""
    return max(8192, math.ceil((front_timeout_s + FILL_MARGIN_S + 1.0) * rate_hz))


def kernel_problem(settings: ControllerSettings) -> str:
    """Why the compiled cycle cannot run ``settings`` ("" when it can)."""
    if settings.structure not in KERNEL_STRUCTURES:
        return (f"the compiled rig cycle runs {', '.join(KERNEL_STRUCTURES)}, not "
                f"structure {settings.structure!r}")
    if settings.structure != "pid" and not settings.uses_sampled:
        # the continuous forms are the paper's laws without a sample of delay: a rig has one
        return (f"the compiled rig cycle runs {settings.structure} as the sample-rate law "
                f"(delay_samples ≥ 1, or another of its additions), not its continuous "
                f"form (delay_samples 0)")
    return ""


def channel_table(devices: BridgeDevices,
                  actuator: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The input TPDOs (ids, lengths) and one row per measured channel (kernel.C_*
    columns), each of ``actuator``."""
    tpdos = [d.tpdo[0] for d in devices.inputs]
    rows = []
    for role, name in enumerate(ROLES):
        channel = devices.channel(name)
        for j, pdo in enumerate(tpdos):
            keys = [(i, s) for i, s, _ in pdo.entries]
            if (channel.index, channel.subindex) in keys:
                layout = pdo_layout(pdo)
                k = keys.index((channel.index, channel.subindex))
                live = channel.live or (0, 0)
                rows.append((j, layout.offsets[k], layout.sizes[k], int(layout.signed[k]),
                             channel.scale, channel.offset, channel.low, channel.high,
                             live[0], live[1], float(channel.live is not None), role,
                             actuator))
                break
        else:
            raise ValueError(f"channel {name} is in no input device's first TPDO")
    ids = np.array([p.cob_id for p in tpdos], np.int64)
    lengths = np.array([pdo_layout(p).length for p in tpdos], np.int64)
    return ids, lengths, np.array(rows, np.float64)


def _entry(layout, pdo, obj: tuple[int, int]) -> tuple[int, int]:
    keys = [(i, s) for i, s, _ in pdo.entries]
    if obj not in keys:
        raise ValueError(f"PDO {pdo.cob_id:#x} does not map {obj[0]:#06x}.{obj[1]}")
    k = keys.index(obj)
    return layout.offsets[k], layout.sizes[k]


def loop_tables(devices: BridgeDevices) -> dict[str, np.ndarray]:
    """Every table of :func:`kernel.run_cycles` for the device file: one actuator, the
    valve's and the set-point's tables with a row for it."""
    ids, lengths, channels = channel_table(devices)
    status, rpdo = devices.valve.tpdo[0], devices.valve.rpdo[0]
    s_layout, r_layout = pdo_layout(status), pdo_layout(rpdo)
    valve = np.array([[status.cob_id, s_layout.length, *_entry(s_layout, status, (0x6041, 0)),
                       *_entry(s_layout, status, (0x6301, 1))]], np.int64)
    command = np.array([[rpdo.cob_id, r_layout.length, *_entry(r_layout, rpdo, (0x6040, 0)),
                         *_entry(r_layout, rpdo, (0x6300, 1))]], np.int64)
    return {"tpdo_ids": ids, "tpdo_lengths": lengths, "channels": channels, "valve": valve,
            "rpdo": command}


def settings_fields(rig: RigParameters, s: ControllerSettings, law_epoch: float,
                    fixed: dict[str, float]) -> dict[str, float]:
    """The settings block's fields for ``s`` on ``rig`` (the PID's, the limits', the rig's,
    the velocity estimate's) and the ``fixed`` ones the loop sets (the valve's scaling,
    the late limit, the front watch); the sampled law's regions: :func:`pack_law`."""
    g, lim, dt = s.pid, s.limits, 1.0 / s.control_rate
    action = b.ACTION_CODES
    return {
        "law": b.LAW_PID if s.structure == "pid" else b.LAW_SAMPLED,
        "law_epoch": law_epoch,
        "estimator": float(s.velocity_estimator == "observer"),
        "v_tau": 1.0 / (2.0 * math.pi * s.velocity_cutoff_hz),
        "v_omega": 2.0 * math.pi * s.velocity_observer_hz, "F_L": rig.F_L,
        "p": g.p, "i": g.i, "d": g.d, "ff": g.ff,
        "tau": 1.0 / (2.0 * math.pi * g.d_filter_hz),
        "anti_windup": float(ANTI_WINDUP_CODES[g.anti_windup]),
        "tracking_time": g.tracking_time_s, "aff": g.aff, "dp": g.dp,
        "dp_alpha": highpass_alpha(g.dp_highpass_hz, dt), "i_v_off": rig.i_v_off,
        "i_rated": rig.i_rated, "dt": dt, "A_b": rig.A_b, "A_t": rig.A_t,
        "position_min": lim.position_min, "position_max": lim.position_max,
        "position_action": action[lim.position_action],
        "pressure_min": lim.pressure_min, "pressure_max": lim.pressure_max,
        "pressure_action": action[lim.pressure_action],
        "tracking_error_max": lim.tracking_error_max,
        "tracking_action": action[lim.tracking_action],
        "saturation_time_max": lim.saturation_time_max,
        "saturation_action": action[lim.saturation_action],
        "stale_periods": float(lim.stale_periods),
        "stale_action": action[lim.stale_action],
        "input_action": action[lim.input_action],
    } | fixed


def pack_law(values: np.ndarray, rig: RigParameters, s: ControllerSettings) -> None:
    """Into the settings ``values``: the regions the kernel's laws read, the sampled law's
    parameters (the same :class:`SampledController` packs them), the rig's and the nominal
    plant's vectors and the horizon's weights."""
    v = values
    v[b.S_RIG:b.S_PLANT] = rig.vector()
    if s.structure == "pid":  # its record still carries the cascade gains set
        for k, value in ((Q_K_O, s.gains.k_o), (Q_K_P, s.gains.k_p),
                         (Q_K_V, s.gains.k_v), (Q_K_I, s.k_i)):
            v[b.S_LAW_Q + k] = value
        return
    q, _, plant, weights = make_law(rig, s).parameters()
    v[b.S_LAW_Q:b.S_RIG] = q
    v[b.S_PLANT:b.S_WEIGHTS] = plant
    v[b.S_WEIGHTS:] = 0.0
    v[b.S_WEIGHTS:b.S_WEIGHTS + weights.size] = weights


def loop_process_command() -> tuple[list[str], dict[str, str]]:
    """The loop process's command and environment: this package's copy, the front's own
    (first on its path; ``-P``: not a package in the working folder, which would be
    another copy, with its own numba cache to fill)."""
    root = str(Path(__file__).resolve().parent.parent.parent)
    path = [root, *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    return ([sys.executable, "-P", "-m", "ehydraulic_control.cycle.loop_process"],
            os.environ | {"PYTHONPATH": os.pathsep.join(path)})


class RigCycle:
    """The kernel's thread and blocks (module docstring)."""

    def __init__(self, devices: BridgeDevices, rig: RigParameters,
                 settings: ControllerSettings, valve_rated: float, full_scale: int,
                 late_limit: int = 10, front_timeout_s: float = FRONT_TIMEOUT_S,
                 front_action: str = "hold", ring: CycleRing | None = None,
                 reference_rows: int | None = None,
                 thread_setup: Callable[[str], object] | None = None,
                 loop_process: TimingSettings | None = None) -> None:
        if problem := kernel_problem(settings):
            raise ValueError(problem)
        if front_action not in b.ACTION_CODES:
            raise ValueError(f"front_action = {front_action!r} must be one of "
                             f"{tuple(b.ACTION_CODES)}")
        self.rig = rig
        self.settings = settings
        self.period_ns = round(1e9 / settings.control_rate)
        self.tables = loop_tables(devices)
        #: how far ahead [s] :meth:`fill` evaluates the reference: past the front watch
        self.fill_ahead_s = front_timeout_s + FILL_MARGIN_S
        if reference_rows is None:
            reference_rows = reference_rows_for(settings.control_rate, front_timeout_s)
        #: the loop's own process (:mod:`cycle.loop_process`) with this timing, else a
        #: thread of this one; its blocks are then in a memory file the child maps
        self.loop_process = loop_process
        self._process: subprocess.Popen | None = None
        self.loop_report: dict[str, str] = {}  # what the OS granted the loop's process
        if loop_process is None:
            self._blocks_fd, self.all_blocks = -1, b.new_blocks(reference_rows)
        else:
            self._blocks_fd, self._memory, self.all_blocks = b.shared_blocks(reference_rows)
            weakref.finalize(self, os.close, self._blocks_fd)
        #: the one actuator's views (blocks.actuator_blocks) and the bus's counters
        self.blocks = b.actuator_blocks(self.all_blocks, 0)
        self.ring = ring if ring is not None else CycleRing.create(
            capacity=16384, width=len(kernel.RECORD))
        self._fixed = {"valve_rated": valve_rated, "full_scale": float(full_scale),
                       "late_limit": float(late_limit), "front_action": float(
                           b.ACTION_CODES[front_action]),
                       "front_timeout_periods": float(math.ceil(
                           front_timeout_s * settings.control_rate))}
        self._lock = threading.Lock()  # one writer of the settings block
        self._values = np.zeros(b.SETTINGS_LENGTH)
        self._law_epoch = 0.0
        self._reference = None  # the generator of the run being filled
        self._filled = 0
        self._thread: threading.Thread | None = None
        self.native_id = 0  # the kernel thread's id, once it runs
        #: run in the kernel's thread as ``thread_setup("loop")`` before its first cycle
        #: (SCHED_FIFO, CPUs: controller.timing.Timing.prepare_thread)
        self.thread_setup = thread_setup
        self.apply(settings)

    # ------------------------------------------------------------ settings

    def settings_values(self, s: ControllerSettings) -> dict[str, float]:
        """The settings block's fields for ``s`` (:func:`settings_fields`)."""
        return settings_fields(self.rig, s, self._law_epoch, self._fixed)

    def _write(self, **values: float) -> None:
        for name, value in values.items():
            self._values[b.SETTINGS.index(name)] = value
        b.write_settings(self.blocks["settings"], self._values)

    def _pack_law(self, s: ControllerSettings) -> None:
        """The sampled law's regions (:func:`pack_law`), written with the next :meth:`_write`."""
        pack_law(self._values, self.rig, s)

    def apply(self, settings: ControllerSettings) -> None:
        """New settings from the next cycle boundary; the law keeps its state.

        ValueError (one line) for settings the kernel does not run; a change of
        the control rate is refused (the SYNC period owns it)."""
        if problem := kernel_problem(settings):
            raise ValueError(problem)
        if round(1e9 / settings.control_rate) != self.period_ns:
            raise ValueError(f"control_rate = {settings.control_rate:g} Hz: the cycle runs "
                             f"at {1e9 / self.period_ns:g} Hz (the bridge's SYNC period)")
        with self._lock:
            if not law_kept(self.settings, settings):
                self._law_epoch += 1.0  # the kernel starts the law afresh, as the core does
            self.settings = settings
            self._pack_law(settings)
            self._write(**self.settings_values(settings))

    def set_full_scale(self, full_scale: int) -> None:
        """The valve's set-point count for the rated current (the bridge reads it from the
        valve at identify, after this cycle is built)."""
        with self._lock:
            self._fixed["full_scale"] = float(full_scale)
            self._write(full_scale=float(full_scale))

    def arm(self, armed: bool, trip: str = "") -> None:
        """Pass samples on and command (the valve is ACTIVE), or not. ``trip``: why the
        bridge stopped it (a device's fault): the supervisor trips too, with zero current,
        at the same boundary, so that a reset starts the law afresh."""
        with self._lock:
            values = {"armed": float(armed)}
            if trip:
                values |= {"request_seq": self._values[b.S_REQUEST_SEQ] + 1.0,
                           "request": float(b.R_TRIP),
                           "request_arg": float(b.ACTION_CODES["disable"]),
                           "request_cause": float(kernel.EXTERNAL)}
            self._write(**values)

    # ------------------------------------------------------------ requests

    @property
    def counters(self) -> dict[str, int]:
        """The bus's counters and the actuator's, by name."""
        bus, k = self.blocks["bus"], self.blocks["counters"]
        return {name: int(bus[i]) for i, name in enumerate(b.BUS_COUNTERS)} | {
            name: int(k[i]) for i, name in enumerate(b.COUNTERS)}

    def request(self, code: int, timeout: float = 1.0, arg: float = 0.0,
                cause: int = 0) -> bool:
        """Run request ``code`` (blocks.R_*) at the next boundary; True when done.

        TimeoutError when the kernel does not get to it within ``timeout``."""
        k = self.blocks["counters"]
        with self._lock:
            seq = self._values[b.S_REQUEST_SEQ] + 1.0
            self._write(request_seq=seq, request=float(code), request_arg=arg,
                        request_cause=float(cause))
        deadline = time.monotonic() + timeout
        while k[b.K_REQUEST_DONE] != int(seq):
            if time.monotonic() > deadline or not self.running:
                raise TimeoutError(f"the rig cycle did not take the request within "
                                   f"{timeout:.3g} s")
            time.sleep(0.0005)
        return bool(k[b.K_REQUEST_RESULT])

    def prepare_run(self) -> str:
        """The reference from the present position, checked and filled ahead: the first
        half of a start (why not, or "")."""
        k, z = self.blocks["counters"], self.blocks["state"]
        if k[b.K_STATE] != kernel.HOLD:
            return f"start needs HOLD, state is {self.state}"
        x = float(z[b.Z_LAST_X])
        reference = self.settings.reference.build(x)
        lim = self.settings.limits
        if problem := reach_problem(reference, lim.position_min, lim.position_max):
            return f"start refused from x_p = {x:.6f} m: {problem}"
        self._reference, self._filled = reference, 0
        k[b.K_REF_WRITTEN] = 0
        self.fill()
        return ""

    def start_reference(self, timeout: float = 1.0) -> tuple[bool, str]:
        """HOLD → RUN on the settings' reference, from the present position."""
        if problem := self.prepare_run():
            return False, problem
        x = float(self.blocks["state"][b.Z_LAST_X])
        if not self.request(b.R_START, timeout):
            return False, f"start needs HOLD, state is {self.state}"
        return True, f"RUN {self.settings.reference.type} from x_p = {x:.6f} m"

    def fill(self, ahead: float | None = None) -> int:
        """Evaluate the reference ``ahead`` [s] of the kernel (``fill_ahead_s`` by
        default; never more than the table holds); the rows written."""
        if self._reference is None:
            return 0
        ahead = self.fill_ahead_s if ahead is None else ahead
        k, table = self.blocks["counters"], self.blocks["reference"]
        rows = table.shape[0]
        # before RUN begins the kernel's index is still the last run's
        taken = int(k[b.K_RUN_INDEX]) if k[b.K_STATE] == kernel.RUN else 0
        want = min(taken + round(ahead * self.settings.control_rate), taken + rows - 1)
        dt = 1.0 / self.settings.control_rate
        start = self._filled
        for m in range(start, want):
            table[m % rows] = tuple(self._reference((m + 1) * dt))
        if want > start:
            self._filled = want
            k[b.K_REF_WRITTEN] = want  # after the rows
        return max(0, want - start)

    def beat(self) -> None:
        """The front is alive (the kernel's front watch)."""
        self.blocks["bus"][b.B_FRONT_BEAT] += 1

    def serve(self, period_s: float = 0.01) -> None:
        """The front's duty until the kernel ends: beat and fill the reference every
        ``period_s`` (its own thread; the front process's, or the loop's for tests)."""
        while self.running:
            self.beat()
            self.fill()
            time.sleep(period_s)

    @property
    def state(self) -> str:
        return ("DISABLED", "HOLD", "RUN", "FAULT")[int(self.blocks["counters"][b.K_STATE])]

    # ------------------------------------------------------------ the thread

    def warm_up(self) -> None:
        """Compile (or load) the kernels and run the supervisor once on scratch blocks:
        RuntimeError naming the law when they do not compile."""
        try:
            scratch = b.actuator_blocks(b.new_blocks(4), 0)
            s = scratch["settings"]
            s[:] = self._values
            kernel.supervise(s, scratch["counters"], scratch["state"], scratch["reference"],
                             0.0, 0.0, 0.0, 0.0, np.zeros(4))
            self._compile_loop()
        except Exception as exc:  # numba's errors are many kinds
            raise RuntimeError(f"the rig cycle's kernel for law {self.settings.structure} "
                               f"does not compile: {type(exc).__name__}: "
                               f"{str(exc).splitlines()[0] if str(exc) else ''}") from None

    def _compile_loop(self) -> None:
        """Compile run_cycles by calling it with stop set: it returns at once, sends nothing."""
        import socket

        a, c = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            scratch = b.new_blocks(4)
            scratch["bus"][b.B_STOP] = 1
            ring = self.ring
            kernel.run_cycles(a.fileno(), a.fileno(), self.period_ns, 0,
                              *(scratch[name] for name in b.BLOCKS), *self._table_args(),
                              (ring.header[:1] * 0,), (ring.stamps[:1] * 0,),
                              (ring.rows[:1] * 0,))
        finally:
            a.close()
            c.close()

    def _table_args(self) -> tuple[np.ndarray, ...]:
        t = self.tables
        return t["tpdo_ids"], t["tpdo_lengths"], t["channels"], t["valve"], t["rpdo"]

    def start(self, fd_rx: int, fd_tx: int, start_ns: int | None = None,
              serve: bool = True) -> None:
        """Run the kernel on the sockets ``fd_rx`` / ``fd_tx`` (frames of
        :mod:`canopen.frames`) from the next period; ``serve``: with a thread that
        runs :meth:`serve` (else the front calls it)."""
        if self.running:
            raise RuntimeError("the rig cycle runs already")
        self.warm_up()
        bus = self.blocks["bus"]
        bus[b.B_STOP] = 0
        bus[b.B_EXIT] = 0
        bus[b.B_RUNNING] = 0
        start_ns = time.time_ns() if start_ns is None else start_ns
        ring = self.ring
        blk = self.all_blocks
        if self.loop_process is not None:
            self._start_process(fd_rx, fd_tx, start_ns)
            self._serve(serve)
            return

        def target() -> None:
            self.native_id = threading.get_native_id()  # (its CPU time: /proc's task entry)
            if self.thread_setup is not None:
                self.thread_setup("loop")
            kernel.run_cycles(fd_rx, fd_tx, self.period_ns, start_ns,
                              *(blk[name] for name in b.BLOCKS), *self._table_args(),
                              (ring.header,), (ring.stamps,), (ring.rows,))

        self._thread = threading.Thread(target=target, name="rig cycle", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 5.0
        while not bus[b.B_RUNNING] and not bus[b.B_EXIT]:
            if time.monotonic() > deadline:
                raise RuntimeError("the rig cycle did not start within 5 s")
            time.sleep(0.001)
        self._serve(serve)

    def _serve(self, serve: bool) -> None:
        if serve:
            self._front = threading.Thread(target=self.serve, name="rig cycle front",
                                           daemon=True)
            self._front.start()

    def _start_process(self, fd_rx: int, fd_tx: int, start_ns: int) -> None:
        """The kernel in a process of its own (:mod:`cycle.loop_process`): it inherits
        the blocks, the ring and the two sockets, says what the OS granted it, and runs.
        RuntimeError (one line) when it does not start."""
        if self.ring.fd is None:
            raise RuntimeError("the rig cycle's ring is not this process's to hand over")
        spec = {"blocks_fd": self._blocks_fd, "reference_rows": self.blocks["reference"].shape[0],
                "actuators": self.all_blocks["settings"].shape[0],
                "ring_fds": [self.ring.fd], "fd_rx": fd_rx, "fd_tx": fd_tx,
                "period_ns": self.period_ns, "start_ns": start_ns,
                "tables": {name: self.tables[name].tolist() for name in TABLES},
                "timing": asdict(self.loop_process)}
        argv, env = loop_process_command()
        self._process = subprocess.Popen(
            argv, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            pass_fds=sorted({self._blocks_fd, self.ring.fd, fd_rx, fd_tx}),
            start_new_session=True)  # a terminal's Ctrl-C goes to the front, which stops it
        self._process.stdin.write(json.dumps(spec) + "\n")
        self._process.stdin.close()
        # its first line once the timing is set (the kernel loads from numba's cache,
        # which warm_up has just filled: a cold one compiles for tens of seconds)
        ready, _, _ = select.select([self._process.stdout], [], [], PROCESS_START_S)
        line = self._process.stdout.readline() if ready else ""
        try:
            said = json.loads(line)
        except ValueError:
            self._end_process()
            raise RuntimeError(f"the rig cycle's loop process did not start within "
                               f"{PROCESS_START_S:g} s (exit code "
                               f"{self._process.returncode})") from None
        self.loop_report = {k: str(v) for k, v in said["timing"].items()}
        self.native_id = said["pid"]
        bus = self.blocks["bus"]
        deadline = time.monotonic() + PROCESS_START_S
        while not bus[b.B_RUNNING] and not bus[b.B_EXIT]:
            if time.monotonic() > deadline or self._process.poll() is not None:
                self._end_process()
                raise RuntimeError(f"the rig cycle's loop process did not start its cycle "
                                   f"within {PROCESS_START_S:g} s (exit code "
                                   f"{self._process.returncode})")
            time.sleep(0.001)

    def _end_process(self, timeout: float = 1.0) -> None:
        process = self._process
        if process is None:
            return
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        process.stdout.close()

    @property
    def process_ended(self) -> str:
        """Why the loop's process ended on its own (its exit code), "" while it runs or
        when it runs in a thread."""
        process = self._process
        if process is None or process.poll() is None:
            return ""
        return f"the rig cycle's loop process ended (exit code {process.returncode})"

    @property
    def running(self) -> bool:
        if self._process is not None and self._process.poll() is not None:
            return False  # killed: its counters say what they said last
        return bool(self.blocks["bus"][b.B_RUNNING])

    def stop(self, timeout: float = 1.0) -> None:
        """End the loop at its next boundary (set-point 0 and HOLD when it was held)."""
        self.blocks["bus"][b.B_STOP] = 1
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        if self._process is not None:
            self._end_process(timeout)
            self._process = None
