"""``tcsc_study chapter4``: Chapter 4 — multimachine NMPC, LQR and the coordinated controller (Sec 4.9).

Contingencies (Sec 4.10; tcsc_control.study.contingencies): bolted faults at generator terminals, cleared with no line switching:
``gen2_20c`` (20 cycles at bus 2), ``gen3_3c`` (3 cycles at bus 3), ``gen4_10c`` (10 cycles at
bus 4), each applied at t = 0 from the Appendix B equilibrium; 10 s runs, 1-cycle sampling, the
case's TCSC (bundled: line 3-7, u ∈ [-0.5, 1/3] p.u.; ``--case four_machine_tcsc67`` the first
version's 6-7 with ±0.5). Settings of the text: v = (1, 1, 10), w = (100, 100, 100),
ρ = 0.025, horizon 4, ≤ 10 CDFP iterations, control clipped; LQR with Q (4.31), R = ρ.
Controllers act during the fault too (they see only the measurements).

Metrics (tcsc_sim.routines.metrics; documented choices): ``peak_deg``: max |δi - δis| over the run per
machine (the first-swing peak; null for an unstable run); ``settling_s``: time after which every relative
angle stays within ±1° of the post-fault equilibrium (null: not settled / unstable);
``speed_dev_integral``: ∫|ωi - ω1| dt over 2-10 s per machine (p.u.·s; null when unstable or
shorter than 10 s); ``control_energy``: Σu²h;
``time_at_limit_s``; ``step_time_ms``: median / p99 of the controller's compute() wall time;
``iterations_mean``: CDFP iterations per sample. The CCT table bisects the clearing time of a fault at
each generator terminal (tcsc_sim.routines.cct.critical_clearing_time, 5 s runs).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any, Sequence

import numpy as np

from tcsc_sim.routines import metrics
from tcsc_sim.routines.latency import latency_summary
from tcsc_sim.routines import ensemble
from tcsc_sim.routines.ensemble import NOMINAL, ROUND_OFF, Member
from tcsc_control.study import contingencies
from tcsc_control.study.cli import add_study
from tcsc_control.study.contingencies import Contingency
from tcsc_control.study.engine import (Engine, EngineError, add_engine_arguments, engine_from_args,
                                       resolve)
from tcsc_sim.events import Fault, Scenario

CASE = 'four_machine'
#: the Sec 4.10 contingencies (tcsc_control.study.contingencies), in the text's order
CONTINGENCIES: dict[str, Contingency] = {k: contingencies.CONTINGENCIES[k] for k in contingencies.CHAPTER4}
CONTROLLERS = ('none', 'lqr', 'nmpc', 'coordinated')
EXTRA_CONTROLLERS = ('coordinated-switch', 'coordinated-lyapunov', 'coordinated-reference')
CCT_CONTROLLERS = ('none', 'lqr', 'coordinated')
#: the package's Lyapunov damping law: the simple peer every predictive controller must beat
LYAPUNOV = 'lyapunov_damping'
SETTLING_BAND_DEG = 1.0


def _controller(name: str, sim, params: dict):
    from tcsc_control.registry import make_controller

    if name == 'none':
        return None
    return make_controller(name, sim, **(params if name != 'none' else {}))


def run_contingency(key: str, controller: str, *, duration_s: float = 10.0,
                    params: dict | None = None, member: Member = NOMINAL, case: Any = None
                    ) -> tuple[dict[str, Any], Any, np.ndarray]:
    """One closed-loop run: (metrics dict, trajectory, δs); ``member`` perturbs it (round-off);
    ``case``: a case name, path or object (default the four-machine case)."""
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    scenario = member.scenario(CONTINGENCIES[key].scenario(duration_s))
    sim = member.apply(make_simulator(CASE if case is None else case, scenario))
    ctrl = _controller(controller, sim, params or {})
    traj = run_closed_loop(sim, ctrl, duration_s)
    delta_s = traj.rel_angles_rad[0]          # pre-fault = post-fault equilibrium (no switching)
    return trajectory_metrics(traj, delta_s, sim), traj, delta_s


def trajectory_metrics(traj, delta_s: np.ndarray, sim) -> dict[str, Any]:
    t, h = traj.t_s, sim.h_s
    dev_deg = np.degrees(traj.rel_angles_rad - delta_s)
    settle = metrics.settling_time(t, dev_deg, 0.0, SETTLING_BAND_DEG) if traj.stable else None
    diags = traj.diagnostics
    times = np.array([d.get('solve_time_ms', np.nan) for d in diags], float)
    iters = np.array([d.get('iterations', 0) for d in diags], float)
    stable = bool(traj.stable)
    return {
        'stable': stable,
        'lost_synchronism_at_s': traj.lost_synchronism_at_s,
        # null when unstable: after a pole slip they measure the slip (10^4 deg), not the swing
        'peak_deg': [float(x) for x in metrics.peak_deviation(t, dev_deg, 0.0)] if stable else None,
        'settling_s': settle,
        'speed_dev_integral': [float(x) for x in
                               metrics.speed_deviation_integral(t, traj.speeds_pu, 2.0, 10.0)]
        if stable and t[-1] >= 10.0 - 1e-9 else None,
        'control_energy': metrics.control_energy(traj.u_pu[:-1], h),
        'time_at_limit_s': metrics.time_at_limit(traj.u_pu[:-1], sim.u_min, sim.u_max, h),
        'step_time_ms': {k: latency_summary(times)[k] for k in ('median', 'p99')},
        'iterations_mean': float(iters.mean()) if iters.size else 0.0,
        'fallbacks': int(sum(bool(d.get('fallback', False)) for d in diags)),
        'tcsc_bus_voltage': metrics.tcsc_bus_voltages(t, traj.tcsc_phasors, _clearing_s(sim),
                                                      t_end_s=traj.lost_synchronism_at_s),
    }


def _clearing_s(sim) -> float:
    """The last fault clearing time of the run's scenario (0 without a fault)."""
    return max((f.clear_s for f in sim.scenario.of_type(Fault)), default=0.0)


