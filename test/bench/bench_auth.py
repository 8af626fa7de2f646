"""Benchmark: the cost of authenticated messages (msg_defs.auth). Prints one table; run on demand.

    .venv/bin/python test/bench/bench_auth.py [--duration 10] [--repeats 3] [--n 20000]

Part 1, per message (median over batches of ``--n`` messages): tagging an encoded message,
verifying a tagged one (tag, nonce and freshness, after decode), and the totals encode+tag against
encode, decode+verify against decode, for the four-machine messages (rotor angles: 3 values, TCSC
phasors: 4, command: 1). Target: tag and verify ≤ 20 µs each.
Part 2, the lockstep loop in one process (simulator + coordinated controller node, both executors)
with authentication off and on, interleaved ``--repeats`` times; the median loop wall time of
each and the ratio. Target: on within 5 % of off. No assertion anywhere: numbers only.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from tcsc_ros.env import apply_network_defaults  # noqa: E402

apply_network_defaults(domain_id=93)

import msg_defs  # noqa: E402
from msg_defs.auth import Tagger, Verifier, new_nonce  # noqa: E402

KEY = os.urandom(32)
MESSAGES = [(msg_defs.ROTOR_ANGLES, [-1.21, -0.98, -1.51], (2, 3, 4)),
            (msg_defs.TCSC_PHASORS, [0.97, -1.03, 0.93, -1.26], (1,)),
            (msg_defs.SUSCEPTANCE_CMD, [0.125], (1,))]


def _per_message(fn, n: int, batches: int = 7) -> float:
    """Median µs per call of fn(i) for i in range(n), over ``batches`` batches."""
    out = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for i in range(n):
            fn(i)
        out.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(out)


def micro(n: int) -> list[dict]:
    rows = []
    nonce = new_nonce()
    for spec, values, ids in MESSAGES:
        tagger = Tagger(KEY, nonce)
        t_encode = _per_message(lambda i: msg_defs.encode(spec, i / 60, i, values, ids), n)
        t_encode_tag = _per_message(lambda i: msg_defs.encode(spec, i / 60, i, values, ids, auth=tagger), n)
        plain = [msg_defs.encode(spec, i / 60, i, values, ids) for i in range(n)]
        t_tag = _per_message(lambda i: tagger.tag(spec, plain[i].__class__(
            layout=plain[i].layout.__class__(dim=[plain[i].layout.dim[0].__class__(
                label=plain[i].layout.dim[0].label, size=plain[i].layout.dim[0].size,
                stride=plain[i].layout.dim[0].stride)]), data=plain[i].data)), n)
        t_copy = _per_message(lambda i: plain[i].__class__(
            layout=plain[i].layout.__class__(dim=[plain[i].layout.dim[0].__class__(
                label=plain[i].layout.dim[0].label, size=plain[i].layout.dim[0].size,
                stride=plain[i].layout.dim[0].stride)]), data=plain[i].data), n)
        tagged = [msg_defs.encode(spec, i / 60, i, values, ids, auth=tagger) for i in range(n)]
        t_decode = _per_message(lambda i: msg_defs.decode(spec, tagged[i]), n)
        decoded = [msg_defs.decode(spec, m) for m in tagged]
        verifiers: list[Verifier] = []

        def check(i):
            if i == 0:
                verifiers.append(Verifier(KEY, nonce))
            verifiers[-1].check(spec, decoded[i], tagged[i].data)

        t_verify = _per_message(check, n)

        def decode_verify(i):
            if i == 0:
                verifiers.append(Verifier(KEY, nonce))
            verifiers[-1].verify(spec, tagged[i])

        t_decode_verify = _per_message(decode_verify, n)
        rows.append({'topic': spec.name, 'values': len(values), 'tag_us': t_tag - t_copy, 'verify_us': t_verify,
                     'encode_us': t_encode, 'encode_tag_us': t_encode_tag, 'decode_us': t_decode,
                     'decode_verify_us': t_decode_verify})
    return rows


def lockstep(duration: float, executor_kind: str, auth_key_file: str | None, policy: str) -> float:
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
        if auth_key_file:
            common.update(auth_key_file=auth_key_file, auth_nonce=new_nonce())
        sim = SimulatorNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in common.items()])
        ctrl = CoordinatedControllerNode(context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in dict(common, policy=policy).items()])
        ex = EventsExecutor(context=ctx) if executor_kind == 'events' else SingleThreadedExecutor(context=ctx)
        ex.add_node(sim)
        ex.add_node(ctrl)
        while not sim.started:
            ex.spin_once(timeout_sec=0.01)
        t0 = time.perf_counter()
        while not sim.done:
            ex.spin_once(timeout_sec=0.01)
        wall = time.perf_counter() - t0
        c = sim.counters()
        assert c['missed'] == 0 and c['rejected'] == 0, c
        assert (c.get('auth_verified', 0) > 0) == bool(auth_key_file)
        ex.remove_node(sim)
        ex.remove_node(ctrl)
        ex.shutdown(timeout_sec=1.0)
        sim.destroy_node()
        ctrl.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=10.0, help='simulated seconds per lockstep run')
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--n', type=int, default=20000, help='messages per micro-benchmark batch')
    args = ap.parse_args()

    rows = micro(args.n)
    print('Per message (median of 7 batches of %d), µs' % args.n)
    print(f'{"topic":24s} {"values":>6s} {"tag":>7s} {"verify":>7s} {"encode":>7s} {"enc+tag":>8s} '
          f'{"decode":>7s} {"dec+verify":>10s}')
    for r in rows:
        print(f'{r["topic"]:24s} {r["values"]:6d} {r["tag_us"]:7.2f} {r["verify_us"]:7.2f} {r["encode_us"]:7.2f} '
              f'{r["encode_tag_us"]:8.2f} {r["decode_us"]:7.2f} {r["decode_verify_us"]:10.2f}')
    print('target: tag and verify <= 20 µs each\n')

    with tempfile.TemporaryDirectory() as tmp:
        from msg_defs.auth import write_key_file
        key_file = str(write_key_file(Path(tmp) / 'psk'))
        samples = int(round(args.duration * 60)) + 1
        print(f'Lockstep loop, 1 process, four-machine case, {args.duration:g} s simulated ({samples} samples), '
              f'median of {args.repeats} interleaved runs')
        print(f'{"executor":8s} {"controller":12s} {"auth off s":>10s} {"auth on s":>10s} {"on/off":>7s} '
              f'{"µs/sample extra":>15s}')
        for kind in ('single', 'events'):
            for policy in ('coordinated', 'none'):
                off, on = [], []
                for _ in range(args.repeats):
                    off.append(lockstep(args.duration, kind, None, policy))
                    on.append(lockstep(args.duration, kind, key_file, policy))
                m_off, m_on = statistics.median(off), statistics.median(on)
                print(f'{kind:8s} {policy:12s} {m_off:10.3f} {m_on:10.3f} {m_on / m_off:7.3f} '
                      f'{(m_on - m_off) / samples * 1e6:15.1f}')
        print('target: auth on within 5 % of off (ratio <= 1.05)')
    print(f'\nmachine load average: {os.getloadavg()}')


if __name__ == '__main__':
    main()
