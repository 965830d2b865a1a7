"""MCAP bags: definitions, round trip through rosbags, recovery of cut files, write errors."""

from __future__ import annotations

import errno
import io
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from ehydraulic_control.data.analysis import load_run
from ehydraulic_control.data.bag import (
    SEPARATOR,
    BagError,
    BagWriter,
    RecoveryReport,
    message_definition,
    qos_profiles_yaml,
    read_messages,
    recover,
)
from ehydraulic_control.tools.cli import main as cli_main

SHARE = [Path(sys.prefix) / "share"]
JS = "sensor_msgs/msg/JointState"


TYPES = get_typestore(Stores.ROS2_JAZZY)


def _status(k: int) -> bytes:
    """A /controller/status message serialized by rosbags (independent of rclpy)."""
    t = TYPES.types
    sec, nanosec = divmod(k * 1_000_000, 1_000_000_000)
    msg = t[JS](header=t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=""),
        name=["x_d", "x_p", "i_v", "state"],
        position=np.array([1e-3 * k, 1e-3 * k + 1e-5, 0.001, 2.0]),
        velocity=np.zeros(0), effort=np.zeros(0))
    return bytes(TYPES.serialize_cdr(msg, JS))


def _bag(path: Path, n: int, flush_every: int = 0, **kw) -> BagWriter:
    bag = BagWriter(path, **kw)
    bag.add_topic("/controller/status", JS, message_definition(JS, SHARE),
                  qos_profiles_yaml([{"depth": 10}]))
    for k in range(n):
        bag.write("/controller/status", _status(k), 1_000 + k)
        if flush_every and (k + 1) % flush_every == 0:
            bag.flush()
    return bag


def test_definition_is_the_rosbag2_concatenation():
    text = message_definition(JS, SHARE)
    assert text.startswith((SHARE[0] / "sensor_msgs/msg/JointState.msg").read_text().rstrip())
    blocks = text.split(SEPARATOR + "\n")
    assert [b.splitlines()[0] for b in blocks[1:]] == ["MSG: std_msgs/Header",
                                                       "MSG: builtin_interfaces/Time"]
    deps = message_definition("rcl_interfaces/msg/ParameterEvent", SHARE)
    assert "MSG: rcl_interfaces/ParameterValue" in deps
    with pytest.raises(BagError, match="no definition for nope_msgs/msg/Thing"):
        message_definition("nope_msgs/msg/Thing", SHARE)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_round_trip_through_rosbags(tmp_path, compression):
    path = tmp_path / "run.mcap"
    _bag(path, 500, flush_every=100, compression=compression).close()
    with AnyReader([path]) as reader:
        (conn,) = reader.connections
        assert conn.msgtype == JS and conn.msgcount == 500
        values = [reader.deserialize(raw, conn.msgtype).position[0]
                  for _, _, raw in reader.messages()]
    assert values == pytest.approx([1e-3 * k for k in range(500)], abs=0)
    run = load_run(path)
    assert len(run.status_t) == 500 and not run.truncated
    assert run.status["x_p"][10] == pytest.approx(0.01001)


def test_existing_and_unwritable_outputs_are_refused(tmp_path):
    path = tmp_path / "run.mcap"
    _bag(path, 1).close()
    with pytest.raises(BagError, match="exists"):
        BagWriter(path)
    with pytest.raises(BagError, match=r"cannot write /proc/ehydraulic/x\.mcap"):
        BagWriter("/proc/ehydraulic/x.mcap")
    with pytest.raises(BagError, match="compression"):
        BagWriter(tmp_path / "other.mcap", compression="gzip")


class _FullDisk(io.RawIOBase):
    """A disk that keeps ``room`` bytes, then fails as a full one does."""

    def __init__(self, room: int) -> None:
        self.room, self.data = room, bytearray()

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        if len(self.data) + len(b) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.data += bytes(b)
        return len(b)

    def tell(self) -> int:
        return len(self.data)


def _file(room: int) -> tuple[io.BufferedWriter, _FullDisk]:
    """As ``open(path, "xb")`` gives it: a buffered file on that disk."""
    disk = _FullDisk(room)
    return io.BufferedWriter(disk), disk


