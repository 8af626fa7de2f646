"""The security parameters and the publisher watch of a node (thin: the logic is in
``tcsc_ros.intrusion`` and ``msg_defs.auth``).

Parameters every consuming node declares:

* ``allowed_publishers`` (string list): node names that may publish on the topics the node
  consumes (``name``, ``/ns/name`` or ``*``); its own default lists the package's nodes;
* ``on_intrusion``: ``alarm`` | ``nominal`` (default) | ``hold``;
* ``auth_key_file``: pre-shared key file; set = tag what the node publishes, verify what it consumes;
* ``auth_nonce``: the run's nonce (0: the simulator draws one, a controller adopts the simulator's);
* ``intrusion_check_period_s``: how often the graph is read (a change of a subscription's matched
  publisher count triggers a read at once);
* ``identify_grace_s``: how long a publisher may stay without a node name before the alarm.
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from tcsc_ros.intrusion import POLICIES, Alarm, PublisherWatch, ResponsePolicy
from tcsc_ros.runtime import NodeConfigError, check_choice


def declare_security_parameters(node, default_allowed: Sequence[str]) -> None:
    d = ParameterDescriptor
    node.declare_parameter('allowed_publishers', list(default_allowed), d(
        description='nodes that may publish on the consumed topics: name | /ns/name | * (watch off)'))
    node.declare_parameter('on_intrusion', 'nominal', d(
        description='alarm | nominal (u = 0 while the threat lasts) | hold (keep the last command)'))
    node.declare_parameter('auth_key_file', '', d(
        description='pre-shared HMAC key file (owner-only); set = authenticated messages'))
    node.declare_parameter('auth_nonce', 0, d(
        description='per-run nonce (0 = simulator: draw one; controller: adopt the simulator\'s)',
        integer_range=[IntegerRange(from_value=0, to_value=2**53 - 1, step=1)]))
    node.declare_parameter('intrusion_check_period_s', 0.1, d(
        description='period of the publisher check (s)',
        floating_point_range=[FloatingPointRange(from_value=0.01, to_value=60.0, step=0.0)]))
    node.declare_parameter('identify_grace_s', 0.5, d(
        description='time a publisher may stay unnamed before the alarm (s)',
        floating_point_range=[FloatingPointRange(from_value=0.0, to_value=60.0, step=0.0)]))


def load_auth(node) -> tuple[bytes | None, int | None]:
    """(key, nonce) from the node's parameters; (None, None) when authentication is off."""
    from msg_defs.auth import KeyFileError, load_key_file

    path = node.get_parameter('auth_key_file').value
    nonce = int(node.get_parameter('auth_nonce').value)
    if not path:
        return None, None
    try:
        key = load_key_file(path)
    except KeyFileError as exc:
        raise NodeConfigError(str(exc)) from exc
    return key, (nonce or None)


class NodeGuard:
    """Polls the publishers of ``subscriptions`` (rclpy Subscription objects) into a watch.

    ``on_alarm(alarm)`` gets every new alarm; ``on_change(suspicious)`` the watch's state when it
    changes. ``poke(sub)`` from a message callback reads the graph at once when the matched
    publisher count of ``sub`` changed (a new writer matched before its first message).
    """

    def __init__(self, node, subscriptions: Sequence[Any], on_alarm: Callable[[Alarm], None],
                 on_change: Callable[[bool], None]) -> None:
        p = node.get_parameter
        self.node = node
        self.policy = ResponsePolicy(check_choice('on_intrusion', p('on_intrusion').value, POLICIES))
        self.watch = PublisherWatch(list(p('allowed_publishers').value),
                                    (node.get_name(), node.get_namespace()),
                                    grace_s=float(p('identify_grace_s').value))
        self.subscriptions = list(subscriptions)
        self._counts = {id(s): -1 for s in self.subscriptions}
        self._on_alarm = on_alarm
        self._on_change = on_change
        self._suspicious = False
        self.timer = node.create_timer(float(p('intrusion_check_period_s').value), self.check)

    def poke(self, sub: Any) -> None:
        try:
            n = sub.get_publisher_count()
        except Exception:  # noqa: BLE001 — a destroyed subscription during shutdown
            return
        if n != self._counts.get(id(sub)):
            self.check()

    def check(self) -> None:
        if not self.watch.enabled:
            return
        for sub in self.subscriptions:
            try:
                topic = sub.topic_name
                self._counts[id(sub)] = sub.get_publisher_count()
                infos = self.node.get_publishers_info_by_topic(topic)
            except Exception:  # noqa: BLE001 — the node is shutting down
                return
            for alarm in self.watch.update(topic, [(i.node_name, i.node_namespace, i.endpoint_gid)
                                                    for i in infos]):
                self._on_alarm(alarm)
        if self.watch.suspicious != self._suspicious:
            self._suspicious = self.watch.suspicious
            self._on_change(self._suspicious)

    @property
    def suspicious(self) -> bool:
        return self._suspicious


def contract_name(topic: str) -> str:
    """The contract name (``msg_defs.TOPICS``) of a possibly namespaced or prefixed topic name
    (``/ns/remote/tcsc/susceptance_cmd`` -> ``tcsc/susceptance_cmd``); the topic itself otherwise."""
    import msg_defs

    for name in msg_defs.TOPICS:
        if topic == name or topic.endswith('/' + name):
            return name
    return topic
