"""``tcsc_study screen`` and the study engine (tcsc_control.study.engine) on real Dask processes.

A scheduler and two worker processes are started by the tests on 127.0.0.1 with ephemeral ports
(``dask scheduler`` / ``dask worker`` through ``python -m distributed.cli...``) and torn down
afterwards; every test checks that nothing it started is left running. No timed assertions except
the issue's 10-s bound on reaching an unreachable scheduler.
"""
from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import psutil
import pytest

from tcsc_control.study import screen
from tcsc_control.study.cli import main as study_main
from tcsc_control.study.engine import Engine, EngineError

SMALL = dict(faults='2,3,6', trip='none', controllers=('none', 'lqr'))


def _rows_only(res: dict) -> list[dict]:
    return res['rows']


# ------------------------------------------------------------------------------ a real cluster
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


class DaskProcesses:
    """A scheduler and N workers (no nanny), each its own process, all on 127.0.0.1."""

    def __init__(self, tmp_path, n_workers: int = 2) -> None:
        self.procs: list[subprocess.Popen] = []
        try:
            self._launch(tmp_path, n_workers)
        except BaseException:
            self.close()
            raise

    def _launch(self, tmp_path, n_workers: int) -> None:
        sched_file = tmp_path / f'scheduler-{os.getpid()}-{time.monotonic_ns()}.json'
        env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON='False')
        common = ['--dashboard-address', '127.0.0.1:0', '--no-dashboard']
        self.scheduler = self._start([sys.executable, '-m', 'distributed.cli.dask_scheduler',
                                      '--host', '127.0.0.1', '--port', '0', '--scheduler-file',
                                      str(sched_file), *common], env)
        deadline = time.monotonic() + 60
        while not (sched_file.exists() and sched_file.stat().st_size > 0):
            assert time.monotonic() < deadline, 'scheduler did not start'
            assert self.scheduler.poll() is None, 'scheduler exited'
            time.sleep(0.1)
        time.sleep(0.1)
        self.address = json.loads(sched_file.read_text())['address']
        assert self.address.startswith('tcp://127.0.0.1:')
        self.workers = [self._start([sys.executable, '-m', 'distributed.cli.dask_worker',
                                     self.address, '--host', '127.0.0.1', '--nthreads', '1',
                                     '--no-nanny', '--name', f'w{i}', *common], env)
                        for i in range(n_workers)]
        from distributed import Client

        with Client(self.address, timeout=30, set_as_default=False) as c:
            c.wait_for_workers(n_workers, timeout=60)
            self.worker_pids = c.run(os.getpid)       # {worker address: its pid}

    def _start(self, cmd, env) -> subprocess.Popen:
        p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
        self.procs.append(p)
        return p

    def pids(self) -> set[int]:
        out = set()
        for p in self.procs:
            with contextlib.suppress(psutil.NoSuchProcess):
                pp = psutil.Process(p.pid)
                out |= {pp.pid} | {c.pid for c in pp.children(recursive=True)}
        return out

    def close(self) -> None:
        started = self.pids()
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        gone, alive = psutil.wait_procs([psutil.Process(q) for q in started if psutil.pid_exists(q)],
                                        timeout=10)
        for q in alive:
            q.kill()
        assert not alive, f'left running: {alive}'
        assert all(p.poll() is not None for p in self.procs)


@pytest.fixture(scope='module')
def cluster(tmp_path_factory):
    c = DaskProcesses(tmp_path_factory.mktemp('dask'))
    try:
        yield c
    finally:
        c.close()


@pytest.fixture(scope='module')
def serial_small():
    tasks = screen.plan('four_machine', **SMALL)
    return screen.run_screen(tasks, Engine(0))


# ------------------------------------------------------------------------------ plan and rows
def test_plan_expands_faults_trips_and_controllers():
    tasks = screen.plan('four_machine', 'gen-terminals', 'none,adjacent', ['none', 'lqr'])
    assert [t['fault_bus'] for t in tasks[:2]] == [1, 1]
    # bus 1: no switching + its one line 1-5; gens 1..4 each have one line
    assert len(tasks) == 4 * 2 * 2
    assert {t['trip'] for t in tasks if t['fault_bus'] == 3} == {'', '3-7'}
    assert len({t['task_id'] for t in tasks}) == len(tasks)
    assert len(screen.plan('four_machine', 'all-buses', 'none', ['none'])) == 8
    with pytest.raises(screen.ScreenError, match='unknown controller'):
        screen.plan('four_machine', '2', 'none', ['nope'])
    with pytest.raises(screen.ScreenError, match='--cycles'):
        screen.plan('four_machine', '2', 'none', ['none'], metric='verdict')
    with pytest.raises(screen.ScreenError, match='--trip'):
        screen.plan('four_machine', '2', '6_7', ['none'])


def test_cli_errors_exit_2(capsys):
    assert study_main(['screen', '--controllers', 'nope', '--workers', '0']) == 2
    assert 'unknown controller' in capsys.readouterr().err
    assert study_main(['screen', '--faults', 'x', '--workers', '0']) == 2


