"""The PMU study (tcsc_control.study.pmu_study): table assembly, and the claims that hold over the
round-off ensemble."""
from __future__ import annotations

import pytest

from tcsc_control.study import pmu_study
from tcsc_sim.routines.ensemble import NOMINAL, ROUND_OFF


def test_small_study_table():
    res = pmu_study.pmu_study(keys=('gen3_3c',), controllers=('coordinated',),
                              feedbacks=('ideal', 'pmu60', 'pmu30-M'), members=(NOMINAL,), cct=False,
                              duration_s=3.0)
    runs = res['runs']['gen3_3c']['coordinated']
    assert runs['ideal']['est_rms_deg'] == [None]
    assert runs['pmu60']['est_rms_deg'][0] < 1e-9
    assert 0.05 < runs['pmu30-M']['est_rms_deg'][0] < 1.0
    # exact PMUs at the control rate: the ideal run (same control energy to round-off)
    assert abs(runs['pmu60']['control_energy'][0] - runs['ideal']['control_energy'][0]) < 1e-9
    rows = res['table']
    assert [r['feedback'] for r in rows] == ['ideal', 'pmu60', 'pmu30-M']
    assert all(r['stable'] is True for r in rows)
    md = pmu_study.markdown(res)
    assert md.count('\n') == 4 and '| gen3_3c | coordinated | pmu30-M | yes |' in md


def test_cct_within_verdict():
    cct = {'c': {'ideal': {'cct_s': [0.070, 0.071]}, 'a': {'cct_s': [0.066, 0.068]},
                 'b': {'cct_s': [0.060, 0.068]}, 'n': {'cct_s': [None, 0.07]}}}
    assert pmu_study.cct_within(cct, 'c', 'a') is True
    assert pmu_study.cct_within(cct, 'c', 'b') == 'fragile'
    assert pmu_study.cct_within(cct, 'c', 'n') == 'fragile'
    assert pmu_study.cct_within({'c': {'ideal': {'cct_s': [0.1]}, 'x': {'cct_s': [0.05]}}}, 'c', 'x') is False


@pytest.mark.slow
@pytest.mark.claims
def test_coordinated_on_60fps_estimates_keeps_gen3_stable_over_round_off():
    """Target: the coordinated controller on 60 fps estimates keeps the gen-3 3-cycle contingency
    stable — noise-free and with class-M errors — in every member of ROUND_OFF."""
    res = pmu_study.pmu_study(keys=('gen3_3c',), controllers=('coordinated',),
                              feedbacks=('pmu60', 'pmu60-M'), members=ROUND_OFF, cct=False)
    for f in ('pmu60', 'pmu60-M'):
        assert all(res['runs']['gen3_3c']['coordinated'][f]['stable']), f


@pytest.mark.slow
@pytest.mark.claims
def test_coordinated_gen3_cct_on_60fps_estimates_within_10_percent_of_ideal():
    """Target: the gen-3 CCT on 60 fps estimates within 10 % of the ideal-feedback CCT, in every
    angle member (the bisection sets the fault duration)."""
    cct = {'coordinated': {}}
    for f in ('ideal', 'pmu60', 'pmu60-M'):
        cct['coordinated'][f] = {'cct_s': [pmu_study.cct_cell(
            {'controller': 'coordinated', 'feedback': f, 'member': m, 'tolerance_s': 1e-3})['cct_s']
            for m in pmu_study.ANGLE_MEMBERS]}
    assert pmu_study.cct_within(cct, 'coordinated', 'pmu60') is True
    assert pmu_study.cct_within(cct, 'coordinated', 'pmu60-M') is True


def test_kundur_contingency_on_exact_estimates_is_the_ideal_run():
    """The Kundur contingency of the study: terminal PMUs at all four machines make the estimate
    exact, so the coordinated loop on 60 fps estimates is the ideal one (nominal member)."""
    from tcsc_sim.routines.ensemble import NOMINAL

    cells = {f: pmu_study.run_cell({'key': 'kundur_bus7_12c', 'controller': 'coordinated', 'feedback': f,
                                    'member': NOMINAL, 'duration_s': 3.0}) for f in ('ideal', 'pmu60')}
    assert cells['ideal']['stable'] and cells['pmu60']['stable']
    assert cells['pmu60']['est_rms_deg'] < 1e-9 and cells['pmu60']['fallbacks'] == 0
    assert abs(cells['pmu60']['control_energy'] - cells['ideal']['control_energy']) < 1e-9


def test_tcsc_study_pmu_cli(tmp_path, capsys):
    import json

    from tcsc_control.study import cli

    png = tmp_path / 'pmu.png'
    code = cli.main(['pmu', '--quick', '--contingencies', 'gen3_3c', '--controllers', 'coordinated',
                     '--feedbacks', 'ideal,pmu60', '--no-cct', '--duration', '2', '--json', '--plot', str(png)])
    assert code == 0
    res = json.loads(capsys.readouterr().out)
    assert [r['feedback'] for r in res['table']] == ['ideal', 'pmu60']
    assert png.stat().st_size > 10_000
    assert cli.main(['pmu', '--contingencies', 'nowhere']) == 2
    assert 'kundur_bus7_12c' in capsys.readouterr().err
