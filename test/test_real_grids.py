"""The bundled real grids (kundur_two_area, ieee39): power flow against MATPOWER, trajectories
against an independent integration, Kundur's modes, and every simulator subcommand on them.

The oracle below is built from the PSS/E records only (``tcsc_sim.psse`` reader model and the
documented per-unit conventions of ``tcsc_sim.psse.convert``: branch pi sections, the
two-winding transformer matrix ``TransformerPu.admittance_matrix``, H/D/x'd on the system base)
— not from ``tcsc_sim.grid``: its own Ybus, its own power flow (scipy ``root`` on the polar
power-balance equations, from a flat start), loads as constant admittances at its solved
voltages, internal nodes behind j x'd, Kron reduction, and the swing equations
``d delta/dt = omega_b w``, ``M dw/dt = Pm - Pe - D w`` integrated by scipy's DOP853
(rtol 1e-12) per constant-topology segment (Sec. 2.5, (2.51)-(2.56)).
"""
from __future__ import annotations

import csv
import json
import math
import os

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import root

from tcsc_sim.case import load_case
from tcsc_sim.events import Fault, Scenario
from tcsc_sim.grid.powerflow import solve_power_flow
from tcsc_sim.psse import builtin_path, read_case
from tcsc_sim.psse.convert import (branch_pu, classical_machine, load_pu, reference_machine,
                                   shunt_pu, transformer_pu)
from tcsc_sim.simulator import make_simulator

HERE = os.path.dirname(__file__)
MATPOWER = os.path.join(HERE, 'data', 'psse', 'ieee39_matpower_solution.csv')


