"""``tcsc_study ieee39-cct`` / ``kundur-cct``: critical clearing times on the real grids with the
bundled TCSCs — no control, the LQR alone and the coordinated controller (Chapter 4, m TCSCs).

Faults (bolted, three-phase, at t = 0 from the pre-fault equilibrium):

* ieee39: a fault at each generator terminal (buses 30..39, cleared with no line switching, as the
  Chapter 4 faults) and the worst line faults — a fault at one end of a line cleared by opening
  the line, the lines with the lowest uncontrolled CCT of a scan over every non-TCSC line and
  both ends (``LINE_SCAN`` records it; ``scan_line_faults`` repeats it);
* kundur_two_area: faults at the tie-corridor buses 7 and 9, cleared by opening one of the two
  parallel 7-8 / 8-9 circuits that carry no TCSC (circuit 2).

``dynamics``: ``classical`` (default; the bundled cases' model) or ``full`` — the same case, its
RAW/DYR run on the standard-model plant (GENROU; tcsc_sim.plants.standard_multimachine), the
controllers designed on the classical model of the same case as always (``--dynamics full``;
docs/standard-models.md has the table).

A run is stable if it stays inside the case's region Omega_x (speed band, angle test) for
``duration_s``; the CCT is the one bisection of ``tcsc_sim.routines.cct`` on the clearing time.
Claims are made over the round-off ensemble's *angle* members (``ROUND_OFF`` without the
fault-duration members, which would shift the very quantity bisected): "coordinated raises the
CCT above X" holds where every member's CCT with the coordinated controller is above every
member's CCT with X by more than the bisection tolerance (``claim``); otherwise it is reported as
fragile (or false) with the spreads. docs/real-grids.md has the table, the figure and the weights.
"""
from __future__ import annotations

import argparse
import functools
import sys
import time
from typing import Any, Sequence

from tcsc_control.study.cli import add_study, print_result
from tcsc_sim.routines import ensemble
from tcsc_sim.routines.cct import bisect_clearing_time, is_stable_after_fault
from tcsc_sim.routines.ensemble import ROUND_OFF, Member

CONTROLLERS = ('none', 'lqr', 'coordinated')
#: the angle members of the round-off ensemble (the fault-duration members move the bisected time)
ANGLE_MEMBERS: tuple[Member, ...] = tuple(m for m in ROUND_OFF if m.fault_offset_s == 0.0)

#: uncontrolled CCT scan of line faults on ieee39 (``scan_line_faults``: a fault at each end of
#: every non-TCSC, non-transformer line, the line opened at clearing; 2 ms tolerance, 3 s runs,
#: nominal member): the ten lowest, CCT in s. The two worst lines (28-29, 26-29, both faulted at
#: bus 29, the terminal of gen 38's step-up transformer) are in the study.
LINE_SCAN: list[tuple[int, str, float]] = [
    (29, '28-29', 0.0527), (28, '28-29', 0.0605), (29, '26-29', 0.0723), (26, '26-29', 0.0801),
    (26, '26-28', 0.0977), (28, '26-28', 0.1016), (26, '25-26', 0.1270), (25, '2-25', 0.1289),
    (16, '16-17', 0.1309), (22, '21-22', 0.1348)]

#: fault name -> (bus, line opened at clearing or None)
FAULTS: dict[str, dict[str, tuple[int, tuple | None]]] = {
    'ieee39': {**{f'gen{b}': (b, None) for b in range(30, 40)},
               'bus29_trip28-29': (29, (28, 29)),
               'bus29_trip26-29': (29, (26, 29))},
    'kundur_two_area': {'bus7_trip7-8:2': (7, (7, 8, '2')),
                        'bus9_trip8-9:2': (9, (8, 9, '2'))},
}
DEFAULT_FAULTS = {'ieee39': tuple(FAULTS['ieee39']), 'kundur_two_area': tuple(FAULTS['kundur_two_area'])}


def _stable(case: str, bus: int, trip, controller: str, params: dict, member: Member,
            duration_s: float, clearing_s: float) -> bool:
    factory = None
    if controller != 'none':
        from tcsc_control.registry import make_controller

        def factory(sim):
            return make_controller(controller, sim, **params)
    return is_stable_after_fault(case, bus, clearing_s, controller_factory=factory,
                                 trip_line=trip, duration_s=duration_s, member=member)


DYNAMICS = ('classical', 'full')


