"""LQR on the linearized design model (4.41)-(4.44) and the LQR controller.

The linearization at the post-fault equilibrium (Xs, ys, u = 0) with the TCSC bus variables
eliminated gives ΔX_{k+1} = A ΔX_k + B u_k for X = [Y_k; Y_{k-1}] (4.41). The discrete Riccati
equation for J = Σ ΔXᵀQΔX + uᵀRu (4.42), Q from (4.31) and R = ρ, gives u_k = -F ΔX_k (4.43);
the applied law is u_k = -F(X_k - Xs) (4.44), clipped to the TCSC range.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from tcsc_control.interface import ControllerConfigError
from tcsc_control.multimachine.criterion import DISSERTATION_WEIGHTS, Weights, state_weight
from tcsc_control.multimachine.design_model import AbsorbedLQR, DesignModel
from tcsc_control.multimachine.measurement import MeasurementBuffer


@dataclass(frozen=True)
class LQRDesign:
    """Discrete LQR: gain F (m × 2n), Riccati solution P, closed-loop eigenvalues of A - BF."""

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    F: np.ndarray
    P: np.ndarray
    closed_loop_eigenvalues: np.ndarray
    delta_s: np.ndarray

    @property
    def Fa(self) -> np.ndarray:
        """Gain on Y_k (4.55)."""
        n = self.delta_s.size
        return self.F[:, :n]

    @property
    def Fb(self) -> np.ndarray:
        """Gain on Y_{k-1} (4.55)."""
        n = self.delta_s.size
        return self.F[:, n:]

    def absorbed(self, u_min: np.ndarray | None = None, u_max: np.ndarray | None = None, *,
                 total_min: np.ndarray | None = None, total_max: np.ndarray | None = None
                 ) -> AbsorbedLQR:
        """The gain split for (4.55); with ``u_min``/``u_max`` the predicted LQR part saturates,
        with ``total_min``/``total_max`` the predicted total command uN + uL as well."""
        def arr(x):
            return None if x is None else np.asarray(x, float)
        return AbsorbedLQR(self.Fa.copy(), self.Fb.copy(), self.delta_s.copy(),
                           arr(u_min), arr(u_max), arr(total_min), arr(total_max))

    def lyapunov(self, dX: np.ndarray) -> float:
        """V(X) = ΔXᵀ P ΔX, the LQR's Lyapunov function (used by the indicator switching, §4.6.2)."""
        return float(dX @ self.P @ dX)


def design_lqr(model: DesignModel, delta_s: np.ndarray, weights: Weights = DISSERTATION_WEIGHTS,
               Q: np.ndarray | None = None, R: np.ndarray | float | None = None) -> LQRDesign:
    """(4.41)-(4.43): linearize ``model`` at δs and solve the discrete algebraic Riccati equation."""
    delta_s = np.asarray(delta_s, float)
    A, B = model.linearize(delta_s)
    Q = state_weight(weights) if Q is None else np.asarray(Q, float)
    if R is None and isinstance(weights.rho, tuple):
        R = np.diag(weights.rho_vector(model.m))          # per-TCSC ρ: R = diag(ρ_l)
    else:
        R = np.atleast_2d(weights.rho if R is None else R).astype(float) * np.eye(model.m)
    if Q.shape != A.shape:
        raise ControllerConfigError(f'Q must be {A.shape}, got {Q.shape}')
    P = solve_dare(A, B, Q, R)
    F = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    eig = np.linalg.eigvals(A - B @ F)
    return LQRDesign(A, B, Q, R, F, P, eig, delta_s.copy())