# ----------------------------------------------------------------------------- oracle
class PsseOracle:
    """Classical multimachine model of a RAW + DYR pair, independent of tcsc_sim.grid."""

    def __init__(self, name: str):
        pc = self.pc = read_case(builtin_path(name, 'raw'), builtin_path(name, 'dyr'))
        self.buses = [b.i for b in pc.buses]
        self.bi = {b: k for k, b in enumerate(self.buses)}
        sb = pc.sbase
        self.gens = [g for g in pc.generators if g.stat == 1]
        ms = [classical_machine(pc, g) for g in self.gens]
        self.M = np.array([m.M for m in ms])
        self.D = np.array([m.D for m in ms])
        self.xd = np.array([m.xd_prime for m in ms])
        self.ref = reference_machine(pc) - 1
        self.omega_b = 2 * math.pi * pc.case_id.basfrq
        self.gb = [self.bi[g.i] for g in self.gens]
        n = len(self.buses)
        self.Sload = np.zeros(n, complex)
        for ld in pc.loads:
            lp = load_pu(ld, sb)
            self.Sload[self.bi[ld.i]] += complex(lp.p, lp.q)
        self.ysh = np.zeros(n, complex)
        for sh in pc.shunts:
            self.ysh[self.bi[sh.i]] += shunt_pu(sh, sb)
        self.Pg = np.array([g.pg / sb for g in self.gens])
        self.Vs = np.array([g.vs for g in self.gens])
        swing = next(b for b in pc.buses if b.ide == 3)
        self.slack = self.bi[swing.i]
        self.slack_angle = math.radians(swing.va)
        self.V = self.power_flow()

    def ybus(self, out=()):
        """Branch and transformer circuits (``out``: (i, j, ckt) left out) plus fixed shunts."""
        n = len(self.buses)
        Y = np.diag(self.ysh.copy())
        for br in self.pc.branches:
            if br.st != 1 or (min(br.i, br.j), max(br.i, br.j), br.ckt) in out:
                continue
            bp = branch_pu(br)
            y = 1 / complex(bp.r, bp.x)
            i, j = self.bi[br.i], self.bi[br.j]
            Y[i, i] += y + 0.5j * bp.b + bp.yi
            Y[j, j] += y + 0.5j * bp.b + bp.yj
            Y[i, j] -= y
            Y[j, i] -= y
        for tr in self.pc.transformers:
            if tr.stat != 1:
                continue
            (a, b), (c, d) = transformer_pu(tr, self.pc).admittance_matrix()
            i, j = self.bi[tr.i], self.bi[tr.j]
            Y[i, i] += a
            Y[i, j] += b
            Y[j, i] += c
            Y[j, j] += d
        assert Y.shape == (n, n)
        return Y

    def power_flow(self):
        """Solve P at every non-slack bus and Q at the load buses; |V| fixed at the generators."""
        n = len(self.buses)
        Y = self.ybus()
        pv = [k for k in self.gb if k != self.slack]
        pq = [k for k in range(n) if k not in self.gb]
        ns = [k for k in range(n) if k != self.slack]
        Psch = -self.Sload.real.copy()
        for k, g in zip(self.gb, self.Pg):
            Psch[k] += g
        Qsch = -self.Sload.imag

        def volts(x):
            va = np.full(n, self.slack_angle)
            vm = np.ones(n)
            vm[self.gb] = self.Vs
            va[ns] = x[:len(ns)]
            vm[pq] = x[len(ns):]
            return vm * np.exp(1j * va)

        def f(x):
            V = volts(x)
            S = V * np.conj(Y @ V)
            return np.concatenate([S.real[ns] - Psch[ns], S.imag[pq] - Qsch[pq]])

        x0 = np.concatenate([np.full(len(ns), self.slack_angle), np.ones(len(pq))])
        sol = root(f, x0, method='hybr', tol=1e-13)
        assert np.max(np.abs(f(sol.x))) < 1e-9, sol.message     # (hybr stops at its xtol)
        assert pv is not None
        return volts(sol.x)

    def initial(self):
        Y = self.ybus()
        S = self.V * np.conj(Y @ self.V)
        Sg = S[self.gb] + self.Sload[self.gb]
        Vg = self.V[self.gb]
        Eph = Vg + 1j * self.xd * np.conj(Sg / Vg)
        self.yload = np.conj(self.Sload) / np.abs(self.V) ** 2
        return np.abs(Eph), np.angle(Eph), Sg.real

    def yred(self, faulted=(), out=()):
        ng, nb = len(self.gens), len(self.buses)
        Yb = self.ybus(out) + np.diag(self.yload)
        keep = [k for k in range(nb) if self.buses[k] not in faulted]
        Yf = np.zeros((ng + len(keep),) * 2, complex)
        Yf[ng:, ng:] = Yb[np.ix_(keep, keep)]
        for m, k in enumerate(self.gb):
            y = 1 / (1j * self.xd[m])
            p = ng + keep.index(k)
            Yf[m, m] += y
            Yf[p, p] += y
            Yf[m, p] -= y
            Yf[p, m] -= y
        return Yf[:ng, :ng] - Yf[:ng, ng:] @ np.linalg.solve(Yf[ng:, ng:], Yf[ng:, :ng])

    def simulate(self, fault_bus, clear_s, t_end, h, out_after=()):
        """Relative angles (rad, non-reference machines) at t = 0, h, 2h, ..., t_end."""
        E, d0, Pm = self.initial()
        ng = len(self.gens)
        others = [m for m in range(ng) if m != self.ref]

        def rhs(t, x, Yr):
            e = E * np.exp(1j * x[:ng])
            pe = (e * np.conj(Yr @ e)).real
            return np.concatenate([self.omega_b * x[ng:], (Pm - pe - self.D * x[ng:]) / self.M])

        nsteps = int(round(t_end / h))
        times = np.arange(nsteps + 1) * h
        x = np.concatenate([d0, np.zeros(ng)])
        out = []
        segments = [(0.0, clear_s, self.yred((fault_bus,))), (clear_s, t_end, self.yred(out=out_after))]
        for t0, t1, Yr in segments:
            ts = times[(times >= t0 - 1e-12) & (times <= t1 + 1e-12)]
            sol = solve_ivp(rhs, (t0, t1), x, method='DOP853', rtol=1e-12, atol=1e-13,
                            t_eval=ts, args=(Yr,))
            keep = sol.y if not out else sol.y[:, 1:]          # the clearing sample once
            out.extend(keep.T.tolist())
            x = sol.y[:, -1]
        arr = np.array(out)
        return arr[:, others] - arr[:, [self.ref]]


# ----------------------------------------------------------------------------- power flow
def _matpower():
    with open(MATPOWER, encoding='utf-8') as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].startswith('#')]
    return {int(r[0]): (float(r[1]), float(r[2])) for r in rows[1:]}


@pytest.mark.parametrize('start', ['raw', 'flat'])
def test_ieee39_power_flow_equals_matpower(start):
    case = load_case('ieee39')
    ref = _matpower()
    assert sorted(ref) == sorted(case.bus_numbers)
    V0 = None
    if start == 'flat':      # not the RAW voltages (MATPOWER's own solution) as the start
        V0 = np.ones(len(case.buses)) * np.exp(1j * math.radians(case.slack_angle_deg))
    res = solve_power_flow(case, V0=V0)
    idx = case.bus_index
    dv = max(abs(abs(res.V[idx[b]]) - vm) for b, (vm, _) in ref.items())
    da = max(abs(math.degrees(np.angle(res.V[idx[b]])) - va) for b, (_, va) in ref.items())
    print(f'ieee39 vs MATPOWER ({start} start, {res.iterations} iterations): max |dV| {dv:.2e} p.u., '
          f'max |dangle| {da:.2e} deg')
    assert dv < 1e-4 and da < 0.01
    assert res.iterations >= (1 if start == 'raw' else 3)


