"""Real-grid benchmark (issue 16 targets): the plant and the Chapter 4 step on 4-machine, Kundur and ieee39.

Run: .venv/bin/python test/bench/bench_real_grids.py [--quick] [--repeat 5]
Baseline in the same session: the same script against another commit's code,
    git worktree add --detach /tmp/base <commit>
    PYTHONPATH=/tmp/base .venv/bin/python test/bench/bench_real_grids.py
(the script uses only public APIs; the header says which tree it imported).

1. Plant: 10 s at 1-cycle sampling (600 samples), a 4-cycle fault at t = 0 (ieee39 bus 16,
   kundur_two_area bus 7, four_machine bus 2): u fixed (no controller; one reduced admittance per
   topology) and u changing every sample (``Dither``: a new Yred(u) each interval). Wall and
   thread-CPU time of run_closed_loop (best and median of --repeat runs; make_simulator not
   included) and the step-halving error max |δ(h) - δ(h/2)| (rad) against the target < 1e-6.
   Rows: the default plant per case (ieee39: the fused numpy RK6, from 8 machines), ieee39 with
   the generated plain-Python RK6 and with RK4 (cheaper; would it meet the accuracy target?).
   Targets (ieee39 default): ≤ 50 ms u fixed, ≤ 100 ms u changing.
2. Coordinated controller (Algorithm 4.4) and NMPC (Algorithm 4.3), horizon 4, default weights,
   10 s closed loop after a 10-cycle fault at generator 33 (ieee39, 3 TCSCs): compute() wall and
   thread-CPU median / p99, mean iterations and objective evaluations; side by side the same
   closed loop with the per-sample problem solved by scipy SLSQP (jac from the same objective,
   the same scaled variables, scipy's stopping rules, maxiter 100) and by CDFP with 50
   iterations and tol 1e-8 (converged) and by CDFP warm-started with the previous sample's H
   (``reuse_hessian=True``, CDFP+H; not the default), with each run's closed-loop cost
   Σ_k ½|Y_k - Ys|²_V + ½|Y_k - Y_{k-1}|²_W + ½ Σ_l ρ_l u_l,k²: the solvers compared at (close
   to) equal closed-loop cost. Growth rows: the coordinated controller on kundur_two_area
   (2 TCSCs, 6 cycles at bus 7) and four_machine (gen3_3c, 1 TCSC, the scalar objective).
   Targets (ieee39 CDFP rows): median ≤ 2 ms, p99 ≤ 5 ms.
3. One objective evaluation (J and ∇J, horizon 4, coordinated criterion with the absorbed LQR)
   per case: µs (best of 7 × 200, two points alternated; FastObjectiveM for m > 1, FastObjective
   for m = 1).

Timings on a shared 2-core box vary with the load of the other processes by factors of 2-5:
read ratios within one run or between runs made back to back; the thread-CPU columns exclude
descheduling (not the contention of the other core).
"""
from __future__ import annotations

import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')

import argparse  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import timeit  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import (Dither, controller_run, halving_error, scipy_solver,  # noqa: E402
                          timed_plant)

import tcsc_sim  # noqa: E402
from tcsc_control.multimachine.coordinated import build_setup  # noqa: E402
from tcsc_control.multimachine.criterion import FastObjective, FastObjectiveM, check_reference  # noqa: E402
from tcsc_sim.events import Fault, Scenario  # noqa: E402
from tcsc_sim.simulator import make_simulator  # noqa: E402

PLANT_FAULT = {'ieee39': 16, 'kundur_two_area': 7, 'four_machine': 2}


def plant_table(repeat: int) -> None:
    print('\n## 1. plant: 10 s at 1-cycle sampling (600 samples), 4-cycle fault at t = 0')
    print(f'{"case":>15s} {"plant":>20s} {"u":>9s} {"best ms":>8s} {"median ms":>10s} '
          f'{"cpu ms":>7s} {"target ms":>9s} {"halving err rad":>16s} {"< 1e-6":>6s}')
    rows = [('ieee39', {}), ('ieee39', {'backend': 'python'}),
            ('ieee39', {'method': 'rk4'}), ('kundur_two_area', {}), ('four_machine', {})]
    for case, opts in rows:
        scen = Scenario(events=(Fault.cycles(PLANT_FAULT[case], 4),), duration_s=10.0)
        sim = make_simulator(case, scen, **opts)
        label = f'{sim.backend} {sim.tableau.name}' + (' (default)' if not opts else '')
        for ctrl, uname, target in ((None, 'fixed', 50), (Dither, 'changing', 100)):
            best, med, cpu, _ = timed_plant(case, scen, repeat, ctrl, **opts)
            err = halving_error(case, scen, ctrl, **opts)
            tgt = f'{target:d}' if case == 'ieee39' and not opts else '-'
            print(f'{case:>15s} {label:>20s} {uname:>9s} {best:8.1f} {med:10.1f} {cpu:7.1f} '
                  f'{tgt:>9s} {err:16.2e} {str(err < 1e-6):>6s}')


