"""Nonlinear GPC (3.24)-(3.28): exact gradient, N = 2 optimum, bounded variant, closed loop."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from tcsc_control.smib.gpc import SmibGPC, gpc_gradient_sensitivities, predict
from tcsc_control.smib.model import SmibDesignModel
from tcsc_sim.case import load_case
from tcsc_sim.events import Fault, Scenario
from tcsc_sim.sample import Sample


@pytest.fixture(scope='module')
def model() -> SmibDesignModel:
    return SmibDesignModel.from_case(load_case('smib_classical'), h_s=0.01)


def cost_direct(gpc: SmibGPC, u, dk, dkm1) -> float:
    """(3.24) straight from the predictions (independent of the adjoint code)."""
    d = np.concatenate(([dk], predict(gpc.coeffs, gpc.model.delta_e_rad, u, dk, dkm1)))
    return float(np.sum(0.5 * d[1:] ** 2 + 0.5 * gpc.rho1 * np.diff(d) ** 2
                        + 0.5 * gpc.rho2 * np.asarray(u) ** 2))


def sample(angle: float, k: int = 0) -> Sample:
    return Sample(k=k, t_s=0.01 * k, rel_angles_rad=np.array([angle]), speeds_pu=np.ones(1),
                  tcsc_phasors=np.zeros((1, 4)), u_pu=np.zeros(1))


@pytest.mark.parametrize('N', [1, 2, 3, 5, 10, 20])
@pytest.mark.parametrize('rho2', [0.0, 0.5])
def test_gradient_matches_sensitivities_and_finite_differences(model, N, rho2):
    gpc = SmibGPC(model, horizon=N, rho1=100.0, rho2=rho2)
    rng = np.random.default_rng(N)
    for _ in range(3):
        u = rng.uniform(-0.05, 0.07, size=N)
        dk, dkm1 = rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8)
        J, g = gpc.cost_and_gradient(u, dk, dkm1)
        assert J == pytest.approx(cost_direct(gpc, u, dk, dkm1), rel=1e-12)
        g_sens = gpc_gradient_sensitivities(gpc.coeffs, model.delta_e_rad, u, dk, dkm1,
                                            gpc.rho1, rho2)
        np.testing.assert_allclose(g, g_sens, rtol=1e-10, atol=1e-14 * np.max(np.abs(g)))
        # Central differences (error O(eps²) ~ 1e-12 relative at this step).
        eps = 1e-6
        fd = np.array([(cost_direct(gpc, u + eps * e, dk, dkm1)
                        - cost_direct(gpc, u - eps * e, dk, dkm1)) / (2 * eps) for e in np.eye(N)])
        assert np.max(np.abs(g - fd)) <= 1e-6 * np.max(np.abs(g))


def test_n2_matches_brute_force_and_closed_form(model):
    gpc = SmibGPC(model, horizon=2, rho1=100.0, rho2=0.0, max_iter=50, tol=1e-14)
    c = gpc.coeffs
    for dk, dkm1 in ((0.4, 0.35), (-0.2, -0.25), (0.05, 0.1)):
        res = gpc.solve(dk, dkm1)
        assert res.converged
        # Brute force: dense grid over (u_k, u_k+1), then a derivative-free polish from the best.
        f = lambda u: cost_direct(gpc, u, dk, dkm1)
        s = math.sin(model.delta_e_rad + dk)
        u0_lin = (0.98 * dk - c['a1'] * dk - c['a2'] * dkm1 - c['b1'] * s - c['d']) / (c['c1'] * s)
        g0 = np.linspace(u0_lin - 2.0, u0_lin + 2.0, 401)
        g1 = np.linspace(-20.0, 20.0, 401)
        U0, U1 = np.meshgrid(g0, g1, indexing='ij')
        Jg = np.vectorize(lambda a, b: f(np.array([a, b])))(U0[::4, ::4], U1[::4, ::4])
        i, j = np.unravel_index(np.argmin(Jg), Jg.shape)
        polish = minimize(f, [U0[::4, ::4][i, j], U1[::4, ::4][i, j]], method='Nelder-Mead',
                          options=dict(xatol=1e-12, fatol=1e-18, maxiter=20000))
        np.testing.assert_allclose(res.u, polish.x, atol=1e-6)
        assert res.f <= polish.fun + 1e-12
        # Closed form of the N = 2 GPC (3.24)-(3.28) (a reconstruction): δk+1 = α δk, α = ρ1/(ρ1 + 1 + ρ1/(1 + ρ1)) = 0.98049.
        alpha = 100 / (101 + 100 / 101)
        assert round(alpha, 5) == 0.98049
        u_cf = (alpha * dk - c['a1'] * dk - c['a2'] * dkm1 - c['b1'] * s - c['d']) / (c['c1'] * s)
        assert res.u[0] == pytest.approx(u_cf, rel=1e-7)
        assert predict(c, model.delta_e_rad, res.u, dk, dkm1)[0] == pytest.approx(alpha * dk, rel=1e-8)


@pytest.mark.parametrize('N', [2, 4, 10])
def test_bounded_variant_matches_scipy(model, N):
    gpc = SmibGPC(model, horizon=N, rho1=100.0, rho2=0.0, constrained=True, max_iter=200,
                  tol=1e-13)
    lo, hi = model.u_min, model.u_max
    for dk, dkm1 in ((0.5, 0.45), (-0.3, -0.33), (0.02, 0.0)):
        res = gpc.solve(dk, dkm1)
        ref = minimize(lambda u: gpc.cost_and_gradient(u, dk, dkm1), np.zeros(N), jac=True,
                       method='L-BFGS-B', bounds=[(lo, hi)] * N,
                       options=dict(ftol=1e-16, gtol=1e-14, maxiter=10000))
        assert np.all(res.u >= lo) and np.all(res.u <= hi)
        assert res.f <= ref.fun + 1e-9 * max(1.0, abs(ref.fun))
        np.testing.assert_allclose(res.u, ref.x, atol=2e-5)


def test_warm_start_and_receding_horizon(model):
    gpc = SmibGPC(model, horizon=4)
    gpc.reset()
    u1 = gpc.compute(sample(model.delta_e_rad + 0.3))
    d1 = gpc.diagnostics()
    assert d1['converged'] and d1['iterations'] >= 1 and 'solve_ms' in d1
    # The second call uses δk-1 from the first one (different problem from a fresh controller).
    u2 = gpc.compute(sample(model.delta_e_rad + 0.28, k=1))
    fresh = SmibGPC(model, horizon=4)
    fresh.reset()
    u2_fresh = fresh.compute(sample(model.delta_e_rad + 0.28))
    assert u2[0] != pytest.approx(u2_fresh[0])
    assert u1.shape == u2.shape == (1,)
    gpc.reset()
    np.testing.assert_array_equal(gpc.compute(sample(model.delta_e_rad + 0.3)), u1)


@pytest.mark.parametrize('N, constrained', [(2, False), (2, True), (4, False), (10, True)])
def test_closed_loop_stabilizes_3_7_1(model, N, constrained):
    case = load_case('smib_classical')
    sim = case.make_simulator(Scenario(events=(Fault.cycles(1, 10),)))
    gpc = SmibGPC(model, horizon=N, constrained=constrained)
    gpc.reset()
    s = sim.reset()
    for _ in range(500):
        s = sim.step(gpc.compute(s))
    assert not sim.lost_synchronism
    assert abs(s.extra['delta_dev_rad']) < math.radians(0.1)


def test_gpc_sample_index(model):
    """Duplicate/older k refused; a gap re-seeds δk-1 := δk (the same command as after reset)."""
    from tcsc_control.interface import ControllerInputError

    gpc = SmibGPC(model)
    gpc.compute(sample(model.delta_e_rad + 0.3, k=0))
    with pytest.raises(ControllerInputError, match='duplicate'):
        gpc.compute(sample(model.delta_e_rad + 0.3, k=0))
    gpc.compute(sample(model.delta_e_rad + 0.28, k=1))
    assert gpc.diagnostics()['measurement_gaps'] == 0
    u_gap = gpc.compute(sample(model.delta_e_rad + 0.2, k=5))
    d = gpc.diagnostics()
    assert d['measurement_gap'] and d['measurement_gaps'] == 1 and d['rejected_samples'] == 1
    fresh = SmibGPC(model, warm_start=False)
    assert u_gap[0] == pytest.approx(fresh.compute(sample(model.delta_e_rad + 0.2))[0], abs=1e-6)
