"""The ``station`` node: a live test station in Foxglove, over its WebSocket protocol.

It serves (``foxglove-sdk``) on ``host``:``port`` (127.0.0.1:8765) what a rig
engineer watches and touches during a run, from its own process, so that
nothing it does can stall the controller:

- channels (JSON): the measurements, the servovalve current, the controller's
  status and the diagnostics, every ``decimation``-th cycle (state changes
  always); ``/station/tracking``, the derived e = x_p − x_d, F_p, F_p,d, i_v
  against ±i_rated and the state; ``/station/pressures``, the pressures by name;
- the controller's parameters as Foxglove parameters (``/controller.k_p``): a
  set goes through the node's own ``set_parameters`` service, so its validation
  and gain check apply as for ``ros2 param set``; a refusal comes back to the
  app as an error status with the node's reason;
- the controller's services (``/controller/enable``, ``start``, ``hold``,
  ``disable``, ``reset``) and the CAN bridge's ``reset``, as Foxglove services.

A viewer that connects or goes away changes nothing on the rig. Binding
beyond localhost needs ``allow_remote: true``.

    ros2 run ehydraulic_control station --ros-args -p port:=8765
"""

from __future__ import annotations

import ipaddress
import json
import math
import threading
from collections.abc import Callable

import foxglove
from diagnostic_msgs.msg import DiagnosticArray
from foxglove.websocket import Capability, ServerListener, StatusLevel
from rcl_interfaces.msg import ParameterEvent
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ehydraulic_control.controller.supervisor import STATE_CODES
from ehydraulic_control.core.rig import RigParameterError, rig_or_default
from ehydraulic_control.data.topics import JOINT_STATES, PRESSURES, SERVOVALVE, STATUS
from ehydraulic_control.ros.io import (
    JOINT_STATES_TOPIC,
    PRESSURES_TOPIC,
    SERVOVALVE_TOPIC,
    STATUS_TOPIC,
    run_node,
    stamp_to_ns,
)
from ehydraulic_control.ros.params import declare

__all__ = ["SERVICES", "StationNode", "main", "pressures_view", "tracking_view"]

TRACKING_TOPIC = "/station/tracking"
PRESSURES_VIEW_TOPIC = "/station/pressures"
SERVICES = ("enable", "start", "hold", "disable", "reset")
BRIDGE_SERVICES = ("reset",)
STATE_NAMES = {float(code): name for name, code in STATE_CODES.items()}
WAIT_S = 5.0  # for the controller's answer to a parameter set or a service call

_OBJECT = {"type": "object"}
_TRIGGER_RESPONSE = {"type": "object", "properties": {
    "success": {"type": "boolean"}, "message": {"type": "string"}}}


def tracking_view(status: dict[str, float], i_rated: float) -> dict[str, object]:
    """The derived channel of one cycle's status: mm, kN, mA, and the state's name."""
    def mm(name: str) -> float | None:
        value = status.get(name, math.nan)
        return value * 1e3 if math.isfinite(value) else None

    def finite(value: float) -> float | None:
        return value if math.isfinite(value) else None

    i_v = status.get("i_v", math.nan)
    return {
        "x_d_mm": mm("x_d"), "x_p_mm": mm("x_p"), "e_mm": mm("e"),
        "v_p_mm_s": mm("v_p"),
        "F_p_kN": finite(status.get("F_p", math.nan) * 1e-3),
        "F_pd_kN": finite(status.get("F_pd", math.nan) * 1e-3),
        "i_v_mA": finite(i_v * 1e3), "i_rated_mA": i_rated * 1e3,
        "saturation": finite(abs(i_v) / i_rated) if i_rated > 0 else None,
        "state": STATE_NAMES.get(status.get("state", math.nan), "?"),
    }


def pressures_view(names, values) -> dict[str, float | None]:
    """The pressures by name in MPa (``p_b_MPa``, ``p_t_MPa``, ``p_s_MPa``, ``p_r_MPa``)."""
    return {f"{n}_MPa": (v * 1e-6 if math.isfinite(v) else None)
            for n, v in zip(names, values, strict=False)}


def _joint_state_json(msg: JointState) -> dict[str, object]:
    """A JointState as JSON, as Foxglove's ROS 2 bridge writes it (header.stamp.sec/nsec)."""
    return {"header": {"stamp": {"sec": msg.header.stamp.sec,
                                 "nsec": msg.header.stamp.nanosec},
                       "frame_id": msg.header.frame_id},
            "name": list(msg.name), "position": list(msg.position),
            "velocity": list(msg.velocity), "effort": list(msg.effort)}