def _in_stream(tmp_path, disk: _FullDisk) -> int:
    """How many messages the bytes that reached the disk hold (read independently)."""
    cut = tmp_path / "reached.mcap"
    cut.write_bytes(bytes(disk.data))
    out = tmp_path / "reached-recovered.mcap"
    out.unlink(missing_ok=True)
    return recover(cut, out).messages


@pytest.mark.parametrize("room", [4000, 9000, 20000])
def test_full_disk_counts_every_message_that_did_not_reach_the_file(tmp_path, room):
    stream, disk = _file(room)
    bag = BagWriter(tmp_path / "full.mcap", compression="none", chunk_size=1000,
                    stream=stream)
    bag.add_topic("/controller/status", JS, message_definition(JS, SHARE))
    bag.add_topic("/ehydraulic/pressures", JS, message_definition(JS, SHARE))
    sent = 0
    with pytest.raises(BagError, match="No space left on device"):
        for k in range(1000):
            topic = "/controller/status" if k % 3 else "/ehydraulic/pressures"
            sent += 1
            bag.write(topic, _status(k), k)
    for k in range(7):  # after the failure: refused, and lost
        with pytest.raises(BagError, match="No space left"):
            bag.write("/controller/status", _status(k), k)
    sent += 7
    in_file = _in_stream(tmp_path, disk)
    assert in_file > 0
    assert bag.message_count == in_file
    assert bag.lost == sent - in_file and bag.pending == 0
    assert sum(c.messages + c.lost for c in bag.topics.values()) == sent
    assert bag.error.endswith("No space left on device") and bag.write_failures == 1
    assert all(c.dropped == 0 for c in bag.topics.values())  # lost is not dropped
    bag.flush()  # a given-up bag neither flushes nor fails again
    bag.close()
    assert bag.write_failures == 1 and bag.message_count == in_file


class _LimitedFile(io.RawIOBase):
    """A real file that takes ``room`` bytes, the last write cut at the limit, then fails
    as RLIMIT_FSIZE does (EFBIG): what reached it stays on disk, readable."""

    def __init__(self, path: Path, room: int) -> None:
        self.file, self.room = open(path, "xb"), room

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        left = self.room - self.file.tell()
        if left <= 0:
            raise OSError(errno.EFBIG, "File too large")
        n = self.file.write(bytes(b)[:left])
        self.file.flush()
        return n

    def tell(self) -> int:
        return self.file.tell()

    def close(self) -> None:
        self.file.close()
        super().close()


@pytest.mark.parametrize("room", [*range(700, 6000, 149), *range(701, 2600, 9)])
def test_a_cut_file_counts_in_it_exactly_what_can_be_read_back(tmp_path, monkeypatch, room):
    """Wherever the limit cuts (a chunk, its message index, the next chunk), the messages
    counted in the file are the ones read back from it, and the rest are lost."""
    path = tmp_path / "cut.mcap"
    monkeypatch.setattr(BagWriter, "_open",
                        lambda self: io.BufferedWriter(_LimitedFile(self.path, room)))
    bag = BagWriter(path, compression="none", chunk_size=600)
    bag.add_topic("/controller/status", JS, message_definition(JS, SHARE))
    bag.add_topic("/ehydraulic/pressures", JS, message_definition(JS, SHARE))
    sent = 0
    with pytest.raises(BagError, match="File too large"):
        for k in range(1000):
            sent += 1
            bag.write("/controller/status" if k % 3 else "/ehydraulic/pressures",
                      _status(k), k)
    bag.close()
    read = {}
    for m in read_messages(path, report=RecoveryReport()):
        read[m.topic] = read.get(m.topic, 0) + 1
    assert {t: c.messages for t, c in bag.topics.items() if c.messages} == read
    assert sum(c.messages + c.lost for c in bag.topics.values()) == sent


def test_a_failed_stream_never_reads_a_file_of_the_same_name(tmp_path):
    """What a failure left is read back only from the writer's own file: a writer given a
    stream (a pipe, a test double) whose name is also a bag on disk counts nothing of
    that bag's messages as its own."""
    path = tmp_path / "named.mcap"
    _bag(path, 200, compression="none", chunk_size=500).close()  # a bag by that name
    stream, disk = _file(3000)
    bag = _bag(path, 0, compression="none", chunk_size=500, stream=stream)
    with pytest.raises(BagError, match="No space left on device"):
        for k in range(200):
            bag.write("/controller/status", _status(k), k)
    assert bag.message_count == _in_stream(tmp_path, disk)


