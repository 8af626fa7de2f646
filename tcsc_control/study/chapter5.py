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

Round-off: every study takes ``member`` (``tcsc_sim.ensemble.Member``: fault-duration and initial-angle
perturbations). ``ensemble_runs`` reruns the studies over an ensemble (leaves: lists aligned with the
members), ``ensemble_claims`` / ``ensemble_markdown`` judge each claim of the text over it
(reproduced / not reproduced / fragile, with the spread); ``--ensemble`` on the command line.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any, Sequence

import numpy as np

from tcsc_control.stc import bilinear_model as bm
from tcsc_control.stc.self_tuning import make_stc
from tcsc_control.study.cli import add_study
from tcsc_sim import metrics
from tcsc_sim.ensemble import (FRAGILE, NOMINAL, ROUND_OFF, Member, kernel_path, ordering, spread,
                               verdict)
from tcsc_sim.events import Fault, LineTrip, Scenario
from tcsc_sim.latency import latency_summary
from tcsc_sim.simulator import OpenLoop, Trajectory, make_simulator, run_closed_loop
from tcsc_control.study.contingencies import smib_terminal_fault

SMIB = 'smib_detailed'
FOUR_MACHINE_DETAILED = 'four_machine_detailed'
#: the same plant on the first version's network (TCSC on 6-7, ±0.5 p.u., over-compensating)
FOUR_MACHINE_DETAILED_TCSC67 = 'four_machine_detailed_tcsc67'
H_S = 1.0 / 60.0
TRIP = (1, 2)                   # the plain parallel line of the detailed SMIB
#: the detailed SMIB's extra signals the studies use (rotor angle, speed, armature current, terminal voltage)
SMIB_SIGNALS = ('delta_rad', 'omega_pu', 'It_pu', 'Vt_pu')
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
def simulate(case: str, events: Sequence, duration_s: float, controller: Any | None = None,
             member: Member = NOMINAL) -> Trajectory:
    """One run on ``case`` at the control period ``H_S``: ``run_closed_loop``, stopped at loss of
    synchronism.

    Parameters
    ----------
    case : str
        Built-in plant name (``SMIB`` or a detailed four-machine case).
    events : sequence
        Scenario events (``tcsc_control.study.contingencies``).
    duration_s : float
        Simulated time.
    controller : object, optional
        A controller (``compute``/``reset``/``diagnostics``), an ``OpenLoop`` command sequence, or
        None (nominal compensation).
    member : Member
        Round-off ensemble member (``tcsc_sim.ensemble``): lengthens every fault of ``events`` by
        its fault offset and adds its initial-angle offsets to the plant's initial state.

    Returns
    -------
    Trajectory
        ``u_pu[:, 0]`` the (first) TCSC command, ``extra`` the plant's extra signals
        (``delta_rad``, ``omega_pu``, ``It_pu``, ``Vt_pu`` on the SMIB).
    """
    scenario = member.scenario(Scenario(events=tuple(events), duration_s=duration_s))
    sim = member.apply(make_simulator(case, scenario, h_s=H_S))
    return run_closed_loop(sim, controller, duration_s, stop_on_loss=True)


def command(run: Trajectory) -> np.ndarray:
    """The first TCSC's command per sample (the last entry repeats the one before)."""
    return run.u_pu[:, 0]


def smib_fault(n_cycles: float) -> tuple:
    """A terminal fault of ``n_cycles`` on the detailed SMIB, cleared by opening line 1-2
    (``tcsc_control.study.contingencies``: ``smib_7c``, ``smib_8c``)."""
    return smib_terminal_fault(n_cycles, trip_line=TRIP)


def smib_post_fault_reference(duration_s: float = 40.0, member: Member = NOMINAL) -> dict[str, float]:
    """Post-fault equilibrium (one line, u = 0): the SMIB after a plain trip of line 1-2, settled."""
    r = simulate(SMIB, (LineTrip(*TRIP, 0.0),), duration_s, member=member)
    last = slice(-60, None)
    ref = {k: float(np.mean(r.extra[k][last])) for k in SMIB_SIGNALS}
    ref['residual_speed_pu'] = float(np.max(np.abs(r.extra['omega_pu'][last] - 1.0)))
    return ref


