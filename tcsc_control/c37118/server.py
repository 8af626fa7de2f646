"""A C37.118.2 PMU/PDC server over TCP (ROS-free): one I/O thread, ``selectors``, plain sockets.

Why ``selectors`` and not asyncio: the server is fed from a ROS executor thread (a subscription
callback calls :meth:`PmuServer.publish`), so it needs its own thread either way; a selector loop
over non-blocking sockets keeps every buffer explicit (bounded per-client queues with counted
drops — asyncio transports buffer writes without bound unless flow control is added by hand) and
needs no event loop shared with rclpy.  A publication is sent at once from the publishing thread
(non-blocking ``send`` to each client, under the server's lock); only what a socket does not take
is queued for the I/O thread, so a frame costs no thread hand-off (the benchmark measured the
hand-off as most of the latency).

Protocol (C37.118.2-2011 clause 6 over TCP): a PDC connects and sends command frames; the server
answers SEND_CFG2 (and SEND_CFG1) with the configuration, SEND_HEADER with a header frame, and
sends every published data frame to each client whose data are on (TURN_ON / TURN_OFF).  CFG-3,
extended frames and unknown commands are counted and ignored; commands addressed to another
IDCODE are honoured and counted (``strict_idcode``: ignored).

Reliability: at most ``max_clients`` connections (more are accepted and closed, counted); a
client must send a valid command within ``handshake_timeout_s``; a connection without progress
(nothing received, nothing accepted by its socket) for ``idle_timeout_s`` is closed; each
client's outgoing queue holds at most ``queue_frames`` frames and ``queue_bytes`` bytes — beyond
that the oldest queued frame is dropped (counted per client and in total), so a slow reader
neither stalls the others nor grows memory.  Malformed input (bad SYNC, FRAMESIZE out of range or
over ``max_input_frame``, bad CRC, unknown frame type, a frame a PDC does not send, a peer closing
mid-frame) is counted by reason, logged at a throttled rate, and closes that connection only.
"""
from __future__ import annotations

import collections
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

from tcsc_control.c37118.frames import (MIN_FRAME_SIZE, SYNC_BYTE, Command, CommandFrame, ConfigFrame,
                                        DataFrame, FrameError, FrameType, HeaderFrame, Reason,
                                        Timestamp,
                                        decode, encode_config, encode_data, encode_header_frame,
                                        parse_prefix)
from tcsc_control.c37118.throttle import LogFn, ThrottledLog
from tcsc_sim.routines.latency import StepTimer

#: Counters always present in :meth:`PmuServer.stats` (others appear when they first count).
COUNTERS = ('published', 'frames_sent', 'dropped', 'accepted', 'refused', 'closed',
            'closed_malformed', 'closed_timeout', 'closed_error', 'handshake_timeouts',
            'idle_timeouts', 'commands', 'commands_ignored', 'foreign_idcode', 'configs_sent',
            'headers_sent', 'bytes_in', 'bytes_out', 'log_suppressed')


@dataclass
class ServerOptions:
    """Parameters of :class:`PmuServer` (all validated by :meth:`check`)."""
    host: str = '127.0.0.1'
    port: int = 4712
    max_clients: int = 8
    handshake_timeout_s: float = 10.0
    idle_timeout_s: float = 120.0
    queue_frames: int = 256
    queue_bytes: int = 1 << 20
    max_input_frame: int = 1024            # a PDC sends command frames only
    strict_idcode: bool = False
    sndbuf: int = 0                        # SO_SNDBUF of client sockets (0 = the OS default)
    log_period_s: float = 2.0

    def check(self) -> None:
        if not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise ValueError(f'port {self.port!r}: an integer in [0, 65535] (0 = ephemeral)')
        if not isinstance(self.max_clients, int) or not 1 <= self.max_clients <= 1024:
            raise ValueError(f'max_clients {self.max_clients!r}: an integer in [1, 1024]')
        for name in ('handshake_timeout_s', 'idle_timeout_s'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v <= 86400):
                raise ValueError(f'{name} {v!r}: seconds in (0, 86400]')
        if not isinstance(self.queue_frames, int) or not 1 <= self.queue_frames <= 1_000_000:
            raise ValueError(f'queue_frames {self.queue_frames!r}: an integer in [1, 1e6]')
        if not isinstance(self.queue_bytes, int) or not 1 << 16 <= self.queue_bytes <= 1 << 30:
            raise ValueError(f'queue_bytes {self.queue_bytes!r}: an integer in [65536, 2**30]')
        if not isinstance(self.sndbuf, int) or not 0 <= self.sndbuf <= 1 << 26:
            raise ValueError(f'sndbuf {self.sndbuf!r}: bytes in [0, 2**26] (0 = OS default)')
        if not MIN_FRAME_SIZE + 2 <= self.max_input_frame <= 0xFFFF:
            raise ValueError(f'max_input_frame {self.max_input_frame!r}: in [18, 65535]')


