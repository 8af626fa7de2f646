"""Bilinear predictive controllers: one-step (5.37)-(5.39), (5.49)-(5.51); two-step (5.54)-(5.56),
Appendix E, Remark 5.2; N-step GPC (5.57)-(5.66); MIN-MAX (5.41)-(5.45); lead-lag (5.77)."""
import math

import numpy as np
import pytest
from scipy.optimize import minimize, minimize_scalar

from tcsc_control.stc import bilinear_model as bm
from tcsc_control.stc import two_step as ts
from tcsc_control.stc.minmax import local_cost, solve_minmax
from tcsc_control.stc.ngpc import MachineModel, gpc_cost_grad, solve_ngpc
from tcsc_control.stc.one_step import closed_loop_F, one_step_cost, solve_one_step
from tcsc_control.stc.prefilter import LeadLag


def random_case(rng, order=2, M=1):
    models = []
    for _ in range(M):
        theta = list(rng.uniform(-1, 1, 3 * order))
        models.append(MachineModel(theta, order, list(rng.uniform(-1, 1, order)),
                                   list(rng.uniform(-1, 1, order - 1))))
    return models


# ---------------------------------------------------------------- one-step
@pytest.mark.parametrize('seed', range(5))
def test_one_step_closed_forms_equal_numerical_minimization(seed):
    rng = np.random.default_rng(seed)
    M = 3
    models = random_case(rng, order=2, M=M)
    terms = [bm.one_step_terms(m.theta, m.order, m.y_past, m.u_past) for m in models]
    yref = list(rng.uniform(-0.5, 0.5, M))
    v = list(rng.uniform(0.5, 2, M))
    w = list(rng.uniform(0, 1, M))
    chi = [[0, 0.5, 0.2], [0, 0, 0.7], [0, 0, 0]]
    y_prev = [m.y_past[0] for m in models]
    for kw in ({}, {'w': w, 'y_prev': y_prev}, {'w': w, 'y_prev': y_prev, 'chi': chi}):   # (5.37)-(5.39)
        r = solve_one_step(terms, yref, 0.3, v=v, **kw)
        num = minimize_scalar(lambda u: one_step_cost(u, terms, yref, 0.3, v=v, **kw),
                              bracket=(-5, 5), tol=1e-12)
        assert r.u == pytest.approx(num.x, abs=1e-6)
        # numerical cost from an independent evaluation through the horizon predictions
        Y = [bm.predict_horizon(m.theta, 2, m.y_past, m.u_past, [r.u], False)[0][0] for m in models]
        J = 0.15 * r.u ** 2 + 0.5 * sum(vj * (y - rj) ** 2 for vj, y, rj in zip(v, Y, yref))
        if 'w' in kw:
            J += 0.5 * sum(wj * (y - yp) ** 2 for wj, y, yp in zip(w, Y, y_prev))
        if 'chi' in kw:
            e = [y - rj for y, rj in zip(Y, yref)]
            J += 0.5 * sum(chi[j][i] * (e[j] - e[i]) ** 2 for j in range(3) for i in range(j + 1, 3))
        assert r.cost == pytest.approx(J, rel=1e-12)
    # bounds: the clipped closed form is the constrained minimizer of the convex quadratic
    r = solve_one_step(terms, yref, 0.3, v=v, u_min=-0.01, u_max=0.01)
    num = minimize_scalar(lambda u: one_step_cost(u, terms, yref, 0.3, v=v), bounds=(-0.01, 0.01),
                          method='bounded', options={'xatol': 1e-12})
    assert r.u == pytest.approx(num.x, abs=1e-8)


def test_one_step_scalar_formula_546():
    # u = -(E - yref) b0 / (rho1 + b0^2)
    t = bm.OneStepTerms(E=0.7, b0=-0.4)
    assert solve_one_step([t], [0.2], 0.1).u == pytest.approx(-(0.7 - 0.2) * -0.4 / (0.1 + 0.16))


def test_closed_loop_F_eigenvalues_551():
    rng = np.random.default_rng(1)
    n = 4
    theta = list(rng.uniform(-0.5, 0.5, 3 * n))
    X = rng.uniform(-1, 1, n)
    Qw = np.diag(rng.uniform(0.5, 2, n))
    F, u, FA = closed_loop_F(theta, n, X, Qw, 0.2)
    A, B, C, _ = bm.state_space(theta, n)
    b0 = B + C @ X
    ev = np.sort(np.linalg.eigvals(F).real)
    mobile = 1 - b0 @ Qw @ b0 / (0.2 + b0 @ Qw @ b0)
    np.testing.assert_allclose(ev, np.sort([mobile] + [1.0] * (n - 1)), atol=1e-12)
    np.testing.assert_allclose(FA @ X, A @ X + b0 * u, atol=1e-12)       # (5.50)


