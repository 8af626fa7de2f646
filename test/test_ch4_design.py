"""Chapter 4 design model, sensitivities, criterion, LQR and delay analysis (fast)."""
from __future__ import annotations

import numpy as np
import pytest

from test_ch4_support import D, M, appendix_b_network
from tcsc_control.interface import ControllerConfigError
from tcsc_control.multimachine.criterion import (DISSERTATION_WEIGHTS, Criterion, FastObjective,
                                                 Weights, check_reference, state_weight)
from tcsc_control.multimachine.delay import (augmented_matrix, delayed_feedback_stability,
                                             split_gain_by_delay)
from tcsc_control.multimachine.design_model import AbsorbedLQR, DesignModel, DesignModelError
from tcsc_control.multimachine.lqr import design_lqr

H = 1.0 / 60.0


@pytest.fixture(scope='module')
def net():
    return appendix_b_network()


def _model(net, **kw) -> DesignModel:
    Y1, Y2, Y3, Y4, F, E, dabs, Pm = net
    return DesignModel(Y1, Y2, Y3, Y4, F, E, M, D, Pm, h_s=H, delta_eq=(dabs - dabs[0])[1:], **kw)


def _eq(net):
    dabs = net[6]
    return (dabs - dabs[0])[1:]


def test_coefficients_and_literal_46(net):
    """(4.6): a_ij, b_ij, c_i as printed; -κ Pe equals Σ_j b_ij V_j sin(δ_i - θ_j) for G = 0."""
    mdl = _model(net, pm='plant')
    Mi, Di = M[1:], D[1:]
    a0 = 1 / H ** 2 + Di / (Mi * H)
    assert np.allclose(mdl.a1, -(-2 / H ** 2 - Di / (Mi * H)) / a0, rtol=1e-14)
    assert np.allclose(mdl.a2, -(1 / H ** 2) / a0, rtol=1e-14)
    assert np.allclose(mdl.c, 377 * net[7][1:] / Mi / a0, rtol=1e-14)
    rng = np.random.default_rng(1)
    d = _eq(net) + rng.normal(0, 0.3, 3)
    u = np.array([0.3])
    V = mdl.tcsc_phasors(d, u)
    b = -377 * net[5][1:, None] * mdl.Y2[1:].imag / Mi[:, None] / a0[:, None]
    literal = (b * np.abs(V)[None] * np.sin(d[:, None] - np.angle(V)[None])).sum(axis=1)
    assert np.allclose(-mdl.kappa * mdl.electrical_power(d, u), literal, rtol=1e-12, atol=1e-15)


def test_phasors_satisfy_47_48(net):
    """The direct solve satisfies the four real constraint equations (4.7)-(4.8) (G = 0)."""
    mdl = _model(net)
    d = _eq(net) + np.array([0.2, -0.4, 0.6])
    u = 0.37
    V = mdl.tcsc_phasors(d, [u])
    Vm, th = np.abs(V), np.angle(V)
    dfull = np.concatenate(([0.0], d))
    B3, B4, Fr = mdl.Y3.imag, mdl.Y4_0.imag, mdl.F[0]
    for p in range(2):
        r47 = (np.sum(mdl.E * -B3[p] * np.sin(dfull)) + np.sum(Vm * -B4[p] * np.sin(th))
               - u * np.sum(Vm * Fr[p] * np.sin(th)))
        r48 = (np.sum(mdl.E * B3[p] * np.cos(dfull)) + np.sum(Vm * B4[p] * np.cos(th))
               + u * np.sum(Vm * Fr[p] * np.cos(th)))
        assert abs(r47) < 1e-12 and abs(r48) < 1e-12


def test_simulator_network_gives_same_design_model(net):
    """helper-independent construction (test support, TCSC in line 6-7) == tcsc_sim.grid.network's PSP
    partition of the same placement (four_machine_tcsc67)."""
    from tcsc_sim.case import load_case
    from tcsc_sim.grid.network import build_psp_network

    n2 = build_psp_network(load_case('four_machine_tcsc67'))
    for a, b in zip(net[:4], (n2.Yr1, n2.Yr2, n2.Yr3, n2.Yr4_0)):
        assert np.allclose(a, b, atol=2e-4)   # load admittances: printed vs re-solved bus voltages
    # Yr1 is diagonal for the TCSC in line 6-7: the text's diagonal-only (2.63) is exact here
    assert np.allclose(n2.Yr1, np.diag(np.diag(n2.Yr1)))


