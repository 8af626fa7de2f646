"""``tcsc_study placement``: rated TCSCs per line and the Chapter 4 claims on each."""
from __future__ import annotations

import pytest

from tcsc_control.study import placement
from tcsc_sim.routines import ensemble
from tcsc_sim.case import load_case


def test_rated_placement_clips_the_text_range_to_the_rating():
    base = load_case('four_machine')
    on37 = placement.rated_placement(base, (3, 7))
    assert on37.tcscs[0].u_min == pytest.approx(-0.5)            # 20 % capacitive < 70 %
    assert on37.tcscs[0].u_max == pytest.approx(1 / 3)           # 20 % inductive = 2 - 1/0.6
    on67 = placement.rated_placement(base, (6, 7))                # lossy weak tie: tiny range
    lo, hi = on67.tcscs[0].u_min, on67.tcscs[0].u_max
    assert -0.1 < lo < -0.09 and 0.0 < hi < 0.01
    assert not on67.tcsc_rating(0).overcompensating


@pytest.mark.slow
def test_placement_on_3_7_nominal_run():
    """One computed value per claim kind (nominal member, coarse CCT): on 3-7 the coordinated law
    keeps synchronism after all three faults, NMPC loses it after the gen-2 fault."""
    raw = placement.placement_runs([(3, 7)], members=(ensemble.NOMINAL,), cct_tolerance_s=1 / 60)
    con = raw['runs']['3-7']['contingencies']
    assert [con[k]['coordinated']['stable'] for k in con] == [[True], [True], [True]]
    assert con['gen2_20c']['nmpc']['stable'] == [False]
    cct = raw['runs']['3-7']['cct']['gen3']
    assert cct['coordinated']['cct_s'][0] > cct['none']['cct_s'][0] + 1 / 60
    md = placement.ensemble_markdown(raw)
    assert '| 3-7 | 0, 0.5 | -0.5 … 0.3333 | +20% … -20% |' in md


def test_candidates_skip_transformers_and_tcsc_branches():
    base = load_case('kundur_two_area')
    cands = placement.candidate_branches(base)
    assert cands == [(5, 6, '1'), (6, 7, '1'), (7, 8, '2'), (8, 9, '2'), (9, 10, '1'), (10, 11, '1')]
    assert not any(base.line(*c).is_transformer for c in cands)
    with_tcsc = placement.candidate_branches(base, include_tcsc_branches=True)
    assert (7, 8, '1') in with_tcsc and (8, 9, '1') in with_tcsc and len(with_tcsc) == 8


def test_rated_placement_on_one_of_parallel_circuits():
    base = load_case('kundur_two_area')
    with pytest.raises(Exception, match='parallel circuits'):
        placement.rated_placement(base, (7, 8))
    placed = placement.rated_placement(base, (7, 8, '2'))
    assert len(placed.tcscs) == 1 and placed.tcscs[0].ckt == '2'
    assert placed.tcsc_branch(0).ckt == '2'


def test_rank_on_kundur_runs_over_circuits():
    """Coarse ranking (one contingency, 20 ms bisection): every circuit ranked, JSON-ready."""
    import json

    raw = placement.rank_runs('kundur_two_area', [(7, 8), (6, 7)], ['gen1'], tolerance_s=0.02,
                              duration_s=1.0)
    assert set(raw['candidates']) == {'7-8:1', '7-8:2', '6-7:1'}
    assert raw['candidates']['7-8:1']['case_tcsc'] and not raw['candidates']['7-8:2']['case_tcsc']
    assert sorted(raw['ranking']) == sorted(raw['candidates'])
    for row in raw['candidates'].values():
        assert row['probe_pu'] > 0 and set(row['cct']) == {'gen1'}
    json.dumps(raw)
    md = placement.rank_markdown(raw)
    assert '| 7-8:1 * |' in md and 'gen1 (none' in md