def test_kundur_power_flow_is_the_textbook_operating_point():
    """Example 12.6 prints Et (magnitude, angle): G1 1.03∠20.2°, G2 1.01∠10.5°, G3 1.03∠-6.8°,
    G4 1.01∠-17.0°, with P = 700/700/719/700 MW (G3 the swing)."""
    case = load_case('kundur_two_area')
    res = solve_power_flow(case)
    idx = case.bus_index
    for bus, (vm, va) in {1: (1.03, 20.2), 2: (1.01, 10.5), 3: (1.03, -6.8), 4: (1.01, -17.0)}.items():
        v = res.V[idx[bus]]
        assert abs(abs(v) - vm) < 1e-12
        assert abs(math.degrees(np.angle(v)) - va) < 0.1
    assert abs(res.S[idx[3]].real - 7.19) < 0.05          # swing output ~719 MW


def test_oracle_power_flow_is_the_package_power_flow():
    for name in ('kundur_two_area', 'ieee39'):
        o = PsseOracle(name)
        case = load_case(name)
        V = solve_power_flow(case).V
        assert np.max(np.abs(V[[case.bus_index[b] for b in o.buses]] - o.V)) < 1e-10


# ----------------------------------------------------------------------------- trajectories
TRAJ = {
    # name: (fault bus, cycles, circuit tripped at clearing or None, seconds)
    'kundur_two_area': (8, 6, (8, 9, '2'), 3.0),
    'ieee39': (16, 5, None, 3.0),
}


@pytest.mark.parametrize('name', list(TRAJ))
def test_uncontrolled_trajectory_agrees_with_independent_integration(name):
    bus, cycles, trip, t_end = TRAJ[name]
    h = 1 / 60
    o = PsseOracle(name)
    ref = o.simulate(bus, cycles * h, t_end, h, out_after=() if trip is None else (trip,))
    scen = Scenario((Fault.cycles(bus, cycles, t_s=0.0, trip_line=trip),), t_end)
    sim = make_simulator(load_case(name), scen, h_s=h, substeps=2)
    got = [sim.reset().rel_angles_rad]
    n_tcsc = sim.n_tcsc
    for _ in range(int(round(t_end / h))):
        got.append(sim.step(np.zeros(n_tcsc)).rel_angles_rad)
    got = np.array(got)
    err = float(np.max(np.abs(got - ref)))
    swing = float(np.max(np.abs(got - got[0])))
    print(f'{name}: max |package - DOP853 oracle| = {err:.2e} rad over {t_end} s '
          f'(angles move by up to {math.degrees(swing):.1f} deg)')
    assert swing > 0.05                       # the fault does something
    assert err < 1e-6


def test_kundur_one_circuit_trip_is_not_the_double_circuit_trip():
    """--trip-line 8-9:2 opens one circuit; 10-11 has one circuit, opened as 10-11 or 10-11:1."""
    case = load_case('kundur_two_area')

    def final(trip):
        sim = make_simulator(case, Scenario((Fault.cycles(8, 6, trip_line=trip),), 1.0))
        tr = __import__('tcsc_sim.simulator', fromlist=['run_closed_loop']).run_closed_loop(sim, None)
        return tr.rel_angles_rad[-1]

    assert not np.allclose(final((8, 9, '2')), final(None))
    assert np.array_equal(final((10, 11)), final((10, 11, '1')))
    from tcsc_sim.events import ScenarioError
    with pytest.raises(ScenarioError, match='carries a TCSC'):
        make_simulator(case, Scenario((Fault.cycles(8, 6, trip_line=(8, 9)),), 1.0))
    with pytest.raises(ScenarioError, match="no circuit '3'"):
        make_simulator(case, Scenario((Fault.cycles(8, 6, trip_line=(8, 9, '3')),), 1.0))
    # the post-fault network a controller is designed for keeps the circuit
    from tcsc_sim.grid.network import build_psp_network
    sc = Scenario((Fault.cycles(8, 6, trip_line=(8, 9, '2')),), 1.0)
    assert sc.lines_out_at_end() == ((8, 9, '2'),)
    post = build_psp_network(case, out_of_service=sc.lines_out_at_end())
    assert not np.allclose(post.Yr4_0, build_psp_network(case).Yr4_0)      # 8-9 joins TCSC buses


