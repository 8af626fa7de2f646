"""Classical SMIB plant (3.12)-(3.13): case data, dynamics, events, circuit, step API."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tcsc_sim.case import CaseError, load_case
from tcsc_sim.events import (Fault, LineTrip, MechanicalPowerModulation, ParameterOverride,
                             Scenario, ScenarioError, VoltageModulation)
from tcsc_sim.plants.classical_smib import ClassicalSmibCase, ClassicalSmibSimulator, SmibInputError


@pytest.fixture(scope='module')
def case() -> ClassicalSmibCase:
    return load_case('smib_classical')


def fault(cycles: float) -> Scenario:
    return Scenario(events=(Fault.cycles(bus=1, n_cycles=cycles),), duration_s=10.0)


def run_open_loop(sim, seconds: float, u: float = 0.0):
    s = sim.reset()
    for _ in range(int(round(seconds / sim.h_s))):
        s = sim.step([u])
    return s


def test_builtin_case_is_chapter3_data(case):
    assert isinstance(case, ClassicalSmibCase) and case.model == 'smib_classical'
    assert case.Be == pytest.approx(1 / 3, rel=1e-15)
    # Printed: umax = 0.06667, umin = -0.04762 (0-100 % of Xe), Tm = 0.252795.
    assert round(case.u_max, 5) == 0.06667 and round(case.u_min, 5) == -0.04762
    assert round(case.Tm, 6) == 0.252795
    assert case.M == 3.25 and case.V == 0.99 and case.E == 1.0 and case.omega_b == 377.0
    assert math.degrees(case.delta_e_rad) == pytest.approx(50.0)


def test_case_round_trip_and_overrides(case):
    again = ClassicalSmibCase.from_dict(case.to_dict(), 'rt')
    assert again == case
    low_d = case.with_overrides(D=-1.91)
    assert low_d.D == -1.91 and low_d.Be == case.Be
    with pytest.raises(CaseError, match='cannot override'):
        case.with_overrides(xyz=1.0)


@pytest.mark.parametrize('section, key, value, match', [
    ('network', 'xe', 0.0, 'network.xe'),
    ('network', 'xd_prime', -1.0, 'network.xd_prime'),
    ('network', 'xc_nominal', 4.0, 'xc_nominal'),
    ('machine', 'M', 0.0, 'machine.M'),
    ('machine', 'delta_e_deg', 120.0, 'delta_e_deg'),
    ('machine', 'E', 'one', 'machine.E'),
    ('infinite_bus', 'V', float('nan'), 'infinite_bus.V'),
    ('tcsc', 'compensation_max', 0.2, 'nominal compensation'),
    ('tcsc', 'compensation_max', 4.0, 'compensation_max'),
])
def test_bad_case_names_the_field(case, section, key, value, match):
    data = case.to_dict()
    data[section][key] = value
    with pytest.raises(CaseError, match=match):
        ClassicalSmibCase.from_dict(data, 'bad.yaml')


def test_bad_case_structure(case):
    data = case.to_dict()
    del data['machine']
    with pytest.raises(CaseError, match='machine'):
        ClassicalSmibCase.from_dict(data, 'bad.yaml')
    data = case.to_dict()
    data['machine']['H'] = 3.0
    with pytest.raises(CaseError, match='unknown field'):
        ClassicalSmibCase.from_dict(data, 'bad.yaml')


def test_no_fault_stays_at_equilibrium(case):
    sim = case.make_simulator(Scenario(duration_s=10.0))
    s = run_open_loop(sim, 10.0)
    assert abs(s.extra['delta_dev_rad']) < 1e-9 and abs(s.extra['omega_dev_pu']) < 1e-12
    assert s.electrical_power_pu[0] == pytest.approx(case.Tm, abs=1e-12)


def test_uncontrolled_10_cycle_fault_loses_synchronism(case):
    for integ in ('rk4', 'euler', 'euler_semi'):
        sim = case.make_simulator(fault(10), integrator=integ)
        run_open_loop(sim, 3.0)
        assert sim.lost_synchronism and not sim.stable
        assert 0.4 < sim.lost_synchronism_at_s < 1.0


def test_rk4_step_size_convergence(case):
    # A stable uncontrolled case (3-cycle fault): halving the sub-step changes δ by < 1e-6 rad.
    finals = []
    for n in (10, 20):
        sim = case.make_simulator(fault(3), substeps=n)
        traj = []
        sim.reset()
        for _ in range(1000):
            traj.append(sim.step([0.01]).extra['delta_dev_rad'])
        assert not sim.lost_synchronism
        finals.append(np.array(traj))
    assert np.max(np.abs(finals[0] - finals[1])) < 1e-6


def test_fault_sets_e_to_zero_and_clears_exactly(case):
    sim = case.make_simulator(fault(10))
    s = sim.reset()
    assert s.fault_on and s.extra['E_pu'] == 0.0
    # During the fault Pe = 0: the rotor accelerates with Tm/M (ω linear in t, D ω small).
    s = sim.step([0.05])
    assert s.electrical_power_pu[0] == 0.0
    assert s.extra['omega_dev_pu'] == pytest.approx(case.Tm / case.M * 0.01, rel=1e-2)
    for _ in range(16):
        s = sim.step([0.0])
    assert s.t_s == pytest.approx(0.17) and not s.fault_on and s.extra['E_pu'] == 1.0
    # Euler: fault status at t_k, so 17 faulted samples (0.17 s) for 10 cycles.
    eu = case.make_simulator(fault(10), integrator='euler')
    eu.reset()
    flags = [eu.fault_on(k * 0.01) for k in range(20)]
    assert flags.index(False) == 17


def test_euler_is_one_forward_step(case):
    sim = case.make_simulator(fault(10), integrator='euler')
    sim.reset()
    s1 = sim.step([0.0])
    # From the equilibrium under the fault: ω1 = h Tm/M, δ1 = 0 (δ uses ω0 = 0).
    assert s1.extra['delta_dev_rad'] == 0.0
    assert s1.extra['omega_dev_pu'] == pytest.approx(0.01 * case.Tm / case.M, rel=1e-14)
    semi = case.make_simulator(fault(10), integrator='euler_semi')
    semi.reset()
    s1 = semi.step([0.0])
    assert s1.extra['delta_dev_rad'] == pytest.approx(0.01 * 377 * 0.01 * case.Tm / case.M, rel=1e-14)


def test_tcsc_phasors_satisfy_the_circuit(case):
    sim = case.make_simulator(Scenario())
    s = sim.reset()
    for u in (0.0, 0.05, -0.04):
        v = sim.bus_phasors(0.3, u, 1.0, 0.99)
        e = np.exp(1j * (case.delta_e_rad + 0.3))
        i = (e - 0.99) / (1j / (case.Be + u))
        xc = case.xd_prime + case.xt + case.xe - 1.0 / (case.Be + u)
        assert abs((e - v[0]) - 1j * case.xd_prime * i) < 1e-12
        assert abs((v[0] - v[1]) - 1j * case.xt * i) < 1e-12
        assert abs((v[1] - v[2]) - (-1j * xc) * i) < 1e-12      # the capacitor
        assert abs((v[2] - v[3]) - 1j * case.xe * i) < 1e-12
        # Power into the infinite bus equals E V sin δ (Be + u).
        p = (v[3] * np.conj(i)).real
        assert p == pytest.approx(0.99 * math.sin(case.delta_e_rad + 0.3) * (case.Be + u), rel=1e-12)
    assert s.tcsc_phasors.shape == (1, 4)
    v = sim.bus_phasors(0.0, 0.0, 1.0, 0.99)
    np.testing.assert_allclose(s.tcsc_phasors[0], [abs(v[1]), np.angle(v[1]), abs(v[2]), np.angle(v[2])])


def test_sample_conventions(case):
    sim = case.make_simulator(Scenario())
    s = sim.reset()
    assert s.k == 0 and s.t_s == 0.0
    assert s.rel_angles_rad.shape == (1,) and s.rel_angles_rad[0] == pytest.approx(case.delta_e_rad)
    assert s.speeds_pu.shape == (1,) and s.speeds_pu[0] == 1.0
    assert sim.machine_ids == (1,) and sim.n_tcsc == 1
    s = sim.step([1.0])  # clamped
    assert s.u_pu[0] == pytest.approx(case.u_max) and sim.clamped_commands == 1
    assert s.k == 1 and s.t_s == pytest.approx(0.01)


def test_simulator_protocol():
    from tcsc_sim import simulator
    sim = load_case('smib_classical').make_simulator(Scenario())
    assert isinstance(sim, simulator.Simulator)


def test_modulations_and_overrides(case):
    sc = Scenario(events=(VoltageModulation(0.125, 3.77), MechanicalPowerModulation(0.05, 4.54),
                          ParameterOverride('D', -1.91)))
    sim = case.make_simulator(sc)
    s = sim.reset()
    assert s.extra['V_pu'] == pytest.approx(0.99 + 0.125)
    assert s.extra['Tm_pu'] == pytest.approx(case.Tm + 0.05)
    assert s.extra['D_pu'] == -1.91
    for _ in range(50):
        s = sim.step([0.0])
    assert s.extra['V_pu'] == pytest.approx(0.99 + 0.125 * math.cos(3.77 * 0.5))
    assert abs(s.extra['delta_dev_rad']) > 1e-3  # the modulations move the rotor


@pytest.mark.parametrize('event, match', [
    (LineTrip(2, 3), 'single line'),
    (Fault(bus=9, duration_s=0.1), 'buses'),
    (Fault(bus=2, duration_s=0.1, trip_line=(2, 3)), 'trip_line'),
    (ParameterOverride('Xe', 1.0), 'accepts'),
    (ParameterOverride('M', -1.0), 'M'),
    (MechanicalPowerModulation(0.1, 1.0, machine=2), 'machine 1'),
])
def test_unsupported_events_raise(case, event, match):
    with pytest.raises(ScenarioError, match=match):
        case.make_simulator(Scenario(events=(event,)))


def test_bad_commands_and_options(case):
    sim = case.make_simulator(Scenario())
    sim.reset()
    with pytest.raises(SmibInputError, match='1 element'):
        sim.step([0.0, 0.0])
    with pytest.raises(SmibInputError, match='finite'):
        sim.step([float('nan')])
    with pytest.raises(ValueError, match='integrator'):
        case.make_simulator(Scenario(), integrator='rk45')
    with pytest.raises(ValueError, match='h_s'):
        case.make_simulator(Scenario(), h_s=0.0)
    with pytest.raises(ValueError, match='substeps'):
        ClassicalSmibSimulator(case, Scenario(), substeps=0)
