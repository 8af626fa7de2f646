"""Compiled forward and reverse passes of ``FastObjectiveM`` (the criterion (4.19) and its
co-state gradient (4.36)-(4.39) for m TCSCs): one call each per evaluation instead of some
twenty numpy calls per predicted step, which is where the time went on ieee39-sized problems.

The arithmetic is the one ``FastObjectiveM`` documents (Woodbury elimination of the TCSC buses,
``tcsc_sim.grid.woodbury``; the absorbed LQR with its saturations as ``AbsorbedLQR.command``).
Compiled by numba without fast-math (``tcsc_sim.compiled``: IEEE operations in source order, so the
result does not depend on the CPU's vector extensions).
"""
from __future__ import annotations

import numpy as np
from tcsc_sim.compiled import compiled


@compiled
def _factors(u, C, out):
    """[T | S] of ``woodbury.woodbury_factors`` at u into out (m × 2m); False when singular.
    m ≤ 3 by the adjugate (the same products as woodbury_factors), larger m by Gauss–Jordan."""
    m = u.size
    A = np.empty((m, m), np.complex128)
    for i in range(m):
        for j in range(m):
            A[i, j] = 1j * u[i] * C[i, j]
        A[i, i] += 1.0
    if m == 1:
        if A[0, 0] == 0:
            return False
        out[0, 0] = 1.0 / A[0, 0]
    elif m == 2:
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        if det == 0:
            return False
        r = 1.0 / det
        out[0, 0], out[0, 1] = A[1, 1] * r, -A[0, 1] * r
        out[1, 0], out[1, 1] = -A[1, 0] * r, A[0, 0] * r
    elif m == 3:
        a0, a1, a2 = A[0, 0], A[0, 1], A[0, 2]
        b0, b1, b2 = A[1, 0], A[1, 1], A[1, 2]
        e0, e1, e2 = A[2, 0], A[2, 1], A[2, 2]
        k00, k01, k02 = b1 * e2 - b2 * e1, b2 * e0 - b0 * e2, b0 * e1 - b1 * e0
        det = a0 * k00 + a1 * k01 + a2 * k02
        if det == 0:
            return False
        r = 1.0 / det
        out[0, 0], out[0, 1], out[0, 2] = k00 * r, (a2 * e1 - a1 * e2) * r, (a1 * b2 - a2 * b1) * r
        out[1, 0], out[1, 1], out[1, 2] = k01 * r, (a0 * e2 - a2 * e0) * r, (a2 * b0 - a0 * b2) * r
        out[2, 0], out[2, 1], out[2, 2] = k02 * r, (a1 * e0 - a0 * e1) * r, (a0 * b1 - a1 * b0) * r
    else:
        Tm = np.eye(m).astype(np.complex128)
        for c in range(m):
            p = c
            for r_ in range(c + 1, m):
                if abs(A[r_, c]) > abs(A[p, c]):
                    p = r_
            if A[p, c] == 0:
                return False
            for k in range(m):
                A[c, k], A[p, k] = A[p, k], A[c, k]
                Tm[c, k], Tm[p, k] = Tm[p, k], Tm[c, k]
            piv = 1.0 / A[c, c]
            for k in range(m):
                A[c, k] *= piv
                Tm[c, k] *= piv
            for r_ in range(m):
                if r_ != c and A[r_, c] != 0:
                    f = A[r_, c]
                    for k in range(m):
                        A[r_, k] -= f * A[c, k]
                        Tm[r_, k] -= f * Tm[c, k]
        for i in range(m):
            for j in range(m):
                out[i, j] = Tm[i, j]
    for i in range(m):
        for j in range(m):
            out[i, m + j] = out[i, j] * (1j * u[j])
    return True


