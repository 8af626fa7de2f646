"""Benchmark: the C37.118.2 server at 60 frames/s to 4 simultaneous loopback clients. One table.

    .venv/bin/python test/bench/bench_c37118.py [--duration 10] [--clients 4] [--rate 60] [--no-tshark]

Server: :class:`tcsc_control.c37118.server.PmuServer` with the four-machine case's stream (5 PMU
blocks, float polar phasors, 274-byte data frames from the simulator's PMU frames of gen3_3c),
fed at ``--rate`` frames/s from this process; ``--clients`` PdcClient instances (our client:
connect, CFG-2, data on, decode) in a separate process, so that their work does not share this
process's interpreter.  Server-side frame latency = ``publish()`` (the DataFrame handed over,
encoding included) -> the last byte of the frame accepted by that client's socket, one sample
per frame and client; p50 / p99 / max.  Target: p99 <= 5 ms.

Baseline, same run, same pacing and frames: a bare loop that ``sendall``s the same pre-encoded
bytes to the same number of plain TCP connections (raw readers in a separate process) from the
publishing thread; latency = before the first send -> after that client's ``sendall``.

tshark (unless ``--no-tshark``): a third run, the server captured live on ``lo`` (``tshark -i lo
-f 'tcp port P'``; its latency row shows the capture's cost), read back with
``-d tcp.port==P,synphasor``: data frames dissected / sent, checksum errors, malformed packets.
Target: 100 % decoded.  No assertion: numbers only.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from tcsc_control.c37118 import encode_data  # noqa: E402
from tcsc_control.c37118.mapping import StreamLayout  # noqa: E402
from tcsc_control.c37118.server import PmuServer, ServerOptions  # noqa: E402
from tcsc_sim.routines.latency import latency_summary  # noqa: E402

CLIENTS = r'''
import json, sys, threading, time
sys.path.insert(0, sys.argv[1])
mode, port, n, seconds = sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
counts = [0] * n
if mode == 'pdc':
    from tcsc_control.c37118.client import ClientOptions, PdcClient
    cls = []
    for i in range(n):
        def on_data(frame, cfg, i=i):
            counts[i] += 1
        c = PdcClient(ClientOptions(port=port, idcode=int(sys.argv[6]), request_header=False), on_data)
        c.start()
        cls.append(c)
    print('ready', flush=True)
    time.sleep(seconds)
    for c in cls:
        c.stop()
    print(json.dumps({'frames': counts, 'malformed': [c.stats()['malformed'] for c in cls]}), flush=True)
else:
    import socket
    from tcsc_control.c37118 import FrameReader
    def read(i):
        s = socket.create_connection(('127.0.0.1', port))
        r = FrameReader()
        s.settimeout(0.5)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                chunk = s.recv(65536)
            except socket.timeout:
                continue
            if not chunk:
                break
            counts[i] += len(r.feed(chunk))
    ts = [threading.Thread(target=read, args=(i,)) for i in range(n)]
    for t in ts:
        t.start()
    print('ready', flush=True)
    for t in ts:
        t.join()
    print(json.dumps({'frames': counts, 'malformed': [0] * n}), flush=True)
'''


def frames(n: int):
    """(layout, config, [DataFrame]) of ``n`` samples of gen3_3c on the four-machine case."""
    from tcsc_sim.events import Scenario
    from tcsc_sim.measurement.stream import PmuStream, frame_fields
    from tcsc_sim.simulator import make_simulator

    sim = make_simulator('four_machine', Scenario.from_options(fault_bus=3, fault_cycles=3.0,
                                                               duration_s=n / 60 + 1))
    s = sim.reset()
    stream = PmuStream(sim)
    lay = StreamLayout.from_case(sim.case, stream.placement, rate_fps=60, h_s=sim.h_s)
    cfg = lay.config()
    out = []
    for _ in range(n):
        out.append(lay.data_frame(s.t_s, [frame_fields(f) for f in stream.frames(s)], cfg)[0])
        s = sim.step(np.full(sim.n_tcsc, -0.1))
    return lay, cfg, out


def start_clients(mode: str, port: int, n: int, seconds: float, idcode: int) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, '-c', CLIENTS, str(ROOT), mode, str(port), str(n),
                          str(seconds), str(idcode)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == 'ready'
    return p


def pace(items, rate: float, fn) -> None:
    t0 = time.perf_counter()
    for k, x in enumerate(items):
        delay = t0 + k / rate - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        fn(x)


def run_server(cfg, data, clients: int, rate: float, capture: bool) -> dict:
    srv = PmuServer(cfg, ServerOptions(port=0, max_clients=clients + 2))
    port = srv.start()[1]
    cap, pcap = None, None
    if capture:
        pcap = Path(tempfile.mkdtemp()) / 'bench.pcapng'
        cap = subprocess.Popen(['tshark', '-i', 'lo', '-f', f'tcp port {port}', '-w', str(pcap)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        while 'Capturing on' not in cap.stderr.readline():
            if cap.poll() is not None:
                raise SystemExit('tshark cannot capture on lo (privileges?); use --no-tshark')
        time.sleep(1.0)
    seconds = len(data) / rate + 4.0
    proc = start_clients('pdc', port, clients, seconds, cfg.idcode)
    end = time.monotonic() + 10
    while srv.streaming_clients() < clients and time.monotonic() < end:
        time.sleep(0.01)
    t0 = time.perf_counter()
    pace(data, rate, srv.publish)
    wall = time.perf_counter() - t0
    out = json.loads(proc.stdout.readline())
    proc.wait(30)
    srv.stop()
    lat = srv.latency.values()
    res = {'latency': latency_summary(lat), 'samples': len(lat), 'wall_s': wall,
           'received': sum(out['frames']), 'client_malformed': sum(out['malformed']),
           'stats': srv.stats(), 'port': port}
    if cap is not None:
        time.sleep(0.5)
        cap.send_signal(signal.SIGINT)
        cap.wait(30)
        res['tshark'] = tshark_count(pcap, port)
    return res


def tshark_count(pcap: Path, port: int) -> dict:
    out = subprocess.run(['tshark', '-n', '-r', str(pcap), '-d', f'tcp.port=={port},synphasor',
                          '-T', 'fields', '-E', 'separator=;', '-e', 'frame.protocols',
                          '-e', 'synphasor.frtype', '-e', 'synphasor.checksum.status'],
                         capture_output=True, text=True, timeout=300, check=True).stdout
    data = bad_crc = malformed = synphasor = 0
    for line in out.splitlines():
        protos, ftypes, crcs = (line.split(';') + ['', '', ''])[:3]
        if '_ws.malformed' in protos:
            malformed += 1
        if 'synphasor' not in protos:
            continue
        for ft, crc in zip(ftypes.split(','), crcs.split(',')):
            synphasor += 1
            data += bool(ft) and int(ft, 0) == 0        # frame type (SYNC bits 6-4) 0: data
            bad_crc += crc != '1'
    return {'synphasor': synphasor, 'data': data, 'bad_crc': bad_crc, 'malformed': malformed}


def run_baseline(cfg, data, clients: int, rate: float) -> dict:
    raw = [encode_data(d, cfg) for d in data]
    lst = socket.socket()
    lst.bind(('127.0.0.1', 0))
    lst.listen(clients)
    port = lst.getsockname()[1]
    proc = start_clients('raw', port, clients, len(data) / rate + 4.0, cfg.idcode)
    conns = []
    for _ in range(clients):
        c, _ = lst.accept()
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conns.append(c)
    lat: list[float] = []

    def send(b: bytes) -> None:
        t = time.perf_counter()
        for c in conns:
            c.sendall(b)
            lat.append((time.perf_counter() - t) * 1e3)

    t0 = time.perf_counter()
    pace(raw, rate, send)
    wall = time.perf_counter() - t0
    for c in conns:
        c.close()
    out = json.loads(proc.stdout.readline())
    proc.wait(30)
    lst.close()
    return {'latency': latency_summary(lat), 'samples': len(lat), 'wall_s': wall,
            'received': sum(out['frames']), 'client_malformed': 0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=10.0, help='seconds of frames')
    ap.add_argument('--clients', type=int, default=4)
    ap.add_argument('--rate', type=float, default=60.0)
    ap.add_argument('--no-tshark', action='store_true')
    a = ap.parse_args()
    n = int(a.duration * a.rate)
    lay, cfg, data = frames(n)
    capture = not a.no_tshark and shutil.which('tshark') is not None
    base = run_baseline(cfg, data, a.clients, a.rate)
    srv = run_server(cfg, data, a.clients, a.rate, False)
    cap = run_server(cfg, data, a.clients, a.rate, True) if capture else None
    load = os.getloadavg()
    print(f'C37.118.2 server, {n} frames of {cfg.data_frame_size} bytes at {a.rate:g} fps to '
          f'{a.clients} loopback clients; load average {load[0]:.2f} {load[1]:.2f} on {os.cpu_count()} CPUs '
          '(shared machine: noisy)')
    print('| path | frames sent x clients | received | p50 (ms) | p99 (ms) | max (ms) | p99 / baseline |')
    print('|---|---|---|---|---|---|---|')
    rows = [('bare sendall (baseline)', base), ('PmuServer.publish (DataFrame)', srv)]
    if cap is not None:
        rows.append(('PmuServer.publish, tshark capturing', cap))
    for name, r in rows:
        L = r['latency']
        ratio = L['p99'] / base['latency']['p99'] if base['latency']['p99'] else float('nan')
        print(f"| {name} | {r['samples']} | {r['received']} | {L['median']:.3f} | {L['p99']:.3f} | "
              f"{L['max']:.3f} | {ratio:.1f} |")
    st = srv['stats']
    print(f"server: dropped {st['dropped']}, malformed {st['malformed']}, clients' decode errors "
          f"{srv['client_malformed']}; target p99 <= 5 ms: {'met' if srv['latency']['p99'] <= 5 else 'NOT met'}")
    if cap is not None:
        t = cap['tshark']
        sent = n * a.clients
        print(f"tshark: {t['data']} of {sent} data frames dissected as synphasor "
              f"({100 * t['data'] / sent:.1f} %), {t['synphasor']} synphasor frames in all, "
              f"{t['bad_crc']} checksum errors, {t['malformed']} malformed packets")


if __name__ == '__main__':
    main()
