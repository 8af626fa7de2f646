"""The shared minimizer: complementary DFP with an inexact line search and bound constraints.

dissertation Sec. 4.7, used by the Chapter 3, 4 and 5 predictive controllers.

* Search direction d = -H g, with H an approximation of the inverse Hessian, H = I at the start
  (or the caller's ``H0``, e.g. the previous sample's H for a warm start).
* (4.61) complementary DFP update, which is the BFGS update of the inverse Hessian::

      H+ = H - (σγᵀH + Hγσᵀ)/(γᵀσ) + [1 + γᵀHγ/(γᵀσ)] σσᵀ/(γᵀσ)

  The update is skipped when the curvature γᵀσ is not positive (the inexact line search (4.62)
  does not enforce the Wolfe curvature condition, so this can happen on non-convex functions).
  The first update after starting/restarting from the identity rescales H by γᵀσ/γᵀγ
  (Shanno–Phua); this is not in the text but makes H = I usable on badly scaled problems such as
  the GPC criteria, whose Hessians are O(1e-2) in p.u. susceptance.
* (4.62) inexact line search: λ = 1, ω, ω², ... is accepted when Δf/(gᵀσ) ≥ μ (σ = λd), i.e. the
  Armijo condition. μ = 1e-4, ω = 0.1 as in the text.
* Restart with H = I whenever dᵀg ≥ 0 (not a descent direction), or when the line search fails
  with a non-identity H.
* Bounds lower ≤ u ≤ upper by active-set projection (4.63)-(4.72): with C = [I, -I] and
  b = [lower; -upper] (b is 2M×1; the text is ambiguous on its size), the projected matrix (4.67)-(4.68)
  H_q = H - H C_q (C_qᵀ H C_q)⁻¹ C_qᵀ H has zero rows/columns on the active bounds; a new bound met
  by a step is added with (4.66); the multipliers are (4.69) L = (C_qᵀC_q)⁻¹C_qᵀ g (for bounds:
  L = g_i at a lower bound, -g_i at an upper bound; multipliers above -1e-12·max(1, |f|) count as
  zero) and only the most negative one is released, with (4.70)-(4.71), which for a bound reduces
  to H ← H_q + e_r e_rᵀ — here H ← H_q + s e_r e_rᵀ with s the mean free diagonal of H (or the
  last γᵀσ/γᵀγ), so the released direction gets H's scale (not in the text). A bound is released when
  the search on the current face has converged, or earlier when its multiplier dominates the free
  gradient (|L_r| ≥ ‖g_free‖∞, a standard anti-stalling rule; the text does not say when).

Objective: ``fun(u) -> (f, gradient)``. If ``fun`` also has ``value(u) -> f`` (the same f), the
line-search trials call it first and ask for the gradient only where (4.62) accepts: most
rejected trials then cost one forward prediction instead of a prediction and its gradient (the
iterates, and the evaluation count, are the same).

Stopping: converged when ‖d‖∞ ≤ tol or ‖σ‖∞ ≤ tol (Algorithm 4.2 step 7) and no multiplier is
negative (status 'converged'); also when even the steepest-descent step cannot decrease f
because the predicted decrease -gᵀd is below 1e-12·max(1, |f|), i.e. f's round-off
(status 'precision_limit', converged=True). Other statuses: 'max_iter', 'line_search_failed',
'stalled' (bound additions/releases cycling without a step). ``max_iter`` counts accepted steps (the text uses ~10 per control sample).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ['MinimizerError', 'MinimizeResult', 'minimize_cdfp']

ObjectiveFn = Callable[[np.ndarray], tuple[float, np.ndarray]]


class MinimizerError(ValueError):
    """Invalid arguments to the minimizer, or an objective that is not finite at the start."""


@dataclass
class MinimizeResult:
    """Outcome of :func:`minimize_cdfp`. ``H`` is the final (projected) inverse-Hessian estimate,
    useful as the next sample's ``H0``."""

    u: np.ndarray
    f: float
    grad: np.ndarray
    iterations: int
    evaluations: int
    converged: bool
    restarts: int
    active_lower: np.ndarray
    active_upper: np.ndarray
    releases: int
    status: str
    H: np.ndarray | None = None


