"""Chapter 3 studies (Sec 3.7): qualitative outcomes asserted from computed trajectories.

Each assertion states what the text claims and what happens here (see docs/issue5.md, the
reproduction table). 'accurate' = RK4 with 1 ms sub-steps (the reference), 'euler' = forward Euler
at the 0.01 s sample.
"""
from __future__ import annotations

import json

import pytest

from tcsc_control.study import chapter3
from tcsc_control.study.cli import main as study_main

CTLS = ('gpc', 'dfl', 'lqr')


@pytest.fixture(scope='module')
def result():
    res, _ = chapter3.run_all(integrators=('accurate', 'euler'), gpc_variants=False)
    return res['studies']


def test_cli_json_keys_and_figures(tmp_path, capsys):
    rc = study_main(['chapter3', '--json', '--study', '3.7.1', '--out', str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out['coefficients']) == {'a1', 'a2', 'b1', 'c1', 'd'}
    assert set(out['gpc_variants']['3.7.1']) == {'N2_box', 'N4_box', 'N10_box'}
    for key in ('lqr', 'dfl'):
        assert len(out[key]['K']) == 2
        assert all(len(p) == 2 for p in out[key]['eigenvalues'])
    table = out['studies']['3.7.1']
    assert set(table) == {'accurate', 'euler', 'euler_semi'}
    for integ in table.values():
        assert set(integ) == {'none', 'gpc', 'dfl', 'lqr'}
        for m in integ.values():
            assert {'stable', 'peak_deg', 'settling_s', 'control_energy', 'abs_control_integral',
                    'final_offset_deg', 'time_at_limit_s', 'final_offset_u'} <= set(m)
    pngs = sorted(p.name for p in tmp_path.iterdir())
    assert pngs == ['chapter3_3_7_1_accurate.png', 'chapter3_3_7_1_euler.png',
                    'chapter3_3_7_1_euler_semi.png']
    assert all((tmp_path / p).stat().st_size > 10_000 for p in pngs)


def test_cli_rejects_short_duration(capsys):
    assert study_main(['chapter3', '--duration', '2', '--no-figures']) == 2
    assert 'duration' in capsys.readouterr().err


@pytest.mark.slow
def test_3_7_1_bounded_control(result):
    for integ in ('accurate', 'euler'):
        r = result['3.7.1'][integ]
        assert not r['none']['stable']                       # no control: loses synchronism
        assert all(r[c]['stable'] for c in CTLS)             # all three stabilize
        # DFL uses more control than LQR (both integrations).
        assert r['dfl']['abs_control_integral'] > r['lqr']['abs_control_integral']
        assert r['dfl']['control_energy'] > r['lqr']['control_energy']
        # GPC damps fastest (first to stay within ±1°).
        assert r['gpc']['settling_s']['1deg'] < min(r['dfl']['settling_s']['1deg'],
                                                    r['lqr']['settling_s']['1deg'])
    acc = result['3.7.1']['accurate']
    # Accurate plant: GPC uses the least control (energy and ∫|u|).
    assert acc['gpc']['control_energy'] < min(acc['dfl']['control_energy'],
                                               acc['lqr']['control_energy'])
    assert acc['gpc']['abs_control_integral'] < acc['lqr']['abs_control_integral']
    # Forward-Euler plant: NOT reproduced — the GPC chatters at the Nyquist frequency (its
    # model (3.23) lets u_k act on δ_k+1, the Euler plant only on δ_k+2) and uses the most ∫|u|.
    eu = result['3.7.1']['euler']
    assert eu['gpc']['abs_control_integral'] > eu['lqr']['abs_control_integral']
    assert eu['gpc']['positive_control_peaks'] > 20


@pytest.mark.slow
def test_3_7_2_wrong_be(result):
    for integ in ('accurate', 'euler'):
        r = result['3.7.2'][integ]
        assert all(r[c]['stable'] for c in CTLS)
        # DFL and GPC converge to a wrong equilibrium (offsets in δ and u); LQR to the origin.
        assert r['dfl']['final_offset_deg'] == pytest.approx(-2.78, abs=0.05)
        assert r['gpc']['final_offset_deg'] == pytest.approx(-1.68, abs=0.05)
        assert abs(r['dfl']['final_offset_u']) > 0.01 and abs(r['gpc']['final_offset_u']) > 0.005
        assert abs(r['lqr']['final_offset_deg']) < 0.01 and abs(r['lqr']['final_offset_u']) < 1e-4
    # LQR damps worse than GPC (accurate plant: later into the ±1° band).
    acc = result['3.7.2']['accurate']
    assert acc['lqr']['settling_s']['1deg'] > acc['gpc']['settling_s']['1deg']


@pytest.mark.slow
def test_3_7_3_negative_damping(result):
    acc, eu = result['3.7.3']['accurate'], result['3.7.3']['euler']
    # GPC best (fastest into ±1°, least control) and LQR stabilizes to the origin, both plants.
    for r in (acc, eu):
        assert r['gpc']['stable'] and r['lqr']['stable']
        assert abs(r['lqr']['final_offset_deg']) < 0.01
        assert r['gpc']['settling_s']['1deg'] < r['lqr']['settling_s']['1deg']
    # "LQR about twice the GPC's control": accurate plant 1.6x (energy and ∫|u|).
    ratio = acc['lqr']['abs_control_integral'] / acc['gpc']['abs_control_integral']
    assert 1.4 < ratio < 2.2
    assert acc['lqr']['control_energy'] > 1.4 * acc['gpc']['control_energy']
    # DFL fails only with the forward-Euler plant; with the accurate plant it stabilizes.
    assert not eu['dfl']['stable']
    assert acc['dfl']['stable']
    assert acc['dfl']['settling_s']['1deg'] > acc['lqr']['settling_s']['1deg']   # but is inferior


@pytest.mark.slow
def test_3_7_4_voltage_modulation(result):
    for integ in ('accurate', 'euler'):
        r = result['3.7.4'][integ]
        assert r['lqr']['stable'] and r['gpc']['stable']
        # GPC nearly rejects the disturbance: residual swing ~1° vs 3.7° (DFL) and 4.9° (LQR).
        assert r['gpc']['residual_pp_deg'] < 0.35 * min(r['dfl']['residual_pp_deg'],
                                                        r['lqr']['residual_pp_deg'])
        # DFL failure NOT reproduced: it stays in synchronism with a bounded residual swing.
        assert r['dfl']['stable']


@pytest.mark.slow
def test_prime_mover_modulation(result):
    for integ in ('accurate', 'euler'):
        r = result['prime_mover'][integ]
        # GPC keeps synchronism; DFL loses it (like 3.7.4 in the text); so does the LQR here
        # (the text says it stabilizes; Tm modulation near the 4.96 rad/s rotor mode).
        assert r['gpc']['stable']
        assert not r['dfl']['stable']
        assert not r['lqr']['stable']