@dataclass
class _Client:
    sock: socket.socket
    peer: str
    accepted: float
    last_progress: float
    inbuf: bytearray = field(default_factory=bytearray)
    queue: collections.deque = field(default_factory=collections.deque)   # (bytes, t_pub, is_data)
    queued_bytes: int = 0
    current: Optional[memoryview] = None
    current_t: float = 0.0
    current_data: bool = False
    data_on: bool = False
    handshaken: bool = False
    sent_frames: int = 0
    drops: int = 0
    writing: bool = False


class PmuServer:
    """Serve one C37.118.2 stream (its CFG-2 ``config``) to several PDC clients.

    ``publish(frame)`` may be called from any thread; ``start()`` binds and starts the I/O
    thread (returns the bound ``(host, port)``), ``stop()`` closes everything."""

    def __init__(self, config: ConfigFrame, options: Optional[ServerOptions] = None,
                 header: str = '', log: Optional[LogFn] = None,
                 config_time: Optional[Callable[[], Timestamp]] = None) -> None:
        self.options = options or ServerOptions()
        self.options.check()
        if not isinstance(config, ConfigFrame):
            raise TypeError('config must be a ConfigFrame')
        self.config = config
        self.header = header
        self._config_time = config_time
        self._clients: dict[int, _Client] = {}
        self._sel: Optional[selectors.DefaultSelector] = None
        self._listener: Optional[socket.socket] = None
        self._wake_r: Optional[socket.socket] = None
        self._wake_w: Optional[socket.socket] = None
        self._thread: Optional[threading.Thread] = None
        self._running = threading.Event()
        self._lock = threading.Lock()
        self.address: Optional[tuple[str, int]] = None
        self.latency = StepTimer()          # publish() -> last byte accepted by the socket (ms)
        self.counters: dict[str, int] = collections.Counter({k: 0 for k in COUNTERS})
        self._log = ThrottledLog(log, self.options.log_period_s, self.counters)
        self.malformed: dict[str, int] = collections.Counter()

    # ------------------------------------------------------------------ public, any thread
    def start(self) -> tuple[str, int]:
        o = self.options
        lst = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            lst.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            lst.bind((o.host, o.port))
            lst.listen(min(64, o.max_clients * 2))
            lst.setblocking(False)
        except OSError as exc:
            lst.close()
            raise OSError(exc.errno, f'C37.118 server cannot listen on {o.host}:{o.port}: '
                                     f'{exc.strerror}') from None
        self._listener = lst
        self.address = lst.getsockname()[:2]
        self._wake_r, self._wake_w = socket.socketpair()
        for s in (self._wake_r, self._wake_w):
            s.setblocking(False)
        self._sel = selectors.DefaultSelector()
        self._sel.register(lst, selectors.EVENT_READ, 'listen')
        self._sel.register(self._wake_r, selectors.EVENT_READ, 'wake')
        self._running.set()
        self._thread = threading.Thread(target=self._run, name='c37118-server', daemon=True)
        self._thread.start()
        return self.address

    def stop(self, timeout_s: float = 2.0) -> None:
        if not self._running.is_set():
            return
        self._running.clear()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout_s)
        with self._lock:
            for c in list(self._clients.values()):
                self._close(c, 'server stopped', count=None)
        for s in (self._listener, self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        if self._sel is not None:
            self._sel.close()

    def publish(self, frame: DataFrame | bytes) -> None:
        """Send a data frame (a DataFrame of the configuration, or its bytes) to every client
        whose data are on.  ValueError if the frame does not fit the configuration."""
        t = time.perf_counter()
        data = encode_data(frame, self.config) if isinstance(frame, DataFrame) else bytes(frame)
        pending = False
        with self._lock:
            self.counters['published'] += 1
            for c in list(self._clients.values()):
                if c.data_on:
                    self._enqueue(c, data, t, True)
                    self._flush(c)
                    pending = pending or c.current is not None or bool(c.queue)
        if pending:
            self._wake()                   # the I/O thread sends the rest when sockets drain

    def streaming_clients(self) -> int:
        """Clients whose data are on."""
        return sum(1 for c in list(self._clients.values()) if c.data_on)

    def clients(self) -> list[dict]:
        return [{'peer': c.peer, 'data_on': c.data_on, 'sent_frames': c.sent_frames,
                 'drops': c.drops, 'queued': len(c.queue)} for c in list(self._clients.values())]

    def stats(self) -> dict:
        out = dict(self.counters)
        out.update({f'malformed_{k}': v for k, v in self.malformed.items()})
        out['malformed'] = sum(self.malformed.values())
        out['clients'] = len(self._clients)
        out['streaming_clients'] = self.streaming_clients()
        out.update({f'latency_{k}': v for k, v in self.latency.stats().items()})
        return out

    # ------------------------------------------------------------------ I/O thread
    def _wake(self) -> None:
        try:
            if self._wake_w is not None:
                self._wake_w.send(b'\0')
        except (BlockingIOError, OSError):
            pass                           # a wake-up is pending already (or we are closing)

    def _run(self) -> None:
        sel = self._sel
        while self._running.is_set():
            try:
                events = sel.select(0.25)
            except OSError:                # pragma: no cover - closed under us at stop()
                break
            with self._lock:
                self._handle(events)
                self._check_timeouts()

    def _handle(self, events) -> None:
        for key, mask in events:
            if key.data == 'listen':
                self._accept()
            elif key.data == 'wake':
                try:
                    while self._wake_r.recv(4096):
                        pass
                except (BlockingIOError, OSError):
                    pass
            else:
                c = self._clients.get(key.data)
                if c is None:
                    continue
                if mask & selectors.EVENT_READ:
                    self._read(c)
                if mask & selectors.EVENT_WRITE and key.data in self._clients:
                    self._flush(c)

    def _accept(self) -> None:
        while True:
            try:
                sock, addr = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._log('warning', 'accept', f'C37.118 server: accept failed: {exc}')
                return
            peer = f'{addr[0]}:{addr[1]}'
            if len(self._clients) >= self.options.max_clients:
                self.counters['refused'] += 1
                self._log('warning', 'refused', f'C37.118 server: refused {peer}: '
                          f'max_clients {self.options.max_clients} connected')
                sock.close()
                continue
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self.options.sndbuf:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.options.sndbuf)
            now = time.monotonic()
            c = _Client(sock, peer, now, now)
            self._clients[sock.fileno()] = c
            self._sel.register(sock, selectors.EVENT_READ, sock.fileno())
            self.counters['accepted'] += 1
            self._log('info', 'accept', f'C37.118 server: client {peer} connected')

    def _close(self, c: _Client, why: str, count: Optional[str] = 'closed') -> None:
        fd = c.sock.fileno()
        if fd in self._clients:
            del self._clients[fd]
            try:
                self._sel.unregister(c.sock)
            except (KeyError, ValueError, OSError):
                pass
        try:
            c.sock.close()
        except OSError:
            pass
        if count:
            self.counters[count] += 1
        self._log('info', 'close', f'C37.118 server: client {c.peer} closed: {why}')

    def _malformed(self, c: _Client, reason: str, detail: str) -> None:
        self.malformed[reason] += 1
        self._log('warning', f'malformed {reason}',
                  f'C37.118 server: malformed input from {c.peer} ({reason}: {detail}); '
                  f'connection closed ({sum(self.malformed.values())} malformed so far)')
        self._close(c, f'malformed input ({reason})', count='closed_malformed')

    def _read(self, c: _Client) -> None:
        try:
            chunk = c.sock.recv(4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._close(c, f'receive error: {exc}', count='closed_error')
            return
        if not chunk:
            if c.inbuf:
                self._malformed(c, 'truncated', f'peer closed mid-frame, {len(c.inbuf)} bytes '
                                                f'of a frame received')
            else:
                self._close(c, 'peer closed')
            return
        c.last_progress = time.monotonic()
        self.counters['bytes_in'] += len(chunk)
        c.inbuf += chunk
        limit = self.options.max_input_frame
        while c.inbuf:
            if c.inbuf[0] != SYNC_BYTE:
                self._malformed(c, Reason.BAD_SYNC, f'first byte 0x{c.inbuf[0]:02x}, expected 0xaa')
                return
            if len(c.inbuf) < 4:
                return
            try:
                pre = parse_prefix(bytes(c.inbuf[:4]), max_frame_size=limit)
            except FrameError as e:
                self._malformed(c, e.reason, e.detail)
                return
            if len(c.inbuf) < pre.size:
                return
            raw = bytes(c.inbuf[:pre.size])
            del c.inbuf[:pre.size]
            try:
                frame = decode(raw, max_frame_size=limit)
            except FrameError as e:
                self._malformed(c, e.reason, e.detail)
                return
            if not isinstance(frame, CommandFrame):
                self._malformed(c, 'unexpected_frame', f'{type(frame).__name__} from a client '
                                                       '(a PDC sends command frames only)')
                return
            self._command(c, frame)
            if c.sock.fileno() not in self._clients:
                return

    def _command(self, c: _Client, cmd: CommandFrame) -> None:
        c.handshaken = True
        self.counters['commands'] += 1
        if cmd.idcode != self.config.idcode:
            self.counters['foreign_idcode'] += 1
            self._log('warning', 'idcode', f'C37.118 server: command {cmd.command} from {c.peer} '
                      f'for IDCODE {cmd.idcode}, this stream is {self.config.idcode}'
                      + (' (ignored: strict_idcode)' if self.options.strict_idcode else ' (honoured)'))
            if self.options.strict_idcode:
                return
        code = cmd.command
        if code == Command.TURN_ON:
            c.data_on = True
        elif code == Command.TURN_OFF:
            c.data_on = False
            self._drop_data(c)
        elif code in (Command.SEND_CFG2, Command.SEND_CFG1):
            cfg = self.config
            t = self._config_time() if self._config_time else cfg.time
            ftype = FrameType.CFG2 if code == Command.SEND_CFG2 else FrameType.CFG1
            cfg = ConfigFrame(cfg.idcode, t, cfg.time_base, cfg.pmus, cfg.data_rate, ftype, cfg.version)
            self._enqueue(c, encode_config(cfg), time.perf_counter(), False)
            self.counters['configs_sent'] += 1
        elif code == Command.SEND_HEADER:
            t = self._config_time() if self._config_time else self.config.time
            self._enqueue(c, encode_header_frame(HeaderFrame(self.config.idcode, t, self.header)),
                          time.perf_counter(), False)
            self.counters['headers_sent'] += 1
        else:
            what = {Command.SEND_CFG3: 'CFG-3 is not supported',
                    Command.EXTENDED: 'extended frame ignored'}.get(code, 'unknown command')
            self.counters['commands_ignored'] += 1
            self._log('warning', f'cmd {code}', f'C37.118 server: command 0x{code:04x} from '
                                                f'{c.peer}: {what}')
        self._flush(c)

    def _drop_data(self, c: _Client) -> None:
        keep = collections.deque(x for x in c.queue if not x[2])
        c.queue, c.queued_bytes = keep, sum(len(x[0]) for x in keep)

    def _enqueue(self, c: _Client, data: bytes, t: float, is_data: bool) -> None:
        o = self.options
        c.queue.append((data, t, is_data))
        c.queued_bytes += len(data)
        while len(c.queue) > o.queue_frames or c.queued_bytes > o.queue_bytes:
            old = c.queue.popleft()
            c.queued_bytes -= len(old[0])
            c.drops += 1
            self.counters['dropped'] += 1
            self._log('warning', f'drop {c.peer}', f'C37.118 server: client {c.peer} reads too '
                      f'slowly: oldest queued frame dropped ({c.drops} dropped for it)')

    def _flush(self, c: _Client) -> None:
        """Send as much of ``c``'s queue as its socket takes now; watch for writability if not all."""
        while True:
            if c.current is None:
                if not c.queue:
                    break
                data, t, is_data = c.queue.popleft()
                c.queued_bytes -= len(data)
                c.current, c.current_t, c.current_data = memoryview(data), t, is_data
            try:
                n = c.sock.send(c.current)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self._close(c, f'send error: {exc}', count='closed_error')
                return
            c.last_progress = time.monotonic()
            self.counters['bytes_out'] += n
            c.current = c.current[n:]
            if not len(c.current):
                if c.current_data:
                    self.latency.add((time.perf_counter() - c.current_t) * 1e3)
                    self.counters['frames_sent'] += 1
                c.sent_frames += 1
                c.current = None
        want = c.current is not None or bool(c.queue)
        if want != c.writing:
            c.writing = want
            ev = selectors.EVENT_READ | (selectors.EVENT_WRITE if want else 0)
            try:
                self._sel.modify(c.sock, ev, c.sock.fileno())
            except (KeyError, ValueError, OSError):
                pass

    def _check_timeouts(self) -> None:
        now = time.monotonic()
        o = self.options
        for c in list(self._clients.values()):
            if not c.handshaken and now - c.accepted > o.handshake_timeout_s:
                self.counters['handshake_timeouts'] += 1
                self._close(c, f'no command frame within handshake_timeout_s '
                               f'{o.handshake_timeout_s:g} s', count='closed_timeout')
            elif now - c.last_progress > o.idle_timeout_s:
                self.counters['idle_timeouts'] += 1
                self._close(c, f'no progress for idle_timeout_s {o.idle_timeout_s:g} s',
                            count='closed_timeout')
