"""N-step bilinear generalized predictive control (Sec 5.5.4, 5.7, 5.8.1; Algorithm 5.2).

Criterion (5.40) over M per-machine models (5.67) sharing the one TCSC command; with M = 1,
w = chi = 0 it is (5.57):

    J(U) = sum_{i=1..N} { 1/2 sum_j v_j (y_{k+i-1,j} - yref_j)^2
                          + 1/2 sum_j w_j (y_{k+i-1,j} - y_{k+i-2,j})^2
                          + 1/2 sum_{j<l} chi_jl [(y_{k+i-1,j} - yref_j) - (y_{k+i-1,l} - yref_l)]^2
                          + 1/2 rho1 u_{k+i-2}^2 },     U = [u_{k-1} .. u_{k+N-2}]

Predictions (5.58)/(5.59) and derivatives Lambda (5.61)-(5.64) come from
:func:`bilinear_model.predict_horizon`; the gradient is (5.65)-(5.66) (plus the rate and
coherency terms of (5.40)). The minimization is the shared complementary DFP with active-set
bounds (Algorithm 4.2/4.3 via :func:`tcsc_control.minimizer.minimize_cdfp`), warm-started from the
previous solution shifted by one sample.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from tcsc_control.interface import ControllerConfigError
from tcsc_control.minimizer import minimize_cdfp
from tcsc_control.stc.bilinear_model import predict_horizon


@dataclass
class MachineModel:
    """One per-machine bilinear model (5.67) with its current histories (newest first)."""

    theta: Sequence[float]
    order: int
    y_past: Sequence[float]     # y_{k-1,j} .. y_{k-n,j}
    u_past: Sequence[float]     # u_{k-2} .. u_{k-n}


def gpc_cost_grad(U: Sequence[float], models: Sequence[MachineModel], yref: Sequence[float],
                  rho1: float, v: Sequence[float] | None = None, w: Sequence[float] | None = None,
                  chi: Sequence[Sequence[float]] | None = None) -> tuple[float, list[float]]:
    """(5.40) and its gradient (5.65) for the control sequence U."""
    N = len(U)
    M = len(models)
    v = [1.0] * M if v is None else v
    preds = [predict_horizon(m.theta, m.order, m.y_past, m.u_past, U) for m in models]
    J = 0.0
    g = [rho1 * float(u) for u in U]
    for u in U:
        J += 0.5 * rho1 * u * u
    for j, (Y, lam) in enumerate(preds):
        vj = v[j]
        wj = w[j] if w is not None else 0.0
        rj = yref[j]
        y_prev = models[j].y_past[0]
        for i in range(N):
            e = Y[i] - rj
            row = lam[i]
            if vj:
                J += 0.5 * vj * e * e
                for m in range(i + 1):
                    g[m] += vj * e * row[m]
            if wj:
                d = Y[i] - (Y[i - 1] if i else y_prev)
                J += 0.5 * wj * d * d
                prow = lam[i - 1] if i else None
                for m in range(i + 1):
                    g[m] += wj * d * (row[m] - (prow[m] if prow is not None and m < i else 0.0))
    if chi is not None:
        for j in range(M):
            for l in range(j + 1, M):
                x = chi[j][l]
                if not x:
                    continue
                Yj, lj = preds[j]
                Yl, ll = preds[l]
                for i in range(N):
                    d = (Yj[i] - yref[j]) - (Yl[i] - yref[l])
                    J += 0.5 * x * d * d
                    for m in range(i + 1):
                        g[m] += x * d * (lj[i][m] - ll[i][m])
    return J, g


@dataclass
class NGPCResult:
    u: float                    # u_{k-1}, the applied command
    U: np.ndarray               # the whole optimized sequence
    cost: float
    iterations: int
    evaluations: int
    converged: bool
    status: str
    at_bound: bool
    solve_ms: float


def solve_ngpc(models: Sequence[MachineModel], yref: Sequence[float], rho1: float, horizon: int,
               U0: Sequence[float] | None = None, u_min: float | None = None,
               u_max: float | None = None, v=None, w=None, chi=None, max_iter: int = 10,
               tol: float = 1e-8, H0: np.ndarray | None = None) -> NGPCResult:
    """Algorithm 5.2 (M = 1) / the minimization step of Algorithm 5.3 (M > 1)."""
    if horizon < 1:
        raise ControllerConfigError(f'horizon N must be >= 1, got {horizon}')
    if not rho1 >= 0:
        raise ControllerConfigError(f'rho1 must be >= 0, got {rho1}')
    if len(yref) != len(models):
        raise ControllerConfigError(f'need one yref per machine model ({len(models)}), got {len(yref)}')
    u0 = np.zeros(horizon) if U0 is None else np.asarray(U0, dtype=float)
    if u0.shape != (horizon,):
        raise ControllerConfigError(f'U0 must have N = {horizon} entries')
    lo = -np.inf if u_min is None else u_min
    hi = np.inf if u_max is None else u_max
    u0 = np.clip(u0, lo, hi)

    def fun(U: np.ndarray):
        J, g = gpc_cost_grad(U.tolist(), models, yref, rho1, v, w, chi)
        return J, np.asarray(g)

    t0 = time.perf_counter()
    res = minimize_cdfp(fun, u0, lower=u_min, upper=u_max, max_iter=max_iter, tol=tol, H0=H0)
    ms = 1e3 * (time.perf_counter() - t0)
    U = np.asarray(res.u, dtype=float)
    return NGPCResult(u=float(U[0]), U=U, cost=float(res.f), iterations=res.iterations,
                      evaluations=res.evaluations, converged=bool(res.converged), status=res.status,
                      at_bound=bool(np.any(res.active_lower) or np.any(res.active_upper)), solve_ms=ms)


def shifted_warm_start(U_prev: np.ndarray | None, horizon: int) -> np.ndarray:
    """Previous solution shifted by one sample (last entry repeated); zeros the first time."""
    if U_prev is None or len(U_prev) != horizon:
        return np.zeros(horizon)
    return np.concatenate([U_prev[1:], U_prev[-1:]])
