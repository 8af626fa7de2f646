"""``tcsc_study`` subcommands of the grid simulator core: powerflow, modes, simulate, cct.

Each takes ``--json`` and then prints exactly one JSON object on stdout (schema in docs/grid-models.md).
The case is ``--case NAME|PATH.yaml`` or a PSS/E pair ``--raw FILE --dyr FILE`` (docs/psse-import.md).
Errors in the input (case, PSS/E files, scenario, controller) print a message on stderr and exit
with code 2.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from typing import Any

import numpy as np

DEFAULT_CASE = 'four_machine'


class UsageError(ValueError):
    """A command-line argument that is malformed or does not fit the case."""


def _trip_line(text: str | None):
    """--trip-line F-T[:CKT] through the one line parser (a malformed line is a usage error)."""
    from tcsc_sim.events import ScenarioError, parse_line

    try:
        return parse_line(text)
    except ScenarioError as exc:
        raise UsageError(f'--trip-line: {exc}') from None


def _params(items: list[str] | None) -> dict[str, Any]:
    import yaml

    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition('=')
        if not sep or not key:
            raise UsageError(f'--param must be KEY=VALUE, got {item!r}')
        out[key] = yaml.safe_load(value)
    return out


def _load(args):
    """The case of ``--case``, or of ``--raw``/``--dyr`` when given (tcsc_sim.case.psse_case_file)."""
    from tcsc_sim.case import load_case

    return load_case(case_argument(args))


def case_argument(args) -> str:
    """``args.case``, or the path of a case YAML for ``--raw FILE --dyr FILE`` (both needed;
    not together with an explicit ``--case``)."""
    from tcsc_sim.case import psse_case_file, with_dynamics

    raw, dyr = getattr(args, 'raw', None), getattr(args, 'dyr', None)
    if raw is None and dyr is None:
        case = args.case if args.case is not None else getattr(args, '_default_case', DEFAULT_CASE)
    elif raw is None or dyr is None:
        raise UsageError('--raw and --dyr go together: the RAW file and its DYR file')
    elif args.case is not None:
        raise UsageError('give either --case or --raw/--dyr, not both')
    else:
        case = psse_case_file(raw, dyr)
    dynamics = getattr(args, 'dynamics', None)
    if dynamics is not None:         # --dynamics full|classical: applied once
        case = with_dynamics(case, dynamics)
        args.case, args.dynamics = case, None
    return case


def _need_multimachine(case, command: str):
    from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase

    if not isinstance(case, ClassicalMultimachineCase):
        raise UsageError(f'{command} needs a multimachine_classical case; {case.name!r} is '
                         f'{getattr(case, "model", type(case).__name__)}')
    return case


def _emit(args, payload: dict, text_lines: list[str]) -> None:
    if args.json:
        json.dump(payload, sys.stdout, allow_nan=False)
        sys.stdout.write('\n')
    else:
        print('\n'.join(text_lines))


def _guard(func):
    def wrapper(args) -> int:
        from tcsc_control.interface import ControllerConfigError
        from tcsc_sim.case import CaseError
        from tcsc_sim.events import ScenarioError

        try:
            return func(args)
        except (CaseError, ScenarioError, ControllerConfigError, UsageError, ValueError) as exc:
            print(f'tcsc_study {args.command}: error: {exc}', file=sys.stderr)
            return 2
    return wrapper


# ------------------------------------------------------------------------------- powerflow
@_guard
def cmd_powerflow(args) -> int:
    from tcsc_sim.grid.powerflow import (build_ybus, bus_injections, line_flows, operating_point,
                                    scheduled_injections, solve_power_flow)

    case = _need_multimachine(_load(args), 'powerflow')
    if args.solve:
        res = solve_power_flow(case)
        V, source, iters = res.V, 'solved', res.iterations
    else:
        V = operating_point(case)
        source, iters = case.initialization, None
    S = bus_injections(build_ybus(case), V)
    sched = scheduled_injections(case)
    buses = [{'bus': b, 'v_pu': float(abs(V[i])), 'angle_deg': float(math.degrees(np.angle(V[i]))),
              'p_pu': float(S[i].real), 'q_pu': float(S[i].imag)}
             for i, b in enumerate(case.bus_numbers)]
    lines = line_flows(case, V)
    gen_buses = {g.bus for g in case.generators}
    slack = case.slack_bus if case.slack_bus is not None else case.generators[case.reference].bus
    mism = [abs(S[i].real - sched[i].real) for i, b in enumerate(case.bus_numbers) if b != slack]
    mism += [abs(S[i].imag - sched[i].imag) for i, b in enumerate(case.bus_numbers)
             if b not in gen_buses]
    payload = {'case': case.name, 'source': source, 'iterations': iters,
               'max_schedule_mismatch_pu': float(max(mism) if mism else 0.0),
               'buses': buses, 'lines': lines}
    text = [f'power flow of {case.name} ({source}); max schedule mismatch '
            f'{payload["max_schedule_mismatch_pu"]:.3e} p.u.',
            f'{"bus":>4} {"V pu":>10} {"angle deg":>10} {"P pu":>10} {"Q pu":>10}']
    text += [f'{r["bus"]:>4} {r["v_pu"]:10.7f} {r["angle_deg"]:10.4f} {r["p_pu"]:10.6f} '
             f'{r["q_pu"]:10.6f}' for r in buses]
    text += [f'{"from":>4} {"to":>4} {"ckt":>3} {"P pu":>10} {"Q pu":>10}']
    text += [f'{r["from"]:>4} {r["to"]:>4} {r["ckt"]:>3} {r["p_pu"]:10.6f} {r["q_pu"]:10.6f}'
             for r in lines]
    _emit(args, payload, text)
    return 0


# ------------------------------------------------------------------------------- modes
@_guard
def cmd_modes(args) -> int:
    from tcsc_sim.routines.linearization import linearize, modes

    case = _need_multimachine(_load(args), 'modes')
    lm = linearize(case, transconductances=not args.no_transconductances,
                   formulation=args.formulation, g_zero_stage=args.g_zero_stage)
    ms = modes(lm)
    payload = {'case': case.name, 'transconductances': not args.no_transconductances,
               'formulation': args.formulation,
               'g_zero_stage': None if not args.no_transconductances else args.g_zero_stage,
               'modes': [m.as_dict() for m in ms],
               'max_real_eigenvalue': float(np.max(np.linalg.eigvals(lm.A).real))}
    text = [f'modes of {case.name} ({args.formulation}, transconductances '
            f'{"off (" + args.g_zero_stage + ")" if args.no_transconductances else "on"})',
            f'{"f Hz":>8} {"zeta":>8}  participation']
    text += [f'{m.freq_hz:8.3f} {m.damping_ratio:8.4f}  ' +
             ', '.join(f'{k} {v:.2f}' for k, v in m.participation.items()) for m in ms]
    _emit(args, payload, text)
    return 0


# ------------------------------------------------------------------------------- simulate
def _scenario(args, duration: float):
    from tcsc_sim.events import Fault, Scenario

    events = []
    if args.fault_bus is not None and args.fault_at >= duration:
        raise UsageError(f'--fault-at {args.fault_at} s is not inside the run (--duration {duration} s)')
    if args.fault_bus is not None:
        events.append(Fault.cycles(args.fault_bus, args.fault_cycles, t_s=args.fault_at,
                                   trip_line=_trip_line(args.trip_line)))
    elif args.trip_line is not None:
        raise UsageError('--trip-line needs --fault-bus (the line opens when the fault clears)')
    return Scenario(tuple(events), duration, name='cli')


def _controller_factory(args):
    from tcsc_control.registry import controller_factory

    if args.controller in (None, 'none') and not args.param:
        return None
    factory = controller_factory(args.controller or 'none')
    params = _params(args.param)
    return lambda sim: factory(sim, **params)


def _sample_period(args) -> float | None:
    """--samples-per-second as a period; None = the case's own control sample."""
    if args.samples_per_second is None:
        return None
    if not args.samples_per_second > 0:
        raise UsageError(f'--samples-per-second must be > 0, got {args.samples_per_second}')
    return 1.0 / args.samples_per_second


