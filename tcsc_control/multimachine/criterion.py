"""Predictive-control criterion (4.19)/(4.56) and its gradient (4.28).

    J(u) = Σ_{j=1}^{M} ½(Y_{k+j} - Yr_{k+j})ᵀ V (Y_{k+j} - Yr_{k+j})
                     + ½(Y_{k+j} - Y_{k+j-1})ᵀ W (Y_{k+j} - Y_{k+j-1}) + (ρ/2)|u_{k+j-1}|²

(the ½ factors as implied by (4.28); angles in rad). ``Criterion.cost_and_gradient`` is the
reference implementation through the forward sensitivities Λ of (4.23); ``FastObjective`` is the
hot path: the same J and the same gradient computed in reverse mode — the co-state recursion
(4.36)-(4.39) — with plain Python floats (O(M) instead of O(M²) per evaluation; for four-machine
sized vectors, scalar code beats numpy call overhead). ``FastObjectiveM``: the same reverse mode
for m TCSCs and any number of machines, in a compiled kernel (``objective_kernel``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tcsc_control.interface import ControllerConfigError
from tcsc_control.minimizer import MinimizeResult, MinimizerError, check_options, initial_inverse_hessian
from tcsc_control.multimachine.design_model import AbsorbedLQR, DesignModel, DesignModelError
from tcsc_sim.grid.woodbury import incidence_columns


@dataclass(frozen=True)
class Weights:
    """V = diag(v), W = diag(w) over the controlled machines, control penalty ρ: one number
    (R = ρ I, the text's) or one per TCSC (R = diag(ρ_l), for TCSCs of different ranges)."""

    v: tuple[float, ...]
    w: tuple[float, ...]
    rho: float | tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.v) != len(self.w):
            raise ControllerConfigError(f'v and w must have equal length, got {len(self.v)} and {len(self.w)}')
        if any(not (x > 0 and math.isfinite(x)) for x in (*self.v, *self.w)):
            raise ControllerConfigError('weights v, w must be finite and > 0 (V, W positive definite)')
        rhos = self.rho if isinstance(self.rho, tuple) else (self.rho,)
        if not rhos or any(not (r > 0 and math.isfinite(r)) for r in rhos):
            raise ControllerConfigError(f'rho must be finite and > 0, got {self.rho}')

    def rho_vector(self, m: int) -> np.ndarray:
        """ρ_l of each of the m TCSCs (the diagonal of R)."""
        if isinstance(self.rho, tuple):
            if len(self.rho) != m:
                raise ControllerConfigError(f'rho has {len(self.rho)} entries, the model has {m} TCSCs')
            return np.asarray(self.rho, float)
        return np.full(m, float(self.rho))

    def rho_scalar(self) -> float:
        """ρ as one number (a per-TCSC ρ of length one, or the scalar)."""
        if isinstance(self.rho, tuple):
            if len(self.rho) != 1:
                raise ControllerConfigError(f'rho has {len(self.rho)} entries, expected one')
            return float(self.rho[0])
        return float(self.rho)


#: The dissertation's settings (Sec 4.9): v = (1, 1, 10), w = (100, 100, 100), ρ = 0.025.
DISSERTATION_WEIGHTS = Weights(v=(1.0, 1.0, 10.0), w=(100.0, 100.0, 100.0), rho=0.025)


def state_weight(weights: Weights) -> np.ndarray:
    """(4.31): Q for X = [Y_k; Y_{k-1}]: diag(v+w, w) with -w at (i, n+i) and (n+i, i)."""
    v, w = np.asarray(weights.v), np.asarray(weights.w)
    n = v.size
    Q = np.zeros((2 * n, 2 * n))
    Q[:n, :n] = np.diag(v + w)
    Q[n:, n:] = np.diag(w)
    Q[np.arange(n), n + np.arange(n)] = -w
    Q[n + np.arange(n), np.arange(n)] = -w
    return Q