@compiled
def forward(U, dkm1, dk, ref, E, a1, a2, cc, v, w, rho, YQ, PC, C,
            lqr, F, ys, lim_lo, lim_hi, tot_lo, tot_hi,
            X, Z, WY, TS, BETA, FB, TH, HAS_TS, LAM):
    """J(U) and, in the work arrays, what the reverse sweep needs: X[t + 1] = δ_{k+t}, Z[t] = z
    of the controlled machines, WY[t] = w ⊙ κYeff z, TS[t] = [T | S], BETA[t] = β, FB/TH the
    feedback/through flags, HAS_TS[t] (u ≠ 0), LAM[s] = the direct dJ/dδ_{k+s}. Returns
    (J, ok); ok is False at a series resonance (I + diag(ju) C singular)."""
    Mh, m = U.shape
    n = dk.size
    nG = n + 1
    X[0] = dkm1
    X[1] = dk
    u = np.empty(m)
    z = np.empty(nG, np.complex128)
    yq = np.empty(n + m, np.complex128)
    sq = np.empty(m, np.complex128)
    dx = np.empty(2 * n)
    for t in range(Mh):
        # the total command (4.55)-(4.56): u = uN + sat(uL), the total clipped to its range
        if lqr:
            for i in range(n):
                dx[i] = X[t + 1, i] - ys[i]
                dx[n + i] = X[t, i] - ys[i]
            for l in range(m):
                x = 0.0
                for k in range(2 * n):
                    x += F[l, k] * dx[k]
                xc = x
                if x < lim_lo[l]:
                    xc = lim_lo[l]
                elif x > lim_hi[l]:
                    xc = lim_hi[l]
                tt = U[t, l] + xc
                tc = tt
                if tt < tot_lo[l]:
                    tc = tot_lo[l]
                elif tt > tot_hi[l]:
                    tc = tot_hi[l]
                u[l] = tc
                TH[t, l] = tc == tt
                FB[t, l] = (xc == x) and (tc == tt)
        else:
            for l in range(m):
                u[l] = U[t, l]
                TH[t, l] = True
                FB[t, l] = False
        z[0] = E[0]
        for i in range(n):
            z[i + 1] = E[i + 1] * np.exp(1j * X[t + 1, i])
            Z[t, i] = z[i + 1]
        for r in range(n + m):
            acc = 0j
            for j in range(nG):
                acc += YQ[r, j] * z[j]
            yq[r] = acc
        nonzero = False
        for l in range(m):
            if u[l] != 0.0:
                nonzero = True
        HAS_TS[t] = nonzero
        if nonzero:
            if not _factors(u, C, TS[t]):
                return 0.0, False
            for l in range(m):
                acc = 0j
                for k in range(m):
                    acc += TS[t, l, m + k] * yq[n + k]
                sq[l] = acc
            for r in range(n + m):
                acc = 0j
                for k in range(m):
                    acc += PC[r, k] * sq[k]
                if r < n:
                    yq[r] += acc
                else:
                    BETA[t, r - n] = yq[r] - acc
        else:
            for l in range(m):
                BETA[t, l] = yq[n + l]
        for i in range(n):
            wy = np.conj(Z[t, i]) * yq[i]
            WY[t, i] = wy
            X[t + 2, i] = a1[i] * X[t + 1, i] + a2[i] * X[t, i] + cc[i] - wy.real
    J = 0.0
    for s in range(1, Mh + 1):
        for i in range(n):
            e = X[s + 1, i] - ref[s - 1, i]
            de = X[s + 1, i] - X[s, i]
            J += v[i] * e * e + w[i] * de * de
            LAM[s, i] = v[i] * e + w[i] * de
            if s < Mh:
                LAM[s, i] -= w[i] * (X[s + 2, i] - X[s + 1, i])
    for l in range(m):
        acc = 0.0
        for t in range(Mh):
            acc += U[t, l] * U[t, l]
        J += rho[l] * acc
    return 0.5 * J, True


@compiled
def gradient(U, rho, a1, a2, PY, Qc, lqr, FT, Z, WY, TS, BETA, FB, TH, HAS_TS, LAM_direct, g):
    """∇J into g (Mh·m) by the reverse sweep over ``forward``'s work arrays."""
    Mh, m = U.shape
    n = a1.size
    lam = LAM_direct.copy()
    for t in range(Mh):
        for l in range(m):
            g[t * m + l] = rho[l] * U[t, l]
    ay = np.empty(m + n, np.complex128)
    ats = np.empty(2 * m, np.complex128)
    yl = np.empty(n, np.complex128)
    gu = np.empty(m)
    back = np.empty(2 * n)
    for t in range(Mh - 1, -1, -1):
        for k in range(m + n):
            acc = 0j
            for i in range(n):
                acc += lam[t + 1, i] * np.conj(Z[t, i]) * PY[i, k]
            ay[k] = acc
        if HAS_TS[t]:
            for k in range(2 * m):
                acc = 0j
                for l in range(m):
                    acc += ay[l] * TS[t, l, k]
                ats[k] = acc
            for i in range(n):
                acc = ay[m + i]
                for l in range(m):
                    acc += ats[m + l] * Qc[l, i]
                yl[i] = acc
            for l in range(m):
                gu[l] = (BETA[t, l] * ats[l]).imag
        else:
            for i in range(n):
                yl[i] = ay[m + i]
            for l in range(m):
                gu[l] = (BETA[t, l] * ay[l]).imag
        for l in range(m):
            if TH[t, l]:
                g[t * m + l] += gu[l]
        if t == 0:
            continue
        anyfb = False
        if lqr:
            for l in range(m):
                if FB[t, l]:
                    anyfb = True
        if anyfb:
            for k in range(2 * n):
                acc = 0.0
                for l in range(m):
                    if FB[t, l]:
                        acc += FT[k, l] * gu[l]
                back[k] = acc
        for i in range(n):
            lt = lam[t + 1, i]
            dlt = lt * (a1[i] - WY[t, i].imag) + (Z[t, i] * yl[i]).imag
            if anyfb:
                dlt += back[i]
                if t >= 2:
                    lam[t - 1, i] += a2[i] * lt + back[n + i]
            elif t >= 2:
                lam[t - 1, i] += a2[i] * lt
            lam[t, i] += dlt
