"""Chapter 4 controllers: interface, bad input, fallback, constrained minimization (fast)."""
from __future__ import annotations

import numpy as np
import pytest

from tcsc_control.interface import Controller, ControllerConfigError, ControllerInputError
from tcsc_control.minimizer import minimize_cdfp
from tcsc_control.multimachine import nmpc as nmpc_module
from tcsc_control.multimachine.coordinated import build_setup
from tcsc_control.multimachine.criterion import FastObjective, check_reference
from tcsc_control.multimachine.nmpc import PredictiveController
from tcsc_control.registry import make_controller
from tcsc_sim.events import Fault, Scenario
from tcsc_sim.sample import Sample
from tcsc_sim.simulator import make_simulator

#: the ±0.5 p.u. (and wider) ranges of the first package version over-compensate most lines; the
#: network-algebra and location tests below keep them on purpose (tcsc_sim.grid.tcsc_rating)
LEGACY = 'legacy ±0.5 p.u. range, network algebra / location test'

NAMES = ['lqr', 'nmpc', 'coordinated', 'coordinated-switch', 'coordinated-lyapunov',
         'coordinated-reference']


@pytest.fixture(scope='module')
def sim():
    return make_simulator('four_machine', Scenario(events=(Fault.cycles(3, 3),), duration_s=2.0))


@pytest.fixture(scope='module')
def sim67():
    """The first version's TCSC (line 6-7, u in [-0.5, 0.5]): for the tests pinned to its range."""
    return make_simulator('four_machine_tcsc67', Scenario(events=(Fault.cycles(3, 3),), duration_s=2.0))


@pytest.fixture(scope='module')
def setup(sim):
    return build_setup(sim)


def _sample(k: int, angles, t=None) -> Sample:
    return Sample(k=k, t_s=k / 60 if t is None else t, rel_angles_rad=np.asarray(angles, float),
                  speeds_pu=np.ones(4), tcsc_phasors=np.zeros((1, 4)), u_pu=np.zeros(1))


@pytest.mark.parametrize('name', NAMES)
def test_registry_controllers_follow_the_interface(sim, setup, name):
    ctrl = make_controller(name, sim)
    assert isinstance(ctrl, Controller)
    ctrl.reset()
    ds = setup.delta_s
    u = ctrl.compute(_sample(0, ds + np.array([0.05, -0.08, 0.1])))
    assert u.shape == (1,) and np.all(np.isfinite(u)) and -0.5 <= u[0] <= 0.5
    diag = ctrl.diagnostics()
    for key in ('solve_time_ms', 'iterations', 'active_constraints', 'fallback', 'fallback_reason'):
        assert key in diag
    with pytest.raises(ControllerInputError):
        ctrl.compute(_sample(1, [np.nan, 0.0, 0.0]))
    with pytest.raises(ControllerInputError):
        ctrl.compute(_sample(1, [0.0, 0.0]))


def test_at_equilibrium_every_controller_is_quiet(sim, setup):
    for name in NAMES:
        ctrl = make_controller(name, sim)
        for k in range(3):
            u = ctrl.compute(_sample(k, setup.delta_s))
            assert abs(u[0]) < 1e-9, name


