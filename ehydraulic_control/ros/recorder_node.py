"""The ``recorder`` node: the run's topics as raw serialized messages into one MCAP bag.

Topics are chosen by name patterns (``fnmatch``, default ehydraulic/* and
controller/* under the recorder's namespace, /diagnostics, /parameter_events,
/rosout). The contract's
topics are subscribed at start-up with their known types, so a lockstep run
is heard from its first sample; other matches are found by graph discovery.
The bag is flushed every ``flush_period_s`` (≤ 1 s), so after SIGKILL all but
the last period can be recovered (``ehydraulic recover``); SIGINT and SIGTERM
close a complete file. Counts, detected drops and write errors go to
/diagnostics.

The recorded subscriptions never enter the executor's wait set (:class:`Drained`): a
timer takes what waits in their readers every ``DRAIN_PERIOD_S``, with each message's
info, and writes the batch in the order it was received. On rclpy's
SingleThreadedExecutor, which raw subscriptions with message info need in Jazzy, one
wait per message cost the recorder 0.7-0.9 of a core for four 1 kHz streams.
"""

from __future__ import annotations

import importlib
import os
import sys
import time
from fnmatch import fnmatchcase
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from ehydraulic_control.data.bag import (
    COMPRESSIONS,
    DEFAULT_CHUNK_SIZE,
    BagError,
    BagWriter,
    SequenceGaps,
    message_definition,
    qos_profiles_yaml,
)
from ehydraulic_control.data.topics import (
    APPLIED,
    JOINT_STATES,
    PRESSURES,
    SERVOVALVE,
    SETPOINT,
    STATUS,
    absolute,
)
from ehydraulic_control.ros.io import (
    diagnostic_array,
    diagnostic_status,
    run_node,
    take_waiting,
)
from ehydraulic_control.ros.params import declare

__all__ = ["DEFAULT_TOPICS", "RecorderNode", "main"]

#: relative patterns are resolved under the recorder's namespace, as its topics are
DEFAULT_TOPICS = ["ehydraulic/*", "controller/*", "/diagnostics", "/parameter_events",
                  "/rosout"]
#: matched by a pattern, recorded only when named exactly: the valve side's per-period
#: delay reports (their statistics are on /diagnostics), a fifth 1 kHz stream the
#: recorder would have to keep up with
UNLESS_NAMED = (APPLIED,)
JOINT_STATE = "sensor_msgs/msg/JointState"
#: the contract's topics (relative: under the recorder's namespace) and their types
KNOWN_TYPES = {
    JOINT_STATES: JOINT_STATE, PRESSURES: JOINT_STATE, SERVOVALVE: JOINT_STATE,
    STATUS: JOINT_STATE, SETPOINT: JOINT_STATE,
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/parameter_events": "rcl_interfaces/msg/ParameterEvent",
    "/rosout": "rcl_interfaces/msg/Log",
}


#: how often the recorded readers are emptied [s]: well inside the readers' history
#: (``qos_depth``, 1000 by default: a second at 1 kHz)
DRAIN_PERIOD_S = 0.005


class Drained(CallbackGroup):
    """A callback group no executor runs: its subscriptions stay out of every wait set,
    and their messages wait in the readers until the recorder's timer takes them."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


def share_directories() -> list[Path]:
    """Where .msg files live: ``<prefix>/share`` for every AMENT_PREFIX_PATH entry."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in dict.fromkeys(prefixes)]


