"""``tcsc_study chapter3``: Chapter 3 studies — GPC vs DFL vs LQR on the classical SMIB (Sec 3.7).

Studies (Sec 3.7), each with no control, GPC (N = 2, ρ1 = 100, ρ2 = 0, unconstrained then
clipped), DFL and LQR (Q = diag(1, 1), R = 1), and each with the plant integrated accurately
(RK4, 1 ms sub-steps: the reference) and by forward Euler at the 0.01 s sample (the text does not
say how its plant was integrated); as an extra, also by semi-implicit Euler at 0.01 s, the scheme
whose difference equation has the structure of the design model (3.23):

* 3.7.1: D = 0.5, exact models, 10-cycle fault (E = 0);
* 3.7.2: the controllers use Be' = 0.8 Be, 10-cycle fault;
* 3.7.3: plant D = -1.91, controllers D' = 1.1 D, 9-cycle fault;
* 3.7.4: plant V(t) = V0 + 0.125 cos(3.77 t) (from t = 0, the fault start; sign [A]: +), controllers
  V0, 9-cycle fault;
* prime_mover: plant Tm(t) = Tm0 + 0.05 cos(4.54 t), controllers Tm0, 9-cycle fault (the text
  gives no fault duration for it; 9 cycles as in 3.7.4, which it is said to resemble).

The fault starts at t = 0 from the equilibrium; every controller acts during the fault too (its
command has no effect while E = 0). Metrics use tcsc_sim.routines.metrics. Definitions (documented choice):
``stable``: no loss of synchronism (|δe + δ| > π) and the peak-to-peak angle swing over the last
2 s is not larger than over the 2 s before (×1.05 + 0.01°); ``peak_deg``: max |δ| (deviation from
δe) over the run (the first swing for a stable run); ``settling_s``: time after which δ stays within
±1° / ±0.1° of its final value (mean over the last 1 s), null when unstable or not settled;
``residual_pp_deg``: peak-to-peak δ over the last 2 s (the persistent-disturbance residue);
``final_offset_deg`` / ``final_offset_u``: means over the last 1 s of δ (deg) and u (p.u.).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tcsc_control.smib.dfl import SmibDFL
from tcsc_control.smib.gpc import SmibGPC
from tcsc_control.smib.lqr import SmibLQR
from tcsc_control.smib.model import SmibDesignModel
from tcsc_sim.routines import metrics
from tcsc_sim.routines.ensemble import (FRAGILE, NOMINAL, ROUND_OFF, Member, kernel_path, ordering, spread,
                               transpose, verdict)
from tcsc_control.study import contingencies
from tcsc_control.study.cli import add_study, print_result
from tcsc_sim.events import MechanicalPowerModulation, ParameterOverride, VoltageModulation
from tcsc_sim.simulator import Trajectory, run_closed_loop
from tcsc_sim.plants.classical_smib import ClassicalSmibCase, load_chapter3_case

H_S = 0.01
DURATION_S = 10.0
CONTROLLER_NAMES = ('none', 'gpc', 'dfl', 'lqr')
INTEGRATORS = ('accurate', 'euler', 'euler_semi')
INTEGRATION_LABEL = {'accurate': 'RK4, 1 ms sub-steps', 'euler': 'forward Euler, 10 ms',
                     'euler_semi': 'semi-implicit Euler, 10 ms'}

GPC_VARIANTS = {
    'N2_box': {'horizon': 2, 'constrained': True},
    'N4_box': {'horizon': 4, 'constrained': True},
    'N10_box': {'horizon': 10, 'constrained': True},
}

PUBLISHED = {
    'coefficients': {'a1': 1.99846, 'a2': -0.99846, 'b1': -0.00382, 'c1': -0.01147, 'd': 0.00293},
    'lqr_K': [0.758679, 48.8674], 'lqr_eigenvalues': [-5.7785, 7.613],
    'dfl_K': [1.0, 49.5126], 'dfl_eigenvalues_printed': [-7.76173, 7.6142],
}


@dataclass(frozen=True)
class Study:
    """One Sec 3.7 case: plant scenario events and the controllers' model overrides."""

    key: str
    title: str
    contingency: str            # tcsc_control.study.contingencies name (the fault)
    plant_events: tuple = ()
    model_overrides: dict = field(default_factory=dict)


def studies(case: ClassicalSmibCase) -> dict[str, Study]:
    d373 = -1.91
    return {
        '3.7.1': Study('3.7.1', 'Bounded control, D = 0.5, 10-cycle fault', 'smib_classical_10c'),
        '3.7.2': Study('3.7.2', "Controllers' Be 20 % low (B' = 0.8 Be), 10-cycle fault",
                       'smib_classical_10c',
                       model_overrides={'Be': 0.8 * case.Be}),
        '3.7.3': Study('3.7.3', 'Plant D = -1.91, controllers D\' = 1.1 D, 9-cycle fault',
                       'smib_classical_9c',
                       plant_events=(ParameterOverride('D', d373),),
                       model_overrides={'D': 1.1 * d373}),
        '3.7.4': Study('3.7.4', 'V(t) = V0 + 0.125 cos(3.77 t), controllers V0, 9-cycle fault',
                       'smib_classical_9c',
                       plant_events=(VoltageModulation(0.125, 3.77),)),
        'prime_mover': Study('prime_mover', 'Tm(t) = Tm0 + 0.05 cos(4.54 t), controllers Tm0, '
                             '9-cycle fault', 'smib_classical_9c',
                             plant_events=(MechanicalPowerModulation(0.05, 4.54),)),
    }


