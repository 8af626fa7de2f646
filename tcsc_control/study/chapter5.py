"""``tcsc_study chapter5``: bilinear self-tuning control studies 5.9.1-5.9.4 on the detailed plants.

* 5.9.1 fixed second-order linear vs bilinear rotor-angle models with the one-step controller (5.37):
  both models are identified here by batch least squares (5.8) from an open-loop experiment on the
  detailed SMIB (the printed (5.75)-(5.76) are garbled and unstable as read); 7- and 8-cycle
  terminal faults cleared by opening one line; plus a scan of the failure boundary against rho1.
* 5.9.2 STC with (lead-lag filtered) armature-current feedback, two-step GPC (N = 2).
* 5.9.3 STC with rotor-speed feedback, N = 2, also with one-sample measurement + computation delay.
* 5.9.4 four-machine detailed plant, 2-cycle terminal fault at generator 4 (and generator 2),
  three parallel fourth-order identifiers on the relative angles, one-step controller.

Every case reports ``stable``, ``settling_s`` (speed band), ``control_energy`` and more; the settings
used are reported beside the dissertation's. Figures (plant response; parameter estimates and trace
of Q against time) in the style of Figs 5.2-5.11 go to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from tcsc_control.stc import bilinear_model as bm
from tcsc_control.stc.self_tuning import make_stc
from tcsc_sim import metrics
from tcsc_sim.events import Fault, LineTrip, Scenario
from tcsc_sim.simulator import make_simulator

SMIB = 'smib_detailed'
FOUR = 'four_machine_detailed'
H_S = 1.0 / 60.0
TRIP = (1, 2)                   # the plain parallel line of the detailed SMIB
SPEED_BAND_PU = 1e-3            # settling band on the speed deviation (0.06 Hz)
ANGLE_BAND_RAD = math.radians(1.0)
STUDIES = ('5.9.1', '5.9.2', '5.9.3', '5.9.4')

# Published settings (Sec 5.9), reported beside the ones used.
PUBLISHED = {
    '5.9.1': {'rho1': 0.1, 'model_order': 2, 'controller': 'one_step (5.37), M = 1',
              'linear': '(5.75) a1 = 7.7589(5/8), a2 = -7.7635(5), b1 = 0.43793, b2 = 0.38096 [garbled]',
              'bilinear': '(5.76) = (5.75) + 2.2 delta_{k-2} u_{k-2} [garbled]'},
    '5.9.2': {'theta0': [0, 0, 1, 0, -1.5, 0], 'b1': [0.1, 2], 'c1': [-3, -0.1], 'Q0': '2I',
              'N': 2, 'rho1': 6, 'compensation': 0.5, 'eps': 1e-4, 'prefilter': [0.2, 0.05]},
    '5.9.3': {'theta0': [0, 0, 1, 0, -1.5, 0], 'b1': [0.1, 2], 'c1': [-3, -0.1], 'Q0': '100I',
              'N': 2, 'rho1': 0.025, 'compensation': 10, 'eps': 1e-4},
    '5.9.4': {'order': 4, 'theta0': 'zeros, b1 = 1', 'Q0': '10I', 'controller': 'one_step',
              'rho1': 0.5, 'normalization': 1, 'compensation': 1},
}


# ---------------------------------------------------------------------------------- runs
@dataclass
class Run:
    """One closed-loop simulation, sampled at the control period (index 0 = t = 0)."""

    t_s: np.ndarray
    u: np.ndarray                   # command applied over [t_k, t_k+1] (last entry repeated)
    speeds: np.ndarray              # (K, nG)
    rel_angles: np.ndarray          # (K, nG-1) (SMIB: [delta])
    extra: dict[str, np.ndarray]
    lost_synchronism: bool
    u_min: float
    u_max: float
    diagnostics: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0


def simulate(case: str, events: Sequence, duration_s: float,
             controller: Any | None = None, u_fun: Callable[[int, Any], float] | None = None,
             extra_keys: Sequence[str] = ()) -> Run:
    """Closed loop: controller.compute(sample) (or u_fun(k, sample), or 0) -> sim.step(u)."""
    t0 = time.perf_counter()
    sim = make_simulator(case, Scenario(events=tuple(events), duration_s=duration_s), h_s=H_S)
    s = sim.reset()
    if controller is not None:
        controller.reset()
    n = int(round(duration_s / sim.h_s))
    ts, us, ws, ras, diags = [], [], [], [], []
    ex: dict[str, list[float]] = {k: [] for k in extra_keys}
    lost = False

    def record(smp):
        ts.append(smp.t_s)
        ws.append(np.array(smp.speeds_pu, dtype=float))
        ras.append(np.array(smp.rel_angles_rad, dtype=float))
        for k in extra_keys:
            ex[k].append(float(smp.extra.get(k, math.nan)))

    record(s)
    for k in range(n):
        if controller is not None:
            u = np.asarray(controller.compute(s), dtype=float).reshape(-1)
            diags.append(controller.diagnostics())
        elif u_fun is not None:
            u = np.full(sim.n_tcsc, float(u_fun(k, s)))
        else:
            u = np.zeros(sim.n_tcsc)
        u = np.clip(u, sim.u_min, sim.u_max)
        us.append(float(u[0]))
        s = sim.step(u)
        record(s)
        if s.lost_synchronism:
            lost = True
            break
    us.append(us[-1] if us else 0.0)
    return Run(t_s=np.array(ts), u=np.array(us), speeds=np.array(ws), rel_angles=np.array(ras),
               extra={k: np.array(v) for k, v in ex.items()}, lost_synchronism=lost,
               u_min=float(sim.u_min[0]), u_max=float(sim.u_max[0]), diagnostics=diags,
               wall_s=time.perf_counter() - t0)


def smib_fault(n_cycles: float) -> tuple:
    return (Fault.cycles(1, n_cycles, trip_line=TRIP),)


def smib_post_fault_reference(duration_s: float = 40.0) -> dict[str, float]:
    """Post-fault equilibrium (one line, u = 0): the SMIB after a plain trip of line 1-2, settled."""
    r = simulate(SMIB, (LineTrip(*TRIP, 0.0),), duration_s,
                 extra_keys=('delta_rad', 'omega_pu', 'It_pu', 'Vt_pu'))
    last = slice(-60, None)
    ref = {k: float(np.mean(v[last])) for k, v in r.extra.items()}
    ref['residual_speed_pu'] = float(np.max(np.abs(r.extra['omega_pu'][last] - 1.0)))
    return ref


def smib_metrics(run: Run, ref: dict[str, float], clear_s: float) -> dict[str, Any]:
    """stable / settling / energy / limits for one SMIB run (angles deviation from the post-fault value)."""
    t = run.t_s
    w = run.extra['omega_pu']
    d = run.extra['delta_rad']
    last = t >= t[-1] - 1.0
    stable = bool(not run.lost_synchronism and np.max(np.abs(w[last] - 1.0)) < SPEED_BAND_PU
                  and np.ptp(d[last]) < math.radians(2.0))
    out: dict[str, Any] = {
        'stable': stable,
        'lost_synchronism': bool(run.lost_synchronism),
        'settling_s': metrics.settling_time(t, w, 1.0, SPEED_BAND_PU) if stable else None,
        'settling_angle_s': (metrics.settling_time(t, d, float(np.mean(d[last])), ANGLE_BAND_RAD)
                             if stable else None),
        'control_energy': metrics.control_energy(run.u, H_S),
        'time_at_limit_s': metrics.time_at_limit(run.u, run.u_min, run.u_max, H_S),
        'peak_angle_deg': float(np.degrees(np.max(d))),
        'final_angle_offset_deg': float(np.degrees(np.mean(d[last]) - ref['delta_rad'])),
        'final_u': float(np.mean(run.u[last])),
        'final_speed_offset_pu': float(np.mean(w[last]) - 1.0),
        'duration_s': float(t[-1]),
    }
    after = (t > clear_s) & (run.u[:len(t)] >= run.u_max - 1e-9)
    if after.any():   # first time the capacitor leaves its ceiling after having reached it
        k0 = int(np.flatnonzero(after)[0])
        below = np.flatnonzero(run.u[k0:len(t)] < run.u_max - 1e-9)
        out['ceiling_exit_s'] = float(t[k0 + below[0]]) if below.size else None
    else:
        out['ceiling_exit_s'] = None
    if 'It_pu' in run.extra:
        it = run.extra['It_pu']
        out['settling_current_s'] = (metrics.settling_time(t, it, ref['It_pu'], 0.02 * ref['It_pu'])
                                     if stable else None)
        out['final_current_offset_pu'] = float(np.mean(it[last]) - ref['It_pu'])
    if 'Vt_pu' in run.extra:
        vt = run.extra['Vt_pu']
        out['voltage_recovery_s'] = (metrics.settling_time(t, vt, ref['Vt_pu'], 0.02) if stable else None)
    if run.diagnostics:
        ms = np.array([dd.get('solve_ms', math.nan) for dd in run.diagnostics])
        out['stc_step_ms_median'] = float(np.nanmedian(ms))
        out['stc_step_ms_p99'] = float(np.nanpercentile(ms, 99))
        dl = run.diagnostics[-1]
        out['rejected_inputs'] = int(dl.get('rejected_inputs', 0))
        out['regularization_resets'] = int(dl.get('regularization_resets', 0))
        out['param_clip_count'] = int(dl.get('param_clip_count', 0))
        dz = [bool(dd.get('deadzone_0', False)) for dd in run.diagnostics]
        out['deadzone_fraction'] = float(np.mean(dz))
    return out


# ---------------------------------------------------------------------------------- 5.9.1
def _excitation(levels: Sequence[float], seed: int, n: int, hold=(2, 8)) -> list[float]:
    rng = np.random.default_rng(seed)
    seq: list[float] = []
    while len(seq) < n:
        seq += [float(rng.choice(levels))] * int(rng.integers(hold[0], hold[1]))
    return seq[:n]


# (fault cycles (0 = plain line trip), excitation levels, seed); amplitudes kept small enough
# that the open-loop plant stays in synchronism (larger random switching resonates the 1.5 Hz mode)
IDENT_EXPERIMENTS = ((4, (-0.05, 0.05), 1), (5, (-0.1, 0.1), 2), (0, (-0.1, 0.1), 3),
                     (3, (-0.2, 0.2), 4), (0, (-0.2, 0.2), 5))


def identification_experiment(delta_ref: float, duration_s: float = 15.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Open-loop runs on the detailed SMIB with random-switching TCSC excitation (started 0.2 s
    after the event); returns (y = delta - delta_ref, u) pairs of the runs that stayed in step."""
    data = []
    n = int(round(duration_s / H_S))
    for n_cyc, levels, seed in IDENT_EXPERIMENTS:
        seq = _excitation(levels, seed, n)
        events = smib_fault(n_cyc) if n_cyc else (LineTrip(*TRIP, 0.0),)
        r = simulate(SMIB, events, duration_s, u_fun=lambda k, s, seq=seq: seq[k] if s.t_s > 0.2 else 0.0,
                     extra_keys=('delta_rad',))
        if not r.lost_synchronism:
            data.append((r.extra['delta_rad'] - delta_ref, r.u))
    return data


