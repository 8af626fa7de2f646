"""Authenticated messages: an HMAC-SHA256 tag per message, carried in the contract's own layout.

Opt-in (a node with ``auth_key_file`` set tags what it publishes and verifies what it consumes;
``tcsc_scenario --auth-key-file F`` turns it on for every node it starts). The tag is carried as
labelled trailing elements of the same one-dimensional ``Float64MultiArray`` layout
(``msg_defs.contract.AUTH_LABELS``)::

    data  = [t_s, sample, x_1, ..., x_n, nonce, w_1, ..., w_8]
    label = "t_s,sample,<labels of x>,auth_nonce,auth_hmac1,...,auth_hmac8"

``w_1 .. w_8`` are the 32 bytes of HMAC-SHA256(key, m) as big-endian 32-bit words (exact integers
in a double), ``nonce`` the per-run nonce (an integer in [0, 2**53)). The authenticated string is ::

    m = b"tcsc_wac/auth/v1\\0" + topic + b"\\0" + body label + b"\\0" + nonce (8 bytes, big-endian)
        + t_s, sample, x_1..x_n (IEEE-754 doubles, little-endian)

with ``topic`` the contract name (``tcsc/susceptance_cmd``: a namespace remap keeps tags valid, so
use one key per area when areas must not replay into each other) and the body label (which names
the items). A :class:`Verifier` rejects, and counts: a message without the trailer
(``untagged``), a wrong tag (``bad_tag``), a nonce other than the run's (``wrong_nonce``) and a
sample that is not newer than the last accepted one on that topic (``replayed``; the same sample
again with a *different* valid tag passes, so that the receiver's conflict check sees it;
``grid/events`` repeats sample indices, so there only the tag and the nonce are checked).

The key is pre-shared: a file of at least 32 bytes (or 64+ hex digits), readable by its owner
only (:func:`load_key_file` refuses a file that group or others may read).
"""
from __future__ import annotations

import array
import hmac
import os
import secrets
import stat
import struct
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from msg_defs.contract import (AUTH_SUFFIX, AUTH_WIDTH, NONCE_LIMIT, LabelledArray, MalformedMessage,
                               TopicSpec, decode)

SCHEME = b'tcsc_wac/auth/v1\x00'
KEY_MIN_BYTES = 32
REASONS = ('untagged', 'bad_tag', 'wrong_nonce', 'replayed')
#: Topics whose messages may repeat a sample index (several events in one sample, from several
#: nodes): the tag and the nonce are checked, the freshness is not.
UNORDERED_TOPICS = frozenset({'grid/events'})


