"""The TCSC network as a low-rank update of its u = 0 network (Woodbury), Sec. 2.5.

A TCSC l adds j u_l to one series branch, F_l = a_l a_lᵀ (a_l has entries ±1 on the branch's two
TCSC buses, or one entry for a grounded end), so with A = [a_1 … a_m]
    Yr4(u) = Yr4(0) + A diag(ju) Aᵀ,
and the reduced admittance Yr1 - Yr2 Yr4(u)⁻¹ Yr3 = Y0 + P S(u) Q with
    S(u) = T(u) diag(ju),  T(u) = (I + diag(ju) C)⁻¹,  C = Aᵀ Yr4(0)⁻¹ A
(exact for every u; an m × m inverse per command). The plant (``plants.classical_multimachine``)
and the Chapter 4 objective (``tcsc_control.multimachine.criterion``) both build on these two
functions.
"""
from __future__ import annotations

import numpy as np


def incidence_columns(F: np.ndarray) -> np.ndarray | None:
    """A (nT × m) with F_l = a_l a_lᵀ for every TCSC l, or None when some F_l is not of that form."""
    F = np.asarray(F, float)
    m, nT, _ = F.shape
    A = np.zeros((nT, m))
    for k in range(m):
        nz = np.nonzero(np.diag(F[k]))[0]
        if nz.size:
            A[nz[0], k] = 1.0
            if nz.size > 1:
                A[nz[1], k] = F[k][nz[0], nz[1]]
    if not np.array_equal(np.einsum('il,jl->lij', A, A), F):
        return None
    return A


def small_inverse(a: list[list[complex]]) -> list[list[complex]] | None:
    """The inverse of a small complex matrix, e.g. T = (I + diag(ju) C)⁻¹: for m ≤ 3 by its
    adjugate in Python complex scalars (a LAPACK call costs more than this arithmetic), numpy
    beyond; None when it is singular (a TCSC command at a series resonance of the network)."""
    m = len(a)
    if m == 1:
        det = a[0][0]
        adj = [[1.0 + 0j]]
    elif m == 2:
        (p, q), (r, t) = a
        det = p * t - q * r
        adj = [[t, -q], [-r, p]]
    elif m == 3:
        (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = a
        k00, k01, k02 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
        det = a0 * k00 + a1 * k01 + a2 * k02
        adj = [[k00, a2 * c1 - a1 * c2, a1 * b2 - a2 * b1],
               [k01, a0 * c2 - a2 * c0, a2 * b0 - a0 * b2],
               [k02, a1 * c0 - a0 * c1, a0 * b1 - a1 * b0]]
    else:
        try:
            return np.linalg.inv(np.array(a, dtype=complex)).tolist()
        except np.linalg.LinAlgError:
            return None
    if det == 0:
        return None
    inv = 1.0 / det
    return [[x * inv for x in row] for row in adj]


def capacitance_matrix(ju: list[complex], C: list[list[complex]]) -> list[list[complex]]:
    """I + diag(ju) C (nested lists)."""
    m = len(ju)
    return [[(1.0 if i == j else 0.0) + ju[i] * C[i][j] for j in range(m)] for i in range(m)]



def woodbury_factors(u: list[float], C: list[list[complex]]) -> np.ndarray | None:
    """[T | S] (m × 2m): T = (I + diag(ju) C)⁻¹ and S = T diag(ju) at the command u (p.u.), or
    None at a series resonance. m ≤ 3 unrolled in Python complex scalars (the arithmetic of
    ``small_inverse``, without building lists), numpy beyond."""
    m = len(u)
    if m == 3:
        j0, j1, j2 = 1j * u[0], 1j * u[1], 1j * u[2]
        (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = C
        a0, a1, a2 = 1.0 + j0 * c00, j0 * c01, j0 * c02
        b0, b1, b2 = j1 * c10, 1.0 + j1 * c11, j1 * c12
        e0, e1, e2 = j2 * c20, j2 * c21, 1.0 + j2 * c22
        k00, k01, k02 = b1 * e2 - b2 * e1, b2 * e0 - b0 * e2, b0 * e1 - b1 * e0
        det = a0 * k00 + a1 * k01 + a2 * k02
        if det == 0:
            return None
        r = 1.0 / det
        t00, t01, t02 = k00 * r, (a2 * e1 - a1 * e2) * r, (a1 * b2 - a2 * b1) * r
        t10, t11, t12 = k01 * r, (a0 * e2 - a2 * e0) * r, (a2 * b0 - a0 * b2) * r
        t20, t21, t22 = k02 * r, (a1 * e0 - a0 * e1) * r, (a0 * b1 - a1 * b0) * r
        return np.array([t00, t01, t02, t00 * j0, t01 * j1, t02 * j2,
                         t10, t11, t12, t10 * j0, t11 * j1, t12 * j2,
                         t20, t21, t22, t20 * j0, t21 * j1, t22 * j2]).reshape(3, 6)
    if m == 2:
        j0, j1 = 1j * u[0], 1j * u[1]
        (c00, c01), (c10, c11) = C
        p, q, s, t = 1.0 + j0 * c00, j0 * c01, j1 * c10, 1.0 + j1 * c11
        det = p * t - q * s
        if det == 0:
            return None
        r = 1.0 / det
        t00, t01, t10, t11 = t * r, -q * r, -s * r, p * r
        return np.array([t00, t01, t00 * j0, t01 * j1,
                         t10, t11, t10 * j0, t11 * j1]).reshape(2, 4)
    ju = [1j * x for x in u]
    T = small_inverse(capacitance_matrix(ju, C))
    if T is None:
        return None
    return np.array([row + [x * y for x, y in zip(row, ju)] for row in T])