# ---------------------------------------------------------------- two-step
def brute_force_two_step(E, rk, rk1, rho, lo=-4.0, hi=4.0):
    g = np.linspace(lo, hi, 401)
    U1, U2 = np.meshgrid(g, g, indexing='ij')
    J = ts.cost(E, U1, U2, rk, rk1, rho)
    i = np.unravel_index(np.argmin(J), J.shape)
    res = minimize(lambda x: ts.cost(E, x[0], x[1], rk, rk1, rho), [U1[i], U2[i]],
                   method='L-BFGS-B', bounds=[(lo, hi), (lo, hi)], options={'ftol': 1e-15, 'gtol': 1e-12})
    return res.x, res.fun


def test_two_step_terms_and_rs_match_predictions_and_gradient():
    rng = np.random.default_rng(0)
    for order in (1, 2, 3):
        m = random_case(rng, order)[0]
        E = ts.two_step_terms(m.theta, order, m.y_past, m.u_past)
        for u1, u2 in ((0.3, -0.8), (-1.0, 0.4)):
            Y, _ = bm.predict_horizon(m.theta, order, m.y_past, m.u_past, [u1, u2], False)
            assert Y[0] == pytest.approx(E.E1 + E.E2 * u1, abs=1e-12)
            assert Y[1] == pytest.approx(E.E3 + E.E4 * u1 + E.E5 * u2 + E.E6 * u1 * u2, abs=1e-12)
            r, s = ts.rs_coefficients(E, 0.1, -0.2, 0.5)
            f1, f2 = ts.stationarity(r, s, u1, u2)
            h = 1e-6
            g1 = (ts.cost(E, u1 + h, u2, 0.1, -0.2, 0.5) - ts.cost(E, u1 - h, u2, 0.1, -0.2, 0.5)) / (2 * h)
            g2 = (ts.cost(E, u1, u2 + h, 0.1, -0.2, 0.5) - ts.cost(E, u1, u2 - h, 0.1, -0.2, 0.5)) / (2 * h)
            assert (f1, f2) == pytest.approx((g1, g2), abs=1e-7)
            J = ts.jacobian(r, s, u1, u2)
            assert J[1] == pytest.approx(J[2], abs=1e-12)            # F' is the symmetric Hessian


def test_two_step_newton_equals_brute_force_where_hessian_pd():
    rng = np.random.default_rng(7)
    compared = 0
    for _ in range(60):
        m = random_case(rng)[0]
        E = ts.two_step_terms(m.theta, 2, m.y_past, m.u_past)
        rk, rk1, rho = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 0.5
        nw = ts.solve_newton(E, rk, rk1, rho, max_iter=50)
        if not (nw.converged and nw.hessian_pd and not nw.rho_raised) or max(abs(nw.u1), abs(nw.u2)) > 4:
            continue
        x, f = brute_force_two_step(E, rk, rk1, rho)
        gl = ts.solve_global(E, rk, rk1, rho)
        assert gl.cost == pytest.approx(f, abs=1e-9)                  # Remark 5.2 = global minimum

        def J(a, b):    # independent oracle: (5.54) through the horizon predictions (5.58)
            Y, _ = bm.predict_horizon(m.theta, 2, m.y_past, m.u_past, [a, b], False)
            return 0.5 * ((Y[0] - rk) ** 2 + (Y[1] - rk1) ** 2 + rho * (a * a + b * b))

        j0 = J(nw.u1, nw.u2)
        assert nw.cost == pytest.approx(j0, rel=1e-12, abs=1e-14)
        # Newton's point is a stationary point (central differences of the oracle) and a strict
        # local minimum (the oracle is larger all around it), whichever minimum it found
        h = 1e-6
        g = ((J(nw.u1 + h, nw.u2) - J(nw.u1 - h, nw.u2)) / (2 * h),
             (J(nw.u1, nw.u2 + h) - J(nw.u1, nw.u2 - h)) / (2 * h))
        assert max(abs(v) for v in g) < 1e-6
        ring = [J(nw.u1 + 1e-3 * math.cos(a), nw.u2 + 1e-3 * math.sin(a))
                for a in np.linspace(0, 2 * math.pi, 16, endpoint=False)]
        assert min(ring) > j0
        if j0 <= f + 1e-9:
            # the global minimum: at the brute-force minimizer
            np.testing.assert_allclose([nw.u1, nw.u2], x, atol=1e-5)
            compared += 1
        else:
            # a costlier local minimum: necessarily another point than the global minimizer
            assert math.hypot(nw.u1 - x[0], nw.u2 - x[1]) > 1e-3
    assert compared >= 30


