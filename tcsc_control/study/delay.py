"""``tcsc_study delay``: stability and damping of each controller through an impaired wide-area link.

Offline (no ROS): ``tcsc_control.channel.loop.run_impaired_loop`` puts a measurement link (delay d
samples, loss, noise) between ``sim.step`` and ``controller.compute`` and a command link (the
computation delay c samples) between the controller and the TCSC. For the three Chapter 4
contingencies (three-phase faults at the generator terminals, Sec 4.10: gen 2 for 20 cycles,
gen 3 for 3 cycles, gen 4 for 10 cycles, no line switching) and each controller, one-at-a-time
sweeps: d = 0..5 (c = 0), c = 0..2 (d = 0), loss 0..30 % (d = c = 0, several seeds, frames lost as a
whole, gap policy ``fill`` by default), measurement noise levels. The Chapter 5 case: the Sec 5.9.3
rotor-speed STC on the detailed SMIB (7-cycle fault, line 1-2 tripped), contingency ``smib_7cyc``.

A run counts as *stabilized* when the plant never leaves the stability region (no loss of
synchronism) and the post-fault oscillation decays: the envelope of the speed deviation
|ω_i − ω_1| (its maximum in 1-s windows from t = 2 s) has a negative least-squares growth rate on
a log scale. A slowly decaying oscillation therefore counts as stabilized — the question the
spectral radius of (4.45)-(4.49) answers for the linear loop — while a growing or sustained
(saturated limit cycle) one does not; beats between modes average out over the windows. Runs last
20 s by default. The reported maximum delay is the largest d such that every d' <= d is
stabilized (None if d = 0 already fails); the sweeps must therefore start at 0 and be consecutive;
the largest loss fraction and noise level likewise, over the swept values, every seed stabilized.

Linear prediction (4.45)-(4.49), LQR only: with the measurement d and computation c samples late
the LQR law is u_k = −F ΔX_{k−d−c}; the augmented loop matrix A^a of (4.49) is built by
``tcsc_control.multimachine.delay`` from the LQR's own linearization (A, B, F) and the predicted
maximum is the largest d with spectral radius < 1 for all d' <= d.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from tcsc_control.study import contingencies as contingency_table
from tcsc_control.study.cli import add_study
from tcsc_control.study.contingencies import Contingency
from tcsc_control.study.engine import (Engine, EngineError, add_engine_arguments, engine_from_args,
                                       resolve)
from tcsc_sim.routines import ensemble
from tcsc_sim.routines.ensemble import NOMINAL, ROUND_OFF, Member

#: the Chapter 4 contingencies under this study's output keys (tcsc_control.study.contingencies)
CONTINGENCIES: dict[str, Contingency] = {k: contingency_table.get(k)
                                         for k in ('gen2_20cyc', 'gen3_3cyc', 'gen4_10cyc')}
# Small-signal check of the linear prediction: the LQR loses synchronism after every Chapter 4
# contingency already without delay (the dissertation reports the failure for gen 3), so its
# delay margin is measured after a half-cycle fault at gen 2, close to the linearization point.
SMALL_SIGNAL: dict[str, Contingency] = {'gen2_0p5cyc': contingency_table.get('gen2_0p5cyc')}
# The Chapter 5 case: the detailed SMIB, 7-cycle fault with the trip of line 1-2, rotor-speed STC of
# Sec 5.9.3 (tcsc_control.study.chapter5 settings). Only 'stc' and 'none' apply to it.
SMIB_CONTINGENCIES: dict[str, Contingency] = {'smib_7cyc': contingency_table.get('smib_7cyc')}
DEFAULT_CONTROLLERS = ('lqr', 'nmpc', 'coordinated')
# Noise level 1 ≈ a PMU at 0.3° / 0.5 mHz / 0.5 % (σ of angle, speed, voltage magnitude, phase).
NOISE_BASE = {'angle_rad': math.radians(0.3), 'speed_pu': 0.5e-3 / 60.0, 'voltage_pu': 0.005,
              'phase_rad': math.radians(0.3)}


class DelayStudyError(ValueError):
    """A study option is invalid (message says what is allowed)."""


@dataclass(frozen=True)
class RunSpec:
    controller: str
    contingency: str
    measurement_delay: int = 0
    computation_delay: int = 0
    loss: float = 0.0
    noise_level: float = 0.0
    seed: int = 0


def _scenario(contingency: str, duration_s: float):
    table = CONTINGENCIES | SMALL_SIGNAL | SMIB_CONTINGENCIES
    return table[contingency].scenario(float(duration_s))


def _config_entry(c: Contingency) -> dict[str, Any]:
    """The ``config.contingencies`` entry of the study's JSON for ``c``."""
    out: dict[str, Any] = {'fault_bus': c.fault_bus, 'fault_cycles': c.cycles}
    if c.trip_line is not None:
        out['trip_line'] = list(c.trip_line)
    return out