def fit_arx(data: Sequence[tuple[np.ndarray, np.ndarray]], order: int = 2, bilinear: bool = True,
            skip: int = 30) -> tuple[list[float], float]:
    """Batch least squares (5.8) with P0^-1 -> 0 on (5.2); returns (theta (3n, c = 0 if linear), rms)."""
    rows, ys = [], []
    for y, u in data:
        for k in range(max(skip, order), len(y)):
            phi = bm.regressor([y[k - i] for i in range(1, order + 1)],
                               [u[k - i] for i in range(1, order + 1)])
            rows.append(phi if bilinear else phi[:2 * order])
            ys.append(y[k])
    A = np.array(rows)
    b = np.array(ys)
    th, *_ = np.linalg.lstsq(A, b, rcond=None)
    rms = float(np.sqrt(np.mean((b - A @ th) ** 2)))
    theta = list(map(float, th)) + ([] if bilinear else [0.0] * order)
    return theta, rms


def fit_c2_on_linear(data: Sequence[tuple[np.ndarray, np.ndarray]], linear: Sequence[float],
                     skip: int = 30) -> list[float]:
    """The text's construction of (5.76): the linear model (5.75) plus one fitted y_{k-2}u_{k-2} term
    (least squares on the linear model's residual)."""
    num = den = 0.0
    for y, u in data:
        for k in range(skip, len(y)):
            phi = bm.regressor([y[k - 1], y[k - 2]], [u[k - 1], u[k - 2]])
            e = y[k] - bm.predict_one(linear, phi)
            num += e * phi[5]
            den += phi[5] * phi[5]
    theta = list(linear)
    theta[5] = float(num / den)
    return theta