def test_messages_count_once_they_reach_the_os(tmp_path):
    stream, disk = _file(10**9)
    bag = _bag(tmp_path / "b.mcap", 5, compression="none", chunk_size=10**6,
               stream=stream)
    assert bag.message_count == 0 and bag.pending == 5  # in the chunk in progress
    assert _in_stream(tmp_path, disk) == 0
    bag.flush()  # pushed to the disk, not only into the file's buffer
    assert bag.message_count == 5 and bag.pending == 0 and _in_stream(tmp_path, disk) == 5
    counts = bag.topics["/controller/status"]
    assert counts.bytes == 5 * len(_status(0))
    bag.write("/controller/status", _status(5), 5)
    bag.close()
    assert bag.message_count == 6 and bag.lost == 0
    with pytest.raises(BagError, match="closed"):
        bag.write("/controller/status", _status(6), 6)
    assert bag.lost == 1 and bag.message_count == 6


def test_a_full_chunk_reaches_the_os_without_a_flush(tmp_path):
    stream, disk = _file(10**9)
    bag = _bag(tmp_path / "c.mcap", 20, compression="none", chunk_size=500,
               stream=stream)
    assert 0 < bag.message_count < 20
    assert bag.message_count + bag.pending == 20
    assert _in_stream(tmp_path, disk) == bag.message_count


def test_a_failed_flush_loses_the_chunk_in_progress(tmp_path):
    stream, disk = _file(10**9)
    bag = _bag(tmp_path / "d.mcap", 3, compression="none", chunk_size=10**6,
               stream=stream)
    bag.flush()
    for k in range(4):
        bag.write("/controller/status", _status(k), k)
    disk.room = len(disk.data)  # the disk is full now
    with pytest.raises(BagError, match="No space left"):
        bag.flush()
    assert bag.message_count == 3 and bag.lost == 4 and bag.pending == 0


def test_a_failed_finish_loses_the_chunk_in_progress(tmp_path):
    stream, disk = _file(10**9)
    bag = _bag(tmp_path / "e.mcap", 2, compression="none", chunk_size=10**6,
               stream=stream)
    disk.room = len(disk.data)
    with pytest.raises(BagError, match="cannot finish"):
        bag.close()
    assert bag.message_count == 0 and bag.lost == 2 and bag.closed


def test_sequence_gaps_of_a_single_publisher():
    from ehydraulic_control.data.bag import SequenceGaps

    gaps = SequenceGaps()
    assert gaps.observe("/a", 1, 1) == 0  # the first message: nothing before it
    assert gaps.observe("/a", 2, 1) == 0
    assert gaps.observe("/a", 5, 1) == 2
    assert gaps.observe("/a", 6, 1) == 0
    assert gaps.observe("/b", 10, 1) == 0  # topics are apart
    assert gaps.observe("/b", 11, 1) == 0
    assert gaps.observe("/a", 9, 2) == 0  # two publishers: sequences interleave
    assert gaps.observe("/a", 20, 1) == 0  # the count starts again
    assert gaps.observe("/a", 22, 1) == 1
    assert gaps.observe("/a", None, 1) == 0
    assert gaps.observe("/a", 30, 1) == 0  # no sequence before: no gap known
    assert gaps.observe("/a", 30, 1) == 0 and gaps.observe("/a", 29, 1) == 0  # repeats
    assert gaps.observe("/a", 31, None) == 0


def test_recorder_status_reports_the_loss(tmp_path):
    from ehydraulic_control.ros.recorder_node import recorder_status

    stream, _ = _file(3000)
    bag = BagWriter(tmp_path / "f.mcap", compression="none", chunk_size=500, stream=stream)
    bag.add_topic("/controller/status", JS, message_definition(JS, SHARE))
    ok = recorder_status(bag, {}, {"/controller/status": 2, "/a": 0})
    assert ok.level == b"\x00" or ok.level == 0
    matched = {kv.key: kv.value for kv in ok.values if kv.key.startswith("matched")}
    assert matched == {"matched /controller/status": "2", "matched /a": "0"}
    assert ok.message.startswith("recording 0 messages")
    bag.topics["/controller/status"].dropped = 3
    warn = recorder_status(bag, {"/x": "several types"})
    values = {kv.key: kv.value for kv in warn.values}
    assert values["dropped"] == "3" and values["unsupported /x"] == "several types"
    assert "3 dropped, 1 topic(s) not recordable" in warn.message
    with pytest.raises(BagError):
        for k in range(1000):
            bag.write("/controller/status", _status(k), k)
    status = recorder_status(bag, {})
    values = {kv.key: kv.value for kv in status.values}
    assert status.message.endswith(f"{bag.lost} messages lost, {bag.message_count} in the file")
    assert values["lost"] == str(bag.lost) == values["lost /controller/status"]
    assert values["messages"] == str(bag.message_count) and bag.lost > 1


