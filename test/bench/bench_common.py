"""What the plant and Chapter 4 benchmarks share (bench_sim, bench_ch4, bench_real_grids).

* ``Dither``: a new TCSC command every sample, u_k = 0.1 u_max sin(0.7 k + l).
* ``timed_plant``: run_closed_loop wall and CPU time over repeats; ``halving_error``.
* ``scipy_solver``: scipy.optimize.minimize in the minimizer's calling convention.
* ``closed_loop_cost``: Σ_k ½|Y_k - Ys|²_V + ½|Y_k - Y_{k-1}|²_W + ½ Σ_l ρ_l u_l,k² of a run.
* ``controller_run``: one closed loop of the NMPC / coordinated controller with compute() timed.

Import after setting OPENBLAS_NUM_THREADS (the matrices are tiny; threads only add contention).
"""
from __future__ import annotations

import statistics
import time

import numpy as np

from tcsc_control.minimizer import MinimizeResult
from tcsc_control.multimachine.coordinated import build_setup
from tcsc_control.multimachine.nmpc import PredictiveController
from tcsc_sim.events import Fault, Scenario
from tcsc_sim.simulator import make_simulator, run_closed_loop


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


def timed_plant(case, scen, repeat: int, controller=None, **opts):
    """(best wall ms, median wall ms, best thread-CPU ms, last trajectory) of run_closed_loop
    (make_simulator not included)."""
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
    """max |δ(h) - δ(h/2)| (rad) of the relative angles: the run against one with twice the
    substeps."""
    runs = []
    for o in (opts, dict(opts, substeps=2 * opts.get('substeps', 1))):
        sim = make_simulator(case, scen, **o)
        runs.append(run_closed_loop(sim, controller(sim) if controller else None))
    return float(np.max(np.abs(runs[0].rel_angles_rad - runs[1].rel_angles_rad)))


def scipy_solver(method: str):
    """The per-sample problem solved by scipy.optimize.minimize (jac from the same objective,
    scipy's stopping rules, maxiter 100), returned as a MinimizeResult."""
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
    """Σ_k ½|Y_k - Ys|²_V + ½|Y_k - Y_{k-1}|²_W + ½ Σ_l ρ_l u_l,k² over the run."""
    Y = traj.rel_angles_rad
    v, w = np.asarray(weights.v), np.asarray(weights.w)
    rho = weights.rho_vector(traj.u_pu.shape[1])
    e, de = Y[1:] - ds, Y[1:] - Y[:-1]
    u = traj.u_pu[:-1]
    return float(0.5 * np.sum(v * e * e) + 0.5 * np.sum(w * de * de) + 0.5 * np.sum(rho * u * u))


def controller_run(case: str, fault: tuple[int, float], duration: float, *, absorb: bool = True,
                   horizon: int = 4, solver=None, transient_s: float | None = None, **kw) -> dict:
    """One closed loop (a fault (bus, cycles) at t = 0) with the NMPC (absorb=False) or the
    coordinated controller: compute() wall (the controller's solve_time_ms) and thread-CPU
    median / p99, mean iterations and evaluations, stability and the closed-loop cost; with
    ``transient_s`` also the medians over the first transient_s seconds."""
    sim = make_simulator(case, Scenario(events=(Fault.cycles(*fault),), duration_s=duration))
    st = build_setup(sim)
    ctrl = PredictiveController(st.model, st.weights, delta_s=st.delta_s, u_min=st.u_min,
                                u_max=st.u_max, lqr=st.lqr, absorb_lqr=absorb, horizon=horizon,
                                solver=solver, **kw)
    cpu: list[float] = []

    class CpuTimed:
        """compute() timed by thread CPU time too (excludes descheduling on a loaded box)."""

        def reset(self):
            ctrl.reset()

        def compute(self, sample):
            c0 = time.thread_time()
            u = ctrl.compute(sample)
            cpu.append((time.thread_time() - c0) * 1e3)
            return u

        def diagnostics(self):
            return ctrl.diagnostics()

    tr = run_closed_loop(sim, CpuTimed(), duration)
    t = np.array([d['solve_time_ms'] for d in tr.diagnostics])
    it = np.array([d['iterations'] for d in tr.diagnostics])
    ev = np.array([d['evaluations'] for d in tr.diagnostics])
    J = np.array([d['cost'] for d in tr.diagnostics])
    c = np.asarray(cpu[:t.size])
    out = {'median': np.median(t), 'p99': np.percentile(t, 99), 'cpu_median': np.median(c),
           'cpu_p99': np.percentile(c, 99), 'cpu_max': np.max(c), 'it': it.mean(),
           'evals': ev.mean(), 'stable': tr.stable,
           'cost': closed_loop_cost(tr, st.delta_s, st.weights), 'mean_J': float(np.nanmean(J))}
    if transient_s is not None:
        win = np.asarray(tr.t_s[:t.size]) < transient_s
        out.update(tr_median=np.median(t[win]), tr_cpu_median=np.median(c[win]),
                   tr_cpu_p99=np.percentile(c[win], 99), tr_it=it[win].mean())
    return out, st