def check_reference(reference: np.ndarray, horizon: int, n: int) -> np.ndarray:
    """Broadcast Yr to (M, n); a constant (n,) reference is repeated. Wrong sizes or non-finite
    entries raise ControllerConfigError."""
    try:
        r = np.asarray(reference, float)
    except (TypeError, ValueError) as exc:
        raise ControllerConfigError(f'reference must be numeric, got {reference!r}') from exc
    if not np.all(np.isfinite(r)):
        raise ControllerConfigError(f'reference must be finite, got {r.tolist()}')
    if r.shape == (n,):
        return np.broadcast_to(r, (horizon, n)).copy()
    if r.shape == (horizon, n):
        return r.copy()
    raise ControllerConfigError(f'reference must have shape ({n},) or ({horizon}, {n}), got {r.shape}')


class Criterion:
    """(4.19) on a design model; ``lqr`` absorbs the LQR (4.54)-(4.56) (ρ then weighs uN only)."""

    def __init__(self, model: DesignModel, weights: Weights) -> None:
        if len(weights.v) != model.n:
            raise ControllerConfigError(f'weights cover {len(weights.v)} machines, model has {model.n}')
        self.model = model
        self.weights = weights
        self._v = np.asarray(weights.v)
        self._w = np.asarray(weights.w)
        # per-TCSC rho (None: the scalar rho, used as the text writes it)
        self._rho = weights.rho_vector(model.m) if isinstance(weights.rho, tuple) else None

    def cost(self, delta_k, delta_km1, u_seq, reference, lqr: AbsorbedLQR | None = None) -> float:
        U = np.asarray(u_seq, float).reshape(-1, self.model.m)
        pred = self.model.predict(delta_k, delta_km1, U, lqr)
        return self._cost(pred.delta, U, check_reference(reference, U.shape[0], self.model.n))

    def _cost(self, delta: np.ndarray, U: np.ndarray, ref: np.ndarray) -> float:
        e = delta[1:] - ref
        de = delta[1:] - delta[:-1]
        if self._rho is None:
            return float(0.5 * np.sum(self._v * e * e) + 0.5 * np.sum(self._w * de * de)
                         + 0.5 * self.weights.rho * np.sum(U * U))
        return float(0.5 * np.sum(self._v * e * e) + 0.5 * np.sum(self._w * de * de)
                     + 0.5 * np.sum(self._rho * U * U))

    def cost_and_gradient(self, delta_k, delta_km1, u_seq, reference,
                          lqr: AbsorbedLQR | None = None) -> tuple[float, np.ndarray]:
        """J and (4.28): f_i = Σ_j Σ_n v_n e_n Λ + w_n Δδ_n (Λ_j - Λ_{j-1}) + ρ u_i."""
        U = np.asarray(u_seq, float).reshape(-1, self.model.m)
        Mh = U.shape[0]
        ref = check_reference(reference, Mh, self.model.n)
        pred, Lam = self.model.sensitivities(delta_k, delta_km1, U, lqr)
        L = Lam.reshape(Mh + 1, self.model.n, Mh * self.model.m)
        e = pred.delta[1:] - ref
        de = pred.delta[1:] - pred.delta[:-1]
        g = (np.einsum('jn,jnc->c', self._v * e, L[1:])
             + np.einsum('jn,jnc->c', self._w * de, L[1:] - L[:-1])
             + (self.weights.rho * U.reshape(-1) if self._rho is None
                else (self._rho * U).reshape(-1)))
        return self._cost(pred.delta, U, ref), g


