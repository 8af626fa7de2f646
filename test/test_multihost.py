"""Multi-host operation over DDS: three network namespaces on a private bridge, a wide-area delay.

Topology (all created by the test, removed in ``finally`` even when it fails; nothing is added to
the machine's real interfaces — every veth is created inside the namespaces):

    substation  (10.77.0.1)  tcsc_simulator, lockstep
    control-ctr (10.77.0.2)  tcsc_channel (realtime relay, the WAN delay) + coordinated controller
                             in namespace /remote
    tcsc-site   (10.77.0.3)  tcsc_recorder (plant-side topics: PMU streams and the TCSC command)
    wan                      bridge br0 joining the three veths

The imposed one-way delays are D_meas (substation → control centre) and D_cmd (back). ``tc netem``
is used when the kernel has it; this machine's kernel has no sch_netem (``tc qdisc add ... netem``
fails with "Specified qdisc kind is unknown"), so the delay is then imposed by the tcsc_channel
relay in real-time mode at the control centre's ingress/egress — the DDS traffic still crosses the
veth/bridge network between the namespaces (UDP only: FASTDDS_BUILTIN_TRANSPORTS=UDPv4 disables
the shared-memory transport, which would otherwise bypass the network). Discovery:
ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET inside the namespaces (their only network is the private
bridge) and a private ROS_DOMAIN_ID.

Checks: the lockstep closed loop over three hosts reproduces the in-process loop exactly (the relay
only delays); the latency recorded at the tcsc-site (bag receive time of command k minus that of
measurement k) and the simulator's wall time per sample are D_meas + D_cmd plus a few ms; RTPS
packets crossed the control centre's veth; no RTPS packet of this test's domain and no packet from
the private subnet appeared on the real interfaces (raw-socket sniffer); no namespace is left.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

pytestmark = [pytest.mark.multihost, pytest.mark.ros]

TAG = f'{os.getpid() % 100000}'
NS = {'sub': f'tcsc_sub_{TAG}', 'cc': f'tcsc_cc_{TAG}', 'site': f'tcsc_site_{TAG}', 'wan': f'tcsc_wan_{TAG}'}
ADDR = {'sub': '10.77.0.1', 'cc': '10.77.0.2', 'site': '10.77.0.3'}
DOMAIN = int(os.environ.get('ROS_DOMAIN_ID', '87')) % 100 + 6   # <= 101: RTPS ports below the ephemeral range
D_MEAS_MS, D_CMD_MS = 40.0, 25.0
SCEN = {'case': 'four_machine', 'fault_bus': 2, 'fault_cycles': 20.0, 'duration_s': 1.5}


def _sh(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(list(args), capture_output=True, text=True, check=check, timeout=20)


def _nsexec(ns: str, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    return _sh('ip', 'netns', 'exec', ns, *args, check=check)


def _netns_unavailable() -> str | None:
    if os.geteuid() != 0:
        return 'needs root (network namespaces, veth, raw sockets)'
    if shutil.which('ip') is None:
        return 'iproute2 (`ip`) is not installed'
    probe = f'tcsc_probe_{TAG}'
    r = _sh('ip', 'netns', 'add', probe, check=False)
    if r.returncode != 0:
        return f'`ip netns add` does not work here: {r.stderr.strip()}'
    _sh('ip', 'netns', 'del', probe, check=False)
    return None


def _netem_available(ns: str, dev: str) -> bool:
    r = _nsexec(ns, 'tc', 'qdisc', 'add', 'dev', dev, 'root', 'netem', 'delay', '1ms', check=False)
    if r.returncode == 0:
        _nsexec(ns, 'tc', 'qdisc', 'del', 'dev', dev, 'root', check=False)
        return True
    return False


def _build_network() -> None:
    for ns in NS.values():
        _sh('ip', 'netns', 'add', ns)
        _nsexec(ns, 'ip', 'link', 'set', 'lo', 'up')
    wan = NS['wan']
    _nsexec(wan, 'ip', 'link', 'add', 'br0', 'type', 'bridge', 'mcast_snooping', '0')
    _nsexec(wan, 'ip', 'link', 'set', 'br0', 'up')
    for host in ('sub', 'cc', 'site'):
        _nsexec(wan, 'ip', 'link', 'add', f'b-{host}', 'type', 'veth', 'peer', 'name', 'eth0', 'netns', NS[host])
        _nsexec(wan, 'ip', 'link', 'set', f'b-{host}', 'master', 'br0')
        _nsexec(wan, 'ip', 'link', 'set', f'b-{host}', 'up')
        _nsexec(NS[host], 'ip', 'addr', 'add', f'{ADDR[host]}/24', 'dev', 'eth0')
        _nsexec(NS[host], 'ip', 'link', 'set', 'eth0', 'up')
        _nsexec(NS[host], 'ip', 'route', 'add', '224.0.0.0/4', 'dev', 'eth0')


def _teardown_network() -> list[str]:
    for ns in NS.values():
        _sh('ip', 'netns', 'del', ns, check=False)
    left = _sh('ip', 'netns', 'list', check=False).stdout
    return [ns for ns in NS.values() if ns in left]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.update({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'ROS_DOMAIN_ID': str(DOMAIN),
                'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4', 'OPENBLAS_NUM_THREADS': '1', 'PYTHONUNBUFFERED': '1'})
    env.pop('ROS_STATIC_PEERS', None)
    return env


def _spawn(ns: str, module: str, node: str, params: dict, tmp: Path, extra: tuple[str, ...] = ()) -> subprocess.Popen:
    pfile = tmp / f'{node}.yaml'
    # '/**': the one node of the process, whatever namespace a remapping gives it
    pfile.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    log = open(tmp / f'{node}.log', 'w')
    return subprocess.Popen(['ip', 'netns', 'exec', ns, sys.executable, '-m', module, '--ros-args',
                             '--params-file', str(pfile), *extra],
                            env=_env(), stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)


SNIFFER = r'''
import signal, socket, struct, sys, time, json
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
dev, seconds, lo, hi, subnet = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x0003))
try:
    s.bind((dev, 0))
except OSError as exc:
    print(json.dumps({'dev': dev, 'skipped': str(exc)}), flush=True)
    sys.exit(0)
s.settimeout(0.2)
rtps = private = total = 0
t0 = time.monotonic()
while time.monotonic() - t0 < seconds and not stop:
    try:
        f = s.recv(65535)
    except (socket.timeout, InterruptedError):
        continue
    total += 1
    if len(f) < 42 or struct.unpack('!H', f[12:14])[0] != 0x0800:
        continue
    src = socket.inet_ntoa(f[26:30]); dst = socket.inet_ntoa(f[30:34])
    if src.startswith(subnet) or dst.startswith(subnet):
        private += 1
    if f[23] == 17:
        ihl = (f[14] & 0x0F) * 4
        port = struct.unpack('!H', f[14 + ihl + 2:14 + ihl + 4])[0]
        if lo <= port <= hi or f[14 + ihl + 8:14 + ihl + 12] == b'RTPS':   # RTPS on any port
            rtps += 1
print(json.dumps({'dev': dev, 'rtps': rtps, 'private_subnet': private, 'frames': total}), flush=True)
'''


def _sniff(ns: str | None, dev: str, seconds: float) -> subprocess.Popen:
    lo, hi = 7400 + 250 * DOMAIN, 7400 + 250 * DOMAIN + 249
    cmd = [sys.executable, '-c', SNIFFER, dev, str(seconds), str(lo), str(hi), '10.77.0.']
    if ns:
        cmd = ['ip', 'netns', 'exec', ns] + cmd
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _real_interfaces() -> list[str]:
    """The machine's own interfaces that are up (the root namespace; loopback excluded)."""
    out = []
    for _, name in socket.if_nameindex():
        try:
            state = Path(f'/sys/class/net/{name}/operstate').read_text().strip()
        except OSError:
            state = 'unknown'
        if name != 'lo' and state in ('up', 'unknown'):
            out.append(name)
    return out


