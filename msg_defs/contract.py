"""The wire contract: topic names, self-describing array layouts, encode/decode with validation.

Every measurement and command travels as ``std_msgs/Float64MultiArray`` with one layout dimension:

    data          = [t_s, sample, x_1, ..., x_n]
    layout.dim[0] = MultiArrayDimension(label="t_s,sample,<label x_1>,...,<label x_n>",
                                        size=n + 2, stride=n + 2)
    layout.data_offset = 0

``t_s`` is the simulation time (s) of the sample the message belongs to, ``sample`` its index k
(an integer stored as a double). A command repeats the ``t_s``/``sample`` of the measurement it
answers. The comma-separated label names every element in order, with its unit, so that a bag can
be read without this code. Machine and TCSC numbers in labels are 1-based, as in the case file.
"""
from __future__ import annotations

import math
import re
import struct
from array import array
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Sequence

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

HEADER_LABELS = ('t_s', 'sample')
LABEL_SEPARATOR = ','


class MalformedMessage(ValueError):
    """A message does not follow the layout of its topic (size, labels, non-finite values)."""


@dataclass(frozen=True)
class TopicSpec:
    """One topic of the contract.

    ``item_labels`` are the label templates of one item (machine or TCSC); ``{i}`` is the item's
    1-based number. A message carries any number (>= 1) of items, in increasing item order.
    """

    name: str
    kind: str
    item_labels: tuple[str, ...]
    description: str
    #: Label templates (``{i}`` item, ``{c}`` channel) of the channels an item may carry after its
    #: fixed labels (zero or more per item, e.g. the metered currents of a PMU); () = none.
    channel_labels: tuple[str, ...] = ()

    @property
    def width(self) -> int:
        """Elements of an item's fixed part (``item_labels``)."""
        return len(self.item_labels)

    def labels(self, item_ids: Sequence[int]) -> list[str]:
        """Labels of the fixed parts of ``item_ids`` (an item's channels are not included)."""
        return [t.format(i=i) for i in item_ids for t in self.item_labels]

    def channel_label_list(self, item: int, channels: Sequence[str]) -> list[str]:
        return [t.format(i=item, c=c) for c in channels for t in self.channel_labels]


ROTOR_ANGLES = TopicSpec(
    'grid/rotor_angles', 'rotor_angles', ('delta_{i}_rad',),
    'Rotor angle of each participating machine i relative to the reference machine (rad).')
ROTOR_SPEEDS = TopicSpec(
    'grid/rotor_speeds', 'rotor_speeds', ('omega_{i}_pu',),
    'Rotor speed of every machine i, reference included (p.u., 1.0 = synchronous).')
TCSC_PHASORS = TopicSpec(
    'grid/tcsc_phasors', 'tcsc_phasors',
    ('tcsc{i}_v_from_pu', 'tcsc{i}_theta_from_rad', 'tcsc{i}_v_to_pu', 'tcsc{i}_theta_to_rad'),
    'Voltage magnitude (p.u.) and angle (rad, relative to the reference machine) of both buses of '
    'TCSC i, "from" and "to" as the TCSC\'s line is given in the case.')
SUSCEPTANCE_CMD = TopicSpec(
    'tcsc/susceptance_cmd', 'susceptance_cmd', ('u_{i}_pu',),
    'Incremental series susceptance command of TCSC i (p.u.); 0 = nominal compensation.')
ARMATURE_CURRENTS = TopicSpec(
    'grid/armature_currents', 'armature_currents', ('it_{i}_pu',),
    'Armature current magnitude of every machine i (p.u.), published only by plants with stator '
    'models (the detailed machine); the Chapter 5 current-feedback controller uses it.')
