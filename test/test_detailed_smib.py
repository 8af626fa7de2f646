"""Detailed SMIB (Sec. 2.2, the Chapter 5 plant): equilibrium, identities, convergence, contingencies, modes, bad input."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tcsc_sim.case import CaseError, load_case
from tcsc_sim.plants.detailed_smib import (DetailedSmibCase, critical_clearing_time, loses_synchronism,
                                    small_signal)
from tcsc_sim.events import Fault, LineTrip, ParameterOverride, Scenario, ScenarioError
from tcsc_sim.plants.machine_detailed import (DELTA, EF, ID, IF, IQ, VR, V1, V3, DetailedMachine,
                                       MachineDataError, MachineParams, network_to_dq)


@pytest.fixture(scope='module')
def case() -> DetailedSmibCase:
    return load_case('smib_detailed')


def run(case, scenario, steps, u=0.0, **opts):
    sim = case.make_simulator(scenario, **opts)
    out = [sim.reset()]
    for _ in range(steps):
        out.append(sim.step(u))
    return sim, out


def test_equilibrium_derivative_vanishes(case):
    sim = case.make_simulator(Scenario())
    assert np.max(np.abs(sim.state_derivative())) < 1e-9


def test_steady_state_identities(case):
    eq = case.equilibrium()
    p = case.machine
    x = eq.x0
    vd, vq = network_to_dq(eq.vt, x[DELTA])
    i_d, i_q = x[ID], x[IQ]
    assert vd == pytest.approx(-p.ra * i_d + p.xq * i_q, abs=1e-12)
    assert vq == pytest.approx(-p.ra * i_q - p.xd * i_d + p.xad * x[IF], abs=1e-12)
    pe = vd * i_d + vq * i_q
    qe = vq * i_d - vd * i_q
    assert pe == pytest.approx(case.p_pu, abs=1e-12)
    assert qe == pytest.approx(case.q_pu, abs=1e-12)
    te = DetailedMachine(p).electrical_torque(x)
    assert te == pytest.approx(pe + p.ra * (i_d ** 2 + i_q ** 2), abs=1e-12)
    assert eq.Tm == pytest.approx(te, abs=1e-15)
    # AVR: EF = xad iF, VR = KE EF, V3 = 0, V1 = Vt; Vref = Vt + KE EF/KA (exact equilibrium).
    assert x[EF] == pytest.approx(p.xad * x[IF])
    assert x[VR] == pytest.approx(case.avr.KE * x[EF]) and x[V3] == 0.0
    assert x[V1] == pytest.approx(case.vt_pu)
    assert eq.Vref == pytest.approx(case.vt_pu + case.avr.KE * x[EF] / case.avr.KA)
    # The network closes: Vt - V∞ = z_eq It with V∞ real.
    z0, z1 = case.line_impedances(0.0)
    assert abs(eq.vt - eq.Vinf - z0 * z1 / (z0 + z1) * eq.it) < 1e-12


def test_no_fault_run_stays_at_equilibrium(case):
    sim, out = run(case, Scenario(duration_s=10.0), 600)
    assert np.max(np.abs(sim.x - sim.eq.x0)) < 1e-6
    assert not out[-1].lost_synchronism


def test_sample_fields_and_mapping(case):
    sim = case.make_simulator(Scenario())
    s = sim.reset()
    for key in ('delta_rad', 'omega_pu', 'It_pu', 'Vt_pu', 'I_line_pu', 'EF_pu', 'x_tcsc_pu'):
        assert key in s.extra and math.isfinite(s.extra[key])
    assert s.extra['Vt_pu'] == pytest.approx(case.vt_pu, abs=1e-12)
    assert s.extra['It_pu'] == pytest.approx(abs(complex(case.p_pu, case.q_pu)) / case.vt_pu)
    # Two equal parallel lines: each carries half of the armature current.
    assert s.extra['I_line_pu'] == pytest.approx(0.5 * s.extra['It_pu'], rel=1e-9)
    assert s.rel_angles_rad[0] == pytest.approx(sim.eq.x0[DELTA])
    assert s.tcsc_phasors.shape == (1, 4)
    # TCSC mapping: u = 0 nominal 0.4, u_min -> no compensation, u_max -> 70 % of xe.
    assert case.tcsc_reactance(0.0) == pytest.approx(0.4)
    assert case.tcsc_reactance(case.u_min) == pytest.approx(0.0, abs=1e-12)
    assert case.tcsc_reactance(case.u_max) == pytest.approx(0.7)
    for u in (case.u_min, -0.2, 0.0, 0.5, case.u_max):
        assert case.susceptance_for_reactance(case.tcsc_reactance(u)) == pytest.approx(u)
    s = sim.step(10.0)
    assert sim.clamped_commands == 1 and s.u_pu[0] == pytest.approx(case.u_max)
    assert s.extra['x_tcsc_pu'] == pytest.approx(0.7)


def test_more_compensation_raises_power_transfer(case):
    # u > 0 (more compensation) lowers the series reactance: the rotor angle drops.
    sim, out = run(case, Scenario(), 180, u=0.3)
    d = np.array([s.rel_angles_rad[0] for s in out])
    assert np.mean(d[1:]) < d[0] - 0.01    # mean of the swing about the new equilibrium


def test_step_size_convergence(case):
    sc = Scenario(events=(Fault.cycles(1, 5, trip_line=(1, 2)),), duration_s=2.0)
    traj = {}
    for n in (16, 32, 64):
        _, out = run(case, sc, 120, substeps=n)
        traj[n] = np.array([[s.rel_angles_rad[0], s.speeds_pu[0]] for s in out])
    e1 = np.max(np.abs(traj[16] - traj[32]), axis=0)
    e2 = np.max(np.abs(traj[32] - traj[64]), axis=0)
    # Second order: halving the step divides the difference by about 4 (measured 4.2).
    assert np.all(e2 < e1 / 3.0)
    assert e2[0] < 0.02    # rad (measured 0.010 over the whole 2 s swing)
    assert e2[1] < 5e-4    # p.u. speed (measured 2.4e-4)


def test_seven_cycle_contingency_unstable_six_stable(case):
    assert loses_synchronism(case, 7 / 60)
    assert not loses_synchronism(case, 6 / 60, duration_s=10.0)


@pytest.mark.slow
def test_critical_clearing_time(case):
    cct = critical_clearing_time(case, tol_s=1e-3)
    assert 6 / 60 < cct < 7 / 60   # 0.1043 s at 16 substeps, 0.1047 s at 32 and 64


def _classical_first_swing(case, fault_s, t_end=1.5):
    """Classical model with E' behind x'd at the same operating point: peak angle deviation."""
    eq = case.equilibrium()
    xdp = case.machine.xd_transient
    e = eq.vt + 1j * xdp * eq.it
    z0, z1 = case.line_impedances(0.0)
    x_eq = (z0 * z1 / (z0 + z1)).imag
    b = abs(e) * eq.Vinf / (xdp + x_eq)
    d0 = math.atan2(e.imag, e.real)
    pm = b * math.sin(d0)
    m, wb = case.machine.M, case.machine.omega_b

    def f(t, y, on):
        pe = 0.0 if on else b * math.sin(y[0])
        return [wb * (y[1] - 1.0), (pm - pe) / m]

    s1 = solve_ivp(f, (0, fault_s), [d0, 1.0], args=(True,), rtol=1e-10, atol=1e-12)
    s2 = solve_ivp(f, (fault_s, t_end), s1.y[:, -1], args=(False,), rtol=1e-10, atol=1e-12,
                   max_step=1e-3)
    return np.max(s2.y[0]) - d0


@pytest.mark.parametrize('cycles', [1, 2, 3, 4])
def test_first_swing_matches_classical_for_small_fault(case, cycles):
    """Detailed vs classical (E' behind x'd) first swing, 1–4-cycle terminal faults, 32 steps per
    sample. The difference changes sign with the fault length (about +3.8° at 1 cycle, −5.2° at 4:
    DC-offset braking during the fault and the machine's transient saliency x'q = xq >> x'd are not
    in the classical model); it stays within 6°."""
    fault_s = cycles / 60
    _, out = run(case, Scenario(events=(Fault(1, 0.0, fault_s),), duration_s=1.5), 90, substeps=32)
    d = np.array([s.rel_angles_rad[0] for s in out])
    detailed = np.max(d) - d[0]
    classical = _classical_first_swing(case, fault_s)
    assert abs(math.degrees(detailed - classical)) < 6.0
    assert math.degrees(detailed) > 5.0    # a real swing, not a trivially small one


def test_small_signal_rotor_mode(case):
    r = small_signal(case)
    for key in ('rotor_with_avr', 'rotor_without_avr'):
        m = r[key]
        assert 1.0 < m.freq_hz < 3.0 and m.damping_ratio > 0.0
    assert np.all(r['eigenvalues_with_avr'].real < 0)
    assert len(r['eigenvalues_with_avr']) == 11
    # Without its rate feedback the high-gain (KA = 400) regulator takes damping from the rotor
    # mode (measured zeta 0.065 -> 0.043) and its own exciter mode goes unstable (§3.3.1).
    bare = small_signal(replace(case, avr=replace(case.avr, KF=0.0)))
    assert bare['rotor_with_avr'].damping_ratio < r['rotor_with_avr'].damping_ratio - 0.01
    assert np.max(bare['eigenvalues_with_avr'].real) > 0.0


def test_parameter_override_and_line_trip(case):
    sc = Scenario(events=(LineTrip(1, 2, 0.0), ParameterOverride('M', 6.5)), duration_s=2.0)
    sim, out = run(case, sc, 60)
    assert sim.machine.params.M == 6.5
    # After the trip the armature current equals the line current.
    assert out[-1].extra['I_line_pu'] == pytest.approx(out[-1].extra['It_pu'], rel=1e-9)


def test_event_edge_cases(case):
    # A zero-length fault does nothing (its line trip still happens); overlapping faults on both
    # buses are a terminal short while they overlap.
    sim, out = run(case, Scenario(events=(Fault(1, 0.0, 0.0),)), 30)
    assert np.max(np.abs(sim.x - sim.eq.x0)) < 1e-9 and not any(s.fault_on for s in out)
    sim, out = run(case, Scenario(events=(Fault(2, 0.0, 2 / 60), Fault(1, 1 / 60, 2 / 60))), 4)
    assert [s.fault_on for s in out] == [False, True, True, True, False]
    assert out[2].extra['Vt_pu'] == 0.0 and out[1].extra['vinf_pu'] == 0.0
    with pytest.raises(ScenarioError, match='machine 1'):
        from tcsc_sim.events import MechanicalPowerModulation
        case.make_simulator(Scenario(events=(MechanicalPowerModulation(0.1, 1.0, machine=2),)))


def test_bad_input(case):
    with pytest.raises(ScenarioError, match='Fault.bus'):
        case.make_simulator(Scenario(events=(Fault(3, 0.0, 0.1),)))
    with pytest.raises(ScenarioError, match='opened once'):
        case.make_simulator(Scenario(events=(LineTrip(1, 2, 0.0), LineTrip(2, 1, 0.5))))
    with pytest.raises(ScenarioError, match='only the parallel lines'):
        case.make_simulator(Scenario(events=(Fault(1, 0.0, 0.1, trip_line=(1, 3)),)))
    with pytest.raises(ScenarioError, match='not a parameter'):
        case.make_simulator(Scenario(events=(ParameterOverride('foo', 1.0),)))
    with pytest.raises(ValueError, match='finite'):
        case.make_simulator(Scenario()).step(float('nan'))
    base = {'model': 'smib_detailed'}
    with pytest.raises(CaseError, match='lines.xc_pu'):
        DetailedSmibCase.from_dict({**base, 'lines': {'xc_pu': 1.2}})
    with pytest.raises(CaseError, match='operating_point'):
        DetailedSmibCase.from_dict({**base, 'operating_point': {'p_pu': 1.0, 'q_pu': 0.5}})
    with pytest.raises(CaseError, match='unknown field'):
        DetailedSmibCase.from_dict({**base, 'bogus': 1})
    with pytest.raises(CaseError, match='machine'):
        DetailedSmibCase.from_dict({**base, 'machine': {'xkD': 0.5}})
    with pytest.raises(MachineDataError):
        MachineParams(xd=-1.0)


def test_cli_simulate_json(capsys, tmp_path):
    import json

    from tcsc_control.study.cli import main

    csv = tmp_path / 'smib.csv'
    rc = main(['simulate', '--case', 'smib_detailed', '--fault-bus', '1', '--fault-cycles', '7',
               '--trip-line', '1-2', '--duration', '2', '--json', '--csv', str(csv)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out['stable'] is False and out['lost_synchronism_at_s'] is not None
    assert out['samples'] == 121 and out['rel_angle_deg']['machines'] == [1]
    assert csv.read_text().splitlines()[0] == 't_s,rel_angle_deg_1,speed_pu_1,u_pu_1'
