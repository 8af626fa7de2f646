"""Chapter 5 studies on the detailed plants: the claims of Sec 5.9 judged over a round-off ensemble.

Every verdict asserted here holds in every member of an ensemble of physically irrelevant
perturbations (``tcsc_sim.routines.ensemble``: initial rotor angles +-1e-9 rad, faults +-0.1 ms), with a
margin: a threshold must be cleared by 2 % (``c5.MARGIN``), an ordering must separate the two
spreads (``separated``). A claim whose verdict changes inside the ensemble is "fragile" and is not
asserted; docs/chapter5-stc.md lists it with its spread.

Ensembles: 5.9.2 and 5.9.3 run all five ``ROUND_OFF`` members. 5.9.1 (five identification runs per
member) and 5.9.4 (44-state plant, 15 s) are dearer and run ``c5.ROUND_OFF_3`` (nominal, angles
+1e-9 rad, fault +0.1 ms), 5.9.4 with the generator-4 fault and 4th-order models only. Both use
``light=True``: the SMIB post-fault reference (a fault-free 40 s settling run) is computed once; the
identification runs of 5.9.1 and every closed-loop run see the member. The CLI
(``tcsc_study chapter5 --ensemble``) runs all five members and every case.

Where the dissertation's outcome does not reproduce on this plant the test says so explicitly
(the claim is asserted to fail in every member, and docs/chapter5-stc.md records the measured value):
5.9.1's linear model does not fail at 8 cycles; 5.9.2 needs retuned parameter bounds (the published
ones lose synchronism); the "about 2 s" settling of 5.9.2/5.9.3 and the "about 10 s" of gens 3 and 4
in 5.9.4 are not met. "About X s" is read as X +- 25 % (``c5.ABOUT``). No timing is asserted here
(speed is measured by test/bench/bench_stc.py).
"""
import json

import pytest

from tcsc_control.study import chapter5 as c5
from tcsc_control.study.cli import main as cli_main
from tcsc_sim.routines.ensemble import ROUND_OFF, merge_runs, separated

pytestmark = pytest.mark.slow

M = c5.MARGIN
ABOUT_2S = 2.0 * (1 + c5.ABOUT)                  # "within about 2 s": at most 2.5 s
ABOUT_10S = (10.0 * (1 - c5.ABOUT), 10.0 * (1 + c5.ABOUT))


@pytest.fixture(scope='module')
def smib5():
    """5.9.2 and 5.9.3 over the five ROUND_OFF members (light: one shared post-fault reference)."""
    return c5.ensemble_runs(ROUND_OFF, studies=('5.9.2', '5.9.3'), light=True)


@pytest.fixture(scope='module')
def dear3():
    """5.9.1 and 5.9.4 (light, on the bundled TCSC placement) over ROUND_OFF_3."""
    return c5.ensemble_runs(c5.ROUND_OFF_3, studies=('5.9.1', '5.9.4'), light=True)


@pytest.fixture(scope='module')
def first3():
    """5.9.4 (light) on the first version's network (TCSC on 6-7, ±0.5 p.u.) over ROUND_OFF_3."""
    return c5.ensemble_runs(c5.ROUND_OFF_3, studies=('5.9.4',), light=True, four_case=c5.FOUR_MACHINE_DETAILED_TCSC67)


def every(values):
    values = list(values)
    return bool(values) and all(values)


def above(values, bound):
    """Every member clearly above ``bound`` (None, never settled, counts as above)."""
    return every(v is None or v > bound * (1 + M) for v in values)


def below(values, bound, abs_margin=None):
    """Every member clearly below ``bound`` (margin ``abs_margin`` if given, else M * |bound|)."""
    m = abs_margin if abs_margin is not None else M * abs(bound)
    return every(v is not None and v < bound - m for v in values)