def _as_bound(value, m: int, name: str, fill: float) -> np.ndarray:
    if value is None:
        return np.full(m, fill)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if math.isnan(value):
            raise MinimizerError(f'{name} must not contain NaN')
        return np.full(m, float(value))
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(m, float(arr))
    if arr.shape != (m,):
        raise MinimizerError(f'{name} must be a scalar or have shape ({m},), got shape {arr.shape}')
    if np.isnan(arr).any():
        raise MinimizerError(f'{name} must not contain NaN')
    return arr.copy()


def _check_positive(name: str, value: float, upper_open: float | None = None) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise MinimizerError(f'{name} must be a number, got {value!r}') from exc
    if not math.isfinite(v) or v <= 0.0 or (upper_open is not None and v >= upper_open):
        allowed = f'0 < {name} < {upper_open}' if upper_open is not None else f'{name} > 0'
        raise MinimizerError(f'{name} = {value!r} is out of range; allowed: {allowed}')
    return v


def _evaluate(fun: ObjectiveFn, u: np.ndarray, m: int) -> tuple[float, np.ndarray] | None:
    """Call the objective; None when the value or gradient is not finite."""
    out = fun(u)
    try:
        f, g = out
    except (TypeError, ValueError) as exc:
        raise MinimizerError('fun(u) must return a pair (f, gradient)') from exc
    f = float(f)
    if type(g) is not np.ndarray or g.dtype != np.float64:
        g = np.asarray(g, dtype=float)
    if g.shape != (m,):
        raise MinimizerError(f'the gradient returned by fun has shape {g.shape}, expected ({m},)')
    if not math.isfinite(f) or not np.isfinite(g).all():
        return None
    return f, g


def check_options(max_iter, max_backtracks, tol, mu, omega) -> tuple[float, float, float]:
    """Validate the iteration options of :func:`minimize_cdfp`; returns (tol, mu, omega) as floats."""
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
        raise MinimizerError(f'max_iter must be an integer >= 0, got {max_iter!r}')
    if (isinstance(max_backtracks, bool) or not isinstance(max_backtracks, (int, np.integer))
            or max_backtracks < 1):
        raise MinimizerError(f'max_backtracks must be an integer >= 1, got {max_backtracks!r}')
    return _check_positive('tol', tol), _check_positive('mu', mu, 1.0), _check_positive('omega', omega, 1.0)


def initial_inverse_hessian(H0, m: int, check: bool = True) -> np.ndarray:
    """A copy of the caller's ``H0`` (m × m), checked symmetric positive definite unless not ``check``."""
    H = np.array(H0, dtype=float, copy=True)
    if H.shape != (m, m):
        raise MinimizerError(f'H0 must have shape ({m}, {m}), got {H.shape}')
    if check:
        scale = float(np.abs(H).max())
        if not math.isfinite(scale) or float(np.abs(H - H.T).max()) > 1e-10 * scale + 1e-300:
            raise MinimizerError('H0 must be finite and symmetric')
        try:
            np.linalg.cholesky(H)
        except np.linalg.LinAlgError as exc:
            raise MinimizerError('H0 must be positive definite') from exc
    return H


def _add_constraint(H: np.ndarray, i: int) -> None:
    """(4.66) with c = ±e_i: H ← H - H e_i e_iᵀ H / H_ii, in place; row/column i become zero."""
    hii = H[i, i]
    if hii > 0.0:
        col = H[:, i].copy()
        H -= np.outer(col, col) / hii
    H[i, :] = 0.0
    H[:, i] = 0.0


def _projected_identity(m: int, state: list[int]) -> np.ndarray:
    H = np.eye(m)
    for i, st in enumerate(state):
        if st:
            H[i, i] = 0.0
    return H