def _sim_options(args) -> dict[str, Any]:
    opts: dict[str, Any] = {}
    if args.substeps is not None:
        opts['substeps'] = args.substeps
    if args.method is not None:
        opts['method'] = args.method
    return opts


@_guard
def cmd_simulate(args) -> int:
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    case = _load(args)
    scen = _scenario(args, args.duration)
    h = _sample_period(args)
    try:
        sim = make_simulator(case, scen, h_s=h, **_sim_options(args))
    except TypeError as exc:
        raise UsageError(f'option not supported by the {case.model} plant: {exc}') from None
    factory = _controller_factory(args)
    ctrl = factory(sim) if factory is not None else None
    tr = run_closed_loop(sim, ctrl)
    rel = np.degrees(tr.rel_angles_rad)
    t0 = args.fault_at if args.fault_bus is not None else 0.0
    ids = list(sim.machine_ids)
    if tr.rel_angles_rad.shape[1] == len(ids):     # angles against an infinite bus (SMIB)
        others = ids
    else:
        ref = getattr(case, 'reference', 0)
        others = [m for i, m in enumerate(ids) if i != ref]
    payload = {'case': case.name, 'controller': args.controller or 'none',
               'stable': bool(tr.stable), 'lost_synchronism_at_s': tr.lost_synchronism_at_s,
               'rel_angle_deg': {'machines': others,
                                 'min': rel.min(axis=0).tolist(), 'max': rel.max(axis=0).tolist(),
                                 'final': rel[-1].tolist()},
               'wall_time_s': tr.wall_time_s, 'samples': tr.samples, 'h_s': sim.h_s,
               'clamped_commands': tr.clamped_commands, 'scenario': scen.to_dict()}
    if args.csv:
        with open(args.csv, 'w', newline='', encoding='utf-8') as fh:
            w = csv.writer(fh)
            w.writerow(['t_s'] + [f'rel_angle_deg_{i}' for i in others]
                       + [f'speed_pu_{i}' for i in ids] + [f'u_pu_{k + 1}' for k in range(sim.n_tcsc)])
            for k in range(tr.samples):
                w.writerow([f'{tr.t_s[k] - t0:.6f}'] + [f'{x:.9g}' for x in rel[k]]
                           + [f'{x:.12g}' for x in tr.speeds_pu[k]] + [f'{x:.9g}' for x in tr.u_pu[k]])
        payload['csv'] = args.csv
    if args.plot:
        title = f'{case.name}: {scen.events[0] if scen.events else "no event"}'
        _plot(tr, others, ids, args.plot, title)
        payload['plot'] = args.plot
    if args.check_convergence:
        from tcsc_sim.routines.linearization import step_convergence

        opts = _sim_options(args)
        n = opts.pop('substeps', 1)
        try:
            payload['step_halving_error_rad'] = step_convergence(
                case, scen, controller_factory=factory, h_s=h, substeps=n, **opts)
        except TypeError as exc:
            raise UsageError(f'--check-convergence needs a plant with sub-steps: {exc}') from None
    text = [f'{case.name}, controller {payload["controller"]}: '
            f'{"stable" if tr.stable else "LOST SYNCHRONISM at %.3f s" % tr.lost_synchronism_at_s}',
            f'samples {tr.samples}, wall {tr.wall_time_s * 1e3:.1f} ms']
    if 'step_halving_error_rad' in payload:
        text.append(f'halving the integration step changes the angles by '
                    f'{payload["step_halving_error_rad"]:.2e} rad')
    text += [f'machine {m}: rel angle min {a:.2f} max {b:.2f} final {c:.2f} deg'
             for m, a, b, c in zip(others, payload['rel_angle_deg']['min'],
                                   payload['rel_angle_deg']['max'], payload['rel_angle_deg']['final'])]
    _emit(args, payload, text)
    return 0