def _case(contingency: str) -> str:
    return 'smib_detailed' if contingency in SMIB_CONTINGENCIES else 'four_machine'


def _make_controller(name: str, contingency: str, scenario):
    from tcsc_control.registry import make_controller
    from tcsc_sim.simulator import make_simulator

    if name == 'stc':
        if contingency not in SMIB_CONTINGENCIES:
            raise DelayStudyError('the STC of the study is the Chapter 5 SMIB setting (Sec 5.9.3); '
                                  f'use it with {sorted(SMIB_CONTINGENCIES)}')
        from tcsc_control.stc.self_tuning import make_stc
        from tcsc_control.study.chapter5 import STC_5_9_3_SETTINGS, PlantLimits
        return make_stc(PlantLimits('smib_detailed'), **dict(STC_5_9_3_SETTINGS, yref=[1.0]))
    if contingency in SMIB_CONTINGENCIES:
        raise DelayStudyError(f'controller {name!r} is a Chapter 4 (four-machine) controller; '
                              f'{contingency} is the SMIB case (use stc or none)')
    return make_controller(name, make_simulator(_case(contingency), scenario))


def envelope_growth_rate(t_s: np.ndarray, speeds_pu: np.ndarray, t_from_s: float = 2.0,
                         window_s: float = 1.0) -> float | None:
    """Growth rate (1/s) of the speed-deviation envelope after ``t_from_s``: the least-squares slope
    of log(max |ω_i − ω_1| per window). Beats between modes average out over the windows.
    None when fewer than 4 windows are available."""
    t = np.asarray(t_s, float)
    w = np.asarray(speeds_pu, float)
    # multimachine: deviation from the reference machine; SMIB: from the infinite bus (ω = 1)
    dev = (np.abs(w[:, 1:] - w[:, :1]) if w.shape[1] > 1 else np.abs(w - 1.0)).max(axis=1)
    edges = np.arange(t_from_s, t[-1] + 1e-9, window_s)
    centres, peaks = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        m = (t >= a) & (t < b)
        if m.any():
            centres.append(0.5 * (a + b))
            peaks.append(max(float(dev[m].max()), 1e-12))
    if len(peaks) < 4:
        return None
    return float(np.polyfit(centres, np.log(peaks), 1)[0])


def stabilized(t_s: np.ndarray, speeds_pu: np.ndarray, lost: bool) -> bool:
    """No loss of synchronism and a decaying oscillation (see the module docstring)."""
    if lost:
        return False
    rate = envelope_growth_rate(t_s, speeds_pu)
    return rate is not None and rate < 0.0


def min_damping_ratio(t_s: np.ndarray, angles: np.ndarray, t_from_s: float = 1.0) -> float | None:
    """Smallest damping ratio of the electromechanical modes (0.1–3 Hz) fitted to the angles."""
    from tcsc_sim.routines import metrics

    mask = t_s >= t_from_s
    if np.count_nonzero(mask) < 16:
        return None
    try:
        fit = metrics.matrix_pencil_modes(t_s[mask][::2], angles[mask][::2], max_order=10)
    except (metrics.MetricsError, np.linalg.LinAlgError):
        return None
    peak = max((m.amplitude for m in fit.modes), default=0.0)
    zetas = [m.damping_ratio for m in fit.modes if 0.1 <= m.freq_hz <= 3.0 and m.amplitude > 0.05 * peak]
    return float(min(zetas)) if zetas else None


def run_one(spec: RunSpec, duration_s: float, gap_policy: str = 'fill',
            member: Member = NOMINAL) -> dict[str, Any]:
    """One impaired closed-loop run; ``member`` perturbs the plant's start and fault (round-off)."""
    from tcsc_control.channel import ImpairmentConfig
    from tcsc_control.channel.loop import MeasurementNoise, run_impaired_loop
    from tcsc_control.channel.policies import GapPolicy
    from tcsc_sim.simulator import make_simulator

    scen = _scenario(spec.contingency, duration_s)
    sim = member.apply(make_simulator(_case(spec.contingency), member.scenario(scen), h_s=1 / 60))
    ctrl = None
    if spec.controller != 'none':
        ctrl = GapPolicy(_make_controller(spec.controller, spec.contingency, scen), gap_policy)
    lvl = spec.noise_level
    noise = MeasurementNoise(**{k: v * lvl for k, v in NOISE_BASE.items()})
    run = run_impaired_loop(sim, ctrl, measurement=ImpairmentConfig(delay_samples=spec.measurement_delay,
                                                                    loss=spec.loss),
                            command=ImpairmentConfig(delay_samples=spec.computation_delay),
                            noise=noise, seed=spec.seed, stop_on_loss=True)
    lost = not run.stable
    ok = stabilized(run.t_s, run.speeds_pu, lost)
    diag = ctrl.diagnostics() if ctrl is not None else {}
    return {
        'measurement_delay_samples': spec.measurement_delay, 'computation_delay_samples': spec.computation_delay,
        'loss_fraction': spec.loss, 'noise_level': lvl, 'seed': spec.seed, 'stabilized': ok,
        'lost_synchronism_at_s': run.lost_synchronism_at_s,
        'min_damping_ratio': min_damping_ratio(run.t_s, run.rel_angles_rad) if ok else None,
        'peak_angle_deviation_deg': float(np.rad2deg(np.max(np.abs(run.rel_angles_rad - run.rel_angles_rad[0])))),
        'measured_loss_fraction': run.measurement_stats['loss_fraction'],
        'held_samples': run.held, 'missing_frames': int(diag.get('missing_frames', 0)),
        'wall_time_s': run.wall_time_s,
    }


