"""The Chapter 4 controllers (and the bilinear STC) on the real grids: kundur_two_area (reference
machine 3, two TCSCs sharing bus 8) and ieee39 (reference machine 2, three TCSCs).

The design model for any reference machine and m TCSCs, the fast m-TCSC objective against the
reference Criterion and finite differences, the LQR for m inputs, the default weights, short closed
loops through the registry, the plant's fast paths for large cases against their reference paths,
and the ieee39 / Kundur CCT study (claims over the round-off ensemble's angle members).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tcsc_control.multimachine.coordinated import (DISSERTATION_U_SPAN, build_setup,
                                                   default_weights, resolve_weights)
from tcsc_control.multimachine.criterion import (DISSERTATION_WEIGHTS, Criterion, FastObjectiveM,
                                                 Weights)
from tcsc_control.interface import ControllerConfigError
from tcsc_control.registry import make_controller
from tcsc_sim.case import load_case
from tcsc_sim.events import Fault, Scenario
from tcsc_sim.grid.network import build_psp_network, initial_conditions
from tcsc_sim.simulator import make_simulator, run_closed_loop

GRIDS = ('kundur_two_area', 'ieee39')
#: a mild fault per grid, survived with and without control
MILD = {'kundur_two_area': Fault(bus=7, t_s=0.0, duration_s=0.05),
        'ieee39': Fault(bus=16, t_s=0.0, duration_s=0.05)}


def _sim(case, duration=1.0, events=()):
    return make_simulator(case, Scenario(events=tuple(events), duration_s=duration))


@pytest.fixture(scope='module')
def setups():
    return {c: build_setup(_sim(c)) for c in GRIDS}


# ----------------------------------------------------------------------------- design model
@pytest.mark.parametrize('case', GRIDS)
def test_design_model_uses_the_plants_relative_angles(case, setups):
    """δs = the plant's rel_angles_rad (δi - δref, non-reference machines in case order), and the
    model's Pe equals the PSP network's at random angles (the reference-first permutation)."""
    st = setups[case]
    c = load_case(case)
    sample = _sim(case).reset()
    assert np.array_equal(st.delta_s, sample.rel_angles_rad) or \
        np.allclose(st.delta_s, sample.rel_angles_rad, atol=1e-12)
    assert st.model.n == c.n_gen - 1 and st.model.m == len(c.tcscs)
    assert st.model.reference == c.reference
    net = build_psp_network(c, transconductances=True)
    E, _, _ = initial_conditions(c)
    net.E = E
    rng = np.random.default_rng(3)
    others = [i for i in range(c.n_gen) if i != c.reference]
    for _ in range(3):
        rel = st.delta_s + rng.normal(scale=0.2, size=st.model.n)
        u = rng.uniform(0.1, 0.4, size=st.model.m) * (st.u_max - st.u_min) + st.u_min
        full = np.zeros(c.n_gen)
        full[others] = rel
        ref = net.electrical_power(full + 0.3, u)[others]      # absolute angles: any common shift
        assert np.allclose(st.model.electrical_power(rel, u), ref, rtol=0, atol=1e-10)


@pytest.mark.parametrize('case', GRIDS)
def test_design_model_equilibrium_and_lqr(case, setups):
    st = setups[case]
    nxt = st.model.step(st.delta_s, st.delta_s, np.zeros(st.model.m))
    assert np.max(np.abs(nxt - st.delta_s)) < 1e-12
    assert st.lqr.F.shape == (st.model.m, 2 * st.model.n)
    assert np.max(np.abs(st.lqr.closed_loop_eigenvalues)) < 1.0
    # linearization (4.41) against central differences of the design model
    A, B = st.model.linearize(st.delta_s)
    eps = 1e-6
    n, m = st.model.n, st.model.m
    fd = np.zeros((n, m))
    for l in range(m):
        du = np.zeros(m)
        du[l] = eps
        fd[:, l] = (st.model.step(st.delta_s, st.delta_s, du)
                    - st.model.step(st.delta_s, st.delta_s, -du)) / (2 * eps)
    assert np.allclose(B[:n], fd, rtol=1e-5, atol=1e-10)


def test_kundur_tcscs_share_a_bus(setups):
    """7-8 and 8-9 share bus 8: three TCSC buses for two TCSCs."""
    st = setups['kundur_two_area']
    assert st.model.nT == 3 and st.model.m == 2


def test_reference_out_of_range_is_an_error():
    from tcsc_control.multimachine.design_model import DesignModel, DesignModelError

    c = load_case('kundur_two_area')
    net = build_psp_network(c)
    M = np.array([g.M for g in c.generators])
    with pytest.raises(DesignModelError, match='reference'):
        DesignModel.from_network(net, M, M * 0, M * 0, np.zeros(3), reference=7, pm='plant')


# ----------------------------------------------------------------------------- weights
def test_default_weights():
    c4 = load_case('four_machine')
    assert default_weights(3, c4.u_min, c4.u_max, 0) is DISSERTATION_WEIGHTS
    c = load_case('ieee39')
    w = default_weights(9, c.u_min, c.u_max, c.reference)
    assert w.v == (1.0,) * 9 and w.w == (100.0,) * 9
    span = c.u_max - c.u_min
    assert np.allclose(w.rho, 0.025 * (DISSERTATION_U_SPAN / span) ** 2, rtol=1e-14)
    # the rule gives the dissertation's rho on the dissertation's TCSC
    assert math.isclose(default_weights(3, c4.u_min, c4.u_max, 1).rho[0], 0.025, rel_tol=1e-12)
    k = load_case('kundur_two_area')
    wk = default_weights(3, k.u_min, k.u_max, k.reference)
    assert wk.v == (1.0, 1.0, 1.0) and len(wk.rho) == 2      # not the four-machine (1, 1, 10)


def test_resolve_weights_overrides():
    c = load_case('ieee39')
    w = resolve_weights(9, c.u_min, c.u_max, 1, v=2.0, w=[50.0] * 9, rho=0.1)
    assert w.v == (2.0,) * 9 and w.w == (50.0,) * 9 and w.rho == 0.1
    w = resolve_weights(9, c.u_min, c.u_max, 1, rho=[1.0, 2.0, 3.0])
    assert w.rho == (1.0, 2.0, 3.0)
    with pytest.raises(ControllerConfigError):
        resolve_weights(9, c.u_min, c.u_max, 1, rho=[1.0, 2.0])
    with pytest.raises(ControllerConfigError):
        resolve_weights(9, c.u_min, c.u_max, 1, v=[1.0, 2.0])
    with pytest.raises(ControllerConfigError):
        Weights(v=(1.0,), w=(1.0,), rho=(0.1, -1.0))


def test_per_tcsc_rho_in_the_lqr(setups):
    st = setups['ieee39']
    assert np.allclose(np.diag(st.lqr.R), st.weights.rho)


# ----------------------------------------------------------------------------- fast objective
@pytest.mark.parametrize('case', GRIDS + ('four_machine',))
@pytest.mark.parametrize('variant', ['nmpc', 'coordinated', 'constrained'])
def test_fast_objective_m_equals_criterion(case, variant):
    st = build_setup(_sim(case))
    lqr = None
    if variant != 'nmpc':
        tot = (st.u_min, st.u_max) if variant == 'constrained' else (None, None)
        lqr = st.lqr.absorbed(st.u_min, st.u_max, total_min=tot[0], total_max=tot[1])
    crit = Criterion(st.model, st.weights)
    fast = FastObjectiveM(st.model, st.weights, lqr)
    rng = np.random.default_rng(7)
    n, m = st.model.n, st.model.m
    for _ in range(3):
        dk = st.delta_s + rng.normal(scale=0.05, size=n)
        dkm1 = dk - rng.normal(scale=0.005, size=n)
        ref = np.tile(st.delta_s, (4, 1))
        U = (rng.uniform(0.2, 0.6, size=(4, m)) * (st.u_max - st.u_min) + st.u_min).reshape(-1)
        if lqr is not None:
            U = 0.01 * U
        J1, g1 = crit.cost_and_gradient(dk, dkm1, U, ref, lqr)
        fast.set_state(dk, dkm1, ref)
        J2, g2 = fast(U)
        assert abs(J1 - J2) <= 1e-12 * abs(J1)
        assert np.max(np.abs(g1 - g2)) <= 1e-11 * np.max(np.abs(g1))


@pytest.mark.parametrize('case', GRIDS)
def test_fast_objective_m_gradient_by_differences(case, setups):
    st = setups[case]
    fast = FastObjectiveM(st.model, st.weights)
    dk = st.delta_s + 0.03
    fast.set_state(dk, dk - 0.002, np.tile(st.delta_s, (3, 1)))
    U = np.tile(0.3 * st.u_max + 0.1 * st.u_min, 3)
    _, g = fast(U)
    eps = 1e-6 * np.tile(st.u_max - st.u_min, 3)
    fd = np.array([(fast(U + e)[0] - fast(U - e)[0]) / (2 * e[i])
                   for i, e in enumerate(np.diag(eps))])
    assert np.allclose(g, fd, rtol=1e-5, atol=1e-9 * np.max(np.abs(g)))


def test_fast_objective_m_value_and_its_kept_forward_pass(setups):
    """``value(u)`` is J of ``__call__(u)``; the forward pass it keeps serves only the same u and
    the same sample (a new set_state or another u recomputes)."""
    st = setups['ieee39']
    lqr = st.lqr.absorbed(st.u_min, st.u_max)
    dk = st.delta_s + 0.02 * np.cos(np.arange(st.model.n))
    ref = np.tile(st.delta_s, (4, 1))
    U = np.tile(0.004 * (st.u_max - st.u_min), 4)
    fresh = FastObjectiveM(st.model, st.weights, lqr)
    fresh.set_state(dk, dk - 0.002, ref)
    J0, g0 = fresh(U)
    f = FastObjectiveM(st.model, st.weights, lqr)
    f.set_state(dk, dk - 0.002, ref)
    assert f.value(U) == J0
    J1, g1 = f(U)
    assert J1 == J0 and np.array_equal(g1, g0)
    assert f.value(1.1 * U) != J0
    f.set_state(dk + 0.01, dk - 0.002, ref)                 # another sample, the same u
    J2, _ = f(U)
    other = FastObjectiveM(st.model, st.weights, lqr)
    other.set_state(dk + 0.01, dk - 0.002, ref)
    assert J2 == other(U)[0] and J2 != J0
    U2 = U.copy()
    assert f.value(U2) == J2
    U2[0] *= 2.0                                            # the caller reuses its array
    assert f(U2)[0] == other(U2)[0]


# ----------------------------------------------------------------------------- closed loops
@pytest.mark.parametrize('case', GRIDS)
@pytest.mark.parametrize('name', ['lqr', 'nmpc', 'coordinated', 'coordinated-switch'])
def test_controllers_run_on_the_real_grids(case, name):
    sim = _sim(case, 1.5, (MILD[case],))
    ctrl = make_controller(name, sim)
    tr = run_closed_loop(sim, ctrl)
    assert tr.stable
    assert np.all(tr.u_pu >= sim.u_min - 1e-12) and np.all(tr.u_pu <= sim.u_max + 1e-12)
    assert np.any(np.abs(tr.u_pu) > 0)
    assert not any(d.get('fallback') for d in tr.diagnostics)


def test_controllers_on_a_post_fault_topology():
    """Kundur, fault at 7 cleared by opening the parallel 7-8 circuit 2: the design follows the
    post-fault network (its equilibrium differs from the pre-fault one)."""
    ev = Fault(bus=7, t_s=0.0, duration_s=0.05, trip_line=(7, 8, '2'))
    sim = _sim('kundur_two_area', 2.0, (ev,))
    st = build_setup(sim)
    pre = build_setup(_sim('kundur_two_area'))
    assert np.max(np.abs(st.delta_s - pre.delta_s)) > 1e-3
    tr = run_closed_loop(sim, make_controller('coordinated', sim))
    assert tr.stable


def test_stc_runs_on_kundur():
    """The bilinear STC (Chapter 5) on the classical Kundur plant: three fourth-order identifiers
    on the relative angles (the Sec 5.9.4 settings), driving the first TCSC (7-8); the second
    stays at nominal. It runs and keeps synchronism after a tie-corridor fault."""
    from tcsc_control.study.chapter5_four_machine import STC_5_9_4_SETTINGS

    sim = _sim('kundur_two_area', 5.0, (MILD['kundur_two_area'],))
    settings = dict(STC_5_9_4_SETTINGS)
    settings['yref'] = [float(v) for v in sim.reset().rel_angles_rad]
    ctrl = make_controller('stc', sim, **settings)
    tr = run_closed_loop(sim, ctrl)
    assert tr.stable
    assert np.all(np.isfinite(tr.u_pu))
    assert np.any(tr.u_pu[:, 0] != 0) and np.all(tr.u_pu[:, 1] == 0)


# ----------------------------------------------------------------------------- plant fast paths
def test_large_case_sample_outputs_equal_the_list_path(monkeypatch):
    """From 8 machines Pe and the TCSC phasors are computed with numpy: equal to the plain-Python
    path (forced by raising the threshold) to round-off; the state trajectory is the same code."""
    import tcsc_sim.plants.classical_multimachine as cm

    scen = Scenario(events=(Fault(bus=16, t_s=0.0, duration_s=0.05),), duration_s=0.5)

    class Dither:
        def __init__(self, sim):
            self.sim, self.k = sim, 0

        def reset(self):
            self.k = 0

        def compute(self, s):
            self.k += 1
            return 0.1 * self.sim.u_max * np.sin(0.7 * self.k + np.arange(3))

        def diagnostics(self):
            return {}

    sim = make_simulator('ieee39', scen)
    a = run_closed_loop(sim, Dither(sim))
    monkeypatch.setattr(cm, '_LIST_OUTPUT_MAX_GEN', 100)
    sim = make_simulator('ieee39', scen)
    b = run_closed_loop(sim, Dither(sim))
    assert np.array_equal(a.rel_angles_rad, b.rel_angles_rad)
    assert np.allclose(a.electrical_power_pu, b.electrical_power_pu, rtol=0, atol=1e-12)
    assert np.allclose(a.tcsc_phasors, b.tcsc_phasors, rtol=0, atol=1e-12)


@pytest.mark.parametrize('case', GRIDS)
def test_closed_form_woodbury_equals_solve(case):
    import tcsc_sim.plants.classical_multimachine as cm

    sim = _sim(case)
    sim._reduced(sim._topo, np.zeros(sim.n_tcsc))
    model = sim._topo_models[sim._topo]
    u = 0.3 * sim.u_max + 0.2 * sim.u_min
    Y = model.at(u)[1]
    ju = 1j * u
    S = np.linalg.solve(np.eye(model.m) + ju[:, None] * model.C, np.diag(ju))
    assert np.allclose(Y, model.Y0 + model.P @ S @ model.Q, rtol=0, atol=1e-12 * np.abs(Y).max())
    assert np.allclose(cm._small_inverse([[1 + 2j, 3], [4j, 5]]),
                       np.linalg.inv([[1 + 2j, 3], [4j, 5]]), atol=1e-15)


# ----------------------------------------------------------------------------- the study
def test_study_registers_and_runs_kundur(capsys):
    from tcsc_control.study.cli import main

    code = main(['kundur-cct', '--faults', 'bus7_trip7-8:2', '--members', 'nominal', '--json',
                 '--no-figures', '--tolerance', '0.01', '--duration', '1.5'])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    row = out['summary']['bus7_trip7-8:2']
    assert set(out['controllers']) == {'none', 'lqr', 'coordinated'}
    assert row['none']['median'] > 0 and row['trip_line'] == '7-8:2'


def test_study_unknown_fault_is_exit_2(capsys):
    from tcsc_control.study.cli import main

    assert main(['ieee39-cct', '--faults', 'nope', '--no-figures']) == 2
    assert 'unknown fault' in capsys.readouterr().err


# ----------------------------------------------------------------------------- ensemble claims
def _verdicts(case, fault, clearing_s):
    """Stable? per controller (none, lqr, coordinated) per angle member at one clearing time."""
    from tcsc_control.study.real_grids import ANGLE_MEMBERS, FAULTS_FOR, _stable

    c = load_case(case)
    bus, trip = FAULTS_FOR(case)[fault]
    return {ctrl: [_stable(c, bus, trip, ctrl, {}, m, 3.0, clearing_s) for m in ANGLE_MEMBERS]
            for ctrl in ('none', 'lqr', 'coordinated')}


#: (fault, clearing time s, claim): the study's CCT table (docs/real-grids.md) — the coordinated
#: controller's CCT (a stable clearing time on the bisection lattice) at which the others lose
#: synchronism, in every angle member of the round-off ensemble
CCT_CLAIMS = [
    ('gen30', 0.494140625, 'coordinated above none and lqr'),
    ('gen35', 0.2578125, 'coordinated above none and lqr'),
    ('gen33', 0.234375, 'coordinated and lqr above none'),
]


@pytest.mark.slow
@pytest.mark.claims
@pytest.mark.parametrize('fault,clearing_s,what', CCT_CLAIMS)
def test_ieee39_cct_claims_over_the_ensemble(fault, clearing_s, what):
    v = _verdicts('ieee39', fault, clearing_s)
    assert all(v['coordinated']), v
    assert not any(v['none']), v
    if 'and lqr' in what and 'lqr above' not in what:
        assert not any(v['lqr']), v
    else:
        assert all(v['lqr']), v


@pytest.mark.slow
@pytest.mark.claims
def test_ieee39_gen39_control_lowers_the_cct():
    """At generator 39 (the New England equivalent, M = 1000 s, next to the 1-2 TCSC) the LQR and
    the coordinated controller *lower* the CCT: stable without control at 28.5 cycles, unstable
    with either, in every angle member."""
    v = _verdicts('ieee39', 'gen39', 28.5 / 60.0)
    assert all(v['none']) and not any(v['lqr']) and not any(v['coordinated']), v


@pytest.mark.slow
@pytest.mark.claims
def test_kundur_cct_claims_over_the_ensemble():
    """Kundur's tie corridor (docs/real-grids.md): both controllers raise the CCT far above no
    control; at bus 9 (8-9:2 opened) the coordinated controller is above the LQR, at bus 7 (7-8:2
    opened) below it — each in every angle member."""
    v9 = _verdicts('kundur_two_area', 'bus9_trip8-9:2', 0.3828125)        # 22.97 cycles
    assert all(v9['coordinated']) and not any(v9['lqr']) and not any(v9['none']), v9
    v7 = _verdicts('kundur_two_area', 'bus7_trip7-8:2', 0.33203125)       # 19.92 cycles
    assert all(v7['lqr']) and not any(v7['coordinated']) and not any(v7['none']), v7


@pytest.mark.parametrize('m', [1, 2, 3, 4, 5])
def test_compiled_woodbury_factors(m):
    """The objective kernel's [T | S] (adjugate up to m = 3, Gauss–Jordan beyond) equals
    woodbury.woodbury_factors and the numpy inverse; a singular I + diag(ju) C is reported."""
    from tcsc_control.multimachine.objective_kernel import _factors
    from tcsc_sim.grid.woodbury import woodbury_factors

    rng = np.random.default_rng(m)
    C = rng.normal(size=(m, m)) + 1j * rng.normal(size=(m, m))
    u = rng.uniform(-0.5, 0.5, size=m)
    out = np.zeros((m, 2 * m), complex)
    assert _factors(u, C, out)
    T = np.linalg.inv(np.eye(m) + np.diag(1j * u) @ C)
    assert np.allclose(out[:, :m], T, rtol=0, atol=1e-13 * np.abs(T).max())
    assert np.allclose(out[:, m:], T * (1j * u), rtol=0, atol=1e-13 * np.abs(T).max())
    assert np.allclose(out, woodbury_factors(u.tolist(), C.tolist()), rtol=0, atol=1e-13 * np.abs(T).max())
    # u with I + diag(ju) C singular: its first row zero (u_0 = 1 and C_00 = j, C_0k = 0)
    C[0, :] = 0.0
    C[0, 0] = 1j
    u[0] = 1.0
    assert not _factors(u, C, out)


def test_fast_objective_m_scaled_variables(setups):
    """set_scale: J(x ⊙ scale) and scale ⊙ ∇J, bit for bit the unscaled objective's."""
    st = setups['kundur_two_area']
    lqr = st.lqr.absorbed(st.u_min, st.u_max)
    dk = st.delta_s + 0.02
    ref = np.tile(st.delta_s, (4, 1))
    scale = st.u_max - st.u_min
    x = np.tile(0.003 * np.arange(1, st.model.m + 1), 4)
    plain = FastObjectiveM(st.model, st.weights, lqr)
    scaled = FastObjectiveM(st.model, st.weights, lqr)
    scaled.set_scale(scale)
    for f in (plain, scaled):
        f.set_state(dk, dk - 0.002, ref)
    J0, g0 = plain(x * np.tile(scale, 4))
    assert scaled.value(x) == J0
    J1, g1 = scaled(x)
    assert J1 == J0 and np.array_equal(g1, g0 * np.tile(scale, 4))
    with pytest.raises(ValueError, match='expected 4 steps'):
        scaled(x[:-1])