def _to_ros(value: object, like: Parameter.Type | None) -> object:
    """A value from the app as the parameter's ROS type (an integer where a double is)."""
    if like == Parameter.Type.DOUBLE and isinstance(value, int) and not isinstance(value,
                                                                                   bool):
        return float(value)
    if like == Parameter.Type.INTEGER and isinstance(value, float) and value.is_integer():
        return int(value)
    return value


class StationNode(Node):
    """The Foxglove WebSocket server beside the rig (module docstring)."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("station", **node_kwargs)
        host = declare(self, "host", "127.0.0.1", "Address to serve on.", read_only=True)
        port = declare(self, "port", 8765, "TCP port (0: any free one).", low=0,
                       high=65535, read_only=True)
        remote = declare(self, "allow_remote", False, "Serve beyond localhost: only when "
                         "true.", read_only=True)
        self.decimation = declare(self, "decimation", 10, "Forward every N-th cycle of the "
                                  "1 kHz topics (the bag keeps them all).", low=1, high=10000)
        self.controller_name = declare(self, "controller_node", "/controller",
                                       "The controller whose parameters and services the "
                                       "station serves.", read_only=True)
        bridge = declare(self, "bridge_node", "/can_bridge", "The CAN bridge whose services "
                         "it serves when one runs; empty: none.", read_only=True)
        rig_file = declare(self, "rig_file", "", "Rig params file (i_rated); empty: the "
                           "packaged one.", read_only=True)
        try:
            address = ipaddress.ip_address(host)
        except ValueError:
            raise SystemExit(f"station: host {host!r} is not an IP address") from None
        if not address.is_loopback and not remote:
            raise SystemExit(f"station: host {host} is beyond localhost: set "
                             f"allow_remote:=true to serve there")
        try:
            self.i_rated = rig_or_default(rig_file).i_rated
        except RigParameterError as exc:
            raise SystemExit(f"station: {exc}") from None
        self.add_on_set_parameters_callback(self._check_own)

        self._lock = threading.Lock()
        self._params: dict[str, Parameter] = {}  # the controller's, by name (the cache)
        self.counters = {"forwarded": 0, "skipped": 0, "parameter_sets": 0,
                         "refused_sets": 0, "service_calls": 0, "clients": 0}
        self._seen: dict[str, int] = {}
        self._cycle_bytes = -1  # the serialized size of the controller's cycle status
        self.channels = {
            topic: foxglove.Channel(topic, schema=_OBJECT, message_encoding="json")
            for topic in (JOINT_STATES_TOPIC, PRESSURES_TOPIC, SERVOVALVE_TOPIC,
                          STATUS_TOPIC, TRACKING_TOPIC, PRESSURES_VIEW_TOPIC,
                          "/diagnostics")}
        self._param_client = AsyncParameterClient(self, self.controller_name)
        services = self._app_services(self.controller_name, SERVICES)
        if bridge:  # the bridge's own service (its states are lifecycle transitions)
            services += self._app_services(bridge, BRIDGE_SERVICES)
        try:
            self.server = foxglove.start_server(
                name="ehydraulic station", host=host, port=port,
                capabilities=[Capability.Parameters, Capability.Services],
                server_listener=_Listener(self), supported_encodings=["json"],
                services=services)
        except Exception as exc:  # the SDK's own error: a port in use, say
            raise SystemExit(f"station: cannot serve on {host}:{port}: {exc}") from None
        self.port = self.server.port
        self.get_logger().info(f"Foxglove WebSocket on ws://{host}:{self.port} "
                               f"(open it in Foxglove: Open connection, Foxglove WebSocket)")
        # the rig under this node's namespace (relative names); the app's channels keep the
        # root names, so that one layout serves the station of every namespace
        for name, channel in ((JOINT_STATES, JOINT_STATES_TOPIC), (PRESSURES, PRESSURES_TOPIC),
                              (SERVOVALVE, SERVOVALVE_TOPIC), (STATUS, STATUS_TOPIC)):
            self.create_subscription(JointState, name, self._forwarder(channel), 50, raw=True)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.create_subscription(ParameterEvent, "/parameter_events", self._on_events, 50)
        self._loaded = False
        self.create_timer(1.0, self._load_parameters)

    # ------------------------------------------------------------ own parameters
    def _check_own(self, parameters):
        from rcl_interfaces.msg import SetParametersResult

        for p in parameters:
            if p.name == "decimation":
                if not (isinstance(p.value, int) and p.value >= 1):
                    return SetParametersResult(successful=False,
                                               reason="decimation must be an integer >= 1")
                self.decimation = p.value
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------ channels
    def _forwarder(self, topic: str) -> Callable[[bytes], None]:
        # raw: a cycle that is not forwarded costs a count, not a deserialization; a
        # status of another length than the last cycle's (a state change between
        # cycles, other names) is always read, so that it reaches the app
        def forward(data: bytes) -> None:
            if topic != STATUS_TOPIC or len(data) == self._cycle_bytes:
                if not self._take(topic):
                    return
            msg = deserialize_message(data, JointState)
            ns = stamp_to_ns(msg.header.stamp)
            if topic == STATUS_TOPIC:
                values = dict(zip(msg.name, msg.position, strict=False))
                cycle = "x_d" in values
                if cycle and len(data) != self._cycle_bytes:
                    self._cycle_bytes = len(data)  # counted from here on
                    self._take(topic)
                flat = {"stamp": {"sec": msg.header.stamp.sec,
                                  "nsec": msg.header.stamp.nanosec}, **{
                    k: (v if math.isfinite(v) else None) for k, v in values.items()}}
                flat["state_name"] = STATE_NAMES.get(values.get("state", math.nan), "?")
                self.channels[topic].log(flat, log_time=ns)
                if cycle:
                    self.channels[TRACKING_TOPIC].log(
                        {"stamp": flat["stamp"], **tracking_view(values, self.i_rated)},
                        log_time=ns)
            else:
                self.channels[topic].log(_joint_state_json(msg), log_time=ns)
                if topic == PRESSURES_TOPIC:
                    self.channels[PRESSURES_VIEW_TOPIC].log(
                        {"stamp": {"sec": msg.header.stamp.sec,
                                   "nsec": msg.header.stamp.nanosec},
                         **pressures_view(msg.name, msg.effort)}, log_time=ns)
            self.counters["forwarded"] += 1
        return forward

    def _take(self, topic: str) -> bool:
        n = self._seen.get(topic, 0)
        self._seen[topic] = n + 1
        if n % self.decimation:
            self.counters["skipped"] += 1
            return False
        return True

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        self.channels["/diagnostics"].log({s.name: {
            "level": int.from_bytes(s.level, "little") if isinstance(s.level, bytes)
            else int(s.level), "message": s.message,
            "values": {kv.key: kv.value for kv in s.values}} for s in msg.status},
            log_time=stamp_to_ns(msg.header.stamp))

    # ------------------------------------------------------------ parameters
    def _load_parameters(self) -> None:
        """Once the controller answers: its whole parameter list, into the cache."""
        if self._loaded or not self._param_client.services_are_ready():
            return
        self._loaded = True

        def got_names(future) -> None:
            names = list(future.result().result.names)
            self._param_client.get_parameters(names).add_done_callback(
                lambda f: self._cache(names, f.result().values))
        self._param_client.list_parameters().add_done_callback(got_names)

    def _cache(self, names: list[str], values) -> None:
        with self._lock:
            for name, value in zip(names, values, strict=False):
                self._params[name] = Parameter.from_parameter_msg(
                    _msg(name, value))
        self._publish_values(names)

    def _on_events(self, event: ParameterEvent) -> None:
        if event.node != self.controller_name:
            return
        names = []
        with self._lock:
            for p in [*event.new_parameters, *event.changed_parameters]:
                self._params[p.name] = Parameter.from_parameter_msg(p)
                names.append(p.name)
        if names:
            self._publish_values(names)

    def _publish_values(self, names: list[str]) -> None:
        self.server.publish_parameter_values(self.app_parameters(names))

    def app_parameters(self, names: list[str] | None = None) -> list:
        """The cached parameters as the app sees them: ``/controller.NAME``."""
        from foxglove.websocket import Parameter as AppParameter

        prefix = self.controller_name + "."
        with self._lock:
            chosen = self._params if not names else {
                n.removeprefix(prefix): self._params[n.removeprefix(prefix)]
                for n in names if n.removeprefix(prefix) in self._params}
            return [AppParameter(prefix + n, value=_app_value(p.value))
                    for n, p in sorted(chosen.items()) if p.value is not None]

    def set_from_app(self, changes: list) -> list:
        """A set from the app: through the controller's service; a refusal as an error."""
        prefix = self.controller_name + "."
        names = []
        for change in changes:
            name = change.name.removeprefix(prefix)
            names.append(change.name)
            with self._lock:
                known = self._params.get(name)
            if known is None or not change.name.startswith(prefix):
                self.server.publish_status(f"{change.name}: no such parameter on "
                                           f"{self.controller_name}", StatusLevel.Error)
                continue
            value = _to_ros(change.get_value(), known.type_)
            self.counters["parameter_sets"] += 1
            try:
                result = _wait(self._param_client.set_parameters(
                    [Parameter(name, value=value)])).results[0]
                ok, reason = result.successful, result.reason
            except Exception as exc:  # a value rclpy cannot type, a silent controller
                ok, reason = False, str(exc) or type(exc).__name__
            if ok:
                with self._lock:
                    self._params[name] = Parameter(name, value=value)
            else:
                self.counters["refused_sets"] += 1
                self.server.publish_status(f"{change.name} = {value!r} refused: {reason}",
                                           StatusLevel.Error)
                self.get_logger().warning(f"{change.name} = {value!r} refused: {reason}")
        return self.app_parameters(names)

    # ------------------------------------------------------------ services
    def _app_services(self, node: str, names: tuple[str, ...]) -> list:
        from foxglove import Schema
        from foxglove.websocket import MessageSchema, Service, ServiceSchema

        def schema(name: str, body: dict) -> MessageSchema:
            return MessageSchema(encoding="json", schema=Schema(
                name=name, encoding="jsonschema", data=json.dumps(body).encode()))

        out = []
        for name in names:
            client = self.create_client(Trigger, f"{node}/{name}")
            out.append(Service(f"{node}/{name}", schema=ServiceSchema(
                name="std_srvs/srv/Trigger", request=schema("Trigger_Request", _OBJECT),
                response=schema("Trigger_Response", _TRIGGER_RESPONSE)),
                handler=self._trigger(client, f"{node}/{name}")))
        return out

    def _trigger(self, client, name: str):
        def handle(request) -> bytes:
            self.counters["service_calls"] += 1
            if not client.service_is_ready():
                raise RuntimeError(f"{name} does not answer (is the node running?)")
            response = _wait(client.call_async(Trigger.Request()))
            self.get_logger().info(f"{name} from the app: {response.message}")
            return json.dumps({"success": response.success,
                               "message": response.message}).encode()
        return handle

    def destroy_node(self) -> None:
        server = getattr(self, "server", None)
        if server is not None:
            server.stop()
        super().destroy_node()


