"""TCSC ratings: compensation of the line <-> susceptance bounds, and over-compensation refused."""
from __future__ import annotations

import copy
import json
import math

import pytest
import yaml

from tcsc_control.study.cli import main
from tcsc_sim.grid import tcsc_rating as tr
from tcsc_sim.case import CaseError, load_case
from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase, Tcsc


@pytest.fixture(scope='module')
def four_dict() -> dict:
    import importlib.resources
    return yaml.safe_load((importlib.resources.files('tcsc_sim') / 'cases' / 'four_machine.yaml')
                          .read_text())


def _with_tcsc(d: dict, entry: dict) -> dict:
    d = copy.deepcopy(d)
    d['tcscs'] = [entry]
    return d


def test_lossless_line_closed_form():
    """Lossless line: u(k) = 1/X0 - 1/(X0 (1 - k)) and X_net(u) = -1/(B0 + u), B0 = -1/X0."""
    x0 = 0.5
    for k in (-0.2, 0.0, 0.3, 0.7):
        u = tr.susceptance_of_compensation(0.0, x0, k)
        assert u == pytest.approx(1 / x0 - 1 / (x0 * (1 - k)), rel=1e-12)
        assert tr.net_reactance(0.0, x0, u) == pytest.approx(x0 * (1 - k), rel=1e-12)
        assert tr.compensation_degree(0.0, x0, u) == pytest.approx(k, abs=1e-12)
    lo, hi = tr.from_compensation(0.0, x0, 0.7, 0.2)
    assert lo == pytest.approx(2 - 1 / 0.15) and hi == pytest.approx(2 - 1 / 0.6)


def test_lossy_line_bounds_include_the_susceptance_peak():
    """r = 2.5, x = 20 (line 6-7): |B| peaks where X0 (1 - k) = r, inside a 0-95 % range."""
    r, x0 = 2.5, 20.0
    lo, hi = tr.from_compensation(r, x0, 0.95, 0.0)
    peak = (1 / complex(r, r)).imag - (1 / complex(r, x0)).imag
    assert lo == pytest.approx(peak) and lo < tr.susceptance_of_compensation(r, x0, 0.95)
    assert hi == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize('cap', [1.0, 1.5, -0.1, math.inf])
def test_compensation_at_or_past_resonance_is_refused(cap):
    with pytest.raises(tr.RatingError, match='capacitive_max'):
        tr.from_compensation(0.0, 0.5, cap, 0.0)


def test_bundled_cases_load_and_the_legacy_range_is_declared():
    for name in ('four_machine', 'four_machine_detailed'):
        case = load_case(name)
        net = getattr(case, 'network', case)
        for i in range(len(net.tcscs)):
            rating = net.tcsc_rating(i)
            assert not rating.overcompensating or rating.allow_overcompensation


def test_overcompensating_bounds_refused_with_tcsc_and_bound_named(tmp_path, four_dict):
    p = tmp_path / 'c.yaml'
    p.write_text(yaml.safe_dump(_with_tcsc(four_dict, {'line': [6, 7], 'u_min': -0.05,
                                                       'u_max': 0.05})))
    with pytest.raises(CaseError, match=r'tcscs\[0\] \(line 6-7\): u_max = 0.05 over-compensates'):
        load_case(str(p))
    # just below resonance (u = -B0 = 0.0492308) is accepted
    p.write_text(yaml.safe_dump(_with_tcsc(four_dict, {'line': [6, 7], 'u_min': -0.05,
                                                       'u_max': 0.049})))
    assert load_case(str(p)).tcscs[0].u_max == 0.049


def test_allow_overcompensation_needs_a_reason(tmp_path, four_dict):
    p = tmp_path / 'c.yaml'
    entry = {'line': [6, 7], 'u_min': -0.5, 'u_max': 0.5, 'allow_overcompensation': True}
    p.write_text(yaml.safe_dump(_with_tcsc(four_dict, entry)))
    with pytest.raises(CaseError, match='needs overcompensation_reason'):
        load_case(str(p))
    entry['overcompensation_reason'] = 'comparison with the first version'
    p.write_text(yaml.safe_dump(_with_tcsc(four_dict, entry)))
    assert load_case(str(p)).tcsc_rating(0).allow_overcompensation == entry['overcompensation_reason']


@pytest.mark.parametrize('entry,fragment', [
    ({'line': [3, 7], 'compensation': {'capacitive_max': 0.7}, 'u_min': -1, 'u_max': 1},
     'either compensation or u_min/u_max'),
    ({'line': [3, 7], 'u_min': -0.5}, 'a rating is needed'),
    ({'line': [3, 7], 'compensation': {'capacitive_max': 1.0}}, 'capacitive_max must be in'),
    ({'line': [3, 7], 'compensation': {'capacitive_max': 0.5, 'inductive': 0.1}}, 'unknown field'),
    ({'line': [3, 7], 'compensation': {'capacitive_max': 0.5}, 'allow_overcompensation': 'yes'},
     'must be true or false'),
    ({'line': [3, 7], 'u_min': -0.1, 'u_max': 0.1, 'overcompensation_reason': 'x'},
     'without allow_overcompensation'),
])
def test_malformed_ratings(tmp_path, four_dict, entry, fragment):
    p = tmp_path / 'c.yaml'
    p.write_text(yaml.safe_dump(_with_tcsc(four_dict, entry)))
    with pytest.raises(CaseError, match=fragment):
        load_case(str(p))