def margin_ensemble(controller: str, contingency: str, delays: Iterable[int],
                    members=ROUND_OFF, *, kind: str = 'measurement', loss: float = 0.0,
                    seed: int = 0, duration_s: float = 20.0, engine: Engine | None = None
                    ) -> dict[str, list]:
    """Stabilized or not at each delay (``kind`` 'measurement' or 'computation'), per member:
    ``{str(d): [bool per member]}``."""
    if kind not in ('measurement', 'computation'):
        raise DelayStudyError(f"kind must be 'measurement' or 'computation', got {kind!r}")
    members, delays = list(members), [int(d) for d in delays]
    tasks = _margin_tasks(controller, contingency, delays, members, kind, loss, seed, duration_s)
    values = resolve(engine).map(_run_one_task, tasks, name='delay-margin')
    return _margin_assemble(values, delays, members)


def _margin_tasks(controller, contingency, delays, members, kind, loss, seed, duration_s) -> list:
    out = []
    for d in delays:
        kw = {'measurement_delay' if kind == 'measurement' else 'computation_delay': int(d)}
        spec = RunSpec(controller, contingency, loss=loss, seed=seed, **kw)
        out += [(spec, duration_s, 'fill', m) for m in members]
    return out


def _margin_assemble(values: list, delays, members) -> dict[str, list]:
    n = len(members)
    return {str(d): [r['stabilized'] for r in values[i * n:(i + 1) * n]]
            for i, d in enumerate(delays)}


def _run_one_task(task: tuple) -> dict[str, Any]:
    """``run_one(spec, duration_s, gap_policy[, member])`` (an engine task)."""
    return run_one(*task)


#: the margins (samples of measurement delay) a sweep over the round-off ensemble found on the
#: bundled four-machine TCSC (line 3-7) and the SMIB, per (controller, contingency); None: not
#: stabilized even without delay. The ensemble sweeps up to two samples beyond them.
NOMINAL_MARGINS: dict[tuple[str, str], int | None] = {
    ('nmpc', 'gen2_20cyc'): None, ('nmpc', 'gen3_3cyc'): None, ('nmpc', 'gen4_10cyc'): 9,
    ('coordinated', 'gen2_20cyc'): 8, ('coordinated', 'gen3_3cyc'): 5,
    ('coordinated', 'gen4_10cyc'): 6, ('lqr', 'gen4_10cyc'): 1, ('stc', 'smib_7cyc'): 5}


def ensemble_runs(members=ROUND_OFF, *, duration_s: float = 20.0, loss_seeds: int = 3,
                  engine: Engine | None = None) -> dict[str, Any]:
    """Delay margins and the STC's 10 %-loss outcome over a round-off ensemble (JSON; list leaves).

    ``runs['margins'][controller][contingency][str(d)]``: stabilized per member for every
    measurement delay d from 0 to the nominal margin + 2; ``runs['stc_loss_10pct'][str(seed)]``.
    """
    members = list(members)
    tasks: list = []
    blocks = []
    for (ctrl, cont), m in NOMINAL_MARGINS.items():
        delays = list(range((m or 0) + 3))
        part = _margin_tasks(ctrl, cont, delays, members, 'measurement', 0.0, 0, duration_s)
        blocks.append((ctrl, cont, delays, len(part)))
        tasks += part
    n_margin = len(tasks)
    tasks += [(RunSpec('stc', 'smib_7cyc', loss=0.1, seed=seed), duration_s, 'fill', mb)
              for seed in range(loss_seeds) for mb in members]
    values = resolve(engine).map(_run_one_task, tasks, name='delay-ensemble')
    margins: dict[str, dict[str, Any]] = {}
    pos = 0
    for ctrl, cont, delays, n in blocks:
        margins.setdefault(ctrl, {})[cont] = _margin_assemble(values[pos:pos + n], delays, members)
        pos += n
    k = len(members)
    loss = {str(seed): [r['stabilized'] for r in values[n_margin + seed * k:n_margin + (seed + 1) * k]]
            for seed in range(loss_seeds)}
    return {'study': 'delay', 'members': [m.name for m in members],
            'kernel_path': ensemble.kernel_path(), 'duration_s': duration_s,
            'runs': {'margins': margins, 'stc_loss_10pct': loss}}


