"""Benchmark: the closed loop over ROS 2. Prints a table; run on demand.

    .venv/bin/python test/bench/bench_ros_loop.py [--duration 10] [--realtime-seconds 600]

Rows: lockstep in one process (SingleThreadedExecutor, EventsExecutor), lockstep across processes
(scenario runner, with and without the recorder), and realtime mode at 60 Hz across processes
(missed samples, sample-period error p99, measurement-to-command latency). The bare 60 Hz sleep
loop (no ROS) it is compared with runs twice: alone for up to 60 s before (the target's floor), and
in its own process during the realtime run, for as long (the same host stalls; it also shares the
cores with the nodes, so it is the weaker floor).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from tcsc_ros.env import apply_network_defaults  # noqa: E402

apply_network_defaults(domain_id=90)   # before numpy: BLAS pinned to one thread (in-process rows)

import numpy as np  # noqa: E402


def in_process(duration: float, executor_kind: str, policy: str) -> dict:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        common = {'case': 'four_machine', 'fault_bus': 3, 'fault_cycles': 3.0, 'duration_s': duration}
        # as tcsc_scenario runs it: no PMU frames in an ideal-measurement run
        sim = SimulatorNode(context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in dict(common, pmu_frames='off').items()])
        ctrl = CoordinatedControllerNode(context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in dict(common, policy=policy).items()])
        ex = (EventsExecutor(context=ctx) if executor_kind == 'events' else SingleThreadedExecutor(context=ctx))
        ex.add_node(sim)
        ex.add_node(ctrl)
        while not sim.started:
            ex.spin_once(timeout_sec=0.01)
        t0 = time.perf_counter()
        while not sim.done:
            ex.spin_once(timeout_sec=0.01)
        wall = time.perf_counter() - t0
        c = sim.counters()
        step = ctrl.timer.stats()
        ex.shutdown(timeout_sec=1.0)
        sim.destroy_node()
        ctrl.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    return {'row': f'lockstep, 1 process, {executor_kind} executor, {policy}', 'wall_s': wall,
            'x_realtime': duration / wall, 'missed': c['missed'], 'step_median_ms': step['median_ms'],
            'latency_median_ms': c['latency_median_ms'], 'latency_p99_ms': c['latency_p99_ms']}


def across_processes(duration: float, record: bool, mode: str = 'lockstep', policy: str = 'coordinated') -> dict:
    from tcsc_control.scenario_runner import build_parser, run

    with tempfile.TemporaryDirectory() as tmp:
        argv = ['--duration', str(duration), '--mode', mode, '--controller', policy, '--out', tmp,
                '--domain-id', os.environ.get('ROS_DOMAIN_ID', '91'), '--timeout', str(duration * 3 + 120)]
        if not record:
            argv.append('--no-record')
        summary = run(build_parser().parse_args(argv))
        c = json.loads((Path(tmp) / 'trajectory.json').read_text())['counters']
    loop_wall = c['wall_time_s']
    row = {'row': f'{mode}, 3 processes{" + recorder" if record else ""}, {policy}', 'wall_s': loop_wall,
           'x_realtime': duration / loop_wall, 'missed': c['missed'],
           'step_median_ms': summary['step_time_ms']['median'],
           'latency_median_ms': c['latency_median_ms'], 'latency_p99_ms': c['latency_p99_ms'],
           'total_wall_s': summary['wall_time_s']}
    if mode == 'realtime':
        row['late'] = c['late']
        row['period_p99_err_ms'] = period_error_ms(c['period_p99_ms'], c['period_median_ms'])
        row['period_max_ms'] = c['period_max_ms']
    return row


def period_error_ms(p99_ms: float, median_ms: float, h_ms: float = 1000.0 / 60.0) -> float:
    """The sample-period error the issue bounds: max(|p99 - h|, |h - median|) (ms)."""
    return max(abs(p99_ms - h_ms), abs(h_ms - median_ms))


def sleep_loop_baseline(seconds: float, h: float = 1 / 60) -> dict:
    """Period jitter of a bare Python loop sleeping to a 60 Hz schedule (no ROS): the floor the
    machine itself sets for any realtime node."""
    t0 = last = time.monotonic()
    nxt = t0 + h
    periods = []
    while time.monotonic() - t0 < seconds:
        time.sleep(max(0.0, nxt - time.monotonic()))
        now = time.monotonic()
        periods.append((now - last) * 1e3)
        last = now
        nxt += h
    periods.sort()
    n = len(periods)
    return {'median_ms': periods[n // 2], 'p99_ms': periods[int(0.99 * n)], 'max_ms': periods[-1],
            'late_periods': sum(1 for p in periods if p > 1.5 * h * 1e3), 'n': n}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=10.0)
    ap.add_argument('--realtime-seconds', type=float, default=60.0,
                    help='length of the realtime run (the issue asks for 600)')
    ap.add_argument('--skip-realtime', action='store_true')
    ap.add_argument('--sleep-loop', type=float, metavar='SECONDS',
                    help='only the bare sleep loop, as JSON (the realtime row runs it beside itself)')
    args = ap.parse_args()
    if args.sleep_loop is not None:
        print(json.dumps(sleep_loop_baseline(args.sleep_loop)))
        return
    rows = [in_process(args.duration, 'single', 'coordinated'),
            in_process(args.duration, 'events', 'coordinated'),
            in_process(args.duration, 'single', 'none'),
            across_processes(args.duration, record=False),
            across_processes(args.duration, record=True)]
    baseline = beside = None
    if not args.skip_realtime:
        import subprocess

        baseline = sleep_loop_baseline(min(args.realtime_seconds, 60.0))
        side = subprocess.Popen([sys.executable, __file__, '--sleep-loop', str(args.realtime_seconds)],
                                stdout=subprocess.PIPE, text=True)
        rows.append(across_processes(args.realtime_seconds, record=True, mode='realtime'))
        beside = json.loads(side.communicate(timeout=args.realtime_seconds + 60)[0])
    print(f'{"configuration":52s} {"loop wall s":>11s} {"× real time":>11s} {"missed":>6s} '
          f'{"ctrl step ms":>12s} {"latency med/p99 ms":>19s} {"extra":s}')
    for r in rows:
        extra = ''
        if 'period_p99_err_ms' in r:
            extra = f'late {r["late"]}, period error p99 {r["period_p99_err_ms"]:.2f} ms, max period {r["period_max_ms"]:.1f} ms'
        elif 'total_wall_s' in r:
            extra = f'incl. process start-up {r["total_wall_s"]:.1f} s'
        print(f'{r["row"]:52s} {r["wall_s"]:11.2f} {r["x_realtime"]:11.1f} {r["missed"]:6d} '
              f'{(r["step_median_ms"] or 0):12.3f} {r["latency_median_ms"]:8.3f} / {r["latency_p99_ms"]:8.3f} {extra}')
    for name, b in (('alone, before the realtime run', baseline), ('beside the realtime run', beside)):
        if b:
            err = period_error_ms(b['p99_ms'], b['median_ms'])
            print(f"\nbare 60 Hz sleep loop, no ROS, {name} ({b['n']} periods): median {b['median_ms']:.2f} ms, "
                  f"p99 {b['p99_ms']:.2f} ms (error {err:.2f} ms), max {b['max_ms']:.1f} ms, "
                  f"{b['late_periods']} periods > 1.5 h")
    if baseline:
        err = period_error_ms(baseline['p99_ms'], baseline['median_ms'])
        rt = rows[-1]
        print(f"issue 21 target: 0 missed (got {rt['missed']}), period error p99 <= {err:.2f} + 1 ms "
              f"(got {rt['period_p99_err_ms']:.2f} ms)")
    print(f'\nmachine load average: {os.getloadavg()}')
    _ = np


if __name__ == '__main__':
    main()
