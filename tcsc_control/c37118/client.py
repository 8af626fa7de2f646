"""A C37.118.2 PDC client over TCP (ROS-free): connect, request CFG-2, turn data on, decode data.

One thread per client, a blocking socket with a short timeout (the thread checks ``stop()`` and
its deadlines between reads).  A session:

1. connect (``connect_timeout_s``); on failure wait the back-off and try again: the delay starts
   at ``backoff_initial_s``, is multiplied by ``backoff_factor`` after every failed or refused
   session up to ``backoff_max_s``, and is reset once a session has delivered data;
2. send SEND_CFG2 to the stream ``idcode`` (commands go one at a time, each after the answer to
   the previous one: simple PMUs, pyPMU's among them, read one frame per ``recv``);
3. wait for the CFG-2 (``handshake_timeout_s``) and hand it to ``on_config``, which may refuse it
   by raising (e.g. :class:`~tcsc_control.c37118.mapping.ConfigMismatch`): the message is logged,
   ``config_refused`` counted, the session closed and retried after the back-off;
4. send TURN_ON, decode every data frame with the accepted CFG-2 and hand it to ``on_data``;
   after the first data frame, SEND_HEADER (``request_header``); a new CFG-2 mid-stream goes
   through ``on_config`` again.

Anything malformed (bad SYNC, FRAMESIZE out of range, bad CRC, a frame that does not decode with
the configuration, data before any configuration, a peer closing mid-frame) is counted by reason,
logged at a throttled rate and ends the session (then: back-off, reconnect).  No data for
``data_timeout_s`` ends the session too (``data_timeouts``).  Nothing raises out of the thread.
"""
from __future__ import annotations

import collections
import socket
import threading
import time
from dataclasses import dataclass
from typing import Callable, Optional

from tcsc_control.c37118.frames import (MAX_FRAME_SIZE, SYNC_BYTE, Command, CommandFrame,
                                        ConfigFrame, DataFrame, FrameError, FrameType,
                                        HeaderFrame, Reason, Timestamp, decode, encode_command,
                                        parse_prefix)
from tcsc_control.c37118.throttle import LogFn, ThrottledLog



@dataclass
class ClientOptions:
    """Parameters of :class:`PdcClient` (validated by :meth:`check`)."""
    host: str = '127.0.0.1'
    port: int = 4712
    idcode: int = 60000                 # the stream IDCODE the commands are addressed to
    connect_timeout_s: float = 2.0
    handshake_timeout_s: float = 5.0
    data_timeout_s: float = 10.0
    backoff_initial_s: float = 0.5
    backoff_factor: float = 2.0
    backoff_max_s: float = 30.0
    max_frame_size: int = MAX_FRAME_SIZE
    request_header: bool = True
    log_period_s: float = 2.0

    def check(self) -> None:
        if not isinstance(self.port, int) or not 1 <= self.port <= 65535:
            raise ValueError(f'port {self.port!r}: an integer in [1, 65535]')
        if not isinstance(self.idcode, int) or not 1 <= self.idcode <= 0xFFFE:
            raise ValueError(f'idcode {self.idcode!r}: an integer in [1, 65534]')
        for name in ('connect_timeout_s', 'handshake_timeout_s', 'data_timeout_s',
                     'backoff_initial_s', 'backoff_max_s'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v <= 86400):
                raise ValueError(f'{name} {v!r}: seconds in (0, 86400]')
        if not 1.0 <= self.backoff_factor <= 10.0:
            raise ValueError(f'backoff_factor {self.backoff_factor!r}: in [1, 10]')
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError('backoff_max_s must be >= backoff_initial_s')
        if not 16 <= self.max_frame_size <= MAX_FRAME_SIZE:
            raise ValueError(f'max_frame_size {self.max_frame_size!r}: in [16, 65535]')


class _SessionEnd(Exception):
    """Ends one session (the reason is already counted and logged)."""