@pytest.mark.claims
def test_591_linear_and_bilinear_fixed_models(dear3):
    r = dear3['runs']['5.9.1']
    assert dear3['members'] == [m.name for m in c5.ROUND_OFF_3]
    for n in (7, 8):
        assert every(r[f'none_{n}c']['lost_synchronism'])              # no control: unstable
    # Figs 5.2, 5.3, 5.5: linear good at 7 cycles, bilinear good at 7 and damps excellently at 8
    for case in ('linear_7c', 'bilinear_7c', 'bilinear_8c'):
        assert every(r[case]['stable']), case
    # Fig 5.4 "linear fails at 8 cycles": NOT reproduced, the linear model stabilizes in every member
    assert every(r['linear_8c']['stable'])
    # Fig 5.4 "takes the capacitor off its ceiling too early": NOT reproduced, the linear model
    # leaves u_max later than the bilinear one (10 % margin)
    assert separated(r['bilinear_8c']['ceiling_exit_s'], r['linear_8c']['ceiling_exit_s'], 0.10)
    # reading of "bilinear better": it holds the first swing lower than the linear one (0.5 % margin)
    for n in (7, 8):
        assert separated(r[f'bilinear_{n}c']['peak_angle_deg'], r[f'linear_{n}c']['peak_angle_deg'], 0.005), n
    mod = r['models']
    assert below(mod['linear_pole_abs_max'], 1.0, abs_margin=1e-3)     # identified model is stable
    assert below(mod['linear_b1'], 0.0, abs_margin=1e-4)               # more compensation -> smaller angle
    assert separated(mod['bilinear_rms_rad'], mod['linear_rms_rad'], 0.02)   # bilinear terms fit better
    assert every(n == 5 for n in mod['identification_runs'])           # every open-loop run stayed in step


@pytest.mark.claims
def test_592_armature_current_stc(smib5):
    r = smib5['runs']['5.9.2']
    assert every(r['none']['lost_synchronism'])
    # published settings "stable" (Figs 5.6-5.7): NOT reproduced, the estimates pick dIt/du > 0 and
    # the loop loses synchronism in every member
    assert every(r['stc_published']['lost_synchronism'])
    stc = r['stc']
    assert every(stc['stable'])                                        # retuned bounds and zeta
    # "current damped within about 2 s": NOT reproduced (docs/chapter5-stc.md: about 4.1 s)
    assert above(stc['settling_current_s'], ABOUT_2S)
    # "trace Q falls from 12 to below 4"
    assert every(v == pytest.approx(12.0, abs=1e-9) for v in stc['trace_q_initial'])
    assert below(stc['trace_q_final'], 4.0)
    assert every(stc['b1_c1_in_bounds']) and every(v == 0 for v in stc['rejected_inputs'])
    # "small TCSC offset (biased model)": 1e-3 < |u| < 0.1 p.u. (the TCSC range is 2.33 p.u.)
    assert every(1e-3 * (1 + M) < abs(v) < 0.1 * (1 - M) for v in stc['final_u'])


@pytest.mark.claims
def test_593_rotor_speed_stc_with_and_without_delays(smib5):
    r = smib5['runs']['5.9.3']
    assert every(r['none']['lost_synchronism'])
    assert every(r['stc']['stable']) and every(r['stc_delayed']['stable'])
    # "speed damped within about 2 s": NOT reproduced (docs/chapter5-stc.md: about 5.4 s)
    assert above(r['stc']['settling_s'], ABOUT_2S)
    # with one-sample measurement + computation delay "slightly worse": longer settling (5 % margin)
    assert separated(r['stc']['settling_s'], r['stc_delayed']['settling_s'], 0.05)
    # "speed settles slightly below synchronous": slightly, yes (|offset| < 1e-4 p.u.); below: NOT
    # reproduced, the last second's mean speed is above synchronous in every member (about +3e-5)
    assert below([abs(v) for v in r['stc']['final_speed_offset_pu']], 1e-4)
    assert every(v > 1e-6 for v in r['stc']['final_speed_offset_pu'])
    # Algorithm 5.2 (CDFP, N = 2) and Appendix E Newton give the Remark 5.2 global solution here,
    # member by member
    for alt in ('stc_ngpc', 'stc_newton'):
        for a, b in zip(r[alt]['control_energy'], r['stc']['control_energy']):
            assert a == pytest.approx(b, rel=1e-4), alt


@pytest.mark.claims
def test_594_four_machine_stc_on_the_bundled_placement(dear3):
    """NOT reproduced on the physically rated TCSC (line 3-7, u in [-0.5, 1/3]): the published
    one-step 4th-order STC loses synchronism after the 2-cycle fault at gen 4, in every member."""
    r = dear3['runs']['5.9.4']
    assert every(r['none']['lost_synchronism'])
    assert not any(r['stc']['stable'])


@pytest.mark.claims
def test_594_four_machine_stc_on_the_first_placement(first3):
    r = first3['runs']['5.9.4']
    assert every(r['none']['lost_synchronism'])                        # unstable in all machines
    stc = r['stc']
    assert every(stc['stable'])
    lo, hi = ABOUT_10S
    # "gen 2 settles in about 10 s"
    assert every(lo * (1 + M) <= v <= hi * (1 - M) for v in stc['settling_gen2_s'])
    # "gens 3 and 4 settle in about 10 s": NOT reproduced, they settle faster (docs: about 5-6 s)
    for g in (3, 4):
        assert below(stc[f'settling_gen{g}_s'], lo), g