def smib_metrics(run: Trajectory, ref: dict[str, float], clear_s: float) -> dict[str, Any]:
    """stable / settling / energy / limits for one SMIB run (angles deviation from the post-fault value)."""
    t = run.t_s
    u = command(run)
    u_min, u_max = float(run.u_min[0]), float(run.u_max[0])
    lost = not run.stable
    w = run.extra['omega_pu']
    d = run.extra['delta_rad']
    last = t >= t[-1] - 1.0
    stable = bool(not lost and np.max(np.abs(w[last] - 1.0)) < SPEED_BAND_PU
                  and np.ptp(d[last]) < math.radians(2.0))
    out: dict[str, Any] = {
        'stable': stable,
        'lost_synchronism': bool(lost),
        'settling_s': metrics.settling_time(t, w, 1.0, SPEED_BAND_PU) if stable else None,
        'settling_angle_s': (metrics.settling_time(t, d, float(np.mean(d[last])), ANGLE_BAND_RAD)
                             if stable else None),
        'control_energy': metrics.control_energy(u, H_S),
        'time_at_limit_s': metrics.time_at_limit(u, u_min, u_max, H_S),
        'peak_angle_deg': float(np.degrees(np.max(d))),
        'final_angle_offset_deg': float(np.degrees(np.mean(d[last]) - ref['delta_rad'])),
        'final_u': float(np.mean(u[last])),
        'final_speed_offset_pu': float(np.mean(w[last]) - 1.0),
        'duration_s': float(t[-1]),
    }
    after = (t > clear_s) & (u[:len(t)] >= u_max - 1e-9)
    if after.any():   # first time the capacitor leaves its ceiling after having reached it
        k0 = int(np.flatnonzero(after)[0])
        below = np.flatnonzero(u[k0:len(t)] < u_max - 1e-9)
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
        step_ms = latency_summary(dd.get('solve_ms', math.nan) for dd in run.diagnostics)
        out['stc_step_ms_median'] = step_ms['median']
        out['stc_step_ms_p99'] = step_ms['p99']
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


def identification_experiment(delta_ref: float, duration_s: float = 15.0,
                              member: Member = NOMINAL) -> list[tuple[np.ndarray, np.ndarray]]:
    """Open-loop runs on the detailed SMIB with random-switching TCSC excitation (started 0.2 s
    after the event); returns (y = delta - delta_ref, u) pairs of the runs that stayed in step."""
    data = []
    n = int(round(duration_s / H_S))
    for n_cyc, levels, seed in IDENT_EXPERIMENTS:
        seq = _excitation(levels, seed, n)
        events = smib_fault(n_cyc) if n_cyc else (LineTrip(*TRIP, 0.0),)
        excitation = OpenLoop(lambda k, s, seq=seq: seq[k] if s.t_s > 0.2 else 0.0)
        r = simulate(SMIB, events, duration_s, controller=excitation, member=member)
        if r.stable:
            data.append((r.extra['delta_rad'] - delta_ref, command(r)))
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


class PlantLimits:
    """The few simulator attributes the STC factory reads (to build controllers before a run)."""

    def __init__(self, case: str) -> None:
        sim = make_simulator(case, Scenario(duration_s=0.0), h_s=H_S)
        self.u_min, self.u_max, self.n_tcsc, self.h_s = sim.u_min, sim.u_max, sim.n_tcsc, sim.h_s


# rho1 scaled so that rho1 / b1^2 equals the text's 0.1 / 0.43793^2 = 0.52 with this plant's identified
# b1 (the text's u is a reactance in other units): rho1 = 0.52 * b1^2 (computed in reproduce_sec_5_9_1).
RHO1_OVER_B1SQ = 0.1 / 0.43793 ** 2
SCAN_RHO = (1e-4, 1e-3, 3e-3, 1e-2)
SCAN_CYCLES = (7, 8, 10, 12, 15)


