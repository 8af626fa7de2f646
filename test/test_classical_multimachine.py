"""Classical multimachine dynamics: Chapter 4 contingencies and numerical checks (Sec. 2.5)."""
from __future__ import annotations

import numpy as np
import pytest

from tcsc_sim.case import load_case
from tcsc_sim.events import (Fault, LineTrip, MechanicalPowerModulation, ParameterOverride,
                             Scenario, ScenarioError, VoltageModulation)
from tcsc_sim.routines.metrics import matrix_pencil_modes
from tcsc_sim.grid.network import build_psp_network
from tcsc_sim.simulator import make_simulator, run_closed_loop

#: the ±0.5 p.u. (and wider) ranges of the first package version over-compensate most lines; the
#: network-algebra and location tests below keep them on purpose (tcsc_sim.grid.tcsc_rating)
LEGACY = 'legacy ±0.5 p.u. range, network algebra / location test'


@pytest.fixture(scope='module')
def case():
    return load_case('four_machine')


def run(case, events=(), duration=10.0, **opts):
    return run_closed_loop(make_simulator(case, Scenario(tuple(events), duration), **opts))


def test_contingency_1_gen2_20_cycles_stable_but_poorly_damped(case):
    tr = run(case, [Fault.cycles(2, 20)])
    assert tr.stable and tr.lost_synchronism_at_s is None
    rel = np.degrees(tr.rel_angles_rad)
    early = np.ptp(rel[(tr.t_s >= 0) & (tr.t_s < 2)], axis=0)
    late = np.ptp(rel[(tr.t_s >= 8) & (tr.t_s <= 10)], axis=0)
    # still swinging 8-10 s after the fault: more than a quarter of the first swings (gens 2, 4)
    assert late[0] > 0.25 * early[0] and late[2] > 0.25 * early[2]
    fit = matrix_pencil_modes(tr.t_s[tr.t_s > 1], tr.rel_angles_rad[tr.t_s > 1])
    least = [m for m in fit.modes if m.freq_hz > 0.05][0]
    assert least.damping_ratio < 0.05 and 0.9 < least.freq_hz < 1.1


@pytest.mark.parametrize('bus, cycles', [(3, 3), (4, 10)])
def test_contingencies_2_and_3_lose_synchronism(case, bus, cycles):
    tr = run(case, [Fault.cycles(bus, cycles)])
    assert not tr.stable
    assert 0.5 < tr.lost_synchronism_at_s < 10.0
    assert np.max(np.abs(np.degrees(tr.rel_angles_rad[-1]))) > 180.0   # the machines slip poles


def test_no_fault_run_stays_at_equilibrium(case):
    tr = run(case)
    assert tr.stable
    assert np.max(np.abs(tr.rel_angles_rad - tr.rel_angles_rad[0])) < 1e-9
    assert np.max(np.abs(tr.speeds_pu - 1.0)) < 1e-12


def test_step_size_convergence_default_method(case):
    """Halving the integration step changes the angles by < 1e-6 rad over 10 s (contingency 1)."""
    a = run(case, [Fault.cycles(2, 20)])
    b = run(case, [Fault.cycles(2, 20)], substeps=2)
    assert np.max(np.abs(a.rel_angles_rad - b.rel_angles_rad)) < 1e-6


def test_step_size_convergence_rk4(case):
    a = run(case, [Fault.cycles(2, 20)], method='rk4', substeps=2)
    b = run(case, [Fault.cycles(2, 20)], method='rk4', substeps=4)
    c = run(case, [Fault.cycles(2, 20)], method='rk6', substeps=4)
    assert np.max(np.abs(a.rel_angles_rad - b.rel_angles_rad)) < 1e-6
    # fourth order: the 2->4 difference is ~15/16 of the error of the coarse run
    ea, eb = (np.max(np.abs(x.rel_angles_rad - c.rel_angles_rad)) for x in (a, b))
    assert 10 < ea / eb < 24


def test_event_inside_a_control_interval_is_exact(case):
    """A fault from t = 5 ms to 5 ms + 7.5 cycles (not on the 1-cycle grid) gives the same samples
    as a run on a 10x finer grid on which both instants lie."""
    ev = [Fault(bus=4, t_s=0.005, duration_s=0.125)]
    coarse = run(case, ev, duration=3.0)
    fine = run(case, ev, duration=3.0, h_s=1 / 600)
    assert np.max(np.abs(coarse.rel_angles_rad - fine.rel_angles_rad[::10])) < 1e-8


def test_python_and_compiled_backends_agree(case):
    a = run(case, [Fault.cycles(3, 2)], duration=3.0, backend='python')
    b = run(case, [Fault.cycles(3, 2)], duration=3.0, backend='compiled')
    assert np.max(np.abs(a.rel_angles_rad - b.rel_angles_rad)) < 1e-11


