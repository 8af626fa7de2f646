"""Multimachine nonlinear predictive controller, Algorithms 4.3 (NMPC) and 4.4 (coordinated).

Per sample k: measure δ_k (δ_{k-1} is stored; a gap in the sample index re-seeds it and a duplicate
or older index is refused, see ``measurement``), predict over the horizon with the design model
(4.20)-(4.22), minimize (4.19) — or (4.56) with the LQR absorbed (4.54)-(4.55) — with the shared
complementary-DFP minimizer (`tcsc_control.minimizer.minimize_cdfp`: (4.61), line search (4.62)
with μ = 1e-4, ω = 0.1, restart with H = I when dᵀg ≥ 0), warm-started from the shifted previous
solution, and apply the first control (plus the LQR part for the coordinated law), clipped.

Modes: ``mode='clip'`` (the dissertation's runs: unconstrained minimization, command clipped) or
``mode='constrained'`` (bounds by the active-set projection (4.63)-(4.72)). For the coordinated
law the first (applied) uN is bounded by the TCSC range shifted by the measured uL_k, so the
applied total is in range without clipping; along the rest of the horizon the predicted LQR part
changes, so there the predicted total u_t = sat(uN_t + uL_t) is saturated inside the predictions
(zero sensitivity where clipped, see ``AbsorbedLQR``) and uN_t is only bounded to ±(u_max - u_min).
The constrained mode also lets the line search expand (``minimize_cdfp(expand=True)``): the
coordinated criterion is nearly linear or concave along uN during the first swing, where H = I
with no positive-curvature update otherwise moves by only ‖g‖ ~ 1e-3 p.u. per iteration and the
10-iteration cap stops far from the bound (this made gen4_10c lose synchronism). Horizon policies: ``'fixed'`` or ``'shrinking'``
(moving horizon (4.16)-(4.17), (4.40): M, M-1, …, 1 samples after reset, then one-step-ahead).

Tolerance: ``tol`` = 1e-5 p.u. on the CDFP step/direction (Algorithm 4.2 step 7; the text gives
no value) — far below any TCSC's resolution; 1e-8 roughly doubles the iterations
for no visible change in the closed loop.

Several TCSCs (m > 1, the real grids): unbounded, the same minimization runs compiled in one call
(``FastObjectiveM.minimize``, tested equal to ``minimize_cdfp`` over it); the minimizer works on
x_l = u_l / (u_max,l - u_min,l), each command as a fraction of its TCSC's range (same optimum;
``tol`` then applies to x). The ranges of real TCSCs in p.u. susceptance on the system base differ
by large factors from the four-machine TCSC's (ieee39: 27-57 p.u. against 0.83), and an absolute
1e-5 p.u. tolerance on tens of p.u. never stops within 10 iterations. One TCSC (m = 1): in p.u., as
the text (unchanged).

Fallback: if the minimizer raises or returns a non-finite control, the sample's command is the
LQR command (or nominal u = 0 when no LQR is available) and diagnostics say so.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

from tcsc_control.interface import ControllerConfigError
from tcsc_control.minimizer import minimize_cdfp
from tcsc_control.multimachine.criterion import (Criterion, FastObjective, FastObjectiveM,
                                                 Weights, check_reference)
from tcsc_control.multimachine.design_model import DesignModel
from tcsc_control.multimachine.lqr import LQRDesign, check_bounds
from tcsc_control.multimachine.measurement import MeasurementBuffer

#: reference provider: (samples since reset, horizon, δ_k) -> Yr over the horizon, shape (M, n)
ReferenceFn = Callable[[int, int, np.ndarray], np.ndarray]


class ExponentialReference:
    """Reference trajectory (§4.6.3): Yr_{k+j} = δs + (δ_k - δs) e^{-j h/τ}, a reference model that
    leads from the measured angles into the equilibrium (and so into the LQR's region)."""

    def __init__(self, delta_s: np.ndarray, tau_s: float, h_s: float) -> None:
        if not (tau_s > 0 and math.isfinite(tau_s)):
            raise ControllerConfigError(f'reference time constant tau_s must be > 0, got {tau_s}')
        self.delta_s = np.asarray(delta_s, float)
        if not np.all(np.isfinite(self.delta_s)):
            raise ControllerConfigError(f'reference equilibrium must be finite, got {self.delta_s}')
        self.alpha = math.exp(-h_s / tau_s)

    def __call__(self, k: int, horizon: int, delta_k: np.ndarray) -> np.ndarray:
        decay = self.alpha ** np.arange(1, horizon + 1)
        return self.delta_s + decay[:, None] * (delta_k - self.delta_s)


def _scaled(fun, scale: np.ndarray):
    """The objective of x = u / scale: (J(x scale), scale ⊙ ∇J) (and its ``value`` alone when the
    objective has one, see ``minimize_cdfp``)."""
    def f(x):
        J, g = fun(x * scale)
        return J, g * scale
    value = getattr(fun, 'value', None)
    if value is not None:
        f.value = lambda x: value(x * scale)
    return f


class PredictiveController:
    """NMPC (Algorithm 4.3); with ``absorb_lqr=True`` the coordinated controller (Algorithm 4.4)."""

    def __init__(self, model: DesignModel, weights: Weights, *, delta_s: np.ndarray,
                 u_min: np.ndarray, u_max: np.ndarray, horizon: int = 4, max_iter: int = 10,
                 tol: float = 1e-5, mode: str = 'clip', horizon_policy: str = 'fixed',
                 reference: np.ndarray | ReferenceFn | None = None,
                 lqr: LQRDesign | None = None, absorb_lqr: bool = False,
                 warm_start: bool = True, reuse_hessian: bool = False,
                 saturate_predictions: bool | None = None,
                 solver: Callable[..., Any] | None = None) -> None:
        if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
            raise ControllerConfigError(f'horizon must be an integer >= 1, got {horizon!r}')
        if isinstance(max_iter, bool) or int(max_iter) != max_iter or max_iter < 1:
            raise ControllerConfigError(f'max_iter must be an integer >= 1, got {max_iter!r}')
        if mode not in ('clip', 'constrained'):
            raise ControllerConfigError(f"mode must be 'clip' or 'constrained', got {mode!r}")
        if horizon_policy not in ('fixed', 'shrinking'):
            raise ControllerConfigError(f"horizon_policy must be 'fixed' or 'shrinking', got {horizon_policy!r}")
        if absorb_lqr and lqr is None:
            raise ControllerConfigError('the coordinated law (absorb_lqr=True) needs an LQR design')
        self.model = model
        self.weights = weights
        self.solver = solver       # None: the shared CDFP minimizer (benchmarks swap in others)
        self.n, self.m = model.n, model.m
        self.delta_s = np.asarray(delta_s, float).reshape(-1)
        if self.delta_s.size != self.n:
            raise ControllerConfigError(f'delta_s must have {self.n} entries, got {self.delta_s.size}')
        if not np.all(np.isfinite(self.delta_s)):
            raise ControllerConfigError(f'delta_s must be finite, got {self.delta_s.tolist()}')
        self.u_min, self.u_max = check_bounds(u_min, u_max, self.m)
        try:
            tol_f = float(tol)
        except (TypeError, ValueError):
            tol_f = math.nan
        if isinstance(tol, bool) or not (tol_f > 0 and math.isfinite(tol_f)):
            raise ControllerConfigError(f'tol must be a finite number > 0 (CDFP step/direction '
                                        f'tolerance, p.u.), got {tol!r}')
        self.horizon = int(horizon)
        self.max_iter = int(max_iter)
        self.tol = tol_f
        self.mode = mode
        self.horizon_policy = horizon_policy
        self.lqr = lqr
        self.absorb_lqr = bool(absorb_lqr)
        self.warm_start = bool(warm_start)
        self.reuse_hessian = bool(reuse_hessian)
        if reference is None:
            reference = self.delta_s
        if callable(reference):
            self._reference_fn: ReferenceFn | None = reference
            self._reference_const = None
        else:
            self._reference_fn = None
            self._reference_const = check_reference(reference, self.horizon, self.n)
        if saturate_predictions is None:
            saturate_predictions = self.absorb_lqr
        self.saturate_predictions = bool(saturate_predictions)
        absorbed = None
        if lqr is not None and self.absorb_lqr:
            lim = (self.u_min, self.u_max) if self.saturate_predictions else (None, None)
            tot = (self.u_min, self.u_max) if mode == 'constrained' else (None, None)
            absorbed = lqr.absorbed(*lim, total_min=tot[0], total_max=tot[1])
        self._absorbed = absorbed
        self._criterion = Criterion(model, weights)
        # m > 1: decision variables scaled by each TCSC's range (None: in p.u., the text's)
        self._scale = None if self.m == 1 else (self.u_max - self.u_min)
        if self.m == 1:
            self._fast: FastObjective | FastObjectiveM | None = FastObjective(model, weights, absorbed)
        else:
            # m TCSCs: the compiled Woodbury objective (equal to Criterion to round-off); the
            # reference Criterion if an incidence is not rank one
            try:
                self._fast = FastObjectiveM(model, weights, absorbed)
                self._fast.set_scale(self._scale)
            except ControllerConfigError:
                self._fast = None
        self.buffer = MeasurementBuffer(self.n)
        self.reset()

    # ------------------------------------------------------------------ protocol
    def reset(self) -> None:
        self.buffer.reset()
        self._k = 0
        self._u_prev: np.ndarray | None = None
        self._H: np.ndarray | None = None
        self._diag: dict[str, Any] = {}
        self.fallbacks = 0

    def diagnostics(self) -> dict[str, Any]:
        return dict(self._diag)

    def current_horizon(self) -> int:
        if self.horizon_policy == 'fixed':
            return self.horizon
        return max(self.horizon - self._k, 1)

    def reference(self, horizon: int, delta_k: np.ndarray) -> np.ndarray:
        if self._reference_fn is not None:
            ref = np.asarray(self._reference_fn(self._k, horizon, delta_k), float)
            return check_reference(ref, horizon, self.n)
        return self._reference_const[:horizon]

    def lqr_part(self, dk: np.ndarray, dkm1: np.ndarray) -> np.ndarray:
        """uL_k = -Fa(Y_k - Ys) - Fb(Y_{k-1} - Ys) (zero when the LQR is not absorbed)."""
        if self._absorbed is None:
            return np.zeros(self.m)
        a = self._absorbed
        return a.lqr_part(dk, dkm1)

    def _bounds(self, uL: np.ndarray, Mk: int) -> tuple[np.ndarray, np.ndarray]:
        """Constrained-mode bounds on the stacked uN. NMPC: the TCSC range at every step.
        Coordinated: the first (applied) step u_min - uL_k ≤ uN_k ≤ u_max - uL_k, so the applied
        total is in range; the later steps' total is saturated inside the predictions (the
        predicted uL changes along the horizon), and their uN is only kept where it can matter,
        [u_min - u_max, u_max - u_min] (beyond it the total is clipped whatever uL is) — or
        unbounded when the predicted LQR part is not limited (saturate_predictions=False)."""
        if self._absorbed is None:
            return np.tile(self.u_min, Mk), np.tile(self.u_max, Mk)
        span = self.u_max - self.u_min
        if self._absorbed.u_min is None:
            later_lo, later_hi = np.full(self.m, -np.inf), np.full(self.m, np.inf)
        else:
            later_lo, later_hi = -span, span
        lower = np.concatenate([self.u_min - uL, np.tile(later_lo, Mk - 1)])
        upper = np.concatenate([self.u_max - uL, np.tile(later_hi, Mk - 1)])
        return lower, upper

    def _objective(self, dk, dkm1, ref):
        if self._fast is not None:
            self._fast.set_state(dk, dkm1, ref)
            return self._fast
        crit, lqr = self._criterion, self._absorbed
        return lambda u: crit.cost_and_gradient(dk, dkm1, u, ref, lqr)

    def _initial_guess(self, Mk: int) -> np.ndarray:
        size = Mk * self.m
        if not self.warm_start or self._u_prev is None:
            return np.zeros(size)
        prev = self._u_prev.reshape(-1, self.m)
        shifted = np.vstack([prev[1:], prev[-1:]]) if prev.shape[0] > 1 else prev
        if shifted.shape[0] >= Mk:
            shifted = shifted[:Mk]
        else:
            shifted = np.vstack([shifted, np.repeat(shifted[-1:], Mk - shifted.shape[0], axis=0)])
        return shifted.reshape(-1)

    def compute(self, sample) -> np.ndarray:
        t0 = time.perf_counter()
        dk, dkm1 = self.buffer.push(sample)
        Mk = self.current_horizon()
        ref = self.reference(Mk, dk)
        uL = self.lqr_part(dk, dkm1)
        fun = self._objective(dk, dkm1, ref)
        u0 = self._initial_guess(Mk)
        lower = upper = None
        if self.mode == 'constrained':
            lower, upper = self._bounds(uL, Mk)
            u0 = np.clip(u0, lower, upper)
        H0 = self._H if (self.reuse_hessian and self._H is not None
                         and self._H.shape == (u0.size, u0.size)) else None
        scale = None
        if self._scale is not None:
            # m TCSCs: the minimizer works on x = u / (u_max - u_min) per TCSC (module doc)
            scale = np.tile(self._scale, Mk)
            if fun is not self._fast:        # FastObjectiveM scales inside (set_scale)
                fun = _scaled(fun, scale)
            u0 = u0 / scale
            if lower is not None:
                lower, upper = lower / scale, upper / scale
        fallback_reason = ''
        res = None
        try:
            if self.solver is None and lower is None and isinstance(fun, FastObjectiveM):
                # the same minimization in one compiled call (FastObjectiveM.minimize)
                res = fun.minimize(u0, max_iter=self.max_iter, tol=self.tol, H0=H0)
            else:
                solve = self.solver if self.solver is not None else minimize_cdfp
                kw = {'expand': True} if self.mode == 'constrained' and self.solver is None else {}
                res = solve(fun, u0, lower=lower, upper=upper, max_iter=self.max_iter,
                            tol=self.tol, H0=H0, **kw)
            if scale is not None:
                res.u = res.u * scale
            if not (np.all(np.isfinite(res.u)) and math.isfinite(res.f)):
                fallback_reason = 'minimizer returned a non-finite control'
        except Exception as exc:  # noqa: BLE001 - any solver failure must not stop the loop
            fallback_reason = f'minimizer failed: {type(exc).__name__}: {exc}'
        if fallback_reason:
            self.fallbacks += 1
            if self.lqr is not None:
                dX = np.concatenate([dk - self.lqr.delta_s, dkm1 - self.lqr.delta_s])
                raw = -self.lqr.F @ dX
                source = 'lqr'
            else:
                raw = np.zeros(self.m)
                source = 'nominal'
            self._u_prev = None
            self._H = None
            uN0 = np.zeros(self.m)
        else:
            self._u_prev = res.u.copy()
            self._H = res.H
            uN0 = res.u[:self.m]
            raw = uN0 + uL
            source = 'coordinated' if self._absorbed is not None else 'nmpc'
        u = np.clip(raw, self.u_min, self.u_max)
        self._k += 1
        self._diag = {
            'solve_time_ms': (time.perf_counter() - t0) * 1e3,
            'iterations': int(res.iterations) if res is not None else 0,
            'evaluations': int(res.evaluations) if res is not None else 0,
            'status': res.status if res is not None else 'failed',
            'converged': bool(res.converged) if res is not None else False,
            'cost': float(res.f) if res is not None and math.isfinite(res.f) else float('nan'),
            'restarts': int(res.restarts) if res is not None else 0,
            'active_constraints': (int(np.sum(res.active_lower) + np.sum(res.active_upper))
                                   if res is not None else 0),
            'releases': int(res.releases) if res is not None else 0,
            'horizon': Mk,
            'u_nonlinear': float(uN0[0]),
            'u_lqr': float(uL[0]),
            'u_unclipped': float(raw[0]),
            'clipped': bool(np.any(u != raw)),
            'fallback': bool(fallback_reason),
            'fallback_reason': fallback_reason,
            'source': source,
            'measurement_gap': self.buffer.last_gap,
            'measurement_gaps': self.buffer.gaps,
            'rejected_samples': self.buffer.rejected,
        }
        return u