def reproduce_sec_5_9_1(duration_s: float = 6.0, scan: bool = True, keep: dict | None = None,
              member: Member = NOMINAL, ref: dict | None = None,
              scan_rho: Sequence[float] = SCAN_RHO,
              scan_cycles: Sequence[int] = SCAN_CYCLES) -> dict[str, Any]:
    """5.9.1 under ``member``: the post-fault reference (unless given), the identification runs and
    every closed-loop run see the member's perturbation."""
    ref = ref or smib_post_fault_reference(member=member)
    data = identification_experiment(ref['delta_rad'], member=member)
    lin, rms_lin = fit_arx(data, bilinear=False)
    bil, rms_bil = fit_arx(data, bilinear=True)
    lim = PlantLimits(SMIB)
    cases: dict[str, Any] = {}
    runs = {}
    rho1 = RHO1_OVER_B1SQ * lin[2] ** 2
    for n_cyc in (7, 8):
        for name, theta in (('none', None), ('linear', lin), ('bilinear', bil)):
            ctrl = _fixed_model_controller(lim, theta, rho1, ref['delta_rad']) if theta else None
            r = simulate(SMIB, smib_fault(n_cyc), duration_s, controller=ctrl,
                         member=member)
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
                'note': 'the printed (5.75) of Sec 5.9.1 taken literally: unstable poles, not usable'},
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
                     controller=_fixed_model_controller(lim, c2only, rho1, ref['delta_rad']),
                     member=member)
        out['bilinear_c2_only_cases'][f'{n_cyc}c'] = smib_metrics(r, ref, n_cyc / 60.0)
    if scan:
        table = {}
        for rho in scan_rho:
            for name, theta in (('linear', lin), ('bilinear', bil)):
                row = {}
                for n_cyc in scan_cycles:
                    r = simulate(SMIB, smib_fault(n_cyc), duration_s,
                                 controller=_fixed_model_controller(lim, theta, rho, ref['delta_rad']),
                                 member=member)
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
STC_5_9_2_SETTINGS = dict(signals=['extra:It_pu'], order=2, theta0=[0, 0, 1, 0, -1.5, 0], q0=2.0,
               param_bounds={'b1': (0.1, 2.0), 'c1': (-3.0, -0.1)}, controller='two_step', horizon=2,
               rho1=6.0, compensation=0.5, deadzone_eps=1e-4, prefilter=(0.2, 0.05))
# Retuned for this plant (the published bounds let RLS find the physically immediate dIt/du > 0,
# b0 = b1 + c1 It > 0, and the two-step controller then lowers the compensation during the forward
# swing to lower the current, which loses synchronism): bounds that keep b0 < 0 over the text's
# signal range It > 0.5, and zeta = 2.
RETUNED_5_9_2_SETTINGS = {'param_bounds': {'b1': (0.1, 0.5), 'c1': (-3.0, -1.0)}, 'compensation': 2.0}
STC_5_9_3_SETTINGS = dict(signals=['speed:0'], order=2, theta0=[0, 0, 1, 0, -1.5, 0], q0=100.0,
               param_bounds={'b1': (0.1, 2.0), 'c1': (-3.0, -0.1)}, controller='two_step', horizon=2,
               rho1=0.025, compensation=10.0, deadzone_eps=1e-4)


def _stc_study(settings: dict, yref: float, duration_s: float, n_cyc: int, variants: dict,
               published: dict, keep_key: str, keep: dict | None, ref: dict,
               member: Member = NOMINAL) -> dict[str, Any]:
    lim = PlantLimits(SMIB)
    cases: dict[str, Any] = {}
    runs = {}
    r = simulate(SMIB, smib_fault(n_cyc), duration_s, member=member)
    cases['none'] = smib_metrics(r, ref, n_cyc / 60.0)
    runs['none'] = r
    for name, extra in variants.items():
        params = {**settings, **extra, 'yref': [yref]}
        ctrl = make_stc(lim, **params)
        r = simulate(SMIB, smib_fault(n_cyc), duration_s, controller=ctrl,
                     member=member)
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


