"""Discrete multimachine design model (4.5)-(4.8), predictions (4.20)-(4.22) and exact sensitivities.

The controllers of Chapter 4 predict with the classical multimachine model on the partial
structure-preserving (PSP) network of Sec. 2.5: machine 1 is the non-participating reference
(δ1 ≡ 0, ω1 ≡ 1), the controlled outputs are the relative rotor angles δ2..δnG and the TCSC bus
phasors are solved directly at every predicted step (no iteration):

    (2.64)/(4.21)-(4.22)   V̄_t = -Yr4(u_t)⁻¹ Yr3 Ē_t,   Yr4(u) = Yr4(0) + j Σ_l u_l F_l,   Ē_n = E_n e^{jδ_n}
    (4.6)/(4.20)           δ_{i,t+1} = a_i1 δ_{i,t} + a_i2 δ_{i,t-1} - κ_i Pe_i(δ_t, V̄_t) + c_i

with a_ij = -a'_ij/a'_i0 (a'_i0 = 1/h² + D_i/(M_i h), a'_i1 = -2/h² - D_i/(M_i h), a'_i2 = 1/h²),
κ_i = ω_b/(M_i a'_i0) and c_i = ω_b Pm_i/(M_i a'_i0). With G = 0 and the diagonal of Yr1 only (the
dissertation's model) -κ_i Pe_i = Σ_j b_ij V_j sin(δ_i - θ_j), b_ij = -ω_b E_i Br2_ij/(M_i a'_i0),
which is (4.6) term by term. ``transconductances=True`` keeps G and ``yr1_coupling=True`` keeps the
off-diagonal Yr1 terms Σ_j E_i E_j [G cos + B sin](δ_i - δ_j) that (2.63) drops (the text is ambiguous on them).

Sensitivities are computed in rectangular phasor form: dV̄ = -Yr4⁻¹ (Yr3 dĒ + j Σ du_l F_l V̄),
dPe_i = Re(dĒ_i Ī_i* + Ē_i dĪ_i*). This is (4.23)-(4.26) with ξ obtained from the exact linear
system of the differentiated (4.21)-(4.22), the coupling through every machine (Jδ) included: the
explicit ∂/∂δ_i of the sine terms is A^i of (4.24), the rest is Γ^i ξ (4.25). ``polar_xi`` converts
to the polar ξ = ∂[V1, V2, θ1, θ2]/∂u of (4.26) for comparison with the text.

Choice (documented in the report): by default the design model's mechanical powers are *balanced*
(Pm_i := Pe_i of the design network at the post-fault equilibrium), so the design model's
equilibrium is the plant's post-fault equilibrium that Yr holds; ``pm='plant'`` uses the plant's Pm
(then the G = 0 design model has its own, different equilibrium).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tcsc_control.interface import ControllerConfigError

OMEGA_B = 377.0


class DesignModelError(ValueError):
    """The design network is singular or the inputs have the wrong shape."""


@dataclass(frozen=True)
class Prediction:
    """Predicted trajectory over a horizon M: ``delta[0]`` is the measured δ_k, ``delta[j]`` = δ_{k+j};
    ``delta_prev`` = δ_{k-1}; ``v_bar[t]`` the TCSC bus phasors at k+t (complex, relative to machine 1);
    ``u[t]`` the total TCSC command used at k+t (uN + uL for the coordinated model)."""

    delta: np.ndarray       # (M+1, n)
    delta_prev: np.ndarray  # (n,)
    v_bar: np.ndarray       # (M, nT) complex, nT = 2m TCSC buses (fewer if TCSCs share a bus)
    u: np.ndarray           # (M, m)


@dataclass(frozen=True)
class AbsorbedLQR:
    """The LQR absorbed into the prediction model (4.54)-(4.55): u = uN - Fa(Y_t - Ys) - Fb(Y_{t-1} - Ys).

    With ``u_min``/``u_max`` the LQR part is limited to the TCSC range, uL = sat(-Fa ΔY_t - Fb ΔY_{t-1}),
    as the applied LQR command is (clipping inside the predictions is not specified by the text,
    the text does not say). Without it the predictions credit the LQR — whose gain saturates the TCSC for
    deviations of a fraction of a degree — with commands far outside the range. A saturated LQR
    element has zero sensitivity to the predicted angles.

    With ``total_min``/``total_max`` (the constrained mode) the predicted *total* command is
    saturated as well, u_t = sat(uN_t + uL_t): the predictions then use only commands the plant can
    receive. A clipped total has zero sensitivity to uN and to the angles; otherwise ∂u/∂uN = 1.
    (Saturating only the total, with an unlimited uL, would leave the NMPC no gradient whenever the
    high-gain LQR part alone leaves the range; with uL limited first and uN bounded to
    [u_min - u_max, u_max - u_min] the total is clipped only when uN itself pushes it out.)"""

    Fa: np.ndarray  # (m, n)
    Fb: np.ndarray  # (m, n)
    ys: np.ndarray  # (n,)
    u_min: np.ndarray | None = None
    u_max: np.ndarray | None = None
    total_min: np.ndarray | None = None
    total_max: np.ndarray | None = None

    def lqr_part(self, d: np.ndarray, d_prev: np.ndarray) -> np.ndarray:
        """uL = -Fa(Y_t - Ys) - Fb(Y_{t-1} - Ys), limited to [u_min, u_max] when given."""
        uL = -self.Fa @ (d - self.ys) - self.Fb @ (d_prev - self.ys)
        return uL if self.u_min is None else np.clip(uL, self.u_min, self.u_max)

    def command(self, uN: np.ndarray, d: np.ndarray, d_prev: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, feedback, through): the total command, a mask of the elements whose LQR part
        feeds back the predicted angles (neither uL nor the total saturated), and a mask of the
        elements whose total is not clipped (∂u/∂uN = 1 there, 0 elsewhere)."""
        uL = -self.Fa @ (d - self.ys) - self.Fb @ (d_prev - self.ys)
        if self.u_min is None:
            fb = np.ones(uL.shape, bool)
        else:
            uLc = np.clip(uL, self.u_min, self.u_max)
            fb = uLc == uL
            uL = uLc
        u = uN + uL
        if self.total_min is None:
            return u, fb, np.ones(u.shape, bool)
        uc = np.clip(u, self.total_min, self.total_max)
        through = uc == u
        return uc, fb & through, through