def _fixed_model_controller(sim_like, theta, rho1, delta_ref):
    return make_stc(sim_like, signals=['extra:delta_rad'], order=2, theta0=theta, adapt=False,
                    rho1=rho1, controller='one_step', y_offset=[delta_ref], yref=[0.0])


class _Limits:
    """The few simulator attributes the STC factory reads (to build controllers before a run)."""

    def __init__(self, case: str) -> None:
        sim = make_simulator(case, Scenario(duration_s=0.0), h_s=H_S)
        self.u_min, self.u_max, self.n_tcsc, self.h_s = sim.u_min, sim.u_max, sim.n_tcsc, sim.h_s


# rho1 scaled so that rho1 / b1^2 equals the text's 0.1 / 0.43793^2 = 0.52 with this plant's identified
# b1 (the text's u is a reactance in other units): rho1 = 0.52 * b1^2 (computed in study_591).
RHO1_OVER_B1SQ = 0.1 / 0.43793 ** 2
SCAN_RHO = (1e-4, 1e-3, 3e-3, 1e-2)
SCAN_CYCLES = (7, 8, 10, 12, 15)


def study_591(duration_s: float = 6.0, scan: bool = True, keep: dict | None = None) -> dict[str, Any]:
    ref = smib_post_fault_reference()
    data = identification_experiment(ref['delta_rad'])
    lin, rms_lin = fit_arx(data, bilinear=False)
    bil, rms_bil = fit_arx(data, bilinear=True)
    lim = _Limits(SMIB)
    keys = ('delta_rad', 'omega_pu', 'It_pu', 'Vt_pu')
    cases: dict[str, Any] = {}
    runs = {}
    rho1 = RHO1_OVER_B1SQ * lin[2] ** 2
    for n_cyc in (7, 8):
        for name, theta in (('none', None), ('linear', lin), ('bilinear', bil)):
            ctrl = _fixed_model_controller(lim, theta, rho1, ref['delta_rad']) if theta else None
            r = simulate(SMIB, smib_fault(n_cyc), duration_s, controller=ctrl, extra_keys=keys)
            key = f'{name}_{n_cyc}c'
            cases[key] = smib_metrics(r, ref, n_cyc / 60.0)
            runs[key] = r
    out: dict[str, Any] = {
        'cases': cases,
        'models': {
            'linear': {'theta': lin, 'rms_rad': rms_lin, 'poles': _poles(lin),
                       'dc_gain_rad_per_u': (lin[2] + lin[3]) / (1 - lin[0] - lin[1])},
            'bilinear': {'theta': bil, 'rms_rad': rms_bil, 'poles': _poles(bil)},
            'published_literal': {
                'theta': [7.75895, -7.76355, 0.43793, 0.38096, 0.0, 2.2],
                'poles': _poles([7.75895, -7.76355]),
                'dc_gain': (0.43793 + 0.38096) / (1 - 7.75895 + 7.76355),
                'note': 'SPEC 5.9.1 reading taken literally: unstable poles, not usable'},
            'identification_runs': len(data),
            'output': 'delta - delta_post_fault (rad)', 'input': 'u (incremental series susceptance, p.u.)'},
        'settings': {'rho1': rho1, 'published': PUBLISHED['5.9.1'],
                     'post_fault_reference': ref,
                     'rho1_note': 'rho1 = (0.1 / 0.43793^2) * b1_linear^2: the text\'s rho1/b1^2 kept'},
    }
    c2only = fit_c2_on_linear(data, lin)
    out['models']['bilinear_c2_only'] = {'theta': c2only, 'note': 'text structure (5.76): (5.75) + c2 term'}
    out['bilinear_c2_only_cases'] = {}
    for n_cyc in (7, 8):
        r = simulate(SMIB, smib_fault(n_cyc), duration_s,
                     controller=_fixed_model_controller(lim, c2only, rho1, ref['delta_rad']), extra_keys=keys)
        out['bilinear_c2_only_cases'][f'{n_cyc}c'] = smib_metrics(r, ref, n_cyc / 60.0)
    if scan:
        table = {}
        for rho in SCAN_RHO:
            for name, theta in (('linear', lin), ('bilinear', bil)):
                row = {}
                for n_cyc in SCAN_CYCLES:
                    r = simulate(SMIB, smib_fault(n_cyc), duration_s,
                                 controller=_fixed_model_controller(lim, theta, rho, ref['delta_rad']),
                                 extra_keys=keys)
                    m = smib_metrics(r, ref, n_cyc / 60.0)
                    row[str(n_cyc)] = ('lost' if m['lost_synchronism'] else
                                       ('stable' if m['stable'] else 'oscillating'))
                table[f'{name}@{rho:g}'] = row
        out['rho_scan'] = table
    if keep is not None:
        keep['5.9.1'] = runs
    return out


