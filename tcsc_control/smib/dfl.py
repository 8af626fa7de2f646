"""Direct feedback linearization of the SMIB (3.29)-(3.35).

(3.29) M dω/dt = a(δ, ω) + b(δ) u, a = Tm - E V Be sin(δe+δ) - Dω, b = -E V sin(δe+δ).
(3.30)-(3.31) u = (v - a)/b = [Tm - E V Be sin(δe+δ) - Dω - v] / (E V sin(δe+δ)), which turns the
model into (3.32)-(3.33) dδ/dt = ωb ω, dω/dt = v/M (reconstructed: the printed signs of (3.31) are
inconsistent; this is the form that yields (3.32)-(3.33)).
(3.34) v = -k1 δ - k2 ω from a continuous LQR on A = [[0, ωb], [0, 0]], b = [0, 1/M]ᵀ.
(3.35) singularity: b(δ) = 0 at δ = ±nπ - δe. Guard: when |sin(δe+δ)| < ``singular_tol`` the law
is not evaluated and the full range is used to oppose the speed deviation (u_max when ω·sin ≥ 0,
since more compensation then decelerates the rotor, u_min otherwise); counted in diagnostics
('singular_events').
The command is clipped to [u_min, u_max] (under saturation the cancellation is incomplete).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from tcsc_control.interface import ControllerConfigError
from tcsc_control.smib.model import SmibDesignModel, diag_weights, lqr_gain, measured_state
from tcsc_sim.sample import Sample


class SmibDFL:
    """Full-state DFL controller (Controller protocol); needs δ and ω (ω = speed - 1)."""

    def __init__(self, model: SmibDesignModel, Q=(1.0, 1.0), R: float = 1.0,
                 singular_tol: float = 1e-3) -> None:
        if not isinstance(model, SmibDesignModel):
            raise ControllerConfigError(f'model must be a SmibDesignModel, got {type(model).__name__}')
        if not (isinstance(singular_tol, (int, float)) and 0 < singular_tol < 1):
            raise ControllerConfigError(f'singular_tol must be in (0, 1), got {singular_tol!r}')
        self.model = model
        self.singular_tol = float(singular_tol)
        self.A_lin = np.array([[0.0, model.omega_b], [0.0, 0.0]])
        self.b_lin = np.array([[0.0], [1.0 / model.M]])
        K, eig = lqr_gain(self.A_lin, self.b_lin, diag_weights(Q), R)
        self.K = K.reshape(-1)
        self.eigenvalues = eig
        self.reset()

    def law(self, delta: float, omega: float) -> tuple[float, bool]:
        """(3.31) unclipped, and whether the singularity guard (3.35) acted."""
        m = self.model
        s = math.sin(m.delta_e_rad + delta)
        v = -self.K[0] * delta - self.K[1] * omega
        if abs(s) < self.singular_tol:
            # b(δ) ≈ 0: no finite u linearizes; push the speed towards 0 with the full range.
            decel = omega * s >= 0.0  # more compensation decelerates when E V sin > 0
            return (m.u_max if decel else m.u_min), True
        a = m.Tm - m.E * m.V * m.Be * s - m.D * omega
        b = -m.E * m.V * s
        return (v - a) / b, False

    def reset(self) -> None:
        self.singular_events = 0
        self._diag: dict[str, Any] = {}

    def compute(self, sample: Sample) -> np.ndarray:
        delta, omega = measured_state(sample, self.model)
        u, singular = self.law(delta, omega)
        if singular:
            self.singular_events += 1
        u_cmd = min(max(u, self.model.u_min), self.model.u_max)
        self._diag = {'u_unclipped': u, 'clipped': u_cmd != u, 'singular': singular,
                      'singular_events': self.singular_events}
        return np.array([u_cmd])

    def diagnostics(self) -> dict[str, Any]:
        return dict(self._diag)