# The verdicts the tests above assert, as the claims table (ensemble_markdown) must report them.
EXPECTED = {
    '591.none': True, '591.linear7': True, '591.bilinear7': True, '591.bilinear8': True,
    '591.linear8': False, '591.ceiling': False, '591.peak7': True, '591.peak8': True,
    '591.ident_stable': True, '591.ident_sign': True, '591.ident_fit': True,
    '592.none': True, '592.published': False, '592.retuned': True, '592.current2s': False,
    '592.offset': True, '592.traceq': True, '592.bounds': True,
    '593.none': True, '593.stable': True, '593.speed2s': False, '593.below': False, '593.near_sync': True,
    '593.delayed': True, '593.delayed_worse': True, '593.solvers': True,
    '594.none': True, '594.stable': False, '594.gen2': False, '594.gen34': False,
}
#: 5.9.4 on the first version's network (four_machine_detailed_tcsc67)
EXPECTED_FIRST = {'594.none': True, '594.stable': True, '594.gen2': True, '594.gen34': False}


@pytest.mark.claims
def test_claims_table_reports_the_asserted_verdicts(smib5, dear3, first3):
    rows = {r['id']: r for raw in (smib5, dear3) for r in c5.ensemble_claims(raw)}
    for cid, want in EXPECTED.items():
        assert rows[cid]['verdict'] is want, (cid, rows[cid])
    first = {r['id']: r for r in c5.ensemble_claims(first3)}
    for cid, want in EXPECTED_FIRST.items():
        assert first[cid]['verdict'] is want, (cid, first[cid])
    assert set(rows) == set(EXPECTED)        # the light ensembles: no rho-scan, order-2 or gen-2 rows
    md = c5.ensemble_markdown(smib5)
    assert md.startswith('## Chapter 5')
    assert md.count('\n| 5.9.') == sum(1 for k in rows if k.startswith(('592.', '593.')))
    assert 'current damped within about 2 s' in md and 'not reproduced' in md


def test_ensemble_raw_is_json_and_merges(smib5):
    raw = json.loads(json.dumps(smib5, allow_nan=False))
    n = len(raw['members'])

    def leaves(node):
        if isinstance(node, dict):
            for v in node.values():
                yield from leaves(v)
        else:
            yield node

    assert all(isinstance(v, list) and len(v) == n for v in leaves(raw['runs']))
    merged = merge_runs([raw, raw])                          # two kernel paths' worth
    assert len(merged['members']) == 2 * n
    md = c5.ensemble_markdown(merged)
    assert f'{2 * n} members' in md
    assert {r['id']: r['verdict'] for r in c5.ensemble_claims(merged)} == \
        {r['id']: r['verdict'] for r in c5.ensemble_claims(raw)}


def test_cli_ensemble_flag(smib5, capsys, monkeypatch):
    calls = []

    def fake(members=ROUND_OFF, studies=c5.STUDIES, light=False, four_case=c5.FOUR_MACHINE_DETAILED):
        calls.append((tuple(studies), four_case))
        return smib5

    monkeypatch.setattr(c5, 'ensemble_runs', fake)
    assert cli_main(['chapter5', '--ensemble', '--study', '5.9.2', '--study', '5.9.3']) == 0
    assert capsys.readouterr().out.strip() == c5.ensemble_markdown(smib5).strip()
    assert cli_main(['chapter5', '--ensemble', '--json']) == 0
    assert json.loads(capsys.readouterr().out) == smib5
    assert cli_main(['chapter5', '--ensemble', '--study', '5.9.4', '--four-case', c5.FOUR_MACHINE_DETAILED_TCSC67]) == 0
    capsys.readouterr()
    assert calls == [(('5.9.2', '5.9.3'), c5.FOUR_MACHINE_DETAILED), (c5.STUDIES, c5.FOUR_MACHINE_DETAILED), (('5.9.4',), c5.FOUR_MACHINE_DETAILED_TCSC67)]


def test_cli_json_and_figures(tmp_path, capsys):
    rc = cli_main(['chapter5', '--study', '5.9.2', '--json', '--out', str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out['studies']) == {'5.9.2'}
    assert {'none', 'stc', 'stc_published'} <= set(out['studies']['5.9.2'])
    for m in out['studies']['5.9.2'].values():
        assert {'stable', 'settling_s', 'control_energy'} <= set(m)
    assert any(p.endswith('_parameters.png') for p in out['figures'])
    assert all((tmp_path / p.split('/')[-1]).exists() for p in out['figures'])
