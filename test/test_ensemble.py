"""Round-off ensembles: members perturb what they say, verdicts and orderings are three-way."""
from __future__ import annotations

import numpy as np
import pytest

from tcsc_sim.routines import ensemble as E
from tcsc_sim.events import Fault, LineTrip, Scenario
from tcsc_sim.simulator import make_simulator


def test_member_lengthens_every_fault_only():
    scen = Scenario((Fault.cycles(3, 3), LineTrip(1.0, 6, 8), Fault(2, 2.0, 0.0)), 5.0)
    out = E.Member('x', fault_offset_s=1e-4).scenario(scen)
    assert out.events[0].duration_s == pytest.approx(0.05 + 1e-4)
    assert out.events[1] == scen.events[1]
    assert out.events[2].duration_s == pytest.approx(1e-4)
    assert E.Member('y', fault_offset_s=-1.0).scenario(scen).events[0].duration_s == 0.0
    assert E.NOMINAL.scenario(scen) is scen


@pytest.mark.parametrize('case', ['four_machine', 'smib_classical', 'smib_detailed'])
def test_angle_offsets_reach_the_plant_start(case):
    sim = make_simulator(case, Scenario(duration_s=1.0))
    a0 = np.asarray(sim.reset().rel_angles_rad, float)
    E.Member('a', angle_offset_rad=1e-6).apply(sim)
    a1 = np.asarray(sim.reset().rel_angles_rad, float)
    moved = np.abs(a1 - a0)
    # +a, -a, +a, ... on the absolute angles: relative to machine 1, machines 2, 4 move by 2a and
    # machine 3 not at all; the SMIB's one angle by a
    assert np.max(moved) == pytest.approx(1e-6 if moved.size == 1 else 2e-6, rel=1e-6)
    assert np.all(moved < 2.1e-6)


def test_verdict_share_spread():
    assert E.verdict([True, True]) is True and E.verdict([False]) is False
    assert E.verdict([True, False]) == E.FRAGILE and E.share([True, False, False]) == pytest.approx(1 / 3)
    s = E.spread([3.0, None, 1.0, 2.0, float('nan')])
    assert (s['min'], s['median'], s['max'], s['n']) == (1.0, 2.0, 3.0, 3)
    with pytest.raises(ValueError):
        E.verdict([])


def test_ordering_is_true_only_for_separated_spreads():
    assert E.ordering([1.0, 1.1], [2.0, 2.2], margin=0.1) is True
    assert E.ordering([1.0, 2.1], [2.0, 2.2], margin=0.1) == E.FRAGILE   # member 2 disagrees
    assert E.ordering([2.0, 2.2], [1.0, 1.1], margin=0.1) is False
    assert E.ordering([1.0, 1.0], [1.05, 1.05], margin=0.1) is False     # within the margin
    with pytest.raises(ValueError):
        E.ordering([1.0], [1.0, 2.0])


def test_merge_runs_concatenates_aligned_leaves():
    a = {'members': ['n', 'p'], 'cct_members': ['n'], 'study': 's',
         'kernel_path': {'level': 'X86_V3'}, 'runs': {'x': {'y': [1, 2]}}}
    b = {'members': ['n', 'p'], 'cct_members': ['n'], 'study': 's',
         'kernel_path': {'level': 'X86_V2'}, 'runs': {'x': {'y': [3, 4]}}}
    m = E.merge_runs([a, b])
    assert m['members'] == ['X86_V3:n', 'X86_V3:p', 'X86_V2:n', 'X86_V2:p']
    assert m['kernel_paths'] == [{'level': 'X86_V3'}, {'level': 'X86_V2'}]
    assert m['runs'] == {'x': {'y': [1, 2, 3, 4]}}
    assert m['cct_members'] == ['X86_V3:n', 'X86_V2:n'] and m['study'] == 's'
    with pytest.raises(ValueError, match='differ'):
        E.merge_runs([a, {**b, 'runs': {'z': [1]}}])