@functools.lru_cache(maxsize=None)
def study_case(case: str, dynamics: str = 'classical'):
    """The loaded case of the study: the bundled ``case`` with ``dynamics`` (classical: as
    bundled; full: its RAW/DYR on the standard-model plant). Cached per process."""
    import tempfile

    from tcsc_sim.case import load_case, with_dynamics

    if dynamics not in DYNAMICS:
        raise ValueError(f'dynamics must be one of {list(DYNAMICS)}, got {dynamics!r}')
    if dynamics == 'classical':
        return load_case(case)
    FAULTS_FOR(case)                                 # a case with a fault table, or KeyError
    with tempfile.TemporaryDirectory(prefix='tcsc_real_grids_') as folder:
        return load_case(with_dynamics(case, dynamics, folder))


def cct_one(task: tuple) -> dict[str, Any]:
    """One CCT: task = (case, fault name, controller, params, member name, tolerance, duration,
    t_max[, dynamics]). Returns the CCT (s, None if unstable at 0), the bracket hit and the wall
    time."""
    case, fault, controller, params, member_name, tol, duration_s, t_max = task[:8]
    dynamics = task[8] if len(task) > 8 else 'classical'
    bus, trip = FAULTS_FOR(case)[fault]
    member = next(m for m in ROUND_OFF if m.name == member_name)
    c = study_case(case, dynamics)
    t0 = time.perf_counter()
    res = bisect_clearing_time(
        lambda t: _stable(c, bus, trip, controller, params, member, duration_s, t),
        0.0, t_max, tol)
    return {'cct_s': res.cct_s, 'bracket_hit': res.bracket_hit, 'evaluations': res.evaluations,
            'wall_s': time.perf_counter() - t0}


def FAULTS_FOR(case: str) -> dict[str, tuple[int, tuple | None]]:
    """The fault table of a bundled case (KeyError names the cases that have one)."""
    try:
        return FAULTS[case]
    except KeyError:
        raise KeyError(f'no fault table for case {case!r}; cases: {sorted(FAULTS)}') from None


def cct_runs(case: str = 'ieee39', faults: Sequence[str] | None = None,
             controllers: Sequence[str] = CONTROLLERS, members: Sequence[Member] = ANGLE_MEMBERS,
             *, tolerance_s: float = 2e-3, duration_s: float = 3.0, t_max_s: float = 0.5,
             params: dict[str, dict] | None = None, workers: int = 1, progress=None,
             dynamics: str = 'classical') -> dict[str, Any]:
    """Raw CCTs: runs[fault][controller] = list aligned with ``members`` (cct_s, None = unstable at
    zero clearing time; ``t_max_s`` = still stable at the bracket's top). ``dynamics``: the
    plant (``study_case``)."""
    table = FAULTS_FOR(case)
    faults = list(DEFAULT_FAULTS[case] if faults is None else faults)
    for f in faults:
        if f not in table:
            raise KeyError(f'unknown fault {f!r} for {case}; faults: {sorted(table)}')
    params = params or {}
    study_case(case, dynamics)                     # bad data / set points reported before the runs
    tasks = [(case, f, c, dict(params.get(c, {})), m.name, tolerance_s, duration_s, t_max_s,
              dynamics) for f in faults for c in controllers for m in members]
    if workers > 1:
        from tcsc_control.study.engine import Engine

        with Engine(workers=workers) as engine:
            outs = engine.map(cct_one, tasks, name=f'{case}-cct')
    else:
        outs = []
        for t in tasks:
            outs.append(cct_one(t))
            if progress:
                progress(f'[{case}] {t[1]} {t[2]} {t[4]}: cct {outs[-1]["cct_s"]} '
                         f'({outs[-1]["wall_s"]:.1f} s)')
    it = iter(outs)
    runs: dict[str, Any] = {}
    for f in faults:
        runs[f] = {}
        for c in controllers:
            rs = [next(it) for _ in members]
            runs[f][c] = {'cct_s': [r['cct_s'] for r in rs],
                          'bracket_hit': [r['bracket_hit'] for r in rs],
                          'wall_s': [r['wall_s'] for r in rs]}
    return {'study': f'{case}-cct', 'case': case, 'dynamics': dynamics,
            'members': [m.name for m in members],
            'controllers': list(controllers), 'faults': {f: {'bus': table[f][0],
                                                            'trip_line': _line_str(table[f][1])}
                                                        for f in faults},
            'tolerance_s': tolerance_s, 'duration_s': duration_s, 't_max_s': t_max_s,
            'params': params, 'kernel_path': ensemble.kernel_path(), 'runs': runs}


