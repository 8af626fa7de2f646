"""Soak: the lockstep loop over ROS 2 for a long simulated time, a fault every 30 s, recorded to a bag.

One process, one executor: tcsc_simulator (lockstep) → tcsc_channel (lockstep link, default one
sample of measurement delay and 2 % frame loss) → coordinated controller (namespace .../remote),
and tcsc_recorder on the plant-side topics. Faults at t = 30, 60, 90, … s alternate over the three
Chapter 4 locations (gen 2 20 cycles, gen 3 3 cycles, gen 4 10 cycles). Every window of 30 s
simulated the script samples the process RSS, the wall time per sample and the controller's step
time; at the end it reads the bag back. Reported: memory growth after warm-up (first two windows),
step-time drift (median of the last window / median of the first post-warm-up window), missed
samples (simulator command timeouts) and sample gaps/duplicates in the bag.

The simulator node keeps every sample in memory only when it is to write a trajectory file
(``trajectory_out``); ``--keep-history`` sets it (the history then grows with the run, by design).

    .venv/bin/python test/bench/soak.py                    # one hour simulated (≈ 20–40 min wall here)
    .venv/bin/python test/bench/soak.py --sim-time 300     # the shortened run of docs/wide-area-channel.md
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import yaml

CONTINGENCIES = ((2, 20.0), (3, 3.0), (4, 10.0))


def rss_mb() -> float:
    for line in Path('/proc/self/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


def scenario_dict(sim_time_s: float, every_s: float) -> dict:
    from tcsc_sim.events import Fault, Scenario

    events = []
    t, i = every_s, 0
    while t < sim_time_s - 1.0:
        bus, cycles = CONTINGENCIES[i % len(CONTINGENCIES)]
        events.append(Fault.cycles(bus, cycles, t_s=t))
        t += every_s
        i += 1
    return Scenario(events=tuple(events), duration_s=sim_time_s).to_dict()


def _median(xs):
    s = sorted(xs)
    return s[len(s) // 2] if s else float('nan')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--sim-time', type=float, default=3600.0, help='simulated time (s)')
    ap.add_argument('--fault-every', type=float, default=30.0, help='fault period (s)')
    ap.add_argument('--controller', default='coordinated')
    ap.add_argument('--meas-delay', type=int, default=1, help='link: measurement delay (samples)')
    ap.add_argument('--meas-loss', type=float, default=0.02, help='link: frame loss fraction')
    ap.add_argument('--out', default='', help='folder for the bag and the report (default: a temp dir, removed)')
    ap.add_argument('--keep-history', action='store_true',
                    help='write the simulator trajectory (the node then keeps every sample in memory)')
    ap.add_argument('--json', action='store_true')
    args = ap.parse_args(argv)

    from tcsc_ros.env import apply_network_defaults
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    apply_network_defaults()
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from tcsc_control.bag.reader import read_run
    from tcsc_control.bag.recorder_node import RecorderNode
    from tcsc_control.channel.channel_node import ChannelNode
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix='tcsc_soak_'))
    out.mkdir(parents=True, exist_ok=True)
    scen_file = out / 'scenario.yaml'
    scen_file.write_text(yaml.safe_dump(scenario_dict(args.sim_time, args.fault_every)))
    ns = f'/soak{os.getpid()}'
    P = lambda d: [Parameter(k, value=v) for k, v in d.items()]  # noqa: E731
    common = {'case': 'four_machine', 'scenario_file': str(scen_file)}
    ctx = Context()
    rclpy.init(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    sim_params = dict(common, mode='lockstep', command_timeout_s=2.0, watchdog_samples=30,
                      wait_for_nodes=['tcsc_recorder'])
    if args.keep_history:   # the node keeps its per-sample history only when it will write it
        sim_params['trajectory_out'] = str(out / 'trajectory.json')
    sim = SimulatorNode(context=ctx, namespace=ns, parameter_overrides=P(sim_params))
    relay = ChannelNode(context=ctx, namespace=ns, parameter_overrides=P(
        {'meas_delay_samples': args.meas_delay, 'meas_loss': args.meas_loss, 'seed': 1}))
    ctrl = CoordinatedControllerNode(context=ctx, namespace=ns + '/remote',
                                     parameter_overrides=P(dict(common, policy=args.controller)))
    bag = out / 'bag'
    rec = RecorderNode(context=ctx, namespace=ns, parameter_overrides=P({'output': str(bag), 'overwrite': True}))
    nodes = (sim, relay, ctrl, rec)
    for n in nodes:
        ex.add_node(n)
    h = sim.sim.h_s
    window_samples = int(round(args.fault_every / h))
    windows: list[dict] = []
    t_wall0 = time.monotonic()
    next_k = window_samples
    last_k, last_t = 0, time.monotonic()
    last_steps = 0
    try:
        while not sim.done:
            ex.spin_once(timeout_sec=0.05)
            k = sim.sample.k
            if k >= next_k or sim.done:
                now = time.monotonic()
                steps = ctrl.timer.values()
                new = ctrl.timer.count - last_steps
                windows.append({'sim_time_s': k * h, 'wall_s': now - t_wall0, 'rss_mb': rss_mb(),
                                'wall_per_sample_ms': (now - last_t) / max(k - last_k, 1) * 1e3,
                                'ctrl_step_median_ms': _median(steps[-new:] if new else []),
                                'missed': sim.missed})
                last_k, last_t, last_steps = k, now, ctrl.timer.count
                next_k += window_samples
                if not args.json:
                    w = windows[-1]
                    print(f"t_sim {w['sim_time_s']:7.0f} s  wall {w['wall_s']:7.1f} s  RSS {w['rss_mb']:7.1f} MB  "
                          f"{w['wall_per_sample_ms']:.2f} ms/sample  ctrl step {w['ctrl_step_median_ms']:.2f} ms  "
                          f"missed {w['missed']}", flush=True)
    finally:
        rec.close()
        counters = {'simulator': sim.counters(), 'relay': relay.counters(), 'controller': ctrl.counters()}
        for n in nodes:
            ex.remove_node(n)
            n.destroy_node()
        rclpy.shutdown(context=ctx)
    data = read_run(str(bag), strict=False)
    series = {name: {'messages': s.count, 'missing_samples': s.missing_samples(),
                     'duplicate_samples': s.duplicate_samples()} for name, s in data.series.items()
              if name != 'grid/events'}   # events are sparse: gaps in k are expected there
    warm = windows[2] if len(windows) > 3 else windows[0]
    last = windows[-1]
    post = windows[2:] if len(windows) > 3 else windows
    report = {
        'sim_time_s': last['sim_time_s'], 'wall_time_s': last['wall_s'], 'faults': len(yaml.safe_load(
            scen_file.read_text()).get('events', [])),
        'rss_after_warmup_mb': warm['rss_mb'], 'rss_end_mb': last['rss_mb'],
        'memory_growth_after_warmup': (last['rss_mb'] - warm['rss_mb']) / warm['rss_mb'],
        'wall_per_sample_ms_first': warm['wall_per_sample_ms'], 'wall_per_sample_ms_last': last['wall_per_sample_ms'],
        'step_time_drift': _median([w['ctrl_step_median_ms'] for w in post[-3:]]) /
        max(_median([w['ctrl_step_median_ms'] for w in post[:3]]), 1e-9),
        'missed_samples': counters['simulator']['missed'], 'watchdog_trips': counters['simulator']['watchdog_trips'],
        'lost_synchronism_at_s': counters['simulator']['lost_synchronism_at_s'],
        'relay_held': counters['relay']['held'], 'relay_dropped': counters['relay']['measurement.dropped'],
        'controller_fallbacks': counters['controller']['fallbacks'], 'bag': series, 'windows': windows,
        'trajectory_history_kept': bool(args.keep_history),
    }
    (out / 'soak_report.json').write_text(json.dumps(report, indent=1))
    if args.json:
        print(json.dumps(report))
    else:
        print(f"\nsimulated {report['sim_time_s']:.0f} s in {report['wall_time_s']:.0f} s wall, {report['faults']} faults")
        print(f"RSS after warm-up {report['rss_after_warmup_mb']:.1f} MB, end {report['rss_end_mb']:.1f} MB "
              f"(growth {100 * report['memory_growth_after_warmup']:.1f} %)")
        print(f"wall per sample {report['wall_per_sample_ms_first']:.2f} → {report['wall_per_sample_ms_last']:.2f} ms; "
              f"controller step-time drift ×{report['step_time_drift']:.3f}")
        print(f"missed samples {report['missed_samples']}, watchdog trips {report['watchdog_trips']}, "
              f"lost synchronism {report['lost_synchronism_at_s']}, relay held {report['relay_held']} "
              f"(dropped {report['relay_dropped']}), controller fallbacks {report['controller_fallbacks']}")
        for name, s in series.items():
            print(f"  bag {name}: {s['messages']} messages, {s['missing_samples']} missing, "
                  f"{s['duplicate_samples']} duplicate samples")
    if not args.out:
        shutil.rmtree(out, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
