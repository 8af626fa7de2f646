"""LQR on the linearized SMIB (3.36)-(3.37).

x = [δ, ω]ᵀ, A = [[0, ωb], [-E V Be cos δe/M, -D/M]], b = [0, -E V sin δe/M]ᵀ, u = -K x with
K = R⁻¹ bᵀ P (continuous algebraic Riccati equation). Sign convention: with the physical b (u > 0
adds compensation and decelerates the rotor) K comes out negative, K = [-0.758679, -48.8674] for
the Chapter 3 data; the text prints the magnitudes (it takes b with the opposite sign; the text is ambiguous here).
The closed loop A - bK is the same either way. The command is clipped to [u_min, u_max].
"""
from __future__ import annotations

from typing import Any

import numpy as np

from tcsc_control.interface import ControllerConfigError
from tcsc_control.smib.model import SmibDesignModel, diag_weights, lqr_gain, measured_state
from tcsc_sim.sample import Sample


class SmibLQR:
    """Linear state feedback u = -K[δ, ω]ᵀ (Controller protocol)."""

    def __init__(self, model: SmibDesignModel, Q=(1.0, 1.0), R: float = 1.0) -> None:
        if not isinstance(model, SmibDesignModel):
            raise ControllerConfigError(f'model must be a SmibDesignModel, got {type(model).__name__}')
        self.model = model
        self.A, self.b = model.state_space()
        K, eig = lqr_gain(self.A, self.b, diag_weights(Q), R)
        self.K = K.reshape(-1)
        self.eigenvalues = eig
        self.reset()

    def reset(self) -> None:
        self._diag: dict[str, Any] = {}

    def compute(self, sample: Sample) -> np.ndarray:
        delta, omega = measured_state(sample, self.model)
        u = -(self.K[0] * delta + self.K[1] * omega)
        u_cmd = min(max(u, self.model.u_min), self.model.u_max)
        self._diag = {'u_unclipped': u, 'clipped': u_cmd != u}
        return np.array([u_cmd])

    def diagnostics(self) -> dict[str, Any]:
        return dict(self._diag)