def solve_dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Stabilizing solution of the discrete algebraic Riccati equation.

    scipy's Schur method first; its reordering can fail for this model (discrete poles within
    ~2e-3 of the unit circle at h = 1 cycle), so the structure-preserving doubling algorithm
    (quadratically convergent) is the fallback. The residual is checked either way.
    """
    P = None
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError):
        P = None
    if P is None or not np.all(np.isfinite(P)):
        Ak, G, Hk = A.copy(), B @ np.linalg.solve(R, B.T), Q.copy()
        I = np.eye(A.shape[0])
        for _ in range(100):
            W = np.linalg.inv(I + G @ Hk)
            A_next = Ak @ W @ Ak
            G = G + Ak @ W @ G @ Ak.T
            H_next = Hk + Ak.T @ Hk @ W @ Ak
            done = np.max(np.abs(H_next - Hk)) <= 1e-13 * max(1.0, np.max(np.abs(H_next)))
            Ak, Hk = A_next, H_next
            if done:
                break
        P = 0.5 * (Hk + Hk.T)
    resid = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) + Q
    if not np.all(np.isfinite(P)) or np.max(np.abs(resid)) > 1e-6 * max(1.0, np.max(np.abs(P))):
        raise ControllerConfigError('discrete Riccati equation has no stabilizing solution '
                                    '(is (A, B) stabilizable?)')
    return P


def check_bounds(u_min, u_max, m: int, *, allow_infinite: bool = False
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The TCSC range as two (m,) arrays: finite (or, with ``allow_infinite``, ±inf for an
    unsaturated side — never NaN), u_min < u_max elementwise, else ControllerConfigError (a NaN
    bound would make every clipped command NaN)."""
    try:
        lo = np.broadcast_to(np.asarray(u_min, float), (m,)).copy()
        hi = np.broadcast_to(np.asarray(u_max, float), (m,)).copy()
    except (TypeError, ValueError) as exc:
        raise ControllerConfigError(f'u_min/u_max must be numbers or {m} values, got '
                                    f'{u_min!r}, {u_max!r}') from exc
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
        raise ControllerConfigError(f'u_min and u_max must not be NaN, got {lo.tolist()} and '
                                    f'{hi.tolist()}')
    if not allow_infinite and not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ControllerConfigError(f'u_min and u_max must be finite (the TCSC range), got '
                                    f'{lo.tolist()} and {hi.tolist()}')
    if np.any(lo >= hi):
        raise ControllerConfigError(f'u_min must be < u_max, got {lo.tolist()} and {hi.tolist()}')
    return lo, hi


class LQRController:
    """u_k = -F(X_k - Xs) (4.44) from the measured relative angles, clipped to [u_min, u_max]
    (±inf for no limit; NaN or u_min ≥ u_max raise ControllerConfigError)."""

    def __init__(self, design: LQRDesign, u_min: np.ndarray, u_max: np.ndarray) -> None:
        self.design = design
        # ±inf allowed: the unsaturated linear law (delay analysis on the linear loop)
        self.u_min, self.u_max = check_bounds(u_min, u_max, design.F.shape[0],
                                              allow_infinite=True)
        self.buffer = MeasurementBuffer(design.delta_s.size)
        self._diag: dict[str, Any] = {}

    def reset(self) -> None:
        self.buffer.reset()
        self._diag = {}

    def command(self, dk: np.ndarray, dkm1: np.ndarray) -> np.ndarray:
        """Unclipped -F(X - Xs)."""
        dX = np.concatenate([dk - self.design.delta_s, dkm1 - self.design.delta_s])
        return -self.design.F @ dX

    def compute(self, sample) -> np.ndarray:
        t0 = time.perf_counter()
        dk, dkm1 = self.buffer.push(sample)
        raw = self.command(dk, dkm1)
        u = np.clip(raw, self.u_min, self.u_max)
        self._diag = {'solve_time_ms': (time.perf_counter() - t0) * 1e3, 'iterations': 0,
                      'u_unclipped': float(raw[0]), 'clipped': bool(np.any(u != raw)),
                      'active_constraints': int(np.sum(u != raw)), 'fallback': False,
                      'fallback_reason': '', 'measurement_gap': self.buffer.last_gap,
                      'measurement_gaps': self.buffer.gaps,
                      'rejected_samples': self.buffer.rejected}
        return u

    def diagnostics(self) -> dict[str, Any]:
        return dict(self._diag)