@pytest.mark.timeout(120)
def test_serial_screen_ranks_weakest_first_and_cct_matches_the_chapter4_table(serial_small):
    rows = serial_small['rows']
    ccts = [r['cct_s'] for r in rows]
    assert ccts == sorted(ccts)
    assert [r['rank'] for r in rows] == list(range(1, 7))
    assert (rows[0]['fault_bus'], rows[0]['controller']) == (3, 'none')
    from tcsc_control.study import chapter4
    table = chapter4.cct_table(('none', 'lqr'), (2, 3))
    for r in rows:
        if r['fault_bus'] in (2, 3):
            assert r['cct_s'] == table[f'gen{r["fault_bus"]}'][r['controller']]['cct_s']
    assert serial_small['weakest']['lqr']['fault_bus'] == 3


@pytest.mark.timeout(120)
def test_csv_and_jsonl_round_trip_exactly(tmp_path, serial_small):
    for kind in ('csv', 'jsonl'):
        f = screen.ResultFile(str(tmp_path / f'rows.{kind}'), kind)
        f.rewrite(serial_small['rows'])
        assert f.read() == serial_small['rows']


# ------------------------------------------------------------------------------ engines agree
@pytest.mark.timeout(240)
def test_screen_on_a_real_cluster_equals_the_serial_run(cluster, serial_small, tmp_path):
    tasks = screen.plan('four_machine', **SMALL)
    with Engine(scheduler=cluster.address) as eng:
        res = screen.run_screen(tasks, eng, files=[screen.ResultFile(str(tmp_path / 'a.csv'), 'csv')])
    assert res['engine'] == {'kind': 'dask', 'scheduler': cluster.address}
    assert res['rows'] == serial_small['rows']
    assert json.dumps(res['rows']) == json.dumps(serial_small['rows'])   # bit for bit (repr)
    with open(tmp_path / 'a.csv') as fh:
        assert len(list(csv.reader(fh))) == 1 + len(tasks)


@pytest.mark.timeout(240)
def test_local_cluster_equals_serial_and_leaves_nothing_running(serial_small):
    me = psutil.Process()
    before = {c.pid for c in me.children(recursive=True)}
    tasks = screen.plan('four_machine', **SMALL)
    eng = Engine(2)
    try:
        res = screen.run_screen(tasks, eng)
        workers = {c.pid for c in me.children(recursive=True)} - before
        assert workers, 'no worker processes were started'
    finally:
        eng.close()
    assert res['engine'] == {'kind': 'dask-local', 'workers': 2}
    assert res['rows'] == serial_small['rows']
    _, alive = psutil.wait_procs([psutil.Process(p) for p in workers if psutil.pid_exists(p)],
                                 timeout=15)
    alive = [p for p in alive if 'resource_tracker' not in ' '.join(p.cmdline())]
    assert not alive, f'left running: {alive}'


@pytest.mark.timeout(240)
def test_a_failing_task_is_reported_in_its_row_and_the_others_complete(cluster):
    tasks = screen.plan('four_machine', '3,6', 'none,1-8', ['none'])
    with Engine(scheduler=cluster.address) as eng:
        res = screen.run_screen(tasks, eng)
    serial = screen.run_screen(tasks, Engine(0))
    assert res['rows'] == serial['rows']
    bad = [r for r in res['rows'] if r['error']]
    good = [r for r in res['rows'] if not r['error']]
    assert {r['trip'] for r in bad} == {'1-8'} and len(bad) == 2
    assert all(r['error'].startswith('ScenarioError') and 'no such line' in r['error'] for r in bad)
    assert all(r['rank'] is None for r in bad) and res['rows'][-2:] == bad   # errors last
    assert len(good) == 2 and all(r['cct_s'] is not None for r in good)
    assert res['errors'] == 2


@pytest.mark.timeout(60)
def test_unreachable_scheduler_exits_2_within_10_s(capsys):
    port = _free_port()                      # nothing listens there
    t0 = time.monotonic()
    code = study_main(['screen', '--faults', '2', '--controllers', 'none',
                       '--scheduler', f'tcp://127.0.0.1:{port}'])
    elapsed = time.monotonic() - t0
    assert code == 2
    err = capsys.readouterr().err
    assert 'cannot reach the Dask scheduler' in err and str(port) in err
    assert elapsed < 10.0
    with pytest.raises(EngineError):
        Engine(scheduler=f'tcp://127.0.0.1:{port}', connect_timeout_s=1).client()


