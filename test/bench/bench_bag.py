"""Benchmark / soak of bag recording and analysis (run on demand, prints tables).

    .venv/bin/python test/bench/bench_bag.py                 # 120 s soak + callback cost + 1 h analysis
    .venv/bin/python test/bench/bench_bag.py --soak-s 600    # the 10-minute soak of the issue
    .venv/bin/python test/bench/bench_bag.py --only soak|callback|analysis

1. Soak: a publisher process sends a 12-double Float64MultiArray (t_s, sample, 10 speeds) at
   1 kHz to a ``tcsc_recorder`` process for ``--soak-s`` seconds; the recorder's CPU (% of one
   core) and resident memory are sampled from /proc every ``--sample-s``; at the end the bag is
   read back and the messages lost (published − recorded, and gaps in the sample index) counted.
2. Callback cost: time spent on the subscription-callback side per message when the callback
   enqueues to the writer thread (what the recorder does) versus writing to the bag inline
   (the mcap writer flushes a 1 MiB chunk every few thousand messages: the inline tail).
3. Analysis: a synthetic ``--analysis-hours`` h, 60 Hz run (angles, speeds, phasors, command) is
   written and ``tcsc_analyze`` (read + decode through msg_defs + metrics) is timed.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))  # the test fixtures

from tcsc_ros.env import apply_network_defaults  # noqa: E402

PUBLISHER = r'''
import sys, time
from tcsc_ros.env import apply_network_defaults
apply_network_defaults()
import rclpy
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray
from msg_defs.contract import ROTOR_SPEEDS, encode
from tcsc_ros.qos import MEASUREMENT_QOS
rate, duration = float(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = Node('bench_bag_publisher')
pub = node.create_publisher(Float64MultiArray, ROTOR_SPEEDS.name, MEASUREMENT_QOS)
t0 = time.monotonic() + 30
while pub.get_subscription_count() == 0 and time.monotonic() < t0:
    time.sleep(0.01)
time.sleep(1.0)                    # let the recorder's reader match the writer too
msg = encode(ROTOR_SPEEDS, 0.0, 0, [1.0] * 10)
period = 1.0 / rate
n = int(duration * rate)
start = time.monotonic()
late = 0
for k in range(n):
    target = start + k * period
    now = time.monotonic()
    if target > now:
        time.sleep(target - now)
    elif now - target > 0.01:
        late += 1
    msg.data[0] = k * period
    msg.data[1] = float(k)
    pub.publish(msg)
elapsed = time.monotonic() - start
time.sleep(0.5)
print(n, elapsed, late, flush=True)
node.destroy_node()
rclpy.shutdown()
'''


def _proc_sample(pid: int) -> tuple[float, int]:
    """(utime + stime in s, RSS in kB) of ``pid``."""
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    ticks = os.sysconf('SC_CLK_TCK')
    cpu = (int(fields[11]) + int(fields[12])) / ticks
    rss = 0
    with open(f'/proc/{pid}/status') as fh:
        for line in fh:
            if line.startswith('VmRSS:'):
                rss = int(line.split()[1])
    return cpu, rss


def soak(duration_s: float, rate_hz: float, sample_s: float, workdir: Path) -> None:
    from tcsc_control.bag.reader import read_run
    env = apply_network_defaults(env=dict(os.environ))
    env.setdefault('PYTHONUNBUFFERED', '1')
    bag = workdir / 'soak_bag'
    rec = subprocess.Popen([sys.executable, '-m', 'tcsc_control.bag.recorder_node', '--ros-args',
                            '-p', f'output:={bag}', '-p', 'topics:=[grid/rotor_speeds]'],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env,
                           cwd=ROOT)
    pub = subprocess.Popen([sys.executable, '-c', PUBLISHER, str(rate_hz), str(duration_s)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                           cwd=ROOT)
    rows = []
    t0 = time.monotonic()
    cpu0, _ = _proc_sample(rec.pid)
    last_t, last_cpu = t0, cpu0
    try:
        while pub.poll() is None:
            time.sleep(sample_s)
            now = time.monotonic()
            cpu, rss = _proc_sample(rec.pid)
            rows.append((now - t0, 100.0 * (cpu - last_cpu) / (now - last_t), rss / 1024.0))
            last_t, last_cpu = now, cpu
        out, err = pub.communicate()
        if pub.returncode != 0:
            raise SystemExit(f'publisher failed: {err}')
        n_pub, elapsed, late = out.split()
        time.sleep(1.0)
        rec.send_signal(signal.SIGINT)
        _, rec_err = rec.communicate(timeout=60)
    finally:
        for p in (pub, rec):
            if p.poll() is None:
                p.kill()
                p.wait()
    run = read_run(bag, required=('grid/rotor_speeds',))
    s = run.series['grid/rotor_speeds']
    n_pub = int(n_pub)
    print(f'\n## Soak: {rate_hz:.0f} Hz x {duration_s:.0f} s, 12-double array, across processes')
    print(f'publisher: {n_pub} messages in {float(elapsed):.2f} s ({n_pub / float(elapsed):.1f} Hz), '
          f'{late} sent >10 ms late')
    print('| t (s) | recorder CPU (% of a core) | recorder RSS (MiB) |')
    print('|---:|---:|---:|')
    step = max(1, len(rows) // 12)
    for t, cpu, rss in rows[::step] + ([rows[-1]] if rows and (len(rows) - 1) % step else []):
        print(f'| {t:.0f} | {cpu:.1f} | {rss:.1f} |')
    body = [r for r in rows if r[0] > 5.0] or rows
    rss = [r[2] for r in body]
    print(f'CPU mean {statistics.fmean(r[1] for r in body):.1f} %, RSS first/last/max '
          f'{rss[0]:.1f}/{rss[-1]:.1f}/{max(rss):.1f} MiB')
    print('| published | recorded | lost | gaps in sample index | duplicates | bag size (MiB) |')
    print('|---:|---:|---:|---:|---:|---:|')
    size = sum(f.stat().st_size for f in bag.iterdir()) / 2**20
    print(f'| {n_pub} | {s.count} | {n_pub - s.count} | {s.missing_samples()} | '
          f'{s.duplicate_samples()} | {size:.1f} |')
    print(rec_err.strip().splitlines()[-1] if rec_err.strip() else '')


def callback_cost(n: int, workdir: Path) -> None:
    from msg_defs.contract import ROTOR_SPEEDS
    from fixtures.synthetic_bag import array_cdr
    from tcsc_control.bag.writer import BagWriter, ThreadedBagWriter
    data = array_cdr(ROTOR_SPEEDS, 0.0, 0, [1.0] * 10)
    topic = '/grid/rotor_speeds'
    results = []
    for mode in ('inline', 'queue'):
        path = workdir / f'cb_{mode}'
        w = BagWriter(path)
        if mode == 'queue':
            tw = ThreadedBagWriter(w)
            tw.add_topic(topic, 'std_msgs/msg/Float64MultiArray')
            tw.start()
            call = tw.submit
        else:
            w.add_topic(topic, 'std_msgs/msg/Float64MultiArray')
            call = w.write
        times = []
        pc = time.perf_counter_ns
        period = 1e-3 / 4  # 4 kHz offered load, so the writer thread runs concurrently
        start = time.perf_counter()
        for k in range(n):
            target = start + k * period
            while time.perf_counter() < target:
                pass
            t = pc()
            call(topic, k, data)
            times.append(pc() - t)
        if mode == 'queue':
            stats = tw.stop()
            assert stats.written == n and stats.dropped == 0, stats
        else:
            w.close()
        times.sort()
        results.append((mode, times[len(times) // 2] / 1e3, times[int(len(times) * 0.999)] / 1e3,
                        times[-1] / 1e3))
    print(f'\n## Callback-side cost per message ({n} messages of {len(data)} B)')
    print('| path | median (µs) | p99.9 (µs) | max (µs) |')
    print('|---|---:|---:|---:|')
    for mode, med, p999, mx in results:
        print(f'| {mode} | {med:.1f} | {p999:.1f} | {mx:.1f} |')


def analysis(hours: float, workdir: Path) -> None:
    from tcsc_control.bag.analyze import analyze_bags
    from fixtures.synthetic_bag import write_synthetic_run
    path = workdir / 'hour_bag'
    t = time.perf_counter()
    write_synthetic_run(path, duration_s=hours * 3600.0, rate_hz=60.0)
    t_write = time.perf_counter() - t
    t = time.perf_counter()
    result = analyze_bags([str(path)])
    t_total = time.perf_counter() - t
    n = sum(result['runs'][0]['messages'].values())
    size = sum(f.stat().st_size for f in path.iterdir()) / 2**20
    print(f'\n## Analysis of a synthetic {hours:g} h, 60 Hz run')
    print('| messages | bag (MiB) | write (s) | analyze (s) | µs per message |')
    print('|---:|---:|---:|---:|---:|')
    print(f'| {n} | {size:.0f} | {t_write:.1f} | {t_total:.1f} | {1e6 * t_total / n:.1f} |')


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument('--soak-s', type=float, default=120.0)
    p.add_argument('--rate-hz', type=float, default=1000.0)
    p.add_argument('--sample-s', type=float, default=5.0)
    p.add_argument('--callback-n', type=int, default=40_000)
    p.add_argument('--analysis-hours', type=float, default=1.0)
    p.add_argument('--only', choices=['soak', 'callback', 'analysis'])
    p.add_argument('--keep', action='store_true', help='keep the bags (prints the folder)')
    args = p.parse_args(argv)
    apply_network_defaults()
    workdir = Path(tempfile.mkdtemp(prefix='bench_bag_'))
    try:
        if args.only in (None, 'callback'):
            callback_cost(args.callback_n, workdir)
        if args.only in (None, 'soak'):
            soak(args.soak_s, args.rate_hz, args.sample_s, workdir)
        if args.only in (None, 'analysis'):
            analysis(args.analysis_hours, workdir)
    finally:
        if args.keep:
            print(f'bags kept in {workdir}')
        else:
            shutil.rmtree(workdir, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
