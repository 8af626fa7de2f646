"""Independent oracle for the classical multimachine plant with a TCSC command (Sec. 2.5).

The model below is built from the case *data* only (no tcsc_sim.grid.network / powerflow / classical
code): the bus admittance matrix of the lines, the TCSC as y_line + j u on its line ((2.57)-(2.64):
+ j u Fr4 between its two buses), loads as constant admittances y = -conj(S)/|V|^2 with S the
injection the network gives at the printed initialization voltages, generator internal nodes
E∠δ behind j x'd with E = V + j x'd conj(S/V) and Pm = Re S, Kron reduction to the internal nodes,
and the swing equations of tcsc_sim/plants/classical_multimachine.py's docstring (every machine integrated):
    dδ/dt = ω_b ω,   M dω/dt = Pm - Pe - D ω     (ω = speed deviation, p.u.),
integrated with scipy's DOP853 (rtol 1e-11, atol 1e-12) over each zero-order-hold interval.

It pins the open-loop response used in test_ch4_design (u = +0.1 held 1 s: δ2/δ3/δ4 +4.98/-1.36/
+2.82°) to an independent computation. (A quick model taking Pm and E from the *scheduled*
generator p_pu and the printed loads instead gives 4.39/-2.02/2.18°: that start is not an
equilibrium, it drifts by ~-0.7° per second with u = 0.)
"""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tcsc_sim.case import load_case
from tcsc_sim.events import Fault, Scenario
from tcsc_sim.simulator import make_simulator

CASE = 'four_machine_tcsc67'
H = 1 / 60


class Oracle:
    def __init__(self, name):
        c = self.case = load_case(name)
        self.buses = c.bus_numbers
        self.bi = {b: i for i, b in enumerate(self.buses)}
        nb = len(self.buses)
        self.ng = c.n_gen
        self.V = np.array([c.powerflow[b][0] * np.exp(1j * c.powerflow[b][1]) for b in self.buses])
        self.tline = {(min(t.line), max(t.line)): t for t in c.tcscs}
        assert len(c.tcscs) == 1
        S = self.V * np.conj(self.ybus(0.0) @ self.V)          # injections at the printed voltages
        self.gb = [self.bi[g.bus] for g in c.generators]
        self.yload = np.array([0j if i in self.gb else -np.conj(S[i]) / abs(self.V[i]) ** 2
                               for i in range(nb)])
        self.xd = np.array([g.xd_prime for g in c.generators])
        Vg, Sg = self.V[self.gb], S[self.gb]
        Eph = Vg + 1j * self.xd * np.conj(Sg / Vg)
        self.E, self.delta0, self.Pm = np.abs(Eph), np.angle(Eph), Sg.real
        self.M = np.array([g.M for g in c.generators])
        self.D = np.array([g.D for g in c.generators])
        self.others = [i for i in range(self.ng) if i != c.reference]

    def ybus(self, u):
        Y = np.zeros((len(self.buses),) * 2, complex)
        for ln in self.case.lines:
            i, j = self.bi[ln.from_bus], self.bi[ln.to_bus]
            t = self.tline.get(ln.key)
            x = ln.x_pu - (t.nominal_compensation_pu if t else 0.0)
            y = 1 / complex(ln.r_pu, x) + (1j * u if t else 0.0)
            Y[i, i] += y + 0.5j * ln.b_pu
            Y[j, j] += y + 0.5j * ln.b_pu
            Y[i, j] -= y
            Y[j, i] -= y
        return Y

    def yred(self, u, faulted=()):
        """Admittance seen by the internal nodes; a faulted bus is grounded (V = 0)."""
        ng = self.ng
        Yb = self.ybus(u) + np.diag(self.yload)
        keep = [i for i in range(len(self.buses)) if self.buses[i] not in faulted]
        Yf = np.zeros((ng + len(keep),) * 2, complex)
        Yf[ng:, ng:] = Yb[np.ix_(keep, keep)]
        for k, i in enumerate(self.gb):
            y = 1 / (1j * self.xd[k])
            Yf[k, k] += y
            if i in keep:
                p = ng + keep.index(i)
                Yf[p, p] += y
                Yf[k, p] -= y
                Yf[p, k] -= y
        return Yf[:ng, :ng] - Yf[:ng, ng:] @ np.linalg.solve(Yf[ng:, ng:], Yf[ng:, :ng])

    def pe(self, d, Yr):
        e = self.E * np.exp(1j * d)
        return (e * np.conj(Yr @ e)).real

    def run(self, useq, fault=None):
        """Relative angles (rad) at samples 0..len(useq); fault: (bus, clear time) from t = 0."""
        ng, wb = self.ng, self.case.omega_b

        def rhs(t, x, Yr):
            return np.concatenate([wb * x[ng:], (self.Pm - self.pe(x[:ng], Yr) - self.D * x[ng:]) / self.M])

        x = np.concatenate([self.delta0, np.zeros(ng)])
        rel = lambda x: x[self.others] - x[self.case.reference]
        out = [rel(x)]
        for k, u in enumerate(useq):
            cuts = [k * H, (k + 1) * H]
            if fault and cuts[0] < fault[1] < cuts[1]:
                cuts.insert(1, fault[1])
            for t0, t1 in zip(cuts[:-1], cuts[1:]):
                f = (fault[0],) if fault and 0.5 * (t0 + t1) < fault[1] else ()
                sol = solve_ivp(rhs, (t0, t1), x, method='DOP853', rtol=1e-11, atol=1e-12,
                                args=(self.yred(u, f),))
                x = sol.y[:, -1]
            out.append(rel(x))
        return np.array(out)