def test_recover_every_cut_of_a_killed_recording(tmp_path):
    path = tmp_path / "killed.mcap"
    bag = _bag(path, 300, flush_every=50)  # never closed: as after SIGKILL
    bag._file.flush()
    data = path.read_bytes()
    last = -1
    for cut in range(len(data) // 3, len(data) + 1, max(1, len(data) // 40)):
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        out = tmp_path / f"cut{cut}-ok.mcap"
        report = recover(cut_path, out)
        assert report.messages % 50 == 0 and report.messages >= last  # whole chunks
        last = report.messages
        with AnyReader([out]) as reader:
            got = [reader.deserialize(raw, c.msgtype).position[0]
                   for c, _, raw in reader.messages()]
        assert got == pytest.approx([1e-3 * k for k in range(report.messages)], abs=0)
    assert last == 300
    partial = RecoveryReport()
    assert sum(1 for _ in read_messages(path, report=partial)) == 300
    assert partial.truncated


def test_recover_command(tmp_path, capsys):
    path = tmp_path / "killed.mcap"
    bag = _bag(path, 120, flush_every=40)
    bag._file.flush()
    assert cli_main(["recover", str(path)]) == 0
    out = capsys.readouterr().out
    assert "120 messages on 1 channels recovered" in out and "cut record" in out
    assert (tmp_path / "killed-recovered.mcap").is_file()
    assert cli_main(["recover", str(tmp_path / "missing.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_load_run_names_missing_topics(tmp_path):
    path = tmp_path / "empty.mcap"
    bag = BagWriter(path)
    bag.add_topic("/ehydraulic/joint_states", JS, message_definition(JS, SHARE))
    bag.write("/ehydraulic/joint_states", _status(1), 1)
    bag.close()
    with pytest.raises(BagError, match="no /controller/status messages"):
        load_run(path)


def test_the_default_chunk_is_4_mib(tmp_path):
    """Messages wait in a 4 MiB chunk (the recorder's default too) unless flushed."""
    from ehydraulic_control.data.bag import DEFAULT_CHUNK_SIZE

    assert DEFAULT_CHUNK_SIZE == 4 * 1024 * 1024
    stream, _ = _file(10**9)
    bag = BagWriter(tmp_path / "g.mcap", compression="none", stream=stream)
    bag.add_topic("/controller/status", JS, message_definition(JS, SHARE))
    payload = bytes(64 * 1024)
    for k in range(62):  # 3.875 MiB
        bag.write("/controller/status", payload, k)
    assert bag.message_count == 0 and bag.pending == 62
    for k in range(62, 66):  # past 4 MiB
        bag.write("/controller/status", payload, k)
    assert bag.message_count > 0 and bag.message_count + bag.pending == 66


def test_writer_options_are_keywords(tmp_path):
    with pytest.raises(TypeError):
        BagWriter(tmp_path / "k.mcap", "none")  # type: ignore[misc]


def test_a_bag_in_a_new_folder_makes_the_folder(tmp_path):
    path = tmp_path / "runs" / "today" / "x.mcap"
    _bag(path, 3).close()
    assert path.is_file()
    _bag(tmp_path / "runs" / "today" / "y.mcap", 1).close()  # the folder exists now


def test_sequence_numbers_count_the_messages_of_the_bag(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "s.mcap"
    bag = _bag(path, 3)
    bag.add_topic("/ehydraulic/pressures", JS, message_definition(JS, SHARE))
    bag.write("/ehydraulic/pressures", _status(3), 2000)
    bag.close()
    with open(path, "rb") as f:
        sequences = [m.sequence for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert sequences == [0, 1, 2, 3]