def test_bad_configuration(sim, setup):
    with pytest.raises(ControllerConfigError):
        make_controller('nmpc', sim, horizon=0)
    with pytest.raises(ControllerConfigError):
        make_controller('coordinated', sim, horizon=2.5)
    with pytest.raises(ControllerConfigError):
        make_controller('nmpc', sim, max_iter=0)
    with pytest.raises(ControllerConfigError):
        make_controller('nmpc', sim, mode='projected')
    with pytest.raises(ControllerConfigError):
        make_controller('nmpc', sim, gain=3)
    with pytest.raises(ControllerConfigError):
        make_controller('nmpc', sim, v=(1.0, 1.0))
    with pytest.raises(ControllerConfigError):
        PredictiveController(setup.model, setup.weights, delta_s=setup.delta_s, u_min=-0.5,
                             u_max=0.5, reference=np.zeros(4))
    with pytest.raises(ControllerConfigError):
        PredictiveController(setup.model, setup.weights, delta_s=setup.delta_s, u_min=0.5,
                             u_max=-0.5)
    with pytest.raises(ControllerConfigError):
        PredictiveController(setup.model, setup.weights, delta_s=setup.delta_s, u_min=-0.5,
                             u_max=0.5, absorb_lqr=True)
    bad_ref = PredictiveController(setup.model, setup.weights, delta_s=setup.delta_s, u_min=-0.5,
                                   u_max=0.5, reference=lambda k, M, d: np.zeros((M, 2)))
    with pytest.raises(ControllerConfigError):
        bad_ref.compute(_sample(0, setup.delta_s))


@pytest.mark.parametrize('tol', [-1.0, 0.0, float('nan'), float('inf'), 'x', True])
def test_bad_tolerance_rejected_at_construction(sim, tol):
    """A bad tol used to build fine and then make every sample fall back to the LQR."""
    for name in ('nmpc', 'coordinated', 'coordinated-switch'):
        with pytest.raises(ControllerConfigError, match='tol'):
            make_controller(name, sim, tol=tol)


def test_non_finite_bounds_and_reference_rejected(setup):
    from tcsc_control.multimachine.lqr import LQRController

    kw = dict(delta_s=setup.delta_s)
    for lo, hi in ((np.nan, 0.5), (-0.5, np.nan), (-np.inf, 0.5), (-0.5, np.inf)):
        with pytest.raises(ControllerConfigError, match='finite|NaN'):
            PredictiveController(setup.model, setup.weights, u_min=lo, u_max=hi, **kw)
    for lo, hi in ((np.nan, 0.5), (-0.5, np.nan)):
        with pytest.raises(ControllerConfigError, match='NaN'):
            LQRController(setup.lqr, lo, hi)
    # the unsaturated linear law stays available (linear delay analysis)
    free = LQRController(setup.lqr, -np.inf, np.inf)
    dk = setup.delta_s + 0.1
    assert np.allclose(free.compute(_sample(0, dk)), free.command(dk, dk))
    with pytest.raises(ControllerConfigError, match='u_min must be < u_max'):
        LQRController(setup.lqr, 0.5, -0.5)
    with pytest.raises(ControllerConfigError, match='reference must be finite'):
        PredictiveController(setup.model, setup.weights, u_min=-0.5, u_max=0.5,
                             reference=np.full(3, np.nan), **kw)
    with pytest.raises(ControllerConfigError, match='reference must have shape'):
        PredictiveController(setup.model, setup.weights, u_min=-0.5, u_max=0.5,
                             reference=np.zeros((2, 3)), **kw)
    with pytest.raises(ControllerConfigError, match='delta_s must be finite'):
        PredictiveController(setup.model, setup.weights, u_min=-0.5, u_max=0.5,
                             delta_s=np.full(3, np.nan))
    nan_ref = PredictiveController(setup.model, setup.weights, u_min=-0.5, u_max=0.5,
                                   reference=lambda k, M, d: np.full((M, 3), np.nan), **kw)
    with pytest.raises(ControllerConfigError, match='reference must be finite'):
        nan_ref.compute(_sample(0, setup.delta_s))


@pytest.mark.parametrize('name,source', [('coordinated', 'lqr'), ('nmpc', 'lqr')])
def test_minimizer_failure_falls_back_to_lqr(sim, setup, monkeypatch, name, source):
    ctrl = make_controller(name, sim)
    dk = setup.delta_s + np.array([0.002, -0.001, 0.003])

    def broken(*args, **kwargs):
        raise FloatingPointError('injected')

    monkeypatch.setattr(nmpc_module, 'minimize_cdfp', broken)
    u = ctrl.compute(_sample(0, dk))
    d = ctrl.diagnostics()
    assert d['fallback'] is True and 'injected' in d['fallback_reason'] and d['source'] == source
    expected = np.clip(-setup.lqr.F @ np.concatenate([dk - setup.delta_s, dk - setup.delta_s]),
                       -0.5, 0.5)
    assert np.allclose(u, expected)


