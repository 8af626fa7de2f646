"""PmuServer and PdcClient over real loopback TCP (127.0.0.1, ephemeral ports), no ROS.

Raw test PDCs speak to the server with the codec only, so the server is checked against bytes
the test controls (malformed ones too); the client is checked against the server and against
hand-written misbehaving servers.
"""
from __future__ import annotations

import os
import socket
import struct
import threading
import time

import pytest

from tcsc_control.c37118 import (Command, CommandFrame, ConfigFrame, DataFrame, FrameError,
                                 FrameReader, FrameType, HeaderFrame, Timestamp, crc_ccitt, decode,
                                 encode_command, encode_config, encode_data, parse_prefix)
from tcsc_control.c37118.client import ClientOptions, PdcClient
from tcsc_control.c37118.examples import example_config, example_data
from tcsc_control.c37118.server import PmuServer, ServerOptions

CFG = example_config(idcode=7, data_rate=60)


def wait_for(pred, timeout=5.0, step=0.005):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


@pytest.fixture
def logs():
    return []


@pytest.fixture
def server(logs):
    made = []

    def make(**kw):
        srv = PmuServer(CFG, ServerOptions(port=0, **kw), header='test PMU',
                        log=lambda lvl, text: logs.append((lvl, text)))
        srv.start()
        made.append(srv)
        return srv

    yield make
    for s in made:
        s.stop()


