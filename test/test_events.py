"""Scenario events: the line parser, circuit ids, the topology timeline and Scenario.from_options."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tcsc_sim.events import (Fault, LineTrip, Scenario, ScenarioError, Topology, event_from_dict,
                             event_to_dict, line_key, parse_line)


@pytest.mark.parametrize('text, expected', [
    ('6-7', (6, 7)), ('6–7', (6, 7)), (' 12 - 3 ', (12, 3)), ('6-7:2', (6, 7, '2')),
    ('6–7:B', (6, 7, 'B')), ('', None), ('   ', None), (None, None)])
def test_parse_line(text, expected):
    assert parse_line(text) == expected


@pytest.mark.parametrize('text', ['6', '6-7-8', 'a-b', '6-7:', '6:7', '-6-7', '6-7:2:3', '6_7'])
def test_parse_line_refuses_with_the_form(text):
    with pytest.raises(ScenarioError, match='FROM-TO') as info:
        parse_line(text)
    assert repr(text) in str(info.value)


def test_line_key_normalizes():
    assert line_key(7, 6) == (6, 7) and line_key(6, 7, '2') == (6, 7, '2')


def test_circuit_ids_on_events_round_trip():
    f = Fault(3, 0.1, 0.05, trip_line=(8, 7, 2))
    assert f.trip_line == (8, 7, '2') and f.trip_circuit == '2'
    assert Fault(3, trip_line='7-8:1').trip_line == (7, 8, '1')
    assert Fault(3, trip_line=[7, 8]).trip_circuit is None
    lt = LineTrip(6, 8, 0.5, circuit='2')
    for ev in (f, lt, Fault(3, trip_line=(7, 8)), LineTrip(6, 8)):
        assert event_from_dict(event_to_dict(ev)) == ev
    # Without a circuit the dict form is as before (no 'circuit' key).
    assert event_to_dict(LineTrip(6, 8)) == {'kind': 'line_trip', 'from_bus': 6, 'to_bus': 8,
                                             't_s': 0.0}
    assert event_to_dict(lt)['circuit'] == '2'
    sc = Scenario((f, lt), 2.0)
    assert Scenario.from_dict(sc.to_dict()) == sc


@pytest.mark.parametrize('bad', [(7,), (7, 8, 9, 10), (7, 8, ''), (7, 8, True), 'x-y', (7.5, 8)])
def test_bad_trip_lines(bad):
    with pytest.raises(ScenarioError, match='trip_line'):
        Fault(3, trip_line=bad)
    with pytest.raises(ScenarioError, match='LineTrip.circuit'):
        LineTrip(6, 8, circuit='')


def test_topology_timeline_fault_and_trip():
    tl = Scenario((Fault(3, 0.1, 0.05, trip_line=(8, 7)),)).topology_timeline()
    assert tl == [(-math.inf, Topology()), (0.1, Topology(frozenset({3}))),
                  (pytest.approx(0.15), Topology(frozenset(), frozenset({(7, 8)})))]


def test_topology_timeline_overlapping_and_zero_length_faults():
    sc = Scenario((Fault(3, 0.0, 0.2), Fault(3, 0.1, 0.2), Fault(4, 0.25, 0.0, trip_line=(6, 8)),
                   LineTrip(8, 6, 0.5), Fault(5, 0.6, 0.0)))
    tl = sc.topology_timeline()
    assert [t for t, _ in tl] == [-math.inf, 0.0, 0.25, pytest.approx(0.3)]
    assert tl[1][1].faulted == {3} and tl[1][1].fault_on
    # the zero-length fault at bus 4 grounds nothing; its line trip happens at its clearing
    assert tl[2][1] == Topology(frozenset({3}), frozenset({(6, 8)}))
    assert tl[3][1] == Topology(frozenset(), frozenset({(6, 8)}))      # last fault cleared
    assert sc.topology_at(0.0).faulted == {3} and sc.topology_at(-1.0) == Topology()
    assert sc.topology_at(0.29) == tl[2][1] and sc.topology_at(10.0) == tl[3][1]
    assert sc.switching_times() == [t for t, _ in tl[1:]]


def test_faults_on_two_buses_and_equal_times():
    sc = Scenario((Fault(2, 0.0, 0.1), Fault(1, 0.1, 0.1), LineTrip(1, 2, 0.1, circuit='2')))
    tl = sc.topology_timeline()
    assert tl[1] == (0.0, Topology(frozenset({2})))
    assert tl[2] == (0.1, Topology(frozenset({1}), frozenset({(1, 2, '2')})))


def test_switching_events_and_lines_out_agree_with_the_timeline():
    sc = Scenario((Fault(3, 0.1, 0.05, trip_line=(8, 7)), LineTrip(6, 8, 1.0), Fault(4, 2.0, 0.0)))
    ev = sc.switching_events()
    assert [e[1] for e in ev] == ['fault_applied', 'fault_cleared', 'line_tripped', 'line_tripped',
                                  'fault_applied', 'fault_cleared']
    assert sc.lines_out_at_end() == ((8, 7), (6, 8))
    assert {line_key(a, b) for a, b in sc.lines_out_at_end()} == \
        sc.topology_timeline()[-1][1].lines_out
    assert sc.line_trips() == [('Fault.trip_line', 8, 7, None), ('LineTrip', 6, 8, None)]


def test_from_options(tmp_path):
    sc = Scenario.from_options(fault_bus=3, fault_cycles=3, fault_at_s=0.5, trip_line='7–8',
                               duration_s=4.0)
    assert sc.duration_s == 4.0
    assert sc.events == (Fault(3, 0.5, 0.05, trip_line=(7, 8)),)
    assert Scenario.from_options(fault_bus=3, fault_cycles=3, trip_line='7-8:2').events[0] \
        .trip_line == (7, 8, '2')
    assert Scenario.from_options(duration_s=1.0) == Scenario(duration_s=1.0)
    path = tmp_path / 's.yaml'
    path.write_text('name: x\nduration_s: 2\nevents: [{kind: line_trip, from_bus: 6, to_bus: 8}]\n')
    assert Scenario.from_options(scenario_file=str(path), fault_bus=3).events == (LineTrip(6, 8),)
    with pytest.raises(ScenarioError, match='does not exist'):
        Scenario.from_options(scenario_file=str(tmp_path / 'none.yaml'))
    with pytest.raises(ScenarioError, match='fault_cycles'):
        Scenario.from_options(fault_bus=3)
    with pytest.raises(ScenarioError, match='duration_s'):
        Scenario.from_options(duration_s=0.0)
    with pytest.raises(ScenarioError, match='FROM-TO'):
        Scenario.from_options(fault_bus=3, fault_cycles=3, trip_line='7/8')


@pytest.mark.parametrize('case_name, line', [('four_machine', (7, 8)), ('smib_detailed', (1, 2)),
                                             ('four_machine_detailed', (7, 8))])
def test_plants_without_circuit_ids_accept_circuit_1_only(case_name, line):
    from tcsc_sim.case import load_case

    case = load_case(case_name)
    bus = line[0]
    ok = (Scenario((Fault(bus, 0.0, 0.05, trip_line=line + ('1',)),), 1.0),
          Scenario((LineTrip(*line, 0.1, circuit='1'),), 1.0))
    for sc in ok:
        sim = case.make_simulator(sc)
        assert sim.step(np.zeros(np.size(sim.u_min))).k == 1
    for sc in (Scenario((Fault(bus, 0.0, 0.05, trip_line=line + ('2',)),), 1.0),
               Scenario((LineTrip(*line, 0.1, circuit='B'),), 1.0)):
        with pytest.raises(ScenarioError, match='circuit'):
            case.make_simulator(sc)


def test_circuit_1_trip_is_the_same_trajectory_as_no_circuit():
    from tcsc_sim.case import load_case

    case = load_case('four_machine')
    runs = []
    for tl in ((7, 8), (7, 8, '1')):
        sim = case.make_simulator(Scenario((Fault(7, 0.0, 0.05, trip_line=tl),), 1.0))
        runs.append([sim.step([0.0]).rel_angles_rad for _ in range(30)])
    assert np.array_equal(np.array(runs[0]), np.array(runs[1]))