def make_controller(name: str, model: SmibDesignModel, **gpc_options: Any):
    if name == 'none':
        return None
    if name == 'gpc':
        return SmibGPC(model, **({'horizon': 2, 'rho1': 100.0, 'rho2': 0.0} | gpc_options))
    if name == 'dfl':
        return SmibDFL(model)
    if name == 'lqr':
        return SmibLQR(model)
    raise ValueError(f'unknown controller {name!r}; allowed: {CONTROLLER_NAMES}')


def simulate(case: ClassicalSmibCase, study: Study, controller_name: str, integrator: str,
             duration_s: float = DURATION_S, h_s: float = H_S, *, member: Member = NOMINAL,
             **gpc_options: Any) -> Trajectory:
    """One Sec 3.7 run: ``run_closed_loop`` (u_k = controller(sample_k)), stopped at loss of
    synchronism.

    Parameters
    ----------
    case : ClassicalSmibCase
        The classical SMIB (Sec 3.7, Appendix A data).
    study : Study
        The Sec 3.7 case: fault, plant events, the controllers' model overrides.
    controller_name : str
        One of ``CONTROLLER_NAMES``.
    integrator : str
        Plant integration, one of ``INTEGRATORS``.
    member : Member
        Perturbs the run (tcsc_sim.routines.ensemble): the fault lasts ``member.fault_offset_s`` longer and
        the initial rotor angle is offset by ``member.angle_offset_rad``.
    **gpc_options
        Overrides of the GPC settings (``horizon``, ``constrained`` ...).

    Returns
    -------
    Trajectory
        ``extra['delta_dev_rad']`` is δ − δe, ``extra['omega_dev_pu']`` the speed deviation,
        ``u_pu[:, 0]`` the command; ``diagnostics`` carry the GPC's ``solve_ms``.
    """
    scenario = member.scenario(contingencies.get(study.contingency).scenario(
        duration_s, *study.plant_events, name=study.key))
    if integrator not in INTEGRATORS:
        raise ValueError(f'unknown plant integration {integrator!r}; allowed: {INTEGRATORS}')
    sim = case.make_simulator(scenario, h_s=h_s,
                              integrator='rk4' if integrator == 'accurate' else integrator)
    member.apply(sim)
    model = SmibDesignModel.from_case(case, h_s=h_s, **study.model_overrides)
    ctl = make_controller(controller_name, model, **gpc_options)
    return run_closed_loop(sim, ctl, duration_s, stop_on_loss=True)


def solve_times_ms(traj: Trajectory) -> list[float]:
    """The controller's per-sample solve times (ms) of a run (the GPC reports them)."""
    return [d['solve_ms'] for d in traj.diagnostics if 'solve_ms' in d]


def run_metrics(run: Trajectory, case: ClassicalSmibCase, h_s: float = H_S) -> dict[str, Any]:
    """The metrics table row for one run (definitions in the module docstring)."""
    deg = np.degrees(run.extra['delta_dev_rad'])
    u_pu = run.u_pu[:, 0]
    t = run.t_s
    lost = run.lost_synchronism_at_s is not None
    stable = not lost
    if stable and t[-1] >= 4.0:
        last = deg[t > t[-1] - 2.0]
        prev = deg[(t > t[-1] - 4.0) & (t <= t[-1] - 2.0)]
        stable = bool(np.ptp(last) <= 1.05 * np.ptp(prev) + 0.01)
    tail = t > t[-1] - 1.0
    final_deg = float(np.mean(deg[tail]))
    settling: dict[str, float | None] = {'1deg': None, '0.1deg': None}
    if stable:
        for key, band in (('1deg', 1.0), ('0.1deg', 0.1)):
            settling[key] = metrics.settling_time(t, deg, final_deg, band)
    u_cmd = u_pu[:-1]
    return {
        'stable': stable,
        'lost_synchronism_at_s': run.lost_synchronism_at_s,
        'peak_deg': float(metrics.peak_deviation(t, deg, 0.0)[0]),
        'settling_s': settling,
        'control_energy': metrics.control_energy(u_cmd, h_s),
        'abs_control_integral': metrics.abs_control_integral(u_cmd, h_s),
        'time_at_limit_s': metrics.time_at_limit(u_cmd, case.u_min, case.u_max, h_s)
        if u_cmd.size else 0.0,
        'final_offset_deg': final_deg,
        'final_offset_u': float(np.mean(u_pu[tail])),
        'residual_pp_deg': float(np.ptp(deg[t > t[-1] - 2.0])) if not lost else None,
        'positive_control_peaks': positive_peaks(u_cmd),
        'duration_s': float(t[-1]),
    }