def cct_table(controllers=CCT_CONTROLLERS, buses=(2, 3, 4), tolerance_s: float = 1e-3,
              params: dict | None = None, member: Member = NOMINAL, case: Any = None,
              engine: Engine | None = None) -> dict[str, dict[str, Any]]:
    """CCT of a fault at each generator terminal with each controller (5 s runs).

    ``member`` perturbs the initial angles (its fault-duration offset has no meaning here: the
    bisection sets the duration). ``engine`` runs the bisections (tcsc_control.study.engine;
    default serial): one task per cell, the same table whichever engine ran them.
    """
    tasks = _cct_tasks(controllers, buses, tolerance_s, params, member, _load(case))
    values = resolve(engine).map(_cct_cell, tasks, name='ch4-cct')
    return _cct_assemble(values, controllers, buses)


def _load(case: Any):
    from tcsc_sim.case import load_case

    return load_case(CASE if case is None else case)


def _cct_tasks(controllers, buses, tolerance_s, params, member, case) -> list[dict[str, Any]]:
    return [{'case': case, 'fault_bus': bus, 'controller': name, 'params': params,
             'tolerance_s': tolerance_s, 'member': member} for bus in buses for name in controllers]


def _cct_assemble(values: list, controllers, buses) -> dict[str, dict[str, Any]]:
    it = iter(values)
    return {f'gen{bus}': {name: next(it) for name in controllers} for bus in buses}


def _cct_cell(task: dict[str, Any]) -> dict[str, Any]:
    """One CCT of the table (an engine task: a pure function of the case, bus, controller and
    member)."""
    from tcsc_control.registry import make_controller
    from tcsc_sim.routines.cct import critical_clearing_time

    name, params = task['controller'], task['params']
    factory = None if name == 'none' else (
        lambda sim, _n=name: make_controller(_n, sim, **(params or {})))
    res = critical_clearing_time(task['case'], task['fault_bus'], controller_factory=factory,
                                 t_max_s=1.0, tolerance_s=task['tolerance_s'],
                                 member=task['member'])
    return {'cct_s': res.cct_s, 'cct_cycles': res.cct_cycles, 'bracket_hit': res.bracket_hit}