def reproduce_sec_5_9_2(duration_s: float = 10.0, keep: dict | None = None, settings: dict | None = None,
              ref: dict | None = None, member: Member = NOMINAL) -> dict[str, Any]:
    ref = ref or smib_post_fault_reference(member=member)
    return _stc_study(settings or STC_5_9_2_SETTINGS, ref['It_pu'], duration_s, 7,
                      {'stc': RETUNED_5_9_2_SETTINGS, 'stc_published': {}}, PUBLISHED['5.9.2'], '5.9.2', keep, ref,
                      member=member)


def reproduce_sec_5_9_3(duration_s: float = 10.0, keep: dict | None = None, settings: dict | None = None,
              ref: dict | None = None, member: Member = NOMINAL) -> dict[str, Any]:
    ref = ref or smib_post_fault_reference(member=member)
    return _stc_study(settings or STC_5_9_3_SETTINGS, 1.0, duration_s, 7,
                      {'stc': {}, 'stc_delayed': {'measurement_delay': 1, 'computation_delay': 1},
                       'stc_ngpc': {'controller': 'ngpc', 'ngpc_max_iter': 20},
                       'stc_newton': {'controller': 'two_step_newton'}},
                      PUBLISHED['5.9.3'], '5.9.3', keep, ref, member=member)


# ---------------------------------------------------------------------------------- 5.9.4
def _theta0_594(order: int) -> list[float]:
    th = [0.0] * (3 * order)
    th[bm.param_index('b1', order)] = 1.0
    return th


STC_5_9_4_SETTINGS = dict(signals=['rel_angle:0', 'rel_angle:1', 'rel_angle:2'], order=4, theta0=_theta0_594(4),
               q0=10.0, controller='one_step', horizon=1, rho1=0.5, compensation=1.0,
               deadzone_eps=1e-4)


def mm_metrics(run: Trajectory, clear_s: float) -> dict[str, Any]:
    """Four-machine metrics on the speed deviations from machine 1. ``stable``: in synchronism, and
    the last second's speed deviations are inside 2x the settling band and at most 10 % of the
    first post-fault swing (a decaying oscillation; small angle ringing of machine 2 may remain)."""
    t = run.t_s
    w = run.speeds_pu
    ra = run.rel_angles_rad
    u = command(run)
    u_min, u_max = float(run.u_min[0]), float(run.u_max[0])
    lost = not run.stable
    last = t >= t[-1] - 1.0
    dev = w - w[:, [0]]
    first = (t > clear_s) & (t <= clear_s + 2.0)
    tail = float(np.max(np.abs(dev[last]))) if last.any() else math.inf
    head = float(np.max(np.abs(dev[first]))) if first.any() else math.inf
    stable = bool(not lost and tail < 2 * SPEED_BAND_PU and tail < 0.1 * head)
    out: dict[str, Any] = {
        'stable': stable,
        'lost_synchronism': bool(lost),
        'settling_s': metrics.settling_time(t, dev[:, 1:], 0.0, SPEED_BAND_PU) if stable else None,
        'settling_per_machine_s': ([metrics.settling_time(t, dev[:, i], 0.0, SPEED_BAND_PU)
                                    for i in range(1, w.shape[1])] if stable else None),
        'control_energy': metrics.control_energy(u, H_S),
        'time_at_limit_s': metrics.time_at_limit(u, u_min, u_max, H_S),
        'peak_rel_angle_deg': [float(v) for v in np.degrees(np.max(np.abs(ra - ra[0]), axis=0))],
        'final_angle_ripple_deg': [float(v) for v in np.degrees(np.ptp(ra[last], axis=0))],
        'final_speed_dev_max_pu': tail,
        'first_swing_speed_dev_max_pu': head,
        'duration_s': float(t[-1]),
    }
    if run.diagnostics:
        step_ms = latency_summary(dd.get('solve_ms', math.nan) for dd in run.diagnostics)
        out['stc_step_ms_median'] = step_ms['median']
        out['stc_step_ms_p99'] = step_ms['p99']
        out['regularization_resets'] = int(run.diagnostics[-1].get('regularization_resets', 0))
    return out


