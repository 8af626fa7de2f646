"""Trajectory metrics shared by the offline studies, the scenario runner and bag analysis.

All functions take plain arrays (time in s, angles in rad, speeds and controls in p.u.) so that a
trajectory computed in-process and one read back from a bag give the same numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class MetricsError(ValueError):
    """Arrays of inconsistent shape or an empty window given to a metric."""


def _as_2d(x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    return a[:, None] if a.ndim == 1 else a


def _check_time(t_s: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t_s, dtype=float)
    a = _as_2d(x)
    if t.ndim != 1 or a.shape[0] != t.size:
        raise MetricsError(f'time has {t.size} samples but the signal has shape {a.shape}')
    if t.size == 0:
        raise MetricsError('empty trajectory')
    return t, a


def peak_deviation(t_s: np.ndarray, x: np.ndarray, x_ref: np.ndarray | float,
                   t_from_s: float = -math.inf) -> np.ndarray:
    """max |x(t) - x_ref| over t >= t_from_s, per column (the first-swing peak for a stable run)."""
    t, a = _check_time(t_s, x)
    mask = t >= t_from_s
    if not mask.any():
        raise MetricsError(f'no sample at or after t = {t_from_s} s')
    return np.max(np.abs(a[mask] - np.asarray(x_ref, dtype=float)), axis=0)


def settling_time(t_s: np.ndarray, x: np.ndarray, x_ref: np.ndarray | float, band: float,
                  t_from_s: float = 0.0) -> float | None:
    """Time (from ``t_from_s``) after which every column stays within ±band of x_ref.

    Returns None when the signal is still outside the band at the last sample (not settled).
    """
    t, a = _check_time(t_s, x)
    outside = np.any(np.abs(a - np.asarray(x_ref, dtype=float)) > band, axis=1) & (t >= t_from_s)
    if not outside.any():
        return 0.0
    last = int(np.flatnonzero(outside)[-1])
    if last == t.size - 1:
        return None
    return float(t[last + 1] - t_from_s)


def control_energy(u: np.ndarray, h_s: float) -> float:
    """Σ u_k² h over all samples and TCSCs."""
    return float(np.sum(np.square(np.asarray(u, dtype=float))) * h_s)


def abs_control_integral(u: np.ndarray, h_s: float) -> float:
    """Σ |u_k| h over all samples and TCSCs."""
    return float(np.sum(np.abs(np.asarray(u, dtype=float))) * h_s)


def time_at_limit(u: np.ndarray, u_min: np.ndarray | float, u_max: np.ndarray | float,
                  h_s: float, rel_tol: float = 1e-6) -> float:
    """Time (s) during which any TCSC command sits at one of its limits."""
    a = _as_2d(u)
    lo = np.asarray(u_min, dtype=float)
    hi = np.asarray(u_max, dtype=float)
    tol = rel_tol * np.maximum(np.abs(hi - lo), 1e-12)
    at = np.any((a <= lo + tol) | (a >= hi - tol), axis=1)
    return float(np.count_nonzero(at) * h_s)


def speed_deviation_integral(t_s: np.ndarray, speeds_pu: np.ndarray, t_from_s: float = 2.0,
                             t_to_s: float = 10.0, reference: int = 0) -> np.ndarray:
    """∫ |ω_i - ω_ref| dt over [t_from_s, t_to_s] for each non-reference machine (trapezoid rule)."""
    t, w = _check_time(t_s, speeds_pu)
    mask = (t >= t_from_s - 1e-12) & (t <= t_to_s + 1e-12)
    if np.count_nonzero(mask) < 2:
        raise MetricsError(f'fewer than 2 samples in [{t_from_s}, {t_to_s}] s')
    dev = np.abs(np.delete(w, reference, axis=1) - w[:, [reference]])[mask]
    tt = t[mask]
    return np.sum(0.5 * (dev[1:] + dev[:-1]) * np.diff(tt)[:, None], axis=0)


@dataclass(frozen=True)
class FittedMode:
    """An oscillatory (or real) mode fitted to a signal."""

    freq_hz: float
    damping_ratio: float
    amplitude: float


@dataclass(frozen=True)
class ModeFit:
    modes: list[FittedMode]
    residual: float       # ‖y - y_fit‖ / ‖y‖ on the fitted window


def matrix_pencil_modes(t_s: np.ndarray, y: np.ndarray, order: int | None = None,
                        max_order: int = 8, svd_tol: float = 1e-3,
                        remove_mean: bool = False) -> ModeFit:
    """Fit a sum of damped exponentials to uniformly sampled ``y`` (matrix pencil method).

    ``y`` may have several columns (signals sharing their modes, e.g. the relative angles of all
    machines). An offset is fitted as a non-oscillatory mode (or removed first with
    ``remove_mean``, which biases short windows). The model order is the number of singular
    values above ``svd_tol`` × the largest (capped by ``max_order``) unless ``order`` is given.
    Returns the modes with non-negative frequency, lowest damping first, and the relative residual.
    """
    t, a = _check_time(t_s, y)
    if t.size < 8:
        raise MetricsError(f'need at least 8 samples for a mode fit, got {t.size}')
    dt = float(np.median(np.diff(t)))
    if not np.allclose(np.diff(t), dt, rtol=1e-3, atol=1e-9):
        raise MetricsError('matrix pencil needs uniformly sampled data')
    if remove_mean:
        a = a - a.mean(axis=0)
    n = a.shape[0]
    L = n // 2
    # Stack the Hankel matrices of all channels (shared poles).
    hank = np.vstack([np.lib.stride_tricks.sliding_window_view(a[:, c], L + 1)
                      for c in range(a.shape[1])])
    _, s, vh = np.linalg.svd(hank, full_matrices=False)
    if s[0] == 0.0:
        return ModeFit([], 0.0)
    m = order if order is not None else int(np.count_nonzero(s > svd_tol * s[0]))
    m = max(1, min(m, max_order, L))
    v = vh[:m].conj().T
    v1, v2 = v[:-1], v[1:]
    z = np.linalg.eigvals(np.linalg.pinv(v1) @ v2)
    z = z[np.abs(z) > 1e-12]
    lam = np.log(z.astype(complex)) / dt
    vand = np.exp(np.outer(t - t[0], lam))
    amps, *_ = np.linalg.lstsq(vand, a.astype(complex), rcond=None)
    fit = (vand @ amps).real
    residual = float(np.linalg.norm(a - fit) / max(np.linalg.norm(a), 1e-300))
    modes: list[FittedMode] = []
    for j, lj in enumerate(lam):
        if lj.imag < -1e-9:
            continue  # conjugate of a listed mode
        w_n = abs(lj)
        zeta = float(-lj.real / w_n) if w_n > 0 else 1.0
        modes.append(FittedMode(float(lj.imag / (2 * math.pi)), zeta, float(np.max(np.abs(amps[j])))))
    modes.sort(key=lambda md: md.damping_ratio)
    return ModeFit(modes, residual)


#: TCSC-bus voltage band after clearing (p.u.); a run outside it is flagged
VOLTAGE_BAND_PU: tuple[float, float] = (0.8, 1.2)


def tcsc_bus_voltages(t_s: np.ndarray, tcsc_phasors: np.ndarray, t_clear_s: float,
                      band_pu: tuple[float, float] = VOLTAGE_BAND_PU,
                      t_end_s: float | None = None) -> dict:
    """Largest and smallest TCSC-bus voltage magnitude, over the run and after clearing.

    ``tcsc_phasors``: (samples, m, 4) or (samples, 4 m) rows [V_from, θ_from, V_to, θ_to] per TCSC.
    ``outside_band``: some TCSC bus leaves ``band_pu`` after ``t_clear_s`` (during the fault
    low voltages are expected). ``t_end_s``: ignore samples after it (the loss of synchronism:
    a pole slip collapses the voltages, which says nothing about the TCSC). Empty dict for a case
    without TCSC phasors.
    """
    t = np.asarray(t_s, dtype=float)
    ph = np.asarray(tcsc_phasors, dtype=float)
    if ph.size == 0:
        return {}
    ph = ph.reshape(ph.shape[0], -1, 4)
    if ph.shape[0] != t.size:
        raise MetricsError(f'time has {t.size} samples but the phasors have {ph.shape[0]}')
    v = ph[:, :, (0, 2)].reshape(t.size, -1)
    if t_end_s is not None:
        keep = t <= t_end_s + 1e-9
        t, v = t[keep], v[keep]
    after = t > t_clear_s + 1e-9     # the sample at the clearing instant still shows the fault
    va = v[after] if after.any() else v[-1:]
    lo, hi = float(va.min()), float(va.max())
    return {'min_pu': float(v.min()), 'max_pu': float(v.max()),
            'min_after_clearing_pu': lo, 'max_after_clearing_pu': hi,
            'band_pu': list(band_pu), 'outside_band': bool(lo < band_pu[0] or hi > band_pu[1])}