PMU_FRAMES = TopicSpec(
    'grid/pmu_frames', 'pmu_frames',
    ('pmu{i}_v_pu', 'pmu{i}_v_angle_rad', 'pmu{i}_freq_hz', 'pmu{i}_rocof_hz_s', 'pmu{i}_stat'),
    'Synchrophasor data (IEEE C37.118.1) of the PMU at bus i at the measurement instant t_s: voltage '
    'magnitude (p.u.), voltage angle against the synchronously rotating reference (rad, NOT relative '
    'to a machine), frequency (Hz), ROCOF (Hz/s), STAT (bit 15 data invalid, bit 13 not in sync; 0 = '
    'valid and in sync), then per metered current channel c (gen<g>: machine g\'s current into the '
    'bus; line<a>_<b>_<ckt>: the current leaving bus i into circuit a-b:ckt) magnitude (p.u.) and '
    'angle (rad, same reference).',
    ('pmu{i}_{c}_i_pu', 'pmu{i}_{c}_i_angle_rad'))
GRID_EVENTS = TopicSpec(
    'grid/events', 'events', ('event{i}_code', 'event{i}_bus_from', 'event{i}_bus_to'),
    'A discrete event of the scenario: code (see EVENT_CODES) and the bus or line it concerns '
    '(0 when not applicable). Usually one event (item 1) per message.')

TOPICS: dict[str, TopicSpec] = {s.name: s for s in
                                (ROTOR_ANGLES, ROTOR_SPEEDS, TCSC_PHASORS, ARMATURE_CURRENTS,
                                 SUSCEPTANCE_CMD, GRID_EVENTS, PMU_FRAMES)}

CLOCK_TOPIC = '/clock'
DIAGNOSTICS_TOPIC = '/diagnostics'

EVENT_CODES: dict[str, int] = {
    'fault_applied': 1,
    'fault_cleared': 2,
    'line_tripped': 3,
    'lost_synchronism': 4,
    'scenario_end': 5,
    'watchdog_nominal': 6,
    # Security alarms (issue 17). bus_from carries the contract topic number (TOPIC_NUMBERS) the
    # alarm concerns, bus_to the number of offending publishers (0 when not applicable). Readers
    # that predate these codes see an unknown code (``code_7``...) and keep working.
    'intrusion_alarm': 7,
    'command_conflict': 8,
    'intrusion_cleared': 9,
    'measurement_conflict': 10,
}
EVENT_NAMES: dict[int, str] = {v: k for k, v in EVENT_CODES.items()}
#: Numbers of the contract topics (the ``bus_from`` of a security event).
TOPIC_NUMBERS: dict[str, int] = {'grid/rotor_angles': 1, 'grid/rotor_speeds': 2, 'grid/tcsc_phasors': 3,
                                 'grid/armature_currents': 4, 'tcsc/susceptance_cmd': 5, 'grid/events': 6,
                                 'grid/pmu_frames': 7}

#: PMU STAT bits (C37.118.2): bit 15 data invalid, bit 13 PMU not in sync; the rest are carried as sent.
PMU_STAT_INVALID = 1 << 15
PMU_STAT_UNSYNC = 1 << 13
PMU_STAT_MAX = 0xFFFF
_CHANNEL = re.compile(r'^(gen[1-9][0-9]*|line[1-9][0-9]*_[1-9][0-9]*_[A-Za-z0-9]+)$')


def pmu_channel_name(kind: str, key: Sequence[Any]) -> str:
    """The label name of a metered current: ('generator', (g,)) -> 'gen<g>', ('branch', (a, b, ckt))
    -> 'line<a>_<b>_<ckt>' (a < b as the circuit key has them). MalformedMessage if it cannot be
    written as a label (circuit ids must be alphanumeric)."""
    try:
        return _channel_name(kind, tuple(key))
    except TypeError:   # an unhashable key: no cache
        return _channel_name.__wrapped__(kind, tuple(key))


@lru_cache(maxsize=1024)
def _channel_name(kind: str, key: tuple) -> str:
    if kind == 'generator':
        name = f'gen{int(key[0])}'
    elif kind == 'branch':
        a, b, c = key
        name = f'line{int(a)}_{int(b)}_{c}'
    else:
        raise MalformedMessage(f'unknown current kind {kind!r}')
    if not _CHANNEL.match(name):
        raise MalformedMessage(f'current {kind} {tuple(key)} cannot be labelled ({name!r})')
    return name