def _contingency_cell(task: dict[str, Any]) -> dict[str, Any]:
    """The metrics of one closed-loop run (an engine task)."""
    return run_contingency(task['key'], task['controller'], duration_s=task['duration_s'],
                           params=task['params'], member=task['member'], case=task['case'])[0]


# ---------------------------------------------------------------------- round-off ensemble
#: solver settings of the "converged solves" variant (≤ 50 iterations, tolerance 1e-8)
CONVERGED = {'max_iter': 50, 'tol': 1e-8}
#: the members that perturb the initial angles only (the CCT bisection sets the fault duration)
ANGLE_MEMBERS = tuple(m for m in ROUND_OFF if m.fault_offset_s == 0.0)
#: relative gap two spreads must keep for an ordering to count (beside the spreads themselves)
ORDERING_MARGIN = 0.10
_ENSEMBLE_KEYS = ('stable', 'lost_synchronism_at_s', 'speed_dev_integral', 'peak_deg',
                  'control_energy', 'fallbacks')


def contingency_ensemble(key: str, controller: str, members=ROUND_OFF, *,
                         duration_s: float = 10.0, params: dict | None = None,
                         case: Any = None, engine: Engine | None = None) -> dict[str, list]:
    """Metrics of one contingency and controller over ``members``: {metric: [value per member]}."""
    tasks = [_contingency_task(key, controller, m, duration_s, params, case) for m in members]
    return _contingency_assemble(resolve(engine).map(_contingency_cell, tasks, name='ch4-run'))


def _contingency_task(key, controller, member, duration_s, params, case) -> dict[str, Any]:
    return {'key': key, 'controller': controller, 'member': member, 'duration_s': duration_s,
            'params': params, 'case': case}


def _contingency_assemble(runs: list[dict[str, Any]]) -> dict[str, list]:
    out = {k: [r[k] for r in runs] for k in _ENSEMBLE_KEYS}
    for k in ('min_after_clearing_pu', 'max_after_clearing_pu'):
        out[f'tcsc_voltage_{k}'] = [r['tcsc_bus_voltage'].get(k) for r in runs]
    return out


def cct_ensemble(members=ANGLE_MEMBERS, controllers=CCT_CONTROLLERS, buses=(2, 3, 4),
                 tolerance_s: float = 1e-3, case: Any = None, engine: Engine | None = None
                 ) -> dict[str, dict[str, dict[str, list]]]:
    """{genB: {controller: {'cct_s': [...], 'bracket_hit': [...]}}} over ``members``."""
    members = list(members)
    loaded = _load(case)
    tasks = [t for m in members for t in _cct_tasks(controllers, buses, tolerance_s, None, m, loaded)]
    values = resolve(engine).map(_cct_cell, tasks, name='ch4-cct')
    return _cct_ensemble_assemble(values, members, controllers, buses)


def _cct_ensemble_assemble(values, members, controllers, buses):
    n = len(controllers) * len(buses)
    tables = [_cct_assemble(values[i * n:(i + 1) * n], controllers, buses)
              for i in range(len(members))]
    return {f'gen{b}': {c: {k: [t[f'gen{b}'][c][k] for t in tables]
                            for k in ('cct_s', 'bracket_hit')} for c in controllers}
            for b in buses}