def test_non_finite_solution_falls_back_to_nominal_without_lqr(sim, setup, monkeypatch):
    ctrl = PredictiveController(setup.model, setup.weights, delta_s=setup.delta_s,
                                u_min=-0.5, u_max=0.5)
    real = nmpc_module.minimize_cdfp

    def nan_result(*args, **kwargs):
        res = real(*args, **kwargs)
        res.u[:] = np.nan
        return res

    monkeypatch.setattr(nmpc_module, 'minimize_cdfp', nan_result)
    u = ctrl.compute(_sample(0, setup.delta_s + 0.01))
    d = ctrl.diagnostics()
    assert d['fallback'] and d['source'] == 'nominal' and u[0] == 0.0


def test_constrained_minimization_stays_feasible_and_releases(setup):
    """Active-set projection (4.63)-(4.72) on the NMPC criterion: every evaluated iterate within
    the bounds, a bound activated and the most-negative-multiplier release exercised."""
    fast = FastObjective(setup.model, setup.weights)
    ds = setup.delta_s
    dk = ds + np.array([0.3, 0.25, 0.4])
    fast.set_state(dk, dk - np.array([0.0, 0.01, 0.02]), check_reference(ds, 4, 3))
    seen = []

    def fun(u):
        seen.append(np.array(u, copy=True))
        return fast(u)

    free = minimize_cdfp(fast, np.zeros(4), max_iter=50)
    lo, hi = -0.05, 0.05
    assert np.any(free.u < lo) or np.any(free.u > hi)      # the bounds do bind
    # start at the bound opposite to where the optimum wants to go: the release rule must act
    u0 = np.where(free.u > 0, lo, hi)
    res = minimize_cdfp(fun, u0, lower=lo, upper=hi, max_iter=50)
    assert all(np.all(s >= lo - 1e-12) and np.all(s <= hi + 1e-12) for s in seen)
    assert res.releases >= 1
    assert np.sum(res.active_lower) + np.sum(res.active_upper) >= 1
    assert res.f <= fun(np.clip(free.u, lo, hi))[0] + 1e-9


def test_constrained_controller_respects_shifted_bounds(sim, setup):
    ctrl = make_controller('coordinated', sim, mode='constrained')
    u = ctrl.compute(_sample(0, setup.delta_s + np.array([0.2, -0.1, 0.3])))
    d = ctrl.diagnostics()
    assert -0.5 - 1e-12 <= d['u_unclipped'] <= 0.5 + 1e-12
    assert d['clipped'] is False and -0.5 <= u[0] <= 0.5
    # the predictions use only commands the plant can get: the total uN + uL is saturated at
    # every predicted step, and the first (applied) step is exact
    a = ctrl._absorbed
    assert a.total_min is not None
    uN = ctrl._u_prev
    d0 = setup.delta_s + np.array([0.2, -0.1, 0.3])
    pred = setup.model.predict(d0, d0, uN, a)
    assert np.all(pred.u >= -0.5 - 1e-12) and np.all(pred.u <= 0.5 + 1e-12)
    assert pred.u[0, 0] == pytest.approx(u[0], abs=1e-12)