def parse_pmu_channel(name: str) -> tuple[str, tuple]:
    """Inverse of :func:`pmu_channel_name`: ('generator', (g,)) or ('branch', (a, b, ckt))."""
    if not _CHANNEL.match(name):
        raise MalformedMessage(f'{name!r} is not a PMU current channel')
    if name.startswith('gen'):
        return 'generator', (int(name[3:]),)
    a, b, c = name[4:].split('_', 2)
    return 'branch', (int(a), int(b), c)

# Authentication trailer (msg_defs.auth): labelled trailing elements of the same one-dimensional
# layout, after the items. ``auth_nonce`` is the per-run nonce (an integer < 2**53), ``auth_hmac1``
# .. ``auth_hmac8`` the HMAC-SHA256 tag as eight big-endian 32-bit words (integers < 2**32).
AUTH_LABELS: tuple[str, ...] = ('auth_nonce',) + tuple(f'auth_hmac{j}' for j in range(1, 9))
AUTH_SUFFIX = LABEL_SEPARATOR + LABEL_SEPARATOR.join(AUTH_LABELS)
AUTH_WIDTH = len(AUTH_LABELS)
NONCE_LIMIT = 2 ** 53
_WORDS = struct.Struct('>8I')


@dataclass(frozen=True)
class AuthTrailer:
    """The authentication elements of a tagged message (not verified by ``decode``)."""

    nonce: int
    tag: bytes          # 32 bytes, HMAC-SHA256
    body_label: str     # the layout label without the trailer (covered by the tag)
    body_size: int      # data elements before the trailer (t_s, sample, values)


@dataclass(frozen=True)
class LabelledArray:
    """A decoded message: sample time and index, item numbers and values (items × width).

    ``auth`` is the message's authentication trailer when it carries one (msg_defs.auth checks it).
    """

    topic: str
    t_s: float
    sample: int
    item_ids: tuple[int, ...]
    values: np.ndarray
    auth: AuthTrailer | None = None
    #: Per item, its channels (name, value per ``channel_labels``...) — topics with channels only
    #: (grid/pmu_frames: (channel, magnitude, angle)); ``values`` / ``flat`` hold the fixed parts.
    channels: tuple[tuple[tuple[Any, ...], ...], ...] = ()

    @property
    def flat(self) -> np.ndarray:
        """The fixed parts of every item (``spec.labels(item_ids)`` name them)."""
        return self.values.reshape(-1)


_ENCODED_LABELS: dict[tuple[str, tuple[int, ...]], str] = {}
# Label strings already validated by decode -> item ids (a hot-path cache; bounded).
_DECODED_LABELS: dict[tuple[str, str], tuple[int, ...]] = {}


def encode(spec: TopicSpec, t_s: float, sample: int, values: Sequence[float] | np.ndarray,
           item_ids: Sequence[int] | None = None, auth: Any = None,
           channels: Sequence[Sequence[Sequence[Any]]] | None = None) -> Float64MultiArray:
    """Build the message of ``spec`` for sample ``sample`` at time ``t_s``.

    ``values`` has ``len(item_ids) * spec.width`` elements (flat, item-major) or shape (items, width).
    Default item ids are 1..items. Raises MalformedMessage for wrong sizes or non-finite values:
    a node never publishes what its peers would reject. ``auth`` (a msg_defs.auth.Tagger) appends
    the authentication trailer. ``channels`` (topics with ``channel_labels`` only): per item a
    sequence of (channel name, value, ...) written after the item's fixed part.
    """
    label, data = _body(spec, t_s, sample, values, item_ids, channels, auth)
    n = len(data)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=n, stride=n)]
    msg.layout.data_offset = 0
    msg.data = array('d', data)
    return msg


def encode_serialized(spec: TopicSpec, t_s: float, sample: int, values: Sequence[float] | np.ndarray,
                      item_ids: Sequence[int] | None = None, auth: Any = None,
                      channels: Sequence[Sequence[Sequence[Any]]] | None = None) -> bytes:
    """``encode``'s message serialized as on the wire (CDR, little endian; what
    ``rclpy.serialization.serialize_message`` gives): for ``Publisher.publish``, which then skips
    building and converting the Python message (the nodes' hot path, issue 21). Same checks."""
    label, data = _body(spec, t_s, sample, values, item_ids, channels, auth)
    return _cdr_prefix(label, len(data)) + struct.pack(f'<{len(data)}d', *data)