def _line_str(trip) -> str | None:
    if trip is None:
        return None
    return f'{trip[0]}-{trip[1]}' + (f':{trip[2]}' if len(trip) > 2 else '')


def claim(lower: Sequence[float | None], upper: Sequence[float | None], tolerance_s: float
          ) -> bool | str:
    """Is ``upper`` above ``lower`` over the ensemble, by more than one bisection tolerance?
    True (separated), False (in no member), 'fragile' (otherwise). None (unstable at zero) counts
    as 0."""
    lo = [0.0 if v is None else float(v) + tolerance_s for v in lower]
    up = [0.0 if v is None else float(v) for v in upper]
    return ensemble.ordering(lo, up)


def summarize(raw: dict[str, Any]) -> dict[str, Any]:
    """Per fault: the CCT spread per controller (cycles) and the claims coordinated > none,
    coordinated > lqr, lqr > none."""
    f_hz = 60.0
    tol = raw['tolerance_s']
    out: dict[str, Any] = {}
    for fault, per in raw['runs'].items():
        row: dict[str, Any] = {'bus': raw['faults'][fault]['bus'],
                               'trip_line': raw['faults'][fault]['trip_line']}
        for c, r in per.items():
            vals = [0.0 if v is None else v for v in r['cct_s']]
            sp = ensemble.spread(vals)
            row[c] = {k: (None if sp[k] is None else sp[k] * f_hz) for k in ('min', 'median', 'max')}
            row[c]['at_bracket_top'] = any(h == 'upper' for h in r['bracket_hit'])
        claims = {}
        for lo, up in (('none', 'coordinated'), ('lqr', 'coordinated'), ('none', 'lqr')):
            if lo in per and up in per:
                claims[f'{up}>{lo}'] = claim(per[lo]['cct_s'], per[up]['cct_s'], tol)
        row['claims'] = claims
        out[fault] = row
    return out


def markdown(raw: dict[str, Any]) -> str:
    """The CCT table (cycles of 60 Hz; median over the members, [min, max] where they differ)."""
    s = summarize(raw)
    ctrls = raw['controllers']
    head = ('| fault | bus | line opened | ' + ' | '.join(f'CCT {c} (cyc)' for c in ctrls)
            + ' | coordinated > none | coordinated > lqr |')
    dyn = raw.get('dynamics', 'classical')
    lines = [f'CCT on {raw["case"]} ({dyn} dynamics; {len(raw["members"])} angle members: '
             f'{", ".join(raw["members"])}; tolerance {raw["tolerance_s"] * 1e3:g} ms, {raw["duration_s"]:g} s runs, '
             f'bracket [0, {raw["t_max_s"]:g}] s)', '', head,
             '|' + '---|' * (len(ctrls) + 5)]
    for fault, row in s.items():
        cells = []
        for c in ctrls:
            r = row[c]
            txt = f'{r["median"]:.2f}'
            if r['max'] - r['min'] > 1e-9:
                txt += f' [{r["min"]:.2f}, {r["max"]:.2f}]'
            if r['at_bracket_top']:
                txt = '≥ ' + txt
            cells.append(txt)
        cl = row['claims']
        lines.append(f'| {fault} | {row["bus"]} | {row["trip_line"] or "-"} | ' + ' | '.join(cells)
                     + f' | {_v(cl.get("coordinated>none"))} | {_v(cl.get("coordinated>lqr"))} |')
    return '\n'.join(lines)


def _v(x) -> str:
    return {True: 'yes', False: 'no'}.get(x, str(x)) if x is not None else '-'


