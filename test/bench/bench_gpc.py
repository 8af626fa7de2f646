"""GPC step-time benchmark: complementary DFP vs scipy L-BFGS-B on the same problem.

Closed loop: study 3.7.1 (10-cycle fault, D = 0.5, accurate RK4 plant), 5 s at h = 0.01 s.
For N = 2, 4, 10, 20 it times ``controller.compute(sample)`` (measurement -> command, i.e. the full
per-sample work including the minimization) and reports median and p99 over the run, the mean
iterations, and the closed-loop cost Σ_k (½δ_k² + ½ρ1(δ_k - δ_k-1)²) of the plant trajectory.

Variants: 'box' = bound-constrained minimization (active-set projection), 'unc' = unconstrained
then clipped (the text's setting, meaningful for N = 2). Reference: the same criterion and
gradient minimized by scipy.optimize.minimize(method='L-BFGS-B') with the box, warm-started from the
same shifted previous solution. CasADi (sqpmethod/qpOASES, IPOPT) is not installed here, so the
anchors quoted in the issue (0.08 ms / 1 ms) cannot be run side by side.

Run: .venv/bin/python test/bench/bench_gpc.py [--seconds 5] [--repeat 3]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import minimize

from tcsc_control.smib.gpc import SmibGPC
from tcsc_control.smib.model import SmibDesignModel, measured_state
from tcsc_sim.case import load_case
from tcsc_sim.events import Fault, Scenario
from tcsc_sim.simulator import run_closed_loop


class ScipyGPC(SmibGPC):
    """Same criterion/gradient/warm start, solved by scipy L-BFGS-B (box bounds)."""

    def compute(self, sample):
        delta, _ = measured_state(sample, self.model)
        dm1 = delta if self._prev_delta is None else self._prev_delta
        self._prev_delta = delta
        u0 = np.empty(self.horizon)
        u0[:-1] = self._u[1:]
        u0[-1] = self._u[-1]
        t0 = time.perf_counter()
        res = minimize(self.cost_and_gradient, u0, args=(delta, dm1), jac=True, method='L-BFGS-B',
                       bounds=[(self.model.u_min, self.model.u_max)] * self.horizon,
                       options={'maxiter': 50, 'ftol': 1e-12, 'gtol': 1e-10})
        self._u = res.x
        self._diag = {'iterations': int(res.nit), 'solve_ms': 1e3 * (time.perf_counter() - t0)}
        return np.array([min(max(float(res.x[0]), self.model.u_min), self.model.u_max)])


class Timed:
    """The controller with the wall time of each compute() recorded (run_closed_loop drives it)."""

    def __init__(self, ctl) -> None:
        self.ctl = ctl
        self.times: list[float] = []

    def reset(self) -> None:
        self.ctl.reset()
        self.times = []

    def compute(self, sample):
        t0 = time.perf_counter()
        u = self.ctl.compute(sample)
        self.times.append(time.perf_counter() - t0)
        return u

    def diagnostics(self) -> dict:
        return self.ctl.diagnostics()


def closed_loop(ctl, case, seconds: float):
    sim = case.make_simulator(Scenario(events=(Fault.cycles(1, 10),)))
    timed = Timed(ctl)
    tr = run_closed_loop(sim, timed, seconds)
    iters = [d.get('iterations', 0) for d in tr.diagnostics]
    d = tr.extra['delta_dev_rad']
    cost = float(np.sum(0.5 * d[1:] ** 2 + 0.5 * ctl.rho1 * np.diff(d) ** 2))
    return np.array(timed.times) * 1e3, float(np.mean(iters)), cost, not tr.stable


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument('--seconds', type=float, default=5.0)
    ap.add_argument('--repeat', type=int, default=3, help='runs per row; the best median is kept')
    args = ap.parse_args()
    case = load_case('smib_classical')
    model = SmibDesignModel.from_case(case)
    print(f'GPC compute() time per sample, study 3.7.1 closed loop, {args.seconds:g} s at h = 0.01 s '
          f'(best of {args.repeat})')
    print(f'{"N":>3} {"solver":<22} {"median ms":>10} {"p99 ms":>8} {"iters":>6} '
          f'{"closed-loop cost":>17} {"ratio":>6}')
    for N in (2, 4, 10, 20):
        rows = [('cdfp box', SmibGPC(model, horizon=N, constrained=True)),
                ('scipy L-BFGS-B box', ScipyGPC(model, horizon=N, constrained=True))]
        if N == 2:
            rows.insert(0, ('cdfp unc+clip (text)', SmibGPC(model, horizon=N)))
        medians = {}
        for label, ctl in rows:
            best = None
            for _ in range(args.repeat):
                t, it, cost, lost = closed_loop(ctl, case, args.seconds)
                if best is None or np.median(t) < np.median(best[0]):
                    best = (t, it, cost, lost)
            t, it, cost, lost = best
            medians[label] = float(np.median(t))
            ratio = ''
            if label.startswith('scipy'):
                ratio = f'{medians[label] / medians["cdfp box"]:.1f}x'
            print(f'{N:>3} {label:<22} {np.median(t):10.4f} {np.percentile(t, 99):8.4f} {it:6.2f} '
                  f'{cost:17.6f} {ratio:>6}' + ('  LOST SYNC' if lost else ''))


if __name__ == '__main__':
    main()