def reproduce_sec_5_9_4(duration_s: float = 15.0, keep: dict | None = None, settings: dict | None = None,
              buses: Sequence[int] = (4, 2), lower_orders: Sequence[int] = (2,),
              member: Member = NOMINAL, case: str = FOUR_MACHINE_DETAILED) -> dict[str, Any]:
    """Sec 5.9.4 on the detailed four-machine plant ``case`` (the bundled TCSC placement by default;
    ``FOUR_MACHINE_DETAILED_TCSC67`` for the first version's)."""
    settings = settings or STC_5_9_4_SETTINGS
    lim = PlantLimits(case)
    pre = make_simulator(case, Scenario(duration_s=0.0), h_s=H_S).reset()
    yref = [float(v) for v in pre.rel_angles_rad]   # no line switching: post-fault = pre-fault point
    cases: dict[str, Any] = {}
    runs = {}
    for bus in buses:
        ev = (Fault.cycles(bus, 2),)
        sfx = '' if bus == buses[0] else f'_gen{bus}'
        r = simulate(case, ev, duration_s, member=member)
        cases['none' + sfx] = mm_metrics(r, 2 / 60)
        runs['none' + sfx] = r
        ctrl = make_stc(lim, **{**settings, 'yref': yref})
        r = simulate(case, ev, duration_s, controller=ctrl, member=member)
        cases['stc' + sfx] = mm_metrics(r, 2 / 60)
        runs['stc' + sfx] = r
        if bus == buses[0]:
            for order in lower_orders:      # the text: orders 2 and 3 stabilize but damp poorly
                low = {**settings, 'order': order, 'theta0': _theta0_594(order), 'yref': yref}
                r = simulate(case, ev, duration_s, controller=make_stc(lim, **low), member=member)
                cases[f'stc_order{order}'] = mm_metrics(r, 2 / 60)
    if keep is not None:
        keep['5.9.4'] = runs
    used = {k: (list(v) if isinstance(v, tuple) else v) for k, v in settings.items()}
    return {'cases': cases, 'settings': {'used': used | {'yref': yref, 'fault_buses': list(buses)},
                                         'published': PUBLISHED['5.9.4']}}


# ---------------------------------------------------------------------------------- ensemble
# The round-off ensemble (tcsc_sim.ensemble): every study is rerun under each member and each claim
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


def _transpose(records: Sequence[Any]) -> Any:
    """[{a: {b: v0}}, {a: {b: v1}}] -> {a: {b: [v0, v1]}} (leaves aligned with the members)."""
    if isinstance(records[0], dict):
        return {k: _transpose([r[k] for r in records]) for k in records[0]}
    return list(records)


def ensemble_runs(members: Sequence[Member] = ROUND_OFF, studies: Sequence[str] = STUDIES,
                  light: bool = False, four_case: str = FOUR_MACHINE_DETAILED) -> dict:
    """Every study under every member: ``{'members', 'kernel_path', 'runs'}``, JSON-able, with the
    leaves of ``runs`` lists aligned with ``members`` (``tcsc_sim.ensemble.merge_runs`` joins the
    results of processes on different numpy kernel paths).

    ``light`` (the test suite; see ``member_record``) also computes the SMIB post-fault reference
    (a 40 s plain line trip, no fault: the fault members leave it unchanged, the angle members move
    it by ~1e-10) once, under the nominal member, instead of once per member."""
    studies = [k for k in STUDIES if k in studies]
    ref = (smib_post_fault_reference() if light and any(k in studies for k in ('5.9.1', '5.9.2', '5.9.3'))
           else None)
    records = [member_record(m, studies, light, ref=ref, four_case=four_case) for m in members]
    return {'members': [m.name for m in members], 'kernel_path': kernel_path(),
            'four_machine_case': four_case, 'runs': _transpose(records)}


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
    """``tcsc_sim.ensemble.ordering`` with None (never settled / never happened) read as +inf;
    when neither side ever settles the ordering holds in no member (False)."""
    inf = lambda vs: [math.inf if v is None else v for v in vs]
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
    about = lambda x: (x * (1 - ABOUT), x * (1 + ABOUT))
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
    cell = lambda x: str(x).replace('|', '\\|')
    for r in rows:
        lines.append(f"| {cell(r['section'])} | {cell(r['claim'])} | {cell(r['reading'])} "
                     f"| {VERDICT_WORDS[r['verdict']]} | {cell(r['spread'])} |")
    fragile = [r for r in rows if r['verdict'] == FRAGILE]
    listed = '; '.join(f"{r['id']} ({r['spread']})" for r in fragile) if fragile else 'none'
    lines += ['', f'Fragile: {listed}.']
    return '\n'.join(lines)


