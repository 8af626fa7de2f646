"""Interoperability: Wireshark's ``synphasor`` dissector reads the frames this codec writes.

A pcap file of one TCP conversation on port 4712 (handshake, commands, CFG-2, CFG-1, header, data
frames: one per segment, three in one segment, one split over two segments) is written with the
stdlib (tcsc_control.c37118.pcap) and read back by ``tshark -T pdml``; no capture or network
traffic.  Every frame must come out as ``synphasor`` with a correct checksum and no malformed or
checksum expert info, with the values that were encoded.  Skipped when tshark is not installed
(Debian: ``apt-get install -y tshark``).
"""
from __future__ import annotations

import math
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET

import pytest

from tcsc_control.c37118 import (Command, CommandFrame, ConfigFrame, DataFrame, FrameType,
                                 HeaderFrame, Stat, Timestamp, decode, encode, encode_config)
from tcsc_control.c37118.examples import EXAMPLE_SOC, example_data, example_pdc_config
from tcsc_control.c37118.pcap import Segment, write_tcp_session

TSHARK = shutil.which('tshark')
pytestmark = pytest.mark.skipif(TSHARK is None, reason='tshark not installed (apt-get install -y '
                                                        'tshark); Wireshark interop not checked')

PHASOR_RE = re.compile(r'Phasor #\d+: "(?P<name>.*?)",\s*(?P<mag>-?[\d.]+)(?P<unit>[VA])'
                       r'\s*\u2220\s*(?P<deg>-?[\d.]+)\u00b0')
STATION_RE = re.compile(r'Station #\d+: "(?P<name>.*)"$')
ANALOG_RE = re.compile(r'Analog value #\d+: ".*?",\s*(?P<value>-?[\d.]+)')


def build_session(tmp_path):
    cfg = example_pdc_config()
    t0 = Timestamp(EXAMPLE_SOC, 0, time_quality=0)
    frames: list[tuple[bool, object, bytes]] = []    # (from_server, frame, bytes)

    def add(from_server, frame, config=None):
        frames.append((from_server, frame, encode(frame, config)))

    add(False, CommandFrame(cfg.idcode, t0, Command.SEND_CFG2))
    add(True, cfg)
    add(True, ConfigFrame(**{**cfg.__dict__, 'frame_type': FrameType.CFG1,
                             'time': Timestamp(EXAMPLE_SOC, 250_000, leap_second_pending=True,
                                               time_quality=0x5)}))
    add(False, CommandFrame(cfg.idcode, t0, Command.SEND_HEADER))
    add(True, HeaderFrame(cfg.idcode, t0, 'tcsc_wac C37.118.2 codec, example PDC, 3 PMUs'))
    add(False, CommandFrame(cfg.idcode, t0, Command.EXTENDED, b'\x00\x2a\xbe\xef'))
    add(False, CommandFrame(cfg.idcode, t0, Command.TURN_ON))
    for k in range(8):
        add(True, example_data(cfg, k), cfg)
    flagged = example_data(cfg, 8, stat=Stat(trigger=True, config_change=True, time_quality=3,
                                             unlocked_time=1, trigger_reason=2))
    add(True, DataFrame(flagged.idcode, Timestamp(flagged.time.soc, 123_456,
                                                  leap_second_occurred=True, time_quality=0x3),
                        flagged.pmus), cfg)
    add(False, CommandFrame(cfg.idcode, t0, Command.TURN_OFF))

    segs = []
    data_idx = [i for i, (_, f, _) in enumerate(frames) if isinstance(f, DataFrame)]
    i = 0
    while i < len(frames):
        srv, _, b = frames[i]
        t = 0.01 * i
        if i == data_idx[2]:               # three data frames in one segment
            segs.append(Segment(srv, b + frames[i + 1][2] + frames[i + 2][2], t))
            i += 3
            continue
        if i == data_idx[5]:               # one data frame over two segments
            segs += [Segment(srv, b[:37], t), Segment(srv, b[37:], t + 0.001)]
        else:
            segs.append(Segment(srv, b, t))
        i += 1
    path = tmp_path / 'c37118.pcap'
    write_tcp_session(str(path), segs)
    return cfg, frames, path


def run_tshark(path):
    cmd = [TSHARK, '-n', '-r', str(path), '-o', 'tcp.check_checksum:TRUE',
           '-o', 'ip.check_checksum:TRUE', '-d', 'tcp.port==4712,synphasor', '-T', 'pdml']
    out = subprocess.run(cmd, capture_output=True, timeout=120, check=True)
    return ET.fromstring(out.stdout)


