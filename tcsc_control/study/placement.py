"""``tcsc_study placement``: where a physically rated TCSC reproduces the Chapter 4 claims.

For every candidate line of the four-machine case a TCSC is rated the way a planner would rate it —
up to ``capacitive_max`` of the line's reactance capacitive and ``inductive_max`` inductive
(tcsc_sim.grid.tcsc_rating) — and its command range is the text's ±0.5 p.u. where that rating allows it,
otherwise the rating's own bounds. On each placement the Chapter 4 study runs over the round-off
ensemble with the text's controllers and weights (none, LQR, NMPC, coordinated) and, as the peer every
predictive controller must beat, the package's Lyapunov damping law; plus the CCT at the three
generator terminals. The result is one claims table per line, the CCTs and the TCSC-bus voltage
range after clearing (tcsc_sim.routines.metrics.tcsc_bus_voltages).

``--study rank`` (the default for every case but four_machine) ranks the candidate branches of any
multimachine case — circuits (from, to, ckt), transformers and (unless ``--include-case-tcscs``)
branches carrying one of the case's TCSCs skipped — by the sensitivity probe and the Lyapunov
damping law's CCT gain over the contingencies (default: every generator terminal); see rank_runs
and docs/tcsc-placement.md.
"""
from __future__ import annotations

import argparse
import sys
from typing import Any, Sequence

from tcsc_control.study import chapter4
from tcsc_control.study.cli import add_study
from tcsc_control.study.engine import (Engine, EngineError, add_engine_arguments, engine_from_args,
                                       resolve)
from tcsc_sim.routines import ensemble
from tcsc_sim.grid import tcsc_rating
from tcsc_sim.case import CaseError, load_case
from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase, Tcsc, normalize_ckt
from tcsc_sim.routines.ensemble import ROUND_OFF
from tcsc_sim.events import parse_line

#: the planning rating of the study: capacitive up to 70 %, inductive (vernier) up to 20 % of X
CAPACITIVE_MAX = 0.7
INDUCTIVE_MAX = 0.2
#: the text's command range (Sec 4.10: ±0.5 p.u. around nominal)
TEXT_RANGE_PU = 0.5
CONTROLLERS = ('none', 'lqr', 'nmpc', 'coordinated', chapter4.LYAPUNOV)
CCT_CONTROLLERS = ('none', 'lqr', 'coordinated', chapter4.LYAPUNOV)


def rated_placement(case: ClassicalMultimachineCase, line: tuple,
                    capacitive_max: float = CAPACITIVE_MAX, inductive_max: float = INDUCTIVE_MAX,
                    text_range_pu: float = TEXT_RANGE_PU) -> ClassicalMultimachineCase:
    """``case`` with one TCSC on ``line``: ±``text_range_pu`` clipped to the rating's bounds.

    ``line`` is (from, to) — the only circuit between the buses — or (from, to, ckt), one circuit
    of parallel ones."""
    ckt = line[2] if len(line) > 2 else None
    ln = case.line(line[0], line[1], ckt)
    where = f'line {line[0]}-{line[1]}' + ('' if ckt is None else f':{ckt}')
    lo, hi = tcsc_rating.from_compensation(ln.r_pu, ln.x_pu, capacitive_max, inductive_max,
                                           where=where)
    u_min, u_max = max(lo, -text_range_pu), min(hi, text_range_pu)
    if ckt is None:
        return case.with_tcscs([Tcsc((ln.from_bus, ln.to_bus), u_min, u_max, 0.0,
                                     (capacitive_max, inductive_max))])
    return case.with_tcscs([Tcsc((ln.from_bus, ln.to_bus), u_min, u_max, 0.0,
                                 (capacitive_max, inductive_max), ckt=ln.ckt)])


def candidate_branches(case: ClassicalMultimachineCase, *, include_tcsc_branches: bool = False
                       ) -> list[tuple[int, int, str]]:
    """The candidate branches of ``case`` as (from, to, ckt), case order: every circuit that is
    not a transformer and (unless ``include_tcsc_branches``) does not already carry a TCSC."""
    carried = {t.circuit_key for t in case.tcscs}
    return [(ln.from_bus, ln.to_bus, normalize_ckt(ln.ckt)) for ln in case.lines
            if not ln.is_transformer and (include_tcsc_branches or ln.circuit_key not in carried)]