@pytest.mark.parametrize('opts', [dict(), dict(transconductances=True)])
@pytest.mark.parametrize('with_lqr', [None, 'free', 'saturating', 'total'])
def test_gradient_matches_finite_differences(net, opts, with_lqr):
    """(4.28) through the exact sensitivities (4.23)-(4.26) vs central differences, 1e-6 relative."""
    mdl = _model(net, **opts)
    crit = Criterion(mdl, DISSERTATION_WEIGHTS)
    rng = np.random.default_rng(7)
    ds = _eq(net)
    for trial in range(4):
        dk = ds + rng.normal(0, 0.4, 3)
        dkm1 = dk - rng.normal(0, 0.03, 3)
        u = rng.uniform(-0.6, 0.6, 4)
        lqr = None
        if with_lqr == 'free':
            lqr = AbsorbedLQR(rng.normal(0, 0.5, (1, 3)), rng.normal(0, 0.5, (1, 3)), ds)
        elif with_lqr == 'saturating':
            lqr = AbsorbedLQR(rng.normal(0, 0.8, (1, 3)), rng.normal(0, 0.8, (1, 3)), ds,
                              np.array([-0.5]), np.array([0.5]))
        elif with_lqr == 'total':      # constrained mode: the total uN + uL saturates as well
            lqr = AbsorbedLQR(rng.normal(0, 0.8, (1, 3)), rng.normal(0, 0.8, (1, 3)), ds,
                              np.array([-0.5]), np.array([0.5]), np.array([-0.5]), np.array([0.5]))
        f, g = crit.cost_and_gradient(dk, dkm1, u, ds, lqr)
        eps = 1e-6
        fd = np.array([(crit.cost(dk, dkm1, u + eps * e, ds, lqr)
                        - crit.cost(dk, dkm1, u - eps * e, ds, lqr)) / (2 * eps) for e in np.eye(4)])
        assert np.max(np.abs(g - fd)) <= 1e-6 * np.max(np.abs(g)) + 1e-9
        fast = FastObjective(mdl, DISSERTATION_WEIGHTS, lqr)
        fast.set_state(dk, dkm1, check_reference(ds, 4, 3))
        f2, g2 = fast(u)
        assert f2 == pytest.approx(f, rel=1e-12)
        assert np.allclose(g2, g, rtol=1e-10, atol=1e-12)


def test_gradient_on_faulted_network():
    """Sensitivities on the fault-on network (generator-3 terminal grounded), vs differences.
    TCSC in line 6-7 (four_machine_tcsc67): with the default's TCSC in line 3-7 this fault grounds
    a TCSC bus, which drops out of the kept buses, and the design model (2m TCSC phasors) does not
    represent that network."""
    from tcsc_sim.case import load_case
    from tcsc_sim.grid.network import build_psp_network, initial_conditions

    case = load_case('four_machine_tcsc67')
    E, dabs, Pm = initial_conditions(case)
    nf = build_psp_network(case, faulted_bus=3)
    ds = (dabs - dabs[0])[1:]
    mdl = DesignModel.from_network(nf, M, D, Pm, ds, h_s=H, transconductances=True, pm='plant')
    crit = Criterion(mdl, DISSERTATION_WEIGHTS)
    dk, dkm1, u = ds + 0.2, ds + 0.18, np.array([0.1, -0.3, 0.5, 0.2])
    f, g = crit.cost_and_gradient(dk, dkm1, u, ds)
    fd = np.array([(crit.cost(dk, dkm1, u + 1e-6 * e, ds) - crit.cost(dk, dkm1, u - 1e-6 * e, ds))
                   / 2e-6 for e in np.eye(4)])
    assert np.max(np.abs(g - fd)) <= 1e-6 * np.max(np.abs(g))


def test_sensitivities_causal_and_xi_polar(net):
    """Λ is zero before the control acts; ξ (4.26) in polar form equals differences of V, θ."""
    mdl = _model(net)
    ds = _eq(net)
    dk, dkm1, u = ds + 0.1, ds + 0.09, np.array([0.2, -0.1, 0.3])
    _, Lam = mdl.sensitivities(dk, dkm1, u)
    for j in range(3):
        assert np.all(Lam[:j + 1, :, j, 0] == 0.0)
        assert np.any(Lam[j + 1:, :, j, 0] != 0.0)
    _, _, V, Xi = mdl.step_jacobians(dk, np.array([0.2]))
    xi_u = mdl.polar_xi(V, Xi[:, 3])
    eps = 1e-7
    Vp, Vm = mdl.tcsc_phasors(dk, [0.2 + eps]), mdl.tcsc_phasors(dk, [0.2 - eps])
    fd = np.concatenate([(np.abs(Vp) - np.abs(Vm)) / (2 * eps), (np.angle(Vp) - np.angle(Vm)) / (2 * eps)])
    assert np.allclose(xi_u, fd, rtol=1e-6, atol=1e-9)