def positive_peaks(u: np.ndarray, frac: float = 0.5) -> int:
    """Number of separate excursions of u above frac·max(u) (the text counts 'positive peaks')."""
    if u.size == 0 or np.max(u) <= 0:
        return 0
    above = u > frac * np.max(u)
    return int(np.count_nonzero(above[1:] & ~above[:-1]) + int(above[0]))


def design_summary(case: ClassicalSmibCase, h_s: float = H_S) -> dict[str, Any]:
    model = SmibDesignModel.from_case(case, h_s=h_s)
    lqr, dfl = SmibLQR(model), SmibDFL(model)
    def pairs(ev):
        return [[float(z.real), float(z.imag)] for z in sorted(ev, key=lambda z: -z.imag)]
    A, _ = model.state_space()
    return {
        'coefficients': model.coefficients(),
        'linearization': model.linearization(),
        'lqr': {'K': lqr.K.tolist(), 'eigenvalues': pairs(lqr.eigenvalues),
                'sign_convention': 'u = -K x with the physical b = [0, -E V sin(δe)/M] '
                                   '(u > 0 adds compensation); the text prints -K'},
        'dfl': {'K': dfl.K.tolist(), 'eigenvalues': pairs(dfl.eigenvalues),
                'sign_convention': 'v = -K x on dδ/dt = ωb ω, dω/dt = v/M'},
        'open_loop_eigenvalues': pairs(np.linalg.eigvals(A)),
        'u_range': [case.u_min, case.u_max], 'Tm': case.Tm, 'Be': case.Be,
    }


def run_all(case: ClassicalSmibCase | None = None, duration_s: float = DURATION_S,
            keys: list[str] | None = None, integrators=INTEGRATORS,
            out_dir: str | None = None, gpc_variants: bool = True, *,
            member: Member = NOMINAL) -> tuple[dict[str, Any], dict]:
    """All studies: (JSON-ready result, {(study, integrator, controller): Trajectory})."""
    case = case or load_chapter3_case()
    all_studies = studies(case)
    keys = keys or list(all_studies)
    result = design_summary(case)
    result['published'] = PUBLISHED
    result['settings'] = {'h_s': H_S, 'duration_s': duration_s, 'gpc': {'N': 2, 'rho1': 100.0,
                          'rho2': 0.0, 'constrained': False}, 'Q': [1.0, 1.0], 'R': 1.0,
                          'accurate': 'RK4, 10 sub-steps per sample (1 ms)',
                          'euler': 'forward Euler at h = 0.01 s',
                          'euler_semi': 'semi-implicit Euler at h = 0.01 s (ω then δ; extra)'}
    runs: dict = {}
    result['studies'] = {}
    figures = []
    for key in keys:
        st = all_studies[key]
        result['studies'][key] = {}
        for integ in integrators:
            table = {}
            for name in CONTROLLER_NAMES:
                run = simulate(case, st, name, integ, duration_s, member=member)
                runs[(key, integ, name)] = run
                table[name] = run_metrics(run, case)
            result['studies'][key][integ] = table
            if out_dir is not None:
                figures.append(plot_study(case, st, integ,
                                          {n: runs[(key, integ, n)] for n in CONTROLLER_NAMES},
                                          out_dir))
    # Beyond the text: the bound-constrained GPC and longer horizons, on the accurate plant.
    result['gpc_variants'] = {}
    for key in (keys if gpc_variants else []):
        st = all_studies[key]
        result['gpc_variants'][key] = {}
        for label, opts in GPC_VARIANTS.items():
            run = simulate(case, st, 'gpc', 'accurate', duration_s, member=member, **opts)
            row = run_metrics(run, case)
            solve_ms = solve_times_ms(run)
            row['median_solve_ms'] = float(np.median(solve_ms)) if solve_ms else None
            result['gpc_variants'][key][label] = row
    if out_dir is not None:
        result['figures'] = figures
    if member != NOMINAL:
        result['member'] = member.name
    return result, runs


# ---------------------------------------------------------------------------- round-off ensembles
MARGIN = 0.02       # relative gap an ordering needs over the whole ensemble to be asserted


