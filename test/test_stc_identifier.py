"""RLS identification (Algorithm 5.1) and the Sec 5.3 modifications."""
import math

import numpy as np
import pytest

from tcsc_control.interface import ControllerConfigError, ControllerInputError
from tcsc_control.stc import bilinear_model as bm
from tcsc_control.stc.identifier import IdentifierConfig, RLSIdentifier

TRUE = [1.2, -0.5, 0.6, 0.2, 0.4, -0.15]      # a stable bilinear system around y = 0
ORDER = 2


def data(theta=TRUE, K=400, seed=0, noise=0.0):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-0.5, 0.5, K)               # persistently exciting (white, bounded)
    e = noise * rng.standard_normal(K) if noise else None
    y = bm.simulate(theta, ORDER, u, noise=e)
    return u, y


def pairs(u, y):
    """(phi_{k-1}, y_k) pairs: y_k uses y_{k-1}, y_{k-2}, u_{k-1}, u_{k-2} (simulate's convention)."""
    for k in range(2, len(y)):
        yield bm.regressor([y[k - 1], y[k - 2]], [u[k - 1], u[k - 2]]), y[k]


def run(cfg, u, y, fault=None):
    ident = RLSIdentifier(cfg)
    infos = []
    for i, (phi, yk) in enumerate(pairs(u, y)):
        infos.append(ident.update(phi, yk, fault_on=bool(fault and fault(i))))
    return ident, infos


@pytest.mark.parametrize('form', ['covariance', 'potter'])
def test_rls_converges_to_true_parameters(form):
    u, y = data(K=1500)
    # the prior term of (5.7) biases theta by ~ P_N P0^-1 theta0-error: use a large P0 (1e8 I)
    ident, _ = run(IdentifierConfig(theta0=[0.0] * 6, t0=1e8 if form == 'covariance' else 1e4,
                                    form=form), u, y)
    np.testing.assert_allclose(ident.theta, TRUE, atol=1e-6)
    # and with noise it is consistent to the noise level
    un, yn = data(K=1500, noise=0.01, seed=1)
    noisy, _ = run(IdentifierConfig(theta0=[0.0] * 6, t0=1e8 if form == 'covariance' else 1e4,
                                    form=form), un, yn)
    np.testing.assert_allclose(noisy.theta, TRUE, atol=0.05)


def test_potter_equals_covariance_form():
    u, y = data(noise=0.01, seed=4)
    for lam in (1.0, 0.97):
        a, _ = run(IdentifierConfig(theta0=[0.1] * 6, t0=4.0, form='covariance', lambda_normal=lam), u, y)
        b, _ = run(IdentifierConfig(theta0=[0.1] * 6, t0=2.0, form='potter', lambda_normal=lam), u, y)
        np.testing.assert_allclose(b.theta, a.theta, rtol=0, atol=1e-10)
        np.testing.assert_allclose(b.P, a.P, rtol=1e-8, atol=1e-10)


def test_deadzone_stops_updates_when_error_small():
    u, y = data(K=1500)
    # converge first (no deadzone), then continue with the deadzone on: errors ~ 0 -> no updates
    ident, _ = run(IdentifierConfig(theta0=[0.0] * 6, t0=1e4), u, y)
    cfg = IdentifierConfig(theta0=list(ident.theta), t0=1.0, deadzone_eps=1e-4)
    ident2 = RLSIdentifier(cfg)
    u2, y2 = data(K=200, seed=9)
    Q_before = ident2.Q.copy()
    th_before = ident2.theta.copy()
    infos = [ident2.update(phi, yk) for phi, yk in pairs(u2, y2)]
    assert all(i.deadzone_active for i in infos)
    assert ident2.updates == 0 and ident2.deadzone_hits == len(infos)
    np.testing.assert_array_equal(ident2.theta, th_before)
    np.testing.assert_array_equal(ident2.Q, Q_before)
    # and it switches on when the error is large: wrong initial estimate
    ident3 = RLSIdentifier(IdentifierConfig(theta0=[0.0] * 6, t0=1.0, deadzone_eps=1e-4))
    phi, yk = next(pairs(u2, y2))
    info = ident3.update(phi, yk)
    # oracle: theta0 = 0 -> e = y; Q0 = I -> E = beta = 1 + phi^T phi; |e| E is far above eps
    phi = np.asarray(phi)
    beta = 1.0 + float(phi @ phi)
    assert info.error == pytest.approx(yk, rel=1e-15)
    assert abs(yk) * beta > 100 * 1e-4
    assert not info.deadzone_active
    assert ident3.updates == 1 and ident3.deadzone_hits == 0
    # and the step taken is the plain RLS step (5.29) from Q0 = I: theta = phi e / beta
    np.testing.assert_allclose(ident3.theta, phi * yk / beta, rtol=1e-12, atol=1e-15)


def test_deadzone_measure_is_error_times_beta():
    ident = RLSIdentifier(IdentifierConfig(theta0=[0.0] * 6, t0=1.0, deadzone_eps=1.0))
    phi = [0.1, 0, 0, 0, 0, 0]
    # beta = 1 + |Q^T phi|^2 = 1.01; error 0.5 -> 0.505 <= 1 -> off
    assert ident.update(phi, 0.5).deadzone_active
    # error 2 -> 2.02 > 1 -> on
    assert not ident.update(phi, 2.0).deadzone_active


