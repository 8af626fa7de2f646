"""Rotor-angle estimation from PMU frames (tcsc_control.estimation) and the closed loop on estimates."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tcsc_control.estimation import RotorAngleEstimator, observability
from tcsc_control.estimation.loop import EstimatedFeedback, run_estimated_loop
from tcsc_control.registry import make_controller
from tcsc_control.study.contingencies import CONTINGENCIES
from tcsc_sim.measurement import (PmuModel, PmuPlacement, default_placement, tcsc_placement,
                                  terminal_placement)
from tcsc_sim.simulator import make_simulator, run_closed_loop


def _sim(key='gen3_3c', duration_s=5.0):
    return make_simulator('four_machine', CONTINGENCIES[key].scenario(duration_s))


@pytest.fixture(scope='module')
def case():
    return make_simulator('four_machine').case


# ------------------------------------------------------------------------------ exactness / noise
def test_exact_at_generator_terminals():
    """Noise-free terminal PMUs: δ_i - δ_ref to round-off (target ≤ 0.01°), through the fault."""
    sim = _sim()
    traj, fb = run_estimated_loop(sim, make_controller('coordinated', sim))
    err = fb.error_summary()
    assert traj.stable and err['estimated_share'] == 1.0
    assert err['max_deg'] < 1e-9
    assert fb.estimator.counters['accepted'] == 5 * (traj.samples - 1)   # the last sample is not fed back
    assert set(fb.estimator.last.method) == {'terminal'}
    # speeds: the backward difference of exact angles (mean speed over the last interval)
    assert np.max(np.abs(traj.speeds_pu[-1] - fb.estimator.last.omega_pu)) < 1e-4


def test_m_class_noise_error_below_one_degree_rms():
    sim = _sim()
    traj, fb = run_estimated_loop(sim, make_controller('coordinated', sim), pmu_class='M', seed=11)
    err = fb.error_summary()
    assert err['rms_deg'] < 1.0
    assert 0.05 < err['rms_deg'] < 0.5 and err['max_deg'] < 2.0
    # the residual |V + j x'd I| - E reflects the noise, not zero
    assert fb.estimator.last.residual > 0


def test_worst_case_noise_stays_below_a_degree_at_terminals():
    from tcsc_sim.measurement import PmuErrorModel

    sim = _sim()
    traj, fb = run_estimated_loop(sim, make_controller('coordinated', sim),
                                  error_model=PmuErrorModel('M', seed=2, worst_case=True))
    assert fb.error_summary()['rms_deg'] < 1.0


# ------------------------------------------------------------------------------ observability
def test_observability_of_the_pmu_sets(case):
    assert observability(case, default_placement(case))['methods'] == ('terminal',) * 4
    # TCSC buses only: bus 3 sees gen 3 through KCL (circuit 3-7 is its only circuit); the PSP
    # row of bus 7 is 2 real equations in δ1, δ2, δ4: not one of them is determined
    tc = observability(case, tcsc_placement(case))
    assert tc['methods'] == ('none', 'none', 'terminal-kcl', 'none')
    assert observability(case, tcsc_placement(case, all_branches=True))['observable_machines'] == [3]
    # the full network with every circuit at bus 7 metered: locally observable (ill-conditioned)
    full = observability(case, tcsc_placement(case, all_branches=True), network='full')
    assert full['methods'] == ('network', 'network', 'terminal-kcl', 'network')
    assert observability(case, tcsc_placement(case), network='full')['observable_machines'] == [3]
    # terminals missing: the PSP row of bus 7 (2 real equations, each machine of known |E| one
    # real unknown) recovers any two of gens 1, 2, 4 — not all three
    pl = default_placement(case)
    assert observability(case, pl.without('pmu4'))['methods'] == ('terminal',) * 3 + ('network',)
    assert observability(case, pl.without('pmu1', 'pmu2'))['methods'][:2] == ('network', 'network')
    assert observability(case, pl.without('pmu2', 'pmu7'))['methods'][1] == 'network'  # V7 via bus 3's row
    assert observability(case, pl.without('pmu1', 'pmu2', 'pmu4'))['observable_machines'] == [3]


def test_network_path_is_exact_when_observable():
    """Gens 1 and 4 without their terminal PMUs (the reference machine among them), from the TCSC
    buses through the PSP network (Remark 2.2): exact to round-off."""
    sim = _sim('gen2_20c', 2.0)
    pl = default_placement(sim.case).without('pmu1', 'pmu4')
    traj, fb = run_estimated_loop(sim, make_controller('coordinated', sim), placement=pl)
    assert np.max(np.abs(np.degrees(np.array(fb.errors_rad)))) < 1e-6
    assert fb.estimator.counters['network_solves'] == traj.samples - 1
    assert fb.estimator.last.method == ('network', 'terminal', 'terminal', 'network')
    # the full network with every circuit at bus 7: all three of gens 1, 2, 4 (outside the fault
    # at bus 2, which hides gen 2 behind the grounded terminal)
    sim = _sim('gen4_10c', 1.0)
    pl = PmuPlacement(default_placement(sim.case).without('pmu1', 'pmu2', 'pmu4', 'pmu7').pmus
                      + (tcsc_placement(sim.case, all_branches=True).pmus[1],))
    traj, fb = run_estimated_loop(sim, make_controller('coordinated', sim), placement=pl,
                                  estimator_options={'network': 'full'})
    e = np.degrees(np.array(fb.errors_rad))
    after = np.array(fb.t_s) > CONTINGENCIES['gen4_10c'].clear_s + 1e-9
    assert np.max(np.abs(e[after])) < 1e-6
    assert fb.estimator.last.method == ('network', 'network', 'terminal', 'network')


def test_faulted_terminal_bus_makes_kcl_unusable():
    """During the gen-3 fault, bus 3 is grounded: the KCL path is off and the TCSC-bus set cannot
    see gen 3 (its EMF drives the fault current only) — it is predicted, then has no estimate."""
    sim = _sim('gen3_3c', 0.5)
    est = RotorAngleEstimator(sim, tcsc_placement(sim.case), max_prediction_s=1 / 60)
    pm = PmuModel(sim, est.placement)
    s = sim.reset()
    methods = []
    for _ in range(6):
        e = est.update(pm.frames(s), s.t_s, u=s.u_pu, topology=pm.topology_at(s.t_s))
        methods.append(e.method[2])
        s = sim.step([0.0])
    assert methods[0] == 'terminal-kcl'
    assert methods[1:4] == ['predicted', 'none', 'none']        # 3-cycle fault: samples 1, 2, 3
    assert methods[4] == 'terminal-kcl'


# ------------------------------------------------------------------------------ bad input
def _frames_and_estimator(sim, **kw):
    est = RotorAngleEstimator(sim, **kw)
    pm = PmuModel(sim, est.placement)
    return est, pm


def test_bad_frames_are_counted_and_skipped():
    sim = _sim(duration_s=1.0)
    est, pm = _frames_and_estimator(sim, max_prediction_s=2 / 60)
    s = sim.reset()
    fr = pm.frames(s)
    est.update(fr, s.t_s, s.u_pu)
    s = sim.step([0.0])
    fr = pm.frames(s)
    bad = [dataclasses.replace(fr[0], data_valid=False),                 # pmu1 invalid
           dataclasses.replace(fr[1], v_pu=math.nan),                    # pmu2 non-finite
           fr[2], fr[2],                                                 # duplicate of pmu3
           dataclasses.replace(fr[3], sync=False),                       # pmu4 out of sync
           dataclasses.replace(fr[4], pmu='nope')]                       # unknown PMU
    e = est.update(bad, s.t_s, s.u_pu)
    c = est.counters
    assert (c['invalid'], c['non_finite'], c['out_of_order'], c['unknown']) == (2, 1, 1, 1)
    assert c['missing'] == 4                                  # of 5 PMUs only pmu3 was accepted
    assert e.method == ('predicted', 'predicted', 'terminal', 'predicted') and e.degraded
    smp = est.sample(s.k, s.t_s, s.u_pu)
    assert np.all(np.isfinite(smp.rel_angles_rad))
    # an older frame (out of order) after a newer one
    s = sim.step([0.0])
    fr2 = pm.frames(s)
    e = est.update([fr[2]] + fr2[2:3], s.t_s, s.u_pu)
    assert c['out_of_order'] == 2 and e.method[2] == 'terminal'
    # past max_prediction_s the silent machines get no estimate: NaN in the sample
    s = sim.step([0.0])
    e = est.update(pm.frames(s)[2:3], s.t_s, s.u_pu)
    assert e.method == ('none', 'none', 'terminal', 'none')
    smp = est.sample(s.k, s.t_s, s.u_pu)
    assert np.all(np.isnan(smp.rel_angles_rad))              # the reference machine is unknown
    # frames of every PMU again: all back
    s = sim.step([0.0])
    e = est.update(pm.frames(s), s.t_s, s.u_pu)
    assert e.method == ('terminal',) * 4 and not e.degraded


class _Dropping(PmuModel):
    """Terminal PMUs only; pmu2 falls silent from 0.5 s to 1.0 s and pmu4 sends garbage."""

    def frames(self, sample):
        out = []
        for f in super().frames(sample):
            if f.pmu == 'pmu2' and 0.5 <= f.t_s < 1.0:
                continue
            if f.pmu == 'pmu4' and 0.7 <= f.t_s < 0.8:
                f = dataclasses.replace(f, freq_hz=math.inf)
            out.append(f)
        return out


def test_closed_loop_survives_missing_pmus():
    sim = _sim('gen3_3c', 3.0)
    pl = terminal_placement(sim.case)
    # without the network path (with it, V3 and E3 give V7 and the bus-7 row gives gen 2)
    fb = EstimatedFeedback(sim, make_controller('coordinated', sim), placement=pl,
                           estimator_options={'network': False})
    fb.pmu = _Dropping(sim, pl)
    traj = run_closed_loop(sim, fb)
    c = fb.estimator.counters
    assert c['missing'] == 30 + 6 and c['non_finite'] == 6
    # gen 2 predicted for max_prediction_s (3 samples), then no estimate: the controller refuses
    # the NaN sample and the loop holds nominal compensation (the controller node's fallback)
    assert fb.fallbacks == 30 - 3
    assert np.all(traj.u_pu[33:60] == 0.0) and np.any(traj.u_pu[30:33] != 0.0)
    assert c['degraded_estimates'] == 30            # the garbage of pmu4 falls inside the gap
    assert traj.samples == 181


# ------------------------------------------------------------------------------ the loop
@pytest.mark.parametrize('name', ['coordinated', 'lqr'])
def test_closed_loop_on_exact_estimates_equals_the_ideal_loop(name):
    sim = _sim('gen3_3c', 5.0)
    ideal = run_closed_loop(sim, make_controller(name, sim))
    sim2 = _sim('gen3_3c', 5.0)
    traj, fb = run_estimated_loop(sim2, make_controller(name, sim2))
    assert ideal.stable and traj.stable
    assert np.max(np.abs(traj.rel_angles_rad - ideal.rel_angles_rad)) < 1e-9
    assert np.max(np.abs(traj.u_pu - ideal.u_pu)) < 1e-9
    # measurement='ideal' is run_closed_loop itself, bit for bit
    sim3 = _sim('gen3_3c', 5.0)
    same, _ = run_estimated_loop(sim3, make_controller(name, sim3), measurement='ideal')
    assert np.array_equal(same.rel_angles_rad, ideal.rel_angles_rad)


def test_thirty_fps_predicts_between_frames():
    sim = _sim('gen3_3c', 5.0)
    traj, fb = run_estimated_loop(sim, make_controller('coordinated', sim), rate_fps=30)
    assert traj.stable and fb.fallbacks == 0
    e = np.degrees(np.abs(np.array(fb.errors_rad)))
    assert np.max(e[::2]) < 1e-9              # at the frames: exact
    assert 1e-4 < np.max(e[1::2]) < 2.0       # between them: the carried-forward angles
    assert fb.estimator.counters['frames'] == 5 * 150


def test_estimated_sample_carries_tcsc_phasors_and_power():
    sim = _sim('gen3_3c', 0.5)
    fb = EstimatedFeedback(sim, None)
    s = sim.reset()
    for _ in range(10):
        s = sim.step([0.1])
    es = fb._estimate(s)
    assert np.max(np.abs(es.tcsc_phasors - s.tcsc_phasors)) < 1e-12
    assert np.max(np.abs(es.electrical_power_pu - s.electrical_power_pu)) < 1e-12
    assert es.k == s.k and es.t_s == s.t_s


def test_estimator_options_are_checked(case):
    sim = _sim()
    with pytest.raises(ValueError, match='speed'):
        RotorAngleEstimator(sim, speed='magic')
    with pytest.raises(ValueError, match='network'):
        RotorAngleEstimator(sim, network='kron')
    with pytest.raises(ValueError, match='measurement'):
        EstimatedFeedback(sim, None, measurement='scada')


def test_frequency_speed_option():
    sim = _sim('gen2_20c', 3.0)
    traj, fb = run_estimated_loop(sim, make_controller('coordinated', sim),
                                  estimator_options={'speed': 'frequency'})
    w = fb.estimator.last.omega_pu
    # the terminal bus frequency after the swing is close to the rotor speed
    assert np.max(np.abs(w - traj.speeds_pu[-1])) < 2e-3