class FastObjective:
    """J(u) and ∇J for one sample, scalar code, one TCSC (m = 1); reverse-mode (co-state) gradient.

    Same model as ``DesignModel`` with the TCSC bus phasors eliminated in closed form: with
    F = f fᵀ (rank one, f = [1, -1]) Sherman–Morrison gives the effective internal-node admittance
    Yeff(u) = Y1 - Y2 Yr4(u)⁻¹ Yr3 = Yeff(0) + h(u) a bᵀ, h(u) = ju/(1 + jus), a = Y2 Y4⁻¹ f,
    bᵀ = fᵀ Y4⁻¹ Yr3, s = fᵀ Y4⁻¹ f — the same direct linear solve of (4.21)-(4.22), done once
    per design instead of once per predicted step. Then Pe_i = Σ_j E_i E_j [G_ij cos δ_ij +
    B_ij sin δ_ij] and its exact derivatives need only n sines/cosines per step.

    Call ``set_state(delta_k, delta_km1, reference)`` once per sample, then ``__call__(u)`` returns
    (J, g) as the minimizer expects. Tested equal to ``Criterion`` to round-off.
    """

    def __init__(self, model: DesignModel, weights: Weights, lqr: AbsorbedLQR | None = None) -> None:
        if model.m != 1:
            raise ControllerConfigError('FastObjective supports one TCSC; use Criterion for m > 1')
        if len(weights.v) != model.n:
            raise ControllerConfigError(f'weights cover {len(weights.v)} machines, model has {model.n}')
        F = model.F[0]
        f = np.array([1.0, -1.0]) * np.sqrt(abs(F[0, 0]))
        if not np.allclose(np.outer(f, f) * np.sign(F[0, 0]), F):
            raise ControllerConfigError('FastObjective needs the series-branch incidence F = f fᵀ')
        sgn = float(np.sign(F[0, 0]))
        Y4i = np.linalg.inv(model.Y4_0)
        Y0 = model.Y1 - model.Y2 @ Y4i @ model.Y3
        a = model.Y2 @ Y4i @ f
        b = f @ Y4i @ model.Y3
        self.s = complex(sgn * (f @ Y4i @ f))
        self.sgn = sgn
        P = np.outer(a, b) * sgn
        self.model = model
        n = self.n = model.n
        nG = n + 1
        self.v = [float(x) for x in weights.v]
        self.w = [float(x) for x in weights.w]
        self.rho = weights.rho_scalar()
        self.a1 = [float(x) for x in model.a1]
        self.a2 = [float(x) for x in model.a2]
        self.kap = [float(x) for x in model.kappa]
        self.cc = [float(x) for x in model.c]
        E = model.E
        # rows: controlled machines i = 1..nG-1; columns: all machines j (reference j = 0)
        self.Y0 = [[complex(Y0[i, j]) * E[i] * E[j] for j in range(nG)] for i in range(1, nG)]
        self.P = [[complex(P[i, j]) * E[i] * E[j] for j in range(nG)] for i in range(1, nG)]
        self.has_g = model.transconductances
        # G = 0: Yeff = j(B0 + Im h(u) Pr) with real Pr and real 1 + jus = 1 + uσ
        self.B0 = [[y.imag for y in row] for row in self.Y0]
        self.Pr = [[p.real for p in row] for row in self.P]
        self.G0 = [[y.real for y in row] for row in self.Y0]
        self.Pim = [[p.imag for p in row] for row in self.P]
        self.sigma = float((1j * self.s).real)
        if lqr is not None:
            self.Fa = [float(x) for x in np.asarray(lqr.Fa).reshape(-1)]
            self.Fb = [float(x) for x in np.asarray(lqr.Fb).reshape(-1)]
            self.ys = [float(x) for x in np.asarray(lqr.ys).reshape(-1)]
            sat = lqr.u_min is not None
            self.u_lo = float(np.asarray(lqr.u_min).reshape(-1)[0]) if sat else -math.inf
            self.u_hi = float(np.asarray(lqr.u_max).reshape(-1)[0]) if sat else math.inf
            tot = lqr.total_min is not None
            self.t_lo = float(np.asarray(lqr.total_min).reshape(-1)[0]) if tot else -math.inf
            self.t_hi = float(np.asarray(lqr.total_max).reshape(-1)[0]) if tot else math.inf
        else:
            self.Fa = self.Fb = self.ys = None
            self.u_lo, self.u_hi = -math.inf, math.inf
            self.t_lo, self.t_hi = -math.inf, math.inf
        self.dk: list[float] = [0.0] * n
        self.dkm1: list[float] = [0.0] * n
        self.ref: list[list[float]] = []
        self.evaluations = 0

    def set_state(self, delta_k, delta_km1, reference: np.ndarray) -> None:
        """Measured δ_k, δ_{k-1} and the (M, n) reference for this sample."""
        self.dk = [float(x) for x in delta_k]
        self.dkm1 = [float(x) for x in delta_km1]
        self.ref = [[float(x) for x in row] for row in np.asarray(reference, float)]

    def lqr_command(self, d: list[float], dp: list[float]) -> float:
        """uL = -Fa(Y - Ys) - Fb(Y_prev - Ys) (4.55)."""
        Fa, Fb, ys = self.Fa, self.Fb, self.ys
        return -sum(Fa[i] * (d[i] - ys[i]) + Fb[i] * (dp[i] - ys[i]) for i in range(self.n))

    def __call__(self, u_seq) -> tuple[float, np.ndarray]:
        self.evaluations += 1
        n = self.n
        nG = n + 1
        u_lo, u_hi = self.u_lo, self.u_hi
        t_lo, t_hi = self.t_lo, self.t_hi
        free: list[bool] = []       # the LQR part feeds back the predicted angles
        through: list[bool] = []    # the total command is not clipped (∂u/∂uN = 1)
        Mh = len(self.ref)
        if len(u_seq) != Mh:
            raise ValueError(f'control sequence has {len(u_seq)} entries, horizon is {Mh}')
        a1, a2, kap, cc = self.a1, self.a2, self.kap, self.cc
        v, w, rho = self.v, self.w, self.rho
        has_g = self.has_g
        lqr = self.Fa is not None
        cos, sin = math.cos, math.sin
        rng_n = range(n)
        Fa_, Fb_, ys_ = self.Fa, self.Fb, self.ys
        traj = [self.dkm1, self.dk]          # traj[t+1] = δ_{k+t}
        Phis: list[list[list[float]]] = []
        Psis: list[list[float]] = []
        J = 0.0
        for t in range(Mh):
            d = traj[t + 1]
            dp = traj[t]
            uN = float(u_seq[t])
            if lqr:
                uL = 0.0
                for i in rng_n:
                    uL -= Fa_[i] * (d[i] - ys_[i]) + Fb_[i] * (dp[i] - ys_[i])
                fb = True
                if uL < u_lo or uL > u_hi:
                    uL = u_lo if uL < u_lo else u_hi
                    fb = False
                u = uN + uL
                if u < t_lo or u > t_hi:          # constrained mode: the total saturates
                    u = t_lo if u < t_lo else t_hi
                    free.append(False)
                    through.append(False)
                else:
                    free.append(fb)
                    through.append(True)
            else:
                u = uN
                free.append(True)
                through.append(True)
            J += 0.5 * rho * uN * uN
            C = [1.0] + [cos(x) for x in d]
            S = [0.0] + [sin(x) for x in d]
            nxt = [0.0] * n
            Phi = []
            Psi = [0.0] * n
            ref = self.ref[t]
            if has_g:
                rows = self._rows_complex(u, C, S)
            else:
                den_r = 1.0 + u * self.sigma
                hi = u / den_r
                hpi = 1.0 / (den_r * den_r)
                rows = []
                for i in rng_n:
                    ci, si = C[i + 1], S[i + 1]
                    B0i, Pri = self.B0[i], self.Pr[i]
                    pe = dpe_u = diag = 0.0
                    row = [0.0] * n
                    for j in range(nG):
                        cij = ci * C[j] + si * S[j]
                        sij = si * C[j] - ci * S[j]
                        pr = Pri[j]
                        B = B0i[j] + hi * pr
                        pe += B * sij
                        dpe_u += pr * sij
                        if j != i + 1:
                            dd = B * cij
                            diag += dd
                            if j:
                                row[j - 1] = dd
                    rows.append((pe, hpi * dpe_u, diag, row))
            for i in rng_n:
                pe, dpe_u, diag, row = rows[i]
                ki = kap[i]
                for q in rng_n:
                    row[q] = ki * row[q]          # -∂Pe_i/∂δ_q = +E_iE_q B cos δ_iq (q ≠ i)
                row[i] = a1[i] - ki * diag
                Phi.append(row)
                Psi[i] = -ki * dpe_u
                x = a1[i] * d[i] + a2[i] * dp[i] + cc[i] - ki * pe
                nxt[i] = x
                e = x - ref[i]
                de = x - d[i]
                J += 0.5 * (v[i] * e * e + w[i] * de * de)
            traj.append(nxt)
            Phis.append(Phi)
            Psis.append(Psi)
        # ---- reverse sweep (co-state (4.36)-(4.39)): p[t] = dJ/dδ_{k+t}
        p = [[0.0] * n for _ in range(Mh + 2)]
        grad = np.empty(Mh)
        Fa, Fb = self.Fa, self.Fb
        for t in range(Mh, 0, -1):
            d = traj[t + 1]
            dprev = traj[t]
            ref = self.ref[t - 1]
            pt = p[t]
            if t < Mh:
                dn = traj[t + 2]
                Phi = Phis[t]
                p1 = p[t + 1]
                for i in rng_n:
                    pt[i] += v[i] * (d[i] - ref[i]) + w[i] * (2.0 * d[i] - dprev[i] - dn[i])
                for r in rng_n:                          # += Φ_tᵀ p_{t+1}
                    pr = p1[r]
                    row = Phi[r]
                    for i in rng_n:
                        pt[i] += row[i] * pr
                if t + 2 <= Mh:
                    p2 = p[t + 2]
                    for i in rng_n:
                        pt[i] += a2[i] * p2[i]
            else:
                for i in rng_n:
                    pt[i] += v[i] * (d[i] - ref[i]) + w[i] * (d[i] - dprev[i])
            Psi = Psis[t - 1]
            qt = 0.0                                     # dJ/du_{k+t-1} through the dynamics
            for i in rng_n:
                qt += Psi[i] * pt[i]
            if lqr and free[t - 1]:                      # a saturated LQR part has no δ feedback
                # u_{t-1} = uN - Fa(δ_{t-1} - δs) - Fb(δ_{t-2} - δs); δ_0, δ_{-1} are measured
                if t >= 2:
                    pm1 = p[t - 1]
                    for i in rng_n:
                        pm1[i] -= Fa[i] * qt
                if t >= 3:
                    pm2 = p[t - 2]
                    for i in rng_n:
                        pm2[i] -= Fb[i] * qt
            grad[t - 1] = (qt if through[t - 1] else 0.0) + rho * float(u_seq[t - 1])
        return J, grad

    def _rows_complex(self, u: float, C: list[float], S: list[float]) -> list:
        """Per controlled machine (Pe, ∂Pe/∂u, ∂Pe_i/∂δ_i, [-∂Pe_i/∂δ_q]) with transconductances,
        in real arithmetic: Yeff = (G0 + jB0) + h (Pr + jPi), h = ju/(1 + jus)."""
        n = self.n
        den = 1.0 + 1j * u * self.s
        h = 1j * u / den
        hp = 1j / (den * den)
        hr, hi, hpr, hpi = h.real, h.imag, hp.real, hp.imag
        G0, B0, Pr, Pim = self.G0, self.B0, self.Pr, self.Pim
        rows = []
        for i in range(n):
            ci, si = C[i + 1], S[i + 1]
            G0i, B0i, Pri, Pii = G0[i], B0[i], Pr[i], Pim[i]
            # with c = cos δij, s = sin δij: Pe = Σ t0 + hr Σ t1 + hi Σ t2 and
            # ∂Pe_i/∂δ_j (j ≠ i) = -(t0' - hr t2 + hi t1), t0 = G0c + B0s, t0' = B0c - G0s,
            # t1 = Pr c + Pim s, t2 = Pr s - Pim c
            s0 = s1 = s2 = diag = 0.0
            row = [0.0] * n
            ii = i + 1
            for j in range(n + 1):
                Cj, Sj = C[j], S[j]
                c = ci * Cj + si * Sj
                sn = si * Cj - ci * Sj
                g0, b0, pr, pim = G0i[j], B0i[j], Pri[j], Pii[j]
                t1 = pr * c + pim * sn
                t2 = pr * sn - pim * c
                s0 += g0 * c + b0 * sn
                s1 += t1
                s2 += t2
                if j != ii:
                    dd = b0 * c - g0 * sn - hr * t2 + hi * t1
                    diag += dd
                    if j:
                        row[j - 1] = dd
            rows.append((s0 + hr * s1 + hi * s2, hpr * s1 + hpi * s2, diag, row))
        return rows