def package(useq, scenario, name=CASE):
    sim = make_simulator(name, scenario)
    out = [sim.reset().rel_angles_rad]
    out += [sim.step(np.array([u])).rel_angles_rad for u in useq]
    return np.array(out)


@pytest.fixture(scope='module')
def oracle():
    return Oracle(CASE)


def test_oracle_starts_at_equilibrium(oracle):
    assert np.max(np.abs(oracle.Pm - oracle.pe(oracle.delta0, oracle.yred(0.0)))) < 1e-12


UCASES = {'+0.1': [0.1] * 60, '-0.1': [-0.1] * 60,
          'alternating': [0.1 if (k // 6) % 2 == 0 else -0.1 for k in range(60)]}


@pytest.mark.parametrize('label', list(UCASES))
def test_plant_matches_independent_oracle_with_tcsc_command(oracle, label):
    useq = UCASES[label]
    ref = oracle.run(useq)
    got = package(useq, Scenario(duration_s=1.0))
    assert np.max(np.abs(got - ref)) < 1e-8          # observed ~5e-11 rad (RK6, h = 1/60)


def test_open_loop_step_pin_is_independent(oracle):
    """The +0.1 p.u. / 1 s response pinned in test_ch4_design (TCSC in line 6-7,
    four_machine_tcsc67), from the oracle; and the default case (TCSC in line 3-7) against an
    oracle built from its own data."""
    d = np.degrees(oracle.run(UCASES['+0.1']))
    assert np.allclose(d[-1] - d[0], [4.98, -1.36, 2.82], atol=0.01)
    assert np.max(np.abs(package(UCASES['+0.1'], Scenario(duration_s=1.0), 'four_machine_tcsc67')
                         - np.radians(d))) < 1e-8
    ref = Oracle('four_machine').run(UCASES['+0.1'])
    assert np.max(np.abs(package(UCASES['+0.1'], Scenario(duration_s=1.0), 'four_machine')
                         - ref)) < 1e-8


def test_plant_matches_oracle_through_a_fault(oracle):
    fault = Fault.cycles(3, 3)
    ref = oracle.run([0.0] * 120, fault=(fault.bus, fault.clear_s))
    got = package([0.0] * 120, Scenario(duration_s=2.0, events=(fault,)))
    assert np.max(np.abs(got - ref)) < 1e-7          # observed ~1.6e-9 rad
