"""The ``tcsc_recorder`` node: lossless rosbag2 (mcap, v9, CDR) recording of the project's topics.

Subscriptions are raw (the callback gets the CDR bytes, nothing is deserialized) and only enqueue
``(topic, node-clock time, bytes)``; a writer thread owns the bag (see writer.ThreadedBagWriter).
Timestamps come from the node clock, i.e. simulation time when ``use_sim_time`` is true (0 until
the first /clock message arrives). Topics are discovered periodically, so publishers that start
later are recorded too; a topic is subscribed once it has a publisher, and the QoS profiles that
its publishers offer at that moment are stored in the bag (what ``ros2 bag play`` re-offers).

Parameters: ``output`` (bag folder; default ``tcsc_bag_<UTC time>``), ``topics`` (list of names;
empty and no ``regex`` = all msg_defs topics + /clock + /diagnostics), ``regex`` (topics whose
full name matches are recorded too), ``overwrite`` (replace an existing bag), ``discovery_period_s``,
``diagnostics_period_s``, ``max_queue`` (messages waiting for the disk before new ones are
dropped and counted).
"""
from __future__ import annotations

import importlib
import sys
import threading
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from msg_defs.contract import DIAGNOSTICS_TOPIC
from tcsc_control.bag.errors import BagError
from tcsc_control.bag.recording import (DIAGNOSTICS_TYPE, RecorderConfigError, TopicSelection,  # noqa: F401
                                        check_periods, contract_types, default_output, offered_qos,
                                        recorder_stats, recorder_status, refusal, summary_line)
from tcsc_control.bag.writer import BagWriter, ThreadedBagWriter, typestore
from tcsc_ros.qos import DIAGNOSTICS_QOS, RECORDER_QOS, matching_qos
from tcsc_ros.runtime import run_node

NODE_NAME = 'tcsc_recorder'
_LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN, 'error': DiagnosticStatus.ERROR}


def request_qos(offers: list[QoSProfile]) -> QoSProfile:
    """RECORDER_QOS adapted to the publishers' offers (tcsc_ros.qos.matching_qos)."""
    return matching_qos(offers, RECORDER_QOS)


def _message_class(msgtype: str):
    pkg, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