def ensemble_runs(members=ROUND_OFF, *, controllers=CONTROLLERS, cct: bool = True,
                  cct_tolerance_s: float = 1e-3, converged: bool = True, case: Any = None,
                  cct_controllers=CCT_CONTROLLERS, engine: Engine | None = None) -> dict[str, Any]:
    """The Chapter 4 claims' raw material over a round-off ensemble (JSON; leaves are lists).

    ``runs['contingencies'][key][controller][metric]`` per member; ``runs['converged']`` the
    gen2_20c NMPC / coordinated runs with converged solves; ``runs['cct']`` the CCT table over the
    angle-only members (``cct_members``). Every run is one task of ``engine`` (default serial),
    all in one batch.
    """
    members = list(members)
    cct_members = [m for m in members if m.fault_offset_s == 0.0]
    pairs: list[tuple[Any, dict]] = []
    blocks: list[tuple[tuple, int]] = []      # (where, number of tasks)

    def add(where: tuple, fn, tasks: list) -> None:
        blocks.append((where, len(tasks)))
        pairs.extend((fn, t) for t in tasks)

    for key in CONTINGENCIES:
        for c in controllers:
            add(('contingencies', key, c), _contingency_cell,
                [_contingency_task(key, c, m, 10.0, None, case) for m in members])
    if converged:
        for c in ('nmpc', 'coordinated'):
            add(('converged', c), _contingency_cell,
                [_contingency_task('gen2_20c', c, m, 10.0, CONVERGED, case) for m in members])
    if cct:
        loaded = _load(case)
        add(('cct',), _cct_cell, [t for m in cct_members for t in
                                  _cct_tasks(cct_controllers, (2, 3, 4), cct_tolerance_s, None, m,
                                             loaded)])
    values = resolve(engine).calls(pairs, name='ch4')
    runs: dict[str, Any] = {'contingencies': {key: {} for key in CONTINGENCIES}}
    if converged:
        runs['converged'] = {}
    pos = 0
    for where, n in blocks:
        part, pos = values[pos:pos + n], pos + n
        if where[0] == 'contingencies':
            runs['contingencies'][where[1]][where[2]] = _contingency_assemble(part)
        elif where[0] == 'converged':
            runs['converged'][where[1]] = _contingency_assemble(part)
        else:
            runs['cct'] = _cct_ensemble_assemble(part, cct_members, cct_controllers, (2, 3, 4))
    return {'study': 'chapter4', 'members': [m.name for m in members],
            'cct_members': [m.name for m in cct_members], 'cct_tolerance_s': cct_tolerance_s,
            'kernel_path': ensemble.kernel_path(), 'runs': runs}


def _column(values: list, i: int) -> list:
    return [None if v is None else v[i] for v in values]


def _fmt_spread(values: list, scale: float = 1.0, nd: int = 3) -> str:
    s = ensemble.spread(v * scale if v is not None else None for v in values)
    if s['n'] == 0:
        return '—'
    if s['min'] == s['max']:
        return f'{s["min"]:.{nd}g}'
    return f'{s["min"]:.{nd}g} / {s["median"]:.{nd}g} / {s["max"]:.{nd}g}'


def _fmt_verdict(v: bool | str | None, yes: str = 'yes', no: str = 'no') -> str:
    if v is None:
        return '—'
    return {True: yes, False: no}.get(v, '**fragile**') if not isinstance(v, str) else '**fragile**'


def damping_ordering(lower: dict, upper: dict, machine: int) -> bool | str:
    """``lower`` damps machine ``machine`` (2..4) better than ``upper``: ∫|ωi − ω1| spreads
    separated by ORDERING_MARGIN (tcsc_sim.routines.ensemble.ordering); None when one of the two is unstable
    in every member (nothing to compare)."""
    a = _column(lower['speed_dev_integral'], machine - 2)
    b = _column(upper['speed_dev_integral'], machine - 2)
    if None in a or None in b:       # an unstable member has no integral to compare
        return None if all(v is None for v in a) or all(v is None for v in b) else ensemble.FRAGILE
    return ensemble.ordering(a, b, ORDERING_MARGIN)


