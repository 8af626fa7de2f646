"""``tcsc_study placement``: where a physically rated TCSC reproduces the Chapter 4 claims.

For every candidate line of the four-machine case a TCSC is rated the way a planner would rate it —
up to ``capacitive_max`` of the line's reactance capacitive and ``inductive_max`` inductive
(tcsc_sim.grid.tcsc_rating) — and its command range is the text's ±0.5 p.u. where that rating allows it,
otherwise the rating's own bounds. On each placement the Chapter 4 study runs over the round-off
ensemble with the text's controllers and weights (none, LQR, NMPC, coordinated) and, as the peer every
predictive controller must beat, the package's Lyapunov damping law; plus the CCT at the three
generator terminals. The result is one claims table per line, the CCTs and the TCSC-bus voltage
range after clearing (tcsc_sim.routines.metrics.tcsc_bus_voltages).
"""
from __future__ import annotations

import argparse
import sys
from typing import Any, Sequence

from tcsc_control.study import chapter4
from tcsc_control.study.cli import add_study
from tcsc_control.study.engine import (Engine, EngineError, add_engine_arguments, engine_from_args)
from tcsc_sim.routines import ensemble
from tcsc_sim.grid import tcsc_rating
from tcsc_sim.case import CaseError, load_case
from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase, Tcsc
from tcsc_sim.routines.ensemble import ROUND_OFF
from tcsc_sim.events import parse_line

#: the planning rating of the study: capacitive up to 70 %, inductive (vernier) up to 20 % of X
CAPACITIVE_MAX = 0.7
INDUCTIVE_MAX = 0.2
#: the text's command range (Sec 4.10: ±0.5 p.u. around nominal)
TEXT_RANGE_PU = 0.5
CONTROLLERS = ('none', 'lqr', 'nmpc', 'coordinated', chapter4.LYAPUNOV)
CCT_CONTROLLERS = ('none', 'lqr', 'coordinated', chapter4.LYAPUNOV)


def rated_placement(case: ClassicalMultimachineCase, line: tuple[int, int],
                    capacitive_max: float = CAPACITIVE_MAX, inductive_max: float = INDUCTIVE_MAX,
                    text_range_pu: float = TEXT_RANGE_PU) -> ClassicalMultimachineCase:
    """``case`` with one TCSC on ``line``: ±``text_range_pu`` clipped to the rating's bounds."""
    ln = case.line(*line)
    lo, hi = tcsc_rating.from_compensation(ln.r_pu, ln.x_pu, capacitive_max, inductive_max,
                                           where=f'line {line[0]}-{line[1]}')
    u_min, u_max = max(lo, -text_range_pu), min(hi, text_range_pu)
    return case.with_tcscs([Tcsc((ln.from_bus, ln.to_bus), u_min, u_max, 0.0,
                                 (capacitive_max, inductive_max))])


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


def _ensemble(args: argparse.Namespace) -> dict[str, Any]:
    lines = None if args.lines == 'all' else [parse_line(x) for x in args.lines.split(',')]
    with engine_from_args(args) as engine:
        return placement_runs(lines, case=args.case, cct_tolerance_s=args.cct_tolerance,
                              capacitive_max=args.capacitive_max, inductive_max=args.inductive_max,
                              progress=None if args.json else
                              (lambda s: print(s, file=sys.stderr, flush=True)), engine=engine)


def register(subparsers) -> None:
    p = add_study(subparsers, 'placement', help='Chapter 4 claims for a rated TCSC on each line',
                  doc=__doc__, ensemble=_ensemble, markdown=ensemble_markdown,
                  errors=(CaseError, ValueError, EngineError),
                  case=('four_machine', 'multimachine case (default four_machine)'),
                  json_help='print the raw ensembles as one JSON object',
                  ensemble_help='accepted for tcsc_study results (the study always runs the ensemble)')
    p.add_argument('--lines', default='all', metavar='F-T,...',
                   help="candidate lines, e.g. 3-7,6-7 (default: all lines of the case)")
    p.add_argument('--capacitive-max', type=float, default=CAPACITIVE_MAX,
                   help=f'rating: capacitive compensation limit, fraction of X (default {CAPACITIVE_MAX})')
    p.add_argument('--inductive-max', type=float, default=INDUCTIVE_MAX,
                   help=f'rating: inductive limit, fraction of X (default {INDUCTIVE_MAX})')
    p.add_argument('--cct-tolerance', type=float, default=1e-3, metavar='S',
                   help='CCT bisection tolerance in s (default 1e-3)')
    add_engine_arguments(p, default_workers_=0)