def _poles(theta) -> list[list[float]]:
    p = np.roots([1.0, -theta[0], -theta[1]])
    return [[float(z.real), float(z.imag)] for z in p]


# ---------------------------------------------------------------------------------- 5.9.2 / 5.9.3
STC_592 = dict(signals=['extra:It_pu'], order=2, theta0=[0, 0, 1, 0, -1.5, 0], q0=2.0,
               param_bounds={'b1': (0.1, 2.0), 'c1': (-3.0, -0.1)}, controller='two_step', horizon=2,
               rho1=6.0, compensation=0.5, deadzone_eps=1e-4, prefilter=(0.2, 0.05))
# Retuned for this plant (the published bounds let RLS find the physically immediate dIt/du > 0,
# b0 = b1 + c1 It > 0, and the two-step controller then lowers the compensation during the forward
# swing to lower the current, which loses synchronism): bounds that keep b0 < 0 over the text's
# signal range It > 0.5, and zeta = 2.
RETUNE_592 = {'param_bounds': {'b1': (0.1, 0.5), 'c1': (-3.0, -1.0)}, 'compensation': 2.0}
STC_593 = dict(signals=['speed:0'], order=2, theta0=[0, 0, 1, 0, -1.5, 0], q0=100.0,
               param_bounds={'b1': (0.1, 2.0), 'c1': (-3.0, -0.1)}, controller='two_step', horizon=2,
               rho1=0.025, compensation=10.0, deadzone_eps=1e-4)


