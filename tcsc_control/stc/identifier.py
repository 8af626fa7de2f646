"""Recursive least-squares identification of a bilinear model (Algorithm 5.1) with the design
modifications of Sec 5.3, each switchable.

* ``form='covariance'``: (5.14)-(5.15), P updated directly.
* ``form='potter'``: Potter's square-root update (5.29), P = Q Q^T; equal to (5.15) to round-off.
* Forgetting lambda (5.14)-(5.15), with a schedule: ``lambda_fault`` while a fault is flagged,
  ``lambda_normal`` (1 by default) otherwise (Sec 5.3.5).
* Regularization (5.30): trace(T) (T = P or Q, ``trace_of``) kept in [k_min, k_max]; outside, T is
  reset to ``reset_scale`` * I (and the reset is counted). A non-finite estimate is also caught
  here: theta falls back to its last finite value and T is reset (counted as ``divergences``).
* Deadzone (5.31)-(5.34): D = 1 if |e_k| * E_k > eps, else 0, with E_k = lambda + phi^T P phi
  (= beta of (5.29)). [A] The OCR of (5.33)-(5.34) is garbled; E_k is chosen as the signal-size
  measure beta, large in transients, so the product is small only when both the error and the
  signals are small. With D = 0 the estimation is switched off entirely (theta and T frozen); the
  literal (5.32) would still divide Q by sqrt(lambda), which winds T up without information.
* Constrained estimation (Sec 5.3.4): box bounds on any parameter, enforced by clipping after each
  update [R: the rule is not given]; clip events are counted.
* Normalization (5.35): the identification pair (y, phi) is divided by c_k >= 1; ``normalization``
  is a fixed factor (the dissertation uses 1) or ``'regressor'`` for c_k = max(1, ||phi||_inf / c_ref).
  Dividing the pair (not y alone) keeps theta's meaning and bounds the signals in the update.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from tcsc_control.interface import ControllerConfigError, ControllerInputError


@dataclass
class IdentifierConfig:
    """Settings of one RLS identifier; defaults are plain RLS with lambda = 1."""

    theta0: Sequence[float]
    t0: float = 1.0                       # initial T = t0 * I (T = Q for Potter, P for covariance)
    form: str = 'potter'                  # 'potter' (5.29) or 'covariance' (5.15)
    lambda_normal: float = 1.0
    lambda_fault: float | None = None     # None: same as lambda_normal
    deadzone_eps: float | None = None     # None: deadzone off; (5.33)
    bounds: dict[int, tuple[float, float]] = field(default_factory=dict)   # theta index -> (lo, hi)
    trace_min: float | None = None        # (5.30) K_min
    trace_max: float | None = None        # (5.30) K_max
    reset_scale: float | None = None      # a of (5.30); None: t0
    trace_of: str = 'T'                   # 'T' = the updated matrix (Q or P), or 'P'
    normalization: float | str = 1.0      # (5.35): fixed c, or 'regressor'
    normalization_ref: float = 1.0

    def validate(self) -> None:
        p = len(self.theta0)
        if p < 1:
            raise ControllerConfigError('theta0 must have at least one entry')
        if not all(math.isfinite(float(v)) for v in self.theta0):
            raise ControllerConfigError('theta0 entries must be finite')
        if self.form not in ('potter', 'covariance'):
            raise ControllerConfigError(f"form must be 'potter' or 'covariance', got {self.form!r}")
        if not (self.t0 > 0 and math.isfinite(self.t0)):
            raise ControllerConfigError(f't0 (initial Q or P scale) must be > 0, got {self.t0}')
        for name, lam in (('lambda_normal', self.lambda_normal), ('lambda_fault', self.lambda_fault)):
            if lam is not None and not 0.0 < lam <= 1.0:
                raise ControllerConfigError(f'{name} must be in (0, 1], got {lam}')
        if self.deadzone_eps is not None and not self.deadzone_eps >= 0:
            raise ControllerConfigError(f'deadzone_eps must be >= 0 or None, got {self.deadzone_eps}')
        for i, (lo, hi) in self.bounds.items():
            if not 0 <= int(i) < p:
                raise ControllerConfigError(f'bound index {i} outside 0..{p - 1}')
            if not lo <= hi:
                raise ControllerConfigError(f'bound for theta[{i}] needs lo <= hi, got ({lo}, {hi})')
        if (self.trace_min is not None and self.trace_max is not None
                and not 0 <= self.trace_min < self.trace_max):
            raise ControllerConfigError('regularization needs 0 <= trace_min < trace_max (5.30)')
        if self.reset_scale is not None and not self.reset_scale > 0:
            raise ControllerConfigError('reset_scale (a of (5.30)) must be > 0')
        if self.trace_of not in ('T', 'P'):
            raise ControllerConfigError("trace_of must be 'T' or 'P'")
        if isinstance(self.normalization, str):
            if self.normalization != 'regressor':
                raise ControllerConfigError("normalization must be a number >= 1e-12 or 'regressor'")
        elif not self.normalization > 0:
            raise ControllerConfigError('normalization factor must be > 0')


@dataclass
class UpdateInfo:
    """What one identifier step did."""

    error: float = 0.0          # prediction error e_k (5.16), before normalization
    lam: float = 1.0
    deadzone_active: bool = False   # True when D = 0 (estimation switched off)
    clipped: int = 0            # parameters clipped to their bounds this step
    reset: bool = False         # regularization (5.30) reset this step
    diverged: bool = False      # non-finite estimate caught this step
    trace: float = 0.0


class RLSIdentifier:
    """Algorithm 5.1 with the Sec 5.3 modifications. ``update(phi, y, fault_on)`` per sample."""

    def __init__(self, config: IdentifierConfig) -> None:
        config.validate()
        self.config = config
        self.n = len(config.theta0)
        self._lo = np.full(self.n, -np.inf)
        self._hi = np.full(self.n, np.inf)
        for i, (lo, hi) in config.bounds.items():
            self._lo[int(i)] = lo
            self._hi[int(i)] = hi
        self._has_bounds = bool(config.bounds)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        cfg = self.config
        self.theta = np.clip(np.asarray(cfg.theta0, dtype=float), self._lo, self._hi)
        self._T = cfg.t0 * np.eye(self.n)
        self.updates = 0
        self.deadzone_hits = 0
        self.clip_events = 0
        self.resets = 0
        self.divergences = 0
        self.last = UpdateInfo(trace=self.trace())

    @property
    def P(self) -> np.ndarray:
        """The covariance P (= Q Q^T in the Potter form)."""
        if self.config.form == 'potter':
            return self._T @ self._T.T
        return self._T

    @property
    def Q(self) -> np.ndarray:
        if self.config.form != 'potter':
            raise ControllerConfigError('Q exists only in the Potter (square-root) form')
        return self._T

    def trace(self) -> float:
        """trace of T (= Q or P, the matrix the form updates), or of P if trace_of == 'P'."""
        if self.config.trace_of == 'P' and self.config.form == 'potter':
            return float(np.sum(self._T * self._T))
        return float(np.trace(self._T))

    def predict(self, phi: Sequence[float]) -> float:
        return float(np.dot(self.theta, phi))

    # ------------------------------------------------------------------ update
    def update(self, phi: Sequence[float], y: float, fault_on: bool = False) -> UpdateInfo:
        """One RLS step with the regressor phi_{k-1} that predicts the new measurement y_k.
        Overflow inside the step is not an error here: it is caught as a divergence below."""
        with np.errstate(over='ignore', invalid='ignore'):
            return self._update(phi, y, fault_on)

    def _update(self, phi: Sequence[float], y: float, fault_on: bool) -> UpdateInfo:
        cfg = self.config
        phi = np.asarray(phi, dtype=float)
        if phi.shape != (self.n,):
            raise ControllerInputError(f'regressor must have {self.n} entries, got shape {phi.shape}')
        if not (np.all(np.isfinite(phi)) and math.isfinite(y)):
            raise ControllerInputError('identifier given a non-finite regressor or output')
        lam = cfg.lambda_fault if (fault_on and cfg.lambda_fault is not None) else cfg.lambda_normal
        error = float(y - self.theta @ phi)                      # (5.16)
        c = self._normalizer(phi)
        phin = phi / c
        en = error / c
        info = UpdateInfo(error=error, lam=lam)
        T = self._T
        if cfg.form == 'potter':
            F = T.T @ phin                                        # 1. F = Q^T phi
            beta = lam + float(F @ F)                             # 2.
            eta = T @ F                                           # 4. eta = Q F
        else:
            eta = T @ phin                                        # P phi
            beta = lam + float(phin @ eta)                        # lambda + phi^T P phi
        D = 1
        if cfg.deadzone_eps is not None and abs(en) * beta <= cfg.deadzone_eps:   # (5.33)-(5.34)
            D = 0
        info.deadzone_active = D == 0
        theta_prev = self.theta
        if D:
            gain = eta / beta                                     # 6. L = eta / beta  (= (5.14) gain)
            self.theta = self.theta + gain * en                   # (5.29)/(5.31)
            if cfg.form == 'potter':
                alpha = 1.0 / (beta + math.sqrt(beta * lam))      # 3.
                self._T = (T - alpha * np.outer(eta, F)) / math.sqrt(lam)   # 5./(5.32)
            else:
                self._T = (T - np.outer(eta, eta) / beta) / lam   # (5.15)
                self._T = 0.5 * (self._T + self._T.T)
            self.updates += 1
        else:
            self.deadzone_hits += 1
        if self._has_bounds:
            clipped = np.clip(self.theta, self._lo, self._hi)
            info.clipped = int(np.count_nonzero(clipped != self.theta))
            self.clip_events += info.clipped
            self.theta = clipped
        if not (np.all(np.isfinite(self.theta)) and np.all(np.isfinite(self._T))):
            self.theta = theta_prev if np.all(np.isfinite(theta_prev)) else np.asarray(cfg.theta0, float)
            self._reset_T()
            self.divergences += 1
            info.diverged = True
            info.reset = True
        tr = self.trace()
        if ((cfg.trace_min is not None and tr < cfg.trace_min)
                or (cfg.trace_max is not None and tr > cfg.trace_max)):       # (5.30)
            self._reset_T()
            info.reset = True
            tr = self.trace()
        info.trace = tr
        self.last = info
        return info

    def _reset_T(self) -> None:
        a = self.config.reset_scale if self.config.reset_scale is not None else self.config.t0
        self._T = a * np.eye(self.n)
        self.resets += 1

    def _normalizer(self, phi: np.ndarray) -> float:
        norm = self.config.normalization
        if isinstance(norm, str):                                 # 'regressor'
            return max(1.0, float(np.max(np.abs(phi))) / self.config.normalization_ref)
        return float(norm)