class RecorderNode(Node):
    """Records the selected topics into one bag; ``close()`` completes the bag (idempotent)."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        d = self.declare_parameter
        output = d('output', '', ParameterDescriptor(
            description='bag folder to create (default tcsc_bag_<UTC time>)')).value
        # Declared by type (an empty list default would be typed BYTE_ARRAY); unset = default set.
        topics = d('topics', Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description='topics to record; empty (and no regex) = msg_defs topics + /clock + '
                        '/diagnostics')).value
        regex = d('regex', '', ParameterDescriptor(
            description='also record every topic whose full name matches this regex')).value
        overwrite = d('overwrite', False, ParameterDescriptor(
            description='replace an existing bag folder at output')).value
        self._discovery_period = float(d('discovery_period_s', 0.5).value)
        diag_period = float(d('diagnostics_period_s', 1.0).value)
        max_queue = int(d('max_queue', 500_000).value)
        check_periods(self._discovery_period, diag_period, max_queue)
        self.selection = TopicSelection.build(topics, regex, self._resolve)
        self.output = output = output or default_output()
        writer = BagWriter(output, overwrite=bool(overwrite),
                           custom_data={'tcsc_wac.recorder': NODE_NAME})
        self._writer = ThreadedBagWriter(writer, max_queue=max_queue)
        self._writer.start()
        self._subs: dict[str, Any] = {}
        self._sub_types: dict[str, str] = {}
        self._warned: set[str] = set()
        self._lost = 0
        self._closed = False
        self._lock = threading.Lock()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self._discovery_timer = self.create_timer(self._discovery_period, self.discover, clock=steady)
        self._diag_timer = self.create_timer(diag_period, self.publish_diagnostics, clock=steady)
        self._registered: set[str] = set()
        self.context.on_shutdown(self.close)
        self.discover()
        self._presubscribe()
        self.get_logger().info(f'recording into {output!r}')

    def _resolve(self, topic: str) -> str:
        try:
            return self.resolve_topic_name(topic)
        except Exception as exc:
            raise RecorderConfigError(f'topic {topic!r} is not a valid topic name: {exc}') from None

    @property
    def recorded_topics(self) -> list[str]:
        """Topics subscribed (pre-subscribed ones included)."""
        return sorted(self._subs)

    @property
    def topics_in_bag(self) -> list[str]:
        """Topics registered in the bag (a pre-subscribed topic once its first message came)."""
        return sorted(self._registered)

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    def discover(self) -> None:
        """Subscribe to every wanted topic that has a publisher and is not recorded yet."""
        if self._closed:
            return
        for name, types in self.get_topic_names_and_types():
            if name in self._subs:
                if name not in self._registered:
                    self._adapt_presubscription(name)
                    expected = self._sub_types.get(name)
                    foreign = [t for t in types if t != expected]
                    if expected and foreign and self.get_publishers_info_by_topic(name):
                        self._warn_once(name, f'not recording {name}: published as {foreign}, the '
                                              f'contract type is {expected}')
                continue
            if not self.selection.wanted(name):
                continue
            why_not = refusal(name, types, typestore().types)
            if why_not:
                self._warn_once(name, why_not)
                continue
            msgtype = types[0]
            pubs = self.get_publishers_info_by_topic(name)
            if not pubs:
                continue  # wait for a publisher: its offered QoS go into the bag
            self._register(name, msgtype, pubs)
            self._subscribe(name, msgtype, request_qos([p.qos_profile for p in pubs]),
                            f'{len(pubs)} publisher(s)')

    def _presubscribe(self) -> None:
        """Subscribe now to the selected contract topics, /clock and /diagnostics (known types)
        that have no publisher yet, so that the first sample of a run starting after the
        recorder is not lost to the discovery period. RELIABLE/VOLATILE as the contract offers
        them; the offered QoS are stored when the first message arrives."""
        known = contract_types(self._resolve)
        qos = request_qos([])   # RELIABLE/VOLATILE, as the contract offers them
        for name in sorted(self.selection.names):
            if name in known and name not in self._subs:
                self._subscribe(name, known[name], qos, 'waiting for publishers')

    def _adapt_presubscription(self, name: str) -> None:
        """A pre-subscribed (RELIABLE) topic whose publishers are all BEST_EFFORT never matches:
        subscribe again with the request adapted to the offers."""
        pubs = self.get_publishers_info_by_topic(name)
        if not pubs:
            return
        qos = request_qos([p.qos_profile for p in pubs])
        if qos.reliability == ReliabilityPolicy.RELIABLE:
            return
        self.destroy_subscription(self._subs.pop(name))
        self._subscribe(name, pubs[0].topic_type, qos, 'best-effort publishers')

    def _register(self, name: str, msgtype: str, pubs: list | None = None) -> None:
        """Add the topic to the bag with the QoS its publishers offer (queued before its data)."""
        if name in self._registered:
            return
        if pubs is None:
            pubs = self.get_publishers_info_by_topic(name)
        type_hash = str(pubs[0].topic_type_hash) if pubs else ''
        self._writer.add_topic(name, msgtype, [offered_qos(p.qos_profile) for p in pubs],
                               type_hash if type_hash.startswith('RIHS01_') else None)
        self._registered.add(name)

    def _subscribe(self, name: str, msgtype: str, qos: QoSProfile, why: str) -> None:
        self._sub_types[name] = msgtype
        submit = self._writer.submit
        clock = self.get_clock()
        registered = self._registered
        register = self._register

        def on_message(data: bytes, topic: str = name) -> None:
            if topic not in registered:  # pre-subscribed topic: first message
                register(topic, msgtype)
            submit(topic, clock.now().nanoseconds, data)

        def on_lost(status) -> None:
            self._lost += int(status.total_count_change)

        cls = _message_class(msgtype)
        try:
            sub = self.create_subscription(
                cls, name, on_message, qos, raw=True,
                event_callbacks=SubscriptionEventCallbacks(message_lost=on_lost,
                                                           use_default_callbacks=False))
        except Exception:  # message_lost unsupported by this rmw
            sub = self.create_subscription(cls, name, on_message, qos, raw=True)
        self._subs[name] = sub
        self.get_logger().info(f'recording {name} [{msgtype}] ({why})')

    def stats(self) -> dict[str, Any]:
        return recorder_stats(self._writer, self.output, self._lost)

    def diagnostics_message(self) -> DiagnosticArray:
        """The recorder's status: messages received, written, dropped (queue), lost (DDS)."""
        level, message, values = recorder_status(self.stats(), len(self._subs))
        status = DiagnosticStatus(name=f'{self.get_name()}: bag writer', hardware_id=self.output,
                                  level=_LEVELS[level], message=message,
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        return msg

    def publish_diagnostics(self) -> None:
        msg = self.diagnostics_message()
        try:
            self._diag_pub.publish(msg)
        except Exception:  # context shutting down
            pass

    def close(self) -> dict[str, Any]:
        """Stop recording, write what is queued and complete the bag; returns the final counters."""
        with self._lock:
            if not self._closed:
                self._closed = True
                for timer in (self._discovery_timer, self._diag_timer):
                    timer.cancel()
                if DIAGNOSTICS_TOPIC in self._subs:
                    # the bag ends with the recorder's final counters
                    self._register(DIAGNOSTICS_TOPIC, DIAGNOSTICS_TYPE)
                    self._writer.submit(DIAGNOSTICS_TOPIC, self.get_clock().now().nanoseconds,
                                        serialize_message(self.diagnostics_message()))
                self._writer.stop()
                st = self.stats()
                self.get_logger().info(
                    f'bag {self.output!r} closed: {st["messages_written"]} written, '
                    f'{st["messages_dropped"]} dropped, {st["messages_lost"]} lost')
        return self.stats()

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def _exit_code(node: RecorderNode, stats: dict[str, Any]) -> int:
    print(summary_line(NODE_NAME, stats), file=sys.stderr)
    return 1 if stats['error'] else 0


def main(args: list[str] | None = None) -> int:
    """Console script: record until SIGINT/SIGTERM or context shutdown, then complete the bag."""
    return run_node(lambda: RecorderNode(), args, spin_timeout_s=0.1, config_errors=(BagError,),
                    exit_code=_exit_code)


if __name__ == '__main__':
    sys.exit(main())
