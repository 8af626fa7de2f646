"""The TCSC low-rank network helpers (tcsc_sim.grid.woodbury) shared by the plant and the objective."""
from __future__ import annotations

import numpy as np
import pytest

from tcsc_sim.grid.woodbury import capacitance_matrix, incidence_columns, small_inverse


@pytest.mark.parametrize('m', [1, 2, 3, 4])
def test_small_inverse_equals_lapack(m):
    rng = np.random.default_rng(m)
    for _ in range(5):
        a = rng.normal(size=(m, m)) + 1j * rng.normal(size=(m, m)) + 3 * np.eye(m)
        got = np.array(small_inverse(a.tolist()))
        assert np.allclose(got, np.linalg.inv(a), rtol=0, atol=1e-14 * np.abs(np.linalg.inv(a)).max())


@pytest.mark.parametrize('m', [1, 2, 3, 4])
def test_small_inverse_of_a_singular_matrix_is_none(m):
    a = np.ones((m, m), dtype=complex)
    if m == 1:
        a[0, 0] = 0
    assert small_inverse(a.tolist()) is None


def test_capacitance_matrix_is_identity_plus_diag_ju_c():
    C = np.array([[1 + 2j, 3j], [0.5, -1j]])
    ju = [0.3j, -0.7j]
    assert np.array_equal(np.array(capacitance_matrix(ju, C.tolist())),
                          np.eye(2) + np.array(ju)[:, None] * C)


def test_incidence_columns():
    # TCSC 1 between TCSC buses 0 and 1, TCSC 2 from bus 2 to ground, TCSC 3 between 1 and 2
    F = np.zeros((3, 3, 3))
    F[0][np.ix_([0, 1], [0, 1])] = [[1, -1], [-1, 1]]
    F[1][2, 2] = 1
    F[2][np.ix_([1, 2], [1, 2])] = [[1, -1], [-1, 1]]
    A = incidence_columns(F)
    assert np.array_equal(np.einsum('il,jl->lij', A, A), F)
    bad = F.copy()
    bad[0][0, 1] = bad[0][1, 0] = 0.5                # not of the form a aᵀ
    assert incidence_columns(bad) is None


@pytest.mark.parametrize('m', [1, 2, 3, 4])
def test_woodbury_factors(m):
    from tcsc_sim.grid.woodbury import woodbury_factors
    rng = np.random.default_rng(10 + m)
    C = 0.1 * (rng.normal(size=(m, m)) + 1j * rng.normal(size=(m, m)))
    u = rng.uniform(-30.0, 50.0, size=m).tolist()
    TS = woodbury_factors(u, C.tolist())
    ju = 1j * np.array(u)
    T = np.linalg.inv(np.eye(m) + ju[:, None] * C)
    assert TS.shape == (m, 2 * m)
    assert np.allclose(TS[:, :m], T, rtol=0, atol=1e-13 * np.abs(T).max())
    assert np.allclose(TS[:, m:], T * ju, rtol=0, atol=1e-13 * np.abs(T * ju).max())
    # at a series resonance: None (C = -I/(j u) makes I + diag(ju) C zero)
    assert woodbury_factors([1.0] * m, (-np.eye(m) / 1j).tolist()) is None