def wrong_be_fixed_points(case: ClassicalSmibCase | None = None) -> dict[str, dict[str, float]]:
    """3.7.2, independent of the closed-loop runs: the rest points (δ∞ in deg, u∞) of the DFL and
    the N = 2 GPC that use Be' = 0.8 Be, where each controller's steady command equals what the
    plant needs to be at rest there, u = Tm/(E V sin(δe + δ)) - Be.

    DFL (3.31) at ω = 0 with v = -k1 δ: -k1 δ = E V sin(δe + δ)(Be - Be').
    GPC: at rest δk = δk-1 = δ, the command is the first move of its N = 2 solve from (δ, δ).
    """
    from scipy.optimize import brentq

    case = case or load_chapter3_case()
    E, V, Be, Tm, de = case.E, case.V, case.Be, case.Tm, case.delta_e_rad
    model = SmibDesignModel.from_case(case, Be=0.8 * Be)
    k1 = SmibDFL(model).K[0]

    def needed(d: float) -> float:
        return Tm / (E * V * math.sin(de + d)) - Be

    d_dfl = brentq(lambda d: k1 * d + E * V * math.sin(de + d) * (Be - model.Be), -0.5, 0.5)
    gpc = SmibGPC(model, horizon=2, max_iter=100, tol=1e-14)
    d_gpc = brentq(lambda d: gpc.solve(d, d).u[0] - needed(d), -0.2, 0.1)
    return {'dfl': {'delta_deg': math.degrees(d_dfl), 'u': needed(d_dfl)},
            'gpc': {'delta_deg': math.degrees(d_gpc), 'u': needed(d_gpc)}}


def ensemble_runs(members=ROUND_OFF, *, integrators=INTEGRATORS, keys: list[str] | None = None,
                  duration_s: float = DURATION_S, case: ClassicalSmibCase | None = None) -> dict:
    """Every study × integration × controller for each member (tcsc_sim.routines.ensemble).

    Returns ``{'members': [names], 'kernel_path': kernel_path(), 'runs': {'studies': {study:
    {integration: {controller: {metric: [one value per member]}}}}, 'fixed_points': {'dfl'|'gpc':
    {'delta_deg', 'u': [...]}}}}`` (JSON-ready; ``settling_s`` stays nested by band). The GPC
    variants are not run (they are beyond the text).
    """
    members = tuple(members)
    case = case or load_chapter3_case()
    all_studies = studies(case)
    keys = list(keys or all_studies)
    per_member = []
    for m in members:
        table: dict = {}
        for key in keys:
            table[key] = {}
            for integ in integrators:
                table[key][integ] = {
                    name: run_metrics(simulate(case, all_studies[key], name, integ, duration_s,
                                               member=m), case)
                    for name in CONTROLLER_NAMES}
        per_member.append(table)
    fp = wrong_be_fixed_points(case)
    return {'members': [m.name for m in members], 'kernel_path': kernel_path(),
            'runs': {'studies': transpose(per_member),
                     'fixed_points': transpose([fp] * len(members))}}


def _pick(raw: dict, key: str, integ: str, ctl: str, *metric: str) -> list | None:
    node = raw['runs']['studies'].get(key, {}).get(integ, {}).get(ctl)
    if node is None:
        return None
    for m in metric:
        node = node[m]
    return node


def _elementwise(fn, *lists):
    return [None if any(v is None for v in vals) else fn(*vals) for vals in zip(*lists)]