def _stc_study(settings: dict, yref: float, duration_s: float, n_cyc: int, variants: dict,
               published: dict, keep_key: str, keep: dict | None, ref: dict) -> dict[str, Any]:
    lim = _Limits(SMIB)
    keys = ('delta_rad', 'omega_pu', 'It_pu', 'Vt_pu')
    cases: dict[str, Any] = {}
    runs = {}
    r = simulate(SMIB, smib_fault(n_cyc), duration_s, extra_keys=keys)
    cases['none'] = smib_metrics(r, ref, n_cyc / 60.0)
    runs['none'] = r
    for name, extra in variants.items():
        params = {**settings, **extra, 'yref': [yref]}
        ctrl = make_stc(lim, **params)
        r = simulate(SMIB, smib_fault(n_cyc), duration_s, controller=ctrl, extra_keys=keys)
        m = smib_metrics(r, ref, n_cyc / 60.0)
        if r.diagnostics:
            d = r.diagnostics
            m['theta_final'] = [d[-1][f'theta_0_{p}'] for p in bm.param_names(params['order'])]
            m['trace_q_initial'] = float(d[0]['trace_0'])
            m['trace_q_final'] = float(d[-1]['trace_0'])
            m['b1_c1_in_bounds'] = bool(all(0.1 - 1e-12 <= x['theta_0_b1'] <= 2.0 + 1e-12 and
                                            -3.0 - 1e-12 <= x['theta_0_c1'] <= -0.1 + 1e-12 for x in d))
        m['settings_changed_from_published'] = {k: ({kk: list(vv) for kk, vv in v.items()}
                                                     if isinstance(v, dict) else v)
                                                 for k, v in extra.items()}
        cases[name] = m
        runs[name] = r
    if keep is not None:
        keep[keep_key] = runs
    return {'cases': cases, 'settings': {'used': {k: (list(v) if isinstance(v, tuple) else v)
                                                  for k, v in settings.items() if k != 'param_bounds'}
                                         | {'param_bounds': {k: list(v) for k, v in
                                                             settings['param_bounds'].items()},
                                            'yref': yref},
                                         'published': published, 'post_fault_reference': ref}}


