"""The topic contract: the names every node, the recorder and the analysis share.

The nodes use the relative names (``JOINT_STATES`` …), which ROS resolves under each
node's namespace, so that ``--ros-args -r __ns:=/ch1`` moves a whole rig to
``/ch1/ehydraulic/joint_states`` and ``/ch1/controller/status``. The ``*_TOPIC`` names
are the same resolved in the root namespace, as a bag, a node's diagnostics and a
probe there see them (:func:`absolute` for another namespace). /diagnostics,
/parameter_events and /clock are global in ROS and stay absolute.
"""

from __future__ import annotations

__all__ = ["APPLIED", "APPLIED_NAMES", "APPLIED_TOPIC", "JOINT_STATES", "JOINT_STATES_TOPIC",
           "PARAMETER_EVENTS_TOPIC", "PRESSURES", "PRESSURES_TOPIC", "SERVOVALVE",
           "SERVOVALVE_TOPIC", "SETPOINT", "SETPOINT_TOPIC", "STATUS", "STATUS_TOPIC",
           "TEST_CROSSINGS", "TEST_CROSSINGS_TOPIC", "TEST_CROSSING_NAMES", "TEST_PEAKS",
           "TEST_PEAKS_TOPIC", "TEST_PEAK_NAMES", "TEST_STATUS", "TEST_STATUS_TOPIC",
           "absolute"]


def absolute(name: str, namespace: str = "/") -> str:
    """``name`` as a node in ``namespace`` resolves it (an absolute name stays)."""
    if name.startswith("/"):
        return name
    return f"{namespace.rstrip('/')}/{name}"


JOINT_STATES = "ehydraulic/joint_states"  # x_p [m] (and v_p, when measured)
PRESSURES = "ehydraulic/pressures"  # p_b, p_t (and p_S, p_R) [Pa]
SERVOVALVE = "ehydraulic/servovalve_current"  # i_v [A], the command
# what the valve's side applied: header.stamp the answered measurement's, and by name
# i_v [A] and delay_s, from that measurement to the instant the valve took the command
APPLIED = "ehydraulic/servovalve_applied"
APPLIED_NAMES = ("i_v", "delay_s")
STATUS = "controller/status"  # every cycle's x_d, x_p, i_v, F_p … and the state
SETPOINT = "controller/setpoint"  # an external position set-point [m]
TEST_STATUS = "controller/test_status"  # a running test's step, count, times and state
TEST_PEAKS = "controller/test/peaks"  # each counted cycle's peak and valley, by name
TEST_PEAK_NAMES = ("cycle", "t_peak_s", "peak_m", "command_peak_m", "t_valley_s",
                   "valley_m", "command_valley_m")
TEST_CROSSINGS = "controller/test/crossings"  # each level crossing, by name
TEST_CROSSING_NAMES = ("level_m", "t_s", "direction", "cycles")

JOINT_STATES_TOPIC = absolute(JOINT_STATES)
PRESSURES_TOPIC = absolute(PRESSURES)
SERVOVALVE_TOPIC = absolute(SERVOVALVE)
APPLIED_TOPIC = absolute(APPLIED)
STATUS_TOPIC = absolute(STATUS)
SETPOINT_TOPIC = absolute(SETPOINT)
TEST_STATUS_TOPIC = absolute(TEST_STATUS)
TEST_PEAKS_TOPIC = absolute(TEST_PEAKS)
TEST_CROSSINGS_TOPIC = absolute(TEST_CROSSINGS)
PARAMETER_EVENTS_TOPIC = "/parameter_events"