def test_fault_with_line_trip_changes_post_fault_network(case):
    ev = [Fault.cycles(8, 5, trip_line=(7, 8))]
    sim = make_simulator(case, Scenario(tuple(ev), 3.0))
    tr = run_closed_loop(sim)
    plain = run(case, [Fault.cycles(8, 5)], duration=3.0)
    assert tr.stable
    assert np.max(np.abs(tr.rel_angles_rad - plain.rel_angles_rad)) > 1e-3
    # measured Pe equals the post-fault (line 7-8 out) network at the final state
    d, _ = sim.state
    net = build_psp_network(case, out_of_service=[(7, 8)])
    assert np.allclose(tr.electrical_power_pu[-1], net.electrical_power(d, [0.0]), atol=1e-12)
    assert sim.topology(2.0) == ((), ((7, 8, '1'),))      # (faulted buses, circuits out)


def test_line_trip_without_fault_moves_to_a_new_equilibrium(case):
    tr = run(case, [LineTrip(6, 8, t_s=0.5)], duration=10.0)
    before = tr.rel_angles_rad[tr.t_s <= 0.5]
    assert np.max(np.abs(before - before[0])) < 1e-12
    assert np.max(np.abs(tr.rel_angles_rad[-1] - tr.rel_angles_rad[0])) > np.radians(1.0)


def test_fault_at_a_load_bus_and_at_the_tcsc_bus(case):
    """The default TCSC sits in line 3-7: a fault at bus 3 grounds its "from" phasor, one at bus 7
    its "to" phasor (rows [V_from, θ_from, V_to, θ_to])."""
    for bus in (5, 3, 7):
        tr = run(case, [Fault.cycles(bus, 3)], duration=2.0)
        assert np.all(np.isfinite(tr.rel_angles_rad))
        during = tr.tcsc_phasors[1:3]          # samples inside the fault
        if bus == 3:
            assert np.all(during[:, 0, 0] == 0.0)
        if bus == 7:
            assert np.all(during[:, 0, 2] == 0.0)


def test_parameter_overrides_and_modulation(case):
    # more mechanical power on machine 4: the machine advances
    tr = run(case, [ParameterOverride('Pm', 0.2, machine=4)], duration=2.0)
    assert tr.rel_angles_rad[-1, 2] > tr.rel_angles_rad[0, 2] + 0.05
    # a negative damping does not move the equilibrium (D multiplies the speed deviation)
    tr = run(case, [ParameterOverride('D', -0.5, machine=2)], duration=2.0)
    assert np.max(np.abs(tr.rel_angles_rad - tr.rel_angles_rad[0])) < 1e-9
    tr = run(case, [MechanicalPowerModulation(0.02, 2 * np.pi * 1.0, machine=4)], duration=5.0)
    assert np.ptp(tr.rel_angles_rad[:, 2]) > np.radians(0.5)
    with pytest.raises(ScenarioError, match="allowed: \\['D', 'M', 'Pm', 'E'\\]"):
        make_simulator(case, Scenario((ParameterOverride('Xd', 1.0),)))
    with pytest.raises(ScenarioError, match='infinite bus'):
        make_simulator(case, Scenario((VoltageModulation(0.1, 3.77),)))
    with pytest.raises(ScenarioError, match='fault bus 9'):
        make_simulator(case, Scenario((Fault.cycles(9, 3),)))
    with pytest.raises(ScenarioError, match='no such line'):
        make_simulator(case, Scenario((LineTrip(1, 2),)))
    with pytest.raises(ScenarioError, match='line 3-7 carries a TCSC'):   # the default TCSC
        make_simulator(case, Scenario((Fault.cycles(3, 3, trip_line=(3, 7)),)))


def test_transconductance_free_plant_option(case):
    tr = run(case, [Fault.cycles(2, 20)], duration=3.0, transconductances=False)
    g = run(case, [Fault.cycles(2, 20)], duration=3.0)
    assert np.max(np.abs(tr.rel_angles_rad - g.rel_angles_rad)) > 1e-2
    still = run(case, duration=5.0, transconductances=False)
    assert np.max(np.abs(still.rel_angles_rad - still.rel_angles_rad[0])) < 1e-9