def message_class(type_name: str):
    """The Python class of ``pkg/msg/Type``."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def default_output() -> str:
    return time.strftime("ehydraulic_%Y%m%d-%H%M%S.mcap", time.gmtime())


class RecorderNode(Node):
    """MCAP recorder of the run (see module docstring)."""

    def __init__(self) -> None:
        super().__init__("recorder")
        output = declare(self, "output", "", "Bag file (.mcap); empty = "
                         "ehydraulic_<UTC time>.mcap in the working directory.",
                         read_only=True) or default_output()
        namespace = self.get_namespace()
        self.patterns = [absolute(p, namespace) for p in declare(
            self, "topics", DEFAULT_TOPICS, "Topic name patterns to record (fnmatch); a "
            "relative one under the recorder's namespace.", read_only=True)]
        self._unless_named = tuple(absolute(t, namespace) for t in UNLESS_NAMED)
        compression = declare(self, "compression", "zstd", "Chunk compression.",
                              choices=tuple(COMPRESSIONS), read_only=True)
        chunk_size = declare(self, "chunk_size", DEFAULT_CHUNK_SIZE,
                             "Largest uncompressed chunk [bytes].", low=1024,
                             high=1 << 30, read_only=True)
        self.flush_period = declare(self, "flush_period_s", 1.0,
                                    "Flush to disk at least this often [s].", low=0.01,
                                    high=1.0, read_only=True)
        self.depth = declare(self, "qos_depth", 1000, "Subscription queue depth.",
                             low=1, high=100000, read_only=True)
        discovery = declare(self, "discovery_period_s", 0.5,
                            "How often to look for new matching topics [s].", low=0.05,
                            high=60.0, read_only=True)
        self.share = share_directories()
        try:
            self.bag = BagWriter(output, compression=compression, chunk_size=chunk_size)
        except BagError as exc:
            raise SystemExit(f"recorder: {exc}") from None
        self.get_logger().info(f"recording {', '.join(self.patterns)} to {self.bag.path}")
        self._recorded: dict[str, object] = {}
        self._definitions: dict[str, tuple[str, str]] = {}
        self._publisher_counts: dict[str, int] = {}
        self.matched: dict[str, int] = {}  # publishers each subscription is matched to (DDS)
        self._gaps = SequenceGaps()
        self.unsupported: dict[str, str] = {}
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._drained = Drained()
        for name, type_name in KNOWN_TYPES.items():
            topic = absolute(name, namespace)
            if self._wanted(topic):
                self._subscribe(topic, type_name)
        self._discover()
        self.create_timer(discovery, self._discover)
        self.drain_timer = self.create_timer(DRAIN_PERIOD_S, self._drain)
        self.create_timer(self.flush_period, self._flush)
        self.create_timer(1.0, self._publish_diagnostics)

    def _wanted(self, topic: str) -> bool:
        if topic in self._unless_named:
            return topic in self.patterns
        return any(fnmatchcase(topic, p) for p in self.patterns)

    # ------------------------------------------------------------ subscriptions

    def _offered_qos(self, topic: str) -> tuple[QoSProfile, str]:
        infos = self.get_publishers_info_by_topic(topic)
        profiles = [i.qos_profile for i in infos]
        qos = QoSProfile(depth=self.depth)
        if profiles and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles):
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
        if any(p.reliability == ReliabilityPolicy.BEST_EFFORT for p in profiles):
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        text = qos_profiles_yaml([{
            "history": p.history.short_key, "depth": p.depth,
            "reliability": p.reliability.short_key, "durability": p.durability.short_key,
            "liveliness": p.liveliness.short_key} for p in profiles])
        return qos, text

    def _subscribe(self, topic: str, type_name: str) -> None:
        try:
            msg_type = message_class(type_name)
            definition = message_definition(type_name, self.share)
        except (BagError, ImportError, AttributeError, ValueError) as exc:
            if topic not in self.unsupported:
                self.unsupported[topic] = f"{type_name}: {exc}"
                self.get_logger().error(f"cannot record {topic}: {exc}")
            return
        qos, _ = self._offered_qos(topic)
        self._definitions[topic] = (type_name, definition)
        # the reader's own matches: a publisher the graph shows may not reach this reader
        # yet, and what it sends until then is not recorded (a run started on the graph's
        # word loses its first samples)
        self.matched[topic] = 0
        self._recorded[topic] = self.create_subscription(
            msg_type, topic, lambda data, info, t=topic: self._on_message(t, data, info),
            qos, raw=True, callback_group=self._drained)

    def _discover(self) -> None:
        # publisher counts for the drop detection, refreshed here, not per message
        self._publisher_counts = {t: self.count_publishers(t) for t in self._recorded}
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or topic in self.unsupported or \
                    not self._wanted(topic):
                continue
            if len(types) != 1:
                self.unsupported[topic] = f"several types {types}"
                self.get_logger().error(f"cannot record {topic}: several types {types}")
                continue
            self._subscribe(topic, types[0])

    # ------------------------------------------------------------ recording

    def _drain(self) -> None:
        """Take what waits in every recorded reader; write it in the order received."""
        batch = []
        for topic, sub in self._recorded.items():
            self.matched[topic] = sub.get_publisher_count()
            for data, info in take_waiting(sub, with_info=True):
                batch.append((info.get("received_timestamp") or time.time_ns(), topic,
                              data, info))
        batch.sort(key=lambda m: m[0])
        for _, topic, data, info in batch:
            self._on_message(topic, data, info)

    def _on_message(self, topic: str, data: bytes, info: dict) -> None:
        received = info.get("received_timestamp") or time.time_ns()
        if topic not in self.bag.topics:  # the channel, with the QoS its publishers offer
            self.bag.add_topic(topic, *self._definitions[topic], self._offered_qos(topic)[1])
        counts = self.bag.topics[topic]
        counts.dropped += self._gaps.observe(topic, info.get("publication_sequence_number"),
                                             self._publisher_counts.get(topic))
        try:
            self.bag.write(topic, bytes(data), received, info.get("source_timestamp"))
        except BagError as exc:
            self.get_logger().error(f"{exc}; messages are being lost", throttle_duration_sec=1.0)

    def _flush(self) -> None:
        try:  # a given-up or closed bag does nothing
            self.bag.flush()
        except BagError as exc:
            self.get_logger().error(f"{exc}; messages are being lost")

    def _publish_diagnostics(self) -> None:
        self.pub_diag.publish(diagnostic_array(
            self.get_clock().now().to_msg(),
            [recorder_status(self.bag, self.unsupported, self.matched)]))

    def close(self) -> None:
        """Finish the bag; called on shutdown (SIGINT, SIGTERM)."""
        if self.bag.closed:
            return
        try:
            self._drain()  # what the readers hold still goes into the file
            self.bag.close()
            self.get_logger().info(f"closed {self.bag.path}: {self.bag.message_count} messages")
        except BagError as exc:
            self.get_logger().error(str(exc))

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def recorder_status(bag: BagWriter, unsupported: dict[str, str],
                    matched: dict[str, int] | None = None):
    """The recorder's DiagnosticStatus: what is in the file, what was lost and why, and
    how many publishers each recorded topic's subscription is matched to."""
    dropped = sum(c.dropped for c in bag.topics.values())
    values: dict[str, object] = {
        "path": str(bag.path), "messages": bag.message_count, "pending": bag.pending,
        "bytes": sum(c.bytes for c in bag.topics.values()),
        "dropped": dropped, "lost": bag.lost, "topics": len(bag.topics),
        "seconds_since_flush": round(time.monotonic() - bag.last_flush, 3)}
    for topic, c in sorted(bag.topics.items()):
        values[f"count {topic}"] = c.messages
        if c.dropped:
            values[f"dropped {topic}"] = c.dropped
        if c.lost:
            values[f"lost {topic}"] = c.lost
    for topic, n in sorted((matched or {}).items()):
        values[f"matched {topic}"] = n
    for topic, why in unsupported.items():
        values[f"unsupported {topic}"] = why
    if bag.error:
        level, message = "ERROR", (f"{bag.error}; {bag.lost} messages lost, "
                                   f"{bag.message_count} in the file")
    elif unsupported or dropped:
        level, message = "WARN", (f"recording to {bag.path}; {dropped} dropped, "
                                  f"{len(unsupported)} topic(s) not recordable")
    else:
        level, message = "OK", f"recording {bag.message_count} messages to {bag.path}"
    return diagnostic_status("recorder", level, message, values)


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run ehydraulic_control recorder``."""
    # Raw subscriptions with message info fail on the EventsExecutor in Jazzy.
    run_node(RecorderNode, args, executor="single")


if __name__ == "__main__":
    main()
