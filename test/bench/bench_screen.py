"""Screening benchmark: the study engine serial vs 2 local Dask workers, and its overhead per task.

Run: .venv/bin/python test/bench/bench_screen.py [--workers 2] [--ieee39]

1. A 40-task four-machine screen (``tcsc_study screen --faults all-buses --controllers
   none,lqr,coordinated,nmpc,lyapunov_damping``: 8 fault buses × 5 controllers, CCT bisection to
   1 ms, 5-s checks) with ``--workers 0`` (serial, in process) and with 2 local workers — the
   latter timed both from a cold start (the LocalCluster started inside the timing, as the CLI does)
   and on a warm cluster. The rows of the runs must be identical (checked, printed).
2. Scheduling overhead per task: the mean round trip of 200 no-op tasks through the warm cluster
   (submit → run → result, one batch), and the parallel loss of the screen per task
   ((2 × warm wall − serial wall) / 40 for 2 workers).
3. With ``--ieee39`` (once that case is bundled): the wall time of the generator-terminal CCT screen
   (10 faults × none / lqr / coordinated, 1 ms bisection) on the local workers.

Targets: 2 workers ≥ 1.7× faster than serial; overhead ≤ 20 ms per task. The table shows both side
by side with the load average: other processes on the box take cores from the parallel run first,
so the wall-clock speed-up is only meaningful on an idle box. The CPU-bound speed-up (serial CPU
time over the busiest worker's CPU time in the same screen) is what the wall-clock one becomes
when both workers get a whole core; it does not depend on the load.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from tcsc_control.study import screen  # noqa: E402
from tcsc_control.study.engine import Engine  # noqa: E402

CONTROLLERS = ('none', 'lqr', 'coordinated', 'nmpc', 'lyapunov_damping')


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--ieee39', action='store_true', help='also time the ieee39 gen-terminal screen')
    args = ap.parse_args()
    tasks = screen.plan('four_machine', 'all-buses', 'none', CONTROLLERS)
    assert len(tasks) == 40, len(tasks)
    load0 = os.getloadavg()
    serial, t_serial, cpu_serial = _timed(lambda: screen.run_screen(tasks, Engine(0)))
    eng = Engine(args.workers)
    try:
        cold, t_cold, _ = _timed(lambda: screen.run_screen(tasks, eng))
        cpu0 = eng.client().run(time.process_time)
        warm, t_warm, _ = _timed(lambda: screen.run_screen(tasks, eng))
        cpu1 = eng.client().run(time.process_time)
        worker_cpu = {w: cpu1[w] - cpu0[w] for w in cpu1}
        overhead = eng.overhead_probe(200)
        ieee = None
        if args.ieee39:
            from tcsc_sim.case import builtin_cases

            if 'ieee39' in builtin_cases():
                t39 = screen.plan('ieee39', 'gen-terminals', 'none', ('none', 'lqr', 'coordinated'),
                                  tolerance_s=1e-3)
                r39, w39, _ = _timed(lambda: screen.run_screen(t39, eng))
                ieee = (len(t39), w39, r39['errors'])
            else:
                ieee = 'not bundled yet'
    finally:
        eng.close()
    load1 = os.getloadavg()
    same = serial['rows'] == cold['rows'] == warm['rows'] and serial['errors'] == 0
    same_bits = json.dumps(serial['rows']) == json.dumps(cold['rows']) == json.dumps(warm['rows'])
    loss = (args.workers * t_warm - t_serial) / len(tasks)
    busiest = max(worker_cpu.values())
    spent = sum(worker_cpu.values())
    rows = [
        ('40-task four-machine screen, --workers 0 (serial)', f'{t_serial:.1f} s', '1.00×', '—'),
        (f'same, {args.workers} local workers, cold (cluster start included)', f'{t_cold:.1f} s',
         f'{t_serial / t_cold:.2f}×', '≥ 1.7×'),
        (f'same, {args.workers} local workers, warm cluster', f'{t_warm:.1f} s',
         f'{t_serial / t_warm:.2f}×', '≥ 1.7×'),
        ('CPU-bound speed-up: serial CPU / busiest worker\'s CPU in the warm run (load-independent)',
         f'{cpu_serial:.1f} / {busiest:.1f} s', f'{cpu_serial / busiest:.2f}×', '≥ 1.7×'),
        ('CPU per task, workers vs serial ((Σ worker CPU − serial CPU) / tasks)',
         f'{(spent - cpu_serial) / len(tasks) * 1e3:+.0f} ms', '', 'report'),
        ('scheduling overhead per task (200 no-op round trips, one batch)',
         f'{overhead * 1e3:.2f} ms', '', '≤ 20 ms'),
        ('parallel loss per task ((workers × warm − serial) / tasks)', f'{loss * 1e3:.0f} ms', '', 'report'),
        ('rows identical (serial, cold, warm; bit for bit)', str(same and same_bits), '', 'True'),
    ]
    if ieee is not None:
        rows.append(('ieee39 gen-terminal CCT screen (none/lqr/coordinated, 1 ms)',
                     ieee if isinstance(ieee, str) else
                     f'{ieee[1]:.1f} s ({ieee[0]} tasks, {ieee[2]} errors)', '', 'report'))
    print('| measurement | value | speed-up | target |\n|---|---|---|---|')
    for r in rows:
        print('| ' + ' | '.join(r) + ' |')
    print(f'\nserial CPU time {cpu_serial:.1f} s of {t_serial:.1f} s wall; load average '
          f'{load0[0]:.2f} before, {load1[0]:.2f} after; {os.cpu_count()} cores')
    return 0 if same else 1


if __name__ == '__main__':
    sys.exit(main())