def placement_runs(lines: Sequence[tuple[int, int]] | None = None, members=ROUND_OFF, *,
                   case: str = 'four_machine', cct_tolerance_s: float = 1e-3,
                   capacitive_max: float = CAPACITIVE_MAX, inductive_max: float = INDUCTIVE_MAX,
                   progress=None, engine: Engine | None = None) -> dict[str, Any]:
    """Raw ensembles per line (JSON; leaves are lists aligned with the members, as merge_runs wants).

    ``engine`` runs every simulation (tcsc_control.study.engine; default serial): one batch per
    line (each task gets the placed case itself).
    """
    base = load_case(case)
    if not isinstance(base, ClassicalMultimachineCase):
        raise CaseError(f'placement needs a multimachine_classical case, got {base.name}')
    lines = [ln.key for ln in base.lines] if lines is None else [tuple(ln) for ln in lines]
    runs: dict[str, Any] = {}
    ratings: dict[str, Any] = {}
    for line in lines:
        placed = rated_placement(base, line, capacitive_max, inductive_max)
        key = f'{line[0]}-{line[1]}'
        if progress:
            progress(f'[placement] line {key}: u in [{placed.tcscs[0].u_min:.4g}, '
                     f'{placed.tcscs[0].u_max:.4g}]')
        ratings[key] = placed.tcsc_rating(0).summary()
        raw = chapter4.ensemble_runs(members, controllers=CONTROLLERS, converged=False,
                                     cct_tolerance_s=cct_tolerance_s, case=placed,
                                     cct_controllers=CCT_CONTROLLERS, engine=engine)
        runs[key] = raw['runs']
        cct_members = raw['cct_members']
    return {'study': 'placement', 'case': case, 'members': [m.name for m in members],
            'cct_members': cct_members, 'cct_tolerance_s': cct_tolerance_s,
            'rating': {'capacitive_max': capacitive_max, 'inductive_max': inductive_max,
                       'text_range_pu': TEXT_RANGE_PU},
            'kernel_path': ensemble.kernel_path(), 'ratings': ratings, 'runs': runs}


def _line_raw(raw: dict[str, Any], key: str) -> dict[str, Any]:
    return {'members': raw['members'], 'cct_members': raw.get('cct_members', []),
            'cct_tolerance_s': raw.get('cct_tolerance_s', 1e-3), 'runs': raw['runs'][key]}


def _voltage_cell(con: dict) -> str:
    lo = [v for rows in con.values() for r in rows.values()
          for v in r.get('tcsc_voltage_min_after_clearing_pu', []) if v is not None]
    hi = [v for rows in con.values() for r in rows.values()
          for v in r.get('tcsc_voltage_max_after_clearing_pu', []) if v is not None]
    if not lo:
        return '—'
    lo_b, hi_b = (min(lo), max(hi))
    flag = ' **outside**' if lo_b < 0.8 or hi_b > 1.2 else ''
    return f'{lo_b:.3f}–{hi_b:.3f}{flag}'


