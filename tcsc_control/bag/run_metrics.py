"""Metrics of a recorded run, computed with tcsc_sim.routines.metrics (the offline studies use the same).

Definitions (chosen here where the issue leaves them open; the docstrings of tcsc_sim.routines.metrics give
the formulas):
- ``stable``: no ``lost_synchronism`` event in the bag and every relative rotor angle within
  ±180° (the simulator's own detector, e.g. the region Ωx of the four-machine case, publishes the
  event; the angle bound is the fallback for bags without events).
- ``t_clear_s``: time of the first ``fault_cleared`` event (else of ``fault_applied``, else the
  first sample). Post-fault quantities start there.
- ``peak_deg``: first-swing peak per machine, max |δi(t) − δi(0)| (deg) over the run.
- ``settling_s``: time from the start of the run (the scenario's t = 0) after which every relative
  angle stays within ±``settle_band_deg`` (default 1°) of its final value; None when not settled
  or unstable (as the scenario runner's summary computes it).
- ``modes``: matrix-pencil fit (tcsc_sim.routines.metrics.matrix_pencil_modes) of all relative angles on
  ``[t_clear_s, t_clear_s + mode_window_s]`` (decimated to <= 600 samples); the oscillatory modes
  (f > 0.05 Hz) by decreasing amplitude, at most 3, each with the fit's relative residual.
- ``speed_dev_integral``: ∫|ωi − ω1| dt over 2–10 s (clipped to the run) per non-reference machine.
- ``control_energy``: Σ u² h over the applied commands, i.e. those answering samples before the
  last measurement (the command of the last sample is never held over an interval); h = the
  measurement sample period (median).
- ``time_at_limit_s``: time any applied TCSC command sits at a limit; limits from the CLI or from
  diagnostics keys ``u_min_pu``/``u_max_pu``; None when unknown.
- ``step_time_ms``: ``{median, p99, max, last}`` from the last controller diagnostics carrying
  ``step_median_ms`` & co (tcsc_ros.runtime's step timer); empty when none was recorded.
- ``tcsc_bus_voltage``: largest / smallest TCSC-bus voltage magnitude over the run and from
  ``t_clear_s`` on, and ``outside_band`` when it leaves [0.8, 1.2] p.u. after clearing
  (tcsc_sim.routines.metrics.tcsc_bus_voltages).
- ``rejected`` / ``missed``: sum over diagnostic statuses of the last value of keys containing
  ``rejected`` / ``missed``, plus malformed arrays skipped by the reader; ``dropped``: the
  recorder's dropped + lost counters; ``missing_samples``: gaps in the sample index per topic.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from tcsc_control.bag.reader import RunData
from tcsc_sim.routines import metrics as M

MODE_MIN_FREQ_HZ = 0.05
MODE_MAX_SAMPLES = 600


def _first_event_time(run: RunData, *names: str) -> float | None:
    for name in names:
        times = [e.t_s for e in run.events if e.name == name]
        if times:
            return float(min(times))
    return None


def _last_numeric(run: RunData, needle: str, exclude_prefix: str | None = None,
                  exact: bool = False) -> dict[str, float]:
    """Last value per (status, key) over the diagnostics for keys containing ``needle`` (equal to
    it with ``exact``). A comma-separated list (one value per TCSC) gives one entry per element."""
    last: dict[str, float] = {}
    for rec in run.diagnostics:
        if exclude_prefix and rec.name.startswith(exclude_prefix):
            continue
        for key, value in rec.values.items():
            if key == needle if exact else needle in key:
                for j, text in enumerate(str(value).split(',')):
                    try:
                        v = float(text)
                    except ValueError:
                        continue
                    if math.isfinite(v):
                        last[f'{rec.name}/{key}/{j}'] = v
    return last


def _step_times(run: RunData) -> dict[str, float]:
    for rec in reversed(run.diagnostics):
        if 'step_median_ms' in rec.values:
            out = {}
            for key in ('median', 'p99', 'max', 'last'):
                try:
                    out[key] = float(rec.values[f'step_{key}_ms'])
                except (KeyError, ValueError):
                    pass
            return out
    return {}


def _limits(run: RunData, u_limits: tuple[float, float] | None) -> tuple[float, float] | None:
    if u_limits is not None:
        return float(u_limits[0]), float(u_limits[1])
    lo = _last_numeric(run, 'u_min_pu', exact=True)
    hi = _last_numeric(run, 'u_max_pu', exact=True)
    if lo and hi:
        return min(lo.values()), max(hi.values())
    return None


def _modes(t: np.ndarray, y: np.ndarray, t0: float, window_s: float) -> list[dict[str, float]]:
    mask = (t >= t0 - 1e-9) & (t <= t0 + window_s + 1e-9)
    tt, yy = t[mask], y[mask]
    if tt.size < 8:
        return []
    step = max(1, int(math.ceil(tt.size / MODE_MAX_SAMPLES)))
    tt, yy = tt[::step], yy[::step]
    try:
        fit = M.matrix_pencil_modes(tt, yy)
    except (M.MetricsError, np.linalg.LinAlgError):
        return []
    osc = sorted((m for m in fit.modes if m.freq_hz > MODE_MIN_FREQ_HZ),
                 key=lambda m: m.amplitude, reverse=True)[:3]
    return [{'freq_hz': m.freq_hz, 'damping_ratio': m.damping_ratio, 'residual': fit.residual}
            for m in osc]


def compute_metrics(run: RunData, *, settle_band_deg: float = 1.0, mode_window_s: float = 10.0,
                    speed_window_s: tuple[float, float] = (2.0, 10.0),
                    u_limits: tuple[float, float] | None = None) -> dict[str, Any]:
    """The per-run metrics (JSON-ready dict: the issue's keys first, then the extra ones)."""
    ang = run.require('grid/rotor_angles')
    t, delta = ang.t_s, ang.values
    order = np.argsort(t, kind='stable')
    t, delta = t[order], delta[order]
    deg = np.degrees(delta)
    lost = any(e.name == 'lost_synchronism' for e in run.events) or bool(
        _last_numeric(run, 'lost_synchronism_at_s'))
    stable = (not lost) and bool(np.all(np.abs(deg) <= 180.0))
    t_clear = _first_event_time(run, 'fault_cleared', 'fault_applied')
    t_clear = float(t[0]) if t_clear is None else t_clear
    final = delta[-1]
    settling = (M.settling_time(t, delta, final, math.radians(settle_band_deg), t_from_s=float(t[0]))
                if stable else None)
    peak = M.peak_deviation(t, delta, delta[0])

    out: dict[str, Any] = {
        'bag': run.path,
        'stable': stable,
        'rel_angle_deg': {'min': deg.min(axis=0).tolist(), 'max': deg.max(axis=0).tolist(),
                          'final': deg[-1].tolist()},
        'settling_s': settling,
        'modes': _modes(t, delta, t_clear, mode_window_s),
        'control_energy': None,
        'time_at_limit_s': None,
        'messages': dict(sorted(run.messages.items())),
    }
    cmd = run.series.get('tcsc/susceptance_cmd')
    applied = None if cmd is None else cmd.sample < int(ang.sample.max())
    if applied is not None and applied.any():
        order_u = np.argsort(cmd.sample[applied], kind='stable')
        u = cmd.values[applied][order_u]
        h = float(np.median(np.diff(t))) if t.size > 1 else 0.0
        out['control_energy'] = M.control_energy(u, h)
        lim = _limits(run, u_limits)
        if lim is not None:
            out['time_at_limit_s'] = M.time_at_limit(u, lim[0], lim[1], h)
    out['machines'] = [int(i) for i in ang.item_ids]
    out['peak_deg'] = np.degrees(peak).tolist()
    out['lost_synchronism'] = lost
    out['t_clear_s'] = t_clear
    spd = run.series.get('grid/rotor_speeds')
    out['speed_dev_integral'] = None
    if spd is not None and spd.values.shape[1] > 1:
        so = np.argsort(spd.t_s, kind='stable')
        ts, w = spd.t_s[so], spd.values[so]
        lo, hi = speed_window_s[0], min(speed_window_s[1], float(ts[-1]))
        try:
            out['speed_dev_integral'] = M.speed_deviation_integral(ts, w, lo, hi).tolist()
        except M.MetricsError:
            pass
    out['step_time_ms'] = _step_times(run)
    recorder = 'tcsc_recorder'
    # The nodes' own counters (as the scenario runner sums them), not e.g. ctrl_rejected_samples.
    out['rejected'] = int(sum(_last_numeric(run, 'rejected', recorder, exact=True).values())
                          + sum(run.rejected.values()))
    out['missed'] = int(sum(_last_numeric(run, 'missed', recorder, exact=True).values()))
    dropped = _last_numeric(run, 'messages_dropped')
    lost_dds = _last_numeric(run, 'messages_lost')
    custom = run.custom_data.get('tcsc_wac.messages_dropped')
    out['dropped'] = (int(custom) if custom is not None else int(sum(dropped.values()))) + int(
        sum(lost_dds.values()))
    out['missing_samples'] = {s.topic: _missing_samples(s) for s in run.series.values()
                              if s.topic != 'grid/events'}
    out['events'] = [{'t_s': e.t_s, 'event': e.name, 'bus_from': e.bus_from, 'bus_to': e.bus_to}
                     for e in run.events]
    out['sim_time_s'] = float(t[-1] - t[0])
    ph = run.series.get('grid/tcsc_phasors')
    out['tcsc_bus_voltage'] = {}
    if ph is not None and ph.values.size:
        po = np.argsort(ph.t_s, kind='stable')
        out['tcsc_bus_voltage'] = M.tcsc_bus_voltages(
            ph.t_s[po], ph.values[po], t_clear,
            t_end_s=_first_event_time(run, 'lost_synchronism'))
    return out


def _missing_samples(series) -> int:
    """Gaps in the sample index; PMU frames (grid/pmu_frames) come at their reporting rate, one
    per ``stride`` control samples (the gcd of the index steps), so gaps count in frames."""
    if series.topic != 'grid/pmu_frames':
        return series.missing_samples()
    u = np.unique(series.sample)
    if u.size < 2:
        return 0
    stride = int(np.gcd.reduce(np.diff(u)))
    return int((u[-1] - u[0]) // stride + 1 - u.size)
