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


# -- the unbounded complementary DFP over the compiled objective ---------------------------------
#: status codes of ``cdfp`` (``minimize_cdfp``'s statuses; negative: no minimization)
CDFP_STATUS = {0: 'max_iter', 1: 'converged', 2: 'precision_limit', 3: 'line_search_failed',
               -1: 'not finite at the start', -2: 'singular'}


@compiled
def _dot(a, b):
    acc = 0.0
    for i in range(a.size):
        acc += a[i] * b[i]
    return acc


@compiled
def _hv(H, x, out):
    """out = H x."""
    n = x.size
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += H[i, j] * x[j]
        out[i] = acc


@compiled
def _identity(H):
    """H = I in place (the start and every restart of the inverse-Hessian estimate)."""
    H[:, :] = 0.0
    for i in range(H.shape[0]):
        H[i, i] = 1.0


@compiled
def _value(x, sh, Mh, m, fargs):
    """J at x (the forward pass, leaving its work arrays for ``_gradient``); ok False when singular."""
    U = (x * sh).reshape(Mh, m)
    J, ok = forward(U, *fargs)
    return J, ok, U


@compiled
def _gradient(U, sh, gargs, g):
    """∇J at the U of the last ``_value`` into g (the scaled variables); False if not finite."""
    gradient(U, *gargs, g)
    finite = True
    for i in range(g.size):
        g[i] *= sh[i]
        if not np.isfinite(g[i]):
            finite = False
    return finite


@compiled
def cdfp(x, H, fresh, sh, Mh, m, max_iter, tol, mu, omega, max_backtracks, fargs, gargs, g):
    """``minimize_cdfp`` without bounds on J(x ⊙ sh) (FastObjectiveM's scaled objective), in one
    compiled call: the same iteration — d = -Hg, restart with H = I when dᵀg ≥ 0, the line search
    (4.62) on λ = 1, ω, ω², … with J alone first and ∇J only where it accepts, the Shanno–Phua
    scaling of the first update from the identity, the update (4.61), the same stopping rules.
    ``x`` (start, then solution), ``H`` (start unless ``fresh``, then the final estimate) and ``g``
    (final gradient) are written in place. Returns (f, iterations, evaluations, gradients,
    restarts, status) with status a key of ``CDFP_STATUS``."""
    N = x.size
    J, ok, U = _value(x, sh, Mh, m, fargs)
    if not ok:
        return 0.0, 0, 1, 0, 0, -2
    if not (np.isfinite(J) and _gradient(U, sh, gargs, g)):
        return 0.0, 0, 1, 1, 0, -1
    f = J
    evaluations = 1
    gradients = 1
    iterations = 0
    restarts = 0
    status = 0
    d = np.empty(N)
    sigma = np.empty(N)
    x_new = np.empty(N)
    g_new = np.empty(N)
    gamma = np.empty(N)
    hg = np.empty(N)
    v = np.empty(N)
    w = np.empty(N)
    if fresh:
        _identity(H)
    while iterations < max_iter:
        _hv(H, g, d)
        dnorm = 0.0
        for i in range(N):
            d[i] = -d[i]
            dnorm = max(dnorm, abs(d[i]))
        if dnorm <= tol:
            status = 1
            break
        gd = _dot(g, d)
        if gd >= 0.0:
            if fresh:
                status = 1
                break
            _identity(H)
            fresh = True
            restarts += 1
            continue
        lam = 1.0
        accepted = False
        f_new = 0.0
        for _ in range(max_backtracks):
            for i in range(N):
                sigma[i] = d[i] * lam
                x_new[i] = x[i] + sigma[i]
            gs = _dot(g, sigma)
            if gs < 0.0:
                evaluations += 1
                fv, ok, U = _value(x_new, sh, Mh, m, fargs)
                if not ok:
                    return f, iterations, evaluations, gradients, restarts, -2
                if np.isfinite(fv) and (fv - f) / gs >= mu:
                    gradients += 1
                    if _gradient(U, sh, gargs, g_new):
                        accepted = True
                        f_new = fv
                        break
            lam *= omega
        if not accepted:
            if not fresh:
                _identity(H)
                fresh = True
                restarts += 1
                continue
            status = 2 if -gd <= 1e-12 * max(1.0, abs(f)) else 3
            break
        for i in range(N):
            gamma[i] = g_new[i] - g[i]
            x[i] = x_new[i]
            g[i] = g_new[i]
        f = f_new
        iterations += 1
        gam_sig = _dot(gamma, sigma)
        if gam_sig > 1e-300:
            gg = _dot(gamma, gamma)
            if fresh:
                if gg > 0.0:
                    H *= gam_sig / gg
                fresh = False
            _hv(H, gamma, hg)
            ghg = _dot(gamma, hg)
            c = (1.0 + ghg / gam_sig) / gam_sig
            for i in range(N):
                v[i] = hg[i] / gam_sig
            for i in range(N):
                w[i] = sigma[i] * c - v[i]
            for i in range(N):       # H += σ wᵀ - v σᵀ, element by element as minimize_cdfp
                for j in range(N):
                    H[i, j] = (H[i, j] + sigma[i] * w[j]) - v[i] * sigma[j]
        smax = 0.0
        for i in range(N):
            smax = max(smax, abs(sigma[i]))
        if smax <= tol:
            status = 1
            break
    if status == 0:
        _hv(H, g, d)
        dnorm = 0.0
        for i in range(N):
            dnorm = max(dnorm, abs(d[i]))
        if dnorm <= tol:
            status = 1
    return f, iterations, evaluations, gradients, restarts, status
