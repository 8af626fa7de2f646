"""Weighted two-step-ahead bilinear controller (Sec 5.6.2, Appendix E, Remark 5.2).

Predictions: y_k = E1 + E2 u_{k-1}, y_{k+1} = E3 + E4 u_{k-1} + E5 u_k + E6 u_k u_{k-1}; criterion
(5.54) J = 1/2 (y_k - r_k)^2 + 1/2 (y_{k+1} - r_{k+1})^2 + 1/2 rho1 (u_{k-1}^2 + u_k^2); only u_{k-1}
is applied. Stationarity (5.55)-(5.56) f1 = f2 = 0 with the r/s coefficients.

Two solvers:

* ``solve_newton``: Appendix E, u <- u - F'^{-1} F from the previous converged values, with the
  positive-definiteness check of F' (= the Hessian of (5.54)); when F' is not PD, rho1 is raised
  (it enters only r2 and s3, i.e. F' + d*I) until it is [R: the OCR's PD test prints r6 u_{k-1};
  the Hessian gives r6 u_k^2].
* ``solve_global`` (Remark 5.2): every real stationary point. f1 is linear in u_{k-1} with
  coefficient r2 + r4 u_k + r6 u_k^2 = rho1 + E2^2 + (E4 + E6 u_k)^2 > 0, so u_{k-1} is a rational
  function of u_k; substituting into f2 leaves one polynomial of degree <= 5 in u_k (Bezout's 9
  counts solutions at infinity). With bounds, the four box edges (each a convex 1-D quadratic) are
  added; J is evaluated at every candidate and the smallest wins: the exact constrained optimum.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from tcsc_control.interface import ControllerConfigError
from tcsc_control.stc.bilinear_model import split_theta


@dataclass
class TwoStepTerms:
    E1: float
    E2: float
    E3: float
    E4: float
    E5: float
    E6: float


def two_step_terms(theta: Sequence[float], order: int, y_past: Sequence[float],
                   u_past: Sequence[float]) -> TwoStepTerms:
    """E1..E6 of Sec 5.6.2 (with the n = 1 and n = 2 special cases)."""
    a, b, c = split_theta(theta, order)
    n = order
    E1 = sum(a[i] * y_past[i] for i in range(n))
    for i in range(1, n):
        E1 += (b[i] + c[i] * y_past[i]) * u_past[i - 1]
    E2 = b[0] + c[0] * y_past[0]
    E3 = a[0] * E1
    for i in range(1, n):                        # a_i y_{k+1-i}, i = 2..n -> y_past[i-2]
        E3 += a[i] * y_past[i - 1]
    for i in range(2, n):                        # i = 3..n: (b_i + c_i y_{k+1-i}) u_{k+1-i}
        E3 += (b[i] + c[i] * y_past[i - 1]) * u_past[i - 2]
    E4 = a[0] * E2 + ((b[1] + c[1] * y_past[0]) if n > 1 else 0.0)
    E5 = b[0] + c[0] * E1
    E6 = c[0] * E2
    return TwoStepTerms(E1, E2, E3, E4, E5, E6)


def rs_coefficients(E: TwoStepTerms, r_k: float, r_k1: float, rho1: float):
    """(r1..r6), (s1..s6) of (5.55)-(5.56)."""
    d1 = E.E1 - r_k
    d3 = E.E3 - r_k1
    r = (d1 * E.E2 + d3 * E.E4, E.E2 ** 2 + E.E4 ** 2 + rho1, E.E4 * E.E5 + d3 * E.E6,
         2 * E.E4 * E.E6, E.E5 * E.E6, E.E6 ** 2)
    s = (d3 * E.E5, E.E4 * E.E5 + d3 * E.E6, rho1 + E.E5 ** 2, 2 * E.E5 * E.E6, E.E4 * E.E6, E.E6 ** 2)
    return r, s


def cost(E: TwoStepTerms, u1: float, u2: float, r_k: float, r_k1: float, rho1: float) -> float:
    """(5.54) at (u_{k-1}, u_k) = (u1, u2)."""
    e1 = E.E1 + E.E2 * u1 - r_k
    e2 = E.E3 + E.E4 * u1 + E.E5 * u2 + E.E6 * u1 * u2 - r_k1
    return 0.5 * (e1 * e1 + e2 * e2 + rho1 * (u1 * u1 + u2 * u2))


def stationarity(r, s, u1: float, u2: float) -> tuple[float, float]:
    """(f1, f2) of (5.55)-(5.56)."""
    f1 = r[0] + r[1] * u1 + r[2] * u2 + r[3] * u2 * u1 + r[4] * u2 * u2 + r[5] * u2 * u2 * u1
    f2 = s[0] + s[1] * u1 + s[2] * u2 + s[3] * u2 * u1 + s[4] * u1 * u1 + s[5] * u2 * u1 * u1
    return f1, f2


def jacobian(r, s, u1: float, u2: float) -> tuple[float, float, float, float]:
    """F' of Appendix E (row-major); it is the (symmetric) Hessian of (5.54)."""
    return (r[1] + r[3] * u2 + r[5] * u2 * u2,
            r[2] + r[3] * u1 + 2 * r[4] * u2 + 2 * r[5] * u2 * u1,
            s[1] + s[3] * u2 + 2 * s[4] * u1 + 2 * s[5] * u2 * u1,
            s[2] + s[3] * u1 + s[5] * u1 * u1)