def study_592(duration_s: float = 10.0, keep: dict | None = None, settings: dict | None = None,
              ref: dict | None = None) -> dict[str, Any]:
    ref = ref or smib_post_fault_reference()
    return _stc_study(settings or STC_592, ref['It_pu'], duration_s, 7,
                      {'stc': RETUNE_592, 'stc_published': {}}, PUBLISHED['5.9.2'], '5.9.2', keep, ref)


def study_593(duration_s: float = 10.0, keep: dict | None = None, settings: dict | None = None,
              ref: dict | None = None) -> dict[str, Any]:
    ref = ref or smib_post_fault_reference()
    return _stc_study(settings or STC_593, 1.0, duration_s, 7,
                      {'stc': {}, 'stc_delayed': {'measurement_delay': 1, 'computation_delay': 1},
                       'stc_ngpc': {'controller': 'ngpc', 'ngpc_max_iter': 20},
                       'stc_newton': {'controller': 'two_step_newton'}},
                      PUBLISHED['5.9.3'], '5.9.3', keep, ref)


# ---------------------------------------------------------------------------------- 5.9.4
def _theta0_594(order: int) -> list[float]:
    th = [0.0] * (3 * order)
    th[bm.param_index('b1', order)] = 1.0
    return th


STC_594 = dict(signals=['rel_angle:0', 'rel_angle:1', 'rel_angle:2'], order=4, theta0=_theta0_594(4),
               q0=10.0, controller='one_step', horizon=1, rho1=0.5, compensation=1.0,
               deadzone_eps=1e-4)


def mm_metrics(run: Run, clear_s: float) -> dict[str, Any]:
    """Four-machine metrics on the speed deviations from machine 1. ``stable``: in synchronism, and
    the last second's speed deviations are inside 2x the settling band and at most 10 % of the
    first post-fault swing (a decaying oscillation; small angle ringing of machine 2 may remain)."""
    t = run.t_s
    w = run.speeds
    ra = run.rel_angles
    last = t >= t[-1] - 1.0
    dev = w - w[:, [0]]
    first = (t > clear_s) & (t <= clear_s + 2.0)
    tail = float(np.max(np.abs(dev[last]))) if last.any() else math.inf
    head = float(np.max(np.abs(dev[first]))) if first.any() else math.inf
    stable = bool(not run.lost_synchronism and tail < 2 * SPEED_BAND_PU and tail < 0.1 * head)
    out: dict[str, Any] = {
        'stable': stable,
        'lost_synchronism': bool(run.lost_synchronism),
        'settling_s': metrics.settling_time(t, dev[:, 1:], 0.0, SPEED_BAND_PU) if stable else None,
        'settling_per_machine_s': ([metrics.settling_time(t, dev[:, i], 0.0, SPEED_BAND_PU)
                                    for i in range(1, w.shape[1])] if stable else None),
        'control_energy': metrics.control_energy(run.u, H_S),
        'time_at_limit_s': metrics.time_at_limit(run.u, run.u_min, run.u_max, H_S),
        'peak_rel_angle_deg': [float(v) for v in np.degrees(np.max(np.abs(ra - ra[0]), axis=0))],
        'final_angle_ripple_deg': [float(v) for v in np.degrees(np.ptp(ra[last], axis=0))],
        'final_speed_dev_max_pu': tail,
        'first_swing_speed_dev_max_pu': head,
        'duration_s': float(t[-1]),
    }
    if run.diagnostics:
        ms = np.array([dd.get('solve_ms', math.nan) for dd in run.diagnostics])
        out['stc_step_ms_median'] = float(np.nanmedian(ms))
        out['stc_step_ms_p99'] = float(np.nanpercentile(ms, 99))
        out['regularization_resets'] = int(run.diagnostics[-1].get('regularization_resets', 0))
    return out