class FastObjectiveM:
    """J(u) and ∇J for one sample with m TCSCs (any m, any number of machines): reverse mode
    (the co-state recursion (4.36)-(4.39), as ``FastObjective``) in a compiled kernel, the TCSC
    bus phasors eliminated in closed form (Woodbury, ``tcsc_sim.grid.woodbury``).

    Same model as ``DesignModel``: Yr4(u) = Yr4(0) + A diag(ju) Aᵀ, so the effective
    internal-node admittance is Yeff(u) = Y1 - Y2 Yr4(u)⁻¹ Yr3 = Y0 + P S(u) Q with
    S(u) = T(u) diag(ju), T(u) = (I + diag(ju) C)⁻¹, P = Y2 Yr4(0)⁻¹ A, Q = Aᵀ Yr4(0)⁻¹ Yr3,
    C = Aᵀ Yr4(0)⁻¹ A — exact (the direct solve of (4.21)-(4.22)), one m × m inverse per predicted
    step. With z = E e^{jδ} (reference first), w = conj(z) of the controlled machines and the rows
    scaled by κ (Yk = κ Yeff), κPe = Re(w ⊙ Yk z), and every derivative the gradient needs is a
    vector–matrix product — no n × n Jacobian is formed:
        λᵀ ∂(κPe)/∂δ = λ ⊙ Im(w ⊙ Yk z) - Im(z ⊙ (ℓᵀ Yk)),   ℓ = λ ⊙ w,
        λᵀ ∂(κPe)/∂u = -Im(β ⊙ (ℓᵀ κP T)),   β = (Q - C S Q) z   (∂Yeff/∂u_l = j (PT)_l ((I - CS)Q)_l).
    The absorbed LQR and every saturation are as ``DesignModel.sensitivities``
    (``AbsorbedLQR.command``): a saturated LQR element does not feed back the predicted angles,
    a clipped total has no sensitivity to uN. Per-TCSC ρ (``Weights.rho`` a tuple) supported.
    Call ``set_state`` once per sample, then ``__call__(u)`` -> (J, ∇J) or ``value(u)`` -> J.
    Tested equal to ``Criterion`` to round-off and to central differences
    (test_real_grid_control.py).
    """

    def __init__(self, model: DesignModel, weights: Weights, lqr: AbsorbedLQR | None = None) -> None:
        if len(weights.v) != model.n:
            raise ControllerConfigError(f'weights cover {len(weights.v)} machines, model has {model.n}')
        A = incidence_columns(model.F)
        if A is None:
            raise ControllerConfigError('FastObjectiveM needs rank-one TCSC incidences F_l = a aᵀ')
        Y4i = np.linalg.inv(model.Y4_0)
        Y0 = model.Y1 - model.Y2 @ Y4i @ model.Y3
        P = model.Y2 @ Y4i @ A
        self.Q = A.T @ Y4i @ model.Y3
        self.C = A.T @ Y4i @ A
        self.model = model
        self.n, self.m = model.n, model.m
        kap = np.asarray(model.kappa, float)[:, None]
        self.Y0k = kap * Y0[1:]                    # κ-scaled rows of the controlled machines
        self.P1k = kap * P[1:]
        # the columns of the controlled machines (the reverse sweep needs only those)
        self._Qc = np.ascontiguousarray(self.Q[:, 1:])
        # stacked for one product each: [κY0; Q] z, [κP; C] r, ℓᵀ [κP, κY0 (controlled columns)]
        self._YQ = np.vstack([self.Y0k, self.Q])
        self._PC = np.vstack([self.P1k, self.C])
        self._PY = np.hstack([self.P1k, self.Y0k[:, 1:]])
        self.E = np.asarray(model.E, float)
        self.v = np.asarray(weights.v, float)
        self.w = np.asarray(weights.w, float)
        self.rho = weights.rho_vector(model.m)
        self.a1, self.a2 = np.asarray(model.a1), np.asarray(model.a2)
        self.cc = np.asarray(model.c)
        self.lqr = lqr
        n, m = self.n, self.m
        inf = np.full(m, np.inf)
        self._lim = (-inf, inf)
        self._tot = (-inf, inf)
        if lqr is not None:
            # u_L = -[Fa Fb] [δ_t - δs; δ_{t-1} - δs], and its transpose for the reverse sweep
            self._F = -np.hstack([np.asarray(lqr.Fa, float), np.asarray(lqr.Fb, float)])
            self._ys = np.asarray(lqr.ys, float).reshape(-1)
            if lqr.u_min is not None:
                self._lim = (np.asarray(lqr.u_min, float).reshape(-1), np.asarray(lqr.u_max, float).reshape(-1))
            if lqr.total_min is not None:
                self._tot = (np.asarray(lqr.total_min, float).reshape(-1),
                             np.asarray(lqr.total_max, float).reshape(-1))
        else:
            self._F = np.zeros((m, 2 * n))
            self._ys = np.zeros(n)
        self._FT = np.ascontiguousarray(self._F.T)
        kernel = _kernel()
        self._forward_kernel, self._gradient_kernel = kernel.forward, kernel.gradient
        self._cdfp_kernel = kernel.cdfp
        # the arguments of every evaluation after (U, δ_{k-1}, δ_k, Yr) and before the work arrays
        self._model_args = (self.E, self.a1, self.a2, self.cc, self.v, self.w, self.rho,
                            self._YQ, self._PC, np.ascontiguousarray(self.C), lqr is not None,
                            self._F, self._ys, *self._lim, *self._tot)
        self._gradient_args = (self.rho, self.a1, self.a2, self._PY, self._Qc, lqr is not None,
                               self._FT)
        self.scale: np.ndarray | None = None
        self._scale_h: np.ndarray | None = None
        self.evaluations = 0
        self.dk = np.zeros(self.n)
        self.dkm1 = np.zeros(self.n)
        self.ref = np.zeros((1, self.n))
        self._work: tuple | None = None
        self._last: tuple | None = None
        self(np.zeros(m))           # compile (or load) the kernels now, not at the first sample
        self.minimize(np.zeros(m), max_iter=1)
        self.evaluations = 0

    def set_scale(self, scale: np.ndarray | None) -> None:
        """Work on x = u / scale (scale: one entry per TCSC): J(x ⊙ scale), scale ⊙ ∇J."""
        self.scale = None if scale is None else np.asarray(scale, float).reshape(self.m)
        self._scale_h = None
        self._last = None

    def set_state(self, delta_k, delta_km1, reference: np.ndarray) -> None:
        """Measured δ_k, δ_{k-1} and the (M, n) reference for this sample."""
        self.dk = np.array(delta_k, float).reshape(-1)
        self.dkm1 = np.array(delta_km1, float).reshape(-1)
        self.ref = np.array(reference, float)
        self._last = None

    def value(self, u_seq) -> float:
        """J(u) alone (the forward pass, kept: a following ``__call__`` at the same u only adds
        the reverse sweep) — for line-search trials, most of which are rejected."""
        return self._forward(u_seq)[0]

    def __call__(self, u_seq) -> tuple[float, np.ndarray]:
        self.evaluations += 1
        J, U = self._forward(u_seq)
        g = np.empty(U.size)
        self._gradient_kernel(U, *self._gradient_args, *self._work[1:], g)
        if self._scale_h is not None:
            g *= self._scale_h
        return J, g

    def minimize(self, x0, *, max_iter: int = 10, tol: float = 1e-8, mu: float = 1e-4,
                 omega: float = 0.1, max_backtracks: int = 30, H0=None) -> MinimizeResult:
        """``minimize_cdfp(self, x0, ...)`` without bounds, in one compiled call
        (``objective_kernel.cdfp``: the same iteration; tested to give the same iterates to
        round-off). At the state of the last ``set_state``; raises as ``minimize_cdfp`` and, at a
        series resonance, DesignModelError as ``__call__``."""
        x = np.array(x0, dtype=float).reshape(-1)
        N = x.size
        Mh = N // self.m
        if N == 0 or Mh * self.m != N or Mh != self.ref.shape[0]:
            raise ValueError(f'control sequence has {N} entries, expected '
                             f'{self.ref.shape[0]} steps of {self.m}')
        if not np.isfinite(x).all():
            raise MinimizerError('u0 must be finite')
        tol, mu, omega = check_options(max_iter, max_backtracks, tol, mu, omega)
        fresh = H0 is None
        H = np.empty((N, N)) if fresh else initial_inverse_hessian(H0, N)
        sh = np.ones(N) if self.scale is None else np.tile(self.scale, Mh)
        g = np.empty(N)
        self._last = None            # the kernel overwrites the work arrays
        wk = self._workspace(Mh)
        f, iterations, evaluations, gradients, restarts, code = self._cdfp_kernel(
            x, H, fresh, sh, Mh, self.m, int(max_iter), tol, mu, omega, int(max_backtracks),
            (self.dkm1, self.dk, self.ref, *self._model_args, *wk),
            (*self._gradient_args, *wk[1:]), g)
        self.evaluations += gradients
        if code == -2:
            raise DesignModelError('I + diag(ju) C singular at a predicted command')
        if code == -1:
            raise MinimizerError('fun is not finite at the (projected) starting point')
        status = _kernel().CDFP_STATUS[code]
        none = np.zeros(N, bool)
        return MinimizeResult(u=x, f=f, grad=g, iterations=iterations, evaluations=evaluations,
                              converged=status in ('converged', 'precision_limit'),
                              restarts=restarts, active_lower=none, active_upper=none.copy(),
                              releases=0, status=status, H=H)

    def _workspace(self, Mh: int) -> tuple:
        """Work arrays of one horizon: X, Z, WY, TS, BETA, FB, TH, HAS_TS, LAM (the kernel's)."""
        wk = self._work
        if wk is None or wk[0].shape[0] != Mh + 2:
            n, m = self.n, self.m
            cz = np.complex128
            wk = (np.zeros((Mh + 2, n)), np.zeros((Mh, n), cz), np.zeros((Mh, n), cz),
                  np.zeros((Mh, m, 2 * m), cz), np.zeros((Mh, m), cz), np.zeros((Mh, m), bool),
                  np.zeros((Mh, m), bool), np.zeros(Mh, bool), np.zeros((Mh + 1, n)))
            self._work = wk
        return wk

    def _forward(self, u_seq) -> tuple[float, np.ndarray]:
        """(J, U) with the work arrays holding this U's forward pass (kept for the last U)."""
        x = np.array(u_seq, float).reshape(-1)
        key = x.tobytes()
        last = self._last
        if last is not None and last[0] == key and last[1] is self.ref:
            return last[2]
        Mh = x.size // self.m
        if Mh * self.m != x.size or Mh != self.ref.shape[0]:
            raise ValueError(f'control sequence has {x.size} entries, expected '
                             f'{self.ref.shape[0]} steps of {self.m}')
        if self.scale is not None:
            sh = self._scale_h
            if sh is None or sh.size != x.size:
                sh = self._scale_h = np.tile(self.scale, Mh)
            x = x * sh
        U = x.reshape(Mh, self.m)
        J, ok = self._forward_kernel(U, self.dkm1, self.dk, self.ref, *self._model_args,
                                     *self._workspace(Mh))
        if not ok:
            self._last = None
            raise DesignModelError('I + diag(ju) C singular at a predicted command')
        out = (J, U)
        self._last = (key, self.ref, out)
        return out


def _kernel():
    """The compiled passes (imported on first use: numba's import and the cache load cost about
    half a second, which only the m-TCSC objective needs)."""
    from tcsc_control.multimachine import objective_kernel
    return objective_kernel
