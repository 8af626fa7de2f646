"""Detailed four-machine plant (Sec. 2.3, Sec. 5.9.4): 44 states, equilibrium, identities, contingencies."""
from __future__ import annotations


import numpy as np
import pytest

from tcsc_sim.case import CaseError, load_case
from tcsc_sim.plants.detailed_multimachine import DetailedMultimachineCase
from tcsc_sim.events import Fault, LineTrip, Scenario, ScenarioError
from tcsc_sim.plants.machine_detailed import (APPENDIX_A_MACHINE, DELTA, ID, IF, IQ, N_STATES,
                                       DetailedMachine, MachineBank, network_to_dq)


@pytest.fixture(scope='module')
def case() -> DetailedMultimachineCase:
    return load_case('four_machine_detailed')


def test_44_states_and_equilibrium(case):
    sim = case.make_simulator(Scenario())
    assert sim.x.size == 44
    assert np.max(np.abs(sim.state_derivative())) < 1e-9


def test_machine_scaling_and_identities(case):
    for g, p in zip(case.network.generators, case.machines):
        assert p.xd_transient == pytest.approx(g.xd_prime, rel=1e-12)
        assert p.M == g.M and p.D == g.D
        # time constants kept: T'd0 = xF/(ωb rF) as Appendix A's
        assert p.xF / p.rF == pytest.approx(APPENDIX_A_MACHINE.xF / APPENDIX_A_MACHINE.rF)
    eq = case.equilibrium()
    for i, p in enumerate(case.machines):
        x = eq.x0[:, i]
        vd, vq = network_to_dq(eq.vt[i], x[DELTA])
        assert vd == pytest.approx(-p.ra * x[ID] + p.xq * x[IQ], abs=1e-12)
        assert vq == pytest.approx(-p.ra * x[IQ] - p.xd * x[ID] + p.xad * x[IF], abs=1e-12)
        te = DetailedMachine(p).electrical_torque(x)
        pe = (eq.vt[i] * np.conj(eq.it[i])).real
        assert te == pytest.approx(pe + p.ra * abs(eq.it[i]) ** 2, abs=1e-12)


def test_bank_matches_single_machine(case):
    rng = np.random.default_rng(1)
    bank = MachineBank(case.machines, case.avrs)
    x = case.equilibrium().x0 + 0.05 * rng.standard_normal((N_STATES, 4))
    vd, vq = rng.standard_normal(4), rng.standard_normal(4)
    tm, vref = rng.random(4), 1.0 + 0.01 * rng.random(4)
    hold = np.array([False, True, False, False])
    dx = bank.derivatives(x, vd, vq, tm, vref, hold)
    for i in range(4):
        ref = DetailedMachine(case.machines[i], case.avrs[i]).derivatives(
            x[:, i], vd[i], vq[i], tm[i], vref[i], bool(hold[i]))
        np.testing.assert_allclose(dx[:, i], ref, rtol=1e-12, atol=1e-10)


def test_network_reduction_closes(case):
    sim = case.make_simulator(Scenario())
    out = sim.outputs()
    eq = case.equilibrium()
    # V_G = Z I_G reproduces the power-flow terminal voltages, and Pe the network injections.
    np.testing.assert_allclose(out['v_net'], eq.vt, atol=1e-12)
    # TCSC bus voltages (the default TCSC in line 3-7: buses 3, 7) equal the power-flow solution
    # (printed to 1e-7).
    from tcsc_sim.grid.network import operating_conditions
    v = operating_conditions(case.network).V
    idx = case.network.bus_index
    np.testing.assert_allclose(out['v_tcsc'], [v[idx[3]], v[idx[7]]], atol=1e-10)


def test_no_fault_run_stays(case):
    sim = case.make_simulator(Scenario())
    sim.reset()
    for _ in range(600):
        s = sim.step([0.0])
    assert np.max(np.abs(sim.x - case.equilibrium().x0.reshape(-1))) < 1e-6
    assert not s.lost_synchronism


def _run(case, scenario, steps, **opts):
    sim = case.make_simulator(scenario, **opts)
    out = [sim.reset()]
    for _ in range(steps):
        out.append(sim.step([0.0]))
    return sim, out


