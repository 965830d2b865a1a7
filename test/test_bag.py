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

from ehydraulic_control.analysis import load_run
from ehydraulic_control.bag import (
    SEPARATOR,
    BagError,
    BagWriter,
    RecoveryReport,
    message_definition,
    qos_profiles_yaml,
    read_messages,
    recover,
)
from ehydraulic_control.cli import main as cli_main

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
    """A stream that accepts ``room`` bytes, then fails like a full disk."""

    def __init__(self, room: int) -> None:
        self.room, self.written = room, 0

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        if self.written + len(b) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.written += len(b)
        return len(b)

    def tell(self) -> int:
        return self.written


def test_full_disk_is_a_clear_error_not_a_silent_loss(tmp_path):
    stream = _FullDisk(room=4000)
    bag = BagWriter(tmp_path / "full.mcap", compression="none", chunk_size=1000,
                    stream=stream)
    bag.add_topic("/controller/status", JS, message_definition(JS, SHARE))
    with pytest.raises(BagError, match="No space left on device"):
        for k in range(1000):
            bag.write("/controller/status", _status(k), k)
    assert bag.error and bag.write_failures == 1
    assert bag.topics["/controller/status"].dropped == 1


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