@lru_cache(maxsize=1024)
def _cdr_prefix(label: str, n: int) -> bytes:
    """CDR (XCDR1, little endian) of a one-dimension Float64MultiArray up to its first double:
    encapsulation header; layout.dim (sequence of 1: label string with its NUL, size, stride);
    layout.data_offset = 0; the data sequence's length, then padding to 8 bytes (alignment counts
    from the end of the 4-byte encapsulation header)."""
    text = label.encode('utf-8') + b'\0'
    body = struct.pack('<II', 1, len(text)) + text
    body += b'\0' * (-len(body) % 4)
    body += struct.pack('<IIII', n, n, 0, n)
    body += b'\0' * (-len(body) % 8)
    return b'\0\1\0\0' + body


def _body(spec: TopicSpec, t_s: float, sample: int, values, item_ids, channels,
          auth: Any) -> tuple[str, list[float]]:
    """The layout label and the data of a message (encode's checks; the trailer when ``auth``).

    Hot path (every sample of every topic, issue 21): one numpy conversion, the finiteness check
    on the Python floats the message needs anyway, and the layout label from a cache.
    """
    flat = np.asarray(values, dtype=float).reshape(-1)
    size = flat.size
    if size == 0 or size % spec.width:
        raise MalformedMessage(
            f'{spec.name}: {size} values is not a positive multiple of {spec.width} per item')
    n_items = size // spec.width
    ids = tuple(range(1, n_items + 1)) if item_ids is None else tuple([int(i) for i in item_ids])
    if len(ids) != n_items:
        raise MalformedMessage(f'{spec.name}: {len(ids)} item ids for {n_items} items')
    body = flat.tolist()
    if not (math.isfinite(t_s) and _all_finite(body)):
        raise MalformedMessage(f'{spec.name}: refusing to encode non-finite values')
    if spec.channel_labels or channels is not None:
        label, data = _channelled_body(spec, float(t_s), sample, flat, ids, channels)
    else:
        key = (spec.name, ids)
        label = _ENCODED_LABELS.get(key)
        if label is None:
            label = LABEL_SEPARATOR.join(list(HEADER_LABELS) + spec.labels(ids))
            if len(_ENCODED_LABELS) < 1024:
                _ENCODED_LABELS[key] = label
        data = [float(t_s), float(sample)]
        data += body
    if auth is not None:  # msg_defs.auth.Tagger: the trailer goes in before the message is built
        data += auth.trailer(spec.name, label, data)
        label = label + AUTH_SUFFIX
    return label, data


def _all_finite(values: list[float]) -> bool:
    """All elements finite (plain Python: numpy's per-call cost dominates short messages)."""
    return all(map(math.isfinite, values)) if len(values) < 256 else bool(np.all(np.isfinite(values)))


#: Layout labels of channelled messages already built (and checked) by encode, keyed by the
#: topic, the item numbers and each item's channel names (a hot-path cache; bounded).
_CHANNELLED_LABELS: dict[tuple[str, tuple[int, ...], tuple[tuple[str, ...], ...]], str] = {}