# ---------------------------------------------------------------------------------- figures
def plot_smib(runs: dict[str, Trajectory], title: str, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    for name, r in runs.items():
        ax[0, 0].plot(r.t_s, np.degrees(r.extra['delta_rad']), label=name)
        ax[0, 1].plot(r.t_s, r.extra['omega_pu'], label=name)
        ax[1, 0].plot(r.t_s, r.extra['It_pu'], label=name)
        ax[1, 1].step(r.t_s, command(r)[:len(r.t_s)], where='post', label=name)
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


def plot_parameters(run: Trajectory, order: int, title: str, path: str, machine: int = 0) -> None:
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


def plot_multimachine(runs: dict[str, Trajectory], title: str, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for name, r in runs.items():
        for i in range(r.rel_angles_rad.shape[1]):
            ax[0].plot(r.t_s, np.degrees(r.rel_angles_rad[:, i]), label=f'{name} d{i + 2}1')
            ax[1].plot(r.t_s, r.speeds_pu[:, i + 1], label=f'{name} w{i + 2}')
        ax[2].step(r.t_s, command(r)[:len(r.t_s)], where='post', label=name)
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
            scan: bool = True, member: Member = NOMINAL) -> dict[str, Any]:
    keys = list(keys or STUDIES)
    keep: dict = {}
    studies: dict[str, Any] = {}
    details: dict[str, Any] = {}
    ref = (smib_post_fault_reference(member=member) if any(k in keys for k in ('5.9.2', '5.9.3'))
           else None)
    for k in keys:
        t0 = time.perf_counter()
        if k == '5.9.1':
            res = reproduce_sec_5_9_1(scan=scan, keep=keep, member=member)
        elif k == '5.9.2':
            res = reproduce_sec_5_9_2(keep=keep, ref=ref, member=member)
        elif k == '5.9.3':
            res = reproduce_sec_5_9_3(keep=keep, ref=ref, member=member)
        else:
            res = reproduce_sec_5_9_4(keep=keep, member=member)
        studies[k] = res.pop('cases')
        res['wall_s'] = time.perf_counter() - t0
        details[k] = res
    result = {'studies': studies, 'details': details,
              'plants': {'5.9.1': SMIB, '5.9.2': SMIB, '5.9.3': SMIB, '5.9.4': FOUR_MACHINE_DETAILED}}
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


def _ensemble(args: argparse.Namespace) -> dict:
    return ensemble_runs(studies=args.study or STUDIES, four_case=args.four_case)


def _run(args: argparse.Namespace) -> int:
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
    p = add_study(subparsers, 'chapter5',
                  help='Chapter 5: bilinear self-tuning control studies 5.9.1-5.9.4', doc=__doc__,
                  run=_run, ensemble=_ensemble, markdown=ensemble_markdown,
                  ensemble_help='run the studies over the round-off ensemble '
                                '(tcsc_sim.ensemble.ROUND_OFF) and print the claims table '
                                '(markdown), or with --json the raw per-member results')
    p.add_argument('--out', default='chapter5_figures', metavar='DIR',
                   help='directory for the PNG figures (default: ./chapter5_figures)')
    p.add_argument('--no-figures', action='store_true', help='do not write figures')
    p.add_argument('--no-scan', action='store_true', help='skip the 5.9.1 rho1 scan')
    p.add_argument('--study', action='append', choices=list(STUDIES), help='run only this study (repeatable)')
    p.add_argument('--four-case', default=FOUR_MACHINE_DETAILED, metavar='CASE',
                   help=f'detailed four-machine plant of 5.9.4 (default {FOUR_MACHINE_DETAILED}; the first '
                        f"version's TCSC placement: {FOUR_MACHINE_DETAILED_TCSC67})")
