"""``tcsc_study pmu``: controllers on PMU estimates (issue 18, item 4) — the table and a figure.

For the Chapter 4 contingencies (gen2_20c, gen3_3c, gen4_10c; ``contingencies.CHAPTER4``) and one
Kundur contingency (``kundur_bus7_12c``: a 12-cycle fault at tie-corridor bus 7 of kundur_two_area
cleared by opening circuit 7-8:2 — between the uncontrolled and the coordinated CCT of
docs/real-grids.md), NMPC and coordinated control on

* ``ideal``: the plant's rotor angles (``run_closed_loop`` unchanged);
* ``pmu60`` / ``pmu30``: estimates from noise-free PMUs at the default placement (generator
  terminals and TCSC buses) reporting at 60 / 30 fps (at 30 fps the estimator carries its angles
  forward over the sample without a frame);
* ``pmu60-M`` / ``pmu30-M``: the same with C37.118.1 class-M errors (``PmuErrorModel``, seed 0 per
  run unless ``seed`` is given);

per run: verdict (stable = stays in Omega_x for the run), the smallest damping ratio of the
post-fault electromechanical modes (matrix pencil of the relative angles from 1 s,
``delay.min_damping_ratio``) and the modes, control energy Σu²h, the estimation error (RMS, max)
against the plant; and the CCT of a fault at the gen-3 terminal (``routines.cct``, 5 s runs,
bisection to 1 ms) per controller and feedback (optionally also the CCT of the Kundur fault,
``cct_keys``).

Every number is computed over a round-off ensemble (``routines.ensemble.ROUND_OFF`` for the
runs; its angle members for the CCT, whose bisection sets the fault duration itself): a verdict
is True / False only when every member agrees, else 'fragile'; numbers are reported as spreads.
The work is a list of engine tasks (``study.engine``; default serial).
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from tcsc_control.study import contingencies
from tcsc_control.study.engine import Engine, resolve
from tcsc_sim.routines.ensemble import ROUND_OFF, Member, spread, verdict

CASE = 'four_machine'
CONTROLLERS = ('nmpc', 'coordinated')
#: contingencies of this study beyond the package table (contingencies.py): the Kundur one
EXTRA_CONTINGENCIES: dict[str, contingencies.Contingency] = {
    'kundur_bus7_12c': contingencies.Contingency(
        'kundur_bus7_12c', 'kundur_two_area', 7, 12.0, (7, 8, '2'),
        'not in the text: kundur_two_area, 12 cycles at tie-corridor bus 7, circuit 7-8:2 opened at '
        'clearing (uncontrolled CCT 9.6 cycles, coordinated 17.9: docs/real-grids.md)'),
}
DEFAULT_KEYS = tuple(contingencies.CHAPTER4) + tuple(EXTRA_CONTINGENCIES)
#: CCT per contingency key: (case, fault bus, line opened at clearing)
CCT_FAULTS: dict[str, tuple[str, int, tuple | None]] = {
    'gen3_3c': (CASE, 3, None), 'kundur_bus7_12c': ('kundur_two_area', 7, (7, 8, '2'))}


def contingency(key: str) -> contingencies.Contingency:
    """A contingency of this study (the package table or ``EXTRA_CONTINGENCIES``)."""
    if key in EXTRA_CONTINGENCIES:
        return EXTRA_CONTINGENCIES[key]
    try:
        return contingencies.get(key)
    except KeyError:
        raise KeyError(f'unknown contingency {key!r}; this study knows '
                       f'{list(contingencies.CHAPTER4) + list(EXTRA_CONTINGENCIES)}') from None
#: feedback name -> EstimatedFeedback options
FEEDBACKS: dict[str, dict[str, Any]] = {
    'ideal': {'measurement': 'ideal'},
    'pmu60': {'measurement': 'pmu', 'rate_fps': 60.0, 'pmu_class': 'none'},
    'pmu30': {'measurement': 'pmu', 'rate_fps': 30.0, 'pmu_class': 'none'},
    'pmu60-M': {'measurement': 'pmu', 'rate_fps': 60.0, 'pmu_class': 'M'},
    'pmu30-M': {'measurement': 'pmu', 'rate_fps': 30.0, 'pmu_class': 'M'},
}
#: the members that perturb the initial angles only (the CCT bisection sets the fault duration)
ANGLE_MEMBERS = tuple(m for m in ROUND_OFF if m.fault_offset_s == 0.0)
CCT_BUS = 3


def _feedback(sim, controller: str, feedback: str, seed: int):
    from tcsc_control.estimation.loop import EstimatedFeedback
    from tcsc_control.registry import make_controller

    opts = dict(FEEDBACKS[feedback])
    if opts.get('measurement') == 'pmu':
        opts['seed'] = seed
    return EstimatedFeedback(sim, make_controller(controller, sim), **opts)


def run_cell(task: dict[str, Any]) -> dict[str, Any]:
    """One closed-loop run (an engine task): {key, controller, feedback, member, duration_s, seed}."""
    from tcsc_control.study.delay import min_damping_ratio
    from tcsc_sim.routines import metrics
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    member: Member = task['member']
    cont = contingency(task['key'])
    scenario = member.scenario(cont.scenario(task['duration_s']))
    sim = member.apply(make_simulator(task.get('case') or cont.case, scenario))
    fb = _feedback(sim, task['controller'], task['feedback'], task.get('seed', 0))
    traj = run_closed_loop(sim, fb)
    t = traj.t_s
    zeta = None
    modes: list[list[float]] = []
    if traj.stable:
        zeta = min_damping_ratio(t, traj.rel_angles_rad, t_from_s=1.0)
        try:
            fit = metrics.matrix_pencil_modes(t[t >= 1.0][::2], traj.rel_angles_rad[t >= 1.0][::2],
                                              max_order=10)
            peak = max((m.amplitude for m in fit.modes), default=0.0)
            modes = [[m.freq_hz, m.damping_ratio] for m in fit.modes
                     if 0.1 <= m.freq_hz <= 3.0 and m.amplitude > 0.05 * peak]
        except (metrics.MetricsError, np.linalg.LinAlgError):
            modes = []
    err = fb.error_summary(t_from_s=0.0) if fb.pmu is not None else {}
    return {
        'stable': bool(traj.stable),
        'lost_synchronism_at_s': traj.lost_synchronism_at_s,
        'min_damping_ratio': zeta,
        'modes': modes,
        'control_energy': metrics.control_energy(traj.u_pu[:-1], sim.h_s),
        'est_rms_deg': err.get('rms_deg'),
        'est_max_deg': err.get('max_deg'),
        'fallbacks': int(fb.fallbacks),
        'est_step_ms_median': float(np.median(fb.step_ms)) if fb.step_ms else None,
    }


def cct_cell(task: dict[str, Any]) -> dict[str, Any]:
    """The gen-3 CCT of one controller and feedback (an engine task)."""
    from tcsc_sim.routines.cct import critical_clearing_time

    ctrl, feedback, seed = task['controller'], task['feedback'], task.get('seed', 0)
    case, bus, trip = CCT_FAULTS[task.get('key', 'gen3_3c')]
    res = critical_clearing_time(task.get('case') or case, task.get('bus', bus), trip_line=trip,
                                 controller_factory=lambda sim: _feedback(sim, ctrl, feedback, seed),
                                 t_max_s=task.get('t_max_s', 1.0), tolerance_s=task['tolerance_s'],
                                 member=task['member'])
    return {'cct_s': res.cct_s, 'cct_cycles': res.cct_cycles, 'bracket_hit': res.bracket_hit}


def _none_min(values):
    vals = [v for v in values if v is not None and math.isfinite(v)]
    return min(vals) if vals else None


def pmu_study(keys: Sequence[str] = contingencies.CHAPTER4, controllers: Sequence[str] = CONTROLLERS,
              feedbacks: Sequence[str] = tuple(FEEDBACKS), *, members: Sequence[Member] = ROUND_OFF,
              cct: bool = True, cct_members: Sequence[Member] = ANGLE_MEMBERS,
              duration_s: float = 10.0, tolerance_s: float = 1e-3, seed: int = 0,
              engine: Engine | None = None, cct_keys: Sequence[str] = ('gen3_3c',)) -> dict[str, Any]:
    """The study (module doc). Returns {'runs': {key: {controller: {feedback: {metric: [per member]}}}},
    'cct': {controller: {feedback: {'cct_s': [...], 'bracket_hit': [...]}}} (gen-3),
    'cct_by_key': {key: the same} (every key of ``cct_keys``), 'members', 'cct_members',
    'table': rows (``table_rows``)}."""
    unknown = [k for k in cct_keys if k not in CCT_FAULTS]
    if unknown:
        raise ValueError(f'no CCT fault for {unknown}; known: {sorted(CCT_FAULTS)}')
    members, cct_members = list(members), list(cct_members)
    eng = resolve(engine)
    tasks = [{'key': k, 'controller': c, 'feedback': f, 'member': m, 'duration_s': duration_s,
              'seed': seed} for k in keys for c in controllers for f in feedbacks for m in members]
    values = iter(eng.map(run_cell, tasks, name='pmu-run'))
    runs: dict[str, Any] = {}
    for k in keys:
        for c in controllers:
            for f in feedbacks:
                rows = [next(values) for _ in members]
                runs.setdefault(k, {}).setdefault(c, {})[f] = {
                    name: [r[name] for r in rows] for name in rows[0]}
    out: dict[str, Any] = {'members': [m.name for m in members], 'runs': runs,
                           'cct_members': [m.name for m in cct_members] if cct else [],
                           'tolerance_s': tolerance_s, 'seed': seed, 'duration_s': duration_s}
    if cct and cct_keys:
        ctasks = [{'key': k, 'controller': c, 'feedback': f, 'member': m, 'tolerance_s': tolerance_s,
                   'seed': seed} for k in cct_keys for c in controllers for f in feedbacks for m in cct_members]
        cvals = iter(eng.map(cct_cell, ctasks, name='pmu-cct'))
        by_key: dict[str, Any] = {}
        for k in cct_keys:
            cres: dict[str, Any] = {}
            for c in controllers:
                for f in feedbacks:
                    rows = [next(cvals) for _ in cct_members]
                    cres.setdefault(c, {})[f] = {'cct_s': [r['cct_s'] for r in rows],
                                                 'bracket_hit': [r['bracket_hit'] for r in rows]}
            by_key[k] = cres
        out['cct_by_key'] = by_key
        if 'gen3_3c' in by_key:
            out['cct'] = by_key['gen3_3c']
    out['table'] = table_rows(out)
    return out


def cct_within(cct: dict[str, Any], controller: str, feedback: str, rel: float = 0.10,
               reference: str = 'ideal') -> bool | str:
    """Is the feedback's gen-3 CCT within ``rel`` of the reference feedback's, member by member?
    True in every member, False in none, 'fragile' otherwise (a None CCT never is)."""
    a, b = cct[controller][feedback]['cct_s'], cct[controller][reference]['cct_s']
    return verdict(x is not None and y is not None and abs(x - y) <= rel * y for x, y in zip(a, b))


def table_rows(result: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per contingency, controller and feedback: verdict over the members, spreads."""
    rows = []
    by_key = result.get('cct_by_key') or ({'gen3_3c': result['cct']} if result.get('cct') else {})
    for k, by_c in result['runs'].items():
        cct = by_key.get(k, {})
        for c, by_f in by_c.items():
            for f, r in by_f.items():
                row = {'contingency': k, 'controller': c, 'feedback': f,
                       'stable': verdict(r['stable']),
                       'min_damping_ratio': spread(r['min_damping_ratio']),
                       'control_energy': spread(r['control_energy']),
                       'est_rms_deg': spread(r['est_rms_deg']),
                       'fallbacks': max(r['fallbacks'])}
                if c in cct and f in cct[c]:  # gen3_cct_*: the CCT of the row's fault (named for gen3_3c)
                    row['gen3_cct_cycles'] = spread([None if v is None else v * 60.0
                                                     for v in cct[c][f]['cct_s']])
                    if f != 'ideal' and 'ideal' in cct[c]:
                        row['gen3_cct_within_10pct_of_ideal'] = cct_within(cct, c, f)
                rows.append(row)
    return rows


