"""A service answer DDS drops (a loaded machine; Fast DDS gives a new client's reply
reader 100 ms to match) does not stall the tools: the state decides.

One process: a lifecycle node and the probe on one executor, and a client whose first
answer is lost on the way while its request still takes effect.
"""

from __future__ import annotations

from rclpy.lifecycle import Node as LifecycleNode
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.task import Future

from ehydraulic_control.tools.processes import lifecycle_transitions


class _LosesAnswers:
    """A client that forwards each request but hides the answers to the first ``lose``."""

    def __init__(self, client, lose: int) -> None:
        self.client, self.lose, self.sent = client, lose, 0

    def __getattr__(self, name):
        return getattr(self.client, name)

    def call_async(self, request):
        self.sent += 1
        future = self.client.call_async(request)
        if self.sent <= self.lose:
            return Future()  # the request arrives; its answer never does
        return future


class _Bridge(LifecycleNode):
    def __init__(self, context, refuse: bool = False) -> None:
        super().__init__("fake_bridge", context=context)
        self.configured, self.refuse = 0, refuse

    def on_configure(self, state) -> TransitionCallbackReturn:
        self.configured += 1
        return TransitionCallbackReturn.FAILURE if self.refuse else TransitionCallbackReturn.SUCCESS


def _with_lossy_clients(node, lose: dict[str, int]):
    made: dict[str, _LosesAnswers] = {}
    create = node.create_client

    def create_client(kind, name, *args, **kw):
        client = create(kind, name, *args, **kw)
        suffix = name.rsplit("/", 1)[-1]
        made[suffix] = _LosesAnswers(client, lose.get(suffix, 0))
        return made[suffix]

    node.create_client = create_client
    node.destroy_client = lambda c: node.__class__.destroy_client(node, getattr(c, "client", c))
    return made


def test_a_transition_whose_answer_is_lost_is_settled_by_the_state(ros):
    node, executor = ros
    bridge = _Bridge(node.context)
    executor.add_node(bridge)
    try:
        made = _with_lossy_clients(node, {"change_state": 1, "get_state": 1})
        problem = lifecycle_transitions(node, executor, "/fake_bridge", "configure",
                                        "activate", timeout=20.0, answer_timeout=0.5)
        assert problem == ""
        # configure ran once (not sent again: the state showed it), then activate
        assert bridge.configured == 1
        assert made["change_state"].sent == 2 and made["get_state"].sent == 2
        assert bridge._state_machine.current_state[1] == "active"
    finally:
        executor.remove_node(bridge)
        bridge.destroy_node()


def test_a_refused_transition_is_named(ros):
    node, executor = ros
    bridge = _Bridge(node.context, refuse=True)
    executor.add_node(bridge)
    try:
        assert lifecycle_transitions(node, executor, "/fake_bridge", "configure",
                                     timeout=10.0) == "/fake_bridge: configure failed"
        assert bridge.configured == 1
    finally:
        executor.remove_node(bridge)
        bridge.destroy_node()


def test_no_answer_at_all_is_a_failure_at_the_deadline(ros):
    node, executor = ros
    bridge = _Bridge(node.context)
    executor.add_node(bridge)
    try:
        _with_lossy_clients(node, {"change_state": 1000, "get_state": 1000})
        problem = lifecycle_transitions(node, executor, "/fake_bridge", "configure",
                                        timeout=2.0, answer_timeout=0.3)
        assert problem == "/fake_bridge: configure failed (no answer in 2 s)"
    finally:
        executor.remove_node(bridge)
        bridge.destroy_node()
