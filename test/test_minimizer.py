"""Tests of the shared complementary-DFP minimizer (Sec. 4.7)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from tcsc_control.minimizer import MinimizeResult, MinimizerError, minimize_cdfp


def quadratic(Q: np.ndarray, b: np.ndarray):
    def fun(u):
        Qu = Q @ u
        return 0.5 * float(u @ Qu) - float(b @ u), Qu - b
    return fun


def random_spd(rng, m: int, cond_floor: float = 0.1) -> np.ndarray:
    A = rng.normal(size=(m, m))
    return A @ A.T + cond_floor * np.eye(m)


def rosenbrock(x: np.ndarray):
    f = float(np.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2))
    g = np.zeros_like(x)
    g[:-1] += -400.0 * x[:-1] * (x[1:] - x[:-1] ** 2) - 2.0 * (1.0 - x[:-1])
    g[1:] += 200.0 * (x[1:] - x[:-1] ** 2)
    return f, g


@pytest.mark.parametrize('m', [1, 2, 4, 10])
def test_convex_quadratic_converges_to_solution(m):
    rng = np.random.default_rng(m)
    Q, b = random_spd(rng, m, 0.5), rng.normal(size=m)
    res = minimize_cdfp(quadratic(Q, b), np.zeros(m), max_iter=100)
    assert isinstance(res, MinimizeResult)
    assert res.converged and res.status in ('converged', 'precision_limit')
    np.testing.assert_allclose(res.u, np.linalg.solve(Q, b), rtol=0, atol=1e-7)
    assert not res.active_lower.any() and not res.active_upper.any()
    # BFGS on an m-dimensional quadratic with (near) exact steps: a few times m iterations at most.
    assert res.iterations <= 4 * m + 4


def test_inverse_hessian_estimate_approaches_true_inverse():
    rng = np.random.default_rng(7)
    Q, b = random_spd(rng, 3, 1.0), rng.normal(size=3)
    res = minimize_cdfp(quadratic(Q, b), np.zeros(3), max_iter=100, tol=1e-12)
    # Secant updates along the path; H is PD and close to Q^-1 along the visited directions.
    assert np.all(np.linalg.eigvalsh(res.H) > 0)
    warm = minimize_cdfp(quadratic(Q, b), np.zeros(3), max_iter=100, tol=1e-12, H0=np.linalg.inv(Q))
    assert warm.iterations == 1  # exact Newton step with H0 = Q^-1 (λ = 1 accepted)
    np.testing.assert_allclose(warm.u, np.linalg.solve(Q, b), atol=1e-12)


@pytest.mark.parametrize('m', [2, 5])
def test_rosenbrock_unconstrained(m):
    res = minimize_cdfp(rosenbrock, np.full(m, -1.2), max_iter=500, tol=1e-10)
    assert res.converged
    np.testing.assert_allclose(res.u, np.ones(m), atol=1e-5)


@pytest.mark.parametrize('m', [2, 5])
def test_rosenbrock_bounded_matches_scipy(m):
    lo, up = -2.0, 0.5
    res = minimize_cdfp(rosenbrock, np.full(m, -1.2), lower=lo, upper=up, max_iter=500, tol=1e-10)
    ref = minimize(rosenbrock, np.full(m, -1.2), jac=True, method='L-BFGS-B',
                   bounds=[(lo, up)] * m, options=dict(ftol=1e-15, gtol=1e-12, maxiter=2000))
    assert res.converged
    np.testing.assert_allclose(res.u, ref.x, atol=1e-6)
    assert res.active_upper[0] and not res.active_upper[1:].any()


@pytest.mark.parametrize('seed', range(8))
def test_bound_constrained_quadratic_matches_scipy(seed):
    rng = np.random.default_rng(100 + seed)
    m = int(rng.integers(2, 12))
    Q, b = random_spd(rng, m, 0.2), 3.0 * rng.normal(size=m)
    lo = -rng.uniform(0.1, 1.0, size=m)
    up = rng.uniform(0.1, 1.0, size=m)
    u0 = rng.uniform(-2, 2, size=m)  # infeasible start: must be projected
    seen = []

    def fun(u):
        seen.append(u.copy())
        return quadratic(Q, b)(u)

    res = minimize_cdfp(fun, u0, lower=lo, upper=up, max_iter=200, tol=1e-10)
    ref = minimize(quadratic(Q, b), np.clip(u0, lo, up), jac=True, method='L-BFGS-B',
                   bounds=list(zip(lo, up)), options=dict(ftol=1e-16, gtol=1e-12, maxiter=5000))
    assert res.converged
    np.testing.assert_allclose(res.u, ref.x, atol=1e-6)
    assert res.f <= ref.fun + 1e-10
    # Feasibility of every evaluated point, and consistency of the reported active sets.
    pts = np.array(seen)
    assert np.all(pts >= lo) and np.all(pts <= up)
    np.testing.assert_array_equal(res.u[res.active_lower], lo[res.active_lower])
    np.testing.assert_array_equal(res.u[res.active_upper], up[res.active_upper])
    # KKT: free gradient ~ 0, multipliers non-negative.
    free = ~(res.active_lower | res.active_upper)
    assert np.all(np.abs(res.grad[free]) < 1e-6)
    assert np.all(res.grad[res.active_lower] >= -1e-9)
    assert np.all(res.grad[res.active_upper] <= 1e-9)


def test_release_of_most_negative_multiplier():
    # u1 starts on its lower bound with g1 >= 0 (so it is active), but on the face u1 = 0 the
    # optimum u2 = -1 makes g1 = -0.8 < 0: the bound must be released (4.69)-(4.71).
    Q = np.array([[1.0, 0.9], [0.9, 1.0]])
    b = np.array([-0.1, -1.0])
    res = minimize_cdfp(quadratic(Q, b), np.zeros(2), lower=[0.0, -10.0], upper=[10.0, 10.0],
                        max_iter=50, tol=1e-12)
    assert res.releases >= 1
    assert res.converged
    np.testing.assert_allclose(res.u, np.linalg.solve(Q, b), atol=1e-8)
    assert not res.active_lower.any()


def test_release_picks_most_negative_of_several():
    # Both start active at 0; multipliers on the face become (-0.5, -2.0): the second goes first.
    Q = np.eye(2)
    b = np.array([0.5, 2.0])
    seen = []

    def fun(u):
        seen.append(u.copy())
        return quadratic(Q, b)(u)

    res = minimize_cdfp(fun, np.array([0.0, 0.0]), lower=[0.0, 0.0], upper=[0.0 + 5, 5.0],
                        max_iter=20, tol=1e-12)
    assert res.converged and res.releases == 2
    # After the first release only u2 moved (u1 still held on its bound).
    assert seen[1][0] == 0.0 and seen[1][1] > 0.0
    np.testing.assert_allclose(res.u, b, atol=1e-10)


def test_restart_when_line_search_fails_with_bad_h0():
    Q = np.diag([1.0, 4.0])
    b = np.array([1.0, 1.0])
    res = minimize_cdfp(quadratic(Q, b), np.zeros(2), H0=1e6 * np.eye(2), max_backtracks=2,
                        max_iter=50, tol=1e-12)
    assert res.restarts >= 1
    assert res.converged
    np.testing.assert_allclose(res.u, np.linalg.solve(Q, b), atol=1e-9)


def test_max_iter_status_and_fixed_variable():
    res = minimize_cdfp(rosenbrock, np.full(3, -1.2), max_iter=3)
    assert res.status == 'max_iter' and not res.converged and res.iterations == 3
    # lower == upper fixes a variable; it stays there and is reported active.
    Q, b = np.eye(2), np.array([1.0, 1.0])
    res = minimize_cdfp(quadratic(Q, b), [0.3, 0.0], lower=[0.2, -5], upper=[0.2, 5], max_iter=20)
    assert res.u[0] == 0.2 and res.converged
    assert res.active_lower[0] or res.active_upper[0]
    np.testing.assert_allclose(res.u[1], 1.0, atol=1e-9)


def test_starting_at_optimum_uses_no_step():
    Q, b = np.eye(3), np.zeros(3)
    res = minimize_cdfp(quadratic(Q, b), np.zeros(3))
    assert res.converged and res.iterations == 0 and res.evaluations == 1


def test_nonfinite_trial_points_are_backtracked():
    def fun(u):
        x = float(u[0])
        if x > 1.0:
            return float('inf'), np.array([np.nan])
        return (x - 0.9) ** 2, np.array([2 * (x - 0.9)])

    res = minimize_cdfp(fun, [0.0], max_iter=50, H0=np.array([[100.0]]))
    assert res.converged
    np.testing.assert_allclose(res.u, [0.9], atol=1e-7)


@pytest.mark.parametrize('kwargs, match', [
    (dict(u0=[]), 'non-empty'),
    (dict(u0=[np.nan]), 'finite'),
    (dict(max_iter=-1), 'max_iter'),
    (dict(max_iter=2.5), 'max_iter'),
    (dict(tol=0.0), 'tol'),
    (dict(mu=1.0), 'mu'),
    (dict(omega=0.0), 'omega'),
    (dict(max_backtracks=0), 'max_backtracks'),
    (dict(lower=[1.0, 0.0], upper=[0.0, 1.0]), 'lower'),
    (dict(lower=[0.0, 0.0, 0.0]), 'shape'),
    (dict(H0=np.eye(3)), 'H0'),
    (dict(H0=np.array([[1.0, 2.0], [2.0, 1.0]])), 'positive definite'),
    (dict(H0=np.array([[1.0, 0.5], [0.0, 1.0]])), 'symmetric'),
])
def test_invalid_arguments_raise(kwargs, match):
    args = dict(u0=[0.0, 0.0])
    args.update(kwargs)
    u0 = args.pop('u0')
    with pytest.raises(MinimizerError, match=match):
        minimize_cdfp(quadratic(np.eye(max(len(u0), 1)), np.ones(max(len(u0), 1))), u0, **args)


def test_bad_objective_raises():
    with pytest.raises(MinimizerError, match='not finite'):
        minimize_cdfp(lambda u: (float('nan'), u), [1.0])
    with pytest.raises(MinimizerError, match='gradient'):
        minimize_cdfp(lambda u: (0.0, np.zeros(3)), [1.0, 2.0])
    with pytest.raises(MinimizerError, match='pair'):
        minimize_cdfp(lambda u: 0.0, [1.0])


def test_restart_when_direction_is_not_descent():
    # An indefinite H0 (accepted only with check_h0=False) gives dᵀg >= 0: restart with H = I.
    Q = np.diag([2.0, 3.0])
    b = np.array([1.0, -1.0])
    res = minimize_cdfp(quadratic(Q, b), np.zeros(2), H0=-np.eye(2), check_h0=False,
                        max_iter=50, tol=1e-12)
    assert res.restarts == 1
    assert res.converged
    np.testing.assert_allclose(res.u, np.linalg.solve(Q, b), atol=1e-9)


def test_expand_leaves_a_nearly_linear_stretch_in_few_iterations():
    """f = -c u + ε u² on [0, 1] (c = 1e-3): with H = I and no positive curvature along the steps
    (ε < 0 here) the plain search crawls by ‖g‖ per iteration; expand=True reaches the bound."""
    c, eps = 1e-3, -1e-5

    def fun(u):
        return float(-c * u[0] + eps * u[0] ** 2), np.array([-c + 2 * eps * u[0]])

    plain = minimize_cdfp(fun, np.array([0.0]), lower=0.0, upper=1.0, max_iter=10, tol=1e-8)
    assert plain.u[0] < 0.02
    fast = minimize_cdfp(fun, np.array([0.0]), lower=0.0, upper=1.0, max_iter=10, tol=1e-8,
                         expand=True)
    assert fast.u[0] == 1.0 and fast.active_upper[0]
    # on a convex quadratic the expansion never triggers (γᵀσ > 0): same result as without it
    q = lambda u: (float(0.5 * u @ u - u.sum()), u - 1.0)  # noqa: E731
    a = minimize_cdfp(q, np.zeros(3), max_iter=20)
    b = minimize_cdfp(q, np.zeros(3), max_iter=20, expand=True)
    assert np.array_equal(a.u, b.u) and a.evaluations == b.evaluations


def test_release_takes_the_scale_of_h():
    """(4.70) release on a problem whose inverse Hessian is 1e-3: the released direction gets
    H's scale (mean free diagonal), not 1 — no 1000x overshoot and backtracking (6 evaluations,
    9 with H_rr += 1)."""
    a = 1e3
    target = np.array([0.5, 0.5, 0.2])

    def fun(u):
        e = u - target
        return 0.5 * a * float(e @ e), a * e

    res = minimize_cdfp(fun, np.array([0.0, 0.9, 0.2]), lower=np.array([0.0, -1.0, -1.0]),
                        upper=np.array([1.0, 0.9, 1.0]), max_iter=50, tol=1e-10)
    assert res.converged and np.allclose(res.u, target, atol=1e-9)
    assert res.releases == 2 and res.evaluations <= 6


def test_round_off_multiplier_does_not_release():
    """A multiplier of -1e-17 (round-off) is zero: the bound stays active."""
    def fun(u):
        return float(0.5 * (u[1] - 0.3) ** 2 - 1e-17 * u[0]), np.array([-1e-17, u[1] - 0.3])

    res = minimize_cdfp(fun, np.zeros(2), lower=0.0, upper=1.0, max_iter=20, tol=1e-10)
    assert res.converged and res.active_lower[0] and res.releases == 1
    assert res.u[1] == pytest.approx(0.3, abs=1e-9)


class _CountingObjective:
    """rosenbrock with an f-only ``value``; counts the gradient calls and where they were made."""

    def __init__(self, with_value: bool):
        self.grad_points: list[np.ndarray] = []
        self.values = 0
        if with_value:
            self.value = self._value

    def _value(self, x):
        self.values += 1
        return rosenbrock(x)[0]

    def __call__(self, x):
        self.grad_points.append(np.array(x))
        return rosenbrock(x)


@pytest.mark.parametrize('bounded', [False, True])
def test_f_only_value_for_line_search_trials_changes_nothing_but_the_gradient_calls(bounded):
    """With ``fun.value`` the iterates, H, statuses and the evaluation count are bit-identical; the
    gradient is asked only at the start and at accepted points (rejected trials cost f alone)."""
    rng = np.random.default_rng(11)
    kw = {'lower': -0.5, 'upper': 0.8} if bounded else {}
    rejected_somewhere = False
    for _ in range(8):
        x0 = rng.normal(size=5)
        plain, lazy = _CountingObjective(False), _CountingObjective(True)
        a = minimize_cdfp(plain, x0, max_iter=25, tol=1e-8, **kw)
        b = minimize_cdfp(lazy, x0, max_iter=25, tol=1e-8, **kw)
        assert np.array_equal(a.u, b.u) and a.f == b.f and np.array_equal(a.H, b.H)
        assert (a.status, a.iterations, a.evaluations) == (b.status, b.iterations, b.evaluations)
        assert len(plain.grad_points) == a.evaluations
        assert lazy.values + 1 == b.evaluations               # every trial, and the start
        assert len(lazy.grad_points) <= b.iterations + 1
        rejected_somewhere |= len(lazy.grad_points) < len(plain.grad_points)
    assert rejected_somewhere