def _fmt(s: dict[str, Any] | None, nd: int = 3, scale: float = 1.0) -> str:
    if not s or s.get('n', 0) == 0 or s.get('median') is None:
        return '—'
    lo, md, hi = (s['min'] * scale, s['median'] * scale, s['max'] * scale)
    if abs(hi - lo) <= 10 ** -nd * max(1.0, abs(md)):
        return f'{md:.{nd}f}'
    return f'{md:.{nd}f} [{lo:.{nd}f}, {hi:.{nd}f}]'


def markdown(result: dict[str, Any]) -> str:
    """The table as Markdown (medians with [min, max] over the members where they differ)."""
    head = ('| contingency | controller | feedback | stable | min ζ | control energy | '
            'est. RMS (deg) | CCT (cycles) | CCT within 10 % of ideal |')
    lines = [head, '|' + '---|' * 9]
    for r in result['table']:
        v = r['stable']
        lines.append(f"| {r['contingency']} | {r['controller']} | {r['feedback']} | "
                     f"{'yes' if v is True else 'no' if v is False else v} | "
                     f"{_fmt(r['min_damping_ratio'])} | {_fmt(r['control_energy'], 4)} | "
                     f"{_fmt(r['est_rms_deg'], 4)} | {_fmt(r.get('gen3_cct_cycles'), 2)} | "
                     f"{r.get('gen3_cct_within_10pct_of_ideal', '—')} |")
    return '\n'.join(lines)


