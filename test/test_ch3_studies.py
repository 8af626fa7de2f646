"""Chapter 3 studies (Sec 3.7): qualitative outcomes asserted from computed trajectories.

Each assertion states what the text claims and what happens here (see docs/issue5.md, the
reproduction table). 'accurate' = RK4 with 1 ms sub-steps (the reference), 'euler' = forward Euler
at the 0.01 s sample.
"""
from __future__ import annotations

import json
import math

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
        # GPC damps fastest into ±1° ...
        assert r['gpc']['settling_s']['1deg'] < min(r['dfl']['settling_s']['1deg'],
                                                    r['lqr']['settling_s']['1deg'])
        # ... but NOT into ±0.1°: there it is the slowest (only partly reproduced)
        assert r['gpc']['settling_s']['0.1deg'] > max(r['dfl']['settling_s']['0.1deg'],
                                                      r['lqr']['settling_s']['0.1deg'])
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


def wrong_be_fixed_points() -> dict[str, tuple[float, float]]:
    """Independent of the closed-loop runs: the equilibria (δ∞ in deg, u∞) where each wrong-model
    controller's steady command equals the command the plant needs to be at rest there,
    u = Tm/(E V sin(δe + δ)) - Be (plant: Pe = E V (Be + u) sin(δe + δ) = Tm).

    DFL (3.31) at ω = 0 with v = -k1 δ: -k1 δ = E V sin(δe + δ)(Be - Be').
    GPC: at rest δk = δk-1 = δ, the command is the first move of its N = 2 solve from (δ, δ)."""
    from scipy.optimize import brentq

    from tcsc_control.smib.dfl import SmibDFL
    from tcsc_control.smib.gpc import SmibGPC
    from tcsc_control.smib.model import SmibDesignModel
    from tcsc_sim.case import load_case

    case = load_case('smib_classical')
    E, V, Be, Tm, de = case.E, case.V, case.Be, case.Tm, case.delta_e_rad
    model = SmibDesignModel.from_case(case, Be=0.8 * Be)
    k1 = SmibDFL(model).K[0]

    def needed(d):
        return Tm / (E * V * math.sin(de + d)) - Be

    d_dfl = brentq(lambda d: k1 * d + E * V * math.sin(de + d) * (Be - model.Be), -0.5, 0.5)
    gpc = SmibGPC(model, horizon=2, max_iter=100, tol=1e-14)
    d_gpc = brentq(lambda d: gpc.solve(d, d).u[0] - needed(d), -0.2, 0.1)
    return {'dfl': (math.degrees(d_dfl), needed(d_dfl)), 'gpc': (math.degrees(d_gpc), needed(d_gpc))}


def test_wrong_be_fixed_points():
    fp = wrong_be_fixed_points()
    assert fp['dfl'][0] == pytest.approx(-2.7757, abs=1e-3)
    assert fp['gpc'][0] == pytest.approx(-1.6765, abs=1e-3)
    assert fp['gpc'][1] == pytest.approx(0.008539, abs=2e-6)


@pytest.mark.slow
def test_3_7_2_wrong_be(result):
    fp = wrong_be_fixed_points()
    for integ in ('accurate', 'euler'):
        r = result['3.7.2'][integ]
        assert all(r[c]['stable'] for c in CTLS)
        # DFL and GPC converge to a wrong equilibrium (offsets in δ and u) — the fixed points
        # computed independently above; LQR to the origin. (Forward Euler: the GPC chatters
        # ±0.03°, so its mean over the last second sits 0.02° off.)
        tol_deg = 0.005 if integ == 'accurate' else 0.03
        for c in ('dfl', 'gpc'):
            assert r[c]['final_offset_deg'] == pytest.approx(fp[c][0], abs=tol_deg), (integ, c)
        assert r['dfl']['final_offset_u'] == pytest.approx(fp['dfl'][1], abs=1e-4)
        if integ == 'accurate':
            assert r['gpc']['final_offset_u'] == pytest.approx(fp['gpc'][1], abs=1e-4)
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
