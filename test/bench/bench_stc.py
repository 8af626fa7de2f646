"""Benchmark: bilinear STC step (identification + control) and N-step GPC cost.

    .venv/bin/python test/bench/bench_stc.py [--samples 3000]

Prints median and p99 per call (ms). Targets: STC step <= 0.2 ms for the SMIB (N = 2) and
<= 0.5 ms for the four-machine case (three identifiers, one-step). The samples replayed are recorded
from a closed-loop run on a bilinear ARX plant, so the plant's cost is not in the numbers.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tcsc_control.stc.identifier import IdentifierConfig, RLSIdentifier   # noqa: E402
from tcsc_control.stc.ngpc import MachineModel, gpc_cost_grad, solve_ngpc   # noqa: E402
from tcsc_control.stc.self_tuning import STCConfig, SelfTuningController   # noqa: E402
from tcsc_sim.sample import Sample                                 # noqa: E402


def samples(n_out: int, K: int, seed: int = 0) -> list[Sample]:
    """Outputs of lightly damped oscillators with a random-ish input (values only matter for realism)."""
    rng = np.random.default_rng(seed)
    t = np.arange(K) / 60.0
    out = []
    for k in range(K):
        y = np.array([1.0 + 0.02 * math.exp(-0.2 * t[k]) * math.sin(2 * math.pi * (1.0 + 0.3 * j) * t[k])
                      for j in range(n_out)])
        out.append(Sample(k=k, t_s=t[k], rel_angles_rad=y, speeds_pu=y, tcsc_phasors=np.zeros((1, 4)),
                          u_pu=np.array([rng.uniform(-0.1, 0.1)]), extra={'It_pu': float(y[0])}))
    return out


def time_calls(fn, args_list) -> np.ndarray:
    ts = np.empty(len(args_list))
    for i, a in enumerate(args_list):
        t0 = time.perf_counter()
        fn(a)
        ts[i] = time.perf_counter() - t0
    return 1e3 * ts


def row(name: str, ms: np.ndarray, target: float | None = None) -> str:
    tgt = f'{target:8.2f}' if target else '       -'
    ok = '' if target is None else ('  ok' if np.median(ms) <= target else '  OVER')
    return f'{name:<52}{np.median(ms):9.4f}{np.percentile(ms, 99):9.4f}{tgt}{ok}'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--samples', type=int, default=3000)
    args = ap.parse_args(argv)
    K = args.samples
    print(f'{"case":<52}{"median":>9}{"p99":>9}{"target":>8}   (ms per call, {K} calls)')
    smib = dict(signals=('extra:It_pu',), order=2, theta0=[0, 0, 1, 0, -1.5, 0], q0=2.0,
                param_bounds={'b1': (0.1, 2.0), 'c1': (-3.0, -0.1)}, rho1=6.0, compensation=0.5,
                deadzone_eps=1e-4, prefilter=(0.2, 0.05), yref=[1.0])
    ss = samples(1, K)
    for ctl, hor, label in (('two_step', 2, 'two-step, Remark 5.2 global'),
                            ('two_step_newton', 2, 'two-step, Newton (App. E)'),
                            ('ngpc', 2, 'N-step GPC N = 2 (shared CDFP)')):
        c = SelfTuningController(STCConfig(**smib, controller=ctl, horizon=hor), -0.667, 1.667)
        c.reset()
        print(row(f'SMIB STC step: RLS(6) + {label}', time_calls(c.compute, ss), 0.2))
    mm = dict(signals=('rel_angle:0', 'rel_angle:1', 'rel_angle:2'), order=4,
              theta0=[0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0], q0=10.0, rho1=0.5, controller='one_step',
              deadzone_eps=1e-4, yref=[1.0, 1.0, 1.0])
    s3 = samples(3, K)
    c = SelfTuningController(STCConfig(**mm), -0.5, 0.5)
    c.reset()
    print(row('4-machine STC step: 3 x RLS(12) + one-step', time_calls(c.compute, s3), 0.5))
    # components
    ident = RLSIdentifier(IdentifierConfig(theta0=[0.0] * 12, t0=10.0, deadzone_eps=1e-4))
    rng = np.random.default_rng(1)
    pairs = [(list(rng.uniform(-1, 1, 12)), float(rng.uniform(-1, 1))) for _ in range(K)]
    print(row('  one Potter RLS update, 12 parameters', time_calls(lambda p: ident.update(*p), pairs)))
    ident6 = RLSIdentifier(IdentifierConfig(theta0=[0.0] * 6, t0=2.0, deadzone_eps=1e-4))
    pairs6 = [(p[:6], y) for p, y in pairs]
    print(row('  one Potter RLS update, 6 parameters', time_calls(lambda p: ident6.update(*p), pairs6)))
    # N-step GPC cost
    theta = [1.9, -0.95, -0.006, -0.004, -0.01, -0.01]
    for N in (2, 5, 10):
        m = [MachineModel(theta, 2, [1.0, 0.99], [0.01])]
        Us = [list(rng.uniform(-0.5, 0.5, N)) for _ in range(K)]
        print(row(f'GPC cost+gradient (5.40)/(5.65), N = {N}',
                  time_calls(lambda U: gpc_cost_grad(U, m, [1.0], 0.1), Us)))
        print(row(f'GPC solve (CDFP, <= 10 iterations), N = {N}',
                  time_calls(lambda U: solve_ngpc(m, [1.0], 0.1, N, U0=U, u_min=-0.5, u_max=0.5),
                             Us[:max(200, K // 10)])))
    return 0


if __name__ == '__main__':
    sys.exit(main())
