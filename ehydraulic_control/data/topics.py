"""The topic contract: the names every node, the recorder and the analysis share."""

from __future__ import annotations

__all__ = ["APPLIED_NAMES", "APPLIED_TOPIC", "JOINT_STATES_TOPIC", "PARAMETER_EVENTS_TOPIC",
           "PRESSURES_TOPIC", "SERVOVALVE_TOPIC", "SETPOINT_TOPIC", "STATUS_TOPIC"]

JOINT_STATES_TOPIC = "/ehydraulic/joint_states"  # x_p [m] (and v_p, when measured)
PRESSURES_TOPIC = "/ehydraulic/pressures"  # p_b, p_t (and p_S, p_R) [Pa]
SERVOVALVE_TOPIC = "/ehydraulic/servovalve_current"  # i_v [A], the command
# what the valve's side applied: header.stamp the answered measurement's, and by name
# i_v [A] and delay_s, from that measurement to the instant the valve took the command
APPLIED_TOPIC = "/ehydraulic/servovalve_applied"
APPLIED_NAMES = ("i_v", "delay_s")
STATUS_TOPIC = "/controller/status"  # every cycle's x_d, x_p, i_v, F_p … and the state
SETPOINT_TOPIC = "/controller/setpoint"  # an external position set-point [m]
PARAMETER_EVENTS_TOPIC = "/parameter_events"
