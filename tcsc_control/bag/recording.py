"""What the ``tcsc_recorder`` node records and reports, without ROS.

* :class:`TopicSelection`: which topics are recorded (explicit names, a regex, or the default
  set: every msg_defs topic + /clock + /diagnostics);
* :func:`offered_qos`: a publisher's offered QoS profile as stored in the bag;
* :func:`recorder_stats`, :func:`recorder_status`, :func:`summary_line`: the counters of a
  recording, its health (ok / warn / error) and the console script's last line.
"""
from __future__ import annotations

import re
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable

from msg_defs.contract import CLOCK_TOPIC, DIAGNOSTICS_TOPIC, TOPICS
from tcsc_control.bag.errors import BagError
from tcsc_control.bag.writer import ThreadedBagWriter, make_qos

ARRAY_TYPE = 'std_msgs/msg/Float64MultiArray'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
DIAGNOSTICS_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'


class RecorderConfigError(BagError):
    """A recorder parameter is invalid (the message says which and what is allowed)."""


def default_output(now: float | None = None) -> str:
    """``tcsc_bag_<UTC time>``: the bag folder when none is given."""
    return time.strftime('tcsc_bag_%Y%m%d_%H%M%S', time.gmtime(now))


def check_periods(discovery_period_s: float, diagnostics_period_s: float, max_queue: int) -> None:
    """RecorderConfigError unless both periods are > 0 and the queue holds at least one message."""
    if not discovery_period_s > 0 or not diagnostics_period_s > 0 or max_queue < 1:
        raise RecorderConfigError('discovery_period_s and diagnostics_period_s must be > 0 and '
                                  'max_queue >= 1')


@dataclass(frozen=True)
class TopicSelection:
    """The topics to record: fully qualified ``names`` and/or those matching ``regex``."""

    names: frozenset[str]
    regex: re.Pattern[str] | None = None

    @classmethod
    def build(cls, topics: Iterable[str] | None, regex: str, resolve: Callable[[str], str]) -> 'TopicSelection':
        """From the ``topics`` and ``regex`` parameters; ``resolve`` qualifies a topic name
        (namespace, remapping). Nothing selected = the contract topics, /clock and /diagnostics."""
        try:
            pattern = re.compile(regex) if regex else None
        except re.error as exc:
            raise RecorderConfigError(f'regex {regex!r} is not a valid regular expression: {exc}') from None
        explicit = [resolve(t) for t in (topics or []) if t]
        if explicit or pattern:
            return cls(frozenset(explicit), pattern)
        return cls(frozenset({resolve(t) for t in TOPICS} | {CLOCK_TOPIC, DIAGNOSTICS_TOPIC}))

    def wanted(self, topic: str) -> bool:
        return topic in self.names or bool(self.regex and self.regex.fullmatch(topic))


def refusal(name: str, types: list[str], known_types: Iterable[str]) -> str | None:
    """Why topic ``name`` advertised with ``types`` cannot be recorded (None: it can)."""
    if len(types) != 1:
        return f'not recording {name}: several types {types}'
    if types[0] not in known_types:
        return f'not recording {name}: type {types[0]} unknown to the bag type store'
    return None


def contract_types(resolve: Callable[[str], str]) -> dict[str, str]:
    """Message type of every topic whose type is known before any publisher appears."""
    known = {resolve(t): ARRAY_TYPE for t in TOPICS}
    known.update({CLOCK_TOPIC: CLOCK_TYPE, DIAGNOSTICS_TOPIC: DIAGNOSTICS_TYPE})
    return known


def offered_qos(profile: Any):
    """A publisher's offered QoS profile (rclpy QoSProfile) as a rosbags Qos (rmw enum numbering
    is shared)."""
    return make_qos(history=int(profile.history), depth=int(profile.depth),
                    reliability=int(profile.reliability), durability=int(profile.durability),
                    deadline_ns=profile.deadline.nanoseconds, lifespan_ns=profile.lifespan.nanoseconds,
                    liveliness=int(profile.liveliness),
                    liveliness_lease_ns=profile.liveliness_lease_duration.nanoseconds,
                    avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def recorder_stats(writer: ThreadedBagWriter, output: str, lost: int) -> dict[str, Any]:
    """Counters of a recording: received, written, dropped (queue/disk), lost (transport)."""
    s = writer.stats
    return {'output': output, 'messages_received': s.received,
            'messages_written': s.written, 'messages_dropped': s.dropped + s.failed,
            'messages_lost': lost, 'queue_length': writer.queue_length,
            'queue_high_water': s.queue_high_water, 'topics': dict(s.per_topic),
            'topic_errors': writer.topic_errors, 'error': s.error}


def recorder_status(stats: dict[str, Any], topics_recorded: int) -> tuple[str, str, list[tuple[str, Any]]]:
    """``(level, message, values)`` of the recorder's diagnostics; level is 'ok', 'warn' or 'error'."""
    if stats['error']:
        level, message = 'error', stats['error']
    elif stats['messages_dropped'] or stats['messages_lost'] or stats['topic_errors']:
        level, message = 'warn', 'messages dropped or lost'
    else:
        level, message = 'ok', 'recording'
    values = [(k, stats[k]) for k in ('messages_received', 'messages_written', 'messages_dropped',
                                      'messages_lost', 'queue_length', 'queue_high_water')]
    values += [('topics_recorded', topics_recorded)]
    values += [(f'written {t}', n) for t, n in sorted(stats['topics'].items())]
    return level, message, values


def summary_line(name: str, stats: dict[str, Any]) -> str:
    """The console script's last line about the bag."""
    return (f'{name}: bag {stats["output"]!r}: {stats["messages_written"]} messages written, '
            f'{stats["messages_dropped"]} dropped, {stats["messages_lost"]} lost'
            + (f', error: {stats["error"]}' if stats['error'] else ''))
