"""The ROS-free parts of the PMU loop over ROS (issue 18): the estimator session (schedule, bad
input, new runs, truth), the PMU stream and its wire fields, the placement options, the
simulator's relay-aware start condition."""
from __future__ import annotations


import numpy as np
import pytest

from tcsc_control.estimation.session import EstimatorSession
from tcsc_sim.events import Scenario
from tcsc_sim.measurement.stream import (STAT_INVALID, PmuStream, frame_fields, frame_from_fields,
                                         placement_from_options, pmu_unsupported, reporting_decimation)
from tcsc_sim.plant import PlantDescription
from tcsc_sim.simulator import make_simulator
from tcsc_sim.stepping import ready_to_start


def _sim(duration_s: float = 0.5):
    return make_simulator('four_machine', Scenario.from_options(fault_bus=3, fault_cycles=3.0, duration_s=duration_s))


def _run(session: EstimatorSession, sim, stream: PmuStream, n: int, skip_frames=()):
    """Feed the session as the node would, nominal compensation; returns the published samples."""
    out = []
    s = sim.reset()
    for k in range(n):
        out += session.tick(s.k, s.t_s)
        session.truth(s.k, s.rel_angles_rad)
        frames = stream.frames(s)
        if frames and k not in skip_frames:
            out += session.frames(s.k, frames[0].t_s, [frame_fields(f) for f in frames])
        s = sim.step(np.zeros(1))
    return out


def test_wire_fields_round_trip_a_frame():
    sim = _sim()
    s = sim.reset()
    for f in PmuStream(sim).frames(s):
        bus, head, cur = frame_fields(f)
        g = frame_from_fields(f.pmu, bus, f.t_s, f.seq, head, cur)
        assert g == f
    bad = frame_from_fields('pmu1', 1, 0.0, 0, [1.0, 0.0, 60.0, 0.0, float(STAT_INVALID)], [])
    assert not bad.data_valid and bad.sync


def test_session_at_the_control_rate_is_exact_and_publishes_every_sample():
    sim = _sim()
    plant = PlantDescription.from_simulator(sim)
    session = EstimatorSession(plant)
    out = _run(session, sim, PmuStream(sim), 30)
    assert [s.k for s in out] == list(range(30))
    assert session.error_summary()['est_error_max_deg'] < 1e-10
    assert session.counters['published'] == 30 and session.counters['missed_instants'] == 0


def test_session_at_30_fps_carries_forward_between_frames_and_counts_a_missed_instant():
    sim = _sim()
    session = EstimatorSession(PlantDescription.from_simulator(sim), rate_fps=30.0)
    out = _run(session, sim, PmuStream(sim, rate_fps=30.0), 30, skip_frames=(10,))
    ks = [s.k for s in out]
    assert 10 not in ks and ks == [k for k in range(30) if k != 10]
    assert session.counters['missed_instants'] == 1
    assert session.estimator.last.degraded is False
    assert 0 < session.error_summary()['est_error_max_deg'] < 2.0


def test_session_duplicates_out_of_order_and_new_run():
    sim = _sim()
    session = EstimatorSession(PlantDescription.from_simulator(sim))
    stream = PmuStream(sim)
    s0 = sim.reset()
    b0 = [frame_fields(f) for f in stream.frames(s0)]
    first = session.frames(0, 0.0, b0)
    assert len(first) == 1
    again = session.frames(0, 0.0, b0)          # a re-emitted sample 0: the same estimate again
    assert again[0] is first[0] and session.counters['duplicates'] == 1
    s1 = sim.step(np.zeros(1))
    b1 = [frame_fields(f) for f in stream.frames(s1)]
    assert len(session.frames(1, s1.t_s, b1)) == 1
    assert session.frames(0, 0.0, b0)[0].k == 0    # sample 0 after 1: a new run
    assert session.counters['restarts'] == 1 and session.last_k == 0
    assert session.frames(0, 0.0, b0)               # a duplicate of the new run's sample 0
    # frames all flagged invalid: the estimate is predicted (degraded), still published
    bad = [(bus, head[:4] + [float(STAT_INVALID)], cur) for bus, head, cur in b1]
    out = session.frames(1, s1.t_s, bad)
    assert out and session.estimator.last.degraded and session.estimator.counters['invalid'] == 5
    # an unknown bus is counted by the estimator, never fatal
    session.frames(2, 2 / 60, [(9, [1.0, 0.0, 60.0, 0.0, 0.0], [])])
    assert session.estimator.counters['unknown'] == 1