# ----------------------------------------------------------------------------- modes
def test_kundur_inter_area_mode():
    """Kundur's inter-area mode: the textbook's 0.5-0.6 Hz, for its detailed machines with exciters.

    Here: classical machines (constant E' behind X'd = 0.3 on 900 MVA, H 6.5 / 6.175 s on 900 MVA,
    KD = 0 so D = 0), no AVR, constant-admittance loads. Measured 0.531 Hz for the inter-area
    mode (area 1, G1 + G2, against area 2, G3 + G4) and 1.15 / 1.18 Hz for the two local modes,
    all undamped (D = 0, lossless-enough network: |zeta| < 1e-3). The classical model keeps the
    transient reactance's synchronizing torque only; with an AVR and field dynamics the textbook's
    detailed model adds synchronizing and damping torque, which moves the mode within the same
    band. The band asserted, 0.45-0.65 Hz, is the textbook's 0.5-0.6 Hz with the room that the
    modelling difference (no exciter, no flux decay) leaves; the local modes must be in 0.9-1.4 Hz
    (the textbook's ~1.1 Hz) and the inter-area mode below both.
    """
    from tcsc_sim.routines.linearization import linearize, modes

    case = load_case('kundur_two_area')
    ms = sorted(modes(linearize(case)), key=lambda m: m.freq_hz)
    f = [m.freq_hz for m in ms]
    print('kundur_two_area modes (Hz, zeta):', [(round(m.freq_hz, 4), round(m.damping_ratio, 6))
                                              for m in ms])
    assert len(ms) == 3
    assert 0.45 < f[0] < 0.65
    assert all(0.9 < x < 1.4 for x in f[1:])
    assert all(abs(m.damping_ratio) < 1e-3 for m in ms)

    # independent check: the oracle's synchronizing matrix, omega^2 = eig(omega_b M^-1 K)
    o = PsseOracle('kundur_two_area')
    E, d0, _ = o.initial()
    Yr = o.yred()
    e = E * np.exp(1j * d0)
    K = np.zeros((4, 4))
    for i in range(4):
        for j in range(4):
            if i != j:
                K[i, j] = (e[i] * np.conj(1j * Yr[i, j] * e[j])).real     # dPe_i / d delta_j
        K[i, i] = -K[i].sum()
    w2, vec = np.linalg.eig(o.omega_b * K / o.M[:, None])
    order = np.argsort(w2.real)
    w2, vec = w2.real[order], vec.real[:, order]
    assert abs(w2[0]) < 1e-8                                   # the common-angle mode
    f_osc = np.sqrt(w2[1:]) / (2 * math.pi)
    assert np.allclose(f_osc, f, atol=2e-3)
    shape = vec[:, 1]                                          # the inter-area mode shape
    assert np.sign(shape[0]) == np.sign(shape[1]) != np.sign(shape[2]) == np.sign(shape[3])


# ----------------------------------------------------------------------------- command lines
@pytest.mark.parametrize('name', ['kundur_two_area', 'ieee39'])
def test_study_subcommands_run_on_the_real_grids(name, capsys):
    from tcsc_control.study.cli import main

    fault = {'kundur_two_area': ['--fault-bus', '8', '--trip-line', '8-9:2'],
             'ieee39': ['--fault-bus', '29']}[name]
    for argv in (['powerflow'], ['modes'], ['tcsc-ratings'],
                 ['simulate', '--duration', '2', '--fault-cycles', '4'] + fault,
                 ['cct', '--duration', '2', '--tolerance', '0.01'] + fault):
        assert main(argv + ['--case', name, '--json']) == 0, argv
        payload = json.loads(capsys.readouterr().out)
        assert payload['case'] == name
        if argv[0] == 'powerflow':
            assert len(payload['buses']) == {'kundur_two_area': 11, 'ieee39': 39}[name]
            assert payload['max_schedule_mismatch_pu'] < 1e-9
        if argv[0] == 'simulate':
            assert payload['stable']
        if argv[0] == 'cct':
            assert payload['cct_s'] is not None and payload['cct_s'] > 4 / 60
        if argv[0] == 'tcsc-ratings':
            assert len(payload['tcscs']) == {'kundur_two_area': 2, 'ieee39': 3}[name]
            assert not any(t['overcompensating'] for t in payload['tcscs'])