def _row(case: str, name: str, solver: str, r: dict, base_cost: float | None) -> None:
    ratio = f'{r["cost"] / base_cost:10.4f}' if base_cost else f'{"-":>10s}'
    print(f'{case:>15s} {name:>12s} {solver:>7s} {r["median"]:10.3f} {r["p99"]:8.3f} '
          f'{r["cpu_median"]:8.3f} {r["cpu_p99"]:8.3f} {r["it"]:6.1f} {r["evals"]:6.1f} '
          f'{str(r["stable"]):>6s} {r["cost"]:17.6f} {ratio}')


def controller_table(duration: float) -> None:
    print(f'\n## 2. Chapter 4 step, horizon 4, {duration:g} s closed loop '
          '(ieee39: 10 cycles at gen 33, 3 TCSCs)')
    print(f'{"case":>15s} {"controller":>12s} {"solver":>7s} {"median ms":>10s} {"p99 ms":>8s} '
          f'{"cpu med":>8s} {"cpu p99":>8s} {"iters":>6s} {"evals":>6s} {"stable":>6s} '
          f'{"closed-loop cost":>17s} {"cost ratio":>10s}')
    for name, absorb in (('coordinated', True), ('nmpc', False)):
        base, _ = controller_run('ieee39', (33, 10), duration, absorb=absorb)
        _row('ieee39', name, 'CDFP', base, base['cost'])
        r, _ = controller_run('ieee39', (33, 10), duration, absorb=absorb, reuse_hessian=True)
        _row('ieee39', name, 'CDFP+H', r, base['cost'])
        r, _ = controller_run('ieee39', (33, 10), duration, absorb=absorb, max_iter=50, tol=1e-8)
        _row('ieee39', name, 'CDFP50', r, base['cost'])
        r, _ = controller_run('ieee39', (33, 10), duration, absorb=absorb,
                              solver=scipy_solver('SLSQP'))
        _row('ieee39', name, 'SLSQP', r, base['cost'])
    for case, fault in (('kundur_two_area', (7, 6)), ('four_machine', (3, 3))):
        r, _ = controller_run(case, fault, duration)
        _row(case, 'coordinated', 'CDFP', r, None)
    print('targets (ieee39 CDFP rows): median ≤ 2 ms, p99 ≤ 5 ms')


def objective_table() -> None:
    print('\n## 3. one objective evaluation (J and gradient, horizon 4, coordinated criterion)')
    print(f'{"case":>15s} {"n":>3s} {"m":>3s} {"objective":>15s} {"µs":>8s}')
    for case in ('four_machine', 'kundur_two_area', 'ieee39'):
        st = build_setup(make_simulator(case, Scenario(duration_s=1.0)))
        lqr = st.lqr.absorbed(st.u_min, st.u_max)
        cls = FastObjective if st.model.m == 1 else FastObjectiveM
        fo = cls(st.model, st.weights, lqr)
        dk = st.delta_s + 0.05 * np.cos(np.arange(st.model.n))
        fo.set_state(dk, dk - 0.002, check_reference(st.delta_s, 4, st.model.n))
        u1 = np.tile(0.004 * (st.u_max - st.u_min), 4)
        u2 = 1.01 * u1          # alternate two points: no evaluation repeats the previous one

        def both(fo=fo, u1=u1, u2=u2):
            fo(u1)
            fo(u2)
        us = min(timeit.repeat(both, number=100, repeat=7)) / 200 * 1e6
        print(f'{case:>15s} {st.model.n:3d} {st.model.m:3d} {cls.__name__:>15s} {us:8.1f}')


def _code_tree() -> str:
    root = Path(tcsc_sim.__file__).resolve().parents[1]
    try:
        rev = subprocess.run(['git', '-C', str(root), 'rev-parse', '--short', 'HEAD'],
                             capture_output=True, text=True, timeout=10, check=False).stdout.strip()
    except OSError:
        rev = '?'
    return f'{root} @ {rev or "?"}'


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--quick', action='store_true', help='3 s controller runs, 1 plant repeat')
    ap.add_argument('--repeat', type=int, default=5)
    ap.add_argument('--skip-plant', action='store_true')
    ap.add_argument('--skip-controllers', action='store_true')
    args = ap.parse_args()
    repeat = 1 if args.quick else args.repeat
    print(f'# bench_real_grids (python {sys.version.split()[0]}, numpy {np.__version__}, '
          f'{time.strftime("%Y-%m-%d %H:%M")}, load average {os.getloadavg()[0]:.1f}; '
          f'code {_code_tree()})')
    if not args.skip_plant:
        plant_table(repeat)
    if not args.skip_controllers:
        controller_table(3.0 if args.quick else 10.0)
        objective_table()
    return 0


if __name__ == '__main__':
    sys.exit(main())