def test_compensation_rating_converted(tmp_path, four_dict):
    p = tmp_path / 'c.yaml'
    p.write_text(yaml.safe_dump(_with_tcsc(four_dict, {
        'line': [3, 7], 'compensation': {'capacitive_max': 0.7, 'inductive_max': 0.2}})))
    case = load_case(str(p))
    t = case.tcscs[0]
    assert (t.u_min, t.u_max) == pytest.approx((2 - 1 / 0.15, 2 - 1 / 0.6))
    s = case.tcsc_rating(0).summary()
    assert s['compensation_at_u_min'] == pytest.approx(0.7)
    assert s['compensation_at_u_max'] == pytest.approx(-0.2)
    assert s['rated_by'] == 'compensation' and not s['overcompensating']


def test_with_tcscs_checks_the_rating():
    case = load_case('four_machine')
    assert isinstance(case, ClassicalMultimachineCase)
    with pytest.raises(CaseError, match='over-compensates'):
        case.with_tcscs([Tcsc((6, 8), -0.5, 0.5)])
    case.with_tcscs([Tcsc((3, 7), -0.5, 0.3)])


def test_tcsc_ratings_cli_json(capsys, tmp_path, four_dict):
    p = tmp_path / 'c.yaml'
    p.write_text(yaml.safe_dump(_with_tcsc(four_dict, {'line': [3, 7], 'u_min': -0.5,
                                                       'u_max': 0.5})))
    assert main(['tcsc-ratings', '--case', str(p), '--json']) == 0
    row = json.loads(capsys.readouterr().out)['tcscs'][0]
    assert row['line'] == [3, 7] and row['u_min'] == -0.5 and row['u_max'] == 0.5
    assert row['x_net_at_u_min_pu'] == pytest.approx(0.4) and row['x_net_at_u_max_pu'] == pytest.approx(2 / 3)
    assert row['compensation_at_u_min'] == pytest.approx(0.2)
    assert row['compensation_at_u_max'] == pytest.approx(-1 / 3)
    assert main(['tcsc-ratings', '--case', 'smib_classical']) == 2


def test_base_case_overlay_and_the_legacy_variant(tmp_path):
    legacy = load_case('four_machine_tcsc67')
    base = load_case('four_machine')
    assert legacy.tcscs[0].line == (6, 7) and legacy.tcsc_rating(0).overcompensating
    assert legacy.lines == base.lines and legacy.generators == base.generators
    p = tmp_path / 'mine.yaml'
    p.write_text(yaml.safe_dump({'base_case': 'four_machine', 'name': 'mine',
                                 'tcscs': [{'line': [3, 7], 'compensation': {'capacitive_max': 0.2,
                                                                             'inductive_max': 0.2}}]}))
    mine = load_case(str(p))
    assert mine.name == 'mine' and mine.tcscs[0].u_min == pytest.approx(-0.5)
    q = tmp_path / 'loop.yaml'
    q.write_text(yaml.safe_dump({'base_case': str(q)}))
    with pytest.raises(CaseError, match='levels of base cases'):
        load_case(str(q))
    r = tmp_path / 'nobase.yaml'
    r.write_text(yaml.safe_dump({'base_case': 7}))
    with pytest.raises(CaseError, match='base_case must be'):
        load_case(str(r))


# ---------------------------------------------------------------------- fuzzing the new inputs
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_ANY = st.one_of(st.none(), st.booleans(), st.integers(-3, 10), st.text(max_size=6),
                 st.floats(allow_nan=True, allow_infinity=True), st.lists(st.integers(1, 9), max_size=3))
_ENTRY = st.dictionaries(
    st.sampled_from(['line', 'u_min', 'u_max', 'compensation', 'nominal_compensation_pu',
                     'allow_overcompensation', 'overcompensation_reason', 'extra']),
    st.one_of(_ANY, st.fixed_dictionaries({}, optional={'capacitive_max': _ANY,
                                                       'inductive_max': _ANY, 'x': _ANY})),
    max_size=6)


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(entry=_ENTRY)
def test_fuzz_tcsc_entries_give_a_case_or_a_case_error(four_dict, entry):
    """Any ``tcscs`` entry: a loaded case whose TCSC does not over-compensate its line (unless a
    reason is given), or a CaseError — nothing else."""
    from tcsc_sim.case import case_from_dict

    try:
        case = case_from_dict(_with_tcsc(four_dict, entry), '<fuzz>')
    except CaseError:
        return
    rating = case.tcsc_rating(0)
    assert math.isfinite(rating.u_min) and math.isfinite(rating.u_max)
    assert rating.u_min <= rating.u_max
    assert not rating.overcompensating or rating.allow_overcompensation


@settings(max_examples=300, deadline=None, derandomize=True)
@given(r=st.floats(0, 10), x0=st.floats(1e-3, 50), cap=st.floats(allow_nan=True, allow_infinity=True),
       ind=st.floats(allow_nan=True, allow_infinity=True))
def test_fuzz_compensation_conversion(r, x0, cap, ind):
    """A compensation rating converts to finite bounds below resonance, or is refused."""
    try:
        lo, hi = tr.from_compensation(r, x0, cap, ind)
    except tr.RatingError:
        return
    assert math.isfinite(lo) and math.isfinite(hi) and lo <= hi
    assert hi < tr.Rating(lo, hi, r, x0, 'compensation').resonance_u


@settings(max_examples=100, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(base=_ANY)
def test_fuzz_base_case_values(tmp_path, base):
    p = tmp_path / 'b.yaml'
    p.write_text(yaml.safe_dump({'base_case': base, 'name': 'x'}))
    try:
        load_case(str(p))
    except CaseError:
        pass
