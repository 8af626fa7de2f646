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
import os
import re
import signal
import sys
import threading
import time
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from tcsc_ros.env import apply_network_defaults
from msg_defs.contract import CLOCK_TOPIC, DIAGNOSTICS_TOPIC, TOPICS
from msg_defs.qos import DIAGNOSTICS_QOS, RECORDER_QOS
from tcsc_control.bag.errors import BagError
from tcsc_control.bag.writer import BagWriter, ThreadedBagWriter, make_qos, typestore

NODE_NAME = 'tcsc_recorder'
ARRAY_TYPE = 'std_msgs/msg/Float64MultiArray'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
DIAGNOSTICS_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'


class RecorderConfigError(BagError):
    """A recorder parameter is invalid (the message says which and what is allowed)."""


def offered_qos(profile: QoSProfile):
    """A publisher's offered rclpy QoSProfile as a rosbags Qos (rmw enum numbering is shared)."""
    return make_qos(history=int(profile.history), depth=int(profile.depth),
                    reliability=int(profile.reliability), durability=int(profile.durability),
                    deadline_ns=profile.deadline.nanoseconds, lifespan_ns=profile.lifespan.nanoseconds,
                    liveliness=int(profile.liveliness),
                    liveliness_lease_ns=profile.liveliness_lease_duration.nanoseconds,
                    avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def request_qos(offers: list[QoSProfile]) -> QoSProfile:
    """RECORDER_QOS adapted to the offers: RELIABLE/TRANSIENT_LOCAL only if every publisher offers it.

    (A RELIABLE request does not match a BEST_EFFORT publisher; TRANSIENT_LOCAL gets the events a
    latching publisher sent before the recorder joined.)
    """
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offers)
    latched = bool(offers) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offers)
    return QoSProfile(history=RECORDER_QOS.history, depth=RECORDER_QOS.depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)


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
        if not self._discovery_period > 0 or not diag_period > 0 or max_queue < 1:
            raise RecorderConfigError('discovery_period_s and diagnostics_period_s must be > 0 and '
                                      'max_queue >= 1')
        try:
            self._regex = re.compile(regex) if regex else None
        except re.error as exc:
            raise RecorderConfigError(f'regex {regex!r} is not a valid regular expression: {exc}') \
                from None
        explicit = [self._resolve(t) for t in (topics or []) if t]
        if explicit or self._regex:
            self._names = set(explicit)
        else:
            self._names = {self._resolve(t) for t in TOPICS} | {CLOCK_TOPIC, DIAGNOSTICS_TOPIC}
        if not output:
            output = time.strftime('tcsc_bag_%Y%m%d_%H%M%S', time.gmtime())
        self.output = output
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

    def wanted(self, topic: str) -> bool:
        return topic in self._names or bool(self._regex and self._regex.fullmatch(topic))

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
            if not self.wanted(name):
                continue
            if len(types) != 1:
                self._warn_once(name, f'not recording {name}: several types {types}')
                continue
            msgtype = types[0]
            if msgtype not in typestore().types:
                self._warn_once(name, f'not recording {name}: type {msgtype} unknown to the bag '
                                      f'type store')
                continue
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
        known = {self._resolve(t): ARRAY_TYPE for t in TOPICS}
        known.update({CLOCK_TOPIC: CLOCK_TYPE, DIAGNOSTICS_TOPIC: DIAGNOSTICS_TYPE})
        qos = QoSProfile(history=RECORDER_QOS.history, depth=RECORDER_QOS.depth,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        for name in sorted(self._names):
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
        s = self._writer.stats
        return {'output': self.output, 'messages_received': s.received,
                'messages_written': s.written, 'messages_dropped': s.dropped + s.failed,
                'messages_lost': self._lost, 'queue_length': self._writer.queue_length,
                'queue_high_water': s.queue_high_water, 'topics': dict(s.per_topic),
                'topic_errors': self._writer.topic_errors, 'error': s.error}

    def diagnostics_message(self) -> DiagnosticArray:
        """The recorder's status: messages received, written, dropped (queue), lost (DDS)."""
        st = self.stats()
        status = DiagnosticStatus(name=f'{self.get_name()}: bag writer', hardware_id=self.output)
        if st['error']:
            status.level, status.message = DiagnosticStatus.ERROR, st['error']
        elif st['messages_dropped'] or st['messages_lost'] or st['topic_errors']:
            status.level, status.message = DiagnosticStatus.WARN, 'messages dropped or lost'
        else:
            status.level, status.message = DiagnosticStatus.OK, 'recording'
        values = [(k, st[k]) for k in ('messages_received', 'messages_written', 'messages_dropped',
                                       'messages_lost', 'queue_length', 'queue_high_water')]
        values += [('topics_recorded', len(self._subs))]
        values += [(f'written {t}', n) for t, n in sorted(st['topics'].items())]
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values]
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


def main(args: list[str] | None = None) -> int:
    """Console script: record until SIGINT/SIGTERM or context shutdown, then complete the bag."""
    apply_network_defaults()
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda signum, frame: stop.set())
                for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    code = 0
    try:
        from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
        try:
            node = RecorderNode()
        except (BagError, InvalidParameterTypeException, InvalidParameterValueException) as exc:
            print(f'{NODE_NAME}: {exc}', file=sys.stderr)
            return 2
        # The EventsExecutor costs about a third of the CPU of the SingleThreadedExecutor at
        # 1 kHz (test/bench/bench_bag.py); TCSC_RECORDER_EXECUTOR=single selects the latter.
        choice = os.environ.get('TCSC_RECORDER_EXECUTOR', 'events')
        if choice not in ('events', 'single'):
            print(f'{NODE_NAME}: TCSC_RECORDER_EXECUTOR must be events or single, got {choice!r}',
                  file=sys.stderr)
            return 2
        if choice == 'events':
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            while not stop.is_set() and rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
        except (ExternalShutdownException, KeyboardInterrupt):
            pass
        finally:
            st = node.close()
            executor.shutdown(timeout_sec=1.0)
        print(f'{NODE_NAME}: bag {st["output"]!r}: {st["messages_written"]} messages written, '
              f'{st["messages_dropped"]} dropped, {st["messages_lost"]} lost'
              + (f', error: {st["error"]}' if st['error'] else ''), file=sys.stderr)
        code = 1 if st['error'] else 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for s, h in previous.items():
            signal.signal(s, h)
    return code


if __name__ == '__main__':
    sys.exit(main())