def fields_of(proto):
    out: dict[str, list[ET.Element]] = {}
    for f in proto.iter('field'):
        out.setdefault(f.get('name'), []).append(f)
    return out


def show(fields, name, i=0):
    return fields[name][i].get('show')


def test_tshark_decodes_every_frame(tmp_path):
    cfg, frames, path = build_session(tmp_path)
    root = run_tshark(path)
    version = subprocess.run([TSHARK, '--version'], capture_output=True, text=True).stdout
    print(version.splitlines()[0])

    protos = []
    for pkt in root.iter('packet'):
        names = [p.get('name') for p in pkt.findall('proto')]
        assert '_ws.malformed' not in names, names
        for p in pkt.findall('proto'):
            if p.get('name') == 'tcp':
                f = fields_of(p)
                assert show(f, 'tcp.checksum.status') == '1'            # good
            if p.get('name') == 'ip':
                assert show(fields_of(p), 'ip.checksum.status') == '1'
        protos += [p for p in pkt.findall('proto') if p.get('name') == 'synphasor']
    assert len(protos) == len(frames), f'tshark dissected {len(protos)} of {len(frames)} frames'
    print(f'tshark dissected {len(protos)} synphasor frames')

    for proto, (_, frame, raw) in zip(protos, frames):
        f = fields_of(proto)
        experts = [e.get('showname') for e in proto.iter('field') if e.get('name') == '_ws.expert']
        assert not experts, (type(frame).__name__, experts)
        assert '[correct]' in proto.get('showname'), proto.get('showname')
        assert show(f, 'synphasor.checksum.status') == '1'
        assert int(show(f, 'synphasor.checksum'), 16) == int.from_bytes(raw[-2:], 'big')
        assert int(show(f, 'synphasor.frsize')) == len(raw)
        assert int(show(f, 'synphasor.sync'), 16) == int.from_bytes(raw[:2], 'big')
        assert int(show(f, 'synphasor.version')) == 2
        assert int(show(f, 'synphasor.idcode_stream_source')) == frame.idcode
        assert int(f['synphasor.soc'][0].get('value'), 16) == frame.time.soc
        assert int(show(f, 'synphasor.fracsec_raw')) == frame.time.fracsec
        assert int(show(f, 'synphasor.timeqal.timequalindic'), 16) == frame.time.time_quality
        assert show(f, 'synphasor.timeqal.lspend') == str(int(frame.time.leap_second_pending))
        assert show(f, 'synphasor.timeqal.lsocc') == str(int(frame.time.leap_second_occurred))

        if isinstance(frame, CommandFrame):
            assert int(show(f, 'synphasor.command'), 0) == frame.command
        elif isinstance(frame, ConfigFrame):
            assert int(show(f, 'synphasor.conf.timebase')) == frame.time_base
            assert int(show(f, 'synphasor.conf.numpmu')) == len(frame.pmus)
            assert int(show(f, 'synphasor.rate_of_transmission')) == frame.data_rate
            stations = [m['name'].rstrip() for m in (STATION_RE.match(x.get('show') or '')
                                                      for x in proto.iter('field')) if m]
            assert stations == [p.station_name for p in frame.pmus]
            assert [int(x.get('show')) for x in f['synphasor.idcode_data_source']] == [
                p.idcode for p in frame.pmus]
            assert [int(x.get('show')) for x in f['synphasor.num_phasors']] == [
                len(p.phasors) for p in frame.pmus]
            assert [int(x.get('show')) for x in f['synphasor.conf.cfgcnt']] == [
                p.cfgcnt for p in frame.pmus]
            factors = [int(x.get('value'), 16) for x in f['synphasor.conversion_factor']]
            assert factors == [c.phunit for p in frame.pmus for c in p.phasors]
            assert [x.get('show').rstrip() for x in f['synphasor.channel_name']] == [
                n for p in frame.pmus for n in p.channel_names]
        elif isinstance(frame, DataFrame):
            # compare with what was sent on the wire (integer phasors are quantized)
            check_data_values(f, decode(raw, cfg), cfg)