def test_prediction_uses_only_measured_angles(net):
    """(4.20): predictions start from δ_k, δ_{k-1}; one step equals DesignModel.step."""
    mdl = _model(net)
    ds = _eq(net)
    pred = mdl.predict(ds + 0.05, ds + 0.04, [0.1, 0.0])
    assert np.allclose(pred.delta[1], mdl.step(ds + 0.05, ds + 0.04, np.array([0.1])))
    assert np.allclose(pred.delta[2], mdl.step(pred.delta[1], pred.delta[0], np.array([0.0])))
    # at the (balanced) equilibrium with u = 0 the model stays put
    rest = mdl.predict(ds, ds, np.zeros(5))
    assert np.max(np.abs(rest.delta - ds)) < 1e-12


def test_g0_model_has_wrong_control_sign(net):
    """Why the factories keep G by default: the G = 0 design model predicts the opposite sign of
    the TCSC's effect on δ4 from the model with transconductances (the plant's network)."""
    ds = _eq(net)
    g0, full = _model(net), _model(net, transconductances=True)
    A0, B0 = g0.linearize(ds)
    A1, B1 = full.linearize(ds)
    assert B0[2, 0] * B1[2, 0] < 0          # generator 4: opposite sign
    assert abs(B0[0, 0]) < 0.1 * abs(B1[0, 0])   # generator 2: the G = 0 model barely moves it
    # the balanced mechanical powers of the G = 0 model are far from the plant's
    # (the 0.5 threshold is a regression pin: value produced by this code at commit 2204c10, not
    # an independent result; the 1e-3 side is checked against the printed generation below)
    assert abs(g0.Pm[1] - net[7][2]) > 0.5 and abs(full.Pm[1] - net[7][2]) < 1e-3
    # Independent check: net[7] is the printed Appendix B generation (S_GEN), and with G the
    # balanced Pm of all three controlled machines equal it to 1e-3 (printed load data).
    from test_ch4_support import S_GEN
    assert np.allclose(full.Pm, np.real(S_GEN)[1:], atol=1e-3)
    assert np.allclose(net[7], np.real(S_GEN), atol=1e-12)


def test_open_loop_step_plant_vs_design_model():
    """The one direct check that u has the same meaning (sign, size) in the plant and in the
    controllers' prediction model: +0.1 p.u. held for 1 s from the equilibrium, TCSC in line 6-7
    (four_machine_tcsc67, the placement the pins were produced for). Plant (with its
    own integration): δ2, δ3, δ4 move +4.98°, -1.36°, +2.82°; the default design model (with G)
    +4.78°, -1.53°, +2.64° (within 0.25°); the text's G = 0 model -2.14°, -4.51°, -3.30°: the
    signs of δ2 and δ4 wrong."""
    from tcsc_control.multimachine.coordinated import build_setup
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator

    sim = make_simulator('four_machine_tcsc67', Scenario(duration_s=1.0))
    d0 = np.array(sim.reset().rel_angles_rad)
    n = int(round(1.0 / sim.h_s))
    for _ in range(n):
        s = sim.step(np.array([0.1]))
    plant = np.degrees(np.array(s.rel_angles_rad) - d0)
    # regression pin: value produced by this code at commit 2204c10, not an independent result
    assert np.allclose(plant, [4.98, -1.36, 2.82], atol=0.01)
    st = build_setup(sim)
    model = np.degrees(st.model.predict(st.delta_s, st.delta_s, np.full(n, 0.1)).delta[-1] - st.delta_s)
    # regression pin: value produced by this code at commit 2204c10, not an independent result
    assert np.allclose(model, [4.78, -1.53, 2.64], atol=0.01)
    assert np.all(np.sign(model) == np.sign(plant)) and np.max(np.abs(model - plant)) < 0.25
    g0 = build_setup(sim, transconductances=False)
    m0 = np.degrees(g0.model.predict(g0.delta_s, g0.delta_s, np.full(n, 0.1)).delta[-1] - g0.delta_s)
    # regression pin: value produced by this code at commit 2204c10, not an independent result
    assert np.allclose(m0, [-2.14, -4.51, -3.30], atol=0.01)
    assert np.sign(m0[0]) != np.sign(plant[0]) and np.sign(m0[2]) != np.sign(plant[2])


def test_state_weight_matches_431():
    Q = state_weight(DISSERTATION_WEIGHTS)
    expected = np.diag([101.0, 101.0, 110.0, 100.0, 100.0, 100.0])
    for i in range(3):
        expected[i, 3 + i] = expected[3 + i, i] = -100.0
    assert np.array_equal(Q, expected)
    assert np.all(np.linalg.eigvalsh(Q) > 0)


