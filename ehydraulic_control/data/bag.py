"""MCAP bags in the rosbag2 ``ros2`` profile: write, recover, read (no rclpy).

What rosbag2 Jazzy, Foxglove and the ``rosbags`` library expect (docs/design.md, Bags):
schema encoding ``ros2msg`` holding the concatenated .msg definition (root
first, then every dependency after a line of 80 '=' and ``MSG: pkg/Type``),
message encoding ``cdr`` (the bytes a raw subscription delivers), profile
``ros2``, and channel metadata ``offered_qos_profiles`` (rosbag2's YAML).

A bag is made crash-tolerant by :meth:`BagWriter.flush`: it closes the chunk
in progress and hands it to the OS, so a killed recorder leaves every flushed
chunk on disk; :func:`recover` turns such a file back into a valid bag.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

__all__ = [
    "DEFAULT_CHUNK_SIZE",
    "MCAP_MAGIC",
    "BagError",
    "BagMessage",
    "BagWriter",
    "RecoveryReport",
    "SequenceGaps",
    "TopicCounts",
    "check_bag_file",
    "message_definition",
    "qos_profiles_yaml",
    "read_messages",
    "recover",
]

SEPARATOR = "=" * 80
LIBRARY = "ehydraulic_control recorder"
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}
PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring"})
INFINITE = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE
DEFAULT_CHUNK_SIZE = 4 * 1024 * 1024  # [bytes] uncompressed, before a chunk is written


class BagError(RuntimeError):
    """A bag cannot be written or read; the message names the file and the cause."""


# ------------------------------------------------------------------ schemas


def _msg_file(type_name: str, share_dirs: Sequence[Path]) -> Path:
    pkg, _, name = type_name.partition("/msg/")
    if not name:
        pkg, _, name = type_name.partition("/")
    for share in share_dirs:
        path = Path(share) / pkg / "msg" / f"{name}.msg"
        if path.is_file():
            return path
    raise BagError(f"no definition for {type_name}: {pkg}/msg/{name}.msg is not under "
                   f"{', '.join(str(s) for s in share_dirs) or '(no share directories)'}")


def _dependencies(text: str, pkg: str) -> list[str]:
    """Non-primitive field types of a .msg text, as pkg/Type, in order of appearance."""
    out: list[str] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        token = line.split()[0]  # constants are primitive, so they drop out below
        base = re.sub(r"\[.*\]$", "", token)
        base = re.sub(r"<=\d+$", "", base)
        if base in PRIMITIVES:
            continue
        dep = base if "/" in base else f"{pkg}/{base}"
        dep = dep.replace("/msg/", "/")
        if dep not in out:
            out.append(dep)
    return out


def message_definition(type_name: str, share_dirs: Sequence[Path]) -> str:
    """The rosbag2 ``ros2msg`` text for ``type_name`` (e.g. ``sensor_msgs/msg/JointState``)."""
    root = _msg_file(type_name, share_dirs).read_text()
    pkg = type_name.split("/")[0]
    parts = [root.rstrip("\n")]
    seen: set[str] = set()
    queue = _dependencies(root, pkg)
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = _msg_file(dep, share_dirs).read_text()
        parts.append(f"{SEPARATOR}\nMSG: {dep}\n{text.rstrip(chr(10))}")
        queue.extend(d for d in _dependencies(text, dep.split("/")[0]) if d not in seen)
    return "\n".join(parts) + "\n"


def qos_profiles_yaml(profiles: Iterable[Mapping[str, Any]]) -> str:
    """rosbag2's ``offered_qos_profiles`` YAML (metadata version 9, policy names as text).

    Each profile maps history, depth, reliability, durability, liveliness
    (rmw short names such as ``keep_last``, ``reliable``, ``volatile``) and
    optionally deadline, lifespan, liveliness_lease_duration in nanoseconds
    (None = infinite).
    """

    def duration(ns: int | None) -> dict[str, int]:
        if ns is None:
            return dict(INFINITE)
        sec, nsec = divmod(int(ns), 1_000_000_000)
        return {"sec": sec, "nsec": nsec}

    out = []
    for p in profiles:
        out.append({
            "history": p.get("history", "keep_last"), "depth": int(p.get("depth", 0)),
            "reliability": p.get("reliability", "reliable"),
            "durability": p.get("durability", "volatile"),
            "deadline": duration(p.get("deadline")), "lifespan": duration(p.get("lifespan")),
            "liveliness": p.get("liveliness", "automatic"),
            "liveliness_lease_duration": duration(p.get("liveliness_lease_duration")),
            "avoid_ros_namespace_conventions": False})
    return yaml.safe_dump(out, sort_keys=False)


# ------------------------------------------------------------------ writer


@dataclass
class TopicCounts:
    """One topic's account: messages in the file, bytes, publisher gaps, messages lost.

    ``messages`` counts only what reached the OS: a message waits in the
    chunk in progress until that chunk is written and the file flushed.
    ``lost`` counts every message handed to the writer that did not reach
    the file (a failed write, the chunk in progress when it failed, every
    message after the failure). ``dropped`` counts the messages a publisher
    sent that never reached the recorder (gaps in its sequence numbers).
    """

    type_name: str
    channel_id: int
    messages: int = 0
    bytes: int = 0
    dropped: int = 0
    lost: int = 0


class SequenceGaps:
    """Messages a single publisher sent that never arrived, from its sequence numbers."""

    def __init__(self) -> None:
        self._last: dict[str, int] = {}

    def observe(self, topic: str, sequence: int | None, publishers: int | None) -> int:
        """The gap before this message (0 if none or unknowable: several publishers)."""
        if sequence is None or publishers != 1:
            self._last.pop(topic, None)
            return 0
        last = self._last.get(topic)
        self._last[topic] = sequence
        if last is None or sequence <= last:
            return 0
        return sequence - last - 1


class BagWriter:
    """One MCAP file in the ros2 profile; every failure is a :class:`BagError`.

    After the first failed write or flush the file is given up: every later
    message is refused and counted lost (:class:`TopicCounts`).
    """

    def __init__(self, path: str | os.PathLike, *, compression: str = "zstd",
                 chunk_size: int = DEFAULT_CHUNK_SIZE, stream: BinaryIO | None = None) -> None:
        if compression not in COMPRESSIONS:
            raise BagError(f"compression = {compression!r} must be one of "
                           f"{', '.join(COMPRESSIONS)}")
        self.path = Path(path)
        self._readable = stream is None  # our own file: what a failure left can be read
        if stream is not None:  # an already open file, pipe or test double
            self._file = stream
        else:
            self._file = self._open()
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=COMPRESSIONS[compression])
        self.topics: dict[str, TopicCounts] = {}
        self._schemas: dict[str, int] = {}
        self._pending: list[tuple[TopicCounts, int]] = []  # not yet handed to the OS
        self._committed_at = 0  # the file's length when the last pending ones reached it
        self._sequence = 0
        self.closed = False
        self.error = ""
        self.write_failures = 0
        self.last_flush = time.monotonic()
        self._guard(lambda: (self._writer.start(profile="ros2", library=LIBRARY),
                             self._writer.flush(), self._file.flush()))

    def _open(self) -> BinaryIO:
        try:
            if self.path.parent and not self.path.parent.exists():
                self.path.parent.mkdir(parents=True, exist_ok=True)
            return open(self.path, "xb")  # never overwrite a bag
        except FileExistsError:
            raise BagError(f"{self.path} exists; choose another output") from None
        except OSError as exc:
            raise BagError(f"cannot write {self.path}: {exc.strerror or exc}") from None

    def _fail(self, exc: OSError, verb: str = "write") -> BagError:
        """The file is given up: what had not reached the OS is lost.

        A failed write can come after a whole chunk reached the file (a full disk that
        cuts the message index behind it): those messages are in the file and counted
        there, read back from the last commit on; the rest are lost."""
        self.write_failures += 1
        self.error = f"cannot {verb} {self.path}: {exc.strerror or exc}"
        reached = self._reached_since_commit()
        for counts, size in self._pending:  # in the order written: a chunk holds a prefix
            if reached.get(counts.channel_id, 0) > 0:
                reached[counts.channel_id] -= 1
                counts.messages += 1
                counts.bytes += size
            else:
                counts.lost += 1
        self._pending.clear()
        return BagError(self.error)

    def _reached_since_commit(self) -> dict[int, int]:
        """Messages per channel in the whole chunks written after the last commit."""
        if not self._readable or not self._pending:
            return {}
        seen: dict[int, int] = {}
        try:
            with open(self.path, "rb") as f:
                f.seek(self._committed_at)
                reader = StreamReader(f, skip_magic=self._committed_at > 0,
                                      emit_chunks=False, validate_crcs=True)
                for record in reader.records:
                    if isinstance(record, Message):
                        seen[record.channel_id] = seen.get(record.channel_id, 0) + 1
        except Exception:  # a cut record ends what reached the file (the reader's errors)
            pass
        return seen

    def _commit(self) -> None:
        """The pending messages reached the OS."""
        for counts, size in self._pending:
            counts.messages += 1
            counts.bytes += size
        self._pending.clear()
        try:
            self._committed_at = self._file.tell()
        except (OSError, ValueError):  # a pipe: nothing to read back
            self._readable = False

    def _guard(self, action) -> None:
        try:
            action()
        except OSError as exc:
            raise self._fail(exc) from None

    def add_topic(self, topic: str, type_name: str, definition: str,
                  offered_qos_profiles: str = "") -> None:
        """Register a channel (and its schema once per type)."""
        if topic in self.topics:
            return
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=definition.encode())
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name],
            metadata={"offered_qos_profiles": offered_qos_profiles})
        self.topics[topic] = TopicCounts(type_name, channel_id)

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Append one serialized message; a refused or failed write is counted lost and raised."""
        counts = self.topics[topic]
        if self.error or self.closed:
            counts.lost += 1
            raise BagError(self.error or f"{self.path} is closed")
        self._pending.append((counts, len(data)))
        try:
            before = self._file.tell()
            self._writer.add_message(channel_id=counts.channel_id, log_time=int(log_time_ns),
                                     data=data, publish_time=int(publish_time_ns
                                                                 or log_time_ns),
                                     sequence=self._sequence)
            self._sequence += 1
            if self._file.tell() != before:  # a chunk was written: hand it to the OS
                self._file.flush()
                self._commit()
        except OSError as exc:
            raise self._fail(exc) from None

    def flush(self) -> None:
        """Close the chunk in progress and push it to the OS (survives SIGKILL)."""
        if self.error or self.closed:
            return
        self._guard(lambda: (self._writer.flush(), self._file.flush()))
        self._commit()
        self.last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary and footer; the file is then a complete bag."""
        if self.closed:
            return
        self.closed = True
        if self.error:  # given up: leave the cut file for `recover`
            try:
                self._file.close()
            except OSError:
                pass
            return
        try:
            self._writer.finish()
            self._file.close()
        except OSError as exc:
            raise self._fail(exc, "finish") from None
        self._commit()

    @property
    def message_count(self) -> int:
        """Messages that reached the file."""
        return sum(c.messages for c in self.topics.values())

    @property
    def lost(self) -> int:
        """Messages handed to the writer that did not reach the file."""
        return sum(c.lost for c in self.topics.values())

    @property
    def pending(self) -> int:
        """Messages in the chunk in progress (in the file after the next flush)."""
        return len(self._pending)


# ------------------------------------------------------------------ reading


@dataclass
class RecoveryReport:
    """What :func:`recover` found: messages kept, and whether the end was cut."""

    messages: int = 0
    channels: int = 0
    truncated: bool = False
    reason: str = ""
    per_topic: dict[str, int] = field(default_factory=dict)


MCAP_MAGIC = b"\x89MCAP0\r\n"


def check_bag_file(path: str | os.PathLike) -> Path:
    """``path`` as a Path when it is an MCAP file; else a BagError that says what it is."""
    path = Path(path)
    if path.is_dir():
        inside = sorted(path.glob("*.mcap"))
        hint = f" (it holds {len(inside)}: e.g. {inside[-1]})" if inside else ""
        raise BagError(f"{path} is a directory: give one .mcap file{hint}")
    if not path.is_file():
        raise BagError(f"{path}: no such file")
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise BagError(f"cannot read {path}: {exc.strerror or exc}") from None
    if head != MCAP_MAGIC:
        if not head:
            what = "an empty file"
        elif path.suffix.lower() in (".yaml", ".yml"):
            what = "a YAML file"
        elif head.isascii() and all(c >= 9 for c in head):
            what = "a text file"
        else:
            what = f"a file that begins {head!r}"
        raise BagError(f"{path} is not an MCAP bag: it is {what} (an MCAP file begins "
                       f"with the bytes {MCAP_MAGIC!r})")
    return path


def _records(path: Path, report: RecoveryReport) -> Iterator[Any]:
    """Records of ``path`` up to the first damaged one (noted in ``report``)."""
    try:
        stream = open(path, "rb")
    except OSError as exc:
        raise BagError(f"cannot read {path}: {exc.strerror or exc}") from None
    with stream:
        reader = StreamReader(stream, skip_magic=False, emit_chunks=False,
                              validate_crcs=True)
        try:
            yield from reader.records
        except (McapError, EOFError, ValueError, OSError) as exc:
            report.truncated = True
            report.reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        except Exception as exc:  # the stream reader's struct errors on a cut record
            report.truncated = True
            report.reason = f"{type(exc).__name__}: {exc}"


def recover(src: str | os.PathLike, dst: str | os.PathLike) -> RecoveryReport:
    """Copy every readable message of ``src`` (e.g. after SIGKILL) into a valid bag ``dst``."""
    src, dst = check_bag_file(src), Path(dst)
    report = RecoveryReport()
    try:
        out_file = open(dst, "xb")
    except FileExistsError:
        raise BagError(f"{dst} exists; choose another output") from None
    except OSError as exc:
        raise BagError(f"cannot write {dst}: {exc.strerror or exc}") from None
    with out_file:
        writer = Writer(out_file, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library=LIBRARY + " (recovered)")
        schemas: dict[int, int] = {}
        channels: dict[int, tuple[int, str]] = {}
        for record in _records(src, report):
            if isinstance(record, Schema) and record.id not in schemas:
                schemas[record.id] = writer.register_schema(record.name, record.encoding,
                                                            record.data)
            elif isinstance(record, Channel) and record.id not in channels:
                channels[record.id] = (writer.register_channel(
                    record.topic, record.message_encoding, schemas.get(record.schema_id, 0),
                    dict(record.metadata)), record.topic)
            elif isinstance(record, Message) and record.channel_id in channels:
                new_id, topic = channels[record.channel_id]
                writer.add_message(new_id, record.log_time, record.data,
                                   record.publish_time, record.sequence)
                report.messages += 1
                report.per_topic[topic] = report.per_topic.get(topic, 0) + 1
        report.channels = len(channels)
        writer.finish()
    return report


@dataclass(frozen=True)
class BagMessage:
    """One decoded message: topic, receive time [ns] and the ROS message object."""

    topic: str
    log_time_ns: int
    message: Any


def read_messages(path: str | os.PathLike, topics: Iterable[str] | None = None,
                  report: RecoveryReport | None = None) -> Iterator[BagMessage]:
    """Decode the messages of a bag in file order; a cut end is noted in ``report``.

    Works on complete bags and on bags a killed recorder left behind (the
    readable part). Decoding uses the schema stored in the bag
    (``mcap_ros2``), so no ROS installation is needed.
    """
    from mcap_ros2.decoder import DecoderFactory

    path = check_bag_file(path)
    wanted = set(topics) if topics is not None else None
    report = report if report is not None else RecoveryReport()
    factory = DecoderFactory()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders: dict[int, Any] = {}
    for record in _records(path, report):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is None or (wanted is not None and channel.topic not in wanted):
                continue
            if record.channel_id not in decoders:
                schema = schemas.get(channel.schema_id)
                decoder = factory.decoder_for(channel.message_encoding, schema)
                if decoder is None:
                    raise BagError(f"{path}: cannot decode {channel.topic} "
                                   f"({channel.message_encoding})")
                decoders[record.channel_id] = decoder
            report.messages += 1
            yield BagMessage(channel.topic, record.log_time,
                             decoders[record.channel_id](record.data))
    if channels and not any(c.message_encoding == "cdr" for c in channels.values()):
        encodings = sorted({c.message_encoding for c in channels.values()})
        raise BagError(f"{path} is an MCAP file with no ROS 2 channels (message encodings: "
                       f"{', '.join(encodings)}; ROS 2 writes cdr)")
