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

Modules: ``chapter5_smib`` (5.9.1-5.9.3 and what 5.9.4 shares), ``chapter5_four_machine`` (5.9.4),
``chapter5_claims`` (the round-off ensemble and the claims table); this module re-exports their
public names and holds the figures and the command line.

Round-off: every study takes ``member`` (``tcsc_sim.routines.ensemble.Member``: fault-duration and initial-angle
perturbations). ``ensemble_runs`` reruns the studies over an ensemble (leaves: lists aligned with the
members), ``ensemble_claims`` / ``ensemble_markdown`` judge each claim of the text over it
(reproduced / not reproduced / fragile, with the spread); ``--ensemble`` on the command line.
"""
from __future__ import annotations

import argparse
import time
from typing import Any, Sequence

import numpy as np

from tcsc_control.stc import bilinear_model as bm
from tcsc_control.study.chapter5_claims import (ABOUT, MARGIN, ROUND_OFF_3,  # noqa: F401
                                                SCAN_POINT, STUDIES, ensemble_claims,
                                                ensemble_markdown, ensemble_runs, member_record,
                                                within)
from tcsc_control.study.chapter5_four_machine import (FOUR_MACHINE_DETAILED,  # noqa: F401
                                                      FOUR_MACHINE_DETAILED_TCSC67,
                                                      STC_5_9_4_SETTINGS, mm_metrics,
                                                      reproduce_sec_5_9_4)
from tcsc_control.study.chapter5_smib import (H_S, PUBLISHED, RETUNED_5_9_2_SETTINGS,  # noqa: F401
                                              SMIB, STC_5_9_2_SETTINGS, STC_5_9_3_SETTINGS,
                                              PlantLimits, command, fit_arx,
                                              identification_experiment, reproduce_sec_5_9_1,
                                              reproduce_sec_5_9_2, reproduce_sec_5_9_3, simulate,
                                              smib_fault, smib_metrics, smib_post_fault_reference)
from tcsc_control.study.cli import add_study, print_result
from tcsc_sim.routines.ensemble import NOMINAL, Member
from tcsc_sim.simulator import Trajectory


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
    print_result(result, args.json, format_table, out, allow_nan=False, default=float)
    return 0


def register(subparsers) -> None:
    p = add_study(subparsers, 'chapter5',
                  help='Chapter 5: bilinear self-tuning control studies 5.9.1-5.9.4', doc=__doc__,
                  run=_run, ensemble=_ensemble, markdown=ensemble_markdown,
                  ensemble_help='run the studies over the round-off ensemble '
                                '(tcsc_sim.routines.ensemble.ROUND_OFF) and print the claims table '
                                '(markdown), or with --json the raw per-member results')
    p.add_argument('--out', default='chapter5_figures', metavar='DIR',
                   help='directory for the PNG figures (default: ./chapter5_figures)')
    p.add_argument('--no-figures', action='store_true', help='do not write figures')
    p.add_argument('--no-scan', action='store_true', help='skip the 5.9.1 rho1 scan')
    p.add_argument('--study', action='append', choices=list(STUDIES), help='run only this study (repeatable)')
    p.add_argument('--four-case', default=FOUR_MACHINE_DETAILED, metavar='CASE',
                   help=f'detailed four-machine plant of 5.9.4 (default {FOUR_MACHINE_DETAILED}; the first '
                        f"version's TCSC placement: {FOUR_MACHINE_DETAILED_TCSC67})")