class PdcClient:
    """Connects to a C37.118.2 PMU/PDC and feeds ``on_data(frame, config)`` (in its thread)."""

    def __init__(self, options: ClientOptions,
                 on_data: Callable[[DataFrame, ConfigFrame], None],
                 on_config: Optional[Callable[[ConfigFrame], None]] = None,
                 on_header: Optional[Callable[[HeaderFrame], None]] = None,
                 log: Optional[LogFn] = None) -> None:
        options.check()
        self.options = options
        self.on_data, self.on_config, self.on_header = on_data, on_config, on_header
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._sock: Optional[socket.socket] = None
        self.state = 'idle'                 # idle | connecting | configuring | streaming | backoff | stopped
        self.config: Optional[ConfigFrame] = None
        self.header: Optional[HeaderFrame] = None
        self.last_error = ''
        self.backoff_s = options.backoff_initial_s
        self.counters: dict[str, int] = collections.Counter()
        self._log = ThrottledLog(log, self.options.log_period_s, self.counters)
        self.malformed: dict[str, int] = collections.Counter()
        self.connected = threading.Event()  # set while a session streams

    # ------------------------------------------------------------------ public
    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='c37118-client', daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        sock = self._sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join(timeout_s)
        self.state = 'stopped'

    def stats(self) -> dict:
        out = dict(self.counters)
        out.update({f'malformed_{k}': v for k, v in self.malformed.items()})
        out['malformed'] = sum(self.malformed.values())
        out.update(state=self.state, backoff_s=self.backoff_s, last_error=self.last_error)
        return out

    # ------------------------------------------------------------------ thread
    def _run(self) -> None:
        o = self.options
        while not self._stop.is_set():
            self.state = 'connecting'
            try:
                self._session()
            except _SessionEnd:
                pass
            except Exception as exc:  # noqa: BLE001 - a callback's bug must not kill the thread
                self.counters['errors'] += 1
                self.last_error = f'{type(exc).__name__}: {exc}'
                self._log('error', 'error', f'C37.118 client: session ended by {self.last_error}')
            finally:
                self.connected.clear()
                if self._sock is not None:
                    try:
                        self._sock.close()
                    except OSError:
                        pass
                    self._sock = None
            if self._stop.is_set():
                break
            self.state = 'backoff'
            self.counters['backoffs'] += 1
            self._stop.wait(self.backoff_s)
            self.backoff_s = min(o.backoff_max_s, self.backoff_s * o.backoff_factor)
        self.state = 'stopped'

    def _end(self, counter: str, level: str, text: str) -> None:
        self.counters[counter] += 1
        self.last_error = text
        self._log(level, counter, f'C37.118 client {self.options.host}:{self.options.port}: {text}')
        raise _SessionEnd(text)

    def _bad(self, reason: str, detail: str) -> None:
        self.malformed[reason] += 1
        self._end('sessions_malformed', 'warning', f'malformed input ({reason}: {detail}); '
                  'connection closed')

    def _send(self, command: int) -> None:
        t = Timestamp.from_seconds(time.time(), 1_000_000)
        data = encode_command(CommandFrame(self.options.idcode, Timestamp(t.soc), command))
        try:
            self._sock.sendall(data)
        except OSError as exc:
            self._end('send_errors', 'warning', f'send failed: {exc}')
        self.counters['commands_sent'] += 1

    def _session(self) -> bool:
        o = self.options
        try:
            sock = socket.create_connection((o.host, o.port), timeout=o.connect_timeout_s)
        except OSError as exc:
            self._end('connect_failures', 'warning', f'cannot connect: {exc} (retry in '
                      f'{self.backoff_s:g} s)')
        self._sock = sock
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(0.2)
        self.counters['connects'] += 1
        self.state = 'configuring'
        self._send(Command.SEND_CFG2)
        cfg: Optional[ConfigFrame] = None
        buf = bytearray()
        started = last_data = time.monotonic()
        delivered = False
        while not self._stop.is_set():
            try:
                chunk = sock.recv(65536)
            except socket.timeout:
                chunk = None
            except OSError as exc:
                if self._stop.is_set():
                    return delivered
                self._end('receive_errors', 'warning', f'receive failed: {exc}')
            now = time.monotonic()
            if chunk == b'':
                if self._stop.is_set():
                    return delivered
                if buf:
                    self._bad(Reason.TRUNCATED, f'peer closed mid-frame ({len(buf)} bytes of a '
                                                'frame received)')
                self._end('peer_closed', 'warning', 'peer closed the connection')
            if chunk:
                buf += chunk
                self.counters['bytes_in'] += len(chunk)
            while buf:
                if buf[0] != SYNC_BYTE:
                    self._bad(Reason.BAD_SYNC, f'first byte 0x{buf[0]:02x}, expected 0xaa')
                if len(buf) < 4:
                    break
                try:
                    pre = parse_prefix(bytes(buf[:4]), o.max_frame_size)
                except FrameError as e:
                    self._bad(e.reason, e.detail)
                if len(buf) < pre.size:
                    break
                raw = bytes(buf[:pre.size])
                del buf[:pre.size]
                if pre.frame_type == FrameType.DATA and cfg is None:
                    self._bad('data_before_config', 'a data frame before any CFG-2')
                try:
                    frame = decode(raw, cfg, max_frame_size=o.max_frame_size)
                except FrameError as e:
                    self._bad(e.reason, e.detail)
                self.counters['frames_in'] += 1
                if isinstance(frame, ConfigFrame):
                    if frame.frame_type != FrameType.CFG2:
                        self.counters['ignored_frames'] += 1
                        continue
                    try:
                        if self.on_config is not None:
                            self.on_config(frame)
                    except Exception as exc:  # noqa: BLE001 - the refusal, with its message
                        self._end('config_refused', 'error', f'configuration refused: {exc}')
                    new = cfg is None
                    cfg = self.config = frame
                    self.counters['configs'] += 1
                    if new:
                        self._send(Command.TURN_ON)
                        self.state = 'streaming'
                        last_data = now
                elif isinstance(frame, DataFrame):
                    last_data = now
                    self.counters['data_frames'] += 1
                    if not delivered:
                        delivered = True                 # the back-off starts again
                        self.backoff_s = o.backoff_initial_s
                        self.connected.set()
                        if o.request_header:             # one command at a time (see above)
                            self._send(Command.SEND_HEADER)
                    self.on_data(frame, cfg)
                elif isinstance(frame, HeaderFrame):
                    self.header = frame
                    self.counters['headers'] += 1
                    if self.on_header is not None:
                        self.on_header(frame)
                else:
                    self.counters['ignored_frames'] += 1
            if cfg is None and now - started > o.handshake_timeout_s:
                self._end('handshake_timeouts', 'warning', f'no CFG-2 within handshake_timeout_s '
                          f'{o.handshake_timeout_s:g} s')
            if cfg is not None and now - last_data > o.data_timeout_s:
                self._end('data_timeouts', 'warning', f'no data frame for data_timeout_s '
                          f'{o.data_timeout_s:g} s')
        if cfg is not None:
            try:
                self._send(Command.TURN_OFF)
            except _SessionEnd:
                pass
        return delivered