def check_data_values(f, frame: DataFrame, cfg: ConfigFrame):
    phasors = [PHASOR_RE.search(x.get('showname')) for x in f['synphasor.phasor']]
    assert all(phasors), [x.get('showname') for x in f['synphasor.phasor']]
    want = [(ch, ph) for p, d in zip(cfg.pmus, frame.pmus)
            for ch, ph in zip(p.phasors, d.phasors)]
    assert len(phasors) == len(want)
    for m, (ch, ph) in zip(phasors, want):
        assert m['name'].rstrip() == ch.name
        assert m['unit'] == ('A' if ch.kind else 'V')
        # Wireshark prints 3 decimals and degrees; the integer grid is PHUNIT x 1e-5 per bit
        assert float(m['mag']) == pytest.approx(ph.magnitude, rel=2e-6, abs=2e-3)
        assert float(m['deg']) == pytest.approx(math.degrees(ph.angle), abs=2e-3)
    statuses = [int(x.get('show'), 0) for x in f['synphasor.data.status']]
    assert len(statuses) == len(cfg.pmus)
    tq = [int(x.get('show'), 0) for x in f['synphasor.data.pmu_tq']]
    trig = [int(x.get('show'), 0) for x in f['synphasor.data.trigger_reason']]
    unlock = [int(x.get('show'), 0) for x in f['synphasor.data.t_unlock']]
    for i, d in enumerate(frame.pmus):
        assert tq[i] == d.stat.time_quality and trig[i] == d.stat.trigger_reason
        assert unlock[i] == d.stat.unlocked_time
        assert show(f, 'synphasor.data.trigger', i) == str(int(d.stat.trigger))
        assert show(f, 'synphasor.data.CFGchange', i) == str(int(d.stat.config_change))
    ints = iter(f.get('synphasor.frequency_deviation_from_nominal', []))
    floats = iter(f.get('synphasor.actual_frequency_value', []))
    rocofs = [float(x.get('show')) for x in f['synphasor.rate_change_frequency']]
    for i, (p, d) in enumerate(zip(cfg.pmus, frame.pmus)):
        if p.format.freq_float:
            assert float(next(floats).get('show')) == pytest.approx(d.frequency, abs=1e-3)
        else:
            assert int(next(ints).get('show')) == round((d.frequency - p.nominal_frequency) * 1e3)
        assert rocofs[i] == pytest.approx(d.rocof, abs=1e-3)
    analogs = [float(ANALOG_RE.search(x.get('showname'))['value'])
               for x in f.get('synphasor.analog_value', [])]
    assert analogs == pytest.approx([a for d in frame.pmus for a in d.analogs], abs=1e-3)
    digitals = [int(x.get('show'), 16) for x in f.get('synphasor.digital_status_word', [])]
    assert digitals == [w for d in frame.pmus for w in d.digitals]
    assert int(show(f, 'synphasor.data.conf_frame')) > 0        # matched our CFG-2


def test_tshark_flags_a_bad_checksum(tmp_path):
    """The check above is not vacuous: a corrupted CHK is reported by the dissector."""
    cfg = example_pdc_config()
    b = bytearray(encode_config(cfg))
    b[-1] ^= 0xFF
    path = tmp_path / 'bad.pcap'
    write_tcp_session(str(path), [Segment(True, bytes(b))])
    root = run_tshark(path)
    protos = [p for p in root.iter('proto') if p.get('name') == 'synphasor']
    assert len(protos) == 1
    assert show(fields_of(protos[0]), 'synphasor.checksum.status') == '0'    # bad
    assert any(e.get('name') == '_ws.expert' for e in protos[0].iter('field'))


# ------------------------------------------------------------------------------------------------
# live capture: a real server session on the loopback interface