def _min_eig_sym(h11: float, h12: float, h22: float) -> float:
    m = 0.5 * (h11 + h22)
    return m - math.sqrt(0.25 * (h11 - h22) ** 2 + h12 * h12)


@dataclass
class TwoStepResult:
    u1: float                 # u_{k-1}, the applied command
    u2: float                 # u_k (recomputed next sample)
    cost: float
    iterations: int = 0
    converged: bool = True
    rho_used: float = 0.0     # rho1 after the PD adjustment (Newton)
    rho_raised: bool = False
    hessian_pd: bool = True
    candidates: int = 0       # stationary/boundary points compared (global)
    at_bound: bool = False


def solve_newton(E: TwoStepTerms, r_k: float, r_k1: float, rho1: float,
                 u_start: tuple[float, float] = (0.0, 0.0), max_iter: int = 20, tol: float = 1e-10,
                 pd_margin: float = 1e-6, u_min: float = -np.inf, u_max: float = np.inf) -> TwoStepResult:
    """Appendix E Newton iteration with the PD check / rho1 adjustment; the result is clipped to
    [u_min, u_max] (the text clamps the command)."""
    if not rho1 >= 0:
        raise ControllerConfigError(f'rho1 must be >= 0, got {rho1}')
    rho = float(rho1)
    u1, u2 = float(u_start[0]), float(u_start[1])
    if not (math.isfinite(u1) and math.isfinite(u2)):
        u1 = u2 = 0.0
    start = (u1, u2)
    raised = False
    converged = False
    it = 0
    r, s = rs_coefficients(E, r_k, r_k1, rho)
    for it in range(1, max_iter + 1):
        j11, j12, j21, j22 = jacobian(r, s, u1, u2)
        lmin = _min_eig_sym(j11, 0.5 * (j12 + j21), j22)
        if lmin < pd_margin:
            rho += pd_margin - lmin         # F' + d I is PD; rho1 enters r2 and s3 only
            raised = True
            r, s = rs_coefficients(E, r_k, r_k1, rho)
            j11, j12, j21, j22 = jacobian(r, s, u1, u2)
        f1, f2 = stationarity(r, s, u1, u2)
        det = j11 * j22 - j12 * j21
        if not (math.isfinite(det) and det != 0.0 and math.isfinite(f1) and math.isfinite(f2)):
            break                                   # singular / diverged: not converged
        d1 = (j22 * f1 - j12 * f2) / det
        d2 = (-j21 * f1 + j11 * f2) / det
        u1 -= d1
        u2 -= d2
        if not (math.isfinite(u1) and math.isfinite(u2)) or abs(u1) + abs(u2) > 1e12:
            u1, u2 = start
            break
        if abs(d1) + abs(d2) < tol * (1.0 + abs(u1) + abs(u2)):
            converged = True
            break
    j11, j12, j21, j22 = jacobian(r, s, u1, u2)
    pd = j11 > 0 and j11 * j22 - j12 * j21 > 0
    c1 = min(max(u1, u_min), u_max)
    c2 = min(max(u2, u_min), u_max)
    return TwoStepResult(u1=c1, u2=c2, cost=cost(E, c1, c2, r_k, r_k1, rho1), iterations=it,
                         converged=converged, rho_used=rho, rho_raised=raised, hessian_pd=pd,
                         at_bound=(c1 != u1 or c2 != u2))


def _pmul(p: Sequence[float], q: Sequence[float]) -> list[float]:
    """Product of two polynomials given by ascending coefficients (plain floats: tiny sizes)."""
    out = [0.0] * (len(p) + len(q) - 1)
    for i, a in enumerate(p):
        for j, b in enumerate(q):
            out[i + j] += a * b
    return out


