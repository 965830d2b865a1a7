"""The recorder node across processes: SIGTERM closes a full bag, SIGKILL loses ≤ 1 s."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosutil import in_process, spin_until
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from ehydraulic_control.data.bag import RecoveryReport, read_messages, recover

CURRENT = "/ehydraulic/servovalve_current"
EXTRA = "/ehydraulic/extra_gauge"  # found by discovery through the /ehydraulic/* pattern


def _current(k: int) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
    msg.name = ["servovalve"]
    msg.effort = [1e-6 * k]
    return msg


def _publish(executor, pub_current, pub_extra, ks) -> None:
    for k in ks:
        pub_current.publish(_current(k))
        pub_extra.publish(Float64(data=float(k)))
        executor.spin_once(timeout_sec=0.0005)


def _recorder_ready(ros, launch, path: Path, *params: str, **kw):
    node, executor = ros
    pub_current = node.create_publisher(JointState, CURRENT, 1000)
    pub_extra = node.create_publisher(Float64, EXTRA, 1000)
    diags: list = []
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diags.extend(
        s for s in m.status if s.name == "recorder"), 10)
    rec = launch("recorder", "--ros-args", "-p", f"output:={path}", *params, **kw)
    ok = spin_until(executor, lambda: pub_current.get_subscription_count() >= 1
                    and pub_extra.get_subscription_count() >= 1, 30.0)
    assert ok, rec.log()
    return rec, pub_current, pub_extra, diags


def test_sigterm_closes_a_bag_with_every_message(ros, launch, tmp_path):
    _node, executor = ros
    path = tmp_path / "run.mcap"
    rec, pub_current, pub_extra, diags = _recorder_ready(ros, launch, path)
    n = 400
    _publish(executor, pub_current, pub_extra, range(n))

    def counted() -> bool:
        values = {kv.key: kv.value for kv in diags[-1].values} if diags else {}
        # and /diagnostics itself recorded: discovered and matched, which a loaded
        # machine may take longer for than the 400 messages
        return values.get(f"count {CURRENT}") == str(n) and \
            values.get(f"count {EXTRA}") == str(n) and \
            values.get("count /diagnostics", "0") != "0"

    assert spin_until(executor, counted, 20.0), (diags[-1] if diags else None, rec.log())
    assert diags[-1].level == b"\x00" and diags[-1].values  # OK, counts reported
    # each subscription's own DDS matches: this test's publisher, one per topic
    values = {kv.key: kv.value for kv in diags[-1].values}
    assert values[f"matched {CURRENT}"] == "1" and values[f"matched {EXTRA}"] == "1", values
    rec.signal(signal.SIGTERM)
    assert rec.proc.wait(15) == 0, rec.log()
    with AnyReader([path]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns[CURRENT].msgtype == "sensor_msgs/msg/JointState"
        assert conns[EXTRA].msgtype == "std_msgs/msg/Float64"
        assert conns[CURRENT].msgcount == n and conns[EXTRA].msgcount == n
        currents = [reader.deserialize(raw, c.msgtype) for c, _, raw in
                    reader.messages(connections=[conns[CURRENT]])]
        extras = [reader.deserialize(raw, c.msgtype).data for c, _, raw in
                  reader.messages(connections=[conns[EXTRA]])]
        assert "diagnostic_msgs/msg/DiagnosticArray" in {c.msgtype for c in conns.values()}
    assert [m.effort[0] for m in currents] == pytest.approx([1e-6 * k for k in range(n)],
                                                            abs=0)
    assert [m.header.stamp.nanosec for m in currents[:3]] == [0, 1_000_000, 2_000_000]
    assert extras == [float(k) for k in range(n)]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    channel = next(c for c in summary.channels.values() if c.topic == CURRENT)
    assert channel.message_encoding == "cdr"
    assert summary.schemas[channel.schema_id].encoding == "ros2msg"
    qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
    assert qos[0]["reliability"] == "reliable" and qos[0]["durability"] == "volatile"


def test_sigkill_loses_at_most_the_last_second(ros, launch, tmp_path):
    _node, executor = ros
    path = tmp_path / "killed.mcap"
    rec, pub_current, pub_extra, diags = _recorder_ready(ros, launch, path)
    _publish(executor, pub_current, pub_extra, range(300))

    def in_the_file() -> int:  # the recorder counts a message once it reached the OS
        values = [{kv.key: kv.value for kv in s.values} for s in diags]
        return max((int(v.get(f"count {CURRENT}", 0)) for v in values), default=0)

    # at most one flush period (1 s) after the last message, all 300 are in the file
    assert spin_until(executor, lambda: in_the_file() >= 300, 10.0), in_the_file()
    _publish(executor, pub_current, pub_extra, range(300, 350))
    rec.signal(signal.SIGKILL)
    rec.proc.wait(10)
    partial = RecoveryReport()
    seen = [m.message.effort[0] for m in read_messages(path, [CURRENT], partial)]
    assert partial.truncated
    assert seen[:300] == pytest.approx([1e-6 * k for k in range(300)], abs=0)
    fixed = tmp_path / "fixed.mcap"
    out = subprocess.run([str(Path(sys.executable).parent / "ehydraulic"), "recover",
                          str(path), "-o", str(fixed)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert "recovered" in out.stdout
    with AnyReader([fixed]) as reader:
        conn = next(c for c in reader.connections if c.topic == CURRENT)
        values = [reader.deserialize(raw, c.msgtype).effort[0]
                  for c, _, raw in reader.messages(connections=[conn])]
    assert len(values) >= 300 and values == pytest.approx(seen, abs=0)
    assert recover(fixed, tmp_path / "again.mcap").truncated is False


def test_unwritable_output_is_a_clear_error(launch, tmp_path):
    rec = launch("recorder", "--ros-args", "-p", "output:=/proc/ehydraulic/run.mcap")
    assert rec.proc.wait(30) != 0
    assert "cannot write /proc/ehydraulic/run.mcap" in rec.log()
    existing = tmp_path / "taken.mcap"
    existing.write_bytes(b"precious")
    rec = launch("recorder", "--ros-args", "-p", f"output:={existing}")
    assert rec.proc.wait(30) != 0
    assert "exists" in rec.log() and existing.read_bytes() == b"precious"


def test_a_full_disk_is_reported_with_every_lost_message(ros, launch, tmp_path):
    """RLIMIT_FSIZE stands in for a full disk: writes past 64 KiB fail with EFBIG."""
    _node, executor = ros
    path = tmp_path / "full.mcap"
    rec, pub_current, pub_extra, diags = _recorder_ready(
        ros, launch, path, "-p", "compression:=none", "-p", "chunk_size:=4096",
        file_size_limit=64 * 1024)
    n = 3000
    _publish(executor, pub_current, pub_extra, range(n))

    def final():  # the error report once every message of /ehydraulic/servovalve_current
        for s in reversed(diags):  # is accounted for: in the file, lost or dropped
            v = {kv.key: kv.value for kv in s.values}
            done = sum(int(v.get(f"{what} {CURRENT}", 0)) for what in ("count", "lost",
                                                                         "dropped"))
            if s.level == DiagnosticStatus.ERROR and done == n:
                return s, v
        return None

    assert spin_until(executor, lambda: final() is not None, 20.0), (diags[-1:], rec.log())
    status, values = final()
    assert "File too large" in status.message and "messages lost" in status.message
    in_file, lost = int(values[f"count {CURRENT}"]), int(values[f"lost {CURRENT}"])
    assert in_file > 0 and lost > 0
    assert rec.proc.poll() is None  # the node runs on and says so
    assert rec.stop() == 0
    seen = [m.message.effort[0] for m in read_messages(path, [CURRENT], RecoveryReport())]
    assert len(seen) == in_file  # what it counted as in the file is what is there


def test_the_recorded_readers_wait_for_the_drain_not_for_the_executor(ros_domain, tmp_path):
    """The recorder's executor never takes a recorded message (its subscriptions are in
    no wait set); the drain takes every one, with its info, in the order received, and
    a close drains what is still waiting."""
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from ehydraulic_control.ros.recorder_node import RecorderNode

    with in_process(ros_domain, ["--ros-args", "-p",
                                    f"output:={tmp_path / 'drained.mcap'}"]) as (peer, made):
        recorder = RecorderNode()  # the default context
        made.append(recorder)
        recorder.drain_timer.cancel()  # the test drains by hand
        executor = SingleThreadedExecutor()
        executor.add_node(recorder)
        sender = rclpy.create_node("sender", context=peer)
        made.append(sender)
        pub = sender.create_publisher(JointState, CURRENT, 100)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not (
                recorder._recorded[CURRENT].get_publisher_count()
                and pub.get_subscription_count()):  # matched on both sides
            executor.spin_once(timeout_sec=0.01)
        for k in range(50):
            pub.publish(_current(k))
        time.sleep(0.5)
        for _ in range(50):  # the executor runs its timers but takes no recorded message
            executor.spin_once(timeout_sec=0.0)
        assert CURRENT not in recorder.bag.topics and recorder.bag.pending == 0
        recorder._drain()
        recorder._flush()
        assert recorder.bag.topics[CURRENT].messages == 50
        assert recorder.matched[CURRENT] == 1
        for k in range(50, 60):  # these wait until the close drains them
            pub.publish(_current(k))
        time.sleep(0.5)
        recorder.close()
        stamps = [m.message.header.stamp.nanosec for m in read_messages(
            tmp_path / "drained.mcap", [CURRENT])]
        assert stamps == [_current(k).header.stamp.nanosec for k in range(60)]