def _channelled_body(spec: TopicSpec, t_s: float, sample: int, flat: np.ndarray, ids: Sequence[int],
                     channels) -> tuple[str, list[float]]:
    """Label and data of a message of a topic with channels (encode's checks included)."""
    if not spec.channel_labels:
        raise MalformedMessage(f'{spec.name}: this topic has no channels')
    w, cw = spec.width, len(spec.channel_labels)
    chans = [()] * len(ids) if channels is None else [tuple(c) for c in channels]
    if len(chans) != len(ids):
        raise MalformedMessage(f'{spec.name}: channels for {len(chans)} items, {len(ids)} items')
    key = (spec.name, tuple(ids), tuple(tuple(str(ch[0]) for ch in row) for row in chans))
    label = _CHANNELLED_LABELS.get(key)
    if label is None:   # first message of this layout: every check, in order, and the label
        label, data = _channelled_body_checked(spec, t_s, sample, flat, list(ids), chans)
        if len(_CHANNELLED_LABELS) < 1024:
            _CHANNELLED_LABELS[key] = label
        return label, data
    # a known layout: ids and channel names were valid; the counts and the values are checked
    head = flat.reshape(len(ids), w)
    data = [t_s, float(sample)]
    decoded = []
    for j, head_row in enumerate(head.tolist()):
        data += head_row
        row = []
        for ch in chans[j]:
            vals = [float(v) for v in ch[1:]]
            if len(vals) != cw:
                raise MalformedMessage(f'{spec.name}: channel {str(ch[0])!r} needs {cw} values, got {len(vals)}')
            if not _all_finite(vals):
                raise MalformedMessage(f'{spec.name}: refusing to encode non-finite values')
            data += vals
            row.append((str(ch[0]), *vals))
        decoded.append(tuple(row))
    _check_values(spec, head, tuple(decoded))
    return label, data


def _channelled_body_checked(spec: TopicSpec, t_s: float, sample: int, flat: np.ndarray, ids: list[int],
                             chans: list[tuple]) -> tuple[str, list[float]]:
    w, cw = spec.width, len(spec.channel_labels)
    if any(b <= a for a, b in zip(ids, ids[1:])) or min(ids) < 1:
        raise MalformedMessage(f'{spec.name}: item numbers must be >= 1 and increase, got {ids}')
    labels = list(HEADER_LABELS)
    data = [t_s, float(sample)]
    head = flat.reshape(len(ids), w)
    decoded = []
    for j, i in enumerate(ids):
        labels += spec.labels([i])
        data += head[j].tolist()
        seen = []
        row = []
        for ch in chans[j]:
            name, vals = str(ch[0]), [float(v) for v in ch[1:]]
            if len(vals) != cw:
                raise MalformedMessage(f'{spec.name}: channel {name!r} needs {cw} values, got {len(vals)}')
            if not _CHANNEL.match(name) or name in seen:
                raise MalformedMessage(f'{spec.name}: item {i}: channel name {name!r} invalid or repeated')
            if not all(math.isfinite(v) for v in vals):
                raise MalformedMessage(f'{spec.name}: refusing to encode non-finite values')
            seen.append(name)
            labels += spec.channel_label_list(i, [name])
            data += vals
            row.append((name, *vals))
        decoded.append(tuple(row))
    _check_values(spec, head, tuple(decoded))
    return LABEL_SEPARATOR.join(labels), data


def encode_pmu_frames(t_s: float, sample: int, blocks: Sequence[tuple[int, Sequence[float], Sequence]],
                      auth: Any = None) -> Float64MultiArray:
    """The ``grid/pmu_frames`` message of the PMU ``blocks`` (in any order; sorted by bus here):
    (bus, [V, angle, f, ROCOF, STAT], [(kind, key, magnitude, angle), ...]) with kind 'generator'
    (key (g,)) or 'branch' (key (min bus, max bus, ckt))."""
    rows = sorted(blocks, key=lambda b: int(b[0]))
    return encode(PMU_FRAMES, t_s, sample, [float(x) for b in rows for x in b[1]], [int(b[0]) for b in rows],
                  auth=auth, channels=[[(pmu_channel_name(kind, key), m, a) for kind, key, m, a in b[2]]
                                       for b in rows])


def pmu_blocks(arr: LabelledArray) -> list[tuple[int, list[float], list[tuple[str, tuple, float, float]]]]:
    """The blocks of a decoded ``grid/pmu_frames`` message (the inverse of ``encode_pmu_frames``)."""
    return [(bus, head.tolist(), [(*parse_pmu_channel(name), m, a) for name, m, a in chans])
            for bus, head, chans in zip(arr.item_ids, arr.values, arr.channels)]