@pytest.mark.parametrize('faulted', [(), (6,), (3,)])
def test_low_rank_u_update_is_exact(case, faulted):
    """The per-command Woodbury update of Yred(u) and W(u) equals the direct PSP solve."""
    from tcsc_sim.grid.multimachine_case import Tcsc
    from tcsc_sim.plants.classical_multimachine import ClassicalMultimachineSimulator
    for c in (case, case.with_tcscs([Tcsc((6, 7), -.5, .5, allow_overcompensation=LEGACY),
                                     Tcsc((6, 8), -.5, .5, allow_overcompensation=LEGACY),
                                     Tcsc((4, 8), -1, 1, allow_overcompensation=LEGACY)])):
        sim = ClassicalMultimachineSimulator(c, Scenario())
        topo = (faulted, ())
        net = sim.network(topo)
        u = np.linspace(-0.4, 0.45, len(c.tcscs))
        _, Y, W, *_ = sim._reduced(topo, u)
        d = sim.delta0 + 0.1
        e = sim.E * np.exp(1j * d)
        assert np.max(np.abs(Y - net.reduced_admittance(u))) < 1e-13
        assert np.max(np.abs(W @ e - net.tcsc_voltages(d, u))) < 1e-13


def test_against_an_independent_reference_solution(case):
    """Full augmented network solved at every RHS call + scipy DOP853 (tight tolerances) vs the
    simulator (PSP / Woodbury / generated RK6), with a fault, a line trip and a held u != 0."""
    from scipy.integrate import solve_ivp

    from tcsc_sim.grid.network import full_bus_voltages, operating_conditions

    op = operating_conditions(case)
    E, Pm = np.abs(op.E), op.Pm
    M = np.array([g.M for g in case.generators])
    D = np.array([g.D for g in case.generators])
    u = np.array([0.2])

    def rhs(faulted, out):
        def f(t, x):
            d, s = x[:4], x[4:]
            _, I = full_bus_voltages(case, d, u, faulted_bus=faulted, out_of_service=out, op=op)
            pe = (E * np.exp(1j * d) * np.conj(I)).real
            return np.concatenate([case.omega_b * s, (Pm - pe - D * s) / M])
        return f

    x = np.concatenate([np.angle(op.E), np.zeros(4)])
    t_clear = 6 / 60
    seg1 = solve_ivp(rhs(4, ()), (0, t_clear), x, method='DOP853', rtol=1e-12, atol=1e-13)
    seg2 = solve_ivp(rhs(None, ((6, 8),)), (t_clear, 2.0), seg1.y[:, -1], method='DOP853',
                     rtol=1e-12, atol=1e-13)
    ref = seg2.y[:4, -1]

    class Hold:
        def reset(self):
            pass

        def compute(self, sample):
            return u

        def diagnostics(self):
            return {}

    scen = Scenario((Fault.cycles(4, 6, trip_line=(6, 8)),), 2.0)
    for substeps, tol in ((1, 1e-7), (4, 1e-8)):     # default (RK6 x1): ~2e-8, its own error
        sim = make_simulator(case, scen, substeps=substeps)
        tr = run_closed_loop(sim, Hold())
        d, _ = sim.state
        assert np.max(np.abs((d[1:] - d[0]) - (ref[1:] - ref[0]))) < tol
        assert np.max(np.abs(tr.rel_angles_rad[-1] - (ref[1:] - ref[0]))) < tol


# -------------------------------------------------------------------------- ieee39 (compiled backend)
class _Dither:
    """u_k = 0.1 u_max sin(0.7 k + l): a new command at every sample (as bench_real_grids)."""

    def __init__(self, sim):
        self.sim, self.k = sim, 0

    def reset(self):
        self.k = 0

    def compute(self, sample):
        self.k += 1
        return 0.1 * self.sim.u_max * np.sin(0.7 * self.k + np.arange(self.sim.n_tcsc))

    def diagnostics(self):
        return {}


def test_ieee39_default_backend_converged_with_u_changing_every_sample():
    """The benchmark's setting (ieee39, 10 s at 1-cycle sampling, default RK6 x1, the compiled backend):
    halving the step changes the angles by < 1e-6 rad, with u fixed and with u changing."""
    scen = Scenario((Fault.cycles(16, 4),), 10.0)
    for ctrl in (None, _Dither):
        runs = []
        for substeps in (1, 2):
            sim = make_simulator('ieee39', scen, substeps=substeps)
            assert sim.backend == 'compiled'
            runs.append(run_closed_loop(sim, ctrl(sim) if ctrl else None))
        assert runs[0].stable
        assert np.max(np.abs(runs[0].rel_angles_rad - runs[1].rel_angles_rad)) < 1e-6


