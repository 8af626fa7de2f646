"""Read a recorded run back from a rosbag2 through the msg_defs contract (no rclpy needed).

Every array of a contract topic is deserialized from CDR (rosbags) and validated by
``msg_defs.decode``; a foreign message type or a malformed array is a BagContentError naming the
topic and the message index (or, with ``strict=False``, a counted rejection).

Authenticated runs (msg_defs.auth): the recorder stores the tags as they came. Without a key the
trailer is simply skipped; with ``auth_key`` every contract message is verified (tag, the run's
nonce — adopted from the first valid message — and freshness), messages that fail are left out of
the series and counted in :attr:`RunData.auth` per reason and topic (never an error, even when
``strict``: a bag of an attacked run is expected to hold the attacker's messages).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader, ReaderError

from msg_defs.contract import (DIAGNOSTICS_TOPIC, EVENT_NAMES, GRID_EVENTS, TOPICS,
                               MalformedMessage, TopicSpec, decode)
from msg_defs.auth import AuthenticationError
from tcsc_control.bag.errors import BagContentError, BagReadError
from tcsc_control.bag.writer import typestore

ARRAY_TYPE = 'std_msgs/msg/Float64MultiArray'
DIAGNOSTICS_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'
# The analysis needs the rotor angles and speeds; everything else is optional.
REQUIRED_TOPICS = ('grid/rotor_angles', 'grid/rotor_speeds')


@dataclass
class TopicSeries:
    """All messages of one contract topic: one row per message, in bag order."""

    topic: str              # contract name, e.g. 'grid/rotor_angles'
    bag_topic: str          # name in the bag, e.g. '/grid/rotor_angles'
    labels: list[str]       # labels of the value columns (without t_s, sample)
    item_ids: tuple[int, ...]
    t_s: np.ndarray         # sample time carried in each message (s)
    sample: np.ndarray      # sample index k (int)
    stamp_ns: np.ndarray    # bag (receive) timestamp (ns)
    values: np.ndarray      # (messages, items * width)

    @property
    def count(self) -> int:
        return int(self.t_s.size)

    def missing_samples(self) -> int:
        """Sample indices absent between the first and last one (gaps in k)."""
        if self.sample.size == 0:
            return 0
        unique = np.unique(self.sample)
        return int(unique[-1] - unique[0] + 1 - unique.size)

    def duplicate_samples(self) -> int:
        return int(self.sample.size - np.unique(self.sample).size)


@dataclass(frozen=True)
class Event:
    t_s: float
    sample: int
    name: str
    bus_from: int
    bus_to: int


@dataclass(frozen=True)
class DiagnosticRecord:
    stamp_ns: int
    name: str
    level: int
    message: str
    hardware_id: str
    values: dict[str, str]


@dataclass
class RunData:
    """A run as read from one bag."""

    path: str
    messages: dict[str, int]                       # bag topic -> message count
    types: dict[str, str]                          # bag topic -> message type
    series: dict[str, TopicSeries] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    diagnostics: list[DiagnosticRecord] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)   # malformed, per contract topic
    custom_data: dict[str, str] = field(default_factory=dict)
    start_ns: int = 0
    duration_ns: int = 0
    auth: dict | None = None     # with a key: {'verified', 'nonce', 'rejected': {reason: {topic: n}}}

    def require(self, topic: str) -> TopicSeries:
        try:
            return self.series[topic]
        except KeyError:
            raise BagContentError(f'{self.path}: no messages on {topic!r}; the bag has '
                                  f'{sorted(self.messages) or "no topics"}') from None


def _contract_name(bag_topic: str) -> str | None:
    for name in TOPICS:
        if bag_topic == name or bag_topic.endswith('/' + name):
            return name
    return None


def _open_reader(path: Path) -> Reader:
    if not path.exists():
        raise BagReadError(f'no bag at {str(path)!r}')
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, KeyError, TypeError, ValueError, OSError) as exc:
        hint = ''
        if path.is_dir() and not (path / 'metadata.yaml').exists():
            hint = ' (no metadata.yaml: not a rosbag2 folder, or the recorder was killed)'
        raise BagReadError(f'{str(path)!r} is not a readable rosbag2{hint}; truncated or '
                           f'corrupted storage file? ({exc})') from None
    return reader


def read_run(path: str | os.PathLike, *, strict: bool = True,
             required: tuple[str, ...] = REQUIRED_TOPICS, auth_key: bytes | None = None) -> RunData:
    """Read the bag at ``path`` (rosbag2 folder or .mcap file) into a RunData.

    Raises BagReadError (missing, truncated, corrupted), BagContentError (required topics absent,
    foreign message type on a contract topic, malformed array when ``strict``).
    """
    p = Path(path)
    reader = _open_reader(p)
    try:
        return _read(reader, str(p), strict, required, auth_key)
    finally:
        try:
            reader.close()
        except Exception:  # closing a half-read corrupted file must not mask the real error
            pass


def _read(reader: Reader, name: str, strict: bool, required: tuple[str, ...],
          auth_key: bytes | None = None) -> RunData:
    store = typestore()
    verifier = None
    if auth_key is not None:
        from msg_defs.auth import Verifier
        verifier = Verifier(auth_key)
    conns = reader.connections
    types = {c.topic: c.msgtype for c in conns}
    run = RunData(path=name, messages={c.topic: 0 for c in conns}, types=types)
    try:
        run.custom_data = dict(reader.storage.metadata.custom or {})  # type: ignore[attr-defined]
    except AttributeError:
        pass
    run.start_ns = int(reader.start_time) if reader.message_count else 0
    run.duration_ns = int(reader.duration) if reader.message_count else 0

    contract: dict[str, tuple[str, TopicSpec]] = {}
    for c in conns:
        cname = _contract_name(c.topic)
        if cname is None:
            continue
        if c.msgtype != ARRAY_TYPE:
            raise BagContentError(f'{name}: topic {c.topic!r} has type {c.msgtype!r}, the contract '
                                  f'requires {ARRAY_TYPE}')
        other = [t for t, (n, _) in contract.items() if n == cname and t != c.topic]
        if other:
            raise BagContentError(f'{name}: {cname!r} appears under two names ({other[0]!r}, '
                                  f'{c.topic!r}); analyse one namespace per bag')
        contract[c.topic] = (cname, TOPICS[cname])
    missing = [t for t in required if t not in {n for n, _ in contract.values()}]
    if missing:
        raise BagContentError(f'{name}: the bag has no {missing} topic(s) (required for the '
                              f'analysis); it has {sorted(types) or "no topics"}')

    rows: dict[str, list] = {t: [] for t in contract}
    layout: dict[str, tuple] = {}
    counts = run.messages
    index = {t: 0 for t in types}
    try:
        for conn, stamp, raw in reader.messages():
            topic = conn.topic
            counts[topic] += 1
            i = index[topic]
            index[topic] = i + 1
            entry = contract.get(topic)
            if entry is not None:
                cname, spec = entry
                try:
                    msg = store.deserialize_cdr(raw, conn.msgtype)
                    arr = decode(spec, msg)
                except MalformedMessage as exc:
                    _reject(run, strict, name, cname, i, stamp, str(exc))
                    continue
                except Exception as exc:  # CDR that does not parse as the declared type
                    if strict:
                        raise BagReadError(f'{name}: message #{i} on {cname!r} is corrupted: its '
                                           f'CDR does not decode as {conn.msgtype} ({exc})') \
                            from None
                    _reject(run, strict, name, cname, i, stamp, f'undecodable CDR ({exc})')
                    continue
                if verifier is not None:
                    try:
                        verifier.check(spec, arr, msg.data)
                    except AuthenticationError as exc:
                        per = _auth(run)['rejected'].setdefault(exc.reason, {})
                        per[cname] = per.get(cname, 0) + 1
                        continue
                key = arr.item_ids
                if topic not in layout:
                    layout[topic] = key
                elif layout[topic] != key:
                    _reject(run, strict, name, cname, i, stamp,
                            f'items changed from {layout[topic]} to {key}')
                    continue
                rows[topic].append((arr.t_s, arr.sample, stamp, arr.flat))
                if spec is GRID_EVENTS:
                    for code, bfrom, bto in arr.values:
                        run.events.append(Event(arr.t_s, arr.sample,
                                                EVENT_NAMES.get(int(code), f'code_{int(code)}'),
                                                int(bfrom), int(bto)))
            elif conn.msgtype == DIAGNOSTICS_TYPE and topic.endswith(DIAGNOSTICS_TOPIC):
                try:
                    msg = store.deserialize_cdr(raw, conn.msgtype)
                except Exception as exc:
                    raise BagReadError(f'{name}: /diagnostics message #{i} does not deserialize: '
                                       f'{exc}') from None
                for st in msg.status:
                    run.diagnostics.append(DiagnosticRecord(
                        int(stamp), st.name, int(st.level), st.message, st.hardware_id,
                        {kv.key: kv.value for kv in st.values}))
    except (BagContentError, BagReadError):
        raise
    except Exception as exc:  # truncated chunk, bad CRC, short read, decompression error ...
        raise BagReadError(f'{name}: the bag is truncated or corrupted ({type(exc).__name__}: '
                           f'{exc})') from None

    if verifier is not None:
        _auth(run).update(verified=verifier.verified, nonce=verifier.nonce)
    for topic, (cname, spec) in contract.items():
        r = rows[topic]
        if not r:
            continue
        ids = layout[topic]
        run.series[cname] = TopicSeries(
            topic=cname, bag_topic=topic, labels=spec.labels(ids), item_ids=ids,
            t_s=np.fromiter((x[0] for x in r), float, len(r)),
            sample=np.fromiter((x[1] for x in r), np.int64, len(r)),
            stamp_ns=np.fromiter((x[2] for x in r), np.int64, len(r)),
            values=np.vstack([x[3] for x in r]))
    missing = [t for t in required if t not in run.series]
    if missing:
        raise BagContentError(f'{name}: no valid messages on {missing}')
    return run


def _auth(run: RunData) -> dict:
    if run.auth is None:
        run.auth = {'verified': 0, 'nonce': None, 'rejected': {}}
    return run.auth


def _reject(run: RunData, strict: bool, name: str, topic: str, index: int, stamp: int,
            why: str) -> None:
    if strict:
        raise BagContentError(f'{name}: message #{index} on {topic!r} (bag time '
                              f'{stamp / 1e9:.6f} s) rejected: {why}')
    run.rejected[topic] = run.rejected.get(topic, 0) + 1