def _claims(raw: dict) -> list[dict[str, Any]]:
    """One row per claim of the tests / docs: claim, the text's statement, verdict, spreads.

    A verdict is True (the claim as the text states it holds in every member; an ordering: the
    two spreads are separated), False (it holds in no member) or 'fragile'. Orderings need the
    relative gap MARGIN between the two spreads.
    """
    rows: list[dict[str, Any]] = []
    ints = ('accurate', 'euler', 'euler_semi')

    names = list(raw['members'])

    def add(claim, text, v, *numbers, note='', holds=None):
        """``holds``: per-member bools (for a fragile verdict: which members dissent)."""
        if v == FRAGILE and holds is not None:
            majority = sum(bool(h) for h in holds) * 2 >= len(holds)
            odd = [nm for nm, h in zip(names, holds) if bool(h) != majority]
            if odd or not any(holds):
                note = (note + '; ' if note else '') + (
                    f'holds in {sum(bool(h) for h in holds)}/{len(holds)}; '
                    f'{"fails" if majority else "holds"} in: {", ".join(odd)}')
            else:
                note = (note + '; ' if note else '') + (
                    f'the order holds member by member in all {len(holds)}, but the spreads are '
                    f'not separated by {MARGIN:.0%}')
        rows.append({'claim': claim, 'text': text, 'verdict': v, 'numbers': list(numbers),
                     'note': note})

    def order(claim, text, lower, upper, *numbers):
        """The text's claim 'lower < upper' (both spreads), asserted with MARGIN."""
        paired = [lo is not None and up is not None and lo < (1.0 - MARGIN) * up
                  for lo, up in zip(lower, upper)]
        if all(lo is None or up is None for lo, up in zip(lower, upper)):
            # e.g. a controller that never settles (it lost synchronism): no ordering to assert
            add(claim, text, False, *numbers, note='not settled on both sides in any member')
            return
        add(claim, text, ordering(lower, upper, MARGIN), *numbers, holds=paired)

    def boolean(claim, text, holds, *numbers, note=''):
        add(claim, text, verdict(holds), *numbers, note=note, holds=holds)

    def have(key, integ):
        return _pick(raw, key, integ, 'none', 'stable') is not None

    def stable(key, integ, *ctls):
        return [all(v) for v in zip(*(_pick(raw, key, integ, c, 'stable') for c in ctls))]

    def ts(key, integ, c, band='1deg'):
        return _pick(raw, key, integ, c, 'settling_s', band)

    for integ in ints:
        if not have('3.7.1', integ):
            continue
        tag = f' ({integ})'
        slip = _pick(raw, '3.7.1', integ, 'none', 'lost_synchronism_at_s')
        boolean('3.7.1: without control synchronism is lost' + tag, 'Sec 3.7.1: "Without control, the power system ... is unstable"',
            [not s for s in _pick(raw, '3.7.1', integ, 'none', 'stable')],
            ('slip s', slip))
        boolean('3.7.1: GPC, DFL and LQR all stabilize' + tag, 'Sec 3.7.1, Fig 3.1: all three stabilize',
            stable('3.7.1', integ, 'gpc', 'dfl', 'lqr'),
            ('peak °', _pick(raw, '3.7.1', integ, 'gpc', 'peak_deg')))
        for band, label in (('1deg', '±1°'), ('0.1deg', '±0.1°')):
            other = _elementwise(min, ts('3.7.1', integ, 'dfl', band), ts('3.7.1', integ, 'lqr', band))
            order(f'3.7.1: GPC damps fastest (into {label}){tag}',
                'Sec 3.7.1, Fig 3.1: GPC "yields the best damping ... in the shortest possible time"',
                ts('3.7.1', integ, 'gpc', band), other,
                (f'GPC ts{label} s', ts('3.7.1', integ, 'gpc', band)),
                (f'min(DFL, LQR) ts{label} s', other))
        for metric, label in (('control_energy', 'Σu²h'), ('abs_control_integral', '∫|u|')):
            g = _pick(raw, '3.7.1', integ, 'gpc', metric)
            other = _elementwise(min, _pick(raw, '3.7.1', integ, 'dfl', metric),
                                 _pick(raw, '3.7.1', integ, 'lqr', metric))
            order(f'3.7.1: GPC uses the least control ({label}){tag}',
                'Sec 3.7.1, Fig 3.1: GPC uses "the least amount of control energy"', g, other,
                (f'GPC {label}', g), (f'min(DFL, LQR) {label}', other))
        for metric, label in (('control_energy', 'Σu²h'), ('abs_control_integral', '∫|u|')):
            order(f'3.7.1: DFL uses more control than LQR ({label}){tag}',
                'Sec 3.7.1, Fig 3.1: "The DFL demands more control ... than the LQR"',
                _pick(raw, '3.7.1', integ, 'lqr', metric), _pick(raw, '3.7.1', integ, 'dfl', metric),
                (f'DFL {label}', _pick(raw, '3.7.1', integ, 'dfl', metric)),
                (f'LQR {label}', _pick(raw, '3.7.1', integ, 'lqr', metric)))
        peaks = {c: _pick(raw, '3.7.1', integ, c, 'positive_control_peaks') for c in ('gpc', 'dfl', 'lqr')}
        boolean('3.7.1: DFL has 3 positive control peaks' + tag, 'Sec 3.7.1, Fig 3.1: DFL "needs three positive peaks of control"',
            [p == 3 for p in peaks['dfl']], ('DFL peaks', peaks['dfl']))
        boolean('3.7.1: LQR has 2 positive control peaks' + tag, 'Sec 3.7.1, Fig 3.1: LQR "needs two positive peaks of control"',
            [p == 2 for p in peaks['lqr']], ('LQR peaks', peaks['lqr']))
        boolean('3.7.1: GPC chatters, > 20 positive control peaks' + tag, '— (finding, not in the text)',
            [p > 20 for p in peaks['gpc']], ('GPC peaks', peaks['gpc']))

    fp = raw['runs'].get('fixed_points')
    for integ in ints:
        if not have('3.7.2', integ):
            continue
        tag = f' ({integ})'
        boolean('3.7.2: all three stabilize' + tag, 'Sec 3.7.2, Fig 3.2: "all controllers stabilize the system"',
            stable('3.7.2', integ, 'gpc', 'dfl', 'lqr'))
        tol = 0.005 if integ != 'euler' else 0.03
        for c in ('dfl', 'gpc'):
            off = _pick(raw, '3.7.2', integ, c, 'final_offset_deg')
            ok = [abs(o) > 0.5 for o in off]
            note = ''
            if fp is not None:
                ok = [a and abs(o - f) <= tol for a, o, f in zip(ok, off, fp[c]['delta_deg'])]
                note = f'fixed point {spread(fp[c]["delta_deg"])["median"]:.4f}° (tol {tol}°)'
            boolean(f'3.7.2: {c.upper()} settles with an offset, at its wrong-model fixed point{tag}',
                'Sec 3.7.2, Fig 3.2: DFL and GPC leave "the offset seen in the rotor angle and the control input"', ok,
                (f'{c.upper()} δ∞ °', off), (f'{c.upper()} u∞', _pick(raw, '3.7.2', integ, c, 'final_offset_u')),
                note=note)
        off = _pick(raw, '3.7.2', integ, 'lqr', 'final_offset_deg')
        boolean('3.7.2: LQR returns to the origin (|δ∞| < 0.01°)' + tag,
            'Sec 3.7.2, Fig 3.2: LQR reaches "the proper (only) post-fault equilibrium at the origin"', [abs(o) < 0.01 for o in off],
            ('LQR δ∞ °', off))
        order('3.7.2: LQR damps worse than GPC (later into ±1°)' + tag,
            'Sec 3.7.2, Fig 3.2: "the LQR exhibits poor damping compared with the nonlinear GPC"',
            ts('3.7.2', integ, 'gpc'), ts('3.7.2', integ, 'lqr'),
            ('GPC ts±1° s', ts('3.7.2', integ, 'gpc')), ('LQR ts±1° s', ts('3.7.2', integ, 'lqr')))

    for integ in ints:
        if not have('3.7.3', integ):
            continue
        tag = f' ({integ})'
        boolean('3.7.3: GPC and LQR stabilize, LQR to the origin' + tag,
            'Sec 3.7.3, Fig 3.3: LQR stabilizes "to the correct equilibrium"',
            [s and abs(o) < 0.01 for s, o in zip(
                stable('3.7.3', integ, 'gpc', 'lqr'), _pick(raw, '3.7.3', integ, 'lqr', 'final_offset_deg'))],
            ('LQR δ∞ °', _pick(raw, '3.7.3', integ, 'lqr', 'final_offset_deg')))
        order('3.7.3: GPC damps faster than LQR (into ±1°)' + tag, 'Sec 3.7.3, Fig 3.3: GPC "performs best, and rapidly damps the rotor oscillations"',
            ts('3.7.3', integ, 'gpc'), ts('3.7.3', integ, 'lqr'),
            ('GPC ts±1° s', ts('3.7.3', integ, 'gpc')), ('LQR ts±1° s', ts('3.7.3', integ, 'lqr')))
        g = _pick(raw, '3.7.3', integ, 'gpc', 'abs_control_integral')
        lq = _pick(raw, '3.7.3', integ, 'lqr', 'abs_control_integral')
        ratio = _elementwise(lambda a, b: a / b, lq, g)
        boolean('3.7.3: LQR uses about twice the GPC\'s control (1.4 < ∫|u| ratio < 2.2)' + tag,
            'Sec 3.7.3, Fig 3.3: LQR "using twice the control demanded by the nonlinear GPC"',
            [r is not None and 1.4 < r < 2.2 for r in ratio], ('LQR/GPC ∫|u|', ratio))
        slip = _pick(raw, '3.7.3', integ, 'dfl', 'lost_synchronism_at_s')
        boolean('3.7.3: DFL fails (loses synchronism)' + tag, 'Sec 3.7.3, Fig 3.3: "The feedback linearizing controller fails in stabilizing the system"',
            [not s for s in _pick(raw, '3.7.3', integ, 'dfl', 'stable')], ('DFL slip s', slip))
        order('3.7.3: DFL inferior to LQR (later into ±1°)' + tag,
            'Sec 3.7.3: DFL "may stabilize the system, but is inferior" (said for D > -1.91 or shorter faults)',
            ts('3.7.3', integ, 'lqr'), ts('3.7.3', integ, 'dfl'),
            ('LQR ts±1° s', ts('3.7.3', integ, 'lqr')), ('DFL ts±1° s', ts('3.7.3', integ, 'dfl')))

    for integ in ints:
        if not have('3.7.4', integ):
            continue
        tag = f' ({integ})'
        boolean('3.7.4: GPC and LQR stabilize' + tag, 'Sec 3.7.4, Fig 3.4: "the LQR stabilizes the system"; GPC "performs best"',
            stable('3.7.4', integ, 'gpc', 'lqr'))
        g = _pick(raw, '3.7.4', integ, 'gpc', 'residual_pp_deg')
        other = _elementwise(lambda a, b: 0.35 * min(a, b), _pick(raw, '3.7.4', integ, 'dfl', 'residual_pp_deg'),
                             _pick(raw, '3.7.4', integ, 'lqr', 'residual_pp_deg'))
        order('3.7.4: GPC nearly rejects the disturbance (residual < 0.35 × DFL, LQR)' + tag,
            'Sec 3.7.4, Fig 3.4: GPC "nearly rejects the effect of the persistent disturbance"', g, other,
            ('GPC residual p-p °', g), ('0.35·min(DFL, LQR) residual °', other))
        boolean('3.7.4: DFL fails (loses synchronism)' + tag, 'Sec 3.7.4, Fig 3.4: "the feedback linearizer can be observed to fail in stabilizing the system"',
            [not s for s in _pick(raw, '3.7.4', integ, 'dfl', 'stable')],
            ('DFL residual p-p °', _pick(raw, '3.7.4', integ, 'dfl', 'residual_pp_deg')))

    for integ in ints:
        if not have('prime_mover', integ):
            continue
        tag = f' ({integ})'
        boolean('prime mover: GPC keeps synchronism' + tag, 'end of Sec 3.7.4 (no figure): "Similar observations" (GPC best)',
            _pick(raw, 'prime_mover', integ, 'gpc', 'stable'),
            ('GPC residual p-p °', _pick(raw, 'prime_mover', integ, 'gpc', 'residual_pp_deg')))
        boolean('prime mover: DFL loses synchronism' + tag, 'end of Sec 3.7.4 (no figure): "Similar observations" (DFL fails)',
            [not s for s in _pick(raw, 'prime_mover', integ, 'dfl', 'stable')],
            ('DFL slip s', _pick(raw, 'prime_mover', integ, 'dfl', 'lost_synchronism_at_s')))
        boolean('prime mover: LQR stabilizes' + tag, 'end of Sec 3.7.4 (no figure): "Similar observations" (LQR stabilizes)',
            _pick(raw, 'prime_mover', integ, 'lqr', 'stable'),
            ('LQR slip s', _pick(raw, 'prime_mover', integ, 'lqr', 'lost_synchronism_at_s')))
    return rows


