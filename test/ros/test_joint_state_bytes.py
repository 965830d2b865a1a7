"""The rig loop's monitoring publishes JointState as CDR bytes: rclpy reads back the message."""

from __future__ import annotations

import math

import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from ehydraulic_control.ros.io import JointStateBytes


@pytest.mark.parametrize(("names", "field"), [
    (("servovalve",), "effort"),
    (("p_b", "p_t"), "effort"),
    (("piston",), "position"),
    (tuple(f"value_{k}" for k in range(23)), "position"),  # a status: names of all lengths
    (("x_d", "e", "a_rather_long_name_that_shifts_the_alignment"), "velocity"),
])
def test_the_bytes_are_the_message(names, field):
    make = JointStateBytes(names, field)
    for stamp_ns, scale in ((1_797_449_794_179_009_200, 1.0), (3 * 10**9 + 5, -2.5), (0, 0.0)):
        values = [scale * (k + 0.25) for k in range(len(names))]
        msg = deserialize_message(make(stamp_ns, values), JointState)
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp_ns
        assert tuple(msg.name) == names and msg.header.frame_id == ""
        assert list(getattr(msg, field)) == values
        for other in {"position", "velocity", "effort"} - {field}:
            assert len(getattr(msg, other)) == 0


def test_nan_and_infinity_pass_as_they_are():
    make = JointStateBytes(("a", "b"))
    msg = deserialize_message(make(1, [math.nan, -math.inf]), JointState)
    assert math.isnan(msg.position[0]) and msg.position[1] == -math.inf


def test_a_wrong_number_of_values_is_an_error():
    make = JointStateBytes(("a", "b"))
    with pytest.raises(Exception, match=r"pack_into|argument"):
        make(1, [1.0])
    single = JointStateBytes(("a",))
    single(1, [2.0])
