"""Chapter 5 on the detailed SMIB: Sec 5.9.1 (fixed linear vs bilinear models, one-step controller
(5.37)), 5.9.2 (STC with armature-current feedback) and 5.9.3 (STC with rotor-speed feedback).

Also what the four-machine study (``chapter5_four_machine``, Sec 5.9.4) shares with them: the
control period ``H_S``, one run (``simulate``: ``tcsc_sim.simulator.run_closed_loop``), the
published settings ``PUBLISHED`` and ``PlantLimits``. ``tcsc_study chapter5`` (``chapter5``) runs them.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from tcsc_control.stc import bilinear_model as bm
from tcsc_control.stc.self_tuning import make_stc
from tcsc_control.study.contingencies import smib_terminal_fault
from tcsc_sim.routines import metrics
from tcsc_sim.routines.ensemble import NOMINAL, Member
from tcsc_sim.events import LineTrip, Scenario
from tcsc_sim.routines.latency import latency_summary
from tcsc_sim.simulator import OpenLoop, Trajectory, make_simulator, run_closed_loop

SMIB = 'smib_detailed'
H_S = 1.0 / 60.0
TRIP = (1, 2)                   # the plain parallel line of the detailed SMIB
#: the detailed SMIB's extra signals the studies use (rotor angle, speed, armature current, terminal voltage)
SMIB_SIGNALS = ('delta_rad', 'omega_pu', 'It_pu', 'Vt_pu')
SPEED_BAND_PU = 1e-3            # settling band on the speed deviation (0.06 Hz)
ANGLE_BAND_RAD = math.radians(1.0)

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
        Round-off ensemble member (``tcsc_sim.routines.ensemble``): lengthens every fault of ``events`` by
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