def test_criterion_equals_state_form_432(net):
    """(4.19) == (4.32) with Q of (4.31) (constant reference)."""
    mdl = _model(net)
    ds = _eq(net)
    crit = Criterion(mdl, DISSERTATION_WEIGHTS)
    u = np.array([0.1, 0.2, -0.3, 0.0])
    dk, dkm1 = ds + 0.1, ds + 0.12
    pred = mdl.predict(dk, dkm1, u)
    Q = state_weight(DISSERTATION_WEIGHTS)
    J = 0.0
    for j in range(1, 5):
        X = np.concatenate([pred.delta[j] - ds, pred.delta[j - 1] - ds])
        J += 0.5 * X @ Q @ X + 0.5 * 0.025 * u[j - 1] ** 2
    # (4.32) differs from (4.19) by the constant ½ Σ v (δ_{k} ...) bookkeeping: here exactly
    # the V term on Y_{k+j} and the W term on the consecutive difference regroup into Q.
    assert crit.cost(dk, dkm1, u, ds) == pytest.approx(J, rel=1e-12)


def test_lqr_riccati_and_linearization(net):
    mdl = _model(net, transconductances=True)
    ds = _eq(net)
    des = design_lqr(mdl, ds, DISSERTATION_WEIGHTS)
    A, B, Q, R, P, F = des.A, des.B, des.Q, des.R, des.P, des.F
    resid = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) + Q
    assert np.max(np.abs(resid)) < 1e-6 * np.max(np.abs(P))
    assert np.max(np.abs(des.closed_loop_eigenvalues)) < 1.0
    assert F.shape == (1, 6) and np.allclose(np.hstack([des.Fa, des.Fb]), F)
    # A, B against differences of the nonlinear one-step map
    eps = 1e-7
    X0 = np.concatenate([ds, ds])
    for c in range(6):
        dX = np.zeros(6)
        dX[c] = eps
        p = mdl.step((X0 + dX)[:3], (X0 + dX)[3:], np.zeros(1))
        m = mdl.step((X0 - dX)[:3], (X0 - dX)[3:], np.zeros(1))
        assert np.allclose((p - m) / (2 * eps), A[:3, c], atol=1e-7)
    up, um = mdl.step(ds, ds, np.array([eps])), mdl.step(ds, ds, np.array([-eps]))
    assert np.allclose((up - um) / (2 * eps), B[:3, 0], atol=1e-8)


def test_delay_analysis(net):
    mdl = _model(net, transconductances=True)
    des = design_lqr(mdl, _eq(net))
    A, B, F = des.A, des.B, des.F
    no_delay = delayed_feedback_stability(A, B, [F])
    assert no_delay.stable
    assert no_delay.spectral_radius == pytest.approx(np.max(np.abs(np.linalg.eigvals(A - B @ F))))
    blocks = split_gain_by_delay(F, [0, 2, 1], control_delay=1)
    assert len(blocks) == 4 and np.allclose(sum(blocks), F)
    assert np.all(blocks[0] == 0) and np.all(blocks[3][:, [1, 4]] == F[:, [1, 4]])
    Aa = augmented_matrix(A, B, blocks)
    assert Aa.shape == (24, 24)
    # a long enough delay of the whole loop destabilizes this high-gain LQR
    radii = [delayed_feedback_stability(A, B, split_gain_by_delay(F, [0, 0, 0], d)).spectral_radius
             for d in range(0, 6)]
    assert radii[0] < 1.0 and max(radii) > 1.0
    with pytest.raises(ControllerConfigError):
        split_gain_by_delay(F, [0, 1])
    with pytest.raises(ControllerConfigError):
        delayed_feedback_stability(A, B, [F[:, :3]])


def test_bad_inputs(net):
    mdl = _model(net)
    with pytest.raises(DesignModelError):
        mdl.predict(np.zeros(2), np.zeros(3), [0.0])
    with pytest.raises(DesignModelError):
        mdl.predict(np.zeros(3), np.zeros(3), [])
    with pytest.raises(ControllerConfigError):
        check_reference(np.zeros(4), 4, 3)
    with pytest.raises(ControllerConfigError):
        Weights(v=(1.0, -1.0, 1.0), w=(1.0, 1.0, 1.0), rho=0.1)
    with pytest.raises(ControllerConfigError):
        Weights(v=(1.0,), w=(1.0, 1.0), rho=0.1)
    with pytest.raises(ControllerConfigError):
        Weights(v=(1.0,), w=(1.0,), rho=0.0)
    Y1, Y2, Y3, Y4, F, E, dabs, Pm = net
    with pytest.raises(DesignModelError):
        DesignModel(Y1, Y2[:, :1], Y3, Y4, F, E, M, D, Pm, pm='plant')
    with pytest.raises(ControllerConfigError):
        DesignModel(Y1, Y2, Y3, Y4, F, E, M, D, Pm)          # balanced needs delta_eq
