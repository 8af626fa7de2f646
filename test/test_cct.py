"""tcsc_sim.routines.cct: one bisection on the clearing time for every plant."""
from __future__ import annotations

import pytest

from tcsc_sim.routines.cct import CctResult, bisect_clearing_time


def test_bisection_brackets_the_threshold():
    calls = []

    def stable(t):
        calls.append(t)
        return t < 0.1234

    r = bisect_clearing_time(stable, 0.0, 0.5, 1e-3)
    assert r.stable_at_s <= 0.1234 < r.unstable_at_s and r.unstable_at_s - r.stable_at_s <= 1e-3
    assert r.cct_s == r.stable_at_s and r.bracket_hit == '' and r.evaluations == len(calls)
    assert calls[:2] == [0.0, 0.5]


def test_bracket_ends_and_lower_check():
    assert bisect_clearing_time(lambda t: True, 0.0, 1.0, 1e-3).bracket_hit == 'upper'
    r = bisect_clearing_time(lambda t: False, 0.0, 1.0, 1e-3)
    assert r.cct_s is None and r.bracket_hit == 'lower' and r.evaluations == 1
    calls = []
    bisect_clearing_time(lambda t: calls.append(t) or t < 0.3, 0.0, 1.0, 1e-2, check_lower=False)
    assert calls[0] == 1.0 and 0.0 not in calls
    with pytest.raises(ValueError, match='tolerance'):
        bisect_clearing_time(lambda t: True, 0.0, 1.0, 0.0)


def test_cycles():
    assert CctResult(0.1, 1e-3, 0.1, 0.101, 5, f_hz=50.0).cct_cycles == pytest.approx(5.0)
