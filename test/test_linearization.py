"""Linearization, modes, participation, CCT and the TCSC location claim."""
from __future__ import annotations

import numpy as np
import pytest

from tcsc_control.lyapunov import LyapunovDamping
from tcsc_sim.routines.linearization import linearize, machine_participation, modes, power_jacobians
from tcsc_sim.routines.cct import critical_clearing_time
from tcsc_sim.case import load_case
from tcsc_sim.grid.multimachine_case import Tcsc
from tcsc_sim.events import Fault, Scenario
from tcsc_sim.grid.network import build_psp_network, initial_conditions
from tcsc_sim.simulator import make_simulator, run_closed_loop

#: the ±0.5 p.u. (and wider) ranges of the first package version over-compensate most lines; the
#: network-algebra and location tests below keep them on purpose (tcsc_sim.grid.tcsc_rating)
LEGACY = 'legacy ±0.5 p.u. range, network algebra / location test'


@pytest.fixture(scope='module')
def case():
    return load_case('four_machine')


@pytest.fixture(scope='module')
def case67():
    """The first version's placement (TCSC on 6-7): the tests whose pinned values depend on which
    buses the reduction keeps (the TCSC buses) use it."""
    return load_case('four_machine_tcsc67')


def _fh(ms):
    return [round(m.freq_hz, 2) for m in sorted(ms, key=lambda m: -m.freq_hz)]


def test_modes_with_transconductances(case):
    """Text: 'approximately 1, 0.7 and 0.15 Hz'. With G: 1.02, 0.69, 0.26 Hz, all damped."""
    lm = linearize(case)
    ms = modes(lm)
    assert len(ms) == 3 and all(m.damping_ratio > 0 for m in ms)
    assert _fh(ms) == [1.02, 0.69, 0.26]
    assert np.max(np.linalg.eigvals(lm.A).real) < 1e-9      # the zero common-angle eigenvalue
    rel = modes(linearize(case, formulation='relative'))
    assert [round(m.freq_hz, 1) for m in sorted(rel, key=lambda m: -m.freq_hz)] == [1.0, 0.7, 0.3]
    assert all(m.damping_ratio > 0 for m in rel)


def test_modes_without_transconductances(case67):
    """Pinned for the TCSC on 6-7: zeroing G in Yr1..Yr4 depends on the partition of the buses
    (the TCSC buses 6, 7 kept), so the 'psp' frequencies are those of that placement (zeroing G
    in the reduced Yint, 'kron', does not depend on it)."""
    psp = modes(linearize(case67, transconductances=False))
    kron = modes(linearize(case67, transconductances=False, g_zero_stage='kron'))
    assert _fh(psp) == [1.04, 0.72, 0.21]            # G zeroed in Yr1..Yr4 (design model)
    assert _fh(kron) == [0.97, 0.65, 0.18]           # G zeroed in the reduced Yint
    assert all(m.damping_ratio > 0 for m in psp + kron)


def test_least_damped_mode_is_the_gen4_local_mode(case):
    lm = linearize(case)
    least = modes(lm)[0]
    assert least.freq_hz == pytest.approx(1.02, abs=0.01)
    part = machine_participation(lm, least)
    assert max(part, key=part.get) == '4'
    assert sum(part.values()) == pytest.approx(1.0)


def test_B_matches_finite_differences(case):
    net = build_psp_network(case)
    d0 = initial_conditions(case)[1]
    dP_dd, dP_du = power_jacobians(net, d0, [0.1])
    eps = 1e-6
    fd_u = (net.electrical_power(d0, [0.1 + eps]) - net.electrical_power(d0, [0.1 - eps])) / (2 * eps)
    assert np.allclose(dP_du[:, 0], fd_u, atol=1e-8)
    for j in range(4):
        dd = np.zeros(4)
        dd[j] = eps
        fd = (net.electrical_power(d0 + dd, [0.1]) - net.electrical_power(d0 - dd, [0.1])) / (2 * eps)
        assert np.allclose(dP_dd[:, j], fd, atol=1e-8)
    lm = linearize(case, formulation='relative')
    assert lm.A.shape == (6, 6) and lm.B.shape == (6, 1) and lm.C.shape == (3, 6)
    assert np.all(lm.B[:3] == 0) and np.max(np.abs(lm.B[3:])) > 1e-3


def test_linear_model_predicts_small_disturbance_response(case):
    """The relative linear model matches a small-signal nonlinear run with u = const."""
    from scipy.linalg import expm
    lm = linearize(case, formulation='relative')
    u = 0.002
    sim = make_simulator(case, Scenario((), 1.0))
    tr = run_closed_loop(sim, type('C', (), {'reset': lambda s: None,
                                             'compute': lambda s, smp: np.array([u]),
                                             'diagnostics': lambda s: {}})())
    x = np.zeros(6)
    Ad = expm(np.block([[lm.A, lm.B], [np.zeros((1, 7))]]) * 1.0)
    x1 = (Ad @ np.concatenate([x, [u]]))[:6]
    dev = tr.rel_angles_rad[-1] - tr.rel_angles_rad[0]
    # machine 1 moves a little in the plant (M1 = 290), the relative model holds it fixed
    assert np.allclose(dev, x1[:3], rtol=0.1, atol=2e-5)