def test_two_step_global_with_bounds_equals_brute_force():
    rng = np.random.default_rng(11)
    for _ in range(25):
        m = random_case(rng)[0]
        E = ts.two_step_terms(m.theta, 2, m.y_past, m.u_past)
        rk, rk1, rho = rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.01, 1)
        gl = ts.solve_global(E, rk, rk1, rho, u_min=-0.3, u_max=0.5)
        x, f = brute_force_two_step(E, rk, rk1, rho, lo=-0.3, hi=0.5)
        assert gl.cost <= f + 1e-10
        assert -0.3 <= gl.u1 <= 0.5 and -0.3 <= gl.u2 <= 0.5


def test_remark_52_newton_from_zero_can_miss_the_minimum():
    """A case where Newton from 0 (without the PD adjustment) ends on a stationary point that is
    not the minimizer; evaluating J at every stationary point (Remark 5.2) finds the minimum, and
    the PD check flags the bad point."""
    rng = np.random.default_rng(3)
    found = False
    for _ in range(400):
        th = list(rng.uniform(-2, 2, 6))
        m = MachineModel(th, 2, list(rng.uniform(-2, 2, 2)), [rng.uniform(-1, 1)])
        E = ts.two_step_terms(m.theta, 2, m.y_past, m.u_past)
        rho = 0.01
        pts = ts.stationary_points(E, 0.0, 0.0, rho)
        costs = [ts.cost(E, a, b, 0.0, 0.0, rho) for a, b in pts]
        if len(pts) < 3:
            continue
        # plain Newton (pd_margin very negative -> never adjusts rho)
        nw = ts.solve_newton(E, 0.0, 0.0, rho, max_iter=60, pd_margin=-1e30)
        if nw.converged and nw.cost > min(costs) + 1e-6:
            gl = ts.solve_global(E, 0.0, 0.0, rho)
            assert gl.cost == pytest.approx(min(costs))
            x, f = brute_force_two_step(E, 0.0, 0.0, rho, lo=-20, hi=20)
            assert gl.cost <= f + 1e-9
            found = True
            break
    assert found


def test_newton_raises_rho_to_keep_hessian_pd():
    rng = np.random.default_rng(5)
    raised = 0
    for _ in range(200):
        th = list(rng.uniform(-2, 2, 6))
        m = MachineModel(th, 2, list(rng.uniform(-2, 2, 2)), [rng.uniform(-1, 1)])
        E = ts.two_step_terms(m.theta, 2, m.y_past, m.u_past)
        nw = ts.solve_newton(E, 0.5, 0.5, 1e-3, max_iter=40)
        if nw.rho_raised:
            raised += 1
            assert nw.rho_used > 1e-3
            r, s = ts.rs_coefficients(E, 0.5, 0.5, nw.rho_used)
            j = ts.jacobian(r, s, nw.u1, nw.u2)
            if nw.converged:
                assert j[0] > 0 and j[0] * j[3] - j[1] * j[2] > 0
    assert raised > 0


# ---------------------------------------------------------------- N-step GPC
@pytest.mark.parametrize('N,M', [(2, 1), (5, 1), (4, 3)])
def test_gpc_gradient_equals_finite_differences(N, M):
    rng = np.random.default_rng(N + M)
    models = random_case(rng, 2, M)
    yref = list(rng.uniform(-0.3, 0.3, M))
    v = list(rng.uniform(0.5, 2, M))
    w = list(rng.uniform(0, 1, M))
    chi = [[0.0] * M for _ in range(M)]
    if M > 1:
        chi[0][1] = 0.4
        chi[1][2] = 0.3
    U = rng.uniform(-0.5, 0.5, N)
    J, g = gpc_cost_grad(list(U), models, yref, 0.2, v, w, chi)
    h = 1e-6
    for m in range(N):
        up, dn = U.copy(), U.copy()
        up[m] += h
        dn[m] -= h
        fd = (gpc_cost_grad(list(up), models, yref, 0.2, v, w, chi)[0]
              - gpc_cost_grad(list(dn), models, yref, 0.2, v, w, chi)[0]) / (2 * h)
        assert g[m] == pytest.approx(fd, abs=1e-7)


