"""Message conversion for the topic contract of docs/design.md, Topics (the nodes' only ROS glue).

Channels are matched by name, never by index. Parsing raises
:class:`MessageError` with a reason a user can act on.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState

from ehydraulic_control.data.topics import (
    JOINT_STATES_TOPIC,
    PRESSURES_TOPIC,
    SERVOVALVE_TOPIC,
    STATUS_TOPIC,
)

#: History of each per-cycle topic's writer (reliable, keep last): one second at 1 kHz, so
#: a reader that falls behind for a moment (a loaded machine, a bag flush) still gets
#: every message; the writer never blocks, it overwrites only what is a second old.
CYCLE_HISTORY = 1000


#: Fast DDS's transports for every node run_node starts, unless the environment names its
#: own (``FASTDDS_BUILTIN_TRANSPORTS``, or a profiles file). Its default adds shared
#: memory, and a writer that meets a new shared-memory reader (``ros2 topic echo``, a
#: bag, a viewer) checks the reader's port before its first send: the check can sleep a
#: third of the reader's ``healthy_check_timeout_ms`` (1 s unless it says otherwise)
#: inside publish, so a loop stops for 333 ms when a node joins (the reader's own
#: setting: a profile on our side cannot shorten it). UDP makes no such check. Under
#: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` rmw_fastrtps installs its own transports
#: (shared memory among them) and this choice has no effect.
LOOP_TRANSPORTS = "UDPv4"
TRANSPORT_ENVIRONMENT = ("FASTDDS_BUILTIN_TRANSPORTS", "FASTRTPS_DEFAULT_PROFILES_FILE",
                         "FASTDDS_DEFAULT_PROFILES_FILE")


def choose_transports(environ: dict[str, str] | os._Environ) -> None:
    """Set :data:`LOOP_TRANSPORTS` in ``environ`` unless it chooses the transports itself."""
    if not any(environ.get(name) for name in TRANSPORT_ENVIRONMENT):
        environ["FASTDDS_BUILTIN_TRANSPORTS"] = LOOP_TRANSPORTS


#: Where Fast DDS keeps its shared-memory ports and segments on Linux (boost.interprocess).
SHM_DIR = "/dev/shm"
#: A segment still empty this long after it was made has lost its maker [s]: the maker
#: sizes it in the same call that creates it.
STALE_SEGMENT_AGE_S = 60.0


def clear_stale_segments(shm_dir: str = SHM_DIR, min_age_s: float = STALE_SEGMENT_AGE_S,
                         now: float | None = None) -> list[str]:
    """Remove the Fast DDS shared-memory files a killed process left empty; their names.

    Under ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` rmw_fastrtps always adds the
    shared-memory transport. boost.interprocess creates a port's file, then sizes it;
    a process killed between the two leaves a file of 0 bytes and no lock file, which
    Fast DDS's own zombie check (it looks at the lock) never clears, and every later
    participant that opens that port waits for the size forever, inside ``create_node``.
    A file that is still empty a minute after it was made can only be such a remnant.
    """
    import time

    now = time.time() if now is None else now
    removed = []
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return removed
    for name in names:
        # lock files (_el, _sl) are empty by design; semaphores are named sem.*
        if not name.startswith("fastrtps_") or name.endswith(("_el", "_sl")):
            continue
        path = os.path.join(shm_dir, name)
        try:
            info = os.stat(path)
            if info.st_size == 0 and now - info.st_mtime > min_age_s:
                os.unlink(path)
                removed.append(name)
        except OSError:  # gone meanwhile, or not ours to remove
            continue
    return removed


def loop_qos():
    """The QoS of a loop's own reader (the controller's samples, plant_sim's commands):
    best effort, the newest only. A reliable reader delivers in order, so one sample
    lost in transport holds every later one until the writer repairs it, and a loop
    that answers in turn is late by its queue: either way the command is old. A lost
    sample costs one period's hold instead (lockstep sends again what got no answer).
    """
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.BEST_EFFORT)


def take_waiting(subscription, with_info: bool = False) -> list:
    """The messages waiting in ``subscription``'s reader, taken as the executor takes
    them (``Subscription.handle.take_message``), oldest first; ``with_info``: each as
    (message, its rmw message info: received_timestamp, publication_sequence_number…).

    Under load a message can sit in the reader with no event for the executor
    (rmw_fastrtps with the EventsExecutor: in the realtime quick start plant_sim held
    one command for tens of periods while the controller sent one every period and
    the recorder got each). A loop that looks at its own deadlines bounds that wait.
    """
    taken = []
    while True:
        with subscription.handle:
            got = subscription.handle.take_message(subscription.msg_type, subscription.raw)
        if got is None:
            return taken
        taken.append(got if with_info else got[0])

__all__ = [
    "CYCLE_HISTORY",
    "JOINT_STATES_TOPIC",
    "LOOP_EXECUTOR",
    "PRESSURES_TOPIC",
    "SERVOVALVE_TOPIC",
    "STATUS_TOPIC",
    "JointStateBytes",
    "MessageError",
    "choose_transports",
    "clear_stale_segments",
    "diagnostic_array",
    "diagnostic_status",
    "durations_ms",
    "joint_state",
    "loop_qos",
    "make_executor",
    "parse_current",
    "parse_position",
    "parse_pressures",
    "run_node",
    "stamp_to_ns",
    "take_waiting",
    "time_from_ns",
]


PRESSURE_NAMES = ("p_b", "p_t")
OPTIONAL_PRESSURE_NAMES = ("p_s", "p_r")


class MessageError(ValueError):
    """A message does not follow the topic contract."""


def stamp_to_ns(stamp: Time) -> int:
    """A header stamp as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def time_from_ns(ns: int) -> Time:
    """Integer nanoseconds as a builtin_interfaces/Time."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def _index(msg: JointState, name: str, topic: str) -> int:
    names = list(msg.name)
    if name not in names:
        raise MessageError(f"{topic}: no channel named {name!r} (names: {names})")
    return names.index(name)


def _value(array: Iterable[float], index: int, field: str, name: str, topic: str) -> float:
    values = list(array)
    if index >= len(values):
        raise MessageError(f"{topic}: {field}[{index}] for {name!r} missing "
                           f"({len(values)} values for the names given)")
    value = float(values[index])
    if not math.isfinite(value):
        raise MessageError(f"{topic}: {name} {field} is {value}")
    return value


def parse_position(msg: JointState, topic: str = JOINT_STATES_TOPIC
                   ) -> tuple[float, float | None]:
    """Piston position [m] and velocity [m/s] (None when the message has none)."""
    i = _index(msg, "piston", topic)
    x = _value(msg.position, i, "position", "piston", topic)
    v = None
    if len(msg.velocity) > 0:
        v = _value(msg.velocity, i, "velocity", "piston", topic)
    return x, v


def parse_pressures(msg: JointState, topic: str = PRESSURES_TOPIC) -> dict[str, float]:
    """Chamber pressures p_b, p_t [Pa] (required) and p_s, p_r when present."""
    out = {}
    for name in PRESSURE_NAMES:
        out[name] = _value(msg.effort, _index(msg, name, topic), "effort", name, topic)
    for name in OPTIONAL_PRESSURE_NAMES:
        if name in msg.name:
            out[name] = _value(msg.effort, _index(msg, name, topic), "effort", name, topic)
    return out


def parse_current(msg: JointState, topic: str = SERVOVALVE_TOPIC) -> float:
    """Servovalve current [A]; non-finite values are returned as they are."""
    i = _index(msg, "servovalve", topic)
    values = list(msg.effort)
    if i >= len(values):
        raise MessageError(f"{topic}: effort[{i}] for 'servovalve' missing")
    return float(values[i])


def joint_state(stamp: Time, names: Iterable[str], *, position: Iterable[float] = (),
                velocity: Iterable[float] = (), effort: Iterable[float] = (),
                frame_id: str = "") -> JointState:
    """A JointState with the given stamp and channels."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.name = list(names)
    msg.position = [float(v) for v in position]
    msg.velocity = [float(v) for v in velocity]
    msg.effort = [float(v) for v in effort]
    return msg


class JointStateBytes:
    """A JointState of fixed names as CDR bytes, for a publisher at every cycle.

    rclpy's serializer makes the bytes once (``serialize_message`` of a message
    with marker values); each cycle then only writes the stamp and the values
    at their offsets (``struct.pack_into``), and ``Publisher.publish`` takes
    the bytes as they are: about 3.5 µs a message against 14–18 µs for a
    message object (the rig loop's monitoring thread publishes four a cycle).
    ``field`` is the array the values go in: position, velocity or effort.
    """

    def __init__(self, names: Iterable[str], field: str = "position") -> None:
        import struct
        from itertools import pairwise

        from rclpy.serialization import serialize_message

        self.names = tuple(names)
        markers = [float.fromhex(f"0x1.{k + 1:05x}p+1000") for k in range(len(self.names))]
        template = joint_state(time_from_ns(0x12345678 * 10**9 + 0x0ABCDEF0), self.names,
                               **{field: markers})
        data = bytearray(serialize_message(template))
        self._stamp = data.find(struct.pack("<iI", 0x12345678, 0x0ABCDEF0))
        self._values = [data.find(struct.pack("<d", m)) for m in markers]
        if self._stamp < 0 or min(self._values, default=0) < 0 or \
                data[:2] != b"\x00\x01":  # CDR little-endian: what the offsets assume
            raise RuntimeError("JointState template: markers not found in its CDR bytes")
        self._data = data
        self._pack = struct.pack_into
        self._format = "<" + "d" * len(self.names)
        self._contiguous = all(b - a == 8 for a, b in pairwise(self._values))

    def __call__(self, stamp_ns: int, values: Iterable[float]) -> bytes:
        """The message's bytes with this stamp and these values (in the names' order)."""
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        self._pack("<iI", self._data, self._stamp, sec, nanosec)
        if self._contiguous and self._values:
            self._pack(self._format, self._data, self._values[0], *values)
        else:
            for offset, v in zip(self._values, values, strict=True):
                self._pack("<d", self._data, offset, v)
        return bytes(self._data)


LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN,
          "ERROR": DiagnosticStatus.ERROR, "STALE": DiagnosticStatus.STALE}


def diagnostic_status(name: str, level: str, message: str, values: Mapping[str, object],
                      hardware_id: str = "") -> DiagnosticStatus:
    """One DiagnosticStatus; ``level`` is OK, WARN, ERROR or STALE."""
    status = DiagnosticStatus()
    status.level = LEVELS[level]
    status.name = name
    status.message = message
    status.hardware_id = hardware_id
    status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    return status


def durations_ms(name: str, seconds) -> dict[str, str]:
    """``{name}_ms_p50``, ``_p99`` and ``_max`` of the durations [s] queued in ``seconds``
    (a deque another thread appends to, emptied here), as /diagnostics values; {} when
    none came since the last report."""
    taken = [seconds.popleft() for _ in range(len(seconds))]
    if not taken:
        return {}
    p50, p99 = np.percentile(taken, [50.0, 99.0]) * 1e3
    return {f"{name}_ms_p50": f"{p50:.3f}", f"{name}_ms_p99": f"{p99:.3f}",
            f"{name}_ms_max": f"{max(taken) * 1e3:.3f}"}


def diagnostic_array(stamp: Time, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    """A DiagnosticArray of the statuses."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = list(statuses)
    return msg


def realtime_process(priority: int) -> str:
    """SCHED_FIFO at ``priority`` (1..98; 0 = off) for every thread of this process, the
    executor's and the DDS transport's, and so for each thread made after (a thread
    inherits its maker's policy); what the OS granted, or its refusal, in words.

    A loop on topics waits for two processes to be scheduled each sample: at the
    ordinary policy every other process on the machine comes first now and then.
    """
    if priority == 0:
        return "off"
    param = os.sched_param(priority)
    try:
        for tid in os.listdir("/proc/self/task"):
            try:
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, param)
            except ProcessLookupError:  # a thread that ended meanwhile
                pass
    except PermissionError:
        return (f"refused: SCHED_FIFO priority {priority} needs CAP_SYS_NICE or an rtprio "
                f"limit (ulimit -r) of at least {priority}; the process runs at the "
                f"ordinary policy")
    except OSError as exc:
        return f"refused: {exc.strerror or exc} (errno {exc.errno})"
    return f"SCHED_FIFO priority {priority}"


EXECUTORS = ("single", "events")
#: the executor of the nodes in the 1 kHz loop on topics (plant_sim, controller): on the
#: SingleThreadedExecutor the two take ~0.9 of a core each and half the answers miss the
#: next period; on the EventsExecutor ~0.5 each, and the median answer makes it
LOOP_EXECUTOR = "events"


def make_executor(context=None, choice: str | None = None, default: str = "single"):
    """The executor ``choice``, else named by ``EHYDRAULIC_EXECUTOR``, else ``default``:
    ``single`` or ``events``.

    ``events`` is rclpy's EventsExecutor (rclpy.experimental): less CPU and a
    shorter latency tail (benchmarks/latency.py, sim_rate.py measure both).
    """

    choice = choice or os.environ.get("EHYDRAULIC_EXECUTOR", default)
    if choice not in EXECUTORS:
        raise SystemExit(f"EHYDRAULIC_EXECUTOR = {choice!r} must be one of {EXECUTORS}")
    if choice == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


def run_node(factory, args: list[str] | None = None, executor: str | None = None,
             default_executor: str = "single") -> None:
    """Init rclpy, spin the node (or nodes) ``factory()`` returns, shut down cleanly on
    SIGINT/SIGTERM. A node's ``on_own_process()``, if it has one, runs once it is made
    (SCHED_FIFO for the whole process: :func:`realtime_process`). The DDS transports are
    :data:`LOOP_TRANSPORTS` unless the environment chooses.

    Jazzy's ``rclpy.init()`` returns None, so no ``with``; the node is created
    before the try so that ``finally`` only touches what exists. The executor
    comes from :func:`make_executor` (``executor`` overrides the environment, which
    overrides ``default_executor``).
    """
    import signal
    import sys

    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    choose_transports(os.environ)
    clear_stale_segments()
    # rclpy's own handlers shut the context down at the signal, before the nodes
    # close: whatever a node then says (a recorder's "closed … N messages") fails on
    # rosout as an ERROR, and a stop while the node starts lands anywhere in its
    # constructor. So a stop only sets a flag; the spin loop sees it within one
    # timeout, the nodes close on a live context, then it shuts down. A second stop
    # while they close ends the closing.
    stops: list[int] = []
    closing = False

    def on_stop(sig, frame) -> None:
        stops.append(sig)
        if closing:
            raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, on_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        made = factory()  # a node, or several spun by one executor
    except SystemExit as exc:
        rclpy.try_shutdown()
        raise SystemExit(str(exc)) from None
    except ParameterException as exc:  # a bad --ros-args -p: one line, exit 2
        rclpy.try_shutdown()
        print(f"{os.path.basename(sys.argv[0])}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None

    # Everything made so far (modules, numba dispatchers, the node) lives as long as the
    # process: keep it out of the collector's scans, which then stay short at 1 kHz.
    import gc

    gc.collect()
    gc.freeze()
    nodes = list(made) if isinstance(made, (list, tuple)) else [made]
    node = nodes[0]
    for each in nodes:  # what only a node that is its process's own may do
        hook = getattr(each, "on_own_process", None)
        if hook is not None:
            hook()
    try:
        spinner = make_executor(choice=executor, default=default_executor)
        for each in nodes:
            spinner.add_node(each)
        # spin_once with a timeout, not spin(): the EventsExecutor's spin() blocks in
        # C++, and the stop flag is read between calls.
        from rclpy.impl.implementation_singleton import rclpy_implementation

        while rclpy.ok() and not stops:
            try:
                spinner.spin_once(timeout_sec=0.1)
            except rclpy_implementation.RCLError as exc:
                # e.g. a lifecycle transition that is not valid from the present state:
                # rclpy raises inside its own service callback; the node must live on
                node.get_logger().error(f"request refused: {exc}")
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # a context shut down from elsewhere may fail a wait
        if rclpy.ok():
            raise
    finally:
        closing = True
        try:
            for each in nodes:
                each.destroy_node()
        except KeyboardInterrupt:  # a second Ctrl-C while the nodes close: close no more
            pass
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
