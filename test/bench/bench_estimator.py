"""Benchmark: the rotor-angle estimator step, side by side with the ideal path. Prints one table.

    .venv/bin/python test/bench/bench_estimator.py [--duration 5] [--repeats 3]

For the four-machine gen-3 3-cycle contingency under the coordinated controller, per control
sample (median and p99 over the run, best of ``--repeats``):

* ideal path: handing the plant's Sample to the controller (no measurement at all: 0 by
  construction; listed so the table reads side by side) and the controller step itself;
* PMU path: frames from the plant state (``PmuModel.frames``, the simulator side), the estimator
  step (``RotorAngleEstimator.update`` + ``sample``: the part a state-estimator node runs), for the
  default placement (terminal algebra), class none and M, 60 and 30 fps, and for a placement
  without gens 1 and 4's terminal PMUs (Remark 2.2 network path on the PSP network);
* the whole loop's wall time per sample, ideal vs PMU.

Target: estimator step ≤ 0.2 ms median. No assertion: numbers only.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from tcsc_control.estimation.loop import run_estimated_loop  # noqa: E402
from tcsc_control.registry import make_controller  # noqa: E402
from tcsc_control.study.contingencies import CONTINGENCIES  # noqa: E402
from tcsc_sim.measurement import default_placement  # noqa: E402
from tcsc_sim.simulator import make_simulator, run_closed_loop  # noqa: E402


def _sim(duration):
    return make_simulator('four_machine', CONTINGENCIES['gen3_3c'].scenario(duration))


def _q(xs, q):
    return float(np.percentile(np.asarray(xs, float), q)) if len(xs) else float('nan')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--duration', type=float, default=5.0)
    ap.add_argument('--repeats', type=int, default=3)
    a = ap.parse_args(argv)
    rows = []
    best_ideal = None
    for _ in range(a.repeats):
        sim = _sim(a.duration)
        traj = run_closed_loop(sim, make_controller('coordinated', sim))
        ctrl = [d['solve_time_ms'] for d in traj.diagnostics]
        cand = (traj.wall_time_s / (traj.samples - 1) * 1e3, statistics.median(ctrl), _q(ctrl, 99))
        best_ideal = cand if best_ideal is None or cand[0] < best_ideal[0] else best_ideal
    rows.append(('ideal', '-', '-', 0.0, 0.0, 0.0, 0.0, best_ideal[1], best_ideal[0]))
    case = _sim(0.1).case
    variants = [('pmu (terminals+TCSC)', None, 60, 'none'), ('pmu (terminals+TCSC)', None, 60, 'M'),
                ('pmu (terminals+TCSC)', None, 30, 'M'),
                ('pmu (no PMU at gen 1, 4: PSP path)', default_placement(case).without('pmu1', 'pmu4'),
                 60, 'none')]
    for label, pl, fps, cls in variants:
        best = None
        for _ in range(a.repeats):
            sim = _sim(a.duration)
            traj, fb = run_estimated_loop(sim, make_controller('coordinated', sim), placement=pl,
                                          rate_fps=fps, pmu_class=cls)
            ctrl = [d.get('solve_time_ms', np.nan) for d in traj.diagnostics]
            est = fb.step_ms
            cand = (statistics.median(est), _q(est, 99), statistics.median(fb.pmu_ms), _q(fb.pmu_ms, 99),
                    float(np.nanmedian(ctrl)), traj.wall_time_s / (traj.samples - 1) * 1e3)
            best = cand if best is None or cand[0] < best[0] else best
        rows.append((label, fps, cls, best[2], best[3], best[0], best[1], best[4], best[5]))
    head = ('feedback', 'fps', 'class', 'frames med ms', 'frames p99 ms', 'estimator med ms',
            'estimator p99 ms', 'controller med ms', 'loop ms/sample')
    print('| ' + ' | '.join(head) + ' |')
    print('|' + '---|' * len(head))
    for r in rows:
        print('| ' + ' | '.join(f'{x:.4f}' if isinstance(x, float) else str(x) for x in r) + ' |')
    print('\ntarget: estimator step <= 0.2 ms median (four-machine case)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
