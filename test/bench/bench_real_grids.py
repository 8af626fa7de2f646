"""Real-grid benchmark (issue 16 targets): the ieee39 plant and the Chapter 4 step with 3 TCSCs.

Run: .venv/bin/python test/bench/bench_real_grids.py [--quick] [--repeat 5]

1. Plant: ieee39, 10 s at 1-cycle sampling (600 samples), a 4-cycle fault at bus 16 at t = 0:
   u fixed (no controller; one reduced admittance per topology) and u changing every sample
   (u_k = 0.1 u_max sin(0.7 k + l): a new Yred(u) each interval). Wall and thread-CPU time of
   run_closed_loop (best and median of --repeat runs; make_simulator not included), the
   step-halving error max |δ(h) - δ(h/2)| (rad) against the target < 1e-6, and side by side in the
   same run the baselines: the numpy backend of the same plant, the RK4 tableau (cheaper, and
   whether it would meet the accuracy target), and the four-machine case (20 cycles at gen 2).
   Targets: ≤ 50 ms u fixed, ≤ 100 ms u changing.
2. Coordinated controller (Algorithm 4.4) and NMPC (Algorithm 4.3) on ieee39 with the three bundled
   TCSCs, horizon 4, default weights (docs/real-grids.md), 10 s closed loop after a 10-cycle
   fault at generator 33 (bus 33): compute() wall and thread-CPU median / p99 and the mean
   iterations; side by side the same closed loop with the per-sample problem solved by scipy
   SLSQP (jac from the same objective, the same scaled variables; scipy's stopping rules,
   maxiter 100) and by CDFP with 50 iterations and tol 1e-8 (converged), with the closed-loop cost
   Σ_k ½|Y_k - Ys|²_V + ½|Y_k - Y_{k-1}|²_W + ½ Σ_l ρ_l u_l,k² of each run: the solvers are
   compared at (close to) equal closed-loop cost; and the four-machine coordinated controller
   (gen3_3c, one TCSC) as the same-run baseline. Targets: median ≤ 2 ms, p99 ≤ 5 ms.

Timings on a shared 2-core box vary with the load of the other processes by factors of 2-5:
read the ratios within one run; the thread-CPU columns exclude descheduling.
"""
from __future__ import annotations

import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from tcsc_control.minimizer import MinimizeResult  # noqa: E402
from tcsc_control.multimachine.coordinated import build_setup  # noqa: E402
from tcsc_control.multimachine.nmpc import PredictiveController  # noqa: E402
from tcsc_sim.events import Fault, Scenario  # noqa: E402
from tcsc_sim.simulator import make_simulator, run_closed_loop  # noqa: E402


class Dither:
    """u_k = 0.1 u_max sin(0.7 k + l): a new command every sample."""

    def __init__(self, sim):
        self.sim = sim
        self.k = 0

    def reset(self):
        self.k = 0

    def compute(self, sample):
        self.k += 1
        return 0.1 * self.sim.u_max * np.sin(0.7 * self.k + np.arange(self.sim.n_tcsc))

    def diagnostics(self):
        return {}


def timed(case, scen, repeat, controller=None, **opts):
    """(best wall ms, median wall ms, best CPU ms, trajectory)."""
    walls, cpus = [], []
    tr = None
    for _ in range(repeat):
        sim = make_simulator(case, scen, **opts)
        ctrl = controller(sim) if controller else None
        w0, c0 = time.perf_counter(), time.thread_time()
        tr = run_closed_loop(sim, ctrl)
        cpus.append((time.thread_time() - c0) * 1e3)
        walls.append((time.perf_counter() - w0) * 1e3)
    return min(walls), statistics.median(walls), min(cpus), tr


def halving_error(case, scen, controller=None, **opts) -> float:
    a = run_closed_loop(make_simulator(case, scen, **opts),
                        controller(make_simulator(case, scen, **opts)) if controller else None)
    opts2 = dict(opts, substeps=2 * opts.get('substeps', 1))
    sim2 = make_simulator(case, scen, **opts2)
    b = run_closed_loop(sim2, controller(sim2) if controller else None)
    return float(np.max(np.abs(a.rel_angles_rad - b.rel_angles_rad)))


def plant_table(repeat: int) -> None:
    scen = Scenario(events=(Fault.cycles(16, 4),), duration_s=10.0)
    four = Scenario(events=(Fault.cycles(2, 20),), duration_s=10.0)
    print('\n## 1. plant: 10 s at 1-cycle sampling (600 samples)')
    print(f'{"case":>13s} {"plant":>14s} {"u":>9s} {"best ms":>8s} {"median ms":>10s} '
          f'{"cpu ms":>7s} {"target ms":>9s} {"halving err rad":>16s} {"< 1e-6":>6s}')
    rows = [('ieee39', 'python rk6', {}, scen), ('ieee39', 'numpy rk6', {'backend': 'numpy'}, scen),
            ('ieee39', 'python rk4', {'method': 'rk4'}, scen),
            ('four_machine', 'python rk6', {}, four)]
    for case, label, opts, sc in rows:
        for ctrl, uname, target in ((None, 'fixed', 50), (Dither, 'changing', 100)):
            best, med, cpu, _ = timed(case, sc, repeat, ctrl, **opts)
            err = halving_error(case, sc, ctrl, **opts)
            tgt = f'{target:d}' if case == 'ieee39' and label == 'python rk6' else '-'
            print(f'{case:>13s} {label:>14s} {uname:>9s} {best:8.1f} {med:10.1f} {cpu:7.1f} '
                  f'{tgt:>9s} {err:16.2e} {str(err < 1e-6):>6s}')