def member_margins(by_delay: dict[str, list]) -> list[int | None]:
    """Per member, the largest d such that every d' <= d is stabilized (None if d = 0 fails)."""
    delays = sorted(int(d) for d in by_delay)
    n = len(next(iter(by_delay.values())))
    return [_max_contiguous(delays, {d: by_delay[str(d)][i] for d in delays}) for i in range(n)]


def ensemble_markdown(raw: dict[str, Any]) -> str:
    """Delay-margin claims over the ensemble in ``raw`` (one or several kernel paths merged)."""
    runs = raw['runs']
    lines = ['## Delay and loss (offline impaired loop, 20-s runs)', '',
             f'Ensemble: {len(raw["members"])} runs per cell ({", ".join(raw["members"])}).', '',
             '| controller | contingency | max stabilized measurement delay (samples), '
             'min / median / max | same in every member? |', '|---|---|---|---|']
    for ctrl, per in runs['margins'].items():
        for cont, by_d in per.items():
            mm = member_margins(by_d)
            s = ensemble.spread(mm)
            top = max(int(d) for d in by_d)
            hit_top = any(v == top for v in mm)
            cell = '—' if s['n'] == 0 else (f'{s["min"]:g}' if s['min'] == s['max'] else
                                            f'{s["min"]:g} / {s["median"]:g} / {s["max"]:g}')
            same = len(set(mm)) == 1
            lines.append(f'| {ctrl} | {cont} | {cell}{" (sweep end reached)" if hit_top else ""} | '
                         f'{"yes" if same else "**fragile**"} |')
    loss = runs['stc_loss_10pct']
    lines += ['', '| STC (SMIB), 10 % frame loss | stabilized share per seed |', '|---|---|']
    for seed, oks in loss.items():
        lines.append(f'| seed {seed} | {ensemble.share(oks):.0%} of {len(oks)} '
                     f'({_verdict_word(ensemble.verdict(oks))}) |')
    return '\n'.join(lines) + '\n'


def _verdict_word(v: bool | str) -> str:
    return {True: 'stabilized in every member', False: 'fails in every member'}.get(v, 'fragile') \
        if not isinstance(v, str) else 'fragile'


def _max_contiguous(values: Iterable[float], ok: dict[float, bool]) -> float | None:
    best = None
    for v in sorted(values):
        if not ok.get(v, False):
            break
        best = v
    return best


def linear_prediction(contingency: str, max_delay: int = 30, computation_delays: Iterable[int] = (0, 1, 2)
                      ) -> dict[str, Any]:
    """(4.45)-(4.49) for the LQR of ``contingency``: spectral radius of A^a per total delay."""
    from tcsc_control.multimachine.coordinated import build_setup
    from tcsc_control.multimachine.delay import delayed_feedback_stability, split_gain_by_delay
    from tcsc_sim.simulator import make_simulator

    setup = build_setup(make_simulator('four_machine', _scenario(contingency, 1.0)))
    A, B, F = setup.lqr.A, setup.lqr.B, setup.lqr.F
    n = F.shape[1] // 2
    rho = {}
    for tau in range(max_delay + 1):
        rho[tau] = delayed_feedback_stability(A, B, split_gain_by_delay(F, [tau] * n, 0)).spectral_radius
    ok = {tau: r < 1.0 for tau, r in rho.items()}
    tau_max = _max_contiguous(rho, ok)
    by_c = {}
    for c in computation_delays:
        by_c[str(c)] = None if tau_max is None or tau_max < c else int(tau_max - c)
    return {'max_stable_measurement_delay_samples': None if tau_max is None else int(tau_max),
            'max_stable_total_delay_samples': None if tau_max is None else int(tau_max),
            'max_stable_measurement_delay_by_computation_delay': by_c,
            'spectral_radius_by_total_delay': {str(k): float(v) for k, v in rho.items()},
            'open_loop_spectral_radius': float(np.max(np.abs(np.linalg.eigvals(A))))}