def _expand(fun, u, d, g, f, trial, sigma, u_new, lam_max, blocking, mu, omega, m,
            max_tries, box):
    """Expansion after an accepted full step with non-positive curvature (``expand=True``):
    λ = 1/ω, 1/ω², … while (4.62) holds and f keeps decreasing; returns the best trial."""
    evals = 0
    best = (trial[0], trial[1], sigma, u_new, False)
    if float((trial[1] - g) @ sigma) > 0.0:
        return (trial[0], trial[1], 0), sigma, u_new, False
    lam = 1.0
    for _ in range(max_tries):
        lam /= omega
        hit = lam >= lam_max
        step = lam_max if hit else lam
        cand = u + d * step
        if box is not None:
            lo, up, lo_l, up_l = box
            np.clip(cand, lo, up, out=cand)
            if hit:
                cand[blocking] = lo_l[blocking] if d[blocking] < 0.0 else up_l[blocking]
        sig = cand - u
        gs = float(g @ sig)
        if not gs < 0.0:
            break
        res = _evaluate(fun, cand, m)
        evals += 1
        if res is None or res[0] >= best[0] or (res[0] - f) / gs < mu:
            break
        best = (res[0], res[1], sig, cand, hit)
        if hit:
            break
    return (best[0], best[1], evals), best[2], best[3], best[4]


