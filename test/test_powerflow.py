"""Appendix B power flow (acceptance: 'Appendix B reproduced').

Tolerances: line flows computed from the printed bus voltages agree with the printed from-end flows
to 5e-5 p.u. (worst: line 5-6, 4.7e-5); the printed flows carry 4-5 significant digits. The
printed bus injections agree to 1e-4 p.u. except bus 3 (P off by 2.2e-4) and bus 4 (P: printed
0.1319998, network 0.13301: the 1e-3 mismatch). Solving the printed schedule instead moves the
angles by up to ~3.4 deg (the network is badly conditioned), which is why the dynamics are
initialized from the printed voltages.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tcsc_sim.case import load_case
from tcsc_sim.grid.powerflow import (PowerFlowError, build_ybus, bus_injections, given_voltages,
                                line_flows, scheduled_injections, solve_power_flow)

# Appendix B "PF" column: P - jQ at the from end.
PRINTED_FLOWS = {(1, 5): 1.0783 - 0.30323j, (2, 6): 0.030020 - 0.00050990j,
                 (3, 7): 0.69820 - 0.26860j, (4, 8): 0.13300 - 0.095650j,
                 (5, 6): 0.26230 + 0.010430j, (6, 7): 0.010620 - 0.0020070j,
                 (7, 8): -0.002466 + 0.011570j, (6, 8): 0.11760 + 0.10470j}
PRINTED_S = np.array([1.07831 + 0.3032307j, 0.03 + 5.11403e-4j, 0.698 + 0.2686248j,
                      0.1319998 + 0.0956319j, -0.816, -0.089 + 0.089j, -0.711, -0.222 + 0.05j])
PRINTED_V = [(1.0, 0.0), (0.9999809, -52.7222), (1.0, -50.3162), (1.0, -71.6452),
             (0.9627064, -16.2619), (0.9772128, -59.1333), (0.9334257, -72.2792),
             (0.9905243, -72.4146)]


@pytest.fixture(scope='module')
def case():
    return load_case('four_machine')


def test_line_flows_from_printed_voltages(case):
    flows = line_flows(case, given_voltages(case))
    assert len(flows) == 8
    for f in flows:
        printed = PRINTED_FLOWS[(f['from'], f['to'])]
        assert f['p_pu'] == pytest.approx(printed.real, abs=5e-5), f
        assert f['q_pu'] == pytest.approx(-printed.imag, abs=5e-5), f


def test_bus_injections_and_the_bus4_mismatch(case):
    S = bus_injections(build_ybus(case), given_voltages(case))
    dS = S - PRINTED_S
    assert abs(dS[3].real - 1.01e-3) < 2e-5          # bus 4: network 0.13301 vs printed 0.1319998
    assert abs(dS[2].real) < 2.5e-4                  # bus 3
    others = [0, 1, 4, 5, 6, 7]
    assert np.max(np.abs(dS[others])) < 1e-4
    assert np.max(np.abs(dS.imag)) < 1e-4


def test_printed_voltages_in_case(case):
    V = given_voltages(case)
    for (vm, ang), v in zip(PRINTED_V, V):
        assert abs(v) == pytest.approx(vm, abs=1e-12)
        assert np.degrees(np.angle(v)) == pytest.approx(ang, abs=1e-9)


def test_newton_raphson_converges_on_the_printed_schedule(case):
    res = solve_power_flow(case)
    assert res.max_mismatch_pu < 1e-12 and res.iterations < 15
    S = bus_injections(build_ybus(case), res.V)
    sched = scheduled_injections(case)
    pv_pq = [1, 2, 3, 4, 5, 6, 7]
    assert np.max(np.abs(S.real[pv_pq] - sched.real[pv_pq])) < 1e-12
    assert np.abs(res.V[:4]) == pytest.approx([1.0, 0.9999809, 1.0, 1.0], abs=1e-12)
    # Bad conditioning: the ~1e-3 schedule inconsistency of the printed table moves the angles
    # by degrees (what happens; why the dynamics start from the printed voltages instead).
    dang = np.degrees(np.angle(res.V) - np.angle(given_voltages(case)))
    assert 2.0 < np.max(np.abs(dang)) < 5.0


def test_consistent_schedule_reproduces_printed_voltages(case):
    """With P at the PV buses and the loads set to the network injections at the printed
    voltages (all within the printed table's own mismatch), NR returns the printed voltages."""
    S = bus_injections(build_ybus(case), given_voltages(case))
    gens = [dataclasses.replace(g, p_pu=float(S[i].real)) if i else g
            for i, g in enumerate(case.generators)]
    loads = [dataclasses.replace(ld, p_pu=float(-S[ld.bus - 1].real), q_pu=float(-S[ld.bus - 1].imag))
             for ld in case.loads]
    c2 = dataclasses.replace(case, generators=gens, loads=loads, initialization='solved')
    res = solve_power_flow(c2)
    Vg = given_voltages(case)
    assert np.max(np.abs(res.V - Vg)) < 1e-9
    flows = line_flows(c2, res.V)
    for f in flows:
        printed = PRINTED_FLOWS[(f['from'], f['to'])]
        assert f['p_pu'] == pytest.approx(printed.real, abs=5e-5)


def test_sensitivity_to_bus4_power(case):
    """dtheta/dP4: 1e-3 p.u. more at bus 4 moves the bus-8 angle by about 0.5-1 deg."""
    base = solve_power_flow(case)
    gens = list(case.generators)
    gens[3] = dataclasses.replace(gens[3], p_pu=gens[3].p_pu + 1e-3)
    res = solve_power_flow(dataclasses.replace(case, generators=gens))
    d8 = np.degrees(np.angle(res.V[7]) - np.angle(base.V[7]))
    assert 0.3 < d8 < 3.0


def test_non_convergence_raises(case):
    loads = [dataclasses.replace(ld, p_pu=ld.p_pu * 50) for ld in case.loads]
    with pytest.raises(PowerFlowError, match='did not converge|singular'):
        solve_power_flow(dataclasses.replace(case, loads=loads), max_iter=15)