# ------------------------------------------------------------------------------ reliability
@pytest.mark.slow
@pytest.mark.timeout(400)
def test_worker_killed_mid_screen_its_tasks_rerun_elsewhere(tmp_path):
    """SIGKILL one of the two workers while it computes; the screen completes, equal to serial."""
    args = dict(faults='2,3,4,6', trip='none', controllers=('none', 'lqr', 'coordinated'))
    tasks = screen.plan('four_machine', **args)
    serial = screen.run_screen(tasks, Engine(0))
    procs = DaskProcesses(tmp_path)
    try:
        from distributed import Client

        victim_addr, victim_pid = sorted(procs.worker_pids.items())[0]
        out: dict = {}

        def go():
            with Engine(scheduler=procs.address) as eng:
                out['res'] = screen.run_screen(tasks, eng, files=[
                    screen.ResultFile(str(tmp_path / 'k.jsonl'), 'jsonl')])

        th = threading.Thread(target=go, daemon=True)
        th.start()
        killed_processing = None
        with Client(procs.address, timeout=30, set_as_default=False) as mon:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and th.is_alive():
                busy = mon.processing().get(victim_addr, [])
                rows = (tmp_path / 'k.jsonl').read_text().count('\n') if (tmp_path / 'k.jsonl').exists() else 0
                if busy and rows >= 1:
                    killed_processing = list(busy)
                    os.kill(victim_pid, signal.SIGKILL)
                    break
                time.sleep(0.05)
        assert killed_processing, 'the victim never ran a task while rows were coming in'
        th.join(timeout=300)
        assert not th.is_alive(), 'the screen did not complete after the kill'
        assert not psutil.pid_exists(victim_pid) or psutil.Process(victim_pid).status() == psutil.STATUS_ZOMBIE
        res = out['res']
        assert res['errors'] == 0
        assert res['rows'] == serial['rows']
    finally:
        procs.close()


@pytest.mark.timeout(300)
def test_interrupted_screen_resumes_from_its_file_and_ends_equal(tmp_path, capsys):
    argv = ['screen', '--faults', '2,3,4,6', '--controllers', 'none,lqr', '--workers', '0']
    part = tmp_path / 'part.csv'
    full = tmp_path / 'full.csv'
    # the interrupted run: a separate process, SIGKILLed once a few rows are in its file
    proc = subprocess.Popen([sys.executable, '-m', 'tcsc_control.study.cli', *argv, '--json',
                             '--csv', str(part)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if part.exists() and part.read_text().count('\n') >= 1 + 3:
                break
            time.sleep(0.02)
        assert proc.poll() is None, 'the screen finished before it could be interrupted'
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    with open(part, 'a') as fh:            # as if killed in the middle of a write
        fh.write('1,deadbeef,four_m')
    capsys.readouterr()
    assert study_main([*argv, '--json', '--csv', str(part)]) == 0
    resumed = json.loads(capsys.readouterr().out)
    assert 3 <= resumed['resumed_rows'] < resumed['tasks'] == 8
    assert resumed['ran_rows'] == resumed['tasks'] - resumed['resumed_rows']
    assert study_main([*argv, '--json', '--csv', str(full)]) == 0
    uninterrupted = json.loads(capsys.readouterr().out)
    assert resumed['rows'] == uninterrupted['rows']
    assert part.read_text() == full.read_text()
    # a finished file: nothing left to run
    assert study_main([*argv, '--json', '--csv', str(full)]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again['ran_rows'] == 0 and again['rows'] == uninterrupted['rows']
    # a file of another screen is refused
    assert study_main(['screen', '--faults', '5', '--controllers', 'none', '--workers', '0',
                       '--csv', str(full)]) == 2
    assert 'another screen' in capsys.readouterr().err


@pytest.mark.timeout(120)
def test_verdict_metric_and_heatmap(tmp_path, capsys):
    png = tmp_path / 'h.png'
    assert study_main(['screen', '--faults', '2,3', '--controllers', 'none,lqr', '--metric',
                       'verdict', '--cycles', '5', '--workers', '0', '--json',
                       '--plot', str(png)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res['metric'] == 'verdict' and png.stat().st_size > 0
    rows = res['rows']
    unstable = [r for r in rows if not r['stable']]
    assert rows[:len(unstable)] == unstable                       # losses of synchronism first
    assert {r['fault_bus'] for r in unstable} == {3}              # 5 cycles at gen 3 > its CCT
    assert all(r['stable'] for r in rows if r['fault_bus'] == 2)


@pytest.mark.timeout(240)
def test_the_older_sweeps_on_the_cluster_equal_their_serial_runs(cluster):
    from tcsc_control.study import chapter4, delay

    kw = dict(controllers=['lqr'], contingencies=['gen3_3cyc'], delays=range(2),
              computation_delays=(0,), losses=(0.0,), seeds=1, noise_levels=(0.0,), duration_s=5.0,
              small_signal=False)

    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k != 'wall_time_s'}
        return [strip(v) for v in x] if isinstance(x, list) else x

    with Engine(scheduler=cluster.address) as eng:
        cct = chapter4.cct_table(('none', 'lqr'), (3,), engine=eng)
        sweep = delay.run_study(**kw, engine=eng)
    assert cct == chapter4.cct_table(('none', 'lqr'), (3,))
    assert strip(sweep) == strip(delay.run_study(**kw))


def test_progress_bar_only_on_a_terminal():
    import io

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, pipe = Tty(), io.StringIO()
    for stream in (tty, pipe):
        bar = screen.Progress(3, 'screen', stream=stream)
        for _ in range(3):
            bar.update()
    assert 'screen: 3/3' in tty.getvalue() and tty.getvalue().endswith('\n')
    assert pipe.getvalue() == ''