def claim_rows(raw: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(claim, what the text says, what the ensemble in ``raw`` says) for the Sec 4.10 claims."""
    runs, con = raw['runs'], raw['runs']['contingencies']

    def stab(key, name):
        return ensemble.verdict(con[key][name]['stable'])

    def both(key):
        a, b = stab(key, 'nmpc'), stab(key, 'coordinated')
        if a == b:
            return _fmt_verdict(a, 'yes', 'no')
        return f'NMPC {_fmt_verdict(a)}, coordinated {_fmt_verdict(b)}'

    def orderings(block, key=None, lower='coordinated', upper='nmpc'):
        blk = con[key] if key is not None else block
        if lower not in blk or upper not in blk:
            return '—'
        return ', '.join(f'gen {i}: {_fmt_verdict(damping_ordering(blk[lower], blk[upper], i))}'
                         for i in (2, 3, 4))

    rows = [
        ('gen2 20 c: no control stable, poorly damped', 'stable',
         _fmt_verdict(stab('gen2_20c', 'none'), 'stable', 'loses sync')),
        ('gen2 20 c: NMPC and coordinated stabilize', 'stable',
         both('gen2_20c')),
        ('gen2 20 c: coordinated damps better than NMPC (Figs 4.7–4.8 vs 4.1–4.2)',
         'gens 3, 4 "excellent"', orderings(None, 'gen2_20c')),
    ]
    if 'converged' in runs:
        rows.append(('… with converged solves (≤ 50 it, tol 1e-8)', '—', orderings(runs['converged'])))
    rows += [
        ('gen3 3 c: no control loses synchronism', 'unstable',
         _fmt_verdict(stab('gen3_3c', 'none'), 'stable', 'loses sync')),
        ('gen3 3 c: LQR alone fails', 'fails', _fmt_verdict(stab('gen3_3c', 'lqr'), 'stable', 'fails')),
        ('gen3 3 c: NMPC and coordinated stabilize', 'stable', both('gen3_3c')),
        ('gen3 3 c: coordinated damps better near the equilibrium than NMPC', 'much better',
         orderings(None, 'gen3_3c')),
        ('gen4 10 c: no control loses synchronism', 'unstable',
         _fmt_verdict(stab('gen4_10c', 'none'), 'stable', 'loses sync')),
        ('gen4 10 c: NMPC and coordinated stabilize', 'stable', both('gen4_10c')),
        ('gen4 10 c: coordinated damps better than NMPC', 'better', orderings(None, 'gen4_10c')),
    ]
    if LYAPUNOV in con['gen2_20c']:
        for key in CONTINGENCIES:
            for name in ('nmpc', 'coordinated'):
                v = stab(key, name), stab(key, LYAPUNOV)
                rows.append((f'{key}: {name} damps better than the Lyapunov law (peer, not in the text)',
                             '—', f'stable: {_fmt_verdict(v[0], "yes", "no")} / '
                                  f'{_fmt_verdict(v[1], "yes", "no")}; '
                                  + orderings(None, key, name, LYAPUNOV)))
    if 'cct' in runs:
        tol = raw.get('cct_tolerance_s', 1e-3)
        for bus, row in runs['cct'].items():
            rows.append((f'CCT at {bus}: coordinated > no control and > LQR alone', 'enlarged',
                         _fmt_verdict(cct_larger(row, 'coordinated', ('none', 'lqr'), tol), 'yes', 'no')))
            if LYAPUNOV in row:
                rows.append((f'CCT at {bus}: coordinated > Lyapunov law (peer)', '—',
                             _fmt_verdict(cct_larger(row, 'coordinated', (LYAPUNOV,), tol))))
    return rows


def cct_larger(row: dict, name: str, others: Sequence[str], tol: float) -> bool | str:
    """``name``'s CCT exceeds every other's by more than ``tol``: True when the spreads are so
    separated, False when it does so in no member, fragile otherwise. A CCT of None (unstable even
    at the shortest fault) counts as 0."""
    def val(v):
        return 0.0 if v is None else v
    mine = [val(v) for v in row[name]['cct_s']]
    theirs = [[val(v) for v in row[o]['cct_s']] for o in others]
    if min(mine) > max(v for t in theirs for v in t) + tol:
        return True
    if not any(m > max(t[i] for t in theirs) + tol for i, m in enumerate(mine)):
        return False
    return ensemble.FRAGILE


def ensemble_markdown(raw: dict[str, Any]) -> str:
    """The Chapter 4 claims over the ensemble in ``raw`` (one or several kernel paths merged)."""
    runs, con = raw['runs'], raw['runs']['contingencies']
    lines = ['## Chapter 4: multimachine NMPC, LQR and the coordinated controller (Sec 4.9–4.10)', '',
             f'Ensemble: {len(raw["members"])} runs per cell ({", ".join(raw["members"])}).', '',
             '### Verdicts (stable in every member / loses synchronism in every member / fragile)', '',
             '| contingency | ' + ' | '.join(con[next(iter(con))]) + ' |',
             '|---|' + '---|' * len(con[next(iter(con))])]
    for key, rows in con.items():
        cells = [_fmt_verdict(ensemble.verdict(r['stable']), 'stable', 'loses sync')
                 for r in rows.values()]
        lines.append(f'| {key} | ' + ' | '.join(cells) + ' |')
    lines += ['', '### ∫|ωi − ω1| dt over 2–10 s (×10⁻³ p.u.·s), min / median / max', '',
              '| contingency | controller | gen 2 | gen 3 | gen 4 |', '|---|---|---|---|---|']
    for key, rows in con.items():
        for name, r in rows.items():
            if ensemble.verdict(r['stable']) is True:
                lines.append(f'| {key} | {name} | ' + ' | '.join(
                    _fmt_spread(_column(r['speed_dev_integral'], i), 1e3) for i in range(3)) + ' |')
    if 'converged' in runs:
        for name, r in runs['converged'].items():
            lines.append(f'| gen2_20c, converged solves | {name} | ' + ' | '.join(
                _fmt_spread(_column(r['speed_dev_integral'], i), 1e3) for i in range(3)) + ' |')
    lines += ['', f'### Claims (orderings need separated spreads with a {ORDERING_MARGIN:.0%} gap)', '',
              '| claim (Sec 4.10) | text | here |', '|---|---|---|']
    lines += [f'| {c} | {text} | {here} |' for c, text, here in claim_rows(raw)]
    if 'cct' in runs:
        tol = raw.get('cct_tolerance_s', 1e-3)
        lines += ['', f'### CCT (cycles; bisection to {tol * 1e3:g} ms; members: '
                  f'{", ".join(raw.get("cct_members", []))})', '',
                  '| fault at | ' + ' | '.join(next(iter(runs['cct'].values()))) +
                  ' | coordinated > none and LQR by more than the tolerance |',
                  '|---|' + '---|' * (len(next(iter(runs['cct'].values()))) + 1)]
        for bus, row in runs['cct'].items():
            cells = [_fmt_spread([None if v is None else 60.0 * v for v in r['cct_s']], nd=4)
                     for r in row.values()]
            ok = cct_larger(row, 'coordinated', ('none', 'lqr'), tol)
            lines.append(f'| {bus} | ' + ' | '.join(cells) + f' | {_fmt_verdict(ok)} |')
    return '\n'.join(lines) + '\n'


# ---------------------------------------------------------------------- figures (Figs 4.1-4.12)
def plot_contingency(key: str, runs: dict[str, tuple[dict, Any, np.ndarray]], out_dir: str) -> list[str]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    files = []
    styles = {'none': ('k', ':'), 'lqr': ('tab:gray', '-.'), 'nmpc': ('tab:blue', '--'),
              'coordinated': ('tab:red', '-')}
    cont = CONTINGENCIES[key]
    for kind in ('angles', 'speeds', 'control'):
        nrow = 1 if kind == 'control' else 3
        fig, axes = plt.subplots(nrow, 1, figsize=(7, 2.2 * nrow + 0.6), sharex=True, squeeze=False)
        for name, (_, traj, ds) in runs.items():
            c, ls = styles.get(name, (None, '-'))
            t = traj.t_s
            if kind == 'angles':
                ys = [np.degrees(traj.rel_angles_rad[:, i]) for i in range(3)]
            elif kind == 'speeds':
                ys = [traj.speeds_pu[:, i + 1] for i in range(3)]
            else:
                ys = [traj.u_pu[:, 0]]
            for i, y in enumerate(ys):
                ax = axes[i, 0]
                y = np.asarray(y, float)
                if kind == 'angles':
                    y = np.where(np.abs(y) > 200, np.nan, y)
                elif kind == 'speeds':
                    y = np.where(np.abs(y - 1) > 0.02, np.nan, y)
                ax.plot(t, y, color=c, ls=ls, lw=1.1, label=name)
        for i in range(nrow):
            ax = axes[i, 0]
            if kind == 'angles':
                ax.set_ylabel(f'δ{i + 2} − δ1 (deg)')
            elif kind == 'speeds':
                ax.set_ylabel(f'ω{i + 2} (p.u.)')
            else:
                ax.set_ylabel('u (p.u.)')
            ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=8, ncol=4, loc='best')
        axes[-1, 0].set_xlabel('time (s)')
        fig.suptitle(f'{key}: fault at generator {cont.fault_bus} terminal, {cont.cycles:g} cycles — {kind}')
        fig.tight_layout()
        path = os.path.join(out_dir, f'{key}_{kind}.png')
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    return files


# ---------------------------------------------------------------------- CLI
def run_study(controllers=CONTROLLERS, duration_s: float = 10.0, cct: bool = True,
              cct_tolerance_s: float = 1e-3, out_dir: str | None = None,
              params: dict | None = None, case: Any = None, engine: Engine | None = None
              ) -> dict[str, Any]:
    """The Chapter 4 study; ``engine`` runs the CCT table (default serial)."""
    from tcsc_control.multimachine.coordinated import build_setup
    from tcsc_sim.case import load_case
    from tcsc_sim.simulator import make_simulator

    t0 = time.perf_counter()
    case = load_case(CASE if case is None else case)
    tcsc = case.tcscs[0]
    result: dict[str, Any] = {'case': case.name, 'settings': {
        'u_range_pu': [tcsc.u_min, tcsc.u_max], 'h_s': 1 / 60, 'v': [1, 1, 10],
        'w': [100, 100, 100], 'rho': 0.025, 'horizon': 4, 'max_iter': 10, 'mode': 'clip',
        'tcsc_line': list(tcsc.line),
        'design_model': dict(params or {}) or {'transconductances': True, 'yr1_coupling': True,
                                               'pm': 'balanced'},
        'settling_band_deg': SETTLING_BAND_DEG, 'duration_s': duration_s}}
    setup = build_setup(make_simulator(case, Scenario()), **(params or {}))
    result['lqr'] = {'F': setup.lqr.F.tolist(),
                     'closed_loop_eigenvalues_abs': sorted(float(abs(z)) for z in
                                                           setup.lqr.closed_loop_eigenvalues)}
    from tcsc_control.multimachine.delay import delayed_feedback_stability, split_gain_by_delay

    result['lqr_delay'] = []
    for d in range(0, 7):
        ds_ = delayed_feedback_stability(setup.lqr.A, setup.lqr.B,
                                         split_gain_by_delay(setup.lqr.F, [0, 0, 0], d))
        result['lqr_delay'].append({'delay_samples': d, 'spectral_radius': ds_.spectral_radius,
                                    'stable': ds_.stable})
    result['contingencies'] = {}
    figures: list[str] = []
    for key in CONTINGENCIES:
        runs = {}
        for name in controllers:
            runs[name] = run_contingency(key, name, duration_s=duration_s, params=params,
                                         case=case)
        result['contingencies'][key] = {name: r[0] for name, r in runs.items()}
        if out_dir:
            figures += plot_contingency(key, {n: r for n, r in runs.items() if n in
                                              ('none', 'lqr', 'nmpc', 'coordinated')}, out_dir)
    if cct:
        result['cct'] = cct_table(tolerance_s=cct_tolerance_s, params=params, case=case,
                                  engine=engine)
        result['cct_tolerance_s'] = cct_tolerance_s
    result['figures'] = figures
    result['wall_time_s'] = time.perf_counter() - t0
    return result


def _fmt(x, nd=3):
    if x is None:
        return '—'
    if isinstance(x, bool):
        return 'yes' if x else 'NO'
    if isinstance(x, (list, tuple)):
        return '/'.join(_fmt(v, nd) for v in x)
    return f'{x:.{nd}g}' if isinstance(x, float) else str(x)


def print_tables(res: dict[str, Any], file=sys.stdout) -> None:
    if 'lqr_delay' in res:
        print('LQR loop with the whole measurement/command delayed by d samples (4.45)-(4.49):',
              file=file)
        print('  ' + ', '.join(f'd={r["delay_samples"]}: ρ={r["spectral_radius"]:.4f}'
                               f'{"" if r["stable"] else " (unstable)"}' for r in res['lqr_delay']),
              file=file)
    for key, rows in res['contingencies'].items():
        print(f'\n{key}', file=file)
        print(f'{"controller":22s} {"stable":6s} {"peak_deg (2/3/4)":22s} {"settle_s":8s} '
              f'{"∫|ωi−ω1| 2–10 s (×1e3)":26s} {"energy":7s} {"at_lim_s":8s} {"it":4s} '
              f'{"ms med/p99":12s}', file=file)
        for name, m in rows.items():
            sdi = m['speed_dev_integral']
            sdi_s = '/'.join(f'{1e3 * x:.3g}' for x in sdi) if sdi else '—'
            st = m['step_time_ms']
            print(f'{name:22s} {_fmt(m["stable"]):6s} {_fmt(m["peak_deg"], 3):22s} '
                  f'{_fmt(m["settling_s"]):8s} {sdi_s:26s} {m["control_energy"]:<7.3g} '
                  f'{m["time_at_limit_s"]:<8.3g} {m["iterations_mean"]:<4.1f} '
                  f'{st["median"]:.3f}/{st["p99"]:.3f}', file=file)
    if 'cct' in res:
        print(f'\nCCT (cycles, tolerance {res["cct_tolerance_s"] * 1e3:g} ms)', file=file)
        names = list(next(iter(res['cct'].values())).keys())
        print(f'{"fault":6s} ' + ' '.join(f'{n:>12s}' for n in names), file=file)
        for bus, row in res['cct'].items():
            cells = []
            for n in names:
                c = row[n]['cct_cycles']
                cells.append(f'{"—" if c is None else f"{c:.2f}"}{"+" if row[n]["bracket_hit"] == "upper" else ""}'
                             .rjust(12))
            print(f'{bus:6s} ' + ' '.join(cells), file=file)


def _ensemble(args: argparse.Namespace) -> dict[str, Any]:
    with engine_from_args(args) as engine:
        return ensemble_runs(cct=not args.no_cct, cct_tolerance_s=args.cct_tolerance,
                             case=args.case, engine=engine)


def _run(args: argparse.Namespace) -> int:
    controllers = list(CONTROLLERS) + (list(EXTRA_CONTROLLERS) if args.all_policies else [])
    params = {}
    if args.g0:
        params['transconductances'] = False
    with engine_from_args(args) as engine:
        res = run_study(controllers, duration_s=10.0, cct=not args.no_cct,
                        cct_tolerance_s=args.cct_tolerance,
                        out_dir=None if args.no_figures else args.out, params=params or None,
                        case=args.case, engine=engine)
    if args.json:
        json.dump(res, sys.stdout, default=float)
        sys.stdout.write('\n')
    else:
        print_tables(res)
        if res['figures']:
            print(f'\nfigures: {len(res["figures"])} PNG files in {args.out}')
    return 0


def register(subparsers) -> None:
    p = add_study(subparsers, 'chapter4', help='Chapter 4: multimachine NMPC / LQR / coordinated',
                  doc=__doc__, run=_run, ensemble=_ensemble, markdown=ensemble_markdown,
                  errors=(EngineError,),
                  case=(CASE, f'four-machine case name or YAML path (default {CASE}; the first '
                              "version's placement: four_machine_tcsc67)"),
                  ensemble_help='the claims over the round-off ensemble (markdown; raw runs with --json)')
    p.add_argument('--out', default='chapter4_figures', metavar='DIR',
                   help='directory for the PNG figures (default: ./chapter4_figures)')
    p.add_argument('--no-figures', action='store_true', help='do not write figures')
    p.add_argument('--no-cct', action='store_true', help='skip the critical-clearing-time table')
    p.add_argument('--cct-tolerance', type=float, default=1e-3, metavar='S',
                   help='CCT bisection tolerance in s (default 1e-3)')
    p.add_argument('--all-policies', action='store_true',
                   help='also run coordinated-switch, coordinated-lyapunov, coordinated-reference')
    p.add_argument('--g0', action='store_true',
                   help="use the text's G = 0 design model (transconductances neglected)")
    add_engine_arguments(p, default_workers_=0)