def figure(raw: dict[str, Any], path: str) -> str:
    """Grouped bars: CCT (cycles, median; the whiskers are the member min/max) per fault and controller."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    s = summarize(raw)
    faults = list(s)
    ctrls = raw['controllers']
    x = np.arange(len(faults))
    wd = 0.8 / len(ctrls)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.8 * len(faults) + 2), 3.6))
    for k, c in enumerate(ctrls):
        med = np.array([s[f][c]['median'] for f in faults])
        lo = med - np.array([s[f][c]['min'] for f in faults])
        hi = np.array([s[f][c]['max'] for f in faults]) - med
        ax.bar(x + (k - (len(ctrls) - 1) / 2) * wd, med, wd, yerr=[lo, hi], label=c, capsize=2)
    ax.set_xticks(x)
    ax.set_xticklabels(faults, rotation=30, ha='right', fontsize=8)
    ax.set_ylabel('CCT (cycles of 60 Hz)')
    ax.set_title(f'{raw["case"]} ({raw.get("dynamics", "classical")} dynamics): critical '
                 f'clearing time, bundled TCSCs')
    ax.axhline(raw['t_max_s'] * 60.0, color='0.6', lw=0.8, ls=':')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def scan_line_faults(case: str = 'ieee39', *, tolerance_s: float = 2e-3, duration_s: float = 3.0,
                     t_max_s: float = 0.5, top: int = 5) -> list[dict[str, Any]]:
    """Uncontrolled CCT of a fault at each end of every non-TCSC line, cleared by opening the line
    (nominal member); the ``top`` lowest."""
    from tcsc_sim.case import load_case

    c = load_case(case)
    tl = {t.circuit_key for t in c.tcscs}
    rows = []
    for ln in c.lines:
        if (*ln.key, ln.ckt) in tl or ln.transformer:
            continue
        for bus in (ln.from_bus, ln.to_bus):
            trip = (ln.from_bus, ln.to_bus, ln.ckt)
            try:
                r = bisect_clearing_time(
                    lambda t: is_stable_after_fault(c, bus, t, trip_line=trip,
                                                    duration_s=duration_s), 0.0, t_max_s, tolerance_s)
            except Exception as exc:  # noqa: BLE001 - an islanding trip is reported, not fatal
                rows.append({'bus': bus, 'line': _line_str(trip), 'error': str(exc)})
                continue
            rows.append({'bus': bus, 'line': _line_str(trip), 'cct_s': r.cct_s})
    ok = [r for r in rows if r.get('cct_s') is not None]
    ok.sort(key=lambda r: r['cct_s'])
    return ok[:top]


# ---------------------------------------------------------------------------------- CLI
def _run(case: str):
    def run(args: argparse.Namespace) -> int:
        faults = args.faults.split(',') if args.faults else None
        raw = cct_runs(case, faults, members=ANGLE_MEMBERS if args.members == 'angles' else
                       ROUND_OFF[:1], tolerance_s=args.tolerance, duration_s=args.duration,
                       t_max_s=args.t_max, workers=args.workers, dynamics=args.dynamics,
                       progress=(lambda s: print(s, file=sys.stderr)) if args.verbose else None)
        fig = None
        if not args.no_figures:
            import os
            os.makedirs(args.out, exist_ok=True)
            tag = '' if args.dynamics == 'classical' else f'_{args.dynamics}'
            fig = figure(raw, os.path.join(args.out, f'{case}{tag}_cct.png'))
        result = {**raw, 'summary': summarize(raw), 'figure': fig}
        print_result(result, args.json, lambda r: markdown(r), None, allow_nan=False, default=float)
        return 0
    return run


def _add(subparsers, name: str, case: str, what: str) -> None:
    p = add_study(subparsers, name, help=f'CCT on {case}: none / LQR / coordinated ({what})',
                  doc=__doc__, run=_run(case), errors=(KeyError, ValueError))
    p.add_argument('--faults', default=None,
                   help=f'comma-separated fault names (default all: {",".join(DEFAULT_FAULTS[case])})')
    p.add_argument('--members', choices=('angles', 'nominal'), default='angles',
                   help='round-off members: the three angle members (default) or the nominal run only')
    p.add_argument('--tolerance', type=float, default=2e-3, help='bisection tolerance in s (default 2e-3)')
    p.add_argument('--duration', type=float, default=3.0, help='run length in s (default 3)')
    p.add_argument('--t-max', type=float, default=0.5, help='top of the bisection bracket in s (default 0.5)')
    p.add_argument('--workers', type=int, default=1, help='processes (default 1)')
    p.add_argument('--dynamics', choices=DYNAMICS, default='classical',
                   help='plant: classical (default, as bundled) or full (the RAW/DYR standard '
                        'models: GENROU ...; controllers still designed on the classical model)')
    p.add_argument('--out', default=f'./{case}_figures', help='directory for the PNG figure')
    p.add_argument('--no-figures', action='store_true', help='do not write the figure')
    p.add_argument('--verbose', action='store_true', help='progress on stderr')


def register(subparsers) -> None:
    _add(subparsers, 'ieee39-cct', 'ieee39', 'generator-terminal and worst line faults')
    _add(subparsers, 'kundur-cct', 'kundur_two_area', 'tie-corridor faults')