def study_594(duration_s: float = 15.0, keep: dict | None = None, settings: dict | None = None,
              buses: Sequence[int] = (4, 2), lower_orders: Sequence[int] = (2,)) -> dict[str, Any]:
    settings = settings or STC_594
    lim = _Limits(FOUR)
    pre = make_simulator(FOUR, Scenario(duration_s=0.0), h_s=H_S).reset()
    yref = [float(v) for v in pre.rel_angles_rad]   # no line switching: post-fault = pre-fault point
    cases: dict[str, Any] = {}
    runs = {}
    for bus in buses:
        ev = (Fault.cycles(bus, 2),)
        sfx = '' if bus == buses[0] else f'_gen{bus}'
        r = simulate(FOUR, ev, duration_s)
        cases['none' + sfx] = mm_metrics(r, 2 / 60)
        runs['none' + sfx] = r
        ctrl = make_stc(lim, **{**settings, 'yref': yref})
        r = simulate(FOUR, ev, duration_s, controller=ctrl)
        cases['stc' + sfx] = mm_metrics(r, 2 / 60)
        runs['stc' + sfx] = r
        if bus == buses[0]:
            for order in lower_orders:      # the text: orders 2 and 3 stabilize but damp poorly
                low = {**settings, 'order': order, 'theta0': _theta0_594(order), 'yref': yref}
                r = simulate(FOUR, ev, duration_s, controller=make_stc(lim, **low))
                cases[f'stc_order{order}'] = mm_metrics(r, 2 / 60)
    if keep is not None:
        keep['5.9.4'] = runs
    used = {k: (list(v) if isinstance(v, tuple) else v) for k, v in settings.items()}
    return {'cases': cases, 'settings': {'used': used | {'yref': yref, 'fault_buses': list(buses)},
                                         'published': PUBLISHED['5.9.4']}}


