"""Nonlinear GPC / NMPC on the discrete SMIB model (3.23)-(3.28).

Criterion (3.24), as the gradient (3.26) fixes its weights::

    J(u) = Σ_{j=1..N} [ ½ δ²_{k+j} + (ρ1/2)(δ_{k+j} - δ_{k+j-1})² + (ρ2/2) u²_{k+j-1} ]

with predictions (3.25) from the measured δk and δk-1. The gradient is computed exactly, either by
the forward sensitivities of the text (3.26)-(3.28) (:func:`gpc_gradient_sensitivities`, O(N²), kept
as the reference) or by the equivalent adjoint recursion used on line (:meth:`SmibGPC.cost_and_gradient`,
O(N)); tests check they agree with each other and with finite differences.

Settings of the text: N = 2, ρ1 = 100, ρ2 = 0, unconstrained minimization then u clipped to
[umin, umax] (``constrained=False``). ``constrained=True`` minimizes over the box with the active-set
projection of the shared minimizer. Minimizer: complementary DFP with the (4.62) line search
(μ = 1e-4, ω = 0.1), at most ``max_iter`` iterations per sample, warm-started from the previous
sample's solution shifted by one step (the last move repeated) (the text does not say whether the warm
start is shifted: it is, here). Initial inverse Hessian (``initial_hessian``): ``'gauss_newton'``
(default; not in the text) H0 = G⁻¹ with G = ΛᵀΛ + ρ1(ΔΛ)ᵀ(ΔΛ) + ρ2 I built from the sensitivities
(3.27) at the warm start, which makes the first DFP step nearly a Newton step — with ρ2 = 0 the
criterion's Hessian in p.u. susceptance is badly conditioned (≈ (c1 sin)²·(1..4ρ1), cond ~ 1e3+) and
H = I needs many more than 10 iterations for N > 2; ``'warm'``: the previous sample's final H;
``'identity'``: H = I as in Algorithm 4.2.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from tcsc_control.interface import ControllerConfigError
from tcsc_control.minimizer import MinimizeResult, MinimizerError, minimize_cdfp
from tcsc_control.multimachine.measurement import SampleSequence
from tcsc_control.smib.model import SmibDesignModel, measured_state
from tcsc_sim.sample import Sample


def predict(model_coeffs: dict[str, float], delta_e: float, u, delta_k: float,
            delta_km1: float) -> np.ndarray:
    """(3.25): [δ_{k+1}, ..., δ_{k+N}] for the moves u = [u_k, ..., u_{k+N-1}]."""
    a1, a2, b1, c1, d = (model_coeffs[n] for n in ('a1', 'a2', 'b1', 'c1', 'd'))
    out = []
    x, prev = delta_k, delta_km1
    for uj in np.asarray(u, dtype=float).tolist():
        nxt = a1 * x + a2 * prev + (b1 + c1 * uj) * math.sin(delta_e + x) + d
        out.append(nxt)
        prev, x = x, nxt
    return np.array(out)


def gpc_gradient_sensitivities(model_coeffs: dict[str, float], delta_e: float, u,
                               delta_k: float, delta_km1: float, rho1: float,
                               rho2: float) -> np.ndarray:
    """(3.26)-(3.28): f_i = Σ_j {δ_{k+j} Λⁱ_{k+j} + ρ1(δ_{k+j} - δ_{k+j-1})(Λⁱ_{k+j} - Λⁱ_{k+j-1})}
    + ρ2 u_{k+i-1}, with Λⁱ_{k+j} = ∂δ_{k+j}/∂u_{k+i-1} from the forward recursion (3.27)."""
    a1, a2, b1, c1 = (model_coeffs[n] for n in ('a1', 'a2', 'b1', 'c1'))
    u = np.asarray(u, dtype=float)
    n = u.size
    dl = np.concatenate(([delta_k], predict(model_coeffs, delta_e, u, delta_k, delta_km1)))
    # Lam[i, j] = Λ^{i+1}_{k+j}, j = 0..N (j = 0 is δ_k: zero sensitivity), Λ_{k-1} = 0.
    lam = np.zeros((n, n + 1))
    for i in range(n):
        for j in range(1, n + 1):
            if j < i + 1:
                continue  # causality
            if j == i + 1:
                lam[i, j] = c1 * math.sin(delta_e + dl[j - 1])
            else:
                a_prime = a1 + (b1 + c1 * u[j - 1]) * math.cos(delta_e + dl[j - 1])  # (3.28)
                lam[i, j] = a_prime * lam[i, j - 1] + a2 * (lam[i, j - 2] if j >= 2 else 0.0)
    g = np.empty(n)
    for i in range(n):
        g[i] = sum(dl[j] * lam[i, j] + rho1 * (dl[j] - dl[j - 1]) * (lam[i, j] - lam[i, j - 1])
                   for j in range(1, n + 1)) + rho2 * u[i]
    return g


class SmibGPC:
    """Receding-horizon nonlinear GPC for the SMIB TCSC (Controller protocol).

    Output feedback: uses only the measured rotor angle (δk and the previous δk-1; at the first
    sample, and after a gap in the sample index k, δk-1 := δk; a duplicate or older k raises
    ControllerInputError). Raises ControllerConfigError for horizon < 1, negative weights, a
    non-positive max_iter, a tol that is not finite and > 0, or a singular design model (see SmibDesignModel).
    """

    def __init__(self, model: SmibDesignModel, horizon: int = 2, rho1: float = 100.0,
                 rho2: float = 0.0, constrained: bool = False, max_iter: int = 10,
                 tol: float = 1e-10, warm_start: bool = True,
                 initial_hessian: str = 'gauss_newton') -> None:
        if not isinstance(model, SmibDesignModel):
            raise ControllerConfigError(f'model must be a SmibDesignModel, got {type(model).__name__}')
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise ControllerConfigError(f'horizon must be an integer >= 1, got {horizon!r}')
        for name, w in (('rho1', rho1), ('rho2', rho2)):
            if not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0):
                raise ControllerConfigError(f'{name} must be a finite weight >= 0, got {w!r}')
        if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
            raise ControllerConfigError(f'max_iter must be an integer >= 1, got {max_iter!r}')
        if initial_hessian not in ('gauss_newton', 'warm', 'identity'):
            raise ControllerConfigError("initial_hessian must be 'gauss_newton', 'warm' or "
                                        f"'identity', got {initial_hessian!r}")
        if (isinstance(tol, bool) or not isinstance(tol, (int, float))
                or not (tol > 0 and math.isfinite(tol))):
            raise ControllerConfigError(f'tol must be a finite number > 0, got {tol!r}')
        if constrained and not (math.isfinite(model.u_min) and math.isfinite(model.u_max)):
            raise ControllerConfigError('constrained=True needs finite u_min and u_max in the model')
        self.model = model
        self.horizon = int(horizon)
        self.rho1, self.rho2 = float(rho1), float(rho2)
        self.constrained = bool(constrained)
        self.max_iter, self.tol = max_iter, float(tol)
        self.warm_start, self.initial_hessian = warm_start, initial_hessian
        self._bounds: dict[str, Any] = {}
        if self.constrained:
            self._bounds = {'lower': np.full(self.horizon, model.u_min),
                            'upper': np.full(self.horizon, model.u_max)}
        self.coeffs = model.coefficients()
        self._c = tuple(self.coeffs[n] for n in ('a1', 'a2', 'b1', 'c1', 'd'))
        self.reset()

    # ------------------------------------------------------------------ criterion
    def cost_and_gradient(self, u: np.ndarray, delta_k: float,
                          delta_km1: float) -> tuple[float, np.ndarray]:
        """J (3.24) and its exact gradient, by the adjoint of the predictions (3.25)."""
        a1, a2, b1, c1, d = self._c
        de, r1, r2 = self.model.delta_e_rad, self.rho1, self.rho2
        uu = u.tolist()
        n = len(uu)
        dl = [delta_k] * (n + 1)
        ap = [0.0] * (n + 2)   # ∂δ_j/∂δ_{j-1}  (3.28)
        bu = [0.0] * (n + 1)   # ∂δ_j/∂u_{j-1} = c1 sin(δe + δ_{j-1})
        x, prev = delta_k, delta_km1
        J = 0.0
        for j in range(1, n + 1):
            uj = uu[j - 1]
            arg = de + x
            sn, cn = math.sin(arg), math.cos(arg)
            gain = b1 + c1 * uj
            nxt = a1 * x + a2 * prev + gain * sn + d
            ap[j] = a1 + gain * cn
            bu[j] = c1 * sn
            dd = nxt - x
            J += 0.5 * nxt * nxt + 0.5 * r1 * dd * dd + 0.5 * r2 * uj * uj
            dl[j] = nxt
            prev, x = x, nxt
        grad = [0.0] * n
        lam1 = lam2 = 0.0  # λ_{j+1}, λ_{j+2}
        for j in range(n, 0, -1):
            direct = dl[j] + r1 * (dl[j] - dl[j - 1])
            if j < n:
                direct -= r1 * (dl[j + 1] - dl[j])
            lam = direct + lam1 * ap[j + 1] + lam2 * a2
            grad[j - 1] = lam * bu[j] + r2 * uu[j - 1]
            lam2, lam1 = lam1, lam
        return J, np.array(grad)

    def gauss_newton_hessian(self, u: np.ndarray, delta_k: float, delta_km1: float) -> np.ndarray:
        """G = ΛᵀΛ + ρ1 (ΔΛ)ᵀ(ΔΛ) + ρ2 I with Λ[j, i] = ∂δ_{k+j}/∂u_{k+i} from (3.27)-(3.28):
        the Gauss-Newton approximation of the Hessian of (3.24), used as the initial H = G⁻¹."""
        a1, a2, b1, c1, d = self._c
        de = self.model.delta_e_rad
        n = self.horizon
        L = np.zeros((n + 1, n))   # row 0: δ_k (no sensitivity)
        x, prev = delta_k, delta_km1
        row_m2 = np.zeros(n)
        for j in range(1, n + 1):
            uj = float(u[j - 1])
            arg = de + x
            sn, cn = math.sin(arg), math.cos(arg)
            gain = b1 + c1 * uj
            L[j] = (a1 + gain * cn) * L[j - 1] + a2 * row_m2
            L[j, j - 1] = c1 * sn
            row_m2 = L[j - 1]
            prev, x = x, a1 * x + a2 * prev + gain * sn + d
        dL = L[1:] - L[:-1]
        G = L[1:].T @ L[1:] + self.rho1 * (dL.T @ dL)
        G[np.diag_indices(n)] += self.rho2
        return G

    def solve(self, delta_k: float, delta_km1: float, u0: np.ndarray | None = None,
              H0: np.ndarray | None = None) -> MinimizeResult:
        """Minimize (3.24) over the N moves from the measured δk, δk-1."""
        u_start = np.zeros(self.horizon) if u0 is None else np.asarray(u0, dtype=float)
        check = True
        if H0 is None and self.initial_hessian == 'gauss_newton':
            check = False  # G⁻¹ of a Gram matrix + ridge: SPD by construction
            G = self.gauss_newton_hessian(u_start, delta_k, delta_km1)
            scale = float(np.trace(G)) / self.horizon
            if scale > 0.0 and math.isfinite(scale):
                G[np.diag_indices(self.horizon)] += 1e-10 * scale
                try:
                    H0 = np.linalg.inv(G)
                    H0 += H0.T
                    H0 *= 0.5
                except np.linalg.LinAlgError:
                    H0 = None
        fun = lambda u: self.cost_and_gradient(u, delta_k, delta_km1)  # noqa: E731
        kw: dict[str, Any] = self._bounds
        try:
            return minimize_cdfp(fun, u_start, max_iter=self.max_iter, tol=self.tol, H0=H0,
                                 check_h0=check, **kw)
        except MinimizerError:
            if H0 is None:
                raise
            # The initial H was not positive definite (G numerically singular): start from I.
            return minimize_cdfp(fun, u_start, max_iter=self.max_iter, tol=self.tol, **kw)

    # ------------------------------------------------------------------ Controller protocol
    def reset(self) -> None:
        self._prev_delta: float | None = None
        if not hasattr(self, '_sequence'):
            self._sequence = SampleSequence()
        self._sequence.reset()
        self._u = np.zeros(self.horizon)
        self._H: np.ndarray | None = None
        self._diag: dict[str, Any] = {}

    def compute(self, sample: Sample) -> np.ndarray:
        delta, _ = measured_state(sample, self.model)
        k, gap = self._sequence.check(sample)     # duplicate/older k: ControllerInputError
        self._sequence.accept(k, gap)
        # a gap in k re-seeds δ_{k-1} := δ_k (see tcsc_control.multimachine.measurement)
        dm1 = delta if (self._prev_delta is None or gap) else self._prev_delta
        self._prev_delta = delta
        u0 = H0 = None
        if self.warm_start:
            u0 = np.empty(self.horizon)
            u0[:-1] = self._u[1:]
            u0[-1] = self._u[-1]
            if self.initial_hessian == 'warm' and self._H is not None:
                H0 = self._H
        t0 = time.perf_counter()
        res = self.solve(delta, dm1, u0, H0)
        solve_ms = 1e3 * (time.perf_counter() - t0)
        self._u = res.u
        if self.initial_hessian == 'warm':
            # Keep H only when it is a usable PD estimate (not projected onto an active face).
            H = res.H
            self._H = None
            if H is not None and not (res.active_lower.any() or res.active_upper.any()):
                H = 0.5 * (H + H.T)
                if np.isfinite(H).all() and np.abs(H).max() > 0.0:
                    self._H = H
        u_cmd = min(max(float(res.u[0]), self.model.u_min), self.model.u_max)
        self._diag = {'iterations': res.iterations, 'evaluations': res.evaluations,
                      'converged': res.converged, 'status': res.status, 'restarts': res.restarts,
                      'releases': res.releases, 'cost': res.f, 'solve_ms': solve_ms,
                      'u_unclipped': float(res.u[0]), 'clipped': u_cmd != float(res.u[0]),
                      'measurement_gap': gap, 'measurement_gaps': self._sequence.gaps,
                      'rejected_samples': self._sequence.rejected}
        return np.array([u_cmd])

    def diagnostics(self) -> dict[str, Any]:
        return dict(self._diag)