class RawPdc:
    """A PDC written with the codec only (blocking socket, timeouts)."""

    def __init__(self, port: int, rcvbuf: int = 0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.connect(('127.0.0.1', port))
        self.sock.settimeout(3.0)
        self.reader = FrameReader()
        self.frames: list[bytes] = []

    def command(self, cmd: int, idcode: int = 7) -> None:
        self.sock.sendall(encode_command(CommandFrame(idcode, Timestamp(0), cmd)))

    def read_until(self, n: int, timeout: float = 5.0) -> list[bytes]:
        end = time.monotonic() + timeout
        while len(self.frames) < n and time.monotonic() < end:
            try:
                chunk = self.sock.recv(65536)
            except socket.timeout:
                continue
            if not chunk:
                break
            self.frames += self.reader.feed(chunk)
        return self.frames

    def closed_by_peer(self, timeout: float = 3.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                chunk = self.sock.recv(65536)
            except socket.timeout:
                continue
            except ConnectionResetError:
                return True
            if not chunk:
                return True
        return False

    def close(self):
        self.sock.close()


def test_serves_cfg2_header_and_data_to_several_clients(server):
    srv = server()
    port = srv.address[1]
    pdcs = [RawPdc(port) for _ in range(3)]
    for p in pdcs:
        p.command(Command.SEND_CFG2)
        p.command(Command.SEND_HEADER)
        p.command(Command.TURN_ON, idcode=7)
    assert wait_for(lambda: srv.streaming_clients() == 3)
    sent = [example_data(CFG, k) for k in range(30)]
    for d in sent:
        srv.publish(d)
    for p in pdcs:
        got = p.read_until(32)
        assert len(got) == 32
        assert decode(got[0]) == CFG and encode_config(decode(got[0])) == encode_config(CFG)
        assert isinstance(decode(got[1]), HeaderFrame) and decode(got[1]).text == 'test PMU'
        assert got[2:] == [encode_data(d, CFG) for d in sent]        # every frame, in order
    s = srv.stats()
    assert s['frames_sent'] == 90 and s['dropped'] == 0 and s['malformed'] == 0
    assert s['latency_count'] == 90 and s['latency_p99_ms'] < 1000
    # data off is honoured: no more data frames for that client, the others still get them
    pdcs[0].command(Command.TURN_OFF)
    assert wait_for(lambda: srv.streaming_clients() == 2)
    srv.publish(example_data(CFG, 30))
    assert len(pdcs[1].read_until(33)) == 33
    pdcs[0].sock.settimeout(0.3)
    assert pdcs[0].read_until(33, timeout=0.5) == pdcs[0].frames and len(pdcs[0].frames) == 32
    # CFG-1 on request, with the CFG-1 frame type
    pdcs[2].command(Command.SEND_CFG1)
    f = decode(pdcs[2].read_until(34)[-1])
    assert isinstance(f, ConfigFrame) and f.frame_type == FrameType.CFG1
    for p in pdcs:
        p.close()


def test_max_clients_and_refusal(server):
    srv = server(max_clients=2)
    port = srv.address[1]
    a, b = RawPdc(port), RawPdc(port)
    assert wait_for(lambda: srv.stats()['clients'] == 2)
    c = RawPdc(port)
    assert c.closed_by_peer()
    assert srv.stats()['refused'] == 1 and srv.stats()['clients'] == 2
    for p in (a, b, c):
        p.close()


def test_slow_reader_is_dropped_from_not_the_others(server):
    srv = server(queue_frames=500, queue_bytes=1 << 16, sndbuf=4096)
    port = srv.address[1]
    slow, fast = RawPdc(port, rcvbuf=4096), RawPdc(port)
    for p in (slow, fast):
        p.command(Command.TURN_ON)
    assert wait_for(lambda: srv.streaming_clients() == 2)
    n = 4000
    received = []
    t = threading.Thread(target=lambda: received.extend(fast.read_until(n, timeout=30)))
    t.start()
    for k in range(n):
        srv.publish(example_data(CFG, k))
        if k % 5 == 0:                     # <= 1000 frames/s: the fast reader keeps up
            time.sleep(0.005)
    t.join(40)
    assert len(received) == n                                   # the fast client got everything
    info = {c['peer']: c for c in srv.clients()}
    slow_info = info[f'127.0.0.1:{slow.sock.getsockname()[1]}']
    assert slow_info['drops'] > 0 and slow_info['queued'] <= 500  # bounded, counted
    assert info[f'127.0.0.1:{fast.sock.getsockname()[1]}']['drops'] == 0
    assert srv.stats()['dropped'] == slow_info['drops']
    # what the slow client does read is whole, valid, in order (drops remove whole frames)
    slow.sock.settimeout(0.2)
    got = slow.read_until(n, timeout=0.6)
    ks = [decode(f, CFG).pmus[0].analogs[0] - 1234 for f in got]
    assert ks == sorted(ks) and len(got) < n
    for p in (slow, fast):
        p.close()


def _frame(ftype: int, body: bytes, idcode: int = 7, size: int | None = None) -> bytes:
    head = struct.pack('>BBHHII', 0xAA, (ftype << 4) | 2, size or 16 + len(body), idcode, 0, 0)
    msg = head + body
    return msg + struct.pack('>H', crc_ccitt(msg))


MALFORMED = {
    'bad_sync': b'\x55\xaa' + bytes(20),
    'framesize_too_large': _frame(4, b'\x00\x02', size=5000)[:20],
    'framesize_too_small': b'\xaa\x42\x00\x08' + bytes(10),
    'crc_mismatch': _frame(4, b'\x00\x02')[:-1] + b'\x00',
    'unknown_frame_type': b'\xaa\x72\x00\x12' + bytes(14),
    'unexpected_frame': encode_config(CFG)[:0] + _frame(1, b'hello!'),      # a header frame
    'truncated': _frame(4, b'\x00\x02')[:9],                                # then the peer closes
}


@pytest.mark.parametrize('reason', sorted(MALFORMED))
def test_malformed_input_is_counted_and_closes_only_that_connection(server, logs, reason):
    srv = server()
    port = srv.address[1]
    good = RawPdc(port)
    good.command(Command.TURN_ON)
    assert wait_for(lambda: srv.streaming_clients() == 1)
    bad = RawPdc(port)
    bad.sock.sendall(MALFORMED[reason])
    if reason == 'truncated':
        bad.sock.shutdown(socket.SHUT_WR)
    assert bad.closed_by_peer(), 'the server kept a malformed connection open'
    assert wait_for(lambda: srv.malformed.get(reason) == 1), dict(srv.malformed)
    assert any(reason in text and lvl == 'warning' for lvl, text in logs)
    srv.publish(example_data(CFG, 1))                    # the others are still served
    assert len(good.read_until(1)) == 1
    assert srv.stats()['clients'] == 1
    bad.close()
    good.close()


def test_malformed_logging_is_throttled(server, logs):
    srv = server(log_period_s=60.0)
    port = srv.address[1]
    for _ in range(5):
        p = RawPdc(port)
        p.sock.sendall(MALFORMED['crc_mismatch'])
        assert p.closed_by_peer()
        p.close()
    assert wait_for(lambda: srv.malformed['crc_mismatch'] == 5)
    assert sum('crc_mismatch' in text for lvl, text in logs if lvl == 'warning') == 1
    assert srv.stats()['log_suppressed'] >= 4


def test_handshake_and_idle_timeouts(server):
    srv = server(handshake_timeout_s=0.3, idle_timeout_s=0.6)
    port = srv.address[1]
    silent = RawPdc(port)
    t0 = time.monotonic()
    assert silent.closed_by_peer(3.0)
    assert 0.25 < time.monotonic() - t0 < 2.0
    talker = RawPdc(port)
    talker.command(Command.SEND_CFG2)                    # handshake done, then nothing: idle
    assert talker.closed_by_peer(3.0)
    s = srv.stats()
    assert s['handshake_timeouts'] == 1 and s['idle_timeouts'] == 1
    silent.close()
    talker.close()


def test_unknown_commands_and_foreign_idcodes_are_counted(server):
    srv = server()
    p = RawPdc(srv.address[1])
    p.command(Command.SEND_CFG3)
    p.command(0x00FF)
    p.command(Command.SEND_CFG2, idcode=1)               # pyPMU's PDC sends its own id
    assert len(p.read_until(1)) == 1
    s = srv.stats()
    assert s['commands_ignored'] == 2 and s['foreign_idcode'] == 1 and s['configs_sent'] == 1
    p.close()
    strict = server(strict_idcode=True)
    q = RawPdc(strict.address[1])
    q.command(Command.SEND_CFG2, idcode=1)
    q.command(Command.SEND_HEADER, idcode=7)
    got = q.read_until(1)
    assert isinstance(decode(got[0]), HeaderFrame) and strict.stats().get('configs_sent', 0) == 0
    q.close()


def test_options_are_checked():
    for kw, text in [({'port': 70000}, 'port'), ({'max_clients': 0}, 'max_clients'),
                     ({'idle_timeout_s': 0}, 'idle_timeout_s'), ({'queue_bytes': 10}, 'queue_bytes')]:
        with pytest.raises(ValueError, match=text):
            PmuServer(CFG, ServerOptions(**kw))
    with pytest.raises(ValueError, match='backoff_max_s'):
        PdcClient(ClientOptions(backoff_initial_s=5, backoff_max_s=1), lambda f, c: None)


def test_bind_failure_is_a_clear_error(server):
    srv = server()
    with pytest.raises(OSError, match=f'cannot listen on 127.0.0.1:{srv.address[1]}'):
        PmuServer(CFG, ServerOptions(port=srv.address[1])).start()


# ------------------------------------------------------------------------------------- client
def make_client(port, got, logs=None, **kw):
    opts = dict(port=port, idcode=7, backoff_initial_s=0.05, backoff_max_s=0.4,
                handshake_timeout_s=1.0)
    opts.update(kw)
    return PdcClient(ClientOptions(**opts), lambda f, c: got.append(f),
                     log=(lambda lvl, t: logs.append((lvl, t))) if logs is not None else None)


def test_client_streams_from_the_server(server):
    srv = server()
    got: list[DataFrame] = []
    cl = make_client(srv.address[1], got)
    cl.start()
    try:
        assert wait_for(lambda: srv.streaming_clients() == 1)
        sent = [example_data(CFG, k) for k in range(20)]
        for d in sent:
            srv.publish(d)
        assert wait_for(lambda: len(got) == 20)
        assert [encode_data(f, CFG) for f in got] == [encode_data(d, CFG) for d in sent]
        # the header is requested after the first data frame: its answer may follow the burst
        assert wait_for(lambda: cl.header is not None)
        assert cl.config == CFG and cl.header.text == 'test PMU' and cl.state == 'streaming'
    finally:
        cl.stop()
    assert wait_for(lambda: srv.stats()['clients'] == 0)


def test_client_reconnects_with_exponential_backoff():
    probe = socket.socket()
    probe.bind(('127.0.0.1', 0))
    port = probe.getsockname()[1]
    probe.close()                                # nothing listens there now
    got: list = []
    cl = make_client(port, got, backoff_initial_s=0.05, backoff_max_s=0.4, backoff_factor=2.0)
    cl.start()
    srv = None
    try:
        assert wait_for(lambda: cl.counters['connect_failures'] >= 4)
        assert cl.backoff_s == pytest.approx(0.4)              # 0.05 -> 0.1 -> 0.2 -> 0.4 (cap)
        srv = PmuServer(CFG, ServerOptions(port=port))
        srv.start()
        assert wait_for(lambda: srv.streaming_clients() == 1, timeout=5)
        srv.publish(example_data(CFG, 0))
        assert wait_for(lambda: len(got) == 1)
        assert cl.backoff_s == 0.05                            # reset by a session with data
        # the server goes away and comes back: the client reconnects by itself
        srv.stop()
        assert wait_for(lambda: cl.counters['peer_closed'] + cl.counters['receive_errors'] >= 1)
        srv = PmuServer(CFG, ServerOptions(port=port))
        srv.start()
        assert wait_for(lambda: srv.streaming_clients() == 1, timeout=5)
        srv.publish(example_data(CFG, 1))
        assert wait_for(lambda: len(got) == 2)
        assert cl.counters['connects'] == 2
    finally:
        cl.stop()
        if srv is not None:
            srv.stop()


class FakePmu:
    """A hand-written misbehaving server: answers the first command with ``script`` bytes, then
    (``close``) closes; counts its connections."""

    def __init__(self, script: bytes, close: bool = True):
        self.lst = socket.socket()
        self.lst.bind(('127.0.0.1', 0))
        self.lst.listen(4)
        self.lst.settimeout(0.2)
        self.port = self.lst.getsockname()[1]
        self.script, self.close = script, close
        self.connections = 0
        self.received = bytearray()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                c, _ = self.lst.accept()
            except socket.timeout:
                continue
            self.connections += 1
            threading.Thread(target=self._serve, args=(c,), daemon=True).start()

    def _serve(self, c):
        c.settimeout(1.0)
        try:
            self.received += c.recv(4096)
            c.sendall(self.script)
            if not self.close:
                self._stop.wait(3.0)
        except OSError:
            pass
        c.close()

    def stop(self):
        self._stop.set()
        self.thread.join(2)
        self.lst.close()


@pytest.mark.parametrize('what', ['mid_frame', 'bad_crc', 'absurd_config', 'bad_sync'])
def test_client_counts_malformed_input_and_reconnects(what, logs):
    cfg_bytes = encode_config(CFG)
    data = encode_data(example_data(CFG, 0), CFG)
    bad_cfg = bytearray(cfg_bytes)
    bad_cfg[18:20] = struct.pack('>H', 4000)                   # NUM_PMU 4000 in a 300-byte frame
    bad_cfg[-2:] = struct.pack('>H', crc_ccitt(bytes(bad_cfg[:-2])))
    script = {'mid_frame': cfg_bytes + data[:25],
              'bad_crc': cfg_bytes + data[:-1] + bytes([data[-1] ^ 1]),
              'absurd_config': bytes(bad_cfg),
              'bad_sync': cfg_bytes + b'\x00' + data}[what]
    reason = {'mid_frame': 'truncated', 'bad_crc': 'crc_mismatch', 'absurd_config': 'bad_config',
              'bad_sync': 'bad_sync'}[what]
    fake = FakePmu(script, close=what == 'mid_frame')
    got: list = []
    cl = make_client(fake.port, got, logs)
    cl.start()
    try:
        assert wait_for(lambda: cl.malformed[reason] >= 2, timeout=10), (cl.stats(), logs)
        assert fake.connections >= 2                            # it reconnected
        assert any(reason in t for _, t in logs)
        assert decode(bytes(fake.received[:18])).command == Command.SEND_CFG2
    finally:
        cl.stop()
        fake.stop()


def test_client_refuses_a_mismatching_configuration_with_its_message(server, logs):
    srv = server()
    got: list = []

    def refuse(cfg):
        raise ValueError(f'station {cfg.pmus[0].station_name!r} is not a PMU of the case')

    cl = PdcClient(ClientOptions(port=srv.address[1], idcode=7, backoff_initial_s=0.05,
                                 backoff_max_s=0.1), lambda f, c: got.append(f), on_config=refuse,
                   log=lambda lvl, t: logs.append((lvl, t)))
    cl.start()
    try:
        assert wait_for(lambda: cl.counters['config_refused'] >= 2)
        assert "station 'BUS 3 PMU' is not a PMU of the case" in cl.last_error
        assert any(lvl == 'error' and 'configuration refused' in t for lvl, t in logs)
        assert srv.streaming_clients() == 0 and not got      # data never turned on
    finally:
        cl.stop()


def test_client_handshake_timeout_when_no_cfg2_comes():
    fake = FakePmu(b'', close=False)
    cl = make_client(fake.port, [], handshake_timeout_s=0.3)
    cl.start()
    try:
        assert wait_for(lambda: cl.counters['handshake_timeouts'] >= 1, timeout=5)
    finally:
        cl.stop()
        fake.stop()


# ------------------------------------------------------------------------------------- fuzz
hypothesis = pytest.importorskip('hypothesis')
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_VALID_CMDS = [encode_command(CommandFrame(7, Timestamp(0), c)) for c in
               (Command.SEND_CFG2, Command.SEND_HEADER, Command.TURN_ON, Command.TURN_OFF)]
_chunks = st.lists(st.one_of(st.binary(max_size=40), st.sampled_from(_VALID_CMDS),
                             st.sampled_from(_VALID_CMDS).map(lambda b: b[:-1] + bytes([b[-1] ^ 0x5A])),
                             st.sampled_from(_VALID_CMDS).map(lambda b: b[:7])),
                   min_size=1, max_size=6)


def _only_command_frames(stream: bytes) -> bool:
    pos = 0
    while pos < len(stream):
        try:
            pre = parse_prefix(stream[pos:pos + 4], max_frame_size=1024)
            if not isinstance(decode(stream[pos:pos + pre.size], max_frame_size=1024), CommandFrame):
                return False
        except FrameError:
            return False
        pos += pre.size
    return True


@pytest.fixture(scope='module')
def fuzz_server():
    srv = PmuServer(CFG, ServerOptions(port=0, max_clients=64, handshake_timeout_s=5.0))
    srv.start()
    yield srv
    srv.stop()


@settings(max_examples=int(os.environ.get('TCSC_WAC_FUZZ_EXAMPLES', '60')) // 2 or 1, deadline=None,
          database=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(chunks=_chunks)
def test_any_client_bytes_leave_the_server_serving(fuzz_server, chunks):
    """Arbitrary bytes (and valid, corrupted and cut command frames) from a client: the server
    answers, or closes that connection and counts it; it never stops serving a good client, and
    a connection it keeps open has sent only valid commands."""
    srv = fuzz_server
    before = sum(srv.malformed.values())
    p = RawPdc(srv.address[1])
    try:
        for c in chunks:
            p.sock.sendall(c)
        p.sock.shutdown(socket.SHUT_WR)
        p.closed_by_peer(3.0)
    except OSError:
        pass                                      # reset by the server: also a closed connection
    finally:
        p.close()
    assert wait_for(lambda: srv.stats()['clients'] == 0, 3.0)     # nothing left behind
    # the byte-level oracle: the stream is malformed unless it is whole command frames only
    expected = 0 if _only_command_frames(b''.join(chunks)) else 1
    assert wait_for(lambda: sum(srv.malformed.values()) - before == expected, 3.0), dict(srv.malformed)
    good = RawPdc(srv.address[1])
    good.command(Command.SEND_CFG2)
    assert decode(good.read_until(1)[0]) == CFG           # still serving
    good.close()
