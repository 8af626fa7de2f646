"""Internal nodes, Kron reduction and the PSP network (Sec. 2.5, (2.53)-(2.64))."""
from __future__ import annotations

import numpy as np
import pytest

from tcsc_sim.case import load_case
from tcsc_sim.grid.multimachine_case import Tcsc
from tcsc_sim.grid.network import (augmented_admittance, build_psp_network, full_bus_voltages,
                              initial_conditions, operating_conditions)
from fixtures.ring_case import ring_case

#: the ±0.5 p.u. (and wider) ranges of the first package version over-compensate most lines; the
#: network-algebra and location tests below keep them on purpose (tcsc_sim.grid.tcsc_rating)
LEGACY = 'legacy ±0.5 p.u. range, network algebra / location test'


@pytest.fixture(scope='module')
def case():
    return load_case('four_machine')


@pytest.fixture(scope='module')
def case67():
    """The first version's placement (TCSC on line 6-7): for the tests of that network's algebra."""
    return load_case('four_machine_tcsc67')


def test_internal_emfs_and_pm(case):
    """E = V + j x'd conj(S/V) from the printed voltages (Appendix B derived values, 1e-4 tol)."""
    E, d0, Pm = initial_conditions(case)
    assert E == pytest.approx([1.15224, 1.00019, 1.11017, 1.03412], abs=1e-5)
    assert np.degrees(d0) == pytest.approx([17.629, -52.166, -38.573, -69.095], abs=1e-3)
    assert np.degrees(d0[1:] - d0[0]) == pytest.approx([-69.79, -56.20, -86.72], abs=1e-2)
    assert Pm == pytest.approx([1.07834, 0.03002, 0.69822, 0.13301], abs=1e-5)


def test_initial_state_is_an_equilibrium(case):
    E, d0, Pm = initial_conditions(case)
    net = build_psp_network(case)
    assert np.max(np.abs(net.electrical_power(d0, [0.0]) - Pm)) < 1e-12


def _current_balance(case, d, u, faulted=None):
    """Residual of the full augmented network equations at the passive buses."""
    op = operating_conditions(case)
    nG = case.n_gen
    Y = augmented_admittance(case, op)
    for k, t in enumerate(case.tcscs):
        a, b = nG + case.bus_index[t.line[0]], nG + case.bus_index[t.line[1]]
        Y[np.ix_([a, b], [a, b])] += 1j * u[k] * np.array([[1, -1], [-1, 1]])
    net = build_psp_network(case, faulted_bus=faulted, op=op)
    e = np.abs(op.E) * np.exp(1j * d)
    V, _ = full_bus_voltages(case, d, u, faulted_bus=faulted, op=op)
    # fill the TCSC buses from the PSP solution, the other passive buses from the first stage
    x = np.concatenate([e, V])
    res = Y @ x
    passive = [nG + i for i, b in enumerate(case.bus_numbers) if b != faulted]
    vt = net.tcsc_voltages(d, u)
    flat = [b for t in case.tcscs for b in t.line]
    v_full = np.array([V[case.bus_index[b]] for b in flat])
    I = net.internal_currents(d, u)
    return (np.max(np.abs(res[passive])), np.max(np.abs(vt - v_full)),
            np.max(np.abs(I - res[:nG])), net, e, vt)


@pytest.mark.parametrize('u', [0.0, 0.3, -0.5, 0.5])
@pytest.mark.parametrize('faulted', [None, 3, 7])
def test_psp_solution_satisfies_current_balance(case, u, faulted):
    rng = np.random.default_rng(1)
    d = initial_conditions(case)[1] + rng.normal(0, 0.5, case.n_gen)
    bal, dv, di, net, e, vt = _current_balance(case, d, np.array([u]), faulted)
    assert bal < 1e-12 and dv < 1e-12 and di < 1e-12
    # (2.64): 0 = Yr3 E + Yr4(u) V_TCSC
    assert np.max(np.abs(net.Yr3 @ e + net.Yr4([u]) @ net.retained_voltages(d, [u]))) < 1e-12


def test_psp_real_constraint_equations_2_65_2_66(case):
    """The four real equations (2.65)-(2.66) (signs re-derived against the printed (2.66)) vanish at the solution."""
    net = build_psp_network(case)
    d = initial_conditions(case)[1] - initial_conditions(case)[1][0]
    u = 0.2
    V = net.retained_voltages(d, [u])
    E = net.E
    G3, B3, G4, B4 = net.Yr3.real, net.Yr3.imag, net.Yr4_0.real, net.Yr4_0.imag
    F = net.F[0]
    Vm, th = np.abs(V), np.angle(V)
    for i in range(2):
        r1 = (np.sum(E * (G3[i] * np.cos(d) - B3[i] * np.sin(d)))
              + np.sum(Vm * (G4[i] * np.cos(th) - B4[i] * np.sin(th)))
              - u * np.sum(F[i] * Vm * np.sin(th)))
        r2 = (np.sum(E * (G3[i] * np.sin(d) + B3[i] * np.cos(d)))
              + np.sum(Vm * (G4[i] * np.sin(th) + B4[i] * np.cos(th)))
              + u * np.sum(F[i] * Vm * np.cos(th)))
        assert abs(r1) < 1e-13 and abs(r2) < 1e-13