def test_three_hosts_closed_loop_with_wide_area_delay(tmp_path):
    reason = _netns_unavailable()
    if reason:
        pytest.skip(reason)
    from tcsc_control.bag.reader import read_run
    from tcsc_control.registry import make_controller
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    procs: dict[str, subprocess.Popen] = {}
    sniffers: list[subprocess.Popen] = []
    try:
        _build_network()
        use_netem = _netem_available(NS['sub'], 'eth0')
        relay_delay = {'meas_delay_ms': 0.0, 'cmd_delay_ms': 0.0} if use_netem else \
            {'meas_delay_ms': D_MEAS_MS, 'cmd_delay_ms': D_CMD_MS}
        if use_netem:
            _nsexec(NS['sub'], 'tc', 'qdisc', 'add', 'dev', 'eth0', 'root', 'netem', 'delay', f'{D_MEAS_MS}ms')
            _nsexec(NS['cc'], 'tc', 'qdisc', 'add', 'dev', 'eth0', 'root', 'netem', 'delay', f'{D_CMD_MS}ms')
        window = 60.0
        sniffers = [_sniff(NS['cc'], 'eth0', window)] + [_sniff(None, dev, window) for dev in _real_interfaces()]
        bag = tmp_path / 'bag'
        procs['recorder'] = _spawn(NS['site'], 'tcsc_control.bag.recorder_node', 'tcsc_recorder',
                                   {'output': str(bag), 'overwrite': True}, tmp_path)
        procs['relay'] = _spawn(NS['cc'], 'tcsc_control.channel.channel_node', 'tcsc_channel',
                                dict(relay_delay, mode='realtime'), tmp_path)
        procs['controller'] = _spawn(NS['cc'], 'tcsc_control.nodes.coordinated_node', 'tcsc_coordinated_controller',
                                     dict(SCEN, policy='coordinated', stats_out=str(tmp_path / 'ctrl.json')),
                                     tmp_path, ('-r', '__ns:=/remote'))
        time.sleep(3.0)   # let the recorder discover before the first sample
        traj = tmp_path / 'trajectory.json'
        procs['simulator'] = _spawn(NS['sub'], 'tcsc_sim.nodes.simulator_node', 'tcsc_simulator',
                                    dict(SCEN, mode='lockstep', start_timeout_s=30.0, command_timeout_s=2.0,
                                         wait_for_nodes=['tcsc_recorder'], trajectory_out=str(traj)), tmp_path)
        procs['simulator'].wait(timeout=50)
        time.sleep(1.0)
        for name in ('controller', 'relay', 'recorder'):
            _stop(procs[name])
        logs = {n: (tmp_path / f'{n_}.log').read_text() for n, n_ in
                (('sim', 'tcsc_simulator'), ('relay', 'tcsc_channel'), ('recorder', 'tcsc_recorder'))}
        assert procs['simulator'].returncode == 0 and traj.exists(), logs['sim']
        run = json.loads(traj.read_text())
    finally:
        for p in procs.values():
            _stop(p)
        sniffed = []
        for s in sniffers:
            if s.poll() is None:
                s.send_signal(signal.SIGTERM)
            try:
                out = s.communicate(timeout=5)[0]
                sniffed.append(json.loads(out.strip().splitlines()[-1]) if out.strip() else {'error': 'no output'})
            except (subprocess.TimeoutExpired, json.JSONDecodeError, IndexError) as exc:
                s.kill()
                sniffed.append({'error': repr(exc)})
        left = _teardown_network()
    assert not left, f'namespaces left behind: {left}'

    # 1. the closed loop works and is exactly the in-process loop (the link only delays)
    c = run['counters']
    assert c['missed'] == 0 and c['rejected'] == 0 and c['watchdog_trips'] == 0, c
    scen = Scenario.from_options(fault_bus=SCEN['fault_bus'], fault_cycles=SCEN['fault_cycles'],
                                 duration_s=SCEN['duration_s'])
    ref = run_closed_loop(make_simulator('four_machine', scen),
                          make_controller('coordinated', make_simulator('four_machine', scen)))
    angles = np.array([r['rel_angles_rad'] for r in run['samples']])
    assert angles.shape == ref.rel_angles_rad.shape
    assert np.max(np.abs(angles - ref.rel_angles_rad)) < 1e-9
    assert c['lost_synchronism_at_s'] is None
    ctrl_stats = json.loads((tmp_path / 'ctrl.json').read_text())['counters']   # its parameters applied
    assert ctrl_stats['policy'] == 'coordinated' and ctrl_stats['fallbacks'] == 0 and ctrl_stats['rejected'] == 0

    # 2. the latency recorded at the tcsc-site matches the imposed round trip
    data = read_run(str(bag))
    meas = data.require('grid/rotor_angles')
    cmd = data.require('tcsc/susceptance_cmd')
    t_meas = {int(k): int(s) for k, s in zip(meas.sample, meas.stamp_ns)}
    rtt = np.array([(s - t_meas[int(k)]) * 1e-6 for k, s in zip(cmd.sample, cmd.stamp_ns) if int(k) in t_meas])
    imposed = D_MEAS_MS + D_CMD_MS
    # the simulator waits for the recorder (wait_for_nodes) before sample 0: every pair is in the bag
    assert rtt.size >= 0.95 * len(run['samples']), (rtt.size, len(run['samples']))
    # both ends are receive times at the recorder, each with its own callback jitter (tens of ms
    # now and then on a loaded 2-core box): bound a low percentile, not the minimum
    assert np.percentile(rtt, 10) >= imposed - 5.0, np.percentile(rtt, [0, 10, 50, 90])
    assert imposed <= np.median(rtt) < imposed + 30.0, np.median(rtt)   # + DDS and the controller step
    per_sample_ms = c['wall_time_s'] / c['samples'] * 1e3
    assert imposed <= per_sample_ms < imposed + 40.0, per_sample_ms

    # 3. DDS crossed the private network, never the real interfaces
    cc_sniff, real = sniffed[0], sniffed[1:]
    assert cc_sniff.get('rtps', 0) > 100, cc_sniff
    assert real and all('skipped' not in r for r in real), real
    for r in real:
        assert r.get('rtps') == 0 and r.get('private_subnet') == 0, real
    print(f'\nmultihost: netem={use_netem}, imposed round trip {imposed:.1f} ms, recorded at tcsc-site: '
          f'median {np.median(rtt):.1f} ms, p95 {np.percentile(rtt, 95):.1f} ms, min {rtt.min():.1f} ms; '
          f'({rtt.size} pairs of {len(run["samples"])} samples); simulator wall time per sample {per_sample_ms:.1f} ms; RTPS packets on the control centre veth '
          f'{cc_sniff["rtps"]}; on the real interfaces {[r.get("rtps") for r in real]}')


def test_teardown_after_a_failed_build_leaves_nothing(monkeypatch):
    """A build that fails halfway (here: attaching a veth to the bridge) is cleaned up completely."""
    reason = _netns_unavailable()
    if reason:
        pytest.skip(reason)
    real = _nsexec

    def failing(ns, *args, check=True):
        if 'master' in args:
            raise subprocess.CalledProcessError(1, ['ip', *args], stderr='injected failure')
        return real(ns, *args, check=check)

    monkeypatch.setattr(sys.modules[__name__], '_nsexec', failing)
    try:
        with pytest.raises(subprocess.CalledProcessError):
            _build_network()
        assert NS['sub'] in _sh('ip', 'netns', 'list').stdout   # something was created
    finally:
        left = _teardown_network()
    assert not left, left
    assert not any(name.startswith(('b-sub', 'b-cc', 'b-site')) for _, name in socket.if_nameindex())
