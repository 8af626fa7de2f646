"""Chapter 5 over a round-off ensemble: every study rerun under each member
(``tcsc_sim.routines.ensemble``) and each claim of Sec 5.9 judged over the members (reproduced / not
reproduced / fragile, with the spread). ``tcsc_study chapter5 --ensemble`` prints the table.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from tcsc_control.study.chapter5_four_machine import (FOUR_MACHINE_DETAILED, reproduce_sec_5_9_4)
from tcsc_control.study.chapter5_smib import (reproduce_sec_5_9_1, reproduce_sec_5_9_2,
                                              reproduce_sec_5_9_3, smib_post_fault_reference)
from tcsc_sim.routines.ensemble import (FRAGILE, ROUND_OFF, Member, kernel_path, ordering, spread,
                               transpose, verdict)

STUDIES = ('5.9.1', '5.9.2', '5.9.3', '5.9.4')

# ---------------------------------------------------------------------------------- ensemble
# The round-off ensemble (tcsc_sim.routines.ensemble): every study is rerun under each member and each claim
# of the text is judged in every member. ROUND_OFF_3 (nominal, angles +1e-9, fault +0.1 ms) is the
# documented subset the test suite uses for the two expensive studies (5.9.1 and 5.9.4).
ROUND_OFF_3: tuple[Member, ...] = tuple(m for m in ROUND_OFF
                                        if m.name in ('nominal', 'angles+1e-9', 'fault+0.1ms'))
ABOUT = 0.25            # "about X s" is read as X within +-25 %
MARGIN = 0.02           # a value must clear a threshold by 2 % (relative) for a verdict
SCAN_POINT = (1e-2, 15)  # the rho scan point where the text's "bilinear holds, linear fails" shows

SMIB_FIELDS = ('stable', 'lost_synchronism', 'duration_s', 'settling_s', 'settling_angle_s',
               'settling_current_s', 'voltage_recovery_s', 'control_energy', 'time_at_limit_s',
               'peak_angle_deg', 'ceiling_exit_s', 'final_u', 'final_speed_offset_pu',
               'trace_q_initial', 'trace_q_final', 'b1_c1_in_bounds', 'rejected_inputs')
MM_FIELDS = ('stable', 'lost_synchronism', 'duration_s', 'settling_s', 'control_energy',
             'time_at_limit_s', 'final_speed_dev_max_pu')


def _scalar(v: Any) -> Any:
    if v is None or isinstance(v, (bool, np.bool_)):
        return None if v is None else bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    v = float(v)
    return v if math.isfinite(v) else None


def _pick(m: dict, fields: Sequence[str]) -> dict[str, Any]:
    return {f: _scalar(m.get(f)) for f in fields}


def _mm_record(m: dict) -> dict[str, Any]:
    out = _pick(m, MM_FIELDS)
    per = m.get('settling_per_machine_s') or [None, None, None]
    for i, v in enumerate(per):
        out[f'settling_gen{i + 2}_s'] = _scalar(v)
    out['peak_rel_angle_max_deg'] = _scalar(max(m['peak_rel_angle_deg']))
    return out


def member_record(member: Member, studies: Sequence[str] = STUDIES, light: bool = False,
                  ref: dict | None = None, four_case: str = FOUR_MACHINE_DETAILED) -> dict:
    """One member's scalars for the claims table: ``{study: {case: {field: value}}}``.

    ``light`` (the test suite): 5.9.1 without the rho-scan point, 5.9.4 with the generator-4 fault
    and the 4th-order models only. ``ref``: the SMIB post-fault reference to use (None: computed
    under ``member``)."""
    rec: dict[str, Any] = {}
    if ref is None and any(k in studies for k in ('5.9.1', '5.9.2', '5.9.3')):
        ref = smib_post_fault_reference(member=member)
    if '5.9.1' in studies:
        res = reproduce_sec_5_9_1(member=member, ref=ref, scan=not light, scan_rho=(SCAN_POINT[0],),
                        scan_cycles=(SCAN_POINT[1],))
        r = {k: _pick(v, SMIB_FIELDS) for k, v in res['cases'].items()}
        for k, v in res['bilinear_c2_only_cases'].items():
            r[f'c2only_{k}'] = _pick(v, SMIB_FIELDS)
        mod = res['models']
        r['models'] = {'linear_pole_abs_max': max(abs(complex(*p)) for p in mod['linear']['poles']),
                       'linear_b1': mod['linear']['theta'][2],
                       'linear_rms_rad': mod['linear']['rms_rad'],
                       'bilinear_rms_rad': mod['bilinear']['rms_rad'],
                       'identification_runs': mod['identification_runs']}
        if not light:
            rho, cyc = SCAN_POINT
            for name in ('linear', 'bilinear'):
                state = res['rho_scan'][f'{name}@{rho:g}'][str(cyc)]
                r[f'scan_{name}'] = {'lost': state == 'lost', 'stable': state == 'stable'}
        rec['5.9.1'] = r
    for key, fn in (('5.9.2', reproduce_sec_5_9_2), ('5.9.3', reproduce_sec_5_9_3)):
        if key in studies:
            res = fn(ref=ref, member=member)
            rec[key] = {k: _pick(v, SMIB_FIELDS) for k, v in res['cases'].items()}
    if '5.9.4' in studies:
        res = reproduce_sec_5_9_4(member=member, case=four_case,
                        **({'buses': (4,), 'lower_orders': ()} if light else {}))
        rec['5.9.4'] = {k: _mm_record(v) for k, v in res['cases'].items()}
    return rec


def ensemble_runs(members: Sequence[Member] = ROUND_OFF, studies: Sequence[str] = STUDIES,
                  light: bool = False, four_case: str = FOUR_MACHINE_DETAILED) -> dict:
    """Every study under every member: ``{'members', 'kernel_path', 'runs'}``, JSON-able, with the
    leaves of ``runs`` lists aligned with ``members`` (``tcsc_sim.routines.ensemble.merge_runs`` joins the
    results of processes on different numpy kernel paths).

    ``light`` (the test suite; see ``member_record``) also computes the SMIB post-fault reference
    (a 40 s plain line trip, no fault: the fault members leave it unchanged, the angle members move
    it by ~1e-10) once, under the nominal member, instead of once per member."""
    studies = [k for k in STUDIES if k in studies]
    ref = (smib_post_fault_reference() if light and any(k in studies for k in ('5.9.1', '5.9.2', '5.9.3'))
           else None)
    records = [member_record(m, studies, light, ref=ref, four_case=four_case) for m in members]
    return {'members': [m.name for m in members], 'kernel_path': kernel_path(),
            'four_machine_case': four_case, 'runs': transpose(records)}


# ----- claims
def _leaf(runs: dict, path: str) -> list | None:
    node: Any = runs
    for p in path.split('/'):
        if not isinstance(node, dict) or p not in node:
            return None
        node = node[p]
    return node


def _bound_state(v: float | None, lo: float | None, hi: float | None,
                 abs_margin: float | None = None) -> str:
    """'in' (clearly inside [lo, hi]), 'out' (clearly outside, or None: never settled) or '?'.
    The margin is ``abs_margin`` if given, else MARGIN times the bound."""
    if v is None:
        return 'out'
    m_lo = (abs_margin if abs_margin is not None else MARGIN * abs(lo)) if lo is not None else 0.0
    m_hi = (abs_margin if abs_margin is not None else MARGIN * abs(hi)) if hi is not None else 0.0
    if (lo is None or v >= lo + m_lo) and (hi is None or v <= hi - m_hi):
        return 'in'
    if (lo is not None and v < lo - m_lo) or (hi is not None and v > hi + m_hi):
        return 'out'
    return '?'


def within(values: Sequence[float | None], lo: float | None = None, hi: float | None = None,
           abs_margin: float | None = None) -> bool | str:
    """Verdict of "lo <= value <= hi" over an ensemble, with a margin (MARGIN relative to the
    bound, or ``abs_margin`` where a bound is 0 or a relative margin means nothing): True if every
    member is clearly inside, False if every member is clearly outside (None = not settled counts
    as outside), else 'fragile'."""
    return _combine([_bound_state(v, lo, hi, abs_margin) for v in values])


def _combine(states: Sequence[str]) -> bool | str:
    if states and all(s == 'in' for s in states):
        return True
    if states and all(s == 'out' for s in states):
        return False
    return FRAGILE


def _order(lower: Sequence[float | None], upper: Sequence[float | None], margin: float) -> bool | str:
    """``tcsc_sim.routines.ensemble.ordering`` with None (never settled / never happened) read as +inf;
    when neither side ever settles the ordering holds in no member (False)."""
    def inf(vs):
        return [math.inf if v is None else v for v in vs]
    lo, up = inf(lower), inf(upper)
    if all(math.isinf(v) for v in lo + up):
        return False
    return ordering(lo, up, margin)


def _all_of(*verdicts: bool | str) -> bool | str:
    """Conjunction of sub-claim verdicts: True if all True, False if any False, else fragile."""
    if any(v is False for v in verdicts):
        return False
    return True if all(v is True for v in verdicts) else FRAGILE


def _fmt_spread(values: Sequence | None, fmt: str = '.3g', unit: str = '') -> str:
    if values is None:
        return '–'
    if all(isinstance(v, bool) for v in values if v is not None) and values:
        return f'{sum(bool(v) for v in values)}/{len(values)} true'
    s = spread(values)
    miss = len(values) - s['n']
    tail = f' ({miss} of {len(values)} none)' if miss else ''
    if s['n'] == 0:
        return f'none{tail}'
    u = f' {unit}' if unit else ''
    if s['min'] == s['max']:
        return f'{s["min"]:{fmt}}{u} (all {s["n"]}){tail}'
    return f'{s["min"]:{fmt}} / {s["median"]:{fmt}} / {s["max"]:{fmt}}{u}{tail}'


def _abs(values: Sequence) -> list:
    return [None if v is None else abs(v) for v in values]


def _rel_diff(a: Sequence, b: Sequence) -> list[float | None]:
    return [None if x is None or y is None else abs(x - y) / max(abs(y), 1e-300) for x, y in zip(a, b)]


def ensemble_claims(raw: dict) -> list[dict[str, Any]]:
    """One row per claim of the text (and per reading the tests make): ``id``, ``section``, ``claim``
    (what the text says), ``reading`` (how it is judged here), ``verdict`` (True / False /
    'fragile'), ``spread`` (of the number it rests on). Claims whose data are not in ``raw`` are
    left out (a partial ensemble, e.g. the test suite's)."""
    R = raw['runs']
    rows: list[dict[str, Any]] = []

    def add(cid, section, claim, reading, need, judge, number):
        if any(_leaf(R, p) is None for p in need):
            return
        L = {p: _leaf(R, p) for p in need}
        rows.append({'id': cid, 'section': section, 'claim': claim, 'reading': reading,
                     'verdict': judge(L), 'spread': number(L)})

    V = verdict
    def about(x):
        return (x * (1 - ABOUT), x * (1 + ABOUT))
    # 5.9.1 --------------------------------------------------------------------------------------
    s1 = '5.9.1 (5.75)–(5.76), (5.37)'
    add('591.none', f'{s1}, Figs 5.2/5.4', 'no control, 7- and 8-cycle fault + line removal: unstable',
        'loses synchronism at 7 and 8 cycles', ['5.9.1/none_7c/lost_synchronism', '5.9.1/none_8c/lost_synchronism',
                                                '5.9.1/none_8c/duration_s'],
        lambda L: V(a and b for a, b in zip(L['5.9.1/none_7c/lost_synchronism'],
                                            L['5.9.1/none_8c/lost_synchronism'])),
        lambda L: 'loss at t = ' + _fmt_spread(L['5.9.1/none_8c/duration_s'], unit='s') + ' (8 c)')
    for cyc, model, fig, text in ((7, 'linear', '5.2', 'linear model, 7 cycles: good'),
                                  (7, 'bilinear', '5.3', 'bilinear model, 7 cycles: good'),
                                  (8, 'bilinear', '5.5', 'bilinear model, 8 cycles: damps excellently')):
        k = f'5.9.1/{model}_{cyc}c'
        add(f'591.{model}{cyc}', f'{s1}, Fig {fig}', text, 'stable (settled in the 6 s run)',
            [f'{k}/stable', f'{k}/settling_s'], lambda L, k=k: V(L[f'{k}/stable']),
            lambda L, k=k: 'settling ' + _fmt_spread(L[f'{k}/settling_s'], unit='s'))
    add('591.linear8', f'{s1}, Fig 5.4', 'linear model, 8 cycles: fails',
        'not stable', ['5.9.1/linear_8c/stable', '5.9.1/linear_8c/settling_s'],
        lambda L: V(not v for v in L['5.9.1/linear_8c/stable']),
        lambda L: 'settling ' + _fmt_spread(L['5.9.1/linear_8c/settling_s'], unit='s'))
    add('591.ceiling', f'{s1}, Fig 5.4', 'linear model takes the capacitor off its ceiling too early',
        'at 8 cycles the linear model leaves u_max earlier than the bilinear one (10 % margin)',
        ['5.9.1/linear_8c/ceiling_exit_s', '5.9.1/bilinear_8c/ceiling_exit_s'],
        lambda L: _order(L['5.9.1/linear_8c/ceiling_exit_s'], L['5.9.1/bilinear_8c/ceiling_exit_s'], 0.10),
        lambda L: ('linear ' + _fmt_spread(L['5.9.1/linear_8c/ceiling_exit_s'], unit='s') + '; bilinear '
                   + _fmt_spread(L['5.9.1/bilinear_8c/ceiling_exit_s'], unit='s')))
    for cyc in (7, 8):
        lp, bp = f'5.9.1/linear_{cyc}c/peak_angle_deg', f'5.9.1/bilinear_{cyc}c/peak_angle_deg'
        add(f'591.peak{cyc}', f'{s1}, Figs 5.2–5.5', f'bilinear better than linear ({cyc} cycles)',
            'test reading: bilinear first-swing peak δ lower than linear (0.5 % margin)', [lp, bp],
            lambda L, lp=lp, bp=bp: _order(L[bp], L[lp], 0.005),
            lambda L, lp=lp, bp=bp: ('bilinear ' + _fmt_spread(L[bp], '.4g', '°') + '; linear '
                                     + _fmt_spread(L[lp], '.4g', '°')))
    add('591.scan', f'{s1}, Fig 5.4 (docs: ρ1 scan)', 'bilinear holds where linear fails',
        f'ρ1 = {SCAN_POINT[0]:g}, {SCAN_POINT[1]}-cycle fault: linear loses synchronism, bilinear does not',
        ['5.9.1/scan_linear/lost', '5.9.1/scan_bilinear/lost', '5.9.1/scan_bilinear/stable'],
        lambda L: V(a and not b for a, b in zip(L['5.9.1/scan_linear/lost'], L['5.9.1/scan_bilinear/lost'])),
        lambda L: 'bilinear settled: ' + _fmt_spread(L['5.9.1/scan_bilinear/stable']))
    add('591.ident_stable', '5.9.1, (5.8) batch LS', 'an identified model (printed (5.75) is unusable)',
        'identified linear model stable: max |pole| < 1', ['5.9.1/models/linear_pole_abs_max'],
        lambda L: within(L['5.9.1/models/linear_pole_abs_max'], hi=1.0, abs_margin=1e-3),
        lambda L: 'max |pole| ' + _fmt_spread(L['5.9.1/models/linear_pole_abs_max'], '.5f'))
    add('591.ident_sign', '5.9.1, (5.8)', 'more compensation, smaller angle',
        'identified b1 < 0', ['5.9.1/models/linear_b1'],
        lambda L: within(L['5.9.1/models/linear_b1'], hi=0.0, abs_margin=1e-4),
        lambda L: 'b1 ' + _fmt_spread(L['5.9.1/models/linear_b1'], '.5g'))
    add('591.ident_fit', '5.9.1, (5.2)', 'bilinear terms model the plant better',
        'bilinear fit rms below linear (2 % margin)',
        ['5.9.1/models/bilinear_rms_rad', '5.9.1/models/linear_rms_rad'],
        lambda L: _order(L['5.9.1/models/bilinear_rms_rad'], L['5.9.1/models/linear_rms_rad'], 0.02),
        lambda L: ('bilinear ' + _fmt_spread(L['5.9.1/models/bilinear_rms_rad'], '.4g', 'rad') + '; linear '
                   + _fmt_spread(L['5.9.1/models/linear_rms_rad'], '.4g', 'rad')))
    # 5.9.2 --------------------------------------------------------------------------------------
    s2 = '5.9.2, N = 2 GPC (5.57), lead-lag (5.77)'
    add('592.none', s2, 'no control, 7-cycle fault: unstable', 'loses synchronism',
        ['5.9.2/none/lost_synchronism', '5.9.2/none/duration_s'], lambda L: V(L['5.9.2/none/lost_synchronism']),
        lambda L: 'loss at t = ' + _fmt_spread(L['5.9.2/none/duration_s'], unit='s'))
    add('592.published', f'{s2}, Figs 5.6–5.7', 'published settings: stable',
        'stc_published stable', ['5.9.2/stc_published/stable', '5.9.2/stc_published/duration_s'],
        lambda L: V(L['5.9.2/stc_published/stable']),
        lambda L: 'run ends (loss) at ' + _fmt_spread(L['5.9.2/stc_published/duration_s'], unit='s'))
    add('592.retuned', s2, 'stable (retuned bounds b1 ≤ 0.5, c1 ≤ −1, ζ = 2)', 'stc stable',
        ['5.9.2/stc/stable', '5.9.2/stc/settling_s'], lambda L: V(L['5.9.2/stc/stable']),
        lambda L: 'speed settling ' + _fmt_spread(L['5.9.2/stc/settling_s'], unit='s'))
    lo, hi = about(2.0)
    add('592.current2s', s2, 'current damped within about 2 s',
        f'current inside ±2 % of post-fault by {hi:g} s (about = +25 %)', ['5.9.2/stc/settling_current_s'],
        lambda L: within(L['5.9.2/stc/settling_current_s'], hi=hi),
        lambda L: 'current settling ' + _fmt_spread(L['5.9.2/stc/settling_current_s'], unit='s'))
    add('592.offset', s2, 'small TCSC offset (biased model)', '1e-3 < |final u| < 0.1 p.u. (TCSC range 2.33)',
        ['5.9.2/stc/final_u'], lambda L: within(_abs(L['5.9.2/stc/final_u']), lo=1e-3, hi=0.1),
        lambda L: 'final u ' + _fmt_spread(L['5.9.2/stc/final_u'], '.3g'))
    add('592.traceq', s2, 'trace Q falls from 12 to below 4', 'trace Q = 12 at start and < 4 at 10 s',
        ['5.9.2/stc/trace_q_initial', '5.9.2/stc/trace_q_final'],
        lambda L: _all_of(within(L['5.9.2/stc/trace_q_initial'], lo=12.0 - 1e-9, hi=12.0 + 1e-9, abs_margin=0.0),
                          within(L['5.9.2/stc/trace_q_final'], hi=4.0)),
        lambda L: 'final trace ' + _fmt_spread(L['5.9.2/stc/trace_q_final']))
    add('592.bounds', s2, 'b1 and c1 stay in their bounds',
        'b1, c1 inside [0.1, 2] × [−3, −0.1] at every step',
        ['5.9.2/stc/b1_c1_in_bounds'], lambda L: V(L['5.9.2/stc/b1_c1_in_bounds']),
        lambda L: _fmt_spread(L['5.9.2/stc/b1_c1_in_bounds']))
    # 5.9.3 --------------------------------------------------------------------------------------
    s3 = '5.9.3, N = 2 GPC (5.57)'
    add('593.none', s3, 'no control, 7-cycle fault: unstable', 'loses synchronism',
        ['5.9.3/none/lost_synchronism', '5.9.3/none/duration_s'], lambda L: V(L['5.9.3/none/lost_synchronism']),
        lambda L: 'loss at t = ' + _fmt_spread(L['5.9.3/none/duration_s'], unit='s'))
    add('593.stable', f'{s3}, Figs 5.8–5.9', 'published settings: stable', 'stc stable',
        ['5.9.3/stc/stable', '5.9.3/stc/settling_s'], lambda L: V(L['5.9.3/stc/stable']),
        lambda L: 'settling ' + _fmt_spread(L['5.9.3/stc/settling_s'], unit='s'))
    add('593.speed2s', s3, 'speed damped within about 2 s', f'speed inside ±1e-3 p.u. by {hi:g} s (+25 %)',
        ['5.9.3/stc/settling_s'], lambda L: within(L['5.9.3/stc/settling_s'], hi=hi),
        lambda L: 'settling ' + _fmt_spread(L['5.9.3/stc/settling_s'], unit='s'))
    add('593.below', s3, 'speed settles slightly below synchronous',
        'mean speed offset of the last second < 0 (margin 1e-6 p.u.)', ['5.9.3/stc/final_speed_offset_pu'],
        lambda L: within(L['5.9.3/stc/final_speed_offset_pu'], hi=0.0, abs_margin=1e-6),
        lambda L: 'offset ' + _fmt_spread(L['5.9.3/stc/final_speed_offset_pu'], '.2g', 'p.u.'))
    add('593.near_sync', s3, 'speed settles slightly below synchronous ("slightly")',
        'test reading: |mean speed offset of the last second| < 1e-4 p.u.', ['5.9.3/stc/final_speed_offset_pu'],
        lambda L: within(_abs(L['5.9.3/stc/final_speed_offset_pu']), hi=1e-4),
        lambda L: '|offset| ' + _fmt_spread(_abs(L['5.9.3/stc/final_speed_offset_pu']), '.2g', 'p.u.'))
    add('593.delayed', s3, 'still stable with 1-sample measurement + 1-sample computation delay',
        'stc_delayed stable', ['5.9.3/stc_delayed/stable', '5.9.3/stc_delayed/settling_s'],
        lambda L: V(L['5.9.3/stc_delayed/stable']),
        lambda L: 'settling ' + _fmt_spread(L['5.9.3/stc_delayed/settling_s'], unit='s'))
    add('593.delayed_worse', s3, 'with the delays: slightly worse',
        'settling with delays longer than without (5 % margin)',
        ['5.9.3/stc/settling_s', '5.9.3/stc_delayed/settling_s'],
        lambda L: _order(L['5.9.3/stc/settling_s'], L['5.9.3/stc_delayed/settling_s'], 0.05),
        lambda L: ('delayed ' + _fmt_spread(L['5.9.3/stc_delayed/settling_s'], unit='s') + '; undelayed '
                   + _fmt_spread(L['5.9.3/stc/settling_s'], unit='s')))
    add('593.solvers', f'{s3}; Remark 5.2, Alg 5.2, App E', 'the N = 2 solvers reach the same optimum',
        'Algorithm 5.2 (CDFP) and Appendix E Newton: control energy equal to the global solve to 1e-4 '
        '(each member)',
        ['5.9.3/stc/control_energy', '5.9.3/stc_ngpc/control_energy', '5.9.3/stc_newton/control_energy'],
        lambda L: V(max(a or 0, b or 0) < 1e-4 and None not in (a, b) for a, b in
                    zip(_rel_diff(L['5.9.3/stc_ngpc/control_energy'], L['5.9.3/stc/control_energy']),
                        _rel_diff(L['5.9.3/stc_newton/control_energy'], L['5.9.3/stc/control_energy']))),
        lambda L: 'max rel. energy difference ' + _fmt_spread(
            [max(a, b) for a, b in
             zip(_rel_diff(L['5.9.3/stc_ngpc/control_energy'], L['5.9.3/stc/control_energy']),
                 _rel_diff(L['5.9.3/stc_newton/control_energy'], L['5.9.3/stc/control_energy']))],
            '.2g'))
    # 5.9.4 --------------------------------------------------------------------------------------
    s4 = '5.9.4, one-step (5.37), 4th-order models'
    add('594.none', f'{s4}, Figs 5.10–5.11', 'no control, 2-cycle fault at gen 4: unstable in all machines',
        'loses synchronism', ['5.9.4/none/lost_synchronism', '5.9.4/none/duration_s'],
        lambda L: V(L['5.9.4/none/lost_synchronism']),
        lambda L: 'loss at t = ' + _fmt_spread(L['5.9.4/none/duration_s'], unit='s'))
    add('594.stable', f'{s4}, Figs 5.10–5.11', 'stable', 'stc stable (decaying, in synchronism)',
        ['5.9.4/stc/stable', '5.9.4/stc/settling_s'], lambda L: V(L['5.9.4/stc/stable']),
        lambda L: 'settling (all machines) ' + _fmt_spread(L['5.9.4/stc/settling_s'], unit='s'))
    lo, hi = about(10.0)
    add('594.gen2', s4, 'gen 2 settles in about 10 s', f'gen 2 speed deviation settles within [{lo:g}, {hi:g}] s',
        ['5.9.4/stc/settling_gen2_s'], lambda L: within(L['5.9.4/stc/settling_gen2_s'], lo=lo, hi=hi),
        lambda L: 'gen 2 ' + _fmt_spread(L['5.9.4/stc/settling_gen2_s'], unit='s'))
    add('594.gen34', s4, 'gens 3 and 4 settle in about 10 s', f'gens 3 and 4 settle within [{lo:g}, {hi:g}] s',
        ['5.9.4/stc/settling_gen3_s', '5.9.4/stc/settling_gen4_s'],
        lambda L: _combine(['in' if a == b == 'in' else ('out' if 'out' in (a, b) else '?')
                            for a, b in zip(*[[_bound_state(v, lo, hi) for v in L[f'5.9.4/stc/settling_gen{g}_s']]
                                              for g in (3, 4)])]),
        lambda L: ('gen 3 ' + _fmt_spread(L['5.9.4/stc/settling_gen3_s'], unit='s') + '; gen 4 '
                   + _fmt_spread(L['5.9.4/stc/settling_gen4_s'], unit='s')))
    add('594.order2', s4, 'orders 2 and 3 stabilize', '2nd-order models: stable (order 3 not run)',
        ['5.9.4/stc_order2/stable', '5.9.4/stc_order2/settling_s'], lambda L: V(L['5.9.4/stc_order2/stable']),
        lambda L: 'settling ' + _fmt_spread(L['5.9.4/stc_order2/settling_s'], unit='s'))
    add('594.order2_poor', s4, '… but damp poorly',
        '2nd-order settling (all machines) longer than 4th-order (5 % margin)',
        ['5.9.4/stc/settling_s', '5.9.4/stc_order2/settling_s'],
        lambda L: _order(L['5.9.4/stc/settling_s'], L['5.9.4/stc_order2/settling_s'], 0.05),
        lambda L: ('order 2 ' + _fmt_spread(L['5.9.4/stc_order2/settling_s'], unit='s') + '; order 4 '
                   + _fmt_spread(L['5.9.4/stc/settling_s'], unit='s')))
    add('594.gen2fault', f'{s4}, captions of Figs 5.10–5.11', 'fault at gen 2: stable (uncontrolled unstable)',
        'none_gen2 loses synchronism, stc_gen2 stable',
        ['5.9.4/none_gen2/lost_synchronism', '5.9.4/stc_gen2/stable', '5.9.4/stc_gen2/settling_s'],
        lambda L: V(a and b for a, b in zip(L['5.9.4/none_gen2/lost_synchronism'], L['5.9.4/stc_gen2/stable'])),
        lambda L: 'settling ' + _fmt_spread(L['5.9.4/stc_gen2/settling_s'], unit='s'))
    return rows


VERDICT_WORDS = {True: 'reproduced', False: 'not reproduced', FRAGILE: 'fragile'}


def ensemble_markdown(raw: dict) -> str:
    """The claims table of the round-off ensemble ``raw`` (``ensemble_runs`` or ``merge_runs`` of
    several), one row per claim, as a markdown section."""
    members = raw['members']
    paths = raw.get('kernel_paths') or [raw.get('kernel_path')]
    desc = '; '.join(f"numpy {p.get('numpy')} level {p.get('level')}"
                     + (f" (NPY_DISABLE_CPU_FEATURES={p['disabled']})" if p.get('disabled') else '')
                     for p in paths if p)
    rows = ensemble_claims(raw)
    lines = [f'## Chapter 5 round-off ensemble: {len(members)} members', '',
             f'Members: {", ".join(members)}. Kernel paths: {desc or "?"}. '
             f'Four-machine plant (5.9.4): {raw.get("four_machine_case", FOUR_MACHINE_DETAILED)}.', '',
             f'A verdict holds only if every member agrees, with a margin ({MARGIN:.0%} of a threshold '
             f'unless stated); "about X s" is read as X ± {ABOUT:.0%}. Spreads are min / median / max.', '',
             '| claim (dissertation) | the text says | read here as | verdict | spread |',
             '|---|---|---|---|---|']
    def cell(x):
        return str(x).replace('|', '\\|')
    for r in rows:
        lines.append(f"| {cell(r['section'])} | {cell(r['claim'])} | {cell(r['reading'])} "
                     f"| {VERDICT_WORDS[r['verdict']]} | {cell(r['spread'])} |")
    fragile = [r for r in rows if r['verdict'] == FRAGILE]
    listed = '; '.join(f"{r['id']} ({r['spread']})" for r in fragile) if fragile else 'none'
    lines += ['', f'Fragile: {listed}.']
    return '\n'.join(lines)