def test_constrained_coordinated_first_step_bounds(sim, sim67):
    """Bounds on uN: first step u_min - uL_k .. u_max - uL_k, later steps ±(u_max - u_min).
    The pinned numbers are for the u in [-0.5, 0.5] of the TCSC on 6-7 (four_machine_tcsc67); the
    default's asymmetric [-0.5, 1/3] separates u_max - u_min from 2 u_max."""
    ctrl = make_controller('coordinated', sim67, mode='constrained')
    uL = np.array([0.3])
    lo, hi = ctrl._bounds(uL, 4)
    assert np.allclose(lo, [-0.8, -1.0, -1.0, -1.0]) and np.allclose(hi, [0.2, 1.0, 1.0, 1.0])
    plain = make_controller('nmpc', sim67, mode='constrained')
    lo, hi = plain._bounds(np.zeros(1), 4)
    assert np.allclose(lo, -0.5) and np.allclose(hi, 0.5)
    # the default (line 3-7, u in [-0.5, 1/3]): span 5/6
    lo, hi = make_controller('coordinated', sim, mode='constrained')._bounds(uL, 4)
    assert np.allclose(lo, [-0.8, -5 / 6, -5 / 6, -5 / 6])
    assert np.allclose(hi, [1 / 3 - 0.3, 5 / 6, 5 / 6, 5 / 6])
    lo, hi = make_controller('nmpc', sim, mode='constrained')._bounds(np.zeros(1), 4)
    assert np.allclose(lo, -0.5) and np.allclose(hi, 1 / 3)


def test_warm_start_and_shrinking_horizon(sim, setup):
    ctrl = make_controller('nmpc', sim, horizon=4, horizon_policy='shrinking')
    horizons = []
    d = setup.delta_s + np.array([0.1, 0.05, 0.2])
    for k in range(6):
        ctrl.compute(_sample(k, d + 0.001 * k))
        horizons.append(ctrl.diagnostics()['horizon'])
    assert horizons == [4, 3, 2, 1, 1, 1]
    ctrl.reset()
    ctrl.compute(_sample(0, d))
    assert ctrl.diagnostics()['horizon'] == 4
    fixed = make_controller('nmpc', sim)
    fixed.compute(_sample(0, d))
    prev = fixed._u_prev.copy()
    guess = fixed._initial_guess(4)
    assert np.allclose(guess, np.r_[prev[1:], prev[-1]])


def test_switching_policies(sim, setup):
    ctrl = make_controller('coordinated-switch', sim, switch_time_s=0.05)
    d = setup.delta_s + np.array([0.02, -0.01, 0.03])
    sources = []
    for k in range(6):
        ctrl.compute(_sample(k, d))
        sources.append(ctrl.diagnostics()['source'])
    assert sources[:3] == ['nmpc'] * 3 and sources[3:] == ['lqr'] * 3
    lyap = make_controller('coordinated-lyapunov', sim, level=1e-3)
    far = setup.delta_s + 0.3
    lyap.compute(_sample(0, far))
    assert lyap.diagnostics()['switched'] is False
    lyap.compute(_sample(1, setup.delta_s + 1e-4))      # X = [near; far]: V still large
    assert lyap.diagnostics()['switched'] is False
    lyap.compute(_sample(2, setup.delta_s + 1e-4))
    assert lyap.diagnostics()['switched'] is True and lyap.diagnostics()['source'] == 'lqr'
    lyap.reset()
    lyap.compute(_sample(0, far))
    assert lyap.diagnostics()['switched'] is False