def test_session_publishes_nothing_without_an_estimate_for_every_machine():
    sim = _sim()
    session = EstimatorSession(PlantDescription.from_simulator(sim), estimator_options={'max_prediction_s': 0.0})
    s0 = sim.reset()
    frames = PmuStream(sim).frames(s0)
    blocks = [frame_fields(f) for f in frames if f.bus != 4]    # pmu4 lost: gen 4 by the network path
    assert session.frames(0, 0.0, blocks)
    blocks = [frame_fields(f) for f in frames if f.bus in (1, 2)]   # gens 3 and 4 unobservable
    assert session.frames(1, 1 / 60, blocks) == [] and session.counters['no_estimate'] == 1


def test_placement_options_and_rates():
    case = _sim().case
    assert placement_from_options(case).names == ('pmu1', 'pmu2', 'pmu3', 'pmu4', 'pmu7')
    assert placement_from_options(case, 'terminals', ['pmu4']).names == ('pmu1', 'pmu2', 'pmu3')
    assert placement_from_options(case, 'tcsc').names == ('pmu3', 'pmu7')
    inline = placement_from_options(case, "{pmus: [{bus: 3, generators: [3], branches: ['3-7']}]}")
    assert inline.pmus[0].branches == (case.tcscs[0].circuit_key,)
    for bad, drop in (('nowhere', ()), ('default', ('pmu9',)), ("{pmus: [{bus: 99}]}", ()),
                      ('terminals', ('pmu1', 'pmu2', 'pmu3', 'pmu4'))):
        with pytest.raises(ValueError):
            placement_from_options(case, bad, drop)
    assert reporting_decimation(1 / 60, None) == 1 and reporting_decimation(1 / 60, 30.0) == 2
    with pytest.raises(ValueError, match='allowed'):
        reporting_decimation(1 / 60, 25.0)
    assert pmu_unsupported(make_simulator('smib_classical', Scenario.from_options(duration_s=1.0)))


def test_start_condition_with_a_relay():
    est, ctrl, rec = ('', 'tcsc_state_estimator'), ('', 'ctrl'), ('', 'tcsc_recorder')
    allow = lambda n, ns: n == 'ctrl'  # noqa: E731
    pmu_topic = ({est, rec}, 2, False)
    angles = ({est, rec}, 2, False)
    events = ({rec}, 1, True)
    # the controller listens to the estimator only: not ready without the relay rule
    assert not ready_to_start([ctrl], 1, allow, [angles, pmu_topic, events], {'tcsc_recorder'})
    args = ([ctrl], 1, allow, [angles, pmu_topic, events], {'tcsc_recorder'}, {'tcsc_state_estimator'})
    assert ready_to_start(*args, {'/est/grid/rotor_angles'}, {ctrl: {'/est/grid/rotor_angles'}})
    assert not ready_to_start(*args, {'/est/grid/rotor_angles'}, {ctrl: set()})     # not listening yet
    assert not ready_to_start([ctrl], 1, allow, [({rec}, 1, False), events], {'tcsc_recorder'},
                              {'tcsc_state_estimator'}, {'/est/grid/rotor_angles'},
                              {ctrl: {'/est/grid/rotor_angles'}})                      # relay not listening
    assert not ready_to_start([ctrl], 0, allow, [angles, events], set())              # not matched
    assert ready_to_start([ctrl], 1, allow, [({ctrl}, 1, False), events], set())      # the direct case
