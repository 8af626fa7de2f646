"""``tcsc_scenario --measurement pmu --transport c37118`` (issue 19): the runner's wiring of
simulator -> tcsc_pmu_server -> TCP on 127.0.0.1 -> tcsc_pdc_client -> estimator, and a short run
that equals the in-ROS transport up to the single-precision rounding of the hop (the loop itself:
test_c37118_loop.py)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.ros


def _plan(tmp_path, *argv):
    from tcsc_control.scenario_runner import build_parser, plan_nodes

    args = build_parser().parse_args(['--out', str(tmp_path), '--measurement', 'pmu', *argv])
    return plan_nodes(args, tmp_path)


def test_c37118_transport_wiring(tmp_path):
    """(No processes: the parameters, remappings and start order the runner hands the nodes.)"""
    from tcsc_control.scenario_runner import SIM_FRAMES_TOPIC

    ros = _plan(tmp_path)
    assert 'pmu_server' not in ros and 'pdc_client' not in ros and ros['simulator'].remap == ()
    assert ros['simulator'].params['relay_nodes'] == ['tcsc_state_estimator']
    plan = _plan(tmp_path, '--transport', 'c37118', '--pmu-rate', '30')
    roles = list(plan)
    assert roles.index('pmu_server') < roles.index('pdc_client') < roles.index('simulator') == len(roles) - 1
    sim, server, client, est = (plan[r] for r in ('simulator', 'pmu_server', 'pdc_client', 'estimator'))
    assert sim.remap == (f'grid/pmu_frames:={SIM_FRAMES_TOPIC}',)
    assert set(sim.params['relay_nodes']) == {'tcsc_state_estimator', 'tcsc_pmu_server'}
    assert server.params['frames_topic'] == SIM_FRAMES_TOPIC and 'frames_topic' not in client.params
    assert server.params['bind_address'] == client.params['host'] == '127.0.0.1'
    assert 0 < server.params['port'] == client.params['port'] < 65536
    assert server.params['allowed_publishers'] == ['tcsc_simulator']
    assert 'tcsc_pdc_client' in est.params['allowed_publishers']
    for p in (server.params, client.params):      # one stream layout on both ends and the estimator
        assert p['pmu_rate_fps'] == est.params['pmu_rate_fps'] == 30.0 and p['case'] == est.params['case']
    assert SIM_FRAMES_TOPIC in plan['recorder'].params['topics']
    fixed = _plan(tmp_path, '--transport', 'c37118', '--c37118-port', '47131', '--no-record')
    assert fixed['pmu_server'].params['port'] == fixed['pdc_client'].params['port'] == 47131
    assert 'recorder' not in fixed


def test_c37118_transport_carries_the_run_authenticated(tmp_path):
    from msg_defs.auth import write_key_file

    key = tmp_path / 'psk'
    write_key_file(str(key))
    plan = _plan(tmp_path, '--transport', 'c37118', '--auth-key-file', str(key))
    est, server, client = plan['estimator'].params, plan['pmu_server'].params, plan['pdc_client'].params
    assert server['auth_key_file'] == client['auth_key_file'] == est['auth_key_file'] == str(key.resolve())
    assert server['auth_nonce'] == client['auth_nonce'] == est['auth_nonce'] != 0


def _run(out, domain, *extra):
    proc = subprocess.run([sys.executable, '-m', 'tcsc_control.scenario_runner', '--case', 'four_machine',
                           '--fault-bus', '3', '--fault-cycles', '3', '--controller', 'coordinated',
                           '--measurement', 'pmu', '--duration', '3', '--out', str(out), '--json',
                           '--domain-id', domain, *extra], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    traj = json.loads((out / 'trajectory.json').read_text())
    return json.loads(proc.stdout), traj, np.asarray([r['rel_angles_rad'] for r in traj['samples']])


@pytest.mark.slow
def test_c37118_transport_run_equals_the_ros_transport(tmp_path):
    """gen3_3c, 3 s, exact PMUs at 60 fps: stable over both transports (the verdict of the in-ROS
    PMU loop in every member of its round-off ensemble, docs/pmu.md), every frame across TCP,
    nothing dropped or malformed, no reconnect, and the trajectories equal within the single
    precision of the C37.118.2 float phasors (test_c37118_loop.py's 1e-5 rad) but not bit for bit
    (the frames did cross the hop)."""
    base = int(os.environ['ROS_DOMAIN_ID']) % 100
    s_ros, _, ros = _run(tmp_path / 'ros', str(base + 2), '--no-record')
    s, traj, c37 = _run(tmp_path / 'c37118', str(base + 3), '--transport', 'c37118')
    assert s_ros['transport'] == 'ros' and 'c37118' not in s_ros
    assert s['transport'] == 'c37118' and s['stable'] is True and s_ros['stable'] is True
    assert s['samples'] == s_ros['samples'] == 181
    assert s['missed'] == 0 and s['rejected'] == 0 and s['fallbacks'] == 0 and s['intrusions'] == 0
    assert traj['counters']['start_retries'] == 0          # the TCP session streamed before sample 0
    c = s['c37118']
    assert c['frames_sent'] == c['frames_published'] == 181 and c['server']['served'] == 181
    assert c['dropped'] == 0 and c['malformed'] == 0 and c['reconnects'] == 0
    assert c['client']['off_grid'] == 0 and c['server']['withheld'] == 0
    assert s['estimator']['published'] == 181 and s['estimator']['no_estimate'] == 0
    msgs = s['bag_analysis']['runs'][0]['messages']           # both ends of the hop in the bag
    assert msgs['/sim/pmu_frames'] == msgs['/grid/pmu_frames'] == 181
    gap = float(np.max(np.abs(c37 - ros)))
    print(f'c37118 vs ros transport, gen3_3c 3 s: max |d delta| = {gap:.3g} rad')
    assert 0 < gap < 1e-5