def _plot(tr, others, ids, path: str, title: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for j, m in enumerate(others):
        ax[0].plot(tr.t_s, np.degrees(tr.rel_angles_rad[:, j]), label=f'δ{m} − δref')
    ax[0].set_ylabel('relative angle (deg)')
    ax[0].legend(loc='best', fontsize=8)
    for j, m in enumerate(ids):
        ax[1].plot(tr.t_s, tr.speeds_pu[:, j], label=f'ω{m}')
    ax[1].set_ylabel('speed (p.u.)')
    ax[1].legend(loc='best', fontsize=8)
    for k in range(tr.u_pu.shape[1]):
        ax[2].step(tr.t_s, tr.u_pu[:, k], where='post', label=f'u{k + 1}')
    ax[2].set_ylabel('TCSC u (p.u.)')
    ax[2].set_xlabel('time (s)')
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ------------------------------------------------------------------------------- cct
@_guard
def cmd_cct(args) -> int:
    from tcsc_sim.routines.cct import critical_clearing_time

    case = _load(args)
    factory = _controller_factory(args)
    res = critical_clearing_time(case, args.fault_bus, controller_factory=factory,
                                 trip_line=_trip_line(args.trip_line), t_max_s=args.t_max,
                                 tolerance_s=args.tolerance, duration_s=args.duration,
                                 **_sim_options(args))
    payload = {'case': case.name, 'controller': args.controller or 'none',
               'fault_bus': args.fault_bus, 'cct_s': res.cct_s, 'cct_cycles': res.cct_cycles,
               'tolerance_s': res.tolerance_s, 'stable_at_s': res.stable_at_s,
               'unstable_at_s': res.unstable_at_s, 'evaluations': res.evaluations,
               'bracket_hit': res.bracket_hit or None, 'check_duration_s': args.duration}
    if res.cct_s is None:
        msg = f'unstable even for the shortest clearing time {args.t_max * 0:.3f} s'
    elif res.bracket_hit == 'upper':
        msg = f'stable up to the largest clearing time tried ({res.cct_s:.3f} s)'
    else:
        msg = f'CCT {res.cct_s:.4f} s = {res.cct_cycles:.2f} cycles (+- {res.tolerance_s * 1e3:.1f} ms)'
    _emit(args, payload, [f'{case.name}, fault at bus {args.fault_bus}, controller '
                          f'{payload["controller"]}: {msg}'])
    return 0


# ------------------------------------------------------------------------------- tcsc-ratings
@_guard
def cmd_tcsc_ratings(args) -> int:
    case = _load(args)
    net = getattr(case, 'network', case)          # a detailed case rates the TCSCs of its network
    net = _need_multimachine(net, 'tcsc-ratings')
    rows = []
    for i, t in enumerate(net.tcscs):
        rows.append({'tcsc': i + 1, 'line': [t.line[0], t.line[1]], **net.tcsc_rating(i).summary()})
    payload = {'case': case.name, 'u_convention': 'y_line + j u ((2.62)); u < 0 capacitive',
               'tcscs': rows}
    text = [f'{case.name}: TCSC ratings (u added to the line admittance as j u; u < 0 = capacitive)',
            f'{"tcsc":>4s} {"line":>6s} {"r":>7s} {"x":>7s} {"u_min":>9s} {"u_max":>9s} '
            f'{"X_net(u_min)":>12s} {"X_net(u_max)":>12s} {"compensation":>16s} note']
    for r in rows:
        note = ('OVER-COMPENSATES: ' + r['allow_overcompensation']) if r['overcompensating'] else ''
        text.append(f'{r["tcsc"]:>4d} {r["line"][0]:>3d}-{r["line"][1]:<2d} {r["r_pu"]:>7.4g} '
                    f'{r["x_pu"]:>7.4g} {r["u_min"]:>9.4g} {r["u_max"]:>9.4g} '
                    f'{r["x_net_at_u_min_pu"]:>12.4g} {r["x_net_at_u_max_pu"]:>12.4g} '
                    f'{r["compensation_at_u_max"]:>+7.1%} … {r["compensation_at_u_min"]:>+6.1%} {note}')
    _emit(args, payload, text)
    return 0


# ------------------------------------------------------------------------------- parsers
def add_case_arguments(p: argparse.ArgumentParser, default: str = DEFAULT_CASE,
                       help: str | None = None) -> None:
    """``--case`` (default ``default``) and the PSS/E alternative ``--raw FILE --dyr FILE``."""
    p.add_argument('--case', default=None,
                   help=help or f'built-in case name or YAML path (default {default})')
    p.set_defaults(_default_case=default)
    p.add_argument('--raw', default=None, metavar='FILE',
                   help='PSS/E v32/v33 RAW file instead of --case (with --dyr; machines 1..n in '
                        'RAW generator order, the swing-bus generator the reference)')
    p.add_argument('--dyr', default=None, metavar='FILE',
                   help='PSS/E DYR file for --raw (GENCLS, GENROU, SEXS, IEEEX1, EXDC2, TGOV1, '
                        'IEEEST)')
    p.add_argument('--dynamics', default=None, choices=('full', 'classical'),
                   help='models of a PSS/E case: full = the DYR standard models (GENROU, '
                        'exciters, governors, stabilizers), classical = the classical reduction; '
                        'default full when the DYR has more than GENCLS, classical for the '
                        'bundled cases (docs/standard-models.md)')


def _common(p: argparse.ArgumentParser) -> None:
    add_case_arguments(p)
    p.add_argument('--json', action='store_true', help='print one JSON object on stdout')


def _controller_args(p: argparse.ArgumentParser) -> None:
    p.add_argument('--controller', default='none',
                   help='controller name from tcsc_control.registry.CONTROLLERS (default none)')
    p.add_argument('--param', action='append', metavar='KEY=VALUE',
                   help='controller parameter (YAML value), repeatable')
    p.add_argument('--substeps', type=int, default=None, help='integration steps per sample')
    p.add_argument('--method', default=None, help='integration method (rk6 | rk4)')


def register(subparsers) -> None:
    p = subparsers.add_parser('tcsc-ratings', help="each TCSC's bounds as compensation of its line")
    _common(p)
    p.set_defaults(func=cmd_tcsc_ratings)

    p = subparsers.add_parser('powerflow', help='AC power flow of a case (printed or solved)')
    _common(p)
    p.add_argument('--solve', action='store_true',
                   help='solve the schedule with Newton-Raphson instead of the case initialization')
    p.set_defaults(func=cmd_powerflow)

    p = subparsers.add_parser('modes', help='electromechanical modes at the case equilibrium')
    _common(p)
    p.add_argument('--no-transconductances', action='store_true', help='G = 0 model')
    p.add_argument('--g-zero-stage', choices=('psp', 'kron'), default='psp',
                   help='where G is zeroed: PSP matrices (design model) or reduced Yint')
    p.add_argument('--formulation', choices=('absolute', 'relative'), default='absolute')
    p.set_defaults(func=cmd_modes)

    p = subparsers.add_parser('simulate', help='simulate a fault (or no disturbance) with a controller')
    _common(p)
    p.add_argument('--fault-bus', type=int, default=None,
                   help='bus of the bolted fault (none: no disturbance)')
    p.add_argument('--fault-cycles', type=float, default=3.0, help='fault duration in cycles')
    p.add_argument('--fault-at', type=float, default=0.0, help='fault time (s)')
    p.add_argument('--trip-line', default=None, metavar='F-T[:CKT]',
                   help='line opened at clearing: F-T:CKT opens that circuit only, F-T every '
                        'circuit between buses F and T')
    p.add_argument('--duration', type=float, default=10.0, help='simulated time (s)')
    p.add_argument('--samples-per-second', type=float, default=None,
                   help='control sampling rate (default 60: one sample per cycle)')
    p.add_argument('--csv', default=None, metavar='PATH', help='write the trajectory as CSV')
    p.add_argument('--plot', default=None, metavar='PATH', help='write a PNG plot')
    p.add_argument('--check-convergence', action='store_true',
                   help='also run with half the integration step; report step_halving_error_rad')
    _controller_args(p)
    p.set_defaults(func=cmd_simulate)

    p = subparsers.add_parser('cct', help='critical clearing time of a fault (bisection)')
    _common(p)
    p.add_argument('--fault-bus', type=int, required=True)
    p.add_argument('--trip-line', default=None, metavar='F-T[:CKT]',
                   help='line opened at clearing: F-T:CKT opens that circuit only, F-T every '
                        'circuit between buses F and T')
    p.add_argument('--tolerance', type=float, default=1e-3, help='bisection tolerance (s)')
    p.add_argument('--t-max', type=float, default=1.0, help='largest clearing time tried (s)')
    p.add_argument('--duration', type=float, default=5.0, help='post-fault check horizon (s)')
    _controller_args(p)
    p.set_defaults(func=cmd_cct)