def test_ieee39_with_u_changing_against_an_independent_integration():
    """Full augmented network solved at every RHS call (u held per interval) + scipy DOP853 vs the
    default simulator (PSP / Woodbury per command / compiled RK6), a fault and a new u per sample;
    and the compiled and Python backends agree to round-off."""
    from scipy.integrate import solve_ivp

    from tcsc_sim.grid.network import full_bus_voltages, operating_conditions

    c = load_case('ieee39')
    op = operating_conditions(c)
    E, Pm = np.abs(op.E), op.Pm
    M = np.array([g.M for g in c.generators])
    D = np.array([g.D for g in c.generators])
    n = c.n_gen
    scen = Scenario((Fault.cycles(16, 4),), 1.0)
    sim = make_simulator(c, scen)
    tr = run_closed_loop(sim, _Dither(sim))
    h = sim.h_s
    x = np.concatenate([np.angle(op.E), np.zeros(n)])
    ref = [x[:n]]
    for k in range(len(tr.t_s) - 1):
        u = tr.u_pu[k]
        faulted = 16 if k < 4 else None

        def f(t, x, u=u, faulted=faulted):
            d, s = x[:n], x[n:]
            _, I = full_bus_voltages(c, d, u, faulted_bus=faulted, op=op)
            pe = (E * np.exp(1j * d) * np.conj(I)).real
            return np.concatenate([c.omega_b * s, (Pm - pe - D * s) / M])
        x = solve_ivp(f, (k * h, (k + 1) * h), x, method='DOP853', rtol=1e-12, atol=1e-13).y[:, -1]
        ref.append(x[:n])
    ref = np.array(ref)
    others = [i for i in range(n) if i != c.reference]
    rel = ref[:, others] - ref[:, [c.reference]]
    assert np.max(np.abs(tr.u_pu[1:-1] - tr.u_pu[:-2])) > 0.1          # u does change
    assert np.max(np.abs(tr.rel_angles_rad - tr.rel_angles_rad[0])) > 0.05
    err = np.max(np.abs(tr.rel_angles_rad - rel))
    print(f"ieee39, u changing: max |simulator - DOP853| = {err:.1e} rad")
    assert err < 1e-7
    py = make_simulator(c, scen, backend='python')
    assert np.max(np.abs(run_closed_loop(py, _Dither(py)).rel_angles_rad - tr.rel_angles_rad)) < 1e-12


def test_compiled_backend_with_a_mechanical_power_modulation_against_dop853(case):
    """Pm varying inside the interval (the per-stage Pm table of the compiled RK) against scipy
    DOP853 on the same reduced network with the same Pm(t): four machines, u = 0, 2 s."""
    from scipy.integrate import solve_ivp

    mod = MechanicalPowerModulation(0.05, 2 * np.pi * 1.3, machine=4)
    sim = make_simulator(case, Scenario((mod,), 2.0))
    assert sim.backend == 'compiled'                       # forced by the modulation
    tr = run_closed_loop(sim)
    Y = sim._reduced(sim._topo_initial, np.zeros(sim.n_tcsc))[1]
    E, M, D, n = sim.E, sim.M, sim.D, case.n_gen

    def f(t, x):
        d, s = x[:n], x[n:]
        z = E * np.exp(1j * d)
        pe = (np.conj(z) * (Y @ z)).real
        return np.concatenate([sim.omega_b * s, (sim._pm_of_t(t) - pe - D * s) / M])

    x0 = np.concatenate([sim.delta0, np.zeros(n)])
    sol = solve_ivp(f, (0.0, 2.0), x0, method='DOP853', rtol=1e-12, atol=1e-13, t_eval=tr.t_s)
    d = sol.y[:n].T
    others = [i for i in range(n) if i != case.reference]
    rel = d[:, others] - d[:, [case.reference]]
    assert np.ptp(tr.rel_angles_rad[:, 2]) > np.radians(0.5)      # the modulation moves it
    assert np.max(np.abs(tr.rel_angles_rad - rel)) < 1e-8


def test_compiled_kernels_run_where_numba_cannot_cache():
    """No writable cache location (numba's only locator here is the zip-file one, which serves no
    regular file; numba's njit(cache=True) then raises at decoration): the kernels compile
    uncached instead of failing at import."""
    import os
    import subprocess
    import sys

    code = ('import numpy as np\n'
            'from tcsc_sim.plants import swing_kernel\n'
            'from tcsc_control.multimachine import objective_kernel\n'
            'out = np.zeros((1, 2), complex)\n'
            'assert objective_kernel._factors(np.array([0.1]), np.array([[0.5j]]), out)\n'
            'd, s = np.zeros(2), np.array([0.0, 0.01])\n'
            'swing_kernel.advance(d, s, 1, 0.01, np.zeros((1, 1)), np.ones(1), np.zeros(1), '
            'np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(2), np.ones(2), np.zeros(2), 1.0, '
            'np.empty((0, 1, 2)))\n'
            'assert d[1] > 0\n'
            'print("ok")\n')
    env = dict(os.environ, NUMBA_CACHE_LOCATOR_CLASSES='ZipCacheLocator')
    env.pop('NUMBA_CACHE_DIR', None)
    r = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == 'ok'