def ensemble_markdown(raw: dict[str, Any]) -> str:
    """The placement table: per line its rating, the Chapter 4 claims, CCTs and voltages."""
    r = raw.get('rating', {})
    lines = ['## TCSC placement on the four-machine system (Chapter 4 claims per line)', '',
             f'Rating: capacitive up to {r.get("capacitive_max", CAPACITIVE_MAX):.0%}, inductive up to '
             f'{r.get("inductive_max", INDUCTIVE_MAX):.0%} of the line reactance; command range ±'
             f'{r.get("text_range_pu", TEXT_RANGE_PU)} p.u. where the rating allows it, else the '
             f'rating\'s bounds. Ensemble: {len(raw["members"])} members '
             f'({", ".join(raw["members"])}); CCT members: {", ".join(raw.get("cct_members", []))}.',
             '', '| line | r, x (p.u.) | u_min … u_max | compensation at the bounds | '
             'TCSC-bus |V| after clearing, all runs (p.u.) |', '|---|---|---|---|---|']
    for key, s in raw['ratings'].items():
        lines.append(f'| {key} | {s["r_pu"]:g}, {s["x_pu"]:g} | {s["u_min"]:.4g} … {s["u_max"]:.4g} | '
                     f'{s["compensation_at_u_min"]:+.0%} … {s["compensation_at_u_max"]:+.0%} | '
                     f'{_voltage_cell(raw["runs"][key]["contingencies"])} |')
    claims: dict[str, list[tuple[str, str, str]]] = {
        key: chapter4.claim_rows(_line_raw(raw, key)) for key in raw['runs']}
    keys = list(claims)
    first = claims[keys[0]]
    lines += ['', '### Claims by placement', '',
              '| claim | text | ' + ' | '.join(keys) + ' |', '|---|---|' + '---|' * len(keys)]
    for i, (claim, text, _) in enumerate(first):
        lines.append(f'| {claim} | {text} | ' + ' | '.join(claims[k][i][2] for k in keys) + ' |')
    tol = raw.get('cct_tolerance_s', 1e-3)
    lines += ['', f'### CCT by placement (cycles, min–max over the CCT members; bisection {tol * 1e3:g} ms)',
              '', '| line | fault at | ' + ' | '.join(CCT_CONTROLLERS) + ' |',
              '|---|---|' + '---|' * len(CCT_CONTROLLERS)]
    for key in keys:
        for bus, row in raw['runs'][key]['cct'].items():
            cells = []
            for name in CCT_CONTROLLERS:
                v = [None if x is None else 60.0 * x for x in row[name]['cct_s']]
                s = ensemble.spread(v)
                hit = ' (≥ bracket)' if 'upper' in row[name]['bracket_hit'] else ''
                cells.append('—' if s['n'] == 0 else (f'{s["min"]:.2f}' if s['min'] == s['max']
                                                      else f'{s["min"]:.2f}–{s["max"]:.2f}') + hit)
            lines.append(f'| {key} | {bus} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


# ---------------------------------------------------------------------- ranking on any case
#: the damping law whose CCT gain measures a placement's authority
RANK_CONTROLLER = chapter4.LYAPUNOV


def contingency_table(case: ClassicalMultimachineCase, names: Sequence[str] | None = None,
                      case_name: str | None = None) -> dict[str, tuple[int, Any]]:
    """{name: (fault bus, trip or None)}: by default a bolted fault at every generator terminal
    (``genB``, no line trip); ``names`` may also give bus numbers, ``genB`` or the fault names of
    the case's real-grid table (tcsc_control.study.real_grids.FAULTS, e.g. bus29_trip28-29)."""
    buses = [int(g.bus) for g in case.generators]
    if names is None:
        return {f'gen{b}': (b, None) for b in buses}
    from tcsc_control.study import real_grids

    table = real_grids.FAULTS.get(case_name or case.name, {})
    out: dict[str, tuple[int, Any]] = {}
    for raw in names:
        name = str(raw).strip()
        if name in table:
            out[name] = table[name]
            continue
        digits = name[3:] if name.startswith('gen') else name
        try:
            bus = int(digits)
        except ValueError:
            raise ValueError(f'unknown contingency {name!r} for {case.name}: give a bus number, '
                             f'genB or one of {sorted(table) or "(no fault table)"}') from None
        if bus not in case.bus_index:
            raise ValueError(f'contingency {name!r}: bus {bus} is not in {case.name}')
        out[f'gen{bus}' if bus in buses else f'bus{bus}'] = (bus, None)
    return out


def accelerating_power_probe(placed: ClassicalMultimachineCase) -> float:
    """The sensitivity probe: the largest change of a machine's accelerating power relative to the
    centre of inertia at the equilibrium when the placed TCSC goes to its capacitive bound,
    max_i |dPe_i - M_i sum(dPe) / sum(M)| (p.u. on the system base)."""
    import numpy as np

    from tcsc_sim.grid.network import build_psp_network, initial_conditions

    net = build_psp_network(placed)
    _, delta0, _ = initial_conditions(placed)
    u0 = np.zeros(net.n_tcsc)
    u = u0.copy()
    u[0] = placed.tcscs[0].u_min
    dpe = net.electrical_power(delta0, u) - net.electrical_power(delta0, u0)
    m = np.array([g.M for g in placed.generators], dtype=float)
    return float(np.max(np.abs(dpe - m * dpe.sum() / m.sum())))


def _rank_cell(task: dict[str, Any]) -> dict[str, Any]:
    """One CCT of the ranking (an engine task: a pure function of its argument)."""
    from tcsc_control.registry import make_controller
    from tcsc_sim.routines.cct import critical_clearing_time

    name = task['controller']
    factory = None if name == 'none' else (lambda sim, _n=name: make_controller(_n, sim))
    res = critical_clearing_time(task['case'], task['fault_bus'], controller_factory=factory,
                                 trip_line=task['trip'], t_max_s=task['t_max_s'],
                                 tolerance_s=task['tolerance_s'], duration_s=task['duration_s'],
                                 member=task['member'])
    return {'cct_s': res.cct_s, 'bracket_hit': res.bracket_hit}


def branch_key(branch: Sequence) -> str:
    return f'{branch[0]}-{branch[1]}:{branch[2]}'


def rank_runs(case: str = 'kundur_two_area', branches: Sequence[tuple] | None = None,
              contingencies: Sequence[str] | None = None, *, include_tcsc_branches: bool = False,
              capacitive_max: float = CAPACITIVE_MAX, inductive_max: float = INDUCTIVE_MAX,
              text_range_pu: float | None = None, tolerance_s: float = 2e-3, t_max_s: float = 0.5, duration_s: float = 3.0,
              progress=None, engine: Engine | None = None) -> dict[str, Any]:
    """Rank candidate branches of any multimachine case by their authority (JSON).

    Per candidate (tcsc_control.study.placement.candidate_branches, or ``branches``): one rated
    TCSC (rated_placement, the case's own TCSCs replaced; its command range is the rating's unless
    ``text_range_pu`` clips it as in the four-machine study), the sensitivity probe
    (accelerating_power_probe) and, per contingency, the CCT with the Lyapunov damping law against
    the CCT without control (nominal member; the uncontrolled CCT does not depend on the placement,
    u = 0 is the case's network, so it is computed once per contingency). Score: the summed CCT
    gain over the contingencies (an unstable-at-zero CCT counts as 0), ties by the probe.
    All CCTs run through ``engine`` (default serial) as one batch.
    """
    from tcsc_sim.routines.ensemble import NOMINAL

    base = load_case(case)
    if not isinstance(base, ClassicalMultimachineCase):
        raise CaseError(f'placement needs a multimachine_classical case, got {base.name}')
    cands = (candidate_branches(base, include_tcsc_branches=include_tcsc_branches)
             if branches is None else
             list(dict.fromkeys(k for b in branches for k in base.circuit_keys(tuple(b)))))
    if not cands:
        raise ValueError(f'{base.name}: no candidate branch (transformers and TCSC branches skipped)')
    cont = contingency_table(base, contingencies, case)
    carried = {t.circuit_key for t in base.tcscs}
    placed_cases, cand_rows = [], {}
    for b in cands:
        placed = rated_placement(base, b, capacitive_max, inductive_max,
                                 float('inf') if text_range_pu is None else text_range_pu)
        key = branch_key(b)
        placed_cases.append(placed)
        ln = placed.tcsc_branch(0)
        cand_rows[key] = {'branch': [b[0], b[1], b[2]], 'r_pu': ln.r_pu, 'x_pu': ln.x_pu,
                          'u_min': placed.tcscs[0].u_min, 'u_max': placed.tcscs[0].u_max,
                          'case_tcsc': ln.circuit_key in carried,
                          'probe_pu': accelerating_power_probe(placed)}
        if progress:
            progress(f'[placement] {key}: u in [{placed.tcscs[0].u_min:.4g}, '
                     f'{placed.tcscs[0].u_max:.4g}], probe {cand_rows[key]["probe_pu"]:.4g}')

    def task(pc, name, bus, trip):
        return {'case': pc, 'fault_bus': bus, 'trip': trip, 'controller': name,
                'tolerance_s': tolerance_s, 't_max_s': t_max_s, 'duration_s': duration_s,
                'member': NOMINAL}
    tasks = [task(placed_cases[0], 'none', bus, trip) for bus, trip in cont.values()]
    tasks += [task(pc, RANK_CONTROLLER, bus, trip) for pc in placed_cases
              for bus, trip in cont.values()]
    values = iter(resolve(engine).map(_rank_cell, tasks, name='placement-rank'))
    none = {c: next(values) for c in cont}
    for key in cand_rows:
        row = cand_rows[key]
        row['cct'] = {c: next(values) for c in cont}
        gains = {}
        for c in cont:
            a, b = none[c]['cct_s'], row['cct'][c]['cct_s']
            gains[c] = (b or 0.0) - (a or 0.0)
        row['cct_gain_s'] = gains
        row['score_s'] = sum(gains.values())
    order = sorted(cand_rows, key=lambda k: (-round(cand_rows[k]['score_s'], 9),
                                             -cand_rows[k]['probe_pu']))
    return {'study': 'placement-rank', 'case': case, 'controller': RANK_CONTROLLER,
            'contingencies': {c: {'bus': bus, 'trip_line': None if trip is None else list(trip)}
                              for c, (bus, trip) in cont.items()},
            'rating': {'capacitive_max': capacitive_max, 'inductive_max': inductive_max,
                       'text_range_pu': text_range_pu},
            'tolerance_s': tolerance_s, 't_max_s': t_max_s, 'duration_s': duration_s,
            'kernel_path': ensemble.kernel_path(), 'cct_none': none, 'candidates': cand_rows,
            'ranking': order}


def _cyc(x) -> str:
    return '—' if x is None else f'{60.0 * x:.2f}'


def rank_markdown(raw: dict[str, Any]) -> str:
    """The ranking table: per candidate its rating, probe, Lyapunov-law CCT per contingency and gain."""
    r, conts = raw['rating'], list(raw['contingencies'])
    out = [f'## TCSC placement ranking on {raw["case"]}', '',
           f'Rating {r["capacitive_max"]:.0%} capacitive / {r["inductive_max"]:.0%} inductive, '
           + ('command range: the rating\'s bounds' if r.get('text_range_pu') is None else
              f'command range ±{r["text_range_pu"]} p.u. within it') + '; CCT (cycles, nominal member, '
           f'bisection {raw["tolerance_s"] * 1e3:g} ms, {raw["duration_s"]:g} s runs, bracket '
           f'{raw["t_max_s"]:g} s) without control / with the {raw["controller"]} law; '
           f'probe = max_i |dPe_i - M_i ΣdPe/ΣM| at full capacitive (p.u.). '
           f'* = a TCSC of the case.', '',
           '| rank | branch | r, x | u_min … u_max | probe | '
           + ' | '.join(f'{c} (none {_cyc(raw["cct_none"][c]["cct_s"])})' for c in conts)
           + ' | summed gain (cycles) |', '|---|---|---|---|---|' + '---|' * len(conts) + '---|']
    for i, key in enumerate(raw['ranking'], 1):
        row = raw['candidates'][key]
        cells = []
        for c in conts:
            cc = row['cct'][c]
            hit = '≥' if 'upper' in (cc.get('bracket_hit') or '') else ''
            cells.append(f'{hit}{_cyc(cc["cct_s"])}')
        out.append(f'| {i} | {key}{" *" if row["case_tcsc"] else ""} | {row["r_pu"]:g}, {row["x_pu"]:g} | '
                   f'{row["u_min"]:.4g} … {row["u_max"]:.4g} | {row["probe_pu"]:.3f} | '
                   + ' | '.join(cells) + f' | {60.0 * row["score_s"]:+.2f} |')
    return '\n'.join(out) + '\n'


def _markdown(raw: dict[str, Any]) -> str:
    return rank_markdown(raw) if raw.get('study') == 'placement-rank' else ensemble_markdown(raw)


def _ensemble(args: argparse.Namespace) -> dict[str, Any]:
    lines = None if args.lines == 'all' else [parse_line(x) for x in args.lines.split(',')]
    progress = None if args.json else (lambda s: print(s, file=sys.stderr, flush=True))
    study = args.study or ('claims' if args.case == 'four_machine' else 'rank')
    if study == 'rank':
        conts = None if args.contingencies is None else [
            x for x in args.contingencies.split(',') if x.strip()]
        with engine_from_args(args) as engine:
            return rank_runs(args.case, lines, conts, include_tcsc_branches=args.include_case_tcscs,
                             capacitive_max=args.capacitive_max, inductive_max=args.inductive_max,
                             text_range_pu=args.text_range,
                             tolerance_s=2e-3 if args.cct_tolerance is None else args.cct_tolerance,
                             t_max_s=args.t_max, duration_s=args.duration, progress=progress,
                             engine=engine)
    if args.contingencies is not None:
        raise ValueError('--contingencies is for --study rank (the claims study runs the '
                         'four-machine Chapter 4 contingencies)')
    with engine_from_args(args) as engine:
        return placement_runs(lines, case=args.case,
                              cct_tolerance_s=1e-3 if args.cct_tolerance is None else args.cct_tolerance,
                              capacitive_max=args.capacitive_max, inductive_max=args.inductive_max,
                              progress=progress, engine=engine)


def register(subparsers) -> None:
    p = add_study(subparsers, 'placement', help='Chapter 4 claims for a rated TCSC on each line',
                  doc=__doc__, ensemble=_ensemble, markdown=_markdown,
                  errors=(CaseError, ValueError, EngineError),
                  case=('four_machine', 'multimachine case (default four_machine)'),
                  json_help='print the raw ensembles as one JSON object',
                  ensemble_help='accepted for tcsc_study results (the study always runs the ensemble)')
    p.add_argument('--study', choices=('claims', 'rank'), default=None,
                   help='claims: the Chapter 4 study per line (four-machine contingencies; default '
                        'for four_machine); rank: rank the candidate branches by their authority '
                        '(sensitivity probe, Lyapunov-law CCT gain; default for other cases)')
    p.add_argument('--lines', default='all', metavar='F-T[:CKT],...',
                   help="candidate lines, e.g. 3-7,6-7 or 7-8:2 (default: all lines of the case; "
                        "rank: every non-transformer circuit without a TCSC of the case)")
    p.add_argument('--contingencies', default=None, metavar='C,...',
                   help='rank: fault buses, genB or real-grid fault names (default: every '
                        'generator terminal)')
    p.add_argument('--include-case-tcscs', action='store_true',
                   help="rank: also rank the branches that carry one of the case's TCSCs")
    p.add_argument('--text-range', type=float, default=None, metavar='PU',
                   help="rank: clip the command range to ±PU (default: the rating's bounds)")
    p.add_argument('--t-max', type=float, default=0.5, metavar='S',
                   help='rank: top of the CCT bracket in s (default 0.5)')
    p.add_argument('--duration', type=float, default=3.0, metavar='S',
                   help='rank: length of each stability run in s (default 3)')
    p.add_argument('--capacitive-max', type=float, default=CAPACITIVE_MAX,
                   help=f'rating: capacitive compensation limit, fraction of X (default {CAPACITIVE_MAX})')
    p.add_argument('--inductive-max', type=float, default=INDUCTIVE_MAX,
                   help=f'rating: inductive limit, fraction of X (default {INDUCTIVE_MAX})')
    p.add_argument('--cct-tolerance', type=float, default=None, metavar='S',
                   help='CCT bisection tolerance in s (default 1e-3; rank: 2e-3)')
    add_engine_arguments(p, default_workers_=0)
