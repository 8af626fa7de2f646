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

