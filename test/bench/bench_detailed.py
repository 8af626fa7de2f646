"""Benchmark of the detailed plants: wall time of 10 s simulations at 1-cycle sampling.

Run: .venv/bin/python test/bench/bench_detailed.py [--repeat N]
Targets: SMIB detailed, 7-cycle terminal fault + line trip, 10 s <= 1 s; 44-state four-machine,
2-cycle fault at gen 4, 10 s <= 4 s. Prints one row per configuration (best of N runs), including
the integrator's work counters (steps, Newton iterations, Jacobians). cpu_s is the process CPU
time of the same run (less sensitive to other load on a shared machine than wall_s). The
'u noise' rows apply a new random command (std 0.05 p.u.) every sample, as a controller would.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from tcsc_sim.case import load_case
from tcsc_sim.events import Fault, Scenario


def run(case_name: str, scenario: Scenario, substeps: int, u_noise: float = 0.0
        ) -> tuple[float, float, object, bool]:
    """One run; u_noise > 0 applies a new random command every sample (closed-loop-like cost)."""
    case = load_case(case_name)
    sim = case.make_simulator(scenario, substeps=substeps)
    rng = np.random.default_rng(0)
    t0, c0 = time.perf_counter(), time.process_time()
    sim.reset()
    for _ in range(int(round(scenario.duration_s / sim.h_s))):
        s = sim.step(u_noise * rng.standard_normal(sim.n_tcsc))
    return (time.perf_counter() - t0, time.process_time() - c0, sim.integrator.stats,
            s.lost_synchronism)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--repeat', type=int, default=3)
    args = ap.parse_args()
    rows = [
        ('smib_detailed', 'no fault', Scenario(duration_s=10.0), 16, 1.0),
        ('smib_detailed', '7 cyc bus 1 + trip 1-2',
         Scenario(events=(Fault.cycles(1, 7, trip_line=(1, 2)),), duration_s=10.0), 16, 1.0),
        ('smib_detailed', '6 cyc bus 1 + trip 1-2',
         Scenario(events=(Fault.cycles(1, 6, trip_line=(1, 2)),), duration_s=10.0), 16, 1.0),
        ('smib_detailed', '6 cyc bus 1 + trip 1-2',
         Scenario(events=(Fault.cycles(1, 6, trip_line=(1, 2)),), duration_s=10.0), 32, 1.0),
        ('four_machine_detailed', 'no fault', Scenario(duration_s=10.0), 16, 4.0),
        ('four_machine_detailed', '2 cyc bus 4', Scenario(events=(Fault.cycles(4, 2),),
                                                          duration_s=10.0), 16, 4.0),
        ('four_machine_detailed', '1 cyc bus 4', Scenario(events=(Fault.cycles(4, 1),),
                                                          duration_s=10.0), 16, 4.0),
    ]
    noisy = [
        ('smib_detailed', '6 cyc + trip, u noise 0.05',
         Scenario(events=(Fault.cycles(1, 6, trip_line=(1, 2)),), duration_s=10.0), 16, 1.0, 0.05),
        ('four_machine_detailed', '1 cyc bus 4, u noise 0.05',
         Scenario(events=(Fault.cycles(4, 1),), duration_s=10.0), 16, 4.0, 0.05),
    ]
    print(f'{"case":<22} {"scenario":<24} {"substeps":>8} {"wall_s":>8} {"cpu_s":>7} {"target_s":>8} '
          f'{"lost":>5} {"steps":>7} {"newton":>7} {"jacs":>6}')
    for name, label, sc, sub, target, noise in [r + (0.0,) for r in rows] + noisy:
        best, cpu, stats, lost = min((run(name, sc, sub, noise) for _ in range(args.repeat)),
                                     key=lambda r: r[0])
        print(f'{name:<22} {label:<24} {sub:>8} {best:>8.3f} {cpu:>7.3f} {target:>8.1f} {str(lost):>5} '
              f'{stats.steps:>7} {stats.newton_iterations:>7} {stats.jacobians:>6}')


if __name__ == '__main__':
    main()