def scipy_solver(method: str):
    import scipy.optimize

    def solve(fun, u0, *, lower=None, upper=None, max_iter=10, tol=1e-8, H0=None):
        bounds = None if lower is None else list(zip(lower, upper))
        r = scipy.optimize.minimize(fun, u0, jac=True, method=method, bounds=bounds,
                                    options={'maxiter': 100})
        z = np.zeros(len(u0), bool)
        return MinimizeResult(u=np.asarray(r.x), f=float(r.fun), grad=np.asarray(r.jac),
                              iterations=int(r.nit), evaluations=int(r.nfev),
                              converged=bool(r.success), restarts=0, active_lower=z,
                              active_upper=z, releases=0, status=str(r.message)[:40])
    return solve


def closed_loop_cost(traj, ds, weights) -> float:
    Y = traj.rel_angles_rad
    v, w = np.asarray(weights.v), np.asarray(weights.w)
    rho = weights.rho_vector(traj.u_pu.shape[1])
    e, de = Y[1:] - ds, Y[1:] - Y[:-1]
    u = traj.u_pu[:-1]
    return float(0.5 * np.sum(v * e * e) + 0.5 * np.sum(w * de * de) + 0.5 * np.sum(rho * u * u))


def controller_run(absorb: bool, duration: float, solver=None, case='ieee39', fault=(33, 10), **kw):
    sim = make_simulator(case, Scenario(events=(Fault.cycles(*fault),), duration_s=duration))
    st = build_setup(sim)
    ctrl = PredictiveController(st.model, st.weights, delta_s=st.delta_s, u_min=st.u_min,
                                u_max=st.u_max, lqr=st.lqr, absorb_lqr=absorb, horizon=4,
                                solver=solver, **kw)
    cpu: list[float] = []

    class CpuTimed:
        def reset(self):
            ctrl.reset()

        def compute(self, sample):
            c0 = time.thread_time()
            u = ctrl.compute(sample)
            cpu.append((time.thread_time() - c0) * 1e3)
            return u

        def diagnostics(self):
            return ctrl.diagnostics()

    tr = run_closed_loop(sim, CpuTimed())
    t = np.array([d['solve_time_ms'] for d in tr.diagnostics])
    it = np.array([d['iterations'] for d in tr.diagnostics])
    return {'median': np.median(t), 'p99': np.percentile(t, 99), 'cpu_median': np.median(cpu),
            'cpu_p99': np.percentile(cpu, 99), 'it': it.mean(), 'stable': tr.stable,
            'cost': closed_loop_cost(tr, st.delta_s, st.weights)}


def controller_table(duration: float) -> None:
    print(f'\n## 2. Chapter 4 step on ieee39, 3 TCSCs, horizon 4, {duration:g} s after 10 cycles at gen 33')
    print(f'{"controller":>12s} {"solver":>8s} {"median ms":>10s} {"p99 ms":>8s} {"cpu med":>8s} '
          f'{"cpu p99":>8s} {"iters":>6s} {"stable":>6s} {"closed-loop cost":>17s} {"cost ratio":>10s}')
    for name, absorb in (('coordinated', True), ('nmpc', False)):
        base = controller_run(absorb, duration)
        rows = [('CDFP', base), ('CDFP50', controller_run(absorb, duration, max_iter=50, tol=1e-8)),
                ('SLSQP', controller_run(absorb, duration, solver=scipy_solver('SLSQP')))]
        for sname, r in rows:
            print(f'{name:>12s} {sname:>8s} {r["median"]:10.3f} {r["p99"]:8.3f} {r["cpu_median"]:8.3f} '
                  f'{r["cpu_p99"]:8.3f} {r["it"]:6.1f} {str(r["stable"]):>6s} {r["cost"]:17.6f} '
                  f'{r["cost"] / base["cost"]:10.4f}')
    # same-run baseline: the four-machine coordinated controller (one TCSC, scalar objective),
    # gen3_3c as in bench_ch4 (README: median 0.31 ms on a quiet box)
    r = controller_run(True, duration, case='four_machine', fault=(3, 3))
    print(f'{"4-machine co":>12s} {"CDFP":>8s} {r["median"]:10.3f} {r["p99"]:8.3f} {r["cpu_median"]:8.3f} '
          f'{r["cpu_p99"]:8.3f} {r["it"]:6.1f} {str(r["stable"]):>6s} {r["cost"]:17.6f} {"-":>10s}')
    print('targets (ieee39 CDFP rows): median ≤ 2 ms, p99 ≤ 5 ms; the last row is the four-machine '
          'baseline of the same run')


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--quick', action='store_true', help='3 s controller runs, 1 plant repeat')
    ap.add_argument('--repeat', type=int, default=5)
    ap.add_argument('--skip-plant', action='store_true')
    ap.add_argument('--skip-controllers', action='store_true')
    args = ap.parse_args()
    repeat = 1 if args.quick else args.repeat
    print(f'# bench_real_grids (python {sys.version.split()[0]}, numpy {np.__version__}, '
          f'{time.strftime("%Y-%m-%d %H:%M")}, load average {os.getloadavg()[0]:.1f})')
    if not args.skip_plant:
        plant_table(repeat)
    if not args.skip_controllers:
        controller_table(3.0 if args.quick else 10.0)
    return 0


if __name__ == '__main__':
    sys.exit(main())