def _check_pmu_values(spec: TopicSpec, head: np.ndarray, channels) -> None:
    lim = math.pi + 1e-9
    for row, chans in zip(head, channels):
        v, ang, f, _, stat = row.tolist()
        if v < 0 or abs(ang) > lim or f <= 0:
            raise MalformedMessage(f'{spec.name}: need |V| >= 0, |angle| <= pi and f > 0, got '
                                   f'{v}, {ang}, {f}')
        if not (0 <= stat <= PMU_STAT_MAX and stat == math.floor(stat)):
            raise MalformedMessage(f'{spec.name}: STAT must be an integer in [0, 65535], got {stat}')
        for name, mag, a in chans:
            if mag < 0 or abs(a) > lim:
                raise MalformedMessage(f'{spec.name}: current {name}: need magnitude >= 0 and '
                                       f'|angle| <= pi, got {mag}, {a}')


_VALUE_CHECKS = {'pmu_frames': _check_pmu_values}


def _check_values(spec: TopicSpec, head: np.ndarray, channels) -> None:
    check = _VALUE_CHECKS.get(spec.kind)
    if check is not None:
        check(spec, head, channels)


@dataclass(frozen=True)
class _ChannelLayout:
    ids: tuple[int, ...]
    n: int                  # data elements the label names
    head_idx: np.ndarray
    channels: tuple[tuple[tuple[str, tuple[int, ...]], ...], ...]   # per item: (name, positions)


_CHANNEL_LAYOUTS: dict[tuple[str, str], _ChannelLayout] = {}


def _parse_channelled(spec: TopicSpec, label: str, n: int, expected_items: int | None) -> _ChannelLayout:
    labels = label.split(LABEL_SEPARATOR)
    if len(labels) != n:
        raise MalformedMessage(f'{spec.name}: {len(labels)} labels for {n} data elements')
    if tuple(labels[:2]) != HEADER_LABELS:
        raise MalformedMessage(f'{spec.name}: header labels must be {HEADER_LABELS}, got {tuple(labels[:2])}')
    w, cw = spec.width, len(spec.channel_labels)
    pattern = _PATTERNS.get(spec.name) or _item_pattern(spec)
    c0 = spec.channel_labels[0]
    pos = 2
    ids: list[int] = []
    head_idx: list[int] = []
    chans: list[tuple] = []
    while pos < n:
        m = pattern.match(labels[pos])
        if not m:
            raise MalformedMessage(f'{spec.name}: label {labels[pos]!r} does not match {spec.item_labels[0]!r}')
        item = int(m.group(1))
        if labels[pos:pos + w] != spec.labels([item]):
            raise MalformedMessage(f'{spec.name}: labels of item {item} must be {spec.labels([item])}')
        if ids and item <= ids[-1]:
            raise MalformedMessage(f'{spec.name}: item numbers must increase, got {ids[-1]} then {item}')
        ids.append(item)
        head_idx.extend(range(pos, pos + w))
        pos += w
        prefix, suffix = c0.split('{c}')
        prefix = prefix.format(i=item)
        suffix = suffix.format(i=item)
        row: list[tuple[str, tuple[int, ...]]] = []
        while pos < n and labels[pos].startswith(prefix) and labels[pos].endswith(suffix) \
                and len(labels[pos]) > len(prefix) + len(suffix):
            name = labels[pos][len(prefix):len(labels[pos]) - len(suffix)]
            if not _CHANNEL.match(name) or any(name == r[0] for r in row):
                raise MalformedMessage(f'{spec.name}: item {item}: channel {name!r} invalid or repeated')
            if labels[pos:pos + cw] != spec.channel_label_list(item, [name]):
                raise MalformedMessage(f'{spec.name}: labels of channel {name} of item {item} must be '
                                       f'{spec.channel_label_list(item, [name])}')
            row.append((name, tuple(range(pos, pos + cw))))
            pos += cw
        chans.append(tuple(row))
    if not ids:
        raise MalformedMessage(f'{spec.name}: no items')
    if expected_items is not None and len(ids) != expected_items:
        raise MalformedMessage(f'{spec.name}: expected {expected_items} items, got {len(ids)}')
    return _ChannelLayout(tuple(ids), n, np.array(head_idx, int), tuple(chans))