def run_study(controllers: Iterable[str] = DEFAULT_CONTROLLERS, contingencies: Iterable[str] = tuple(CONTINGENCIES),
              delays: Iterable[int] = range(6), computation_delays: Iterable[int] = range(3),
              losses: Iterable[float] = (0.0, 0.1, 0.2, 0.3), seeds: int = 3,
              noise_levels: Iterable[float] = (0.0, 1.0, 3.0), duration_s: float = 20.0,
              gap_policy: str = 'fill', small_signal: bool = True, progress=None,
              engine: Engine | None = None) -> dict[str, Any]:
    """The sweeps for every (controller, contingency) and the LQR's linear prediction.

    ``engine`` runs the impaired-loop runs (tcsc_control.study.engine; default serial): every run
    of every sweep is one task of one batch; ``progress`` lines come as runs complete.
    """
    controllers, contingencies = list(controllers), list(contingencies)
    delays, computation_delays = sorted(int(d) for d in delays), sorted(int(c) for c in computation_delays)
    losses, noise_levels = sorted(float(x) for x in losses), sorted(float(x) for x in noise_levels)
    allowed = sorted(CONTINGENCIES) + sorted(SMIB_CONTINGENCIES)
    for c in contingencies:
        if c not in allowed:
            raise DelayStudyError(f'unknown contingency {c!r}; allowed: {allowed}')
    if min(delays + computation_delays, default=0) < 0 or any(not 0 <= x < 1 for x in losses):
        raise DelayStudyError('delays must be >= 0 samples and loss fractions in [0, 1)')
    for name, sweep in (('measurement delays', delays), ('computation delays', computation_delays)):
        if sweep and sweep != list(range(sweep[-1] + 1)):
            raise DelayStudyError(f'{name} must be 0, 1, ..., n (a maximum stable delay needs every '
                                  f'smaller delay checked), got {sweep}')
    t0 = time.perf_counter()
    # every run of every sweep is independent: plan them all, run them as one engine batch, then
    # read them back in the order the sweeps define
    cells = [(ctrl, cont) for ctrl in controllers for cont in contingencies
             if not ((ctrl == 'stc') != (cont in SMIB_CONTINGENCIES) and ctrl != 'none')]
    plan: list[tuple[str, str, str, dict[str, Any]]] = []   # (ctrl, cont, sweep, RunSpec kw)
    per_cell: list[int] = []
    for ctrl, cont in cells:
        n0 = len(plan)
        plan += [(ctrl, cont, 'measurement', {'measurement_delay': d}) for d in delays]
        if not (delays and delays[0] == 0):
            plan.append((ctrl, cont, 'measurement', {}))
        plan += [(ctrl, cont, 'computation', {'computation_delay': c})
                 for c in computation_delays if c > 0]
        plan += [(ctrl, cont, 'loss', {'loss': p, 'seed': sd}) for p in losses if p > 0
                 for sd in range(seeds)]
        plan += [(ctrl, cont, 'noise', {'noise_level': lvl}) for lvl in noise_levels if lvl > 0]
        per_cell.append(len(plan) - n0)
    specs = [(sweep, RunSpec(ctrl, cont, **kw)) for ctrl, cont, sweep, kw in plan]
    small = [cont for cont in SMALL_SIGNAL] if small_signal else []
    small_specs = [RunSpec('lqr', cont, measurement_delay=d, computation_delay=c)
                   for cont in small for c in computation_delays for d in delays]
    tasks = ([(sp, duration_s, gap_policy) for _, sp in specs] +
             [(sp, duration_s, gap_policy) for sp in small_specs])

    def report(i: int, out) -> None:
        if progress and i < len(plan):
            ctrl, cont, sweep, kw = plan[i]
            progress(f'{ctrl:12s} {cont:11s} {sweep:12s} {kw} -> '
                     f'{"stabilized" if out.value["stabilized"] else "NOT stabilized"}')

    values = resolve(engine).map(_run_one_task, tasks, on_result=report, name='delay')
    results: dict[str, Any] = {ctrl: {} for ctrl in controllers}
    pos = 0
    for (ctrl, cont), n in zip(cells, per_cell):
        runs: list[dict[str, Any]] = []
        for (sweep, _), r in zip(specs[pos:pos + n], values[pos:pos + n]):
            r['sweep'] = sweep
            runs.append(r)
        pos += n
        it = iter(runs)
        ok_d = {d: next(it)['stabilized'] for d in delays}
        base = runs[0] if delays and delays[0] == 0 else next(it)
        ok_c = {0: base['stabilized']}
        ok_c.update({c: next(it)['stabilized'] for c in computation_delays if c > 0})
        ok_l = {0.0: base['stabilized']}
        frac_l = {'0.0': 1.0 if base['stabilized'] else 0.0}
        for p in losses:
            if p > 0:
                oks = [next(it)['stabilized'] for _ in range(seeds)]
                ok_l[p] = all(oks)
                frac_l[str(p)] = sum(oks) / len(oks)
        ok_n = {0.0: base['stabilized']}
        for lvl in noise_levels:
            if lvl > 0:
                ok_n[lvl] = next(it)['stabilized']
        results[ctrl][cont] = {
            'max_stable_measurement_delay_samples': _max_contiguous(delays, ok_d),
            'max_stable_computation_delay_samples': _max_contiguous(computation_delays, ok_c),
            'max_stable_loss_fraction': _max_contiguous(losses, ok_l),
            'max_stable_noise_level': _max_contiguous(noise_levels, ok_n),
            'stabilized_measurement_delays': [d for d in delays if ok_d[d]],
            'stabilized_seed_fraction_by_loss': frac_l,
            'min_damping_ratio_by_measurement_delay': {
                str(r['measurement_delay_samples']): r['min_damping_ratio'] for r in runs
                if r['sweep'] == 'measurement'},
            'runs': runs,
        }
        if ok_d and ok_d.get(0) is not None:
            d_max = results[ctrl][cont]['max_stable_measurement_delay_samples']
            results[ctrl][cont]['max_stable_measurement_delay_samples'] = None if d_max is None else int(d_max)
    linear = {cont: linear_prediction(cont, computation_delays=computation_delays) for cont in contingencies
              if cont in CONTINGENCIES}
    comparison: dict[str, Any] = {}
    for cont in linear:
        obs = results.get('lqr', {}).get(cont)
        comparison[cont] = {'predicted': linear[cont]['max_stable_measurement_delay_samples'],
                            'observed': None if obs is None else obs['max_stable_measurement_delay_samples']}
    small_values = iter(values[len(specs):])
    for cont in small:
        lin = linear_prediction(cont, computation_delays=computation_delays)
        sweep = {}
        for c in computation_delays:
            ok = {d: next(small_values)['stabilized'] for d in delays}
            sweep[str(c)] = _max_contiguous(delays, ok)
            if progress:
                progress(f'lqr          {cont:11s} small-signal c={c}: max stabilized d = {sweep[str(c)]}')
        comparison[cont] = {'predicted': lin['max_stable_measurement_delay_samples'], 'observed': sweep['0'],
                            'predicted_by_computation_delay': lin['max_stable_measurement_delay_by_computation_delay'],
                            'observed_by_computation_delay': sweep}
        linear[cont] = lin
    return {
        'config': {'case': {c: _case(c) for c in contingencies},
                   'contingencies': {c: _config_entry(contingency_table.get(c)) for c in contingencies},
                   'controllers': controllers, 'measurement_delays_samples': delays,
                   'computation_delays_samples': computation_delays, 'loss_fractions': losses, 'seeds': seeds,
                   'noise_levels': noise_levels, 'noise_level_1': NOISE_BASE, 'duration_s': duration_s,
                   'gap_policy': gap_policy, 'h_s': 1 / 60},
        'results': results,
        'linear_prediction': linear,
        'linear_vs_observed_lqr': comparison,
        'wall_time_s': time.perf_counter() - t0,
    }


