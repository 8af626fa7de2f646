"""Implicit trapezoidal integration of stiff ODEs with a frozen-Jacobian (simplified) Newton method.

The detailed machine models have stator modes at about 60 Hz and fast damper/AVR modes besides the
1-2 Hz electromechanical swing, so an explicit method would need sub-millisecond steps. The implicit
trapezoid rule

    x₊ = x + (h/2)·(f(t, x) + f(t + h, x₊))

is A-stable and second order; it neither damps nor amplifies the lightly damped stator oscillation
(it maps the imaginary axis onto the unit circle), so the 60 Hz DC-offset transient of a fault keeps
its physical decay rate, with its frequency warped for large ωh. Each step solves the implicit
equation by simplified Newton iterations with the iteration matrix W = I - (h/2)·J, J a Jacobian of
f that is reused across steps: it is rebuilt only when the caller says the system changed
(``invalidate``: network switching, limiter switching; a new step length also rebuilds it) or when the
iterations stop contracting (update ratio above ``contraction`` while the update is still large). A
new control value alone keeps it: the iterations still converge to the exact step solution.

The Jacobian comes from the caller (analytic or finite differences). ``batched_fd_jacobian`` builds one
from a right-hand side that accepts a batch of states of shape (n, B) in one call, which keeps the
cost of a Jacobian at about one vectorized evaluation.
"""
from __future__ import annotations

from collections.abc import Callable
import math
from dataclasses import dataclass

import numpy as np

Rhs = Callable[[float, np.ndarray], np.ndarray]
Jac = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


class IntegrationError(RuntimeError):
    """The implicit equation of a step could not be solved (Newton did not converge)."""


def batched_fd_jacobian(rhs: Rhs, t: float, x: np.ndarray, fx: np.ndarray,
                        rel_eps: float = 1e-7) -> np.ndarray:
    """Forward-difference Jacobian ∂f/∂x with ``rhs`` evaluated once on an (n, n) batch of states."""
    eps = rel_eps * np.maximum(1.0, np.abs(x))
    xb = x[:, None] + np.diag(eps)
    fb = rhs(t, xb)
    return (fb - fx[:, None]) / eps[None, :]


def central_fd_jacobian(rhs: Rhs, t: float, x: np.ndarray, eps: float = 1e-6, *,
                        batched: bool = True) -> np.ndarray:
    """Central-difference Jacobian ∂f/∂x (absolute step ``eps``): the state matrix of a plant.

    ``batched``: ``rhs`` takes the (n, n) batches x ± eps·I in one call each; otherwise it is
    called column by column on single states.
    """
    n = x.size
    if batched:
        e = eps * np.eye(n)
        return (rhs(t, x[:, None] + e) - rhs(t, x[:, None] - e)) / (2.0 * eps)
    a = np.empty((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = eps
        a[:, j] = (rhs(t, x + e) - rhs(t, x - e)) / (2 * eps)
    return a


@dataclass
class StiffStats:
    steps: int = 0
    newton_iterations: int = 0
    rhs_evaluations: int = 0
    jacobians: int = 0


class ImplicitTrapezoid:
    """One-step implicit trapezoid with simplified Newton; f(t, x) is supplied per call to ``step``.

    ``tol`` is the absolute tolerance on the Newton update (states are O(1) per-unit quantities).
    """

    def __init__(self, tol: float = 1e-8, max_iter: int = 25, contraction: float = 0.05,
                 max_refresh: int = 3, extrapolate: bool = True):
        if not tol > 0.0:
            raise ValueError(f'tol must be > 0, got {tol}')
        if max_iter < 2 or not 0.0 < contraction < 1.0 or max_refresh < 0:
            raise ValueError('need max_iter >= 2, 0 < contraction < 1, max_refresh >= 0')
        self.tol = tol
        self.max_iter = max_iter
        self.contraction = contraction
        self.max_refresh = max_refresh
        self.stats = StiffStats()
        self.extrapolate = extrapolate
        self._w_inv: np.ndarray | None = None
        self._w_h: float | None = None
        self._last_f: np.ndarray | None = None
        self._last_f_in: np.ndarray | None = None
        self._last_h: float | None = None

    def invalidate(self) -> None:
        """Forget the iteration matrix (call after any change of the right-hand side)."""
        self._w_inv = None

    def _refresh(self, jac: Jac, t: float, x: np.ndarray, fx: np.ndarray, h: float) -> None:
        j = jac(t, x, fx)
        self.stats.jacobians += 1
        self._w_inv = np.linalg.inv(np.eye(x.size) - 0.5 * h * j)
        self._w_h = h

    def step(self, rhs: Rhs, jac: Jac, t: float, x: np.ndarray, fx: np.ndarray,
             h: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance from (t, x) with f(t, x) = fx by h; returns (x₊, f(t + h, x₊))."""
        if self._w_inv is None or abs(self._w_h - h) > 1e-9 * h:
            self._refresh(jac, t, x, fx, h)
        t1 = t + h
        base = x + 0.5 * h * fx
        # Predictor: second-order extrapolation x + h f + (h/2)(f - f_prev) when this step continues
        # the previous one (same h, fx is the f it returned); explicit Euler otherwise. Both are
        # exact at an equilibrium.
        if self.extrapolate and fx is self._last_f and self._last_h == h:
            xk = x + h * (1.5 * fx - 0.5 * self._last_f_in)
        else:
            xk = x + h * fx
        refreshes = 0
        err_prev = math.inf
        err = math.inf
        for it in range(1, self.max_iter + 1):
            fk = rhs(t1, xk)
            self.stats.rhs_evaluations += 1
            resid = xk - base - 0.5 * h * fk
            dx = self._w_inv @ resid
            xk = xk - dx
            err = float(abs(dx).max())
            self.stats.newton_iterations += 1
            if err <= self.tol:
                # xk satisfies the implicit equation to tol. fk was evaluated at the previous iterate,
                # within tol of xk: its error (|J|·tol) enters the next step as h/2·|J|·tol, far
                # below the truncation error, so it is kept instead of paying one more evaluation.
                self.stats.steps += 1
                self._last_f, self._last_f_in, self._last_h = fk, fx, h
                return xk, fk
            if not math.isfinite(err):
                break
            if (it >= 2 and err > self.contraction * err_prev and err > 100.0 * self.tol
                    and refreshes < self.max_refresh):
                # Slow contraction: the frozen Jacobian is stale (large excursion); rebuild it here.
                self._refresh(jac, t1, xk, rhs(t1, xk), h)
                self.stats.rhs_evaluations += 1
                refreshes += 1
            err_prev = err
        raise IntegrationError(f'implicit trapezoid: Newton did not converge at t = {t1:.6f} s '
                               f'(last update {err:.3e}, tol {self.tol:.1e})')