def _wait(future, timeout: float = WAIT_S):
    """An rclpy future's result, from a server thread while the executor spins."""
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    if not done.wait(timeout):
        raise TimeoutError(f"no answer in {timeout:g} s")
    return future.result()


def _msg(name: str, value):
    from rcl_interfaces.msg import Parameter as ParameterMsg

    return ParameterMsg(name=name, value=value)


def _app_value(value: object) -> object:
    """A ROS value as the SDK takes it (arrays as lists)."""
    if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
        return list(value)
    return value


class _Listener(ServerListener):
    """The server's callbacks, on its threads."""

    def __init__(self, station: StationNode) -> None:
        self.station = station

    def on_get_parameters(self, client, param_names, request_id=None):
        return self.station.app_parameters(list(param_names))

    def on_set_parameters(self, client, parameters, request_id=None):
        return self.station.set_from_app(list(parameters))

    def on_subscribe(self, client, channel) -> None:
        self.station.get_logger().info(f"client {client.id} subscribed to {channel.topic}")

    def on_unsubscribe(self, client, channel) -> None:
        self.station.get_logger().info(f"client {client.id} left {channel.topic}")

    def on_parameters_subscribe(self, param_names) -> None:
        pass

    def on_parameters_unsubscribe(self, param_names) -> None:
        pass


def main(args: list[str] | None = None) -> None:
    """Entry point of the ``station`` executable."""
    run_node(StationNode, args)


if __name__ == "__main__":
    main()