def ros_check(controllers: Iterable[str], contingencies: Iterable[str], delays: Iterable[int] = (0, 2, 4),
              computation_delay: int = 0, loss: float = 0.0, duration_s: float = 10.0, seed: int = 0,
              timeout_s: float = 300.0, progress=None,
              auth_key_file: str | None = None) -> list[dict[str, Any]]:
    """The scenario variant over ROS 2: simulator node (lockstep) → tcsc_channel (lockstep) → the
    controller node (in a ``/remote`` namespace), one process, localhost DDS. Each run is compared
    with the offline loop under the same seed; the controller node uses frames as they come, so the
    offline reference is the ``naive`` gap policy (identical to ``fill`` when nothing is lost)."""
    from tcsc_control.nodes.inprocess import run_channel_chain, unique_namespace

    rows: list[dict[str, Any]] = []
    tmp_dir = tempfile.TemporaryDirectory(prefix='tcsc_delay_ros_')
    tmp = tmp_dir.name
    for ctrl in controllers:
        for cont in contingencies:
            if cont not in CONTINGENCIES:
                continue   # the STC node is not part of this check
            bus, cycles = CONTINGENCIES[cont].fault_bus, CONTINGENCIES[cont].cycles
            for d in delays:
                scen = {'case': 'four_machine', 'fault_bus': bus, 'fault_cycles': cycles, 'duration_s': duration_s}
                t0 = time.perf_counter()
                out = run_channel_chain(scen, ctrl, namespace=unique_namespace('delaystudy', len(rows)),
                                        trajectory_out=os.path.join(tmp, f'run{len(rows)}.json'),
                                        meas_delay_samples=int(d), meas_loss=float(loss),
                                        cmd_delay_samples=int(computation_delay), seed=int(seed),
                                        timeout_s=timeout_s, auth_key_file=auth_key_file)
                hist, counters, timeouts = out['history'], out['counters'], out['controller_timeouts']
                wall = time.perf_counter() - t0
                off = run_one(RunSpec(ctrl, cont, measurement_delay=int(d), computation_delay=int(computation_delay),
                                      loss=float(loss), seed=int(seed)), duration_s, 'naive')
                t = np.array([h['t_s'] for h in hist])
                w = np.array([h['speeds_pu'] for h in hist])
                a = np.array([h['rel_angles_rad'] for h in hist])
                lost = counters['lost_synchronism_at_s'] is not None
                ref = _offline_angles(ctrl, cont, d, computation_delay, loss, seed, duration_s)
                n_cmp = min(len(a), len(ref))
                row = {'controller': ctrl, 'contingency': cont, 'measurement_delay_samples': int(d),
                       'computation_delay_samples': int(computation_delay), 'loss_fraction': float(loss),
                       'finished': bool(hist) and counters['samples'] * 1.0 >= round(duration_s * 60) - 1,
                       'stabilized_ros': stabilized(t, w, lost) if len(t) else False,
                       'stabilized_offline': off['stabilized'],
                       'max_angle_difference_rad': float(np.max(np.abs(a[:n_cmp] - ref[:n_cmp]))) if n_cmp else None,
                       'missed': counters['missed'], 'controller_timeouts': timeouts, 'wall_time_s': wall}
                rows.append(row)
                if progress:
                    progress(f'ROS {ctrl:12s} {cont:11s} d={d}: stabilized {row["stabilized_ros"]} '
                             f'(offline {row["stabilized_offline"]}), max |Δδ| {row["max_angle_difference_rad"]:.2e} rad, '
                             f'{wall:.1f} s wall')
    tmp_dir.cleanup()
    return rows