def _pval(p: Sequence[float], x: float) -> float:
    acc = 0.0
    for c in reversed(p):
        acc = acc * x + c
    return acc


def stationary_points(E: TwoStepTerms, r_k: float, r_k1: float, rho1: float,
                      imag_tol: float = 1e-7) -> list[tuple[float, float]]:
    """All real solutions of (5.55)-(5.56) (Remark 5.2), via the degree-5 resultant in u_k."""
    r, s = rs_coefficients(E, r_k, r_k1, rho1)
    num = [r[0], r[2], r[4]]                 # u_{k-1} = -num(u_k) / den(u_k)
    den = [r[1], r[3], r[5]]
    a = _pmul([s[0], s[2]], _pmul(den, den))
    b = _pmul([s[1], s[3]], _pmul(num, den))
    c = _pmul([s[4], s[5]], _pmul(num, num))
    poly = [a[i] - b[i] + c[i] for i in range(6)]
    scale = max(abs(v) for v in poly)
    if scale == 0.0:
        raise ControllerConfigError('two-step stationarity is degenerate (identically zero resultant)')
    while abs(poly[-1]) <= 1e-14 * scale:    # drop vanishing leading coefficients
        poly.pop()
    deg = len(poly) - 1
    if deg == 0:
        return []
    if deg == 1:
        roots = [complex(-poly[0] / poly[1])]
    else:                                    # companion-matrix eigenvalues
        comp = np.zeros((deg, deg))
        comp[0, :] = [-poly[deg - 1 - i] / poly[deg] for i in range(deg)]
        comp[np.arange(1, deg), np.arange(deg - 1)] = 1.0
        roots = np.linalg.eigvals(comp).tolist()
    dpoly = [i * poly[i] for i in range(1, deg + 1)]
    pts = []
    for z in roots:
        if abs(z.imag) > imag_tol * (1.0 + abs(z.real)):
            continue
        u2 = float(z.real)
        for _ in range(3):                   # polish on the univariate resultant
            d = _pval(dpoly, u2)
            if d == 0.0:
                break
            u2 -= _pval(poly, u2) / d
        pts.append((-_pval(num, u2) / _pval(den, u2), u2))
    return pts


def solve_global(E: TwoStepTerms, r_k: float, r_k1: float, rho1: float,
                 u_min: float = -np.inf, u_max: float = np.inf) -> TwoStepResult:
    """Remark 5.2: evaluate (5.54) at every stationary point inside the box and at the minimizers
    on the box edges; return the smallest. Requires rho1 > 0 (J coercive)."""
    if not rho1 > 0:
        raise ControllerConfigError(f'global two-step solve needs rho1 > 0, got {rho1}')
    cands = [p for p in stationary_points(E, r_k, r_k1, rho1)
             if u_min <= p[0] <= u_max and u_min <= p[1] <= u_max]
    n_interior = len(cands)
    finite = [b for b in (u_min, u_max) if math.isfinite(b)]
    for ub in finite:
        # u_{k-1} = ub: y_{k+1} = alpha + beta u_k, a convex quadratic in u_k
        alpha = E.E3 + E.E4 * ub - r_k1
        beta = E.E5 + E.E6 * ub
        u2 = min(max(-alpha * beta / (beta * beta + rho1), u_min), u_max)
        cands.append((ub, u2))
        # u_k = ub: y_k and y_{k+1} affine in u_{k-1}
        e1 = E.E1 - r_k
        g = E.E3 + E.E5 * ub - r_k1
        h = E.E4 + E.E6 * ub
        u1 = min(max(-(e1 * E.E2 + g * h) / (E.E2 ** 2 + h * h + rho1), u_min), u_max)
        cands.append((u1, ub))
    if not cands:
        raise ControllerConfigError('two-step global solve found no candidate (numerical failure)')
    best = min(cands, key=lambda p: cost(E, p[0], p[1], r_k, r_k1, rho1))
    r, s = rs_coefficients(E, r_k, r_k1, rho1)
    j11, j12, j21, j22 = jacobian(r, s, best[0], best[1])
    return TwoStepResult(u1=float(best[0]), u2=float(best[1]),
                         cost=float(cost(E, best[0], best[1], r_k, r_k1, rho1)),
                         rho_used=rho1, hessian_pd=bool(j11 > 0 and j11 * j22 - j12 * j21 > 0),
                         candidates=len(cands), at_bound=bool(len(cands) > n_interior and
                         best not in cands[:n_interior]))