def test_two_tcscs_numpy_path():
    """m = 2 (the default TCSC in line 3-7 and one in 4-8): exact gradient and a controller step,
    numpy path."""
    from tcsc_control.multimachine.criterion import Criterion
    from tcsc_sim.case import load_case
    from tcsc_sim.grid.multimachine_case import Tcsc

    case = load_case('four_machine')
    case2 = case.with_tcscs([case.tcscs[0], Tcsc(line=(4, 8), u_min=-0.5, u_max=0.5,
                                                 allow_overcompensation=LEGACY)])
    sim2 = make_simulator(case2, Scenario(events=(Fault.cycles(3, 3),), duration_s=1.0))
    st = build_setup(sim2)
    assert st.model.m == 2 and st.lqr.F.shape == (2, 6)
    crit = Criterion(st.model, st.weights)
    ds = st.delta_s
    dk, dkm1 = ds + np.array([0.1, -0.2, 0.3]), ds + np.array([0.09, -0.18, 0.29])
    u = np.array([0.1, -0.2, 0.3, 0.05, -0.1, 0.2])
    lqr = st.lqr.absorbed(st.u_min, st.u_max)
    f, g = crit.cost_and_gradient(dk, dkm1, u, ds, lqr)
    fd = np.array([(crit.cost(dk, dkm1, u + 1e-6 * e, ds, lqr) - crit.cost(dk, dkm1, u - 1e-6 * e, ds, lqr))
                   / 2e-6 for e in np.eye(6)])
    assert np.max(np.abs(g - fd)) <= 1e-6 * np.max(np.abs(g))
    ctrl = make_controller('coordinated', sim2, horizon=3)
    out = ctrl.compute(_sample(0, dk))
    assert out.shape == (2,) and np.all(np.abs(out) <= 0.5)


def test_sample_index_duplicate_older_and_gap(sim, setup):
    """δ_{k-1} must be the angle one sample before: a duplicate or older k is refused (state
    unchanged), a gap re-seeds δ_{k-1} := δ_k and is counted (measurement_gaps)."""
    ds = setup.delta_s
    traj = [ds + np.array([0.05, -0.02, 0.1]) + 0.03 * k * np.array([1, 0.5, 1]) for k in range(4)]
    for name in ('lqr', 'coordinated', 'nmpc', 'coordinated-switch'):
        ref = make_controller(name, sim)
        us = [ref.compute(_sample(k, a))[0] for k, a in enumerate(traj)]
        ctrl = make_controller(name, sim)
        ctrl.compute(_sample(0, traj[0]))
        ctrl.compute(_sample(1, traj[1]))
        with pytest.raises(ControllerInputError, match='duplicate'):
            ctrl.compute(_sample(1, traj[1]))
        with pytest.raises(ControllerInputError, match='older'):
            ctrl.compute(_sample(0, traj[0]))
        assert ctrl.compute(_sample(2, traj[2]))[0] == pytest.approx(us[2], abs=1e-9), name
        d = ctrl.diagnostics()
        assert d['measurement_gaps'] == 0 and d['rejected_samples'] == 2 and not d['measurement_gap']
        # gap k = 2 -> 4: δ_{k-1} := δ_k, i.e. the same command as a fresh controller at rest
        u_gap = ctrl.compute(_sample(4, traj[3]))[0]
        d = ctrl.diagnostics()
        assert d['measurement_gap'] and d['measurement_gaps'] == 1, name
        if name == 'lqr':
            fresh = make_controller(name, sim)
            assert u_gap == pytest.approx(fresh.compute(_sample(0, traj[3]))[0], abs=1e-12)
        ctrl.reset()
        assert ctrl.compute(_sample(0, traj[0]))[0] == pytest.approx(us[0], abs=1e-9)
    lqr = make_controller('lqr', sim)
    with pytest.raises(ControllerInputError, match='integer'):
        lqr.compute(_sample(1.5, traj[0]))


def test_gap_would_have_shifted_the_lqr_part_by_pu(setup):
    """Why: with the LQR's ~50-70 p.u./rad gains on δ_k - δ_{k-1}, treating δ_{k-2} as δ_{k-1}
    moves the unclipped LQR command by several p.u. for a 1 rad/s swing."""
    from tcsc_control.multimachine.lqr import LQRController

    c = LQRController(setup.lqr, -np.inf, np.inf)
    step = np.full(3, 1.0 / 60)                      # 1 rad/s relative speed: 1/60 rad per sample
    d0 = setup.delta_s
    right = c.command(d0 + 2 * step, d0 + step)
    wrong = c.command(d0 + 2 * step, d0)
    assert np.max(np.abs(wrong - right)) > 0.5       # more than the whole TCSC range