VERDICT_LABEL = {True: 'reproduced', False: 'not reproduced', FRAGILE: '**fragile**'}


def _fmt_spread(values: list) -> str:
    s = spread(values)
    if s['n'] == 0:
        return 'n/a' if all(v is None for v in values) else '–'
    def f(v):
        return f'{v:.4g}'
    missing = sum(v is None for v in values)
    out = f'{f(s["min"])} / {f(s["median"])} / {f(s["max"])}'
    return out + (f' ({missing} n/a)' if missing else '')


def ensemble_markdown(raw: dict) -> str:
    """Markdown: the Chapter 3 claims with their ensemble verdicts and spreads, from ``raw`` only
    (the output of ``ensemble_runs``, or several of them merged by tcsc_sim.routines.ensemble.merge_runs).
    """
    paths = raw.get('kernel_paths') or [raw.get('kernel_path')]
    path_txt = '; '.join(f"{p.get('level', '?')} (numpy {p.get('numpy', '?')}"
                         + (f", disabled: {p['disabled']}" if p.get('disabled') else '') + ')'
                         for p in paths if p)
    n = len(raw['members'])
    lines = [f'## Chapter 3 claims over a round-off ensemble ({n} members)', '',
             f'Kernel paths: {path_txt}. Members: {", ".join(raw["members"])}.', '',
             'Verdict: *reproduced* when the claim, as the text states it, holds in every member '
             f'(orderings: the two spreads are separated by a relative gap of {MARGIN:.0%}), *not '
             'reproduced* when it holds in no member (orderings: in no member by that gap), '
             '*fragile* otherwise. Spreads are min / median / max over the members.', '',
             '| claim | the text says | verdict | number it rests on (min / median / max) |',
             '|---|---|---|---|']
    for row in _claims(raw):
        nums = '; '.join(f'{label}: {_fmt_spread(vals)}' for label, vals in row['numbers'])
        if row['note']:
            nums = f'{nums}; {row["note"]}' if nums else row['note']
        cells = (row['claim'], row['text'], VERDICT_LABEL[row['verdict']], nums or '–')
        lines.append('| ' + ' | '.join(c.replace('|', '\\|') for c in cells) + ' |')
    fragile = [r['claim'] for r in _claims(raw) if r['verdict'] == FRAGILE]
    lines += ['', 'Fragile: ' + ('; '.join(fragile) if fragile else 'none') + '.', '',
              'Note on the sampled plants (euler, euler_semi): their fault status is taken at t_k, '
              'so a fault of duration T covers ceil(T/h) samples. The 9-cycle faults of 3.7.3, '
              '3.7.4 and prime_mover last 0.15 s, exactly 15 samples: the member "fault+0.1ms" '
              'faults a 16th sample (10 ms more fault, not a round-off perturbation), '
              '"fault-0.1ms" changes nothing. The 10-cycle faults (0.1667 s) are off the grid.']
    return '\n'.join(lines)


