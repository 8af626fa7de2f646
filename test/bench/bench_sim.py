"""Benchmark of the classical grid simulator: prints a table.

Run: .venv/bin/python test/bench/bench_sim.py [--repeat 5] [--quick]

1. Four-machine contingency (20 cycles at gen 2, 10 s, 1-cycle control sampling): wall time of
   run_closed_loop (best and median of --repeat runs) and the accuracy: max |angle change| when
   the integration step is halved. Target <= 20 ms.
2. Cost growth on synthetic N-machine rings (N = 4, 16, 64) with 1 and 4 TCSCs: ms of wall time per
   simulated second, uncontrolled (one reduced admittance per topology) and with a command that
   changes every sample (a new Yred(u) each interval).
"""
from __future__ import annotations

import os

# one BLAS thread: the matrices are tiny and threads only add contention on a shared box
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from tcsc_sim.case import load_case  # noqa: E402
from tcsc_sim.events import Fault, Scenario  # noqa: E402
from tcsc_sim.simulator import make_simulator, run_closed_loop  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the test fixtures
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import Dither, timed_plant  # noqa: E402
from fixtures.ring_case import ring_case  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument('--repeat', type=int, default=5)
    ap.add_argument('--quick', action='store_true', help='skip N = 64')
    args = ap.parse_args()

    case = load_case('four_machine')
    scen = Scenario((Fault.cycles(2, 20),), 10.0)
    print('Four-machine, 20-cycle fault at gen 2, 10 s at h = 1/60 s (600 samples)')
    print('(wall = run_closed_loop wall time; cpu = thread CPU time, less sensitive to other load)')
    print(f'{"integrator":<22} {"best ms":>8} {"median ms":>10} {"cpu ms":>7} {"x real time":>12} '
          f'{"halving err rad":>16}')
    for label, opts, finer in [('rk6 x1 (default)', {}, {'substeps': 2}),
                               ('rk4 x2', {'method': 'rk4', 'substeps': 2},
                                {'method': 'rk4', 'substeps': 4}),
                               ('rk6 x1 compiled backend', {'backend': 'compiled'},
                                {'backend': 'compiled', 'substeps': 2})]:
        best, med, cpu, tr = timed_plant(case, scen, args.repeat, **opts)
        ref = run_closed_loop(make_simulator(case, scen, **finer))
        err = float(np.max(np.abs(tr.rel_angles_rad - ref.rel_angles_rad)))
        print(f'{label:<22} {best:8.2f} {med:10.2f} {cpu:7.2f} {1e4 / best:12.0f} {err:16.2e}')
    best, med, cpu, _ = timed_plant(case, scen, args.repeat, controller=Dither)
    print(f'{"rk6 x1, new u/sample":<22} {best:8.2f} {med:10.2f} {cpu:7.2f} {1e4 / best:12.0f}')

    print('\nSynthetic ring, 5-cycle fault at bus 2, 2 s simulated: ms per simulated second '
          '(wall / cpu)')
    print(f'{"N":>4} {"TCSCs":>5} {"backend":>8} {"u fixed":>15} {"u/sample":>15} {"setup ms":>9}')
    sizes = [4, 16] if args.quick else [4, 16, 64]
    for N in sizes:
        for m in (1, 4):
            c = ring_case(N, m)
            sc = Scenario((Fault.cycles(2, 5),), 2.0)
            t0 = time.perf_counter()
            sim = make_simulator(c, sc)
            setup = time.perf_counter() - t0
            rep = max(1, args.repeat // (1 if N < 64 else 2))
            b_fix, _, c_fix, _ = timed_plant(c, sc, rep)
            b_dit, _, c_dit, _ = timed_plant(c, sc, rep, controller=Dither)
            print(f'{N:>4} {m:>5} {sim.backend:>8} {b_fix / 2:7.2f}/{c_fix / 2:7.2f} '
                  f'{b_dit / 2:7.2f}/{c_dit / 2:7.2f} {setup * 1e3:9.1f}')


if __name__ == '__main__':
    main()
