"""Benchmark: where one lockstep sample's time goes across processes, beside the floor of rclpy.

    .venv/bin/python test/bench/bench_ros_breakdown.py [--duration 10] [--no-record] [--pingpong 3000]
        [--floor-only] [--clock-last] [--pin sim=0,ctrl=1,rec=0] [--rec-nice 10]

In one run:

1. **floor**: a bare two-process rclpy ping-pong (the node runtime's executor, the contract's
   measurement/command QoS, messages built by ``msg_defs.encode`` of the same sizes as a rotor-angle
   sample and a command of the four-machine case): round trip and the two one-way deliveries.
   Then the same with a third process reading both topics raw with the recorder's QoS (what the
   recorder adds to every publish of the loop).
2. **loop**: the README main job's lockstep run (simulator, coordinated controller and, unless
   ``--no-record``, the recorder as separate processes, with the parameters ``tcsc_scenario``
   writes), the simulator and the controller instrumented from outside (subclasses and wrappers in
   this file; the package code runs unchanged). Each sample's period, from one command callback of
   the simulator to the next, is cut into consecutive intervals that add up to it exactly:
   command handling, simulator step, messages up to the rotor-angle publish (encode + the /clock
   publish), the rotor-angle ``publish()`` (serialization + DDS write), delivery to the controller
   (DDS, executor wake-up, take and deserialization, and whatever callbacks run first), decode +
   sample assembly, controller compute, clip + encode, the command ``publish()``, delivery back.
   The simulator's remaining publishing of the sample (speeds, phasors, PMU frames) runs in
   parallel with the controller and is listed apart.
3. **in-process references** (on the loop's case and scenario): the same controller's compute() in ``run_closed_loop`` (what
   ``bench_ch4.py`` measures) and micro-benchmarks of encode/serialize/deserialize/decode of the
   rotor-angle message; and the controller's compute() replayed without ROS on the in-process
   samples, back to back and with the loop's median period between calls (sleeping, busy-waiting):
   the step's dependence on the idle time before it alone, the fair reference for row 7.

Time stamps are CLOCK_MONOTONIC (``time.monotonic_ns``, one clock for every process of the host).
Wake-up and DDS delivery cannot be told apart from Python (both happen inside the C++ executor
and the rmw); the micro-benchmarks give the (de)serialization share. On a shared machine the
figures are noisy: compare the rows of one run, not runs.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
from tcsc_ros.env import apply_network_defaults  # noqa: E402

apply_network_defaults(domain_id=53)   # before numpy: BLAS pinned to one thread

import numpy as np  # noqa: E402

NS = 1e-6   # ns -> ms


# -- probe ------------------------------------------------------------------------------------
class Probe:
    """Named (sample, monotonic ns) stamps, dumped as JSON on close."""

    def __init__(self) -> None:
        self.marks: dict[str, list[tuple[int, int]]] = {}

    def mark(self, name: str, k: int, t: int | None = None) -> None:
        self.marks.setdefault(name, []).append((int(k), time.monotonic_ns() if t is None else t))

    def dump(self, path: str) -> None:
        Path(path).write_text(json.dumps(self.marks))


def _watch_gc(probe: Probe, prefix: str) -> None:
    """Stamp every garbage collection (``<prefix>_gc<generation>0`` / ``...1``)."""
    import gc

    def on_gc(phase: str, info: dict) -> None:
        probe.mark(f'{prefix}_gc{info["generation"]}{0 if phase == "start" else 1}', 0)
    gc.callbacks.append(on_gc)


def _timed(probe: Probe, name: str, fn, k_of, suffix=None):
    """``fn`` stamped ``name[suffix(args)]0`` / ``...1`` with the sample ``k_of(args, kwargs, out)``."""
    def wrapper(*a, **kw):
        t0 = time.monotonic_ns()
        out = fn(*a, **kw)
        t1 = time.monotonic_ns()
        k = k_of(a, kw, out)
        full = name if suffix is None else name + suffix(a)
        probe.mark(full + '0', k, t0)
        probe.mark(full + '1', k, t1)
        return out
    return wrapper


def _msg_k(msg) -> int:
    """The sample index of a published message, or of its CDR bytes (msg_defs.encode_serialized)."""
    try:
        if isinstance(msg, bytes):
            import struct
            end = 12 + struct.unpack_from('<I', msg, 8)[0]      # after the label and its NUL
            start = end + (-(end - 4) % 4) + 16                 # size, stride, data_offset, length
            start += -(start - 4) % 8
            return int(struct.unpack_from('<d', msg, start + 8)[0])
        return int(msg.data[1])
    except Exception:  # noqa: BLE001
        return -1


# -- roles (child processes) ------------------------------------------------------------------
def role_sim(probe_out: str, ros_args: list[str]) -> int:
    import tcsc_sim.nodes.simulator_node as sn
    from tcsc_ros.runtime import run_node

    probe = Probe()
    _watch_gc(probe, 'sim')
    clock_last = os.environ.get('TCSC_WAC_BENCH_CLOCK_LAST') == '1'
    sn.encode = _timed(probe, 'sim_encode_', sn.encode, lambda a, kw, out: int(a[2]), lambda a: a[0].kind)
    sn.encode_serialized = _timed(probe, 'sim_encode_', sn.encode_serialized, lambda a, kw, out: int(a[2]),
                                  lambda a: a[0].kind)
    sn.encode_pmu_frames = _timed(probe, 'sim_encode_pmu_frames', sn.encode_pmu_frames,
                                  lambda a, kw, out: int(a[1]))

    class ProbedSimulator(sn.SimulatorNode):
        def __init__(self) -> None:
            super().__init__()
            sim = self.session.sim
            sim.step = _timed(probe, 'sim_step', sim.step, lambda a, kw, out: out.k)
            for attr in ('pub_clock', 'pub_angles', 'pub_speeds', 'pub_phasors', 'pub_currents', 'pub_pmu'):
                pub = getattr(self, attr)
                if pub is not None:
                    pub.publish = _timed(probe, 'sim_' + attr, pub.publish,
                                         lambda a, kw, out: self.session.sample.k)
            if self.pmu is not None:
                self.pmu.frames = _timed(probe, 'sim_pmu_frames', self.pmu.frames, lambda a, kw, out: a[0].k)

        def _on_command(self, msg) -> None:
            probe.mark('sim_cmd_cb', _msg_k(msg))
            super()._on_command(msg)

        def _publish_sample(self, s) -> None:
            probe.mark('sim_cpu', s.k, time.process_time_ns())
            probe.mark('sim_sample0', s.k)
            if clock_last:   # variant: /clock after the measurements (held, then published)
                held, publish = [], self.pub_clock.publish
                self.pub_clock.publish = held.append
                try:
                    super()._publish_sample(s)
                finally:
                    self.pub_clock.publish = publish
                for msg in held:
                    publish(msg)
            else:
                super()._publish_sample(s)
            probe.mark('sim_sample1', s.k)

        def close(self) -> None:
            super().close()
            probe.dump(probe_out)

    return run_node(lambda: ProbedSimulator(), ['bench'] + ros_args, done=lambda n: n.done)


def role_ctrl(probe_out: str, ros_args: list[str]) -> int:
    from rclpy.time_source import TimeSource

    import tcsc_control.nodes.controller_node as cn
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_ros.runtime import run_node

    probe = Probe()
    _watch_gc(probe, 'ctrl')
    cn.decode = _timed(probe, 'ctrl_decode', cn.decode, lambda a, kw, out: out.sample)
    cn.encode = _timed(probe, 'ctrl_encode', cn.encode, lambda a, kw, out: int(a[2]))
    cn.encode_serialized = _timed(probe, 'ctrl_encode', cn.encode_serialized, lambda a, kw, out: int(a[2]))
    clock_cb = TimeSource.clock_callback

    def counted_clock(self, msg):   # the /clock subscription of use_sim_time
        probe.mark('ctrl_clock_cb', 0)
        return clock_cb(self, msg)
    TimeSource.clock_callback = counted_clock

    class ProbedController(CoordinatedControllerNode):
        def __init__(self) -> None:
            super().__init__()
            compute = self.controller.compute

            def timed_compute(sample):
                c0 = time.thread_time_ns()
                t0 = time.monotonic_ns()
                u = compute(sample)
                t1 = time.monotonic_ns()
                c1 = time.thread_time_ns()
                probe.mark('ctrl_compute0', sample.k, t0)
                probe.mark('ctrl_compute1', sample.k, t1)
                probe.mark('ctrl_compute_cpu', sample.k, c1 - c0)
                return u
            self.controller.compute = timed_compute
            self.pub_cmd.publish = _timed(probe, 'ctrl_pub', self.pub_cmd.publish,
                                          lambda a, kw, out: _msg_k(a[0]))

        def _on_part(self, part, spec, msg) -> None:
            k = _msg_k(msg)
            probe.mark('ctrl_cpu', k, time.process_time_ns())
            probe.mark('ctrl_cb0', k)
            super()._on_part(part, spec, msg)
            probe.mark('ctrl_cb1', k)

        def close(self) -> None:
            super().close()
            probe.dump(probe_out)

    return run_node(lambda: ProbedController(), ['bench'] + ros_args)


def _spin_for(ex, seconds: float) -> None:
    """Run callbacks for ``seconds``: one spin_once per event (``TCSC_WAC_BENCH_SPIN=once``, how
    run_node spins) or one spin_until_future_complete on a future nobody completes (``future``)."""
    if os.environ.get('TCSC_WAC_BENCH_SPIN', 'once') == 'future':
        from rclpy.task import Future

        ex.spin_until_future_complete(Future(), timeout_sec=seconds)
    else:
        ex.spin_once(timeout_sec=seconds)


def _pingpong_messages():
    import msg_defs
    from msg_defs import encode

    ping = encode(msg_defs.ROTOR_ANGLES, 0.0, 0, [0.1, 0.2, 0.3], (2, 3, 4))
    pong = encode(msg_defs.SUSCEPTANCE_CMD, 0.0, 0, [0.0] * 2, (1, 2))
    return ping, pong


def role_pong(probe_out: str, n: int) -> int:
    """Echo: every ping gets the prebuilt command-sized reply with its sample index."""
    import rclpy
    from std_msgs.msg import Float64MultiArray

    from tcsc_ros.qos import COMMAND_PUB_QOS, MEASUREMENT_QOS
    from tcsc_ros.runtime import make_executor

    rclpy.init()
    probe = Probe()
    node = rclpy.create_node('bench_pong')
    _, reply = _pingpong_messages()
    pub = node.create_publisher(Float64MultiArray, 'bench/pong', COMMAND_PUB_QOS)
    seen = [0]

    def on_ping(msg) -> None:
        t = time.monotonic_ns()
        k = _msg_k(msg)
        probe.mark('pong_cb', k, t)
        reply.data[1] = float(k)
        t0 = time.monotonic_ns()
        pub.publish(reply)
        probe.mark('pong_pub1', k)
        probe.mark('pong_pub0', k, t0)
        seen[0] = max(seen[0], k)

    node.create_subscription(Float64MultiArray, 'bench/ping', on_ping, MEASUREMENT_QOS)
    ex = make_executor()
    ex.add_node(node)
    deadline = time.monotonic() + 120
    while seen[0] < n - 1 and time.monotonic() < deadline:
        _spin_for(ex, 0.05)
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.05)
    probe.dump(probe_out)
    ex.remove_node(node)
    node.destroy_node()
    ex.shutdown(timeout_sec=1.0)
    rclpy.try_shutdown()
    return 0


def role_listen(probe_out: str, n: int) -> int:
    """A third reader of the floor, like the recorder: raw subscriptions (CDR bytes, nothing
    deserialized) to the ping and the pong with the recorder's QoS; runs until SIGINT."""
    import rclpy
    from std_msgs.msg import Float64MultiArray

    from tcsc_ros.qos import RECORDER_QOS
    from tcsc_ros.runtime import make_executor

    rclpy.init()
    node = rclpy.create_node('bench_listen')
    got = [0]

    def on_raw(data) -> None:
        got[0] += 1
    for topic in ('bench/ping', 'bench/pong'):
        node.create_subscription(Float64MultiArray, topic, on_raw, RECORDER_QOS, raw=True)
    ex = make_executor()
    ex.add_node(node)
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.05)
    except KeyboardInterrupt:
        pass
    Path(probe_out).write_text(json.dumps({'received': got[0]}))
    return 0