def minimize_cdfp(fun: ObjectiveFn, u0, *, lower=None, upper=None, max_iter: int = 10,
                  tol: float = 1e-8, mu: float = 1e-4, omega: float = 0.1,
                  max_backtracks: int = 30, H0=None, check_h0: bool = True,
                  expand: bool = False) -> MinimizeResult:
    """Minimize ``fun`` (returning ``(f, gradient)``) from ``u0``, optionally within bounds.

    ``lower``/``upper``: None (unbounded on that side), a scalar, or one value per variable.
    With bounds, ``u0`` is first projected into the box and every iterate stays feasible.
    ``H0``: symmetric positive-definite initial inverse Hessian (default I); it is checked
    (symmetry, Cholesky) unless ``check_h0=False`` (for hot loops whose H0 is SPD by construction).
    ``expand``: when the full step λ = 1 is accepted but the curvature along it is not positive
    (γᵀσ ≤ 0, no update of H, so the next step would be as short), also try λ = 1/ω, 1/ω², …
    (capped at the box) and keep the last one that still satisfies (4.62) and lowers f — not in
    the text; off by default. Without it, H = I on a nearly linear or concave stretch crawls by
    ‖g‖ per iteration.
    Raises :class:`MinimizerError` on invalid arguments or a non-finite objective at ``u0``.
    """
    u = np.array(u0, dtype=float, copy=True)
    if u.ndim == 0:
        u = u.reshape(1)
    if u.ndim != 1 or u.size == 0:
        raise MinimizerError(f'u0 must be a non-empty 1-D vector, got shape {np.shape(u0)}')
    if not np.isfinite(u).all():
        raise MinimizerError('u0 must be finite')
    m = u.size
    tol, mu, omega = check_options(max_iter, max_backtracks, tol, mu, omega)
    bounded = lower is not None or upper is not None
    if bounded:
        lo = _as_bound(lower, m, 'lower', -math.inf)
        up = _as_bound(upper, m, 'upper', math.inf)
        if (lo > up).any():
            bad = int(np.argmax(lo > up))
            raise MinimizerError(f'lower[{bad}] = {lo[bad]} > upper[{bad}] = {up[bad]}; '
                                 'need lower <= upper')
        bounded = bool(np.isfinite(lo).any() or np.isfinite(up).any())
    fresh_identity = H0 is None
    H = np.eye(m) if H0 is None else initial_inverse_hessian(H0, m, check_h0)

    value = getattr(fun, 'value', None)      # optional f-only evaluation (module doc)
    # Active-set bookkeeping in plain Python: state[i] = 0 free, 1 at lower, 2 at upper.
    state = [0] * m
    n_active = 0
    if bounded:
        np.clip(u, lo, up, out=u)
        lo_l, up_l = lo.tolist(), up.tolist()
    first = _evaluate(fun, u, m)
    if first is None:
        raise MinimizerError('fun is not finite at the (projected) starting point')
    f, g = first
    evaluations = 1

    # Initial active set: every bound met by (projected) u0; the release rule (4.69)-(4.71) then
    # frees those whose multiplier is negative, most negative first.
    if bounded:
        for i, ui in enumerate(u.tolist()):
            if ui <= lo_l[i]:
                state[i] = 1
            elif ui >= up_l[i]:
                state[i] = 2
            if state[i]:
                n_active += 1
                _add_constraint(H, i)

    iterations = restarts = releases = 0
    status = 'max_iter'
    converged = False
    stall_guard = 0  # releases/additions without a step, bounded to avoid cycling
    stall_limit = 4 * m + 4

    scale_hint = 1.0  # γᵀσ/γᵀγ of the last curvature update: the scale of H's diagonal

    def release_candidate(gl: list[float]) -> tuple[int, float, float]:
        """(index, multiplier) of the most negative multiplier (4.69) or (-1, 0), and ‖g_free‖∞.
        Multipliers above -1e-12·max(1, |f|) (f's round-off per unit step, as for
        'precision_limit') count as zero: a -1e-17 from round-off releases nothing."""
        r, best, gfree = -1, -1e-12 * max(1.0, abs(f)), 0.0
        for i, st in enumerate(state):
            if st == 0:
                a = abs(gl[i])
                if a > gfree:
                    gfree = a
            else:
                mult = gl[i] if st == 1 else -gl[i]
                if mult < best:
                    r, best = i, mult
        return r, best, gfree

    def release(r: int) -> None:
        nonlocal releases, n_active
        state[r] = 0
        n_active -= 1
        # (4.70): H_q + P c_r c_rᵀ P/(c_rᵀ P c_r) = H_q + e_r e_rᵀ for bounds, scaled here to H:
        # the mean diagonal of the free block (or the last γᵀσ/γᵀγ when nothing else is free),
        # since after the Shanno–Phua scaling H's diagonal can be far from 1 (not in the text)
        diag = [H[i, i] for i, st in enumerate(state) if st == 0 and i != r and H[i, i] > 0.0]
        H[r, r] += sum(diag) / len(diag) if diag else scale_hint
        releases += 1

    def activate(i: int, at_lower: bool) -> None:
        nonlocal n_active
        state[i] = 1 if at_lower else 2
        n_active += 1
        _add_constraint(H, i)

    while iterations < max_iter:
        d = H @ g
        d *= -1.0
        dnorm = float(np.abs(d).max())
        if n_active:
            r, lr, gfree = release_candidate(g.tolist())
            if r >= 0 and (dnorm <= tol or -lr >= gfree) and stall_guard < stall_limit:
                release(r)
                stall_guard += 1
                continue
        if dnorm <= tol:
            converged = True
            status = 'converged'
            break
        gd = float(g @ d)
        if gd >= 0.0:
            if fresh_identity:  # H is the projected identity: d = -g_free, gd < 0 unless g_free=0
                converged, status = True, 'converged'
                break
            H = _projected_identity(m, state)
            fresh_identity = True
            restarts += 1
            continue
        lam_max = math.inf
        blocking = -1
        if bounded:
            ul, dl = u.tolist(), d.tolist()
            for i in range(m):
                di = dl[i]
                if state[i] or di == 0.0:
                    continue
                ratio = (lo_l[i] - ul[i]) / di if di < 0.0 else (up_l[i] - ul[i]) / di
                if ratio < lam_max:
                    lam_max, blocking = ratio, i
            if lam_max <= 0.0:
                # A free variable sits on a bound and d points out of the box: activate it.
                activate(blocking, dl[blocking] < 0.0)
                stall_guard += 1
                if stall_guard > stall_limit:
                    status = 'stalled'
                    break
                continue
        # (4.62) inexact line search on λ = 1, ω, ω², ... (capped at the box).
        lam = 1.0
        accepted = False
        hit = False
        for _ in range(max_backtracks):
            hit = lam >= lam_max
            step = lam_max if hit else lam
            sigma = d * step
            u_new = u + sigma
            if bounded:
                np.clip(u_new, lo, up, out=u_new)
                if hit:
                    u_new[blocking] = lo_l[blocking] if d[blocking] < 0.0 else up_l[blocking]
                sigma = u_new - u
            gs = float(g @ sigma)
            if gs < 0.0:
                evaluations += 1
                if value is None:
                    trial = _evaluate(fun, u_new, m)
                else:   # f alone first; the gradient only where (4.62) accepts
                    fv = float(value(u_new))
                    trial = _evaluate(fun, u_new, m) \
                        if math.isfinite(fv) and (fv - f) / gs >= mu else None
                if trial is not None and (trial[0] - f) / gs >= mu:
                    accepted = True
                    break
            lam *= omega
        if not accepted:
            if not fresh_identity:
                H = _projected_identity(m, state)
                fresh_identity = True
                restarts += 1
                continue
            # From the identity too: either the decrease is below round-off of f (a minimum to
            # machine precision) or the objective is ill-behaved along -g.
            if -gd <= 1e-12 * max(1.0, abs(f)):
                converged, status = True, 'precision_limit'
            else:
                status = 'line_search_failed'
            break
        if expand and lam == 1.0 and not hit:
            trial, sigma, u_new, hit = _expand(fun, u, d, g, f, trial, sigma, u_new, lam_max,
                                               blocking, mu, omega, m, max_backtracks,
                                               (lo, up, lo_l, up_l) if bounded else None)
            evaluations += trial[2]
            trial = trial[:2]
        f_new, g_new = trial
        gamma = g_new - g
        u, f, g = u_new, f_new, g_new
        iterations += 1
        stall_guard = 0
        gam_sig = float(gamma @ sigma)
        if gam_sig > 1e-300:
            gg = float(gamma @ gamma)
            if gg > 0.0:
                scale_hint = gam_sig / gg
            if fresh_identity:
                if gg > 0.0:
                    H *= gam_sig / gg
                fresh_identity = False
            hg = H @ gamma
            ghg = float(gamma @ hg)
            # (4.61), complementary DFP = BFGS inverse update:
            # H += c σσᵀ - (σ hgᵀ + hg σᵀ)/γᵀσ, written with two outer products.
            v = hg / gam_sig
            w = sigma * ((1.0 + ghg / gam_sig) / gam_sig) - v
            H += sigma[:, None] * w          # np.outer's products, without its call overhead
            H -= v[:, None] * sigma
            if n_active:  # keep the projection exact against round-off
                for i, st in enumerate(state):
                    if st:
                        H[i, :] = 0.0
                        H[:, i] = 0.0
        if hit:
            activate(blocking, d[blocking] < 0.0)
        if float(np.abs(sigma).max()) <= tol:
            if n_active:
                r, _, _ = release_candidate(g.tolist())
                if r >= 0:
                    release(r)
                    continue
            converged, status = True, 'converged'
            break

    if status == 'max_iter':
        # Out of iterations: still report convergence if the last point satisfies the test.
        d = -(H @ g)
        if float(np.abs(d).max()) <= tol and (not n_active or release_candidate(g.tolist())[0] < 0):
            converged, status = True, 'converged'

    act_lo = np.array([st == 1 for st in state], dtype=bool)
    act_up = np.array([st == 2 for st in state], dtype=bool)
    return MinimizeResult(u=u, f=f, grad=g, iterations=iterations, evaluations=evaluations,
                          converged=converged, restarts=restarts, active_lower=act_lo,
                          active_upper=act_up, releases=releases, status=status, H=H)
