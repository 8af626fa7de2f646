"""Chapter 5, Sec 5.9.4: the bilinear STC on the detailed four-machine plant.

A 2-cycle terminal fault at generator 4 (and generator 2), three parallel fourth-order identifiers
(5.2) on the relative angles, the one-step controller (5.37); also second-order models ("orders 2
and 3 stabilize but damp poorly"). ``tcsc_study chapter5`` (``chapter5``) runs it.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from tcsc_control.stc import bilinear_model as bm
from tcsc_control.stc.self_tuning import make_stc
from tcsc_control.study.chapter5_smib import (H_S, PUBLISHED, SPEED_BAND_PU, PlantLimits,
                                              command, simulate)
from tcsc_sim.routines import metrics
from tcsc_sim.routines.ensemble import NOMINAL, Member
from tcsc_sim.events import Fault, Scenario
from tcsc_sim.routines.latency import latency_summary
from tcsc_sim.simulator import Trajectory, make_simulator

FOUR_MACHINE_DETAILED = 'four_machine_detailed'
#: the same plant on the first version's network (TCSC on 6-7, ±0.5 p.u., over-compensating)
FOUR_MACHINE_DETAILED_TCSC67 = 'four_machine_detailed_tcsc67'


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
