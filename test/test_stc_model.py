"""Bilinear ARX model (5.2)-(5.5), horizon predictions and derivatives (5.58)-(5.63), state space (5.47)."""
import numpy as np
import pytest

from tcsc_control.interface import ControllerConfigError
from tcsc_control.stc import bilinear_model as bm

THETA2 = [1.6, -0.72, 0.4, 0.15, 0.3, -0.1]


def test_regressor_layout_and_prediction():
    phi = bm.regressor([2.0, 3.0], [0.5, -1.0])
    assert phi == [2.0, 3.0, 0.5, -1.0, 1.0, -3.0]
    # y_k = a1 y1 + a2 y2 + b1 u1 + b2 u2 + c1 y1 u1 + c2 y2 u2
    expect = 1.6 * 2 - 0.72 * 3 + 0.4 * 0.5 + 0.15 * -1 + 0.3 * 1.0 - 0.1 * -3.0
    assert bm.predict_one(THETA2, phi) == pytest.approx(expect, abs=1e-14)


def test_param_index_and_names():
    assert bm.param_index('b1', 2) == 2 and bm.param_index('c1', 2) == 4 and bm.param_index('a4', 4) == 3
    assert bm.param_names(2) == ['a1', 'a2', 'b1', 'b2', 'c1', 'c2']
    with pytest.raises(ControllerConfigError):
        bm.param_index('b3', 2)
    with pytest.raises(ControllerConfigError):
        bm.split_theta([1.0, 2.0], 2)


@pytest.mark.parametrize('order', [1, 2, 4])
def test_horizon_predictions_match_simulation(order):
    rng = np.random.default_rng(order)
    theta = list(rng.uniform(-0.4, 0.4, 3 * order))
    u_seq = list(rng.uniform(-1, 1, 30))
    y = bm.simulate(theta, order, u_seq)
    k = 20                                   # predict y_k.. from data up to y_{k-1}
    y_past = [y[k - 1 - i] for i in range(order)]
    u_past = [u_seq[k - 2 - i] for i in range(order - 1)]
    N = 6
    U = u_seq[k - 1:k - 1 + N]
    Y, _ = bm.predict_horizon(theta, order, y_past, u_past, U)
    np.testing.assert_allclose(Y, y[k:k + N], rtol=0, atol=1e-12)


@pytest.mark.parametrize('order,N', [(1, 3), (2, 5), (4, 8)])
def test_jacobian_equals_finite_differences(order, N):
    rng = np.random.default_rng(10 + order)
    theta = list(rng.uniform(-0.5, 0.5, 3 * order))
    y_past = list(rng.uniform(-1, 1, order))
    u_past = list(rng.uniform(-1, 1, order - 1))
    U = rng.uniform(-1, 1, N)
    _, lam = bm.predict_horizon(theta, order, y_past, u_past, U)
    lam = np.array(lam)
    h = 1e-6
    fd = np.zeros((N, N))
    for m in range(N):
        up, dn = U.copy(), U.copy()
        up[m] += h
        dn[m] -= h
        fd[:, m] = (np.array(bm.predict_horizon(theta, order, y_past, u_past, up, False)[0])
                    - np.array(bm.predict_horizon(theta, order, y_past, u_past, dn, False)[0])) / (2 * h)
    np.testing.assert_allclose(lam, fd, atol=1e-8)
    assert np.allclose(np.triu(lam, 1), 0.0)          # (5.62): lower triangular (causality)


def test_state_space_form_reproduces_difference_equation():
    order = 3
    rng = np.random.default_rng(3)
    theta = list(rng.uniform(-0.4, 0.4, 9))
    u_seq = rng.uniform(-1, 1, 25)
    y = bm.simulate(theta, order, u_seq)
    A, B, C, H = bm.state_space(theta, order)
    X = np.zeros(order)
    ys = []
    for u in [0.0] + list(u_seq[:-1]):     # y_t uses u_{t-1}; the first y uses the zero initial lag
        X = A @ X + B * u + (C @ X) * u
        ys.append(H @ X)
    np.testing.assert_allclose(ys, y, atol=1e-12)


def test_one_step_terms_is_affine_split():
    y_past = [0.8, 0.5]
    u_past = [0.2]
    t = bm.one_step_terms(THETA2, 2, y_past, u_past)
    for u in (-1.0, 0.0, 0.7):
        Y, _ = bm.predict_horizon(THETA2, 2, y_past, u_past, [u], False)
        assert Y[0] == pytest.approx(t.E + t.b0 * u, abs=1e-14)