def test_faulted_tcsc_bus_has_zero_phasor(case):
    """The default TCSC sits in line 3-7: grounding bus 3 zeros its first phasor, bus 7 its second."""
    d = initial_conditions(case)[1]
    bal, dv, di, net, e, vt = _current_balance(case, d, np.array([0.4]), faulted=3)
    assert vt[0] == 0 and abs(vt[1]) > 0.1
    assert bal < 1e-12 and dv < 1e-12 and di < 1e-12
    bal, dv, di, net, e, vt = _current_balance(case, d, np.array([0.4]), faulted=7)
    assert vt[1] == 0 and abs(vt[0]) > 0.1
    assert bal < 1e-12 and dv < 1e-12 and di < 1e-12


def test_several_tcscs_sharing_a_bus(case):
    c2 = case.with_tcscs([Tcsc((6, 7), -0.5, 0.5, allow_overcompensation=LEGACY),
                          Tcsc((6, 8), -0.3, 0.3, allow_overcompensation=LEGACY),
                          Tcsc((4, 8), -1, 1, allow_overcompensation=LEGACY)])
    net = build_psp_network(c2)
    assert net.bus_order == [6, 7, 8, 4] and net.F.shape == (3, 4, 4)
    assert list(net.phasor_index) == [0, 1, 0, 2, 3, 2]
    d = initial_conditions(c2)[1] + 0.1
    bal, dv, di, *_ = _current_balance(c2, d, np.array([0.2, -0.3, 0.7]))
    assert bal < 1e-12 and dv < 1e-12 and di < 1e-12


def test_ring_with_four_tcscs_current_balance():
    c = ring_case(16, 4)
    d = initial_conditions(c)[1] + np.linspace(-0.3, 0.3, 16)
    bal, dv, di, net, *_ = _current_balance(c, d, np.array([0.1, -0.2, 0.3, -0.4]))
    assert net.Yr4_0.shape == (8, 8)
    assert bal < 1e-12 and dv < 1e-12 and di < 1e-12


def _pe_diagonal_only(net, d):
    """(2.63) as printed: only the diagonal of Yr1."""
    e = net.E * np.exp(1j * d)
    vt = net.retained_voltages(d, np.zeros(net.n_tcsc))
    return (e * np.conj(np.diag(net.Yr1) * e + net.Yr2 @ vt)).real


def test_yr1_coupling_four_machine_with_tcsc_on_6_7(case67):
    """With the TCSC on 6-7 (four_machine_tcsc67, the first version's placement) every path
    between internal nodes passes through bus 6 or 7, so Yr1 is diagonal and the printed (2.63)
    happens to be exact for that placement."""
    net = build_psp_network(case67)
    d = initial_conditions(case67)[1]
    assert np.max(np.abs(net.Yr1 - np.diag(np.diag(net.Yr1)))) < 1e-14
    assert np.max(np.abs(_pe_diagonal_only(net, d) - net.electrical_power(d, [0.0]))) < 1e-12


@pytest.mark.parametrize('line', [(7, 8), (4, 8)])
def test_full_yr1_coupling_matters_elsewhere(case, line):
    """TCSC elsewhere: Yr1 is not diagonal and the diagonal-only (2.63) is not the exact Pe."""
    c2 = case.with_tcscs([Tcsc(line, -0.5, 0.5, allow_overcompensation=LEGACY)])
    net = build_psp_network(c2)
    d = initial_conditions(c2)[1]
    assert np.max(np.abs(net.Yr1 - np.diag(np.diag(net.Yr1)))) > 1e-3
    pe = net.electrical_power(d, [0.0])
    assert np.max(np.abs(pe - initial_conditions(c2)[2])) < 1e-12
    assert np.max(np.abs(_pe_diagonal_only(net, d) - pe)) > 1e-3


def test_transconductance_free_variant(case):
    net0 = build_psp_network(case, transconductances=False)
    for Y in (net0.Yr1, net0.Yr2, net0.Yr3, net0.Yr4_0):
        assert np.all(Y.real == 0)
    net = build_psp_network(case)
    assert np.allclose(net0.Yr1.imag, net.Yr1.imag)
    assert np.max(np.abs(net.Yr1.real)) > 1e-2


def test_u_enters_linearly_through_yr4(case):
    net = build_psp_network(case)
    assert np.allclose(net.Yr4([0.37]) - net.Yr4_0, 0.37j * np.array([[1, -1], [-1, 1]]))


def test_bad_fault_bus(case):
    from tcsc_sim.grid.network import NetworkError
    with pytest.raises(NetworkError, match='fault bus 42'):
        build_psp_network(case, faulted_bus=42)