class AuthenticationError(MalformedMessage):
    """A message failed authentication; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, text: str) -> None:
        super().__init__(text)
        self.reason = reason


class KeyFileError(ValueError):
    """The key file is missing, too short or readable by group/others."""


# -- keys and nonces ---------------------------------------------------------------------------
def load_key_file(path: str | os.PathLike) -> bytes:
    """The pre-shared key in ``path``: 64+ hex digits (decoded) or 32+ raw bytes.

    Refuses a file that is not a regular file or that group or others may read or write.
    """
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise KeyFileError(f'auth key file {str(p)!r}: {exc.strerror or exc}') from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f'auth key file {str(p)!r} is not a regular file')
    if st.st_mode & 0o077:
        raise KeyFileError(f'auth key file {str(p)!r} is accessible by group or others '
                           f'(mode {stat.S_IMODE(st.st_mode):04o}); chmod 600 it')
    raw = p.read_bytes()
    text = raw.strip()
    try:
        key = bytes.fromhex(text.decode('ascii')) if len(text) >= 2 * KEY_MIN_BYTES else b''
    except (UnicodeDecodeError, ValueError):
        key = b''
    key = key or raw
    if len(key) < KEY_MIN_BYTES:
        raise KeyFileError(f'auth key file {str(p)!r} holds {len(key)} bytes; at least '
                           f'{KEY_MIN_BYTES} (or {2 * KEY_MIN_BYTES} hex digits) are needed')
    return key


def write_key_file(path: str | os.PathLike, n_bytes: int = 32) -> Path:
    """Create ``path`` (mode 0600, must not exist) holding a random key as hex; returns the path."""
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, 'w') as fh:
        fh.write(secrets.token_hex(max(int(n_bytes), KEY_MIN_BYTES)) + '\n')
    return p


def new_nonce() -> int:
    """A random per-run nonce in [1, 2**53)."""
    return 1 + secrets.randbelow(NONCE_LIMIT - 1)


# -- the tag -----------------------------------------------------------------------------------
_LITTLE = sys.byteorder == 'little'


def _body_bytes(data: Any, n: int) -> bytes:
    if _LITTLE and isinstance(data, array.array) and data.typecode == 'd':
        return data[:n].tobytes()
    if isinstance(data, list):
        return struct.pack(f'<{n}d', *data[:n])
    return np.asarray(data[:n], dtype='<f8').tobytes()


def _authenticated_string(topic: str, body_label: str, nonce: int, data: Any, n_body: int) -> bytes:
    return b''.join((SCHEME, topic.encode(), b'\x00', body_label.encode(), b'\x00',
                     int(nonce).to_bytes(8, 'big'), _body_bytes(data, n_body)))


def compute_tag(key: bytes, topic: str, body_label: str, nonce: int, data: Any, n_body: int) -> bytes:
    """HMAC-SHA256 over the scheme, topic, body label, nonce and the first ``n_body`` doubles."""
    return hmac.digest(key, _authenticated_string(topic, body_label, nonce, data, n_body), 'sha256')


class _Mac:
    """HMAC-SHA256 with the key schedule done once (copying the keyed object is cheaper) and the
    constant part of the authenticated string (scheme, topic, label, nonce) cached."""

    def __init__(self, key: bytes) -> None:
        self._base = hmac.new(key, digestmod='sha256')
        self._prefix: dict[tuple[str, str, int], bytes] = {}

    def __call__(self, topic: str, body_label: str, nonce: int, data: Any, n_body: int) -> bytes:
        key = (topic, body_label, nonce)
        prefix = self._prefix.get(key)
        if prefix is None:
            prefix = _authenticated_string(topic, body_label, nonce, (), 0)
            if len(self._prefix) < 256:
                self._prefix[key] = prefix
        h = self._base.copy()
        h.update(prefix)
        h.update(_body_bytes(data, n_body))
        return h.digest()


_WORDS = struct.Struct('>8I')


def _words(tag: bytes) -> list[float]:
    return [float(w) for w in _WORDS.unpack(tag)]


class Tagger:
    """Appends the authentication trailer to messages (``encode(..., auth=tagger)``)."""

    def __init__(self, key: bytes, nonce: int) -> None:
        if len(key) < KEY_MIN_BYTES:
            raise ValueError(f'key must have at least {KEY_MIN_BYTES} bytes')
        self.key = bytes(key)
        self._mac = _Mac(self.key)
        self.nonce = int(nonce)
        if not 0 <= self.nonce < NONCE_LIMIT:
            raise ValueError('nonce must be in [0, 2**53)')
        self.tagged = 0

    def trailer(self, topic: str, body_label: str, data: list[float]) -> list[float]:
        """The nine trailer elements for the body ``data`` (t_s, sample, values) of ``topic``."""
        self.tagged += 1
        return [float(self.nonce)] + _words(self._mac(topic, body_label, self.nonce, data, len(data)))

    def tag(self, spec: TopicSpec, msg: Any) -> Any:
        """Tag an untagged, encoded message of ``spec`` in place; returns it."""
        dim = msg.layout.dim[0]
        label = dim.label
        if label.endswith(AUTH_SUFFIX):
            raise MalformedMessage(f'{spec.name}: message is already tagged')
        data = msg.data
        n = len(data)
        tag = self._mac(spec.name, label, self.nonce, data, n)
        trailer = [float(self.nonce)] + _words(tag)
        if isinstance(data, array.array):
            data.extend(trailer)
        else:
            msg.data = list(data) + trailer
        dim.label = label + AUTH_SUFFIX
        dim.size = dim.stride = n + AUTH_WIDTH
        self.tagged += 1
        return msg


class Verifier:
    """Checks the tag, the nonce and the freshness of authenticated messages.

    ``nonce``: the run's nonce; None = adopt the nonce of the first valid message, and a new one
    from a valid message of sample 0 (a new run of the plant). Counters per reason in
    :attr:`counts` (and ``verified``).
    """

    def __init__(self, key: bytes, nonce: int | None = None) -> None:
        if len(key) < KEY_MIN_BYTES:
            raise ValueError(f'key must have at least {KEY_MIN_BYTES} bytes')
        self.key = bytes(key)
        self._mac = _Mac(self.key)
        self.fixed_nonce = nonce is not None
        self.nonce = None if nonce is None else int(nonce)
        self.counts = {r: 0 for r in REASONS}
        self.verified = 0
        self.nonce_changes = 0
        self._last: dict[str, tuple[int, bytes]] = {}

    @property
    def rejected(self) -> int:
        return sum(self.counts.values())

    def _fail(self, reason: str, text: str) -> None:
        self.counts[reason] += 1
        raise AuthenticationError(reason, text)

    def verify(self, spec: TopicSpec, msg: Any, expected_items: int | None = None,
               expected_ids: Sequence[int] | None = None) -> LabelledArray:
        """Decode and authenticate ``msg``; raises MalformedMessage or AuthenticationError."""
        arr = decode(spec, msg, expected_items, expected_ids)
        return self.check(spec, arr, msg.data)

    def check(self, spec: TopicSpec, arr: LabelledArray, data: Any) -> LabelledArray:
        """Authenticate an already decoded message (``data``: its data array)."""
        a = arr.auth
        if a is None:
            self._fail('untagged', f'{spec.name}: sample {arr.sample} carries no authentication tag')
        expected = self._mac(spec.name, a.body_label, a.nonce, data, a.body_size)
        if not hmac.compare_digest(expected, a.tag):
            self._fail('bad_tag', f'{spec.name}: sample {arr.sample}: authentication tag does not verify')
        if self.nonce is None:
            self.nonce = a.nonce
        elif a.nonce != self.nonce:
            if self.fixed_nonce or arr.sample != 0:
                self._fail('wrong_nonce', f'{spec.name}: sample {arr.sample}: nonce {a.nonce} is not '
                                          f'this run\'s')
            self.nonce = a.nonce  # a new run of the plant
            self.nonce_changes += 1
            self._last.clear()
        if spec.name in UNORDERED_TOPICS:
            self.verified += 1
            return arr
        last = self._last.get(spec.name)
        if last is not None:
            k, tag = last
            if arr.sample < k or (arr.sample == k and tag == a.tag):
                self._fail('replayed', f'{spec.name}: sample {arr.sample} is not newer than {k} (replay)')
        if last is None or arr.sample > last[0]:
            self._last[spec.name] = (arr.sample, a.tag)
        self.verified += 1
        return arr

    def counters(self) -> dict[str, int]:
        return {'auth_verified': self.verified, **{f'auth_{r}': v for r, v in self.counts.items()}}