def role_ping(probe_out: str, n: int) -> int:
    """Send ping k when the reply to k - 1 came (the first once both ends are matched)."""
    import rclpy
    from std_msgs.msg import Float64MultiArray

    from tcsc_ros.qos import COMMAND_QOS, MEASUREMENT_PUB_QOS
    from tcsc_ros.runtime import make_executor

    rclpy.init()
    probe = Probe()
    node = rclpy.create_node('bench_ping')
    msg, _ = _pingpong_messages()
    pub = node.create_publisher(Float64MultiArray, 'bench/ping', MEASUREMENT_PUB_QOS)
    state = {'next': 0, 'sent_at': 0.0}

    def send(k: int) -> None:
        msg.data[1] = float(k)
        t0 = time.monotonic_ns()
        pub.publish(msg)
        probe.mark('ping_pub1', k)
        probe.mark('ping_pub0', k, t0)
        state['sent_at'] = time.monotonic()

    def on_pong(reply) -> None:
        t = time.monotonic_ns()
        k = _msg_k(reply)
        if k != state['next']:
            return
        probe.mark('ping_cb', k, t)
        state['next'] = k + 1
        if k + 1 < n:
            send(k + 1)

    sub = node.create_subscription(Float64MultiArray, 'bench/pong', on_pong, COMMAND_QOS)
    ex = make_executor()
    ex.add_node(node)
    deadline = time.monotonic() + 30
    readers = int(os.environ.get('TCSC_WAC_BENCH_READERS', '1'))   # the pong (+ the listener)
    while not (pub.get_subscription_count() >= readers and sub.get_publisher_count()) \
            and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
    settle = time.monotonic() + 0.3
    while time.monotonic() < settle:
        ex.spin_once(timeout_sec=0.05)
    send(0)
    deadline = time.monotonic() + 120
    while state['next'] < n and time.monotonic() < deadline:
        _spin_for(ex, 0.05)
        if state['next'] == 0 and time.monotonic() - state['sent_at'] > 1.0:
            send(0)   # discovery race: the first ping may precede the match
    probe.dump(probe_out)
    ex.remove_node(node)
    node.destroy_node()
    ex.shutdown(timeout_sec=1.0)
    rclpy.try_shutdown()
    return 0 if state['next'] >= n else 1


