"""Design model of the Chapter 3 controllers: parameters, (3.16) linearization, (3.23) coefficients.

The controllers take their model parameters separately from the plant's so that model errors
(3.7.2 wrong Be, 3.7.3 wrong D, 3.7.4 constant V0) can be studied: build a model from the case and
override what the controller believes, e.g. ``SmibDesignModel.from_case(case, Be=0.8 * case.Be)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from tcsc_control.interface import ControllerConfigError, ControllerInputError
from tcsc_sim.sample import Sample


@dataclass(frozen=True)
class SmibDesignModel:
    """What a controller believes about the SMIB (3.12)-(3.13). Per unit, M in s, angles in rad.

    ``Tm`` is the mechanical torque the controller assumes (the nominal, measured pre-fault value);
    with a wrong ``Be`` the model's equilibrium then differs from the plant's (the 3.7.2 offsets).
    """

    M: float
    D: float
    E: float
    V: float
    Be: float
    delta_e_rad: float
    Tm: float
    omega_b: float = 377.0
    h_s: float = 0.01
    u_min: float = -math.inf
    u_max: float = math.inf

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                raise ControllerConfigError(f'SmibDesignModel.{f.name} must be a number, got {v!r}')
            if f.name not in ('u_min', 'u_max') and not math.isfinite(v):
                raise ControllerConfigError(f'SmibDesignModel.{f.name} must be finite, got {v!r}')
        for name in ('M', 'omega_b', 'h_s'):
            if getattr(self, name) <= 0:
                raise ControllerConfigError(f'SmibDesignModel.{name} must be > 0, got {getattr(self, name)}')
        if self.E * self.V == 0.0:
            raise ControllerConfigError('SmibDesignModel: E·V = 0 leaves the model without control '
                                        'authority (c1 = 0, DFL b(δ) = 0); need E, V != 0')
        if not self.u_min < self.u_max:
            raise ControllerConfigError(f'SmibDesignModel: need u_min < u_max, got '
                                        f'[{self.u_min}, {self.u_max}]')
        if abs(self.a0_prime) < 1e-12 * (1.0 / self.h_s ** 2):
            raise ControllerConfigError(
                f'SmibDesignModel: a0\' = 1/h² + D/(hM) = {self.a0_prime} is zero (D = -M/h = '
                f'{-self.M / self.h_s}): the discrete model (3.23) is singular; change D or h')
        if abs(math.sin(self.delta_e_rad)) < 1e-9:
            raise ControllerConfigError('SmibDesignModel: sin(δe) = 0, the TCSC has no linear '
                                        'authority at the equilibrium (b = 0 in (3.36))')

    @classmethod
    def from_case(cls, case: Any, h_s: float = 0.01, **overrides: float) -> 'SmibDesignModel':
        """Nominal model from a ClassicalSmibCase; keyword overrides (D=..., Be=..., V=...)."""
        base = cls(M=case.M, D=case.D, E=case.E, V=case.V, Be=case.Be,
                   delta_e_rad=case.delta_e_rad, Tm=case.Tm, omega_b=case.omega_b, h_s=h_s,
                   u_min=case.u_min, u_max=case.u_max)
        return base.with_(**overrides) if overrides else base

    def with_(self, **overrides: float) -> 'SmibDesignModel':
        allowed = {f.name for f in fields(self)}
        bad = set(overrides) - allowed
        if bad:
            raise ControllerConfigError(f'SmibDesignModel: unknown parameter(s) {sorted(bad)}; '
                                        f'allowed: {sorted(allowed)}')
        return replace(self, **overrides)

    # ------------------------------------------------------------------ (3.23)
    @property
    def a0_prime(self) -> float:
        return 1.0 / self.h_s ** 2 + self.D / (self.h_s * self.M)

    def coefficients(self) -> dict[str, float]:
        """(3.23): δk+1 = a1 δk + a2 δk-1 + b1 sin(δe+δk) + c1 sin(δe+δk) uk + d.

        a0' = 1/h² + D/(hM), a1' = -(2/h² + D/(hM)), a2' = 1/h², b1' = ωb V E Be/M,
        c1' = ωb V E/M, d' = -ωb Tm/M; a1 = -a1'/a0', a2 = -a2'/a0', b1 = -b1'/a0', c1 = -c1'/a0',
        d = -d'/a0' (reconstructed: the printed d = -d' is off by the factor a0').
        """
        h, M = self.h_s, self.M
        a0 = self.a0_prime
        a1p = -(2.0 / h ** 2 + self.D / (h * M))
        a2p = 1.0 / h ** 2
        b1p = self.omega_b * self.V * self.E * self.Be / M
        c1p = self.omega_b * self.V * self.E / M
        dp = -self.omega_b * self.Tm / M
        return {'a1': -a1p / a0, 'a2': -a2p / a0, 'b1': -b1p / a0, 'c1': -c1p / a0, 'd': -dp / a0}

    # ------------------------------------------------------------------ (3.16), (3.36)
    def linearization(self) -> dict[str, float]:
        """(3.16) Δδ̈ + aΔδ̇ + bΔδ = cΔu: a = D/M, b = ωb E V Be cos δe/M, c = -ωb E V sin δe/M."""
        k = self.omega_b * self.E * self.V / self.M
        return {'a': self.D / self.M, 'b': k * self.Be * math.cos(self.delta_e_rad),
                'c': -k * math.sin(self.delta_e_rad)}

    def state_space(self) -> tuple[np.ndarray, np.ndarray]:
        """(3.36) x = [δ, ω]: A = [[0, ωb], [-EVBe cos δe/M, -D/M]], b = [0, -EV sin δe/M]ᵀ."""
        ev = self.E * self.V / self.M
        A = np.array([[0.0, self.omega_b],
                      [-ev * self.Be * math.cos(self.delta_e_rad), -self.D / self.M]])
        b = np.array([[0.0], [-ev * math.sin(self.delta_e_rad)]])
        return A, b


def measured_state(sample: Sample, model: SmibDesignModel) -> tuple[float, float]:
    """(δ, ω) deviations from a SMIB Sample: δ = angle - δe (model's δe), ω = speed - 1."""
    try:
        ang = np.asarray(sample.rel_angles_rad, dtype=float).reshape(-1)
        spd = np.asarray(sample.speeds_pu, dtype=float).reshape(-1)
    except (AttributeError, TypeError, ValueError) as exc:
        raise ControllerInputError(f'not a SMIB sample: {exc}') from None
    if ang.size != 1 or spd.size != 1:
        raise ControllerInputError(f'a SMIB sample has one angle and one speed, got '
                                   f'{ang.size} angle(s) and {spd.size} speed(s)')
    delta, omega = float(ang[0]) - model.delta_e_rad, float(spd[0]) - 1.0
    if not (math.isfinite(delta) and math.isfinite(omega)):
        raise ControllerInputError(f'non-finite measurement: angle {ang[0]!r}, speed {spd[0]!r}')
    return delta, omega


def lqr_gain(A: np.ndarray, b: np.ndarray, Q: np.ndarray, R: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous LQR: K = R⁻¹bᵀP for u = -Kx; returns (K (1×n), closed-loop eigenvalues)."""
    from scipy.linalg import solve_continuous_are

    Q = np.asarray(Q, dtype=float)
    n = A.shape[0]
    if Q.shape != (n, n) or not np.all(np.isfinite(Q)) or not np.allclose(Q, Q.T):
        raise ControllerConfigError(f'Q must be a symmetric finite {n}×{n} matrix')
    if np.min(np.linalg.eigvalsh(Q)) < 0:
        raise ControllerConfigError('Q must be positive semi-definite (negative weights not allowed)')
    if not (isinstance(R, (int, float)) and math.isfinite(R) and R > 0):
        raise ControllerConfigError(f'R must be a positive number, got {R!r}')
    try:
        P = solve_continuous_are(A, b, Q, np.array([[float(R)]]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ControllerConfigError(f'the Riccati equation has no stabilizing solution: {exc}') from None
    K = (b.T @ P) / float(R)
    return K, np.linalg.eigvals(A - b @ K)


def diag_weights(q) -> np.ndarray:
    """Q from a scalar, a diagonal list or a matrix."""
    arr = np.asarray(q, dtype=float)
    if arr.ndim == 0:
        return float(arr) * np.eye(2)
    if arr.ndim == 1:
        return np.diag(arr)
    return arr
