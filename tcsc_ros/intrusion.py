"""Know who is talking: the publishers of every consumed topic against an allow-list (no rclpy).

A node feeds :class:`PublisherWatch` with what ``Node.get_publishers_info_by_topic`` returns for
each topic it consumes, as ``(node name, namespace, gid)`` tuples; the watch answers with
:class:`Alarm` objects the node turns into a ``grid/events`` event, an ERROR on ``/diagnostics``,
a counter and a log line. Classification of a publisher (one DDS writer, identified by its GID):

* the node itself: always fine;
* a node on the allow-list: fine, but at most ``max_per_node`` publishers per topic under one
  node name (a second writer under a listed name is an ``impostor``: a foreign process that took
  the name; the first GID seen is trusted while it lives);
* a node name the graph does not know yet (``_NODE_NAME_UNKNOWN_``: discovery has matched the
  writer but not yet received its node's name): ``unidentified``. It counts as suspicious at
  once (the policy applies) and raises the alarm when it stays unknown for ``grace_s``, or as
  soon as its name turns out not to be listed. A writer already trusted under a listed name stays
  trusted when its name turns unknown: that is its node shutting down (the graph drops the node's
  name before its writers), and a GID is one writer;
* any other node: ``intrusion``, an alarm at once.

A publisher that disappears after an alarm gives an ``cleared`` alarm. :attr:`suspicious` is
True while any non-trusted publisher is present on any watched topic.

Allow-list entries: ``name`` (that node name in any namespace), ``/ns/name`` (exactly), ``*``
(everything: the watch is off).

:class:`ResponsePolicy` decides what a node does while it is threatened (``on_intrusion``):
``alarm`` (only alarm), ``nominal`` (default: nominal compensation, u = 0) or ``hold`` (keep the
last command from before the threat). With authenticated messages an unlisted publisher cannot
get a message accepted, so only a conflict (two different valid messages for one sample: the key
has leaked) engages the policy; without authentication an unlisted publisher does too.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

POLICIES = ('alarm', 'nominal', 'hold')
UNKNOWN_NAME = '_NODE_NAME_UNKNOWN_'
UNKNOWN_NAMESPACE = '_NODE_NAMESPACE_UNKNOWN_'
KINDS = ('intrusion', 'impostor', 'unidentified', 'cleared')


def format_gid(gid: Iterable[int] | bytes | str) -> str:
    """A GID as dotted hex (``01.0f.3a...``), as ``ros2 topic info -v`` prints it."""
    if isinstance(gid, str):
        return gid
    return '.'.join(f'{int(b):02x}' for b in gid)


def _fqn(namespace: str, name: str) -> str:
    ns = namespace.rstrip('/')
    return f'{ns}/{name}' if ns.startswith('/') else f'/{ns}/{name}'.replace('//', '/')


@dataclass(frozen=True)
class Endpoint:
    node: str
    namespace: str
    gid: str

    @property
    def fqn(self) -> str:
        return _fqn(self.namespace, self.node)

    @property
    def identified(self) -> bool:
        return self.node != UNKNOWN_NAME and self.namespace != UNKNOWN_NAMESPACE


@dataclass(frozen=True)
class Alarm:
    """One finding of the watch: ``kind`` in :data:`KINDS`, the topic and the publisher."""

    kind: str
    topic: str
    endpoint: Endpoint
    wall_time: float

    @property
    def text(self) -> str:
        e = self.endpoint
        what = {'intrusion': 'is not on the allow-list',
                'impostor': 'uses the name of a listed node that already publishes here (impostor)',
                'unidentified': 'did not identify its node',
                'cleared': 'is gone'}[self.kind]
        return (f'{"INTRUSION" if self.kind != "cleared" else "intruder gone"} on {self.topic}: publisher of '
                f'node {e.node!r} namespace {e.namespace!r} gid {e.gid} {what}')


class AllowList:
    """Node names allowed to publish (see the module doc for the entry syntax)."""

    def __init__(self, entries: Sequence[str]) -> None:
        self.entries = tuple(e.strip() for e in entries if e and e.strip())
        self.everything = '*' in self.entries
        self._names = {e for e in self.entries if not e.startswith('/') and e != '*'}
        self._fqns = {e.rstrip('/') for e in self.entries if e.startswith('/')}

    def allows(self, node: str, namespace: str) -> bool:
        return self.everything or node in self._names or _fqn(namespace, node) in self._fqns


class PublisherWatch:
    """The allow-list check of the publishers of the watched topics (see the module doc)."""

    def __init__(self, allowed: Sequence[str], own_node: tuple[str, str] = ('', ''), *,
                 grace_s: float = 0.5, max_per_node: int = 1,
                 clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time) -> None:
        self.allow = AllowList(allowed)
        self.own_fqn = _fqn(own_node[1], own_node[0]) if own_node[0] else None
        self.grace_s = float(grace_s)
        self.max_per_node = int(max_per_node)
        self._clock = clock
        self._wall = wall_clock
        self._first_seen: dict[tuple[str, str], float] = {}      # (topic, gid) -> time first seen
        self._trusted: dict[tuple[str, str], list[str]] = {}     # (topic, node fqn) -> gids, oldest first
        self._flagged: dict[tuple[str, str], Alarm] = {}         # (topic, gid) -> the alarm raised
        self._suspects: dict[str, set[str]] = {}                  # topic -> gids not trusted now
        self.intrusions = 0          # alarms raised (one per offending publisher)
        self.first_alarm_wall_time: float | None = None
        self.last_alarm: Alarm | None = None

    @property
    def enabled(self) -> bool:
        return not self.allow.everything

    @property
    def suspicious(self) -> bool:
        return any(self._suspects.values())

    def offenders(self, topic: str | None = None) -> int:
        """Non-trusted publishers present now (on ``topic``, or on every watched topic)."""
        if topic is not None:
            return len(self._suspects.get(topic, ()))
        return sum(len(s) for s in self._suspects.values())

    def update(self, topic: str, publishers: Iterable[tuple[str, str, object]]) -> list[Alarm]:
        """The current publishers of ``topic`` as (node name, namespace, gid); returns new alarms."""
        now = self._clock()
        eps = [Endpoint(str(n), str(ns), format_gid(g)) for n, ns, g in publishers]
        present = {e.gid for e in eps}
        alarms: list[Alarm] = []
        # forget what left
        for (t, gid) in [key for key in self._first_seen if key[0] == topic and key[1] not in present]:
            del self._first_seen[(t, gid)]
            old = self._flagged.pop((t, gid), None)
            if old is not None:
                alarms.append(Alarm('cleared', topic, old.endpoint, self._wall()))
        for key in [k for k in self._trusted if k[0] == topic]:
            self._trusted[key] = [g for g in self._trusted[key] if g in present]
            if not self._trusted[key]:
                del self._trusted[key]
        suspects: set[str] = set()
        if not self.enabled:
            self._suspects[topic] = suspects
            return alarms
        for e in eps:
            self._first_seen.setdefault((topic, e.gid), now)
            if e.identified and e.fqn == self.own_fqn:
                continue
            kind = None
            if not e.identified:
                if any(e.gid in gids for (t, _), gids in self._trusted.items() if t == topic):
                    continue    # a trusted writer whose node is shutting down (name gone first)
                suspects.add(e.gid)
                if now - self._first_seen[(topic, e.gid)] >= self.grace_s:
                    kind = 'unidentified'
            elif not self.allow.allows(e.node, e.namespace):
                kind = 'intrusion'
            else:
                gids = self._trusted.setdefault((topic, e.fqn), [])
                if e.gid not in gids:
                    gids.append(e.gid)
                if gids.index(e.gid) >= self.max_per_node:
                    kind = 'impostor'
                else:
                    # trusted; an earlier 'unidentified' alarm of this gid is resolved
                    self._flagged.pop((topic, e.gid), None)
            if kind is not None:
                suspects.add(e.gid)
                previous = self._flagged.get((topic, e.gid))
                if previous is None or (previous.kind == 'unidentified' and kind != 'unidentified'):
                    alarm = Alarm(kind, topic, e, self._wall())
                    self._flagged[(topic, e.gid)] = alarm
                    if previous is None:
                        self.intrusions += 1
                    if self.first_alarm_wall_time is None:
                        self.first_alarm_wall_time = alarm.wall_time
                    self.last_alarm = alarm
                    alarms.append(alarm)
        self._suspects[topic] = suspects
        return alarms

    def counters(self) -> dict[str, object]:
        return {'intrusions': self.intrusions, 'intruders_present': self.offenders(),
                'intrusion_active': self.suspicious,
                'first_alarm_wall_time': self.first_alarm_wall_time,
                'last_alarm': self.last_alarm.text if self.last_alarm else ''}


class ResponsePolicy:
    """Whether a node overrides its output (``on_intrusion``) given the current threats."""

    def __init__(self, policy: str = 'nominal', authenticated: bool = False) -> None:
        if policy not in POLICIES:
            raise ValueError(f'on_intrusion must be one of {POLICIES}, got {policy!r}')
        self.policy = policy
        self.authenticated = bool(authenticated)

    def engaged(self, unlisted_publisher: bool, conflict: bool) -> bool:
        if self.policy == 'alarm':
            return False
        return conflict or (unlisted_publisher and not self.authenticated)