@pytest.mark.parametrize('case', GRIDS)
def test_compiled_minimization_equals_minimize_cdfp(case, setups):
    """FastObjectiveM.minimize (the unbounded CDFP in one compiled call) takes the iterates of
    minimize_cdfp over the same objective: same iterations, evaluations, restarts and status, u and
    f to round-off, from the identity and from a given H0, on 40 random states; its errors too."""
    from tcsc_control.minimizer import MinimizerError, minimize_cdfp
    from tcsc_control.multimachine.criterion import check_reference

    st = setups[case]
    fo = FastObjectiveM(st.model, st.weights, st.lqr.absorbed(st.u_min, st.u_max))
    fo.set_scale(st.u_max - st.u_min)
    rng = np.random.default_rng(7)
    n, m = st.model.n, st.model.m
    statuses = set()
    worst = 0.0
    for trial in range(40):
        dk = st.delta_s + rng.normal(0, 0.3, n)
        fo.set_state(dk, dk - rng.normal(0, 0.01, n), check_reference(st.delta_s, 4, n))
        x0 = rng.normal(0, 0.05, 4 * m)
        H0 = None if trial % 2 else np.diag(rng.uniform(0.2, 2.0, x0.size))
        max_iter = (10, 3, 50)[trial % 3]
        a = minimize_cdfp(fo, x0, max_iter=max_iter, tol=1e-5, H0=H0)
        b = fo.minimize(x0, max_iter=max_iter, tol=1e-5, H0=H0)
        assert ((a.iterations, a.evaluations, a.restarts, a.status, a.converged)
                == (b.iterations, b.evaluations, b.restarts, b.status, b.converged)), (trial, a, b)
        # round-off (the sums' order differs from numpy's BLAS), amplified over the iterations
        du = np.abs(b.u - a.u).max()
        worst = max(worst, du)
        assert du <= 1e-2 * 1e-5 and math.isclose(b.f, a.f, rel_tol=1e-10), (trial, du, a.f, b.f)
        statuses.add(b.status)
    assert {'converged', 'max_iter'} <= statuses
    print(f'{case}: largest |du| {worst:.2e}')
    with pytest.raises(MinimizerError, match='positive definite'):
        fo.minimize(x0, H0=-np.eye(x0.size))
    with pytest.raises(MinimizerError, match='u0 must be finite'):
        fo.minimize(np.full(x0.size, np.nan))
    with pytest.raises(ValueError, match='expected 4 steps'):
        fo.minimize(x0[:-1])
