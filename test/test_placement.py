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