def plot_study(case: ClassicalSmibCase, study: Study, integrator: str, runs: dict[str, Trajectory],
               out_dir: str) -> str:
    """Figs 3.1-3.4 style: rotor angle, speed and control against time, all controllers."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    styles = {'none': ('k', ':'), 'gpc': ('tab:blue', '-'), 'dfl': ('tab:red', '--'),
              'lqr': ('tab:green', '-.')}
    for name, run in runs.items():
        c, ls = styles[name]
        label = name.upper() if name != 'none' else 'no control'
        if run.lost_synchronism_at_s is not None:
            label += f' (slips at {run.lost_synchronism_at_s:.2f} s)'
        axes[0].plot(run.t_s, np.degrees(run.extra['delta_dev_rad']), color=c, ls=ls, label=label)
        axes[1].plot(run.t_s, run.extra['omega_dev_pu'], color=c, ls=ls)
        axes[2].step(run.t_s, run.u_pu[:, 0], where='post', color=c, ls=ls)
    axes[0].set_ylim(-100, 140)
    axes[0].set_ylabel('rotor angle δ - δe (deg)')
    axes[1].set_ylabel('speed deviation ω (p.u.)')
    axes[1].set_ylim(-0.03, 0.03)
    axes[2].set_ylabel('control u (p.u. susceptance)')
    axes[2].axhline(case.u_max, color='0.6', lw=0.8)
    axes[2].axhline(case.u_min, color='0.6', lw=0.8)
    axes[2].set_xlabel('time (s)')
    axes[0].legend(loc='upper right', fontsize=8)
    axes[0].set_title(f'Study {study.key}: {study.title}\nplant integration: '
                      f'{INTEGRATION_LABEL[integrator]}',
                      fontsize=10)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = os.path.join(out_dir, f'chapter3_{study.key.replace(".", "_")}_{integrator}.png')
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def format_table(result: dict[str, Any]) -> str:
    lines = []
    c = result['coefficients']
    lines.append('(3.23) coefficients: ' + ', '.join(f'{k} = {v:.5f}' for k, v in c.items()))
    for key in ('lqr', 'dfl'):
        K = result[key]['K']
        ev = result[key]['eigenvalues'][0]
        lines.append(f'{key.upper()}: K = [{K[0]:.6f}, {K[1]:.4f}], eigenvalues '
                     f'{ev[0]:.4f} ± j{abs(ev[1]):.4f}')
    hdr = (f'{"study":<12}{"plant":<12}{"ctl":<6}{"stable":<8}{"peak°":>8}{"ts1°":>7}{"ts.1°":>7}'
           f'{"Σu²h":>10}{"∫|u|":>9}{"t@lim":>7}{"δ∞°":>8}{"u∞":>9}')
    lines.append(hdr)
    for key, per_int in result['studies'].items():
        for integ, table in per_int.items():
            for name, m in table.items():
                def fmt(v):
                    return '   -  ' if v is None else f'{v:6.2f}'
                lines.append(f'{key:<12}{integ:<12}{name:<6}{str(m["stable"]):<8}'
                             f'{m["peak_deg"]:8.1f}{fmt(m["settling_s"]["1deg"]):>7}'
                             f'{fmt(m["settling_s"]["0.1deg"]):>7}{m["control_energy"]:10.2e}'
                             f'{m["abs_control_integral"]:9.4f}{m["time_at_limit_s"]:7.2f}'
                             f'{m["final_offset_deg"]:8.2f}{m["final_offset_u"]:9.5f}')
    lines.append('GPC variants (accurate plant; beyond the text):')
    for key, per in result.get('gpc_variants', {}).items():
        for label, m in per.items():
            def fmt(v):
                return '   -  ' if v is None else f'{v:6.2f}'
            lines.append(f'{key:<12}{label:<12}{str(m["stable"]):<8}{m["peak_deg"]:8.1f}'
                         f'{fmt(m["settling_s"]["1deg"]):>7}{fmt(m["settling_s"]["0.1deg"]):>7}'
                         f'{m["control_energy"]:10.2e}{m["abs_control_integral"]:9.4f}'
                         f'{m["time_at_limit_s"]:7.2f}{m["final_offset_deg"]:8.2f}'
                         f'{m["final_offset_u"]:9.5f}')
    return '\n'.join(lines)


def _check_duration(args: argparse.Namespace) -> int | None:
    if args.duration <= 4.0 or not math.isfinite(args.duration):
        print('tcsc_study chapter3: --duration must be > 4 s (stability needs the last 4 s)',
              file=sys.stderr)
        return 2
    return None


def _ensemble(args: argparse.Namespace) -> dict:
    t0 = time.perf_counter()
    raw = ensemble_runs(duration_s=args.duration, keys=args.study or None)
    raw['wall_time_s'] = time.perf_counter() - t0
    return raw


def _run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    out = None if args.no_figures else args.out
    result, _ = run_all(duration_s=args.duration, keys=args.study or None, out_dir=out)
    result['wall_time_s'] = time.perf_counter() - t0
    print_result(result, args.json, format_table, out, indent=None, allow_nan=False)
    return 0


def register(subparsers) -> None:
    p = add_study(subparsers, 'chapter3', help='Chapter 3: GPC vs DFL vs LQR on the classical SMIB',
                  doc=__doc__, run=_run, ensemble=_ensemble, markdown=ensemble_markdown,
                  check=_check_duration)
    p.add_argument('--out', default='chapter3_figures', metavar='DIR',
                   help='directory for the PNG figures (default: ./chapter3_figures)')
    p.add_argument('--no-figures', action='store_true', help='do not write figures')
    p.add_argument('--duration', type=float, default=DURATION_S, help='seconds per run (default 10)')
    p.add_argument('--study', action='append', choices=['3.7.1', '3.7.2', '3.7.3', '3.7.4',
                                                        'prime_mover'],
                   help='run only this study (repeatable)')
