"""Standard-model plant benchmark (issue 22 targets), side by side with the classical plant.

Run: .venv/bin/python test/bench/bench_standard_plant.py [--repeat 3] [--duration 10]

Cases (10 s at 1-cycle control sampling, 600 samples, no controller, u = 0):

* ``kundur full``: kundur_two_area with GENROU (bundled DYR) + SEXS (TA/TB 0.1, TB 10, K 100,
  TE 0.05, EFD 0..5) + TGOV1 (R 0.05, T1 0.5, VMAX 1, VMIN 0, T2 2.1, T3 7, Dt 0) on all four
  machines; 6-cycle fault at bus 8 at 0.5 s, circuit 8-9:2 opened at clearing.
  Target: <= 0.5 s.
* ``ieee39 full``: ieee39 with GENROU on all ten machines (bundled DYR, constant EFD and PMECH);
  5-cycle fault at bus 16 at 0.5 s. Target: <= 2 s.
* the classical plant of the same case and scenario as the baseline of each.

Columns: wall and thread-CPU time of ``run_closed_loop`` (best and median of ``--repeat``;
``make_simulator`` not included), the RK4 sub-steps per cycle (the plant's automatic choice),
the step-halving error max |δ(h) - δ(h/2)| over the run (target < 1e-5 rad), the first-swing peak
of machine 1's angle relative to the reference. Never asserted: timings on a shared 2-core box
vary with the other processes by factors of 2-5; read the ratios within one run.
"""
from __future__ import annotations

import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')

import argparse  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from tcsc_sim.case import load_case  # noqa: E402
from tcsc_sim.events import Scenario  # noqa: E402
from tcsc_sim.psse import builtin_path  # noqa: E402
from tcsc_sim.simulator import run_closed_loop  # noqa: E402

CONTROLS = ''.join(f"{b} 'SEXS' 1 0.1 10 100 0.05 0 5 /\n"
                   f"{b} 'TGOV1' 1 0.05 0.5 1 0 2.1 7 0 /\n" for b in (1, 2, 3, 4))


def cases(folder: str) -> dict:
    dyr = os.path.join(folder, 'kundur_controls.dyr')
    with open(dyr, 'w', encoding='utf-8') as fh:
        fh.write(open(builtin_path('kundur_two_area', 'dyr'), encoding='utf-8').read() + CONTROLS)
    kpath = os.path.join(folder, 'kundur_full.yaml')
    with open(kpath, 'w', encoding='utf-8') as fh:
        yaml.safe_dump({'base_case': 'kundur_two_area', 'name': 'kundur_full', 'dynamics': 'full',
                        'psse': {'raw': builtin_path('kundur_two_area', 'raw'), 'dyr': dyr}}, fh)
    ipath = os.path.join(folder, 'ieee39_full.yaml')
    with open(ipath, 'w', encoding='utf-8') as fh:
        yaml.safe_dump({'base_case': 'ieee39', 'name': 'ieee39_full', 'dynamics': 'full'}, fh)
    return {'kundur': (load_case('kundur_two_area'), load_case(kpath),
                       dict(fault_bus=8, fault_cycles=6, fault_at_s=0.5, trip_line='8-9:2')),
            'ieee39': (load_case('ieee39'), load_case(ipath),
                       dict(fault_bus=16, fault_cycles=5, fault_at_s=0.5))}


def timed(case, sc, repeat: int, **opts):
    walls, cpus = [], []
    tr = None
    for _ in range(repeat):
        sim = case.make_simulator(sc, **opts)
        w0, c0 = time.perf_counter(), time.thread_time()
        tr = run_closed_loop(sim, None)
        cpus.append(time.thread_time() - c0)
        walls.append(time.perf_counter() - w0)
    return sim, tr, walls, cpus


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeat', type=int, default=3)
    ap.add_argument('--duration', type=float, default=10.0)
    args = ap.parse_args()
    folder = tempfile.mkdtemp(prefix='bench_standard_')
    rows = []
    for name, (classical, full, fault) in cases(folder).items():
        sc = Scenario.from_options(duration_s=args.duration, **fault)
        for label, case, target in ((f'{name} classical', classical, None),
                                    (f'{name} full', full, 0.5 if name == 'kundur' else 2.0)):
            sim, tr, walls, cpus = timed(case, sc, args.repeat)
            n = sim.substeps
            tr2 = run_closed_loop(case.make_simulator(sc, substeps=2 * n), None)
            err = float(np.abs(tr.rel_angles_rad - tr2.rel_angles_rad).max())
            rel = np.degrees(tr.rel_angles_rad[:, 0])
            t = np.asarray(tr.t_s)
            peak = float(rel[(t > 0.5) & (t < 2.0)].max())
            rows.append((label, min(walls), statistics.median(walls), min(cpus), n, err,
                         float(rel[0]), peak, tr.stable, target))
    print(f'10 s runs at 1-cycle sampling ({args.duration:g} s simulated), best/median of '
          f'{args.repeat}')
    print(f'{"plant":<18} {"wall best":>9} {"median":>8} {"cpu best":>8} {"sub":>4} '
          f'{"halving err":>11} {"δ1 pre":>7} {"δ1 peak":>7} {"stable":>6} {"target":>7}')
    for label, wb, wm, cb, n, err, pre, peak, stable, target in rows:
        tgt = '' if target is None else f'<={target:g} s'
        print(f'{label:<18} {wb:8.3f}s {wm:7.3f}s {cb:7.3f}s {n:4d} {err:11.2e} {pre:7.2f} '
              f'{peak:7.2f} {str(stable):>6} {tgt:>7}')


if __name__ == '__main__':
    main()