@pytest.mark.parametrize('bus, lo, hi', [(2, 20, 60), (3, 1, 3), (4, 5, 10)])
def test_cct_brackets_the_chapter4_contingencies(case, bus, lo, hi):
    res = critical_clearing_time(case, bus, t_max_s=1.0, tolerance_s=1e-3, duration_s=5.0)
    assert res.tolerance_s == 1e-3 and res.cct_s is not None
    assert res.unstable_at_s - res.stable_at_s <= 1e-3
    assert lo < res.cct_cycles < hi
    # consistent with direct runs just below and above
    from tcsc_sim.routines.cct import is_stable_after_fault
    assert is_stable_after_fault(case, bus, res.stable_at_s, duration_s=5.0)
    assert not is_stable_after_fault(case, bus, res.unstable_at_s, duration_s=5.0)


def test_cct_with_a_controller_factory(case):
    base = critical_clearing_time(case, 3, tolerance_s=1e-3, duration_s=5.0)
    ctl = critical_clearing_time(case, 3, controller_factory=LyapunovDamping, tolerance_s=1e-3,
                                 duration_s=5.0)
    assert ctl.cct_s > base.cct_s + 1 / 60        # the damping law buys more than a cycle


def _stabilized(case, line, bus, cycles, gain):
    cc = case.with_tcscs([Tcsc(line, -0.5, 0.5, allow_overcompensation=LEGACY)])
    sim = make_simulator(cc, Scenario((Fault.cycles(bus, cycles),), 10.0))
    return run_closed_loop(sim, LyapunovDamping(sim, gain=gain), stop_on_loss=True).stable


def test_tcsc_location_claim(case):
    """Line 6-7 gives the TCSC authority over both unstable contingencies (3 cycles at gen 3,
    10 cycles at gen 4) under the Lyapunov damping law, bang-bang and saturated-linear; 7-8 and
    4-8 stabilize neither. 6-8 is not as clear-cut as the issue says: it stabilizes the gen-4
    fault, and the gen-3 fault only with the saturated law (bang-bang loses it at 9.55 s)."""
    for gain in (None, 1e4):
        assert _stabilized(case, (6, 7), 3, 3, gain) and _stabilized(case, (6, 7), 4, 10, gain)
        for line in ((7, 8), (4, 8)):
            assert not _stabilized(case, line, 3, 3, gain)
            assert not _stabilized(case, line, 4, 10, gain)
    assert _stabilized(case, (6, 8), 4, 10, None)
    assert not _stabilized(case, (6, 8), 3, 3, None)
    assert _stabilized(case, (6, 8), 3, 3, 1e4)


def test_tcsc_sensitivity_by_location(case):
    """|dPe/du| at the equilibrium: 6-7 and 6-8 move the machines by ~0.03-0.09 p.u. per p.u. of
    u, 7-8 mostly gen 3 only, 4-8 almost nothing (x = 0.1 line: u = 0.5 is 5 % of its b)."""
    norms = {}
    for line in ((6, 7), (6, 8), (7, 8), (4, 8)):
        cc = case.with_tcscs([Tcsc(line, -0.5, 0.5, allow_overcompensation=LEGACY)])
        _, dP_du = power_jacobians(build_psp_network(cc), initial_conditions(cc)[1], [0.0])
        norms[line] = float(np.linalg.norm(dP_du))
    assert norms[(6, 7)] > 0.09 and norms[(6, 8)] > 0.09
    assert norms[(7, 8)] < 0.05 and norms[(4, 8)] < 0.002


def test_equilibrium_solver(case):
    from tcsc_sim.routines.linearization import find_equilibrium
    from tcsc_sim.events import LineTrip
    e = find_equilibrium(case)
    assert e.iterations == 0 and e.omega_pu == 1.0          # the case point is an equilibrium
    post = find_equilibrium(case, out_of_service=[(7, 8)])
    assert post.residual_pu < 1e-12 and post.omega_pu < 1.0   # losses change, no governors
    tr = run_closed_loop(make_simulator(case, Scenario((LineTrip(7, 8, 0.0),), 120.0)))
    rel = post.delta_abs[1:] - post.delta_abs[0]
    # Independent check: the Newton equilibrium against a 120 s simulation of the same trip (two
    # different computations). The 0.05° / 1e-5 bounds are a regression pin: value produced by
    # this code at commit 2204c10 (the run is still settling at 120 s), not an independent result.
    assert np.degrees(np.max(np.abs(tr.rel_angles_rad[-1] - rel))) < 0.05
    assert np.max(np.abs(tr.speeds_pu[-1] - post.omega_pu)) < 1e-5   # still settling at 120 s
    # linearization at u0 != 0 uses the equilibrium at u0
    lm = linearize(case, u0=[0.02])
    assert np.max(np.linalg.eigvals(lm.A).real) < 1e-9