@pytest.mark.slow
def test_contingencies(case):
    # §5.9.4: 2-cycle terminal fault at gen 4 (captions: gen 2) -> unstable; 1 cycle -> stable.
    # The verdicts (2 cycles unstable, 1 cycle stable) are the published §5.9.4 result; the
    # deadlines lost_by are a regression pin: value produced by this code at commit 2204c10
    # (3.40 s and 1.83 s), not an independent result.
    for bus, lost_by in ((4, 3.5), (2, 2.0)):
        sim = case.make_simulator(Scenario(events=(Fault.cycles(bus, 2),)))
        sim.reset()
        while sim.lost_at is None and sim.t_s < lost_by:
            sim.step([0.0])
        assert sim.lost_at is not None, bus
    sim, out = _run(case, Scenario(events=(Fault.cycles(4, 1),)), 600)
    assert sim.lost_at is None


def test_step_size_convergence(case):
    sc = Scenario(events=(Fault.cycles(4, 1),))
    traj = {}
    for n in (8, 16, 32):
        _, out = _run(case, sc, 60, substeps=n)
        traj[n] = np.array([s.rel_angles_rad for s in out])
    e1 = np.max(np.abs(traj[8] - traj[16]))
    e2 = np.max(np.abs(traj[16] - traj[32]))
    assert e2 < e1 / 3.0
    assert e2 < 0.01


def test_sample_and_tcsc(case):
    sim = case.make_simulator(Scenario())
    s = sim.reset()
    assert s.rel_angles_rad.shape == (3,) and s.speeds_pu.shape == (4,)
    assert s.tcsc_phasors.shape == (1, 4)
    for key in ('It_pu_1', 'Vt_pu_4', 'EF_pu_2', 'I_line_pu_1', 'x_tcsc_pu_1'):
        assert key in s.extra
    assert s.extra['x_tcsc_pu_1'] == 0.0
    s = sim.step([0.3])
    assert s.extra['x_tcsc_pu_1'] != 0.0 and sim.clamped_commands == 0
    sim.step([2.0])
    assert sim.clamped_commands == 1


def test_bad_input(case):
    with pytest.raises(ScenarioError, match='unknown bus'):
        case.make_simulator(Scenario(events=(Fault(9, 0.0, 0.1),)))
    with pytest.raises(ScenarioError, match='line 3-7 carries a TCSC'):   # the default TCSC
        case.make_simulator(Scenario(events=(LineTrip(3, 7, 0.0),)))
    with pytest.raises(ScenarioError, match='no line'):
        case.make_simulator(Scenario(events=(LineTrip(1, 2, 0.0),)))
    with pytest.raises(ValueError, match='finite'):
        case.make_simulator(Scenario()).step([float('nan')])
    from tcsc_sim.events import VoltageModulation
    with pytest.raises(ScenarioError, match='infinite bus'):
        case.make_simulator(Scenario(events=(VoltageModulation(0.1, 1.0),)))
    with pytest.raises(CaseError, match='damping'):
        DetailedMultimachineCase.from_dict({'model': 'multimachine_detailed', 'damping': 'x'})
    with pytest.raises(CaseError, match='machine 1'):
        # Appendix A's +-2 regulator limits leave machine 1 without an equilibrium.
        DetailedMultimachineCase.from_dict({'model': 'multimachine_detailed'})


def test_cli_simulate_json(capsys):
    import json

    from tcsc_control.study.cli import main

    rc = main(['simulate', '--case', 'four_machine_detailed', '--fault-bus', '4', '--fault-cycles',
               '1', '--duration', '1', '--json'])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out['stable'] is True and out['samples'] == 61
    assert len(out['rel_angle_deg']['final']) == 3 and out['wall_time_s'] > 0


def test_small_signal_electromechanical_modes(case):
    from tcsc_sim.plants.detailed_multimachine import electromechanical_modes, linearize

    lam = np.linalg.eigvals(linearize(case))
    assert lam.size == 44
    # Stable except the near-zero common-angle/frequency mode (no infinite bus).
    assert np.sum(lam.real > -1e-3) == 1 and np.max(lam.real) < 1e-6
    em = electromechanical_modes(case, min_rotor_share=0.1)
    # Three inter-machine modes (classical model: 1.02, 0.69, 0.26 Hz); measured 0.84, 0.64, 0.22.
    assert len(em) == 3
    assert all(0.1 < m.freq_hz < 1.5 and m.damping_ratio > 0.0 for m in em)