# ---------------------------------------------------------------------------------- figures
def plot_smib(runs: dict[str, Run], title: str, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    for name, r in runs.items():
        ax[0, 0].plot(r.t_s, np.degrees(r.extra['delta_rad']), label=name)
        ax[0, 1].plot(r.t_s, r.extra['omega_pu'], label=name)
        ax[1, 0].plot(r.t_s, r.extra['It_pu'], label=name)
        ax[1, 1].step(r.t_s, r.u[:len(r.t_s)], where='post', label=name)
    ax[0, 0].set_ylabel('rotor angle (deg)')
    ax[0, 1].set_ylabel('speed (p.u.)')
    ax[1, 0].set_ylabel('armature current (p.u.)')
    ax[1, 1].set_ylabel('TCSC u (p.u. susceptance)')
    for a in ax[1]:
        a.set_xlabel('time (s)')
    ax[0, 0].set_ylim(0, 360)
    ax[0, 1].set_ylim(0.97, 1.05)
    ax[0, 0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_parameters(run: Run, order: int, title: str, path: str, machine: int = 0) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    d = run.diagnostics
    t = run.t_s[:len(d)]
    names = bm.param_names(order)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for p in names:
        ax[0].plot(t, [x[f'theta_{machine}_{p}'] for x in d], label=p)
    ax[0].set_xlabel('time (s)')
    ax[0].set_ylabel('estimate')
    ax[0].legend(fontsize=7, ncol=3)
    ax[1].plot(t, [x[f'trace_{machine}'] for x in d])
    ax[1].set_xlabel('time (s)')
    ax[1].set_ylabel('trace of Q')
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_multimachine(runs: dict[str, Run], title: str, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for name, r in runs.items():
        for i in range(r.rel_angles.shape[1]):
            ax[0].plot(r.t_s, np.degrees(r.rel_angles[:, i]), label=f'{name} d{i + 2}1')
            ax[1].plot(r.t_s, r.speeds[:, i + 1], label=f'{name} w{i + 2}')
        ax[2].step(r.t_s, r.u[:len(r.t_s)], where='post', label=name)
    ax[0].set_ylabel('relative angle (deg)')
    ax[1].set_ylabel('speed (p.u.)')
    ax[2].set_ylabel('TCSC u (p.u.)')
    ax[2].set_xlabel('time (s)')
    ax[0].legend(fontsize=7, ncol=2)
    ax[2].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_figures(keep: dict, out_dir: str) -> list[str]:
    import os

    os.makedirs(out_dir, exist_ok=True)
    files = []
    if '5.9.1' in keep:
        for n_cyc in (7, 8):
            sel = {k: v for k, v in keep['5.9.1'].items() if k.endswith(f'_{n_cyc}c')}
            p = os.path.join(out_dir, f'fig5_9_1_{n_cyc}cycles.png')
            plot_smib(sel, f'5.9.1: fixed linear vs bilinear one-step control, {n_cyc}-cycle fault', p)
            files.append(p)
    for key, order, label in (('5.9.2', 2, 'armature-current feedback'), ('5.9.3', 2, 'rotor-speed feedback')):
        if key in keep:
            p = os.path.join(out_dir, f'fig{key.replace(".", "_")}_response.png')
            plot_smib(keep[key], f'{key}: bilinear STC, {label}', p)
            files.append(p)
            for name, r in keep[key].items():
                if r.diagnostics:
                    p = os.path.join(out_dir, f'fig{key.replace(".", "_")}_{name}_parameters.png')
                    plot_parameters(r, order, f'{key} {name}: parameter estimates and trace of Q', p)
                    files.append(p)
    if '5.9.4' in keep:
        for sfx in ('', '_gen2'):
            sel = {k: v for k, v in keep['5.9.4'].items() if k.endswith(sfx) and (sfx or '_gen' not in k)}
            if sel:
                p = os.path.join(out_dir, f'fig5_9_4{sfx}_response.png')
                plot_multimachine(sel, f'5.9.4: four-machine detailed plant, 2-cycle fault{sfx}', p)
                files.append(p)
        r = keep['5.9.4'].get('stc')
        if r is not None and r.diagnostics:
            for j in range(3):
                p = os.path.join(out_dir, f'fig5_9_4_parameters_machine{j + 2}.png')
                plot_parameters(r, 4, f'5.9.4: machine {j + 2} model estimates and trace of Q', p, machine=j)
                files.append(p)
    return files


# ---------------------------------------------------------------------------------- CLI
def run_all(keys: Sequence[str] | None = None, out_dir: str | None = None,
            scan: bool = True) -> dict[str, Any]:
    keys = list(keys or STUDIES)
    keep: dict = {}
    studies: dict[str, Any] = {}
    details: dict[str, Any] = {}
    ref = smib_post_fault_reference() if any(k in keys for k in ('5.9.2', '5.9.3')) else None
    for k in keys:
        t0 = time.perf_counter()
        if k == '5.9.1':
            res = study_591(scan=scan, keep=keep)
        elif k == '5.9.2':
            res = study_592(keep=keep, ref=ref)
        elif k == '5.9.3':
            res = study_593(keep=keep, ref=ref)
        else:
            res = study_594(keep=keep)
        studies[k] = res.pop('cases')
        res['wall_s'] = time.perf_counter() - t0
        details[k] = res
    result = {'studies': studies, 'details': details,
              'plants': {'5.9.1': SMIB, '5.9.2': SMIB, '5.9.3': SMIB, '5.9.4': FOUR}}
    if out_dir:
        result['figures'] = write_figures(keep, out_dir)
    return result


def _fmt(v) -> str:
    if v is None:
        return '   -  '
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return f'{v:.3g}'
    return str(v)


def format_table(result: dict) -> str:
    lines = [f'{"study":<7}{"case":<14}{"stable":<8}{"settle_s":>9}{"energy":>10}{"at_lim_s":>9}'
             f'{"peak_deg":>10}']
    for key, cases in result['studies'].items():
        for name, m in cases.items():
            peak = m.get('peak_angle_deg', m.get('peak_rel_angle_deg'))
            if isinstance(peak, list):
                peak = max(peak)
            lines.append(f'{key:<7}{name:<14}{_fmt(m["stable"]):<8}{_fmt(m["settling_s"]):>9}'
                         f'{_fmt(m["control_energy"]):>10}{_fmt(m["time_at_limit_s"]):>9}{_fmt(peak):>10}')
    return '\n'.join(lines)


def _main(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    out = None if args.no_figures else args.out
    result = run_all(keys=args.study or None, out_dir=out, scan=not args.no_scan)
    result['wall_time_s'] = time.perf_counter() - t0
    if args.json:
        print(json.dumps(result, allow_nan=False, default=float))
    else:
        print(format_table(result))
        if out:
            print(f'figures in {out}/')
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser('chapter5', help='Chapter 5: bilinear self-tuning control studies 5.9.1-5.9.4',
                              description=__doc__.splitlines()[0])
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--out', default='chapter5_figures', metavar='DIR',
                   help='directory for the PNG figures (default: ./chapter5_figures)')
    p.add_argument('--no-figures', action='store_true', help='do not write figures')
    p.add_argument('--no-scan', action='store_true', help='skip the 5.9.1 rho1 scan')
    p.add_argument('--study', action='append', choices=list(STUDIES), help='run only this study (repeatable)')
    p.set_defaults(func=_main)