def _decode_channelled(spec: TopicSpec, dim, data, n: int, label: str, tagged: bool,
                       expected_items: int | None, expected_ids) -> LabelledArray:
    lay = _CHANNEL_LAYOUTS.get((spec.name, label))
    if lay is None or lay.n != n:
        lay = _parse_channelled(spec, label, n, expected_items)
        if len(_CHANNEL_LAYOUTS) < 1024:
            _CHANNEL_LAYOUTS[(spec.name, label)] = lay
    elif expected_items is not None and len(lay.ids) != expected_items:
        raise MalformedMessage(f'{spec.name}: expected {expected_items} items, got {len(lay.ids)}')
    if expected_ids is not None and lay.ids != tuple(expected_ids):
        raise MalformedMessage(f'{spec.name}: items {lay.ids} are not the expected {tuple(expected_ids)}')
    full = np.asarray(data, dtype=float)
    if not (_all_finite(data) if type(data) is array else np.all(np.isfinite(full))):
        labels = dim.label.split(LABEL_SEPARATOR)
        bad = [labels[i] for i in np.flatnonzero(~np.isfinite(full))[:3]]
        raise MalformedMessage(f'{spec.name}: non-finite value(s) in {bad}')
    sample = full[1]
    if sample < 0 or sample != math.floor(sample):
        raise MalformedMessage(f'{spec.name}: sample index must be a non-negative integer, got {sample}')
    head = full[lay.head_idx].reshape(len(lay.ids), spec.width)
    vals = full.tolist()
    chans = tuple(tuple((name, *[vals[p] for p in pos]) for name, pos in row) for row in lay.channels)
    _check_values(spec, head, chans)
    trailer = _trailer(spec, label, data[n:], n) if tagged else None
    return LabelledArray(spec.name, float(full[0]), int(sample), lay.ids, head, trailer, chans)


def _item_pattern(spec: TopicSpec) -> re.Pattern[str]:
    return re.compile('^' + re.escape(spec.item_labels[0]).replace(r'\{i\}', r'([1-9][0-9]*)') + '$')


_PATTERNS = {name: _item_pattern(s) for name, s in TOPICS.items()}


def _parse_labels(spec: TopicSpec, label: str, n: int, expected_items: int | None) -> list[int]:
    """Item ids named by ``label`` (all label checks of decode); raises MalformedMessage."""
    labels = label.split(LABEL_SEPARATOR)
    if len(labels) != n:
        raise MalformedMessage(f'{spec.name}: {len(labels)} labels for {n} data elements')
    if tuple(labels[:2]) != HEADER_LABELS:
        raise MalformedMessage(f'{spec.name}: header labels must be {HEADER_LABELS}, got {tuple(labels[:2])}')
    body = labels[2:]
    if not body or len(body) % spec.width:
        raise MalformedMessage(
            f'{spec.name}: {len(body)} values is not a positive multiple of {spec.width} per item')
    n_items = len(body) // spec.width
    if expected_items is not None and n_items != expected_items:
        raise MalformedMessage(f'{spec.name}: expected {expected_items} items, got {n_items}')
    ids: list[int] = []
    pattern = _PATTERNS.get(spec.name) or _item_pattern(spec)
    for j in range(n_items):
        m = pattern.match(body[j * spec.width])
        if not m:
            raise MalformedMessage(
                f'{spec.name}: label {body[j * spec.width]!r} does not match {spec.item_labels[0]!r}')
        item = int(m.group(1))
        if body[j * spec.width:(j + 1) * spec.width] != spec.labels([item]):
            raise MalformedMessage(
                f'{spec.name}: labels of item {item} must be {spec.labels([item])}')
        if ids and item <= ids[-1]:
            raise MalformedMessage(f'{spec.name}: item numbers must increase, got {ids[-1]} then {item}')
        ids.append(item)
    return ids


