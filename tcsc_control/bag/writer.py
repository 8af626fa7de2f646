"""ROS-free rosbag2 writing: mcap storage, metadata version 9, CDR, offered QoS per topic.

``BagWriter`` wraps ``rosbags.rosbag2.Writer`` with the project's choices (mcap, version 9, message
definitions and type hashes from the ROS 2 Jazzy type store) and a safe overwrite policy.
``ThreadedBagWriter`` moves all storage work to one writer thread fed by a queue, so that the
recorder's subscription callbacks only enqueue bytes (they never wait for the disk).
"""
from __future__ import annotations

import os
import queue
import shutil
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

from tcsc_control.bag.errors import BagExistsError, BagWriteError

BAG_VERSION = 9
_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
# rmw's infinite duration (RMW_DURATION_INFINITE) as rosbag2 writes it: sec, nsec.
_INFINITE_NS = 2**63 - 1


def typestore():
    """The ROS 2 Jazzy type store used for message definitions, hashes and decoding."""
    return _TYPESTORE


def _time(ns: int) -> QosTime:
    ns = int(ns)
    if ns < 0 or ns >= _INFINITE_NS:
        ns = _INFINITE_NS
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def make_qos(*, history: int, depth: int, reliability: int, durability: int,
             deadline_ns: int = _INFINITE_NS, lifespan_ns: int = _INFINITE_NS,
             liveliness: int = 1, liveliness_lease_ns: int = _INFINITE_NS,
             avoid_ros_namespace_conventions: bool = False) -> Qos:
    """A QoS profile in rosbags' form from rmw enum values (the numbering rmw and rclpy share).

    Values outside the enums become UNKNOWN rather than failing: this is a record of what a
    publisher offered, not a profile that is used.
    """
    def enum(cls, value, unknown):
        try:
            return cls(int(value))
        except ValueError:
            return unknown

    return Qos(enum(QosHistory, history, QosHistory.UNKNOWN), int(depth),
               enum(QosReliability, reliability, QosReliability.UNKNOWN),
               enum(QosDurability, durability, QosDurability.UNKNOWN),
               _time(deadline_ns), _time(lifespan_ns),
               enum(QosLiveliness, liveliness, QosLiveliness.UNKNOWN),
               _time(liveliness_lease_ns), bool(avoid_ros_namespace_conventions))


def _looks_like_bag(path: Path) -> bool:
    """True for an empty folder or one holding only rosbag2 files (what overwrite may delete)."""
    entries = list(path.iterdir())
    allowed = ('.mcap', '.db3', '.zstd', '.tmp')
    return all(e.is_file() and (e.name == 'metadata.yaml' or e.name.endswith(allowed))
               for e in entries) and (
        not entries or (path / 'metadata.yaml').exists()
        or any(e.name.endswith(('.mcap', '.db3')) for e in entries))


def prepare_output(path: str | os.PathLike, overwrite: bool) -> Path:
    """Check (and with ``overwrite`` clear) the output bag folder; returns it as a Path.

    Raises BagExistsError when the path exists and ``overwrite`` is false, or when it exists but
    is not a rosbag2 folder (overwrite never deletes anything else).
    """
    out = Path(path)
    if not out.exists() and not out.is_symlink():
        return out
    if not overwrite:
        raise BagExistsError(
            f'output bag {str(out)!r} exists already; choose another output or allow replacing it '
            f'(recorder parameter overwrite:=true)')
    if not out.is_dir() or out.is_symlink() or not _looks_like_bag(out):
        raise BagExistsError(
            f'refusing to overwrite {str(out)!r}: it is not a rosbag2 folder (only a folder with '
            f'metadata.yaml and .mcap/.db3 files, or an empty folder, is replaced)')
    shutil.rmtree(out)
    return out