# ---------------------------------------------------------------------------------- figure, CLI
def figure(result: dict[str, Any], path: str) -> str:
    """Per contingency: control energy (bars per controller and feedback, the whiskers the member
    spread) and the estimation RMS (deg) — the two columns that PMU feedback moves most."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    rows = result['table']
    keys = list(dict.fromkeys(r['contingency'] for r in rows))
    ctrls = list(dict.fromkeys(r['controller'] for r in rows))
    fbs = list(dict.fromkeys(r['feedback'] for r in rows))
    fig, axes = plt.subplots(2, len(keys), figsize=(3.6 * len(keys), 6.5), squeeze=False)
    width = 0.8 / max(len(fbs), 1)
    for j, k in enumerate(keys):
        for row_ax, metric, label in ((0, 'control_energy', 'control energy Σu²h'),
                                      (1, 'est_rms_deg', 'estimation RMS (deg)')):
            ax = axes[row_ax][j]
            for n, f in enumerate(fbs):
                xs, ys, lo, hi = [], [], [], []
                for i, c in enumerate(ctrls):
                    r = next((r for r in rows if r['contingency'] == k and r['controller'] == c
                              and r['feedback'] == f), None)
                    sp = r[metric] if r else None
                    if not sp or sp.get('median') is None:
                        continue
                    xs.append(i + (n - (len(fbs) - 1) / 2) * width)
                    ys.append(sp['median'])
                    lo.append(sp['median'] - sp['min'])
                    hi.append(sp['max'] - sp['median'])
                if xs:
                    ax.bar(xs, ys, width, yerr=[lo, hi], label=f, capsize=2, color=f'C{n}')
            ax.set_xticks(range(len(ctrls)), ctrls)
            ax.set_ylabel(label)
            ax.grid(True, axis='y', alpha=0.3)
            if row_ax == 0:
                verdicts = ', '.join(f"{r['controller']}:{'S' if r['stable'] is True else 'U' if r['stable'] is False else '?'}"
                                     for r in rows if r['contingency'] == k and r['feedback'] == 'ideal')
                ax.set_title(f'{k}\n(ideal: {verdicts})', fontsize=9)
    axes[0][0].legend(fontsize=7)
    fig.suptitle('controllers on PMU estimates (tcsc_study pmu)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _csv(text: str) -> list[str]:
    return [x.strip() for x in text.split(',') if x.strip()]


def _main(args) -> int:
    import json
    import sys

    from tcsc_control.study.engine import engine_from_args
    from tcsc_sim.routines.ensemble import NOMINAL

    if args.from_json:
        with open(args.from_json) as fh:
            result = json.load(fh)
    else:
        keys = _csv(args.contingencies)
        for k in keys:
            contingency(k)  # KeyError names the allowed ones
        bad = [f for f in _csv(args.feedbacks) if f not in FEEDBACKS]
        if bad:
            raise ValueError(f'unknown feedbacks {bad}; known: {list(FEEDBACKS)}')
        members = (NOMINAL,) if args.quick else ROUND_OFF
        cct_members = (NOMINAL,) if args.quick else ANGLE_MEMBERS
        with engine_from_args(args) as engine:
            result = pmu_study(keys, _csv(args.controllers), _csv(args.feedbacks), members=members,
                               cct=not args.no_cct, cct_members=cct_members, duration_s=args.duration,
                               tolerance_s=args.tolerance, seed=args.seed, engine=engine,
                               cct_keys=[k for k in _csv(args.cct) if k in keys])
    if args.out:
        with open(args.out, 'w') as fh:
            json.dump(result, fh, default=str)
    if args.plot:
        result['figure'] = figure(result, args.plot)
    if args.json:
        print(json.dumps(result, default=str))
    else:
        print(markdown(result))
        if args.plot:
            print(f'figure: {args.plot}', file=sys.stderr)
    return 0


def register(subparsers) -> None:
    from tcsc_control.study.cli import add_study
    from tcsc_control.study.engine import EngineError, add_engine_arguments

    ap = add_study(subparsers, 'pmu', help='controllers on PMU estimates: ideal vs 60/30 fps, with and '
                   'without class-M errors (issue 18)', doc=__doc__, run=_main,
                   errors=(EngineError, ValueError, KeyError))
    ap.add_argument('--contingencies', default=','.join(DEFAULT_KEYS),
                    help=f'comma-separated, of {", ".join(tuple(contingencies.CHAPTER4) + tuple(EXTRA_CONTINGENCIES))}')
    ap.add_argument('--controllers', default=','.join(CONTROLLERS), help='registry names')
    ap.add_argument('--feedbacks', default=','.join(FEEDBACKS), help=f'of {", ".join(FEEDBACKS)}')
    ap.add_argument('--cct', default='gen3_3c', help=f'contingencies whose fault CCT is bisected, of '
                    f'{", ".join(CCT_FAULTS)} (empty: none)')
    ap.add_argument('--no-cct', action='store_true', help='no CCT bisection')
    ap.add_argument('--quick', action='store_true', help='the nominal member only (no ensemble spreads)')
    ap.add_argument('--duration', type=float, default=10.0, help='simulated time per run (s)')
    ap.add_argument('--tolerance', type=float, default=1e-3, help='CCT bisection tolerance (s)')
    ap.add_argument('--seed', type=int, default=0, help='seed of the PMU error draws of every run')
    ap.add_argument('--plot', default='', help='write the figure (PNG) here')
    ap.add_argument('--out', default='', help='also write the JSON here')
    ap.add_argument('--from-json', default='', help='re-render the table/figure of a saved --out JSON')
    add_engine_arguments(ap, default_workers_=0)