def decode(spec: TopicSpec, msg: Float64MultiArray, expected_items: int | None = None,
           expected_ids: Sequence[int] | None = None) -> LabelledArray:
    """Validate ``msg`` against the layout of ``spec`` and return its content.

    Checks: one layout dimension whose size and stride equal the data length, zero data offset,
    the header labels, the item labels (same template, increasing item numbers), the item count
    (when ``expected_items`` is given), the item numbers themselves (when ``expected_ids`` is
    given), an integral non-negative sample index and finite data.
    Raises MalformedMessage naming the first violation.
    """
    dims = list(msg.layout.dim)
    data = msg.data
    n = len(data)
    if len(dims) != 1:
        raise MalformedMessage(f'{spec.name}: expected 1 layout dimension, got {len(dims)}')
    dim = dims[0]
    if msg.layout.data_offset != 0:
        raise MalformedMessage(f'{spec.name}: data_offset must be 0, got {msg.layout.data_offset}')
    if dim.size != n or dim.stride != n:
        raise MalformedMessage(
            f'{spec.name}: layout size/stride {dim.size}/{dim.stride} do not match {n} data elements')
    label = dim.label
    tagged = label.endswith(AUTH_SUFFIX)
    if tagged:
        label = label[:-len(AUTH_SUFFIX)]
        n -= AUTH_WIDTH
    if spec.channel_labels:
        return _decode_channelled(spec, dim, data, n, label, tagged, expected_items, expected_ids)
    cached = _DECODED_LABELS.get((spec.name, label))
    if cached is not None and len(cached) * spec.width + 2 == n:
        ids = list(cached)
        n_items = len(ids)
        if expected_items is not None and n_items != expected_items:
            raise MalformedMessage(f'{spec.name}: expected {expected_items} items, got {n_items}')
    else:
        ids = _parse_labels(spec, label, n, expected_items)
        n_items = len(ids)
        if len(_DECODED_LABELS) < 1024:
            _DECODED_LABELS[(spec.name, label)] = tuple(ids)
    if expected_ids is not None and tuple(ids) != tuple(expected_ids):
        raise MalformedMessage(f'{spec.name}: items {tuple(ids)} are not the expected {tuple(expected_ids)}')
    full = np.asarray(data, dtype=float)
    if not (_all_finite(data) if type(data) is array else np.all(np.isfinite(full))):
        labels = dim.label.split(LABEL_SEPARATOR)
        bad = [labels[i] for i in np.flatnonzero(~np.isfinite(full))[:3]]
        raise MalformedMessage(f'{spec.name}: non-finite value(s) in {bad}')
    arr = full[:n]
    sample = float(data[1])   # a Python float: numpy scalar arithmetic costs more on the hot path
    if sample < 0 or sample != math.floor(sample):
        raise MalformedMessage(f'{spec.name}: sample index must be a non-negative integer, got {sample}')
    trailer = _trailer(spec, label, data[n:], n) if tagged else None
    return LabelledArray(spec.name, float(data[0]), int(sample), tuple(ids),
                         arr[2:].reshape(n_items, spec.width), trailer)


def _trailer(spec: TopicSpec, body_label: str, elements: Any, body_size: int) -> AuthTrailer:
    """The authentication trailer's elements as integers (MalformedMessage when out of range).
    Plain Python on the (already finite) values: numpy's per-call overhead dominates nine elements."""
    nonce = float(elements[0])
    if not (0.0 <= nonce < NONCE_LIMIT and nonce == math.floor(nonce)):
        raise MalformedMessage(f'{spec.name}: auth_nonce must be an integer in [0, 2**53), got {nonce}')
    words = [float(w) for w in elements[1:]]
    for w in words:
        if not (0.0 <= w < 4294967296.0 and w == math.floor(w)):
            raise MalformedMessage(f'{spec.name}: auth_hmac words must be integers in [0, 2**32)')
    return AuthTrailer(int(nonce), _WORDS.pack(*[int(w) for w in words]), body_label, body_size)


def decode_any(msg: Float64MultiArray, topic: str, expected_items: int | None = None) -> LabelledArray:
    """Decode ``msg`` received on ``topic`` (a contract topic name, optionally namespaced)."""
    for name, spec in TOPICS.items():
        if topic == name or topic.endswith('/' + name):
            return decode(spec, msg, expected_items)
    raise MalformedMessage(f'{topic!r} is not a topic of the contract ({sorted(TOPICS)})')