def _live_capture(port: int, path, ready_timeout: float = 20.0):
    """Start ``tshark -i lo -f 'tcp port P' -w path``; returns the process once it captures, or
    skips when capturing needs privileges this user lacks."""
    import time

    proc = subprocess.Popen([TSHARK, '-i', 'lo', '-f', f'tcp port {port}', '-w', str(path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + ready_timeout
    err = ''
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        err += line
        if 'Capturing on' in line:
            time.sleep(1.0)        # dumpcap reports before its filter is live: give it a moment
            return proc
        if proc.poll() is not None:
            break
    proc.kill()
    proc.wait()
    pytest.skip(f'live capture on lo unavailable (needs CAP_NET_RAW): {err.strip()[-300:]}')


def test_live_loopback_capture_of_a_server_session_decodes_every_frame(tmp_path):
    """tcsc_pmu_server's protocol class serving the four-machine case's PMU stream (real
    simulator frames) to a PdcClient and a raw PDC over 127.0.0.1, captured live on lo: tshark
    dissects every frame as synphasor, CRC correct, no expert info, values equal to what was sent."""
    import signal
    import socket
    import time

    import numpy as np

    from tcsc_control.c37118 import Command, FrameReader, encode_command, encode_data
    from tcsc_control.c37118.client import ClientOptions, PdcClient
    from tcsc_control.c37118.mapping import StreamLayout
    from tcsc_control.c37118.server import PmuServer, ServerOptions
    from tcsc_sim.events import Scenario as Scen
    from tcsc_sim.measurement.stream import PmuStream, frame_fields
    from tcsc_sim.simulator import make_simulator

    sim = make_simulator('four_machine', Scen.from_options(fault_bus=3, fault_cycles=3.0, duration_s=1.0))
    s = sim.reset()
    stream = PmuStream(sim)
    lay = StreamLayout.from_case(sim.case, stream.placement, rate_fps=60, h_s=sim.h_s)
    cfg = lay.config()
    srv = PmuServer(cfg, ServerOptions(port=0), header='tcsc_wac live capture')
    port = srv.start()[1]
    pcap = tmp_path / 'live.pcapng'
    cap = _live_capture(port, pcap)
    got: list = []
    cl = PdcClient(ClientOptions(port=port, idcode=cfg.idcode), lambda f, c: got.append(f))
    raw = socket.create_connection(('127.0.0.1', port))
    raw.settimeout(3.0)
    published = []
    try:
        cl.start()
        raw.sendall(encode_command(CommandFrame(cfg.idcode, Timestamp(EXAMPLE_SOC), Command.SEND_CFG2)))
        raw.sendall(encode_command(CommandFrame(cfg.idcode, Timestamp(EXAMPLE_SOC), Command.TURN_ON)))
        end = time.monotonic() + 10
        while srv.streaming_clients() < 2 and time.monotonic() < end:
            time.sleep(0.01)
        assert srv.streaming_clients() == 2
        for _ in range(60):                        # one second of frames at 60 fps
            frame, _ = lay.data_frame(s.t_s, [frame_fields(f) for f in stream.frames(s)], cfg)
            srv.publish(frame)
            published.append(frame)
            s = sim.step(np.full(sim.n_tcsc, -0.05))
            time.sleep(1 / 60)
        end = time.monotonic() + 10
        while len(got) < 60 and time.monotonic() < end:
            time.sleep(0.01)
        reader, raw_frames = FrameReader(), []
        while len(raw_frames) < 61:
            raw_frames += reader.feed(raw.recv(65536))
    finally:
        raw.close()
        cl.stop()
        srv.stop()
        time.sleep(0.5)                            # let the FINs reach the capture
        cap.send_signal(signal.SIGINT)
        cap.wait(20)
    assert len(got) == 60
    assert raw_frames[1:] == [encode_data(f, cfg) for f in published]

    out = subprocess.run([TSHARK, '-n', '-r', str(pcap), '-d', f'tcp.port=={port},synphasor',
                          '-T', 'pdml'], capture_output=True, timeout=120, check=True)
    root = ET.fromstring(out.stdout)
    protos = []
    for pkt in root.iter('packet'):
        names = [p.get('name') for p in pkt.findall('proto')]
        assert '_ws.malformed' not in names, names
        protos += [p for p in pkt.findall('proto') if p.get('name') == 'synphasor']
    kinds: dict[str, int] = {}
    data_by_time = {(f.time.soc, f.time.fracsec): f for f in published}
    checked = 0
    for proto in protos:
        f = fields_of(proto)
        experts = [e.get('showname') for e in proto.iter('field') if e.get('name') == '_ws.expert']
        assert not experts, experts
        assert show(f, 'synphasor.checksum.status') == '1'
        ftype = int(show(f, 'synphasor.frtype'), 0) if 'synphasor.frtype' in f else None
        kinds[ftype] = kinds.get(ftype, 0) + 1
        if 'synphasor.phasor' in f:                # a data frame: values as published
            key = (int(f['synphasor.soc'][0].get('value'), 16), int(show(f, 'synphasor.fracsec_raw')))
            check_data_values(f, decode(encode_data(data_by_time[key], cfg), cfg), cfg)
            checked += 1
    # both clients' data frames (120), two CFG-2, one header, and every command the server got
    st = srv.stats()
    assert checked == 120, kinds
    assert (st['configs_sent'], st['headers_sent'], st['commands']) == (2, 1, 5)
    assert len(protos) == 120 + 3 + st['commands'], kinds
    print(f'live capture: {len(protos)} synphasor frames dissected, {checked} data frames checked')
