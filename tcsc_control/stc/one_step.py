"""One-step-ahead bilinear predictive controllers (Sec 5.5.1-5.5.3, 5.6.1).

Each machine j predicts y_{k,j} = E_j + b0_j u_{k-1} (5.46), affine in the single TCSC command, so
every one-step criterion is a quadratic in u_{k-1} with a closed-form minimizer:

* (5.37) J = 1/2 sum_j v_j (y_kj - yref_j)^2 + 1/2 rho1 u^2
* (5.38) adds 1/2 sum_j w_j (y_kj - y_{k-1,j})^2 (discrete rate terms)
* (5.39) adds 1/2 sum_{j<i} chi_ji [(y_kj - yref_j) - (y_ki - yref_i)]^2 ("coherencing")

With bounds on u the constrained minimizer of a convex scalar quadratic is the clipped one, so
``solve_one_step`` is exact with constraints too. ``closed_loop_F`` is the state-space analysis
(5.47)-(5.51).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from tcsc_control.interface import ControllerConfigError
from tcsc_control.stc.bilinear_model import OneStepTerms, state_space


@dataclass
class OneStepResult:
    u: float               # the (clipped) minimizer u_{k-1}
    u_unconstrained: float
    cost: float            # criterion at u
    at_bound: int          # -1 lower, +1 upper, 0 interior


def one_step_cost(u: float, terms: Sequence[OneStepTerms], yref: Sequence[float], rho1: float,
                  v: Sequence[float] | None = None, w: Sequence[float] | None = None,
                  y_prev: Sequence[float] | None = None,
                  chi: Sequence[Sequence[float]] | None = None) -> float:
    """Value of (5.37)/(5.38)/(5.39) at u."""
    M = len(terms)
    v = [1.0] * M if v is None else v
    e = [t.E + t.b0 * u - r for t, r in zip(terms, yref)]
    J = 0.5 * rho1 * u * u + 0.5 * sum(vj * ej * ej for vj, ej in zip(v, e))
    if w is not None:
        J += 0.5 * sum(wj * (t.E + t.b0 * u - yp) ** 2 for wj, t, yp in zip(w, terms, y_prev))
    if chi is not None:
        for j in range(M):
            for i in range(j + 1, M):
                if chi[j][i]:
                    J += 0.5 * chi[j][i] * (e[j] - e[i]) ** 2
    return J


def solve_one_step(terms: Sequence[OneStepTerms], yref: Sequence[float], rho1: float,
                   v: Sequence[float] | None = None, w: Sequence[float] | None = None,
                   y_prev: Sequence[float] | None = None,
                   chi: Sequence[Sequence[float]] | None = None,
                   u_min: float = -np.inf, u_max: float = np.inf) -> OneStepResult:
    """Closed-form minimizer of (5.37) (w, chi None), (5.38) (w given, with y_prev = y_{k-1,j}) or
    (5.39) (chi an upper-triangular M x M weight array).

    dJ/du = sum_j v_j b0_j (E_j - yref_j + b0_j u) + sum_j w_j b0_j (E_j - y_prev_j + b0_j u)
            + sum_{j<i} chi_ji (b0_j - b0_i)(d_ji + (b0_j - b0_i) u) + rho1 u = 0.
    """
    M = len(terms)
    if M < 1:
        raise ControllerConfigError('one-step controller needs at least one machine model')
    if not rho1 > 0 and not any(t.b0 for t in terms):
        raise ControllerConfigError('one-step criterion is degenerate: rho1 = 0 and every b0 = 0')
    v = [1.0] * M if v is None else list(v)
    num = 0.0
    den = rho1
    for j, t in enumerate(terms):
        num += v[j] * t.b0 * (t.E - yref[j])
        den += v[j] * t.b0 * t.b0
    if w is not None:
        if y_prev is None:
            raise ControllerConfigError('rate weights w need y_prev (the outputs y_{k-1,j})')
        for j, t in enumerate(terms):
            num += w[j] * t.b0 * (t.E - y_prev[j])
            den += w[j] * t.b0 * t.b0
    if chi is not None:
        for j in range(M):
            for i in range(j + 1, M):
                x = chi[j][i]
                if x:
                    g = terms[j].b0 - terms[i].b0
                    d = (terms[j].E - yref[j]) - (terms[i].E - yref[i])
                    num += x * g * d
                    den += x * g * g
    if den <= 0.0:
        raise ControllerConfigError('one-step criterion is not convex (rho1 + sum of weights * b0^2 <= 0)')
    u0 = -num / den
    u = min(max(u0, u_min), u_max)
    at = -1 if u0 < u_min else (1 if u0 > u_max else 0)
    return OneStepResult(u=u, u_unconstrained=u0,
                         cost=one_step_cost(u, terms, yref, rho1, v, w, y_prev, chi), at_bound=at)


def closed_loop_F(theta: Sequence[float], order: int, X: Sequence[float], Qw: np.ndarray,
                  rho: float) -> tuple[np.ndarray, float, np.ndarray]:
    """(5.49)-(5.51) for yref = 0: returns (F(X), u, F(X) A). F has n-1 eigenvalues at 1 and one at
    1 - b0^T Q b0 / (rho + b0^T Q b0)."""
    A, B, C, _ = state_space(theta, order)
    X = np.asarray(X, dtype=float)
    b0 = B + C @ X
    s = rho + float(b0 @ Qw @ b0)
    u = -float(b0 @ Qw @ A @ X) / s                 # (5.49)
    F = np.eye(order) - np.outer(b0, b0) @ Qw / s   # (5.51)
    return F, u, F @ A
