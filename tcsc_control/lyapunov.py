"""Bang-bang Lyapunov (energy-function) damping law for the TCSCs (TCSC location study).

The law is a state feedback on the classical multimachine model (2.51)-(2.52): dPe/du is taken
from the Kron-reduced network with the TCSC bus phasors eliminated, as in the linearization of
``tcsc_sim.routines.linearization``.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from tcsc_sim.grid.network import build_psp_network

__all__ = ['LyapunovDamping']


class LyapunovDamping:
    """Bang-bang Lyapunov (energy-function) damping law for the TCSCs, used to probe authority.

    With V = sum_i M_i w_i^2 / 2 + potential (w_i = omega_i - omega_ref), dV/dt contains
    -sum_i w_i (dPe_i/du_k) u_k; choosing u_k = u_max,k sign(sum_i w_i dPe_i/du_k) (u_min when
    negative) makes that term as negative as the limits allow. dPe/du is evaluated at the measured
    angles on the pre-fault network (TCSC phasors eliminated), so the law is a state feedback.
    ``gain`` > 0 gives the saturated linear version u = clip(gain * s) instead of bang-bang.
    """

    def __init__(self, sim, gain: float | None = None, deadband: float = 0.0) -> None:
        self.sim = sim
        self.case = sim.case
        self.gain = gain
        self.deadband = float(deadband)
        self.net = build_psp_network(self.case)
        self.ref = self.case.reference
        self.others = [i for i in range(self.case.n_gen) if i != self.ref]
        self._last: dict[str, Any] = {}
        m = self.net.n_tcsc
        self._dY = []
        if m and self.net.F.shape[1]:
            Yr4 = self.net.Yr4(np.zeros(m))
            X = np.linalg.solve(Yr4, self.net.Yr3)
            L = np.linalg.solve(Yr4.T, self.net.Yr2.T).T
            self._dY = [L @ (1j * self.net.F[k]) @ X for k in range(m)]   # dYred/du_k at u = 0

    def reset(self) -> None:
        self._last = {}

    def compute(self, sample) -> np.ndarray:
        d = np.zeros(self.case.n_gen)
        d[self.others] = sample.rel_angles_rad
        e = self.net.E * np.exp(1j * d)
        ce = np.conj(e)
        w = np.asarray(sample.speeds_pu) - sample.speeds_pu[self.ref]
        s = np.array([w @ (ce * (dY @ e)).real for dY in self._dY]) if self._dY \
            else np.zeros(self.sim.n_tcsc)
        if self.gain is None:
            u = np.where(s > self.deadband, self.sim.u_max,
                         np.where(s < -self.deadband, self.sim.u_min, 0.0))
        else:
            u = np.clip(self.gain * s, self.sim.u_min, self.sim.u_max)
        self._last = {'switching_function': float(s[0]) if s.size else 0.0}
        return u

    def diagnostics(self) -> dict[str, Any]:
        return dict(self._last)