def _offline_angles(ctrl: str, cont: str, d: int, c: int, loss: float, seed: int, duration_s: float) -> np.ndarray:
    """The offline trajectory of the ROS check (full length: no stop on loss, like the simulator node)."""
    from tcsc_control.channel import ImpairmentConfig
    from tcsc_control.channel.loop import run_impaired_loop
    from tcsc_sim.simulator import make_simulator

    scen = _scenario(cont, duration_s)
    run = run_impaired_loop(make_simulator('four_machine', scen, h_s=1 / 60), _make_controller(ctrl, cont, scen),
                            measurement=ImpairmentConfig(delay_samples=int(d), loss=float(loss)),
                            command=ImpairmentConfig(delay_samples=int(c)), seed=seed)
    return run.rel_angles_rad


def format_table(study: dict[str, Any]) -> str:
    """Markdown table: per controller and contingency, the largest stabilized impairment."""
    def fmt(v):
        return ('—' if v is None else (f'{v:g}' if isinstance(v, float) else str(v)))
    lines = ['| controller | contingency | max meas. delay (samples) | max comp. delay (samples) | '
             'max loss | max noise level | ζ_min at d = 0 | linear prediction (LQR, samples) |',
             '|---|---|---|---|---|---|---|---|']
    for ctrl, per in study['results'].items():
        for cont, r in per.items():
            lin = study['linear_prediction'].get(cont, {}).get('max_stable_measurement_delay_samples')
            z = r['min_damping_ratio_by_measurement_delay'].get('0')
            lines.append(f"| {ctrl} | {cont} | {fmt(r['max_stable_measurement_delay_samples'])} | "
                         f"{fmt(r['max_stable_computation_delay_samples'])} | {fmt(r['max_stable_loss_fraction'])} | "
                         f"{fmt(r['max_stable_noise_level'])} | {'—' if z is None else f'{z:.3f}'} | "
                         f"{fmt(lin) if ctrl == 'lqr' else ''} |")
    return '\n'.join(lines)


def format_comparison(study: dict[str, Any]) -> str:
    def fmt(v):
        return ('—' if v is None else str(v))
    lines = ['| contingency | LQR max delay predicted by (4.45)-(4.49) | observed (nonlinear plant) |', '|---|---|---|']
    for cont, r in study['linear_vs_observed_lqr'].items():
        extra = ''
        if 'observed_by_computation_delay' in r:
            extra = ' (by computation delay c: ' + ', '.join(
                f"c={c}: {fmt(r['predicted_by_computation_delay'].get(c))}/{fmt(v)}"
                for c, v in r['observed_by_computation_delay'].items()) + ', predicted/observed)'
        lines.append(f"| {cont} | {fmt(r['predicted'])} | {fmt(r['observed'])}{extra} |")
    return '\n'.join(lines)