def test_bounds_hold_at_every_step():
    u, y = data(noise=0.05, seed=2)
    b1, c1 = bm.param_index('b1', 2), bm.param_index('c1', 2)
    cfg = IdentifierConfig(theta0=[0, 0, 1.0, 0, -1.5, 0], t0=2.0,
                           bounds={b1: (0.7, 2.0), c1: (-3.0, -0.1)})   # true b1 = 0.6, c1 = 0.4: outside
    ident = RLSIdentifier(cfg)
    clips = 0
    for phi, yk in pairs(u, y):
        info = ident.update(phi, yk)
        clips += info.clipped
        assert 0.7 <= ident.theta[b1] <= 2.0
        assert -3.0 <= ident.theta[c1] <= -0.1
    assert clips > 0 and ident.clip_events == clips
    assert ident.theta[c1] == -0.1                # the true c1 = 0.4 is outside: pinned at the bound


def test_regularization_resets_when_trace_leaves_band():
    u, y = data(K=200)
    # lower bound: P shrinks as data arrive -> trace(Q) falls below K_min -> reset to a I
    cfg = IdentifierConfig(theta0=[0.0] * 6, t0=1.0, trace_min=4.0, trace_max=100.0, reset_scale=1.0)
    ident, infos = run(cfg, u, y)
    assert any(i.reset for i in infos) and ident.resets == sum(i.reset for i in infos)
    for i in infos:
        assert 4.0 - 1e-12 <= i.trace <= 100.0
    # upper bound: forgetting with no excitation (phi = 0 direction) winds P up -> reset
    cfg2 = IdentifierConfig(theta0=[0.0] * 6, t0=1.0, lambda_normal=0.5, trace_max=50.0)
    ident2 = RLSIdentifier(cfg2)
    traces = []
    for _ in range(30):
        traces.append(ident2.update([1e-3, 0, 0, 0, 0, 0], 0.0).trace)
    assert ident2.resets >= 1 and max(traces) <= 50.0


def test_diverging_estimate_is_caught_and_reported():
    ident = RLSIdentifier(IdentifierConfig(theta0=[0.0] * 6, t0=1.0, trace_max=1e6))
    ident.update([1.0, 0, 0, 0, 0, 0], 1.0)
    good = ident.theta.copy()
    info = ident.update([1e200, 1e200, 0, 0, 0, 0], 1e300)     # overflows the update
    assert info.diverged and info.reset and ident.divergences == 1
    assert np.all(np.isfinite(ident.theta)) and np.all(np.isfinite(ident.P))
    np.testing.assert_array_equal(ident.theta, good)


def test_forgetting_tracks_a_parameter_step():
    rng = np.random.default_rng(5)
    K = 600
    u = rng.uniform(-0.5, 0.5, K)
    new = list(TRUE)
    new[2] = 1.1                                   # b1 steps from 0.6 to 1.1 at sample 300
    y1 = bm.simulate(TRUE, ORDER, u[:300])
    y2 = bm.simulate(new, ORDER, u[300:], y_init=y1[-2:], u_init=list(u[298:300]))
    y = y1 + y2
    res = {}
    for lam in (1.0, 0.95):
        ident, _ = run(IdentifierConfig(theta0=[0.0] * 6, t0=10.0, lambda_normal=lam), u, y)
        res[lam] = abs(ident.theta[2] - 1.1)
    assert res[0.95] < 1e-3                       # forgetting converges to the new value
    assert res[1.0] > 10 * res[0.95]               # plain RLS lags behind


def test_forgetting_schedule_uses_fault_lambda():
    u, y = data(K=50)
    cfg = IdentifierConfig(theta0=[0.0] * 6, lambda_normal=1.0, lambda_fault=0.8)
    _, infos = run(cfg, u, y, fault=lambda i: i < 10)
    assert [i.lam for i in infos[:10]] == [0.8] * 10 and all(i.lam == 1.0 for i in infos[10:])


def test_normalization_keeps_theta_meaning_and_bounds_update():
    u, y = data(K=1500)
    u5 = [5 * v for v in u]                        # larger signals: the regressor norm exceeds 1
    y5 = bm.simulate(TRUE, ORDER, u5)
    for uu, yy in ((u, y), (u5, y5)):
        ident, _ = run(IdentifierConfig(theta0=[0.0] * 6, t0=1e4, normalization='regressor'), uu, yy)
        np.testing.assert_allclose(ident.theta, TRUE, atol=1e-5)
    fixed, _ = run(IdentifierConfig(theta0=[0.0] * 6, t0=1e4, normalization=2.0), u, y)
    np.testing.assert_allclose(fixed.theta, TRUE, atol=1e-5)
    # normalization divides the pair: the gain applied to a large error is smaller
    a = RLSIdentifier(IdentifierConfig(theta0=[0.0] * 6, t0=1.0))
    b = RLSIdentifier(IdentifierConfig(theta0=[0.0] * 6, t0=1.0, normalization='regressor'))
    phi = [5.0, 0, 0, 0, 0, 0]
    a.update(phi, 10.0)
    b.update(phi, 10.0)
    assert abs(b.theta[0]) < abs(a.theta[0])


def test_bad_input_and_config_rejected():
    ident = RLSIdentifier(IdentifierConfig(theta0=[0.0] * 6))
    with pytest.raises(ControllerInputError):
        ident.update([math.nan, 0, 0, 0, 0, 0], 1.0)
    with pytest.raises(ControllerInputError):
        ident.update([0.0] * 6, math.inf)
    with pytest.raises(ControllerInputError):
        ident.update([0.0] * 5, 1.0)
    assert ident.updates == 0
    with pytest.raises(ControllerConfigError):
        RLSIdentifier(IdentifierConfig(theta0=[0.0] * 6, lambda_normal=1.5))
    with pytest.raises(ControllerConfigError):
        RLSIdentifier(IdentifierConfig(theta0=[0.0] * 6, bounds={2: (1.0, 0.0)}))
    with pytest.raises(ControllerConfigError):
        RLSIdentifier(IdentifierConfig(theta0=[0.0] * 6, form='qr'))