# -- parent -----------------------------------------------------------------------------------
PIN: dict[str, set[int]] = {}   # process -> CPUs (--pin)


def _placement(who: str, nice: int = 0):
    cpus = PIN.get(who)
    if not cpus and not nice:
        return None

    def apply() -> None:
        if cpus:
            os.sched_setaffinity(0, cpus)
        if nice:
            os.nice(nice)
    return apply


def _child(role: str, probe_out: Path, env: dict, log: Path, extra: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, '--role', role, '--probe-out', str(probe_out), *extra],
                            env=env, stdout=open(log, 'w'), stderr=subprocess.STDOUT, start_new_session=True,
                            preexec_fn=_placement(role))


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _by_k(marks: dict, name: str) -> dict[int, int]:
    out: dict[int, int] = {}
    for k, t in marks.get(name, []):
        out.setdefault(k, t)   # first occurrence
    return out


def _summary(values_ms: list[float]) -> tuple[float, float, float]:
    v = np.asarray(values_ms, float)
    if v.size == 0:
        return (float('nan'),) * 3
    return float(np.median(v)), float(np.percentile(v, 90)), float(v.mean())


def pingpong(n: int, env: dict, tmp: Path, listener: bool = False) -> dict[str, Any]:
    """The floor; ``listener``: with a third process reading both topics raw (the recorder's part)."""
    tmp.mkdir(parents=True, exist_ok=True)
    env = dict(env, TCSC_WAC_BENCH_READERS='2' if listener else '1')
    listen = _child('listen', tmp / 'listen.json', env, tmp / 'listen.log', []) if listener else None
    pong = _child('pong', tmp / 'pong.json', env, tmp / 'pong.log', ['--n', str(n)])
    ping = _child('ping', tmp / 'ping.json', env, tmp / 'ping.log', ['--n', str(n)])
    try:
        ping.wait(timeout=180)
    finally:
        _stop(ping)
        pong.wait(timeout=30) if pong.poll() is None else None
        _stop(pong)
        if listen is not None:
            _stop(listen)
    a = json.loads((tmp / 'ping.json').read_text())
    b = json.loads((tmp / 'pong.json').read_text())
    p0, p1, pcb = _by_k(a, 'ping_pub0'), _by_k(a, 'ping_pub1'), _by_k(a, 'ping_cb')
    q0, q1, qcb = _by_k(b, 'pong_pub0'), _by_k(b, 'pong_pub1'), _by_k(b, 'pong_cb')
    ks = [k for k in range(n // 10, n) if k in pcb and k in qcb and k in p0]   # skip the warm-up
    return {
        'n': len(ks),
        'rtt': [(pcb[k] - p0[k]) * NS for k in ks],
        'ping_publish': [(p1[k] - p0[k]) * NS for k in ks],
        'deliver_there': [(qcb[k] - p1[k]) * NS for k in ks],
        'pong_turnaround': [(q0[k] - qcb[k]) * NS for k in ks],
        'pong_publish': [(q1[k] - q0[k]) * NS for k in ks],
        'deliver_back': [(pcb[k] - q1[k]) * NS for k in ks],
        # publish() may return after the peer's callback ran (synchronous delivery): the sums are
        # the well-defined figures
        'ping_publish+deliver_there': [(qcb[k] - p0[k]) * NS for k in ks],
        'pong_publish+deliver_back': [(pcb[k] - q0[k]) * NS for k in ks],
    }


def closed_loop(args: argparse.Namespace, env: dict, tmp: Path) -> dict[str, Any]:
    import yaml

    from tcsc_control.scenario_runner import (
        _node_params,
        _security_params,
        build_parser,
    )

    sargs = build_parser().parse_args(['--duration', str(args.duration), '--out', str(tmp)])
    sim_p, ctrl_p, rec_p = _node_params(sargs, tmp)
    sec_sim, sec_ctrl = _security_params(sargs, 'tcsc_coordinated_controller')
    sim_p.update(sec_sim)
    ctrl_p.update(sec_ctrl)
    if args.record:
        sim_p['wait_for_nodes'] = ['tcsc_recorder']
    for target, items in ((sim_p, args.sim_param), (ctrl_p, args.ctrl_param), (rec_p, args.rec_param)):
        for item in items:   # a variant: name=value (YAML scalar)
            name, _, value = item.partition('=')
            target[name] = yaml.safe_load(value)

    def params(name: str, node: str, p: dict) -> list[str]:
        f = tmp / f'{name}.yaml'
        f.write_text(yaml.safe_dump({node: {'ros__parameters': p}}))
        return ['--ros-args', '--params-file', str(f)]

    procs = {}
    try:
        if args.record:
            procs['recorder'] = subprocess.Popen(
                [sys.executable, '-m', 'tcsc_control.bag.recorder_node',
                 *params('recorder', 'tcsc_recorder', rec_p)], env=env,
                stdout=open(tmp / 'recorder.log', 'w'), stderr=subprocess.STDOUT, start_new_session=True,
                preexec_fn=_placement('rec', args.rec_nice))
        procs['ctrl'] = _child('ctrl', tmp / 'ctrl.json', env, tmp / 'ctrl.log',
                               params('ctrl', 'tcsc_coordinated_controller', ctrl_p))
        procs['sim'] = _child('sim', tmp / 'sim.json', env, tmp / 'sim.log',
                              params('sim', 'tcsc_simulator', sim_p))
        rec_cpu = []   # (monotonic ns, recorder CPU ns) from /proc, every 5 ms
        tick_ns = 1e9 / os.sysconf('SC_CLK_TCK')
        stat = Path(f'/proc/{procs["recorder"].pid}/stat') if 'recorder' in procs else None
        deadline = time.monotonic() + args.duration * 20 + 120
        while procs['sim'].poll() is None and time.monotonic() < deadline:
            if stat is not None:
                try:
                    f = stat.read_text().rsplit(')', 1)[1].split()
                    rec_cpu.append((time.monotonic_ns(), (int(f[11]) + int(f[12])) * tick_ns))
                except (OSError, IndexError, ValueError):
                    pass
            time.sleep(0.005)
        time.sleep(0.3)
    finally:
        for name in ('ctrl', 'recorder', 'sim'):
            if name in procs:
                _stop(procs[name])
    if procs['sim'].returncode != 0:
        raise SystemExit(f'simulator failed: {(tmp / "sim.log").read_text()[-2000:]}')
    s = json.loads((tmp / 'sim.json').read_text())
    c = json.loads((tmp / 'ctrl.json').read_text())
    traj = json.loads((tmp / 'trajectory.json').read_text())
    S = {name: _by_k(s, name) for name in s}
    C = {name: _by_k(c, name) for name in c}
    cmd = S['sim_cmd_cb']
    n_samples = int(traj['counters']['samples'])
    ks = [j for j in range(2, n_samples + 1) if j - 1 in cmd and j in cmd and j in C.get('ctrl_cb0', {})]
    rows: dict[str, list[float]] = {}

    def add(name: str, a: dict, ka: int, b: dict, kb: int) -> None:
        rows.setdefault(name, []).append((b[kb] - a[ka]) * NS)

    before_angles_enc, clock_pub = [], []
    for j in ks:
        add('1 simulator: command decode + accept', cmd, j - 1, S['sim_step0'], j)
        add('2 simulator: plant step (sim.step)', S['sim_step0'], j, S['sim_step1'], j)
        add('3 simulator: /clock + angles encode', S['sim_step1'], j, S['sim_pub_angles0'], j)
        add('4 simulator: angles publish()', S['sim_pub_angles0'], j, S['sim_pub_angles1'], j)
        add('5 delivery sim -> controller callback', S['sim_pub_angles1'], j, C['ctrl_cb0'], j)
        add('6 controller: decode + assembly', C['ctrl_cb0'], j, C['ctrl_compute0'], j)
        add('7 controller: compute()', C['ctrl_compute0'], j, C['ctrl_compute1'], j)
        add('8 controller: clip + encode', C['ctrl_compute1'], j, C['ctrl_pub0'], j)
        add('9 controller: command publish()', C['ctrl_pub0'], j, C['ctrl_pub1'], j)
        add('10 delivery controller -> sim callback', C['ctrl_pub1'], j, cmd, j)
        rows.setdefault('period', []).append((cmd[j] - cmd[j - 1]) * NS)
        add('4+5 angles publish() + delivery', S['sim_pub_angles0'], j, C['ctrl_cb0'], j)
        add('9+10 command publish() + delivery', C['ctrl_pub0'], j, cmd, j)
        add('p sim: publishing after angles', S['sim_pub_angles1'], j, S['sim_sample1'], j)
        add('p sim: whole sample publish', S['sim_sample0'], j, S['sim_sample1'], j)
        if j in S.get('sim_pub_clock1', {}):
            clock_pub.append((S['sim_pub_clock1'][j] - S['sim_pub_clock0'][j]) * NS)
        if j in S.get('sim_encode_rotor_angles1', {}):
            before_angles_enc.append((S['sim_encode_rotor_angles1'][j] - S['sim_encode_rotor_angles0'][j]) * NS)
    rows['3a of which /clock publish()'] = clock_pub
    rows['3b of which angles encode()'] = before_angles_enc
    for name in sorted(S):   # every stamped span of the simulator's sample publishing
        if name.endswith('0') and name[:-1] + '1' in S and name.startswith(('sim_encode', 'sim_pub', 'sim_pmu')):
            a, b = S[name], S[name[:-1] + '1']
            rows[f'p sim span: {name[4:-1]}'] = [(b[j] - a[j]) * NS for j in ks if j in a and j in b]
    cpu = dict(c.get('ctrl_compute_cpu', []))
    rows['7a compute() thread CPU time'] = [cpu[j] * NS for j in ks if j in cpu]
    # CPU time per sample of each process over the samples ks (first to last)
    j0, j1 = ks[0], ks[-1]
    cpu_per = {}
    for who, marks in (('simulator', S.get('sim_cpu', {})), ('controller', C.get('ctrl_cpu', {}))):
        if j0 in marks and j1 in marks:
            cpu_per[who] = (marks[j1] - marks[j0]) * NS / (j1 - j0)
    if rec_cpu:
        t_a, t_b = S['sim_sample0'][j0], S['sim_sample0'][j1]
        ts, vs = np.array([t for t, _ in rec_cpu], float), np.array([v for _, v in rec_cpu], float)
        cpu_per['recorder'] = float(np.interp(t_b, ts, vs) - np.interp(t_a, ts, vs)) * NS / (j1 - j0)
    gc_pauses = {}
    t_a, t_b = S['sim_sample0'][ks[0]], S['sim_sample0'][ks[-1]]
    for who, marks in (('simulator', s), ('controller', c)):
        for g in range(3):
            a, b = marks.get(f'{who[:3] if who == "simulator" else "ctrl"}_gc{g}0', []), \
                marks.get(f'{who[:3] if who == "simulator" else "ctrl"}_gc{g}1', [])
            d = [(t1 - t0) * NS for (_, t0), (_, t1) in zip(a, b) if t_a <= t0 <= t_b]
            if d:
                gc_pauses[f'{who} gen{g}'] = (len(d), float(np.sum(d)), float(np.max(d)))
    n_clock = len(c.get('ctrl_clock_cb', []))
    n_cb = len(c.get('ctrl_cb0', []))
    return {'rows': rows, 'n': len(ks), 'wall_s': traj['counters']['wall_time_s'], 'samples': n_samples,
            'clock_callbacks': n_clock, 'measurement_callbacks': n_cb, 'cpu_per_sample': cpu_per,
            'gc': gc_pauses, 'grid': ctrl_p,
            'x_realtime': float(traj['counters']['sim_time_s']) / traj['counters']['wall_time_s']}


def _reference_simulator(grid: dict[str, Any]):
    """The in-process simulator of the loop's case and scenario (the controller's grid parameters)."""
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator

    scenario = Scenario.from_options(
        scenario_file=grid.get('scenario_file', ''), fault_bus=grid.get('fault_bus', 0),
        fault_cycles=grid.get('fault_cycles', 0.0), fault_at_s=grid.get('fault_at_s', 0.0),
        trip_line=grid.get('trip_line', ''), duration_s=grid['duration_s'])
    return make_simulator(grid.get('case', 'four_machine'), scenario)


def in_process_step(grid: dict[str, Any]) -> dict[str, list[float]]:
    """compute() of the node's controller in run_closed_loop (bench_ch4's measurement), on the
    loop's case and scenario."""
    from tcsc_control.registry import make_controller
    from tcsc_sim.plant import PlantDescription
    from tcsc_sim.simulator import run_closed_loop

    sim = _reference_simulator(grid)
    duration = float(grid['duration_s'])
    ctrl = make_controller('coordinated', PlantDescription.from_simulator(sim))
    wall: list[float] = []
    cpu: list[float] = []

    class Timed:
        def reset(self):
            ctrl.reset()

        def compute(self, sample):
            c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
            u = ctrl.compute(sample)
            wall.append((time.perf_counter_ns() - t0) * NS)
            cpu.append((time.thread_time_ns() - c0) * NS)
            return u

        def diagnostics(self):
            return ctrl.diagnostics()

    run_closed_loop(sim, Timed(), duration)
    return {'wall': wall, 'cpu': cpu, 'plant': PlantDescription.from_simulator(sim)}


def replay_step(plant, grid: dict[str, Any], gap_ms: float, reps: int = 3) -> dict[str, list[float]]:
    """compute() of a fresh controller on the in-process run's samples, back to back and with
    ``gap_ms`` between calls (sleeping, and busy-waiting), interleaved ``reps`` times: what the
    loop's idle time between samples alone does to the step (cache and predictor state), no ROS."""
    from tcsc_control.registry import make_controller
    from tcsc_sim.simulator import run_closed_loop

    sim = _reference_simulator(grid)
    duration = float(grid['duration_s'])
    ctrl = make_controller('coordinated', plant)
    samples = []

    class Recorded:
        def reset(self):
            ctrl.reset()

        def compute(self, sample):
            samples.append(sample)
            return ctrl.compute(sample)

        def diagnostics(self):
            return ctrl.diagnostics()
    run_closed_loop(sim, Recorded(), duration)
    gap = gap_ms * 1e-3

    def spin() -> None:
        end = time.perf_counter() + gap
        while time.perf_counter() < end:
            pass
    waits = {'back to back': None, f'{gap_ms:g} ms sleep between calls': lambda: time.sleep(gap),
             f'{gap_ms:g} ms busy-wait between calls': spin}
    out: dict[str, list[float]] = {name: [] for name in waits}
    for _ in range(reps):
        for name, wait in waits.items():
            c = make_controller('coordinated', plant)
            c.reset()
            wall = []
            for sample in samples:
                if wait is not None:
                    wait()
                t0 = time.perf_counter_ns()
                c.compute(sample)
                wall.append((time.perf_counter_ns() - t0) * NS)
            out[name].append(float(np.median(wall)))
    return out


def micro() -> dict[str, float]:
    """µs per call of the rotor-angle message's encode / serialize / deserialize / decode."""
    import timeit

    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import Float64MultiArray

    import msg_defs
    from msg_defs import decode, encode

    vals = np.array([0.1, 0.2, 0.3])
    msg = encode(msg_defs.ROTOR_ANGLES, 1.0, 60, vals, (2, 3, 4))
    raw = serialize_message(msg)
    n = 5000
    out = {}
    for name, fn in (('encode', lambda: encode(msg_defs.ROTOR_ANGLES, 1.0, 60, vals, (2, 3, 4))),
                     ('serialize_message', lambda: serialize_message(msg)),
                     ('deserialize_message', lambda: deserialize_message(raw, Float64MultiArray)),
                     ('decode', lambda: decode(msg_defs.ROTOR_ANGLES, msg, expected_ids=(2, 3, 4)))):
        out[name] = min(timeit.repeat(fn, number=n, repeat=3)) / n * 1e6
    out['bytes'] = len(raw)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--role', choices=('sim', 'ctrl', 'ping', 'pong', 'listen'), help=argparse.SUPPRESS)
    ap.add_argument('--probe-out', help=argparse.SUPPRESS)
    ap.add_argument('--n', type=int, default=3000, help=argparse.SUPPRESS)
    ap.add_argument('--duration', type=float, default=10.0, help='simulated seconds of the loop')
    ap.add_argument('--no-record', dest='record', action='store_false', help='no recorder process')
    ap.add_argument('--pingpong', type=int, default=3000, help='round trips of the floor')
    ap.add_argument('--keep', default='', help='keep the probes, logs and trajectory in this folder')
    ap.add_argument('--rec-nice', type=int, default=0, help='start the recorder with this nice increment')
    ap.add_argument('--floor-only', action='store_true', help='the two floors only (no loop, no references)')
    ap.add_argument('--clock-last', action='store_true',
                    help='variant: the simulator publishes /clock after the measurements (not before the angles)')
    ap.add_argument('--pin', default='', metavar='sim=0,ctrl=1,rec=0',
                    help='CPU placement of the loop processes (sched_setaffinity)')
    for who in ('sim', 'ctrl', 'rec'):
        ap.add_argument(f'--{who}-param', action='append', default=[], metavar='NAME=VALUE',
                        help=f'a {who} node parameter over the tcsc_scenario ones (a variant to measure)')
    args, ros_args = ap.parse_known_args()
    if args.role == 'sim':
        return role_sim(args.probe_out, ros_args)
    if args.role == 'ctrl':
        return role_ctrl(args.probe_out, ros_args)
    if args.role == 'ping':
        return role_ping(args.probe_out, args.n)
    if args.role == 'pong':
        return role_pong(args.probe_out, args.n)
    if args.role == 'listen':
        return role_listen(args.probe_out, args.n)

    for item in filter(None, args.pin.split(',')):
        who, _, cpus = item.partition('=')
        PIN[who] = {int(c) for c in cpus.split('+')}
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(REPO), env.get('PYTHONPATH', '')]).rstrip(os.pathsep)
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(args.keep or tmpdir)
        tmp.mkdir(parents=True, exist_ok=True)
        (tmp / 'pp').mkdir(exist_ok=True)
        floor = pingpong(args.pingpong, env, tmp / 'pp')
        floor3 = pingpong(args.pingpong, env, tmp / 'pp3', listener=True)
        if args.floor_only:
            print(f'# floors: rmw {os.environ.get("RMW_IMPLEMENTATION", "default")}, '
                  + ', '.join(f'{k}={v}' for k, v in sorted(os.environ.items()) if k.startswith(('FASTDDS', 'RMW_FASTRTPS'))))
            print(f'{"interval":44s} {"2-proc med":>10s} {"+reader med":>11s}')
            for key in ('ping_publish', 'pong_publish', 'ping_publish+deliver_there', 'pong_publish+deliver_back', 'rtt'):
                print(f'{key:44s} {_summary(floor[key])[0]:10.3f} {_summary(floor3[key])[0]:11.3f}')
            return 0
        if args.clock_last:
            env['TCSC_WAC_BENCH_CLOCK_LAST'] = '1'
        loop = closed_loop(args, env, tmp)
    ref = in_process_step(loop['grid'])
    period_med = _summary(loop['rows']['period'])[0]
    replay = replay_step(ref['plant'], loop['grid'], gap_ms=round(period_med, 1))
    mic = micro()

    print(f'# bench_ros_breakdown: {time.strftime("%Y-%m-%d %H:%M")}, ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}, '
          f'executor {os.environ.get("TCSC_WAC_EXECUTOR", "events")}, load average {os.getloadavg()}')
    print(f'\n## floor: bare two-process rclpy ping-pong ({floor["n"]} round trips, angle-sized ping '
          f'{mic["bytes"]} B CDR, command-sized reply)')
    print(f'{"interval":44s} {"median ms":>10s} {"p90 ms":>8s} {"mean ms":>8s}')
    for key in ('ping_publish', 'deliver_there', 'pong_turnaround', 'pong_publish', 'deliver_back',
                'ping_publish+deliver_there', 'pong_publish+deliver_back', 'rtt'):
        m, p, a = _summary(floor[key])
        print(f'{key:44s} {m:10.3f} {p:8.3f} {a:8.3f}')
    print(f'\n## floor with a third process reading both topics raw (the recorder\'s part, RECORDER_QOS; '
          f'{floor3["n"]} round trips)')
    print(f'{"interval":44s} {"median ms":>10s} {"p90 ms":>8s} {"mean ms":>8s} {"2-proc med":>10s}')
    for key in ('ping_publish', 'pong_publish', 'ping_publish+deliver_there', 'pong_publish+deliver_back', 'rtt'):
        m, p, a = _summary(floor3[key])
        print(f'{key:44s} {m:10.3f} {p:8.3f} {a:8.3f} {_summary(floor[key])[0]:10.3f}')
    print(f'\n## loop: lockstep, {"3 processes + recorder" if args.record else "2 processes"}, coordinated, '
          f'{"/clock after the measurements, " if args.clock_last else ""}'
          f'{loop["n"]} samples, {loop["x_realtime"]:.1f}× real time ({loop["wall_s"]:.2f} s wall)')
    print('(a publish() may return after the peer\'s callback ran: rows 4+5 and 9+10 are the well-defined sums)')
    print(f'{"interval (consecutive; 1-10 add up to the period)":52s} {"median ms":>10s} {"p90 ms":>8s} '
          f'{"mean ms":>8s} {"share":>6s}')
    rows = loop['rows']
    period_mean = _summary(rows['period'])[2]
    order = sorted((k for k in rows if k[0].isdigit() and '+' not in k.split()[0]),
                   key=lambda s: (int(s.split()[0].rstrip('ab')), s))
    order += sorted(k for k in rows if '+' in k.split()[0])
    for key in order + ['period'] + sorted(k for k in rows if k.startswith('p ')):
        m, p, a = _summary(rows[key])
        share = f'{a / period_mean * 100:5.1f}%' if key[0].isdigit() and key.split()[0].isdigit() else ''
        print(f'{key:52s} {m:10.3f} {p:8.3f} {a:8.3f} {share:>6s}')
    print(f'controller callbacks: {loop["measurement_callbacks"]} measurement, {loop["clock_callbacks"]} /clock')
    print('garbage collections during the loop (count, total ms, max ms): '
          + (', '.join(f'{k} {n} / {t:.2f} / {m:.2f}' for k, (n, t, m) in loop['gc'].items()) or 'none'))
    cpu = loop['cpu_per_sample']
    print('CPU time per sample (ms): ' + ', '.join(f'{k} {v:.3f}' for k, v in cpu.items())
          + f'; total {sum(cpu.values()):.3f} = {sum(cpu.values()) / period_mean:.2f} cores busy over the mean period')
    rm, rp, _ = _summary(ref['wall'])
    cm, _, _ = _summary(ref['cpu'])
    lm = _summary(rows['7 controller: compute()'])[0]
    print(f'\n## in-process references (this process, same run; case {loop["grid"].get("case")!r})')
    print(f'compute() in run_closed_loop (bench_ch4): median {rm:.3f} ms, p90 {rp:.3f} ms, CPU median {cm:.3f} ms; '
          f'in the loop {lm:.3f} ms = {lm / rm:.2f}×')
    print('µs per call: ' + ', '.join(f'{k} {v:.1f}' for k, v in mic.items() if k != 'bytes'))
    print('compute() replayed on the in-process samples, fresh controller, no ROS (median ms per pass; passes '
          'interleaved):')
    for name, meds in replay.items():
        print(f'  {name:34s} {float(np.median(meds)):.3f}   passes ' + ' '.join(f'{m:.3f}' for m in meds))
    rtt = _summary(floor['rtt'])[0]
    per = _summary(rows['period'])[0]
    print(f'\nloop period median {per:.3f} ms vs floor round trip {rtt:.3f} ms + in-process step {rm:.3f} ms '
          f'= {rtt + rm:.3f} ms: ratio {per / (rtt + rm):.2f} (target ≤ 1.3)')
    rtt3 = _summary(floor3['rtt'])[0]
    gap_key = next(k for k in replay if 'sleep' in k)
    cold = float(np.median(replay[gap_key]))
    print(f'against the floor with the raw reader {rtt3:.3f} ms + the step replayed with the loop\'s idle gap '
          f'{cold:.3f} ms = {rtt3 + cold:.3f} ms: ratio {per / (rtt3 + cold):.2f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
