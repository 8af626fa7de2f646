"""Issue 17's attacks, run as separate processes on a private domain (acceptance).

* The spoofer (test/fixtures/spoof_commander.py): a foreign process answering every sample with
  u = ±0.5 (switching every 30 samples) on the 20-cycle gen-2 contingency, lockstep, coordinated.
  With authentication on, none of its commands is applied: the trajectory equals the unattacked
  authenticated run sample for sample, the alarm fires, its commands are counted as rejected and
  the bag verified with the key holds only the controller's commands. With authentication off,
  the intrusion alarm fires within 1 s of its first command and the default policy (nominal)
  keeps u = 0: the run stays stable, as without control.
* The flood (test/fixtures/flood_publisher.py): malformed messages on the command and the
  measurement topic during a realtime run; the run completes, stable, everything counted.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
DOMAIN = str(int(os.environ['ROS_DOMAIN_ID']) % 100 + 4)   # the suite's own +4: no other test's traffic
SCEN = ['--case', 'four_machine', '--fault-bus', '2', '--fault-cycles', '20', '--controller', 'coordinated',
        '--duration', '10']
N_SAMPLES = 601


def _env() -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=DOMAIN, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    env.pop('ROS_STATIC_PEERS', None)
    return env


def _scenario(out: Path, *extra: str, mode: str = 'lockstep') -> tuple[dict, dict]:
    proc = subprocess.run([sys.executable, '-m', 'tcsc_control.scenario_runner', *SCEN, '--mode', mode,
                           '--out', str(out), '--json', '--domain-id', DOMAIN, *extra],
                          capture_output=True, text=True, timeout=300, env=_env(), cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(proc.stdout), json.loads((out / 'trajectory.json').read_text())


@contextmanager
def _attacker(script: str, report: Path):
    proc = subprocess.Popen([sys.executable, str(ROOT / 'test' / 'fixtures' / script), '--report', str(report)],
                            env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = proc.stdout.readline()
        assert 'ready' in line, line + (proc.stdout.read() if proc.poll() is not None else '')
        time.sleep(0.5)
        yield report
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _report(path: Path) -> dict:
    return json.loads(path.read_text())


def _u(traj: dict) -> np.ndarray:
    return np.array([s['u_pu'] for s in traj['samples']])


def _angles(traj: dict) -> np.ndarray:
    return np.array([s['rel_angles_rad'] for s in traj['samples']])


def _wait_for(tmp: Path, node: str) -> str:
    """A parameter file making the simulator start only once ``node`` listens (the attacker has
    joined before the run: discovery alone could otherwise let a one-second lockstep run finish
    before the new simulator process and the attacker have found each other)."""
    path = tmp / f'wait_for_{node}.yaml'
    path.write_text(f'tcsc_simulator:\n  ros__parameters:\n    wait_for_nodes: [{node}]\n')
    return str(path)


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    from msg_defs.auth import write_key_file

    tmp = tmp_path_factory.mktemp('attack')
    key = str(write_key_file(tmp / 'psk'))
    wait = ['--params-file', _wait_for(tmp, 'spoofer')]
    out = {'key': key}
    out['reference'] = _scenario(tmp / 'reference', '--auth-key-file', key)
    with _attacker('spoof_commander.py', tmp / 'spoof_auth.json') as rep:
        out['auth'] = _scenario(tmp / 'auth', '--auth-key-file', key, *wait)
    out['auth_spoofer'] = _report(rep)
    with _attacker('spoof_commander.py', tmp / 'spoof_open.json') as rep:
        out['open'] = _scenario(tmp / 'open', '--no-record', *wait)
    out['open_spoofer'] = _report(rep)
    return out


def test_authenticated_run_applies_none_of_the_spoofed_commands(runs):
    ref_summary, ref = runs['reference']
    summary, traj = runs['auth']
    spoofer = runs['auth_spoofer']
    assert spoofer['commands'] > 300, spoofer                 # it did answer the samples
    assert ref_summary['intrusions'] == 0 and ref_summary['auth_rejected'] == 0
    # the trajectory equals the unattacked run, sample for sample, bit for bit
    assert len(traj['samples']) == len(ref['samples']) == N_SAMPLES
    assert np.array_equal(_angles(traj), _angles(ref)) and np.array_equal(_u(traj), _u(ref))
    assert summary['stable'] and summary['authenticated'] and summary['overridden'] == 0
    # the alarm fired and its commands were rejected as unauthenticated
    assert summary['intrusions'] >= 1 and summary['first_alarm_wall_time'] is not None
    assert summary['auth_rejected'] >= 0.9 * spoofer['commands'] and summary['missed'] == 0


def test_authenticated_bag_verifies_with_the_key(runs):
    from msg_defs.auth import load_key_file
    from tcsc_control.bag.reader import read_run

    summary, traj = runs['auth']
    bag = summary['bag']
    plain = read_run(bag)
    verified = read_run(bag, auth_key=load_key_file(runs['key']))
    untagged = verified.auth['rejected'].get('untagged', {}).get('tcsc/susceptance_cmd', 0)
    # what the recorder caught of the spoofer (it may match either commander late under load)
    assert untagged <= runs['auth_spoofer']['commands']
    assert plain.require('tcsc/susceptance_cmd').count == verified.require('tcsc/susceptance_cmd').count + untagged
    # only the controller's commands remain: one per sample, the ones the simulator applied (the
    # recorder may match the controller's command publisher late under load: compare by sample)
    cmd = verified.require('tcsc/susceptance_cmd')
    assert cmd.count > 0 and np.all(np.diff(cmd.sample) == 1)
    u = _u(traj)
    held = cmd.sample < len(u) - 1      # command k is held over [k, k+1]; the last one answers the end
    np.testing.assert_array_equal(cmd.values[held, 0], u[cmd.sample[held] + 1, 0])
    assert verified.auth['verified'] >= 3 * (N_SAMPLES - 1) and set(verified.auth['rejected']) == {'untagged'}
    proc = subprocess.run([sys.executable, '-m', 'tcsc_control.bag.analyze', bag, '--json',
                           '--auth-key-file', runs['key']], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['runs'][0]['auth']['rejected']['untagged']['tcsc/susceptance_cmd'] == untagged


def test_unauthenticated_run_alarms_within_a_second_and_stays_nominal(runs):
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    summary, traj = runs['open']
    spoofer = runs['open_spoofer']
    assert spoofer['commands'] > 300, spoofer
    assert summary['intrusions'] >= 1 and summary['on_intrusion'] == 'nominal'
    assert summary['first_alarm_wall_time'] - spoofer['first_command_wall_time'] <= 1.0
    assert summary['conflicts'] >= 1           # the controller and the spoofer disagree on samples
    # nominal compensation from the spoofer's first sample on: the contingency stays stable
    u = _u(traj)
    first = spoofer['first_sample']
    assert np.all(u[first + 1:] == 0.0) and summary['overridden'] >= 0.9 * (len(u) - 1 - first)
    assert summary['stable'] is True and summary['lost_synchronism_at_s'] is None
    if first == 0:   # the whole run at u = 0: exactly the uncontrolled run
        ref = run_closed_loop(make_simulator('four_machine', Scenario.from_options(
            fault_bus=2, fault_cycles=20, duration_s=10.0)), None)
        np.testing.assert_allclose(_angles(traj), ref.rel_angles_rad, atol=1e-9)


def test_summary_reports_security_counts_next_to_rejected_and_missed(runs):
    for name in ('reference', 'auth', 'open'):
        summary, _ = runs[name]
        for key in ('rejected', 'missed', 'intrusions', 'conflicts', 'on_intrusion', 'auth_rejected',
                    'overridden', 'authenticated'):
            assert key in summary, (name, key)


def test_malformed_flood_during_a_realtime_run_completes_and_is_counted(tmp_path):
    with _attacker('flood_publisher.py', tmp_path / 'flood.json') as rep:
        summary, traj = _scenario(tmp_path / 'flood', '--no-record', mode='realtime')
    sent = _report(rep)['sent']
    assert min(sent.values()) > 1000, sent
    assert summary['stable'] is True and len(traj['samples']) == N_SAMPLES
    stats = json.loads((tmp_path / 'flood' / 'controller_stats.json').read_text())['counters']
    assert traj['counters']['rejected'] > 0 and stats['rejected'] > 0
    assert traj['counters']['rejected'] <= sent['tcsc/susceptance_cmd']
    assert stats['rejected'] <= sent['grid/rotor_angles']
    assert summary['rejected'] == traj['counters']['rejected'] + stats['rejected']
    assert summary['intrusions'] >= 2          # the flooder, seen by the simulator and the controller


def test_spoofer_joining_a_running_realtime_loop_is_alarmed_within_a_second(tmp_path):
    """The intruder joins mid-run (realtime, 10 s): the alarm follows its first command within 1 s
    and from then on the applied command is nominal (u = 0)."""
    out = tmp_path / 'late'
    runner = subprocess.Popen([sys.executable, '-m', 'tcsc_control.scenario_runner', *SCEN, '--mode', 'realtime',
                               '--out', str(out), '--json', '--domain-id', DOMAIN, '--no-record'],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)
    try:
        log = out / 'simulator.log'
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (log.exists() and 'simulation of' in log.read_text()):
            time.sleep(0.1)
        time.sleep(2.0)                                   # the loop runs, controlled, for a while
        with _attacker('spoof_commander.py', tmp_path / 'spoof.json') as rep:
            stdout, stderr = runner.communicate(timeout=240)
    finally:
        if runner.poll() is None:
            runner.kill()
    assert runner.returncode == 0, stdout + stderr
    summary = json.loads(stdout)
    spoofer = _report(rep)
    assert spoofer['commands'] > 100 and spoofer['first_sample'] > 60, spoofer   # it joined late
    assert summary['intrusions'] >= 1
    delay = summary['first_alarm_wall_time'] - spoofer['first_command_wall_time']
    assert delay <= 1.0, delay
    traj = json.loads((out / 'trajectory.json').read_text())
    u = _u(traj)
    assert np.any(u[1:spoofer['first_sample']] != 0.0)           # the controller acted before
    # nominal from the alarm on (allow the samples in flight around it)
    k_alarm = spoofer['first_sample'] + int(np.ceil(max(delay, 0.0) * 60)) + 2
    assert np.all(u[k_alarm:] == 0.0)
    assert summary['stable'] is True