def test_gpc_one_step_equals_closed_form_and_two_step_equals_global():
    rng = np.random.default_rng(21)
    for _ in range(10):
        models = random_case(rng, 2, 1)
        m = models[0]
        r1 = solve_ngpc(models, [0.1], 0.3, 1, max_iter=30, tol=1e-12)
        t = bm.one_step_terms(m.theta, 2, m.y_past, m.u_past)
        assert r1.u == pytest.approx(solve_one_step([t], [0.1], 0.3).u, abs=1e-7)
        E = ts.two_step_terms(m.theta, 2, m.y_past, m.u_past)
        gl = ts.solve_global(E, 0.1, 0.1, 2.0, u_min=-0.5, u_max=0.5)
        r2 = solve_ngpc(models, [0.1], 2.0, 2, max_iter=50, tol=1e-12, u_min=-0.5, u_max=0.5)
        assert r2.cost == pytest.approx(gl.cost, abs=1e-9)


@pytest.mark.parametrize('N', [5, 10])
def test_gpc_respects_bounds_and_matches_scipy(N):
    rng = np.random.default_rng(N)
    models = random_case(rng, 2, 1)
    for mm in models:
        mm.theta = [0.8 * x for x in mm.theta]
    r = solve_ngpc(models, [0.0], 0.5, N, u_min=-0.2, u_max=0.2, max_iter=200, tol=1e-12)
    assert np.all(r.U >= -0.2 - 1e-15) and np.all(r.U <= 0.2 + 1e-15)
    best = math.inf
    for start in (np.zeros(N), np.full(N, 0.1), np.full(N, -0.1)):
        s = minimize(lambda U: gpc_cost_grad(list(U), models, [0.0], 0.5), start, jac=True,
                     method='L-BFGS-B', bounds=[(-0.2, 0.2)] * N, options={'ftol': 1e-15, 'gtol': 1e-12})
        best = min(best, s.fun)
    assert r.cost <= best + 1e-8


# ---------------------------------------------------------------- MIN-MAX
def test_minmax_picks_the_candidate_with_the_smallest_total_cost():
    terms = [bm.OneStepTerms(1.0, 1.0), bm.OneStepTerms(-0.2, 0.5), bm.OneStepTerms(0.1, -0.3)]
    yref = [0.0, 0.0, 0.0]
    r = solve_minmax(terms, yref, 0.1)
    assert len(r.candidates) == 3
    for i, t in enumerate(terms):                # each candidate minimizes its own local cost (5.42)
        num = minimize_scalar(lambda u: local_cost(u, t, 0.0, 1.0, 0.1), bracket=(-3, 3), tol=1e-12)
        assert r.candidates[i] == pytest.approx(num.x, abs=1e-6)
    scores = [sum(local_cost(u, t, 0.0, 1.0, 0.1) for t in terms) for u in r.candidates]   # (5.43)
    assert r.scores == pytest.approx(scores)
    assert r.chosen == int(np.argmin(scores)) and r.u == r.candidates[r.chosen]           # (5.45)
    rmax = solve_minmax(terms, yref, 0.1, aggregate='max')
    smax = [max(local_cost(u, t, 0.0, 1.0, 0.1) for t in terms) for u in rmax.candidates]
    assert rmax.chosen == int(np.argmin(smax))


# ---------------------------------------------------------------- lead-lag
def test_lead_lag_dc_gain_hf_gain_and_frequency_response():
    h = 1 / 60
    f = LeadLag(0.2, 0.05, h)
    assert f.step(1.0) == 1.0
    out = [f.step(1.0) for _ in range(50)]
    assert out[-1] == pytest.approx(1.0, abs=1e-12)             # DC gain 1, starts in steady state
    f.reset()
    f.step(0.0)
    assert f.step(1.0) == pytest.approx((2 * 0.2 + h) / (2 * 0.05 + h))   # step: instant lead
    # sinusoid at 1 Hz: gain of (1 + j w T1)/(1 + j w T2) within the Tustin warping (< 1 %)
    w = 2 * math.pi * 1.0
    f.reset()
    t = np.arange(0, 6, h)
    y = [f.step(math.sin(w * tk)) for tk in t]
    amp = max(abs(v) for v in y[-120:])
    expect = abs((1 + 1j * w * 0.2) / (1 + 1j * w * 0.05))
    assert amp == pytest.approx(expect, rel=0.01)