def plot_study(study: dict[str, Any], path: str) -> str:
    """Two panels: ζ_min against the measurement delay per controller/contingency (missing = not
    stabilized), and the LQR's spectral radius of A^a (4.49) against the total delay."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    styles = {'gen2_20cyc': '-o', 'gen3_3cyc': '-s', 'gen4_10cyc': '-^', 'smib_7cyc': '-d'}
    for ctrl, per in study['results'].items():
        for cont, r in per.items():
            zs = r['min_damping_ratio_by_measurement_delay']
            d = [int(k) for k in zs]
            z = [np.nan if zs[k] is None else zs[k] for k in zs]
            if np.all(np.isnan(z)):
                continue
            ax1.plot(d, z, styles.get(cont, '-'), label=f'{ctrl}, {cont}')
    ax1.set_xlabel('measurement delay (samples of 1/60 s)')
    ax1.set_ylabel('smallest damping ratio of the fitted modes')
    ax1.set_title('stabilized runs (a gap = not stabilized)')
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=7)
    for cont, lin in study['linear_prediction'].items():
        rho = lin['spectral_radius_by_total_delay']
        ax2.plot([int(k) for k in rho], list(rho.values()), '-', label=cont)
    ax2.axhline(1.0, color='k', lw=0.8)
    ax2.set_xlabel('total delay d + c (samples)')
    ax2.set_ylabel('spectral radius of A^a (4.49)')
    ax2.set_title('LQR: linear prediction (4.45)-(4.49)')
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def format_ros_check(study: dict[str, Any]) -> str:
    lines = ['| controller | contingency | meas. delay | stabilized over ROS | offline | max abs angle difference (rad) | missed |',
             '|---|---|---|---|---|---|---|']
    for r in study.get('ros_check', []):
        lines.append(f"| {r['controller']} | {r['contingency']} | {r['measurement_delay_samples']} | "
                     f"{r['stabilized_ros']} | {r['stabilized_offline']} | {r['max_angle_difference_rad']:.1e} | {r['missed']} |")
    return '\n'.join(lines)


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(',') if x.strip()]


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(',') if x.strip()]


def _main(args: argparse.Namespace) -> int:
    from tcsc_control.interface import ControllerConfigError

    progress = None if args.json or args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    if args.from_json:
        with open(args.from_json) as fh:
            study = json.load(fh)
        if args.plot:
            plot_study(study, args.plot)
        print(json.dumps(study) if args.json else format_table(study) + '\n\n' + format_comparison(study))
        return 0
    try:
        with engine_from_args(args) as engine:
            study = run_study(controllers=args.controllers.split(','), contingencies=args.contingencies.split(','),
                              delays=_ints(args.delays), computation_delays=_ints(args.computation_delays),
                              losses=_floats(args.losses), seeds=args.seeds, noise_levels=_floats(args.noise_levels),
                              duration_s=args.duration, gap_policy=args.gap_policy,
                              small_signal=not args.no_small_signal, progress=progress, engine=engine)
    except (DelayStudyError, ControllerConfigError, EngineError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    if args.ros_check:
        study['ros_check'] = ros_check([c for c in study['config']['controllers'] if c not in ('stc', 'none')],
                                       [c for c in study['config']['contingencies'] if c in CONTINGENCIES],
                                       delays=_ints(args.ros_delays), duration_s=args.duration, progress=progress)
    if args.out:
        with open(args.out, 'w') as fh:
            json.dump(study, fh, indent=1)
    if args.plot:
        study['figure'] = plot_study(study, args.plot)
    if args.json:
        print(json.dumps(study))
    else:
        print(format_table(study))
        print()
        print(format_comparison(study))
        if study.get('ros_check'):
            print()
            print(format_ros_check(study))
        print(f'\n({study["wall_time_s"]:.1f} s wall)')
    return 0


def _ensemble(args: argparse.Namespace) -> dict[str, Any]:
    with engine_from_args(args) as engine:
        return ensemble_runs(duration_s=args.duration, engine=engine)


def register(subparsers) -> None:
    ap = add_study(subparsers, 'delay', help='controller robustness to measurement/computation delay, loss, noise',
                   doc=__doc__, run=_main, ensemble=_ensemble, markdown=ensemble_markdown,
                   errors=(EngineError,),
                   ensemble_help='delay margins over the round-off ensemble (markdown; raw runs with --json)')
    ap.add_argument('--controllers', default=','.join(DEFAULT_CONTROLLERS + ('stc',)),
                    help='comma-separated registry names (stc: the Sec 5.9.3 SMIB STC)')
    ap.add_argument('--contingencies', default=','.join(tuple(CONTINGENCIES) + tuple(SMIB_CONTINGENCIES)),
                    help=f'of {", ".join(tuple(CONTINGENCIES) + tuple(SMIB_CONTINGENCIES))}')
    ap.add_argument('--delays', default='0,1,2,3,4,5', help='measurement delays (samples)')
    ap.add_argument('--computation-delays', default='0,1,2', help='computation delays (samples)')
    ap.add_argument('--losses', default='0,0.1,0.2,0.3', help='frame loss fractions')
    ap.add_argument('--seeds', type=int, default=3, help='random seeds per loss level')
    ap.add_argument('--noise-levels', default='0,1,3', help='multiples of the level-1 PMU noise')
    ap.add_argument('--duration', type=float, default=20.0, help='simulated time per run (s)')
    ap.add_argument('--gap-policy', default='fill', choices=('fill', 'naive', 'reset'),
                    help='how a controller treats missing frames (tcsc_control.channel.policies)')
    ap.add_argument('--no-small-signal', action='store_true',
                    help=f'skip the LQR small-signal check of the linear prediction ({", ".join(SMALL_SIGNAL)})')
    ap.add_argument('--out', default='', help='also write the JSON here')
    ap.add_argument('--ros-check', action='store_true',
                    help='also run the Chapter 4 controllers over ROS 2 (lockstep simulator → tcsc_channel → '
                         'controller node) at --ros-delays and compare with the offline loop')
    ap.add_argument('--ros-delays', default='0,2,4', help='measurement delays of the ROS check (samples)')
    ap.add_argument('--plot', default='', help='write the figure (PNG) here')
    ap.add_argument('--from-json', default='', help='re-render the table/figure of a saved --out JSON (no runs)')
    ap.add_argument('--quiet', action='store_true', help='no progress lines on stderr')
    add_engine_arguments(ap, default_workers_=0)