class BagWriter:
    """A rosbag2 (mcap, version 9, CDR) being written; topics are added on first sight.

    Not thread-safe: use it from one thread (ThreadedBagWriter does).
    """

    def __init__(self, path: str | os.PathLike, *, overwrite: bool = False,
                 custom_data: dict[str, str] | None = None) -> None:
        self.path = prepare_output(path, overwrite)
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        try:
            self._writer.open()
        except WriterError as exc:
            raise BagWriteError(f'cannot create bag {str(self.path)!r}: {exc}') from None
        except OSError as exc:
            raise BagWriteError(f'cannot create bag {str(self.path)!r}: {exc.strerror}') from None
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, str(value))
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.closed = False

    @property
    def topics(self) -> list[str]:
        return list(self._connections)

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = (),
                  type_hash: str | None = None) -> None:
        """Register ``topic`` with its type (``pkg/msg/Name``) and the publishers' offered QoS.

        The message definition comes from the Jazzy type store; ``type_hash`` (RIHS01, as the
        publisher announced it) is checked against the store's. Raises BagWriteError for an
        unknown type, a hash mismatch or a topic registered twice.
        """
        if self.closed:
            raise BagWriteError(f'bag {str(self.path)!r} is closed')
        if topic in self._connections:
            raise BagWriteError(f'topic {topic!r} is already in the bag')
        if msgtype not in _TYPESTORE.types:
            raise BagWriteError(f'{topic!r}: message type {msgtype!r} is not in the ROS 2 Jazzy '
                                f'type store, cannot store its definition')
        msgdef, _ = _TYPESTORE.generate_msgdef(msgtype, ros_version=2)
        rihs01 = _TYPESTORE.hash_rihs01(msgtype)
        if type_hash and type_hash != rihs01:
            raise BagWriteError(f'{topic!r}: publisher type hash {type_hash} differs from the '
                                f'{msgtype} definition known here ({rihs01})')
        try:
            conn = self._writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01,
                                               serialization_format='cdr',
                                               offered_qos_profiles=list(offered_qos))
        except WriterError as exc:
            raise BagWriteError(f'{topic!r}: {exc}') from None
        self._connections[topic] = conn
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized (CDR) message of a registered topic."""
        try:
            conn = self._connections[topic]
        except KeyError:
            raise BagWriteError(f'topic {topic!r} was not added to the bag') from None
        self._writer.write(conn, int(timestamp_ns), data)
        self.counts[topic] += 1

    def set_custom_data(self, key: str, value: str) -> None:
        """Store a key/value pair in metadata.yaml's custom_data (written at close)."""
        self._writer.set_custom_data(key, str(value))

    def close(self) -> None:
        """Write the mcap summary and metadata.yaml; the bag is complete afterwards."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.close()
        except (WriterError, OSError) as exc:
            raise BagWriteError(f'closing bag {str(self.path)!r} failed: {exc}') from None

    def abort(self) -> None:
        """Close the file without summary/metadata (after a storage error)."""
        if not self.closed:
            self.closed = True
            self._writer.abort()


@dataclass
class _AddTopic:
    topic: str
    msgtype: str
    offered_qos: tuple[Qos, ...]
    type_hash: str | None


@dataclass
class WriterStats:
    """Counters of a ThreadedBagWriter (received/dropped by the producer, written by the thread)."""

    received: int = 0
    dropped: int = 0
    written: int = 0
    failed: int = 0
    queue_high_water: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    error: str | None = None


_STOP = object()


class ThreadedBagWriter:
    """A BagWriter driven by its own thread; ``submit`` never blocks.

    ``max_queue`` bounds memory: when that many messages wait, new ones are dropped and counted
    (a lossless run has ``dropped == 0``; the recorder reports the counters as diagnostics).
    """

    def __init__(self, writer: BagWriter, max_queue: int = 500_000) -> None:
        self.writer = writer
        self.max_queue = int(max_queue)
        self.stats = WriterStats()
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name='tcsc_bag_writer', daemon=True)
        self._stopped = False
        self._topic_errors: dict[str, str] = {}

    def start(self) -> None:
        self._thread.start()

    @property
    def queue_length(self) -> int:
        return self._q.qsize()

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = (),
                  type_hash: str | None = None) -> None:
        """Queue the registration of a topic (messages submitted after it are written)."""
        self._q.put(_AddTopic(topic, msgtype, tuple(offered_qos), type_hash))

    def submit(self, topic: str, timestamp_ns: int, data: bytes) -> bool:
        """Hot path: enqueue one message; False (and counted) when the queue is full or closed."""
        stats = self.stats
        if self._stopped:
            stats.dropped += 1
            return False
        n = self._q.qsize()
        if n >= self.max_queue:
            stats.dropped += 1
            return False
        if n >= stats.queue_high_water:
            stats.queue_high_water = n + 1
        stats.received += 1
        self._q.put((topic, timestamp_ns, data))
        return True

    def _run(self) -> None:
        writer, stats, get = self.writer, self.stats, self._q.get
        per_topic = stats.per_topic
        while True:
            item = get()
            if item is _STOP:
                break
            if type(item) is tuple:
                if stats.error is not None or item[0] in self._topic_errors:
                    stats.failed += 1
                    continue
                try:
                    writer.write(*item)
                except Exception as exc:  # storage failure: stop writing, keep counting
                    stats.error = f'write failed: {exc}'
                    stats.failed += 1
                    continue
                stats.written += 1
                per_topic[item[0]] = per_topic.get(item[0], 0) + 1
            else:
                try:
                    writer.add_topic(item.topic, item.msgtype, item.offered_qos, item.type_hash)
                    per_topic.setdefault(item.topic, 0)
                except Exception as exc:
                    self._topic_errors[item.topic] = str(exc)
        self._finish()

    def _finish(self) -> None:
        stats = self.stats
        try:
            for key, value in (('tcsc_wac.messages_received', stats.received),
                               ('tcsc_wac.messages_written', stats.written),
                               ('tcsc_wac.messages_dropped', stats.dropped + stats.failed)):
                self.writer.set_custom_data(key, str(value))
            if stats.error is None:
                self.writer.close()
            else:
                self.writer.abort()
        except Exception as exc:
            stats.error = stats.error or f'close failed: {exc}'

    @property
    def topic_errors(self) -> dict[str, str]:
        return dict(self._topic_errors)

    def stop(self, timeout_s: float = 30.0) -> WriterStats:
        """Write everything queued, close the bag and return the final counters (idempotent)."""
        if not self._stopped:
            self._stopped = True
            if self._thread.is_alive():
                self._q.put(_STOP)
            elif not self._thread.ident:  # never started: close here
                self._thread = threading.Thread(target=self._run, daemon=True)
                self._q.put(_STOP)
                self._thread.start()
        deadline = time.monotonic() + timeout_s
        self._thread.join(max(0.0, deadline - time.monotonic()))
        if self._thread.is_alive():
            self.stats.error = self.stats.error or f'writer did not finish within {timeout_s} s'
        return self.stats