def reference_first(n_gen: int, reference: int) -> np.ndarray:
    """Machine order with the reference first, the others in case order (0-based indices)."""
    return np.array([reference] + [i for i in range(n_gen) if i != reference], dtype=int)


class DesignModel:
    """Discrete PSP design model of the controlled machines 2..nG (machine 1 is the reference).

    The constructor takes the machines reference-first; ``from_network(..., reference=r)``
    permutes a case-order network so (``reference``, ``machine_order`` record it)."""

    #: 0-based index of the reference machine in the case order (set by ``from_network``)
    reference = 0
    machine_order: np.ndarray | None = None

    def __init__(self, Y1: np.ndarray, Y2: np.ndarray, Y3: np.ndarray, Y4_0: np.ndarray,
                 F: np.ndarray, E: np.ndarray, M: np.ndarray, D: np.ndarray, Pm: np.ndarray, *,
                 h_s: float = 1.0 / 60.0, transconductances: bool = False,
                 yr1_coupling: bool = False, omega_b: float = OMEGA_B,
                 pm: str = 'balanced', delta_eq: np.ndarray | None = None) -> None:
        Y1 = np.asarray(Y1, complex)
        Y2 = np.asarray(Y2, complex)
        Y3 = np.asarray(Y3, complex)
        Y4_0 = np.asarray(Y4_0, complex)
        F = np.asarray(F, float)
        E = np.asarray(E, float)
        nG = E.size
        if F.ndim == 2:
            F = F[None]
        m = F.shape[0]
        # nT TCSC buses: 2m, fewer when TCSCs share a bus (Kundur's 7-8 and 8-9 share bus 8)
        nT = Y4_0.shape[0] if Y4_0.ndim == 2 and Y4_0.shape[0] != 2 * m else 2 * m
        shapes = {'Y1': (Y1.shape, (nG, nG)), 'Y2': (Y2.shape, (nG, nT)),
                  'Y3': (Y3.shape, (nT, nG)), 'Y4_0': (Y4_0.shape, (nT, nT)),
                  'F': (F.shape, (m, nT, nT))}
        for name, (got, want) in shapes.items():
            if got != want:
                raise DesignModelError(f'{name} has shape {got}, expected {want} for nG={nG}, m={m}')
        for name, arr in (('M', M), ('D', D), ('Pm', Pm)):
            if np.shape(arr) != (nG,):
                raise DesignModelError(f'{name} must have one entry per machine ({nG})')
        if not (h_s > 0 and np.isfinite(h_s)):
            raise ControllerConfigError(f'sampling period h_s must be > 0, got {h_s}')
        if pm not in ('balanced', 'plant'):
            raise ControllerConfigError(f"pm must be 'balanced' or 'plant', got {pm!r}")
        if nG < 2:
            raise DesignModelError('need at least two machines (one reference, one controlled)')
        M = np.asarray(M, float)
        D = np.asarray(D, float)
        if np.any(M[1:] <= 0):
            raise DesignModelError('inertia constants M must be > 0')
        if not transconductances:
            Y1, Y2, Y3, Y4_0 = (1j * Y.imag for Y in (Y1, Y2, Y3, Y4_0))
        if not yr1_coupling:
            Y1 = np.diag(np.diag(Y1))
        self.Y1, self.Y2, self.Y3, self.Y4_0, self.F, self.E = Y1, Y2, Y3, Y4_0, F, E
        self.transconductances = bool(transconductances)
        self.yr1_coupling = bool(yr1_coupling)
        self.h_s = float(h_s)
        self.omega_b = float(omega_b)
        self.n = nG - 1
        self.m = m
        self.nT = nT
        Mi, Di = M[1:], D[1:]
        a0 = 1.0 / h_s ** 2 + Di / (Mi * h_s)
        self.a1 = (2.0 / h_s ** 2 + Di / (Mi * h_s)) / a0
        self.a2 = -(1.0 / h_s ** 2) / a0
        self.kappa = omega_b / (Mi * a0)
        self.pm_source = pm
        if pm == 'balanced':
            if delta_eq is None:
                raise ControllerConfigError("pm='balanced' needs the equilibrium angles delta_eq")
            Pm_ctrl = self.electrical_power(np.asarray(delta_eq, float), np.zeros(m))
        else:
            Pm_ctrl = np.asarray(Pm, float)[1:]
        self.Pm = np.asarray(Pm_ctrl, float)
        self.c = self.kappa * self.Pm

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_network(cls, net: Any, M: np.ndarray, D: np.ndarray, Pm: np.ndarray,
                     delta_eq_rel: np.ndarray, *, reference: int = 0, **kwargs: Any) -> 'DesignModel':
        """From a ``tcsc_sim.grid.network.PSPNetwork``-like object (Yr1..Yr4_0, F, E attributes).

        ``reference``: the 0-based index of the reference machine in the network's (case) order;
        M, D, Pm are in case order too. The model works reference-first: the machines are
        permuted to (reference, the others in case order), so the controlled outputs are
        δ_i - δ_ref of the non-reference machines in case order — the plant's
        ``Sample.rel_angles_rad``. ``delta_eq_rel`` is in that order. With ``reference=0`` the
        permutation is the identity (the arrays are used as given, bit for bit)."""
        nG = np.asarray(net.E).size
        ref = int(reference)
        if not 0 <= ref < nG:
            raise DesignModelError(f'reference machine index {ref} not in 0..{nG - 1}')
        if ref == 0:
            return cls(net.Yr1, net.Yr2, net.Yr3, net.Yr4_0, net.F, net.E, M, D, Pm,
                       delta_eq=delta_eq_rel, **kwargs)
        p = reference_first(nG, ref)
        model = cls(np.asarray(net.Yr1)[np.ix_(p, p)], np.asarray(net.Yr2)[p],
                    np.asarray(net.Yr3)[:, p], net.Yr4_0, net.F, np.asarray(net.E)[p],
                    np.asarray(M)[p], np.asarray(D)[p], np.asarray(Pm)[p],
                    delta_eq=delta_eq_rel, **kwargs)
        model.reference = ref
        model.machine_order = p
        return model

    # ------------------------------------------------------------------ algebraic part
    def _e_bar(self, delta: np.ndarray) -> np.ndarray:
        full = np.concatenate(([0.0], delta))
        return self.E * np.exp(1j * full)

    def _y4(self, u: np.ndarray) -> np.ndarray:
        return self.Y4_0 + 1j * np.tensordot(u, self.F, axes=1)

    def tcsc_phasors(self, delta: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(4.7)-(4.8)/(4.21)-(4.22) solved directly: V̄ = -Yr4(u)⁻¹ Yr3 Ē (2m complex)."""
        Y4 = self._y4(np.atleast_1d(np.asarray(u, float)))
        try:
            return -np.linalg.solve(Y4, self.Y3 @ self._e_bar(delta))
        except np.linalg.LinAlgError as exc:
            raise DesignModelError(f'Yr4(u) singular at u={u}: {exc}') from exc

    def electrical_power(self, delta: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Pe of the controlled machines on the design network (2.63)."""
        Eb = self._e_bar(delta)
        V = self.tcsc_phasors(delta, u)
        I = self.Y1 @ Eb + self.Y2 @ V
        return np.real(Eb * np.conj(I))[1:]

    # ------------------------------------------------------------------ one step + Jacobians
    def step(self, delta: np.ndarray, delta_prev: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(4.20): δ_{t+1} from δ_t, δ_{t-1} and u_t."""
        return (self.a1 * delta + self.a2 * delta_prev + self.c
                - self.kappa * self.electrical_power(delta, u))

    def step_jacobians(self, delta: np.ndarray, u: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Φ, Ψ, V̄, Ξ): Φ = ∂δ_{t+1}/∂δ_t (n×n), Ψ = ∂δ_{t+1}/∂u_t (n×m), the phasors and
        Ξ = [∂V̄/∂δ | ∂V̄/∂u] (2m×(n+m), complex) — the exact ξ of (4.26) in rectangular form."""
        u = np.atleast_1d(np.asarray(u, float))
        n, m = self.n, self.m
        Eb = self._e_bar(delta)
        Y4 = self._y4(u)
        V = -np.linalg.solve(Y4, self.Y3 @ Eb)
        I = self.Y1 @ Eb + self.Y2 @ V
        dE = 1j * Eb[1:]                                  # ∂Ē_n/∂δ_n, n = controlled machines
        rhs = np.empty((self.nT, n + m), complex)
        rhs[:, :n] = self.Y3[:, 1:] * dE
        for l in range(m):
            rhs[:, n + l] = 1j * (self.F[l] @ V)
        Xi = -np.linalg.solve(Y4, rhs)                    # ∂V̄/∂(δ, u)
        dI = self.Y2 @ Xi                                  # (nG, n+m)
        dI[:, :n] += self.Y1[:, 1:] * dE
        Ec = Eb[1:]
        dPe = np.real(Ec[:, None] * np.conj(dI[1:]))       # Ē_i dĪ_i*
        dPe[np.arange(n), np.arange(n)] += np.real(dE * np.conj(I[1:]))
        Phi = np.diag(self.a1) - self.kappa[:, None] * dPe[:, :n]
        Psi = -self.kappa[:, None] * dPe[:, n:]
        return Phi, Psi, V, Xi

    # ------------------------------------------------------------------ horizon predictions
    def _check(self, delta_k: np.ndarray, delta_km1: np.ndarray, u_seq: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        dk = np.asarray(delta_k, float).reshape(-1)
        dkm1 = np.asarray(delta_km1, float).reshape(-1)
        if dk.size != self.n or dkm1.size != self.n:
            raise DesignModelError(f'relative angles must have {self.n} entries')
        U = np.asarray(u_seq, float)
        U = U.reshape(-1, self.m)
        if U.shape[0] < 1:
            raise DesignModelError('horizon must be at least 1')
        return dk, dkm1, U

    def predict(self, delta_k: np.ndarray, delta_km1: np.ndarray, u_seq: np.ndarray,
                lqr: AbsorbedLQR | None = None) -> Prediction:
        """(4.20)-(4.22) over the horizon len(u_seq) from the measured δ_k, δ_{k-1} only.
        With ``lqr`` the command is u_t = uN_t - Fa(δ_t - δs) - Fb(δ_{t-1} - δs) (4.55)."""
        dk, dkm1, U = self._check(delta_k, delta_km1, u_seq)
        Mh = U.shape[0]
        delta = np.empty((Mh + 1, self.n))
        delta[0] = dk
        V = np.empty((Mh, self.nT), complex)
        Uapp = np.empty_like(U)
        prev = dkm1
        for t in range(Mh):
            u = U[t]
            if lqr is not None:
                u, _, _ = lqr.command(u, delta[t], prev)
            Uapp[t] = u
            V[t] = self.tcsc_phasors(delta[t], u)
            delta[t + 1] = self.step(delta[t], prev, u)
            prev = delta[t]
        return Prediction(delta, dkm1, V, Uapp)

    def sensitivities(self, delta_k: np.ndarray, delta_km1: np.ndarray, u_seq: np.ndarray,
                      lqr: AbsorbedLQR | None = None) -> tuple[Prediction, np.ndarray]:
        """(4.23)-(4.26): Λ[p, i, j, l] = ∂δ_{i,k+p}/∂u_{l,k+j} for p = 0..M (Λ[0] = 0; zero for
        p ≤ j by causality), vectorized over machines. With ``lqr`` the control dependence is
        ∂u_t/∂uN_j = 1[t=j] - Fa Λ_t - Fb Λ_{t-1} (reconstructed from (4.50)-(4.57)); each term is dropped where the
        LQR part or the total command saturates (see ``AbsorbedLQR``)."""
        dk, dkm1, U = self._check(delta_k, delta_km1, u_seq)
        Mh, n, m = U.shape[0], self.n, self.m
        delta = np.empty((Mh + 1, n))
        delta[0] = dk
        V = np.empty((Mh, self.nT), complex)
        Uapp = np.empty_like(U)
        Lam = np.zeros((Mh + 1, n, Mh * m))
        lam_prev = np.zeros((n, Mh * m))                  # Λ_{k-1} = 0
        prev = dkm1
        for t in range(Mh):
            du = np.zeros((m, Mh * m))
            du[:, t * m:(t + 1) * m] = np.eye(m)
            u = U[t]
            if lqr is not None:
                u, fb, through = lqr.command(u, delta[t], prev)
                du = du * through[:, None] - (lqr.Fa @ Lam[t] + lqr.Fb @ lam_prev) * fb[:, None]
            Uapp[t] = u
            Phi, Psi, V[t], _ = self.step_jacobians(delta[t], u)
            delta[t + 1] = self.step(delta[t], prev, u)
            Lam[t + 1] = Phi @ Lam[t] + self.a2[:, None] * lam_prev + Psi @ du
            lam_prev = Lam[t]
            prev = delta[t]
        return Prediction(delta, dkm1, V, Uapp), Lam.reshape(Mh + 1, n, Mh, m)

    # ------------------------------------------------------------------ equilibrium + linearization
    def equilibrium(self, delta_guess: np.ndarray, tol: float = 1e-12, max_iter: int = 50
                    ) -> np.ndarray:
        """Design-model equilibrium δs (Pe(δs, 0) = Pm) by Newton from ``delta_guess``."""
        d = np.asarray(delta_guess, float).copy()
        for _ in range(max_iter):
            r = self.electrical_power(d, np.zeros(self.m)) - self.Pm
            if np.max(np.abs(r)) < tol:
                return d
            Phi, _, _, _ = self.step_jacobians(d, np.zeros(self.m))
            dPe = (np.diag(self.a1) - Phi) / self.kappa[:, None]
            d = d - np.linalg.solve(dPe, r)
        raise DesignModelError('design-model equilibrium did not converge from the given guess')

    def linearize(self, delta_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(4.41): ΔX_{k+1} = A ΔX_k + B u_k for X = [Y_k; Y_{k-1}], the TCSC phasors eliminated
        (A = [[Φs, diag(a_i2)], [I, 0]], B = [Ψs; 0], Φs = diag(A^i_s) + Γs Sδ)."""
        Phi, Psi, _, _ = self.step_jacobians(np.asarray(delta_s, float), np.zeros(self.m))
        n = self.n
        A = np.zeros((2 * n, 2 * n))
        A[:n, :n] = Phi
        A[:n, n:] = np.diag(self.a2)
        A[n:, :n] = np.eye(n)
        B = np.zeros((2 * n, self.m))
        B[:n] = Psi
        return A, B

    def polar_xi(self, v_bar: np.ndarray, dv_bar: np.ndarray) -> np.ndarray:
        """Polar form of a phasor sensitivity (4.26): [∂V_1..∂V_2m, ∂θ_1..∂θ_2m] from ∂V̄."""
        rot = np.exp(-1j * np.angle(v_bar))
        return np.concatenate([np.real(rot * dv_bar), np.imag(rot * dv_bar) / np.abs(v_bar)])
