"""Chapter 4 benchmark: coordinated-controller step time (horizons 4/8/16) and general NLP solvers.

Run: .venv/bin/python test/bench/bench_ch4.py [--quick]

1. Closed loop gen3_3c (3-cycle fault at generator 3, 10 s), coordinated controller (Algorithm 4.4,
   CDFP ≤ 10 iterations, clipped): compute() wall time median / p99 for horizons 4, 8, 16, and the
   cost of one criterion + gradient evaluation (FastObjective vs the numpy reference Criterion).
2. The same closed-loop run with the per-sample problem solved by scipy L-BFGS-B and SLSQP
   (jac supplied by the same FastObjective; scipy's own stopping rules, maxiter 100): step-time
   ratio to CDFP and the achieved closed-loop cost
   Σ_k ½|Y_k - Ys|²_V + ½|Y_k - Y_{k-1}|²_W + (ρ/2) u_k² over the run (and the mean optimal J).
   Rows: CDFP (the controller's default: ≤ 10 iterations, tol 1e-5, H = I each sample), CDFP+H
   (previous sample's H as H0), CDFP50 (≤ 50 iterations, tol 1e-8: converged CDFP).
Targets: coordinated median ≤ 0.5 ms, p99 ≤ 2 ms at horizon 4. The whole-run median is
over a 10 s run whose quiet tail needs few iterations; the "0-3s" columns are the transient window
(fault and first swings) alone. "median/p99 ms" are wall
times (perf_counter, as in the controller's diagnostics); "cpu" columns use the thread's CPU time,
which excludes the time the process is descheduled on a shared box.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import timeit
from pathlib import Path

import numpy as np

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from tcsc_control.multimachine.criterion import Criterion, FastObjective, check_reference  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import controller_run, scipy_solver  # noqa: E402

TRANSIENT_S = 3.0


def run(horizon: int, solver=None, duration=10.0, absorb=True, **kw):
    """gen3_3c on the four-machine case (bench_common.controller_run)."""
    return controller_run('four_machine', (3, 3), duration, absorb=absorb, horizon=horizon,
                          solver=solver, transient_s=TRANSIENT_S, **kw)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--quick', action='store_true', help='3 s runs instead of 10 s')
    args = ap.parse_args()
    dur = 3.0 if args.quick else 10.0
    print(f'# bench_ch4 (python {sys.version.split()[0]}, {time.strftime("%Y-%m-%d %H:%M")}), '
          f'gen3_3c, {dur:g} s closed loop')
    print('\n## coordinated controller step time vs horizon (CDFP, ≤ 10 iterations)')
    print(f'{"horizon":>7s} {"median ms":>10s} {"p99 ms":>8s} {"cpu med":>8s} {"cpu p99":>8s} '
          f'{"cpu max":>8s} {"iters":>6s} {"0-3s med":>9s} {"0-3s cpu med":>13s} '
          f'{"0-3s cpu p99":>13s} {"0-3s it":>8s} {"stable":>6s} {"eval µs fast":>13s} '
          f'{"eval µs numpy":>14s}')
    st = None
    for M in (4, 8, 16):
        r, st = run(M, duration=dur)
        fo = FastObjective(st.model, st.weights, st.lqr.absorbed(st.u_min, st.u_max))
        ds = st.delta_s
        dk = ds + np.array([0.1, -0.05, 0.2])
        fo.set_state(dk, dk - 0.01, check_reference(ds, M, 3))
        u = np.full(M, 0.1)
        n = 2000 // M
        t_fast = timeit.timeit(lambda: fo(u), number=n) / n * 1e6
        crit = Criterion(st.model, st.weights)
        lq = st.lqr.absorbed(st.u_min, st.u_max)
        t_np = timeit.timeit(lambda: crit.cost_and_gradient(dk, dk - 0.01, u, ds, lq), number=20) / 20 * 1e6
        print(f'{M:7d} {r["median"]:10.3f} {r["p99"]:8.3f} {r["cpu_median"]:8.3f} {r["cpu_p99"]:8.3f} '
              f'{r["cpu_max"]:8.3f} {r["it"]:6.1f} {r["tr_median"]:9.3f} '
              f'{r["tr_cpu_median"]:13.3f} {r["tr_cpu_p99"]:13.3f} {r["tr_it"]:8.1f} '
              f'{str(r["stable"]):>6s} {t_fast:13.1f} {t_np:14.1f}')
    print('\n## same closed loop (horizon 4), per-sample problem solved by different solvers')
    print(f'{"solver":>10s} {"median ms":>10s} {"p99 ms":>8s} {"ratio":>6s} {"iters":>6s} '
          f'{"stable":>6s} {"closed-loop cost":>17s} {"mean J*":>10s}')
    base, _ = run(4, duration=dur)
    rows = [('CDFP', base),
            ('CDFP+H', run(4, duration=dur, reuse_hessian=True)[0]),
            ('CDFP50', run(4, duration=dur, max_iter=50, tol=1e-8)[0])]
    for method in ('L-BFGS-B', 'SLSQP'):
        r, _ = run(4, solver=scipy_solver(method), duration=dur)
        rows.append((method, r))
    for name, r in rows:
        print(f'{name:>10s} {r["median"]:10.3f} {r["p99"]:8.3f} {r["median"] / base["median"]:6.2f} '
              f'{r["it"]:6.1f} {str(r["stable"]):>6s} {r["cost"]:17.6f} {r["mean_J"]:10.3e}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
