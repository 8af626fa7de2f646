"""Chapter 4 acceptance on the four-machine plant (transconductances in the plant; the controllers'
design model keeps them too by default — see docs/issue6.md). Slow: closed-loop 10 s runs."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tcsc_control.study import chapter4
from tcsc_control.study.cli import build_parser, main

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def results():
    out = {}
    for key in chapter4.CONTINGENCIES:
        out[key] = {name: chapter4.run_contingency(key, name)[0] for name in chapter4.CONTROLLERS}
    return out


#: differences below this fraction in ∫|ωi - ω1| are not significant (round-off in the
#: iteration-capped solves moves them by up to ~30 %, docs/issue6.md)
NOISE = 0.30
CONVERGED = {'max_iter': 50, 'tol': 1e-8}


def test_gen2_20_cycles(results):
    r = results['gen2_20c']
    assert r['none']['stable']                       # stable but poorly damped without control
    assert r['nmpc']['stable'] and r['coordinated']['stable']
    n, c = r['nmpc']['speed_dev_integral'], r['coordinated']['speed_dev_integral']
    # With the text's 10-iteration cap: coordinated damps gens 2 and 4 better than NMPC by more
    # than the noise; gen 3 (1.84 vs 2.00 e-3) is inside it — not asserted as an ordering.
    assert c[0] < (1 - NOISE) * n[0] and c[2] < (1 - NOISE) * n[2]
    assert abs(c[1] / n[1] - 1) < NOISE
    # both controllers damp gens 2 and 4 far better than no control; gen 3 ordering only
    for name in ('nmpc', 'coordinated'):
        m, none = r[name]['speed_dev_integral'], r['none']['speed_dev_integral']
        assert m[0] < (1 - NOISE) * none[0] and m[2] < (1 - NOISE) * none[2]
        assert m[1] < none[1]
    # not reproduced: LQR alone (not reported in the text) loses synchronism here
    assert not r['lqr']['stable']


def test_gen2_20_cycles_converged_solves():
    """With converged per-sample solves (≤ 50 iterations, tol 1e-8) the picture changes: the
    coordinated law now damps gen 3 better than NMPC by more than the noise, and its gen-4
    advantage of the capped runs is gone (0.84 vs 0.79 e-3: the ordering flips)."""
    n = chapter4.run_contingency('gen2_20c', 'nmpc', params=CONVERGED)[0]
    c = chapter4.run_contingency('gen2_20c', 'coordinated', params=CONVERGED)[0]
    assert n['stable'] and c['stable']
    n, c = n['speed_dev_integral'], c['speed_dev_integral']
    assert c[1] < (1 - NOISE) * n[1]
    assert c[2] > 0.9 * n[2]


def test_gen3_3_cycles(results):
    r = results['gen3_3c']
    assert not r['none']['stable']
    assert not r['lqr']['stable']                    # LQR alone fails (Q, R of the text)
    assert r['nmpc']['stable']
    assert r['coordinated']['stable']
    # NOT reproduced: "coordinated damps better near the equilibrium than NMPC alone". With the
    # design model that keeps G, NMPC alone already damps the local modes; the coordinated law's
    # ∫|ωi - ω1| over 2-10 s is larger, for every generator.
    assert all(c > n for c, n in zip(r['coordinated']['speed_dev_integral'],
                                     r['nmpc']['speed_dev_integral']))


def test_gen4_10_cycles(results):
    r = results['gen4_10c']
    assert not r['none']['stable']
    assert r['nmpc']['stable'] and r['coordinated']['stable']
    assert not r['lqr']['stable']


def test_constrained_mode_stabilizes_all_three():
    """mode='constrained' (active-set bounds, the predicted total command saturated): NMPC and
    the coordinated law keep synchronism in all three contingencies (4 s runs: the losses of
    synchronism this guards against came at 2.6-3.4 s)."""
    for key in chapter4.CONTINGENCIES:
        for name in ('nmpc', 'coordinated'):
            m = chapter4.run_contingency(key, name, duration_s=4.0,
                                         params={'mode': 'constrained'})[0]
            assert m['stable'], (key, name)
            assert m['fallbacks'] == 0


def test_metrics_schema(results):
    m = results['gen3_3c']['coordinated']
    for key in ('stable', 'peak_deg', 'settling_s', 'speed_dev_integral', 'control_energy',
                'time_at_limit_s', 'step_time_ms', 'iterations_mean'):
        assert key in m
    assert set(m['step_time_ms']) == {'median', 'p99'} and len(m['peak_deg']) == 3
    assert 0 < m['iterations_mean'] <= 10 and m['fallbacks'] == 0
    # an unstable run reports no swing metrics (they would measure the pole slip)
    u = results['gen3_3c']['none']
    assert u['stable'] is False and u['peak_deg'] is None and u['speed_dev_integral'] is None
    assert u['lost_synchronism_at_s'] is not None


def test_g0_design_model_destabilizes():
    """The text's G = 0 design model: every predictive controller loses synchronism even for the
    contingency that is stable without control (wrong sign of the TCSC effect, see test_ch4_design)."""
    m = chapter4.run_contingency('gen2_20c', 'nmpc', params={'transconductances': False})[0]
    assert not m['stable']


def test_cct_enlarged_by_coordinated_all_terminals():
    """CCT with the coordinated law larger than with no control and than with the LQR alone, at
    every generator terminal (coarse 1-cycle bisection here; the docs table uses 1 ms)."""
    tol = 1 / 60
    table = chapter4.cct_table(controllers=('none', 'lqr', 'coordinated'), buses=(2, 3, 4),
                               tolerance_s=tol)
    for bus in ('gen2', 'gen3', 'gen4'):
        row = table[bus]
        assert row['coordinated']['bracket_hit'] != 'upper', bus
        assert row['coordinated']['cct_s'] > row['none']['cct_s'] + tol, bus
        assert row['coordinated']['cct_s'] > row['lqr']['cct_s'] + tol, bus


def test_cli_json(capsys, monkeypatch):
    monkeypatch.setattr(chapter4, 'CONTINGENCIES', {'gen3_3c': (3, 3)})
    monkeypatch.setattr(chapter4, 'CONTROLLERS', ('none', 'coordinated'))
    assert main(['chapter4', '--json', '--no-cct', '--no-figures']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['contingencies']['gen3_3c']['coordinated']['stable'] is True
    assert out['contingencies']['gen3_3c']['none']['stable'] is False
    assert 'lqr' in out and len(out['lqr']['F'][0]) == 6


def test_cli_registered():
    args = build_parser().parse_args(['chapter4', '--no-cct'])
    assert args.no_cct and callable(args.func)
    assert np.isclose(args.cct_tolerance, 1e-3)


def test_figures_written(tmp_path, monkeypatch):
    monkeypatch.setattr(chapter4, 'CONTINGENCIES', {'gen4_10c': (4, 10)})
    res = chapter4.run_study(('none', 'nmpc'), duration_s=10.0, cct=False, out_dir=str(tmp_path))
    names = sorted(p.split('/')[-1] for p in res['figures'])
    assert names == ['gen4_10c_angles.png', 'gen4_10c_control.png', 'gen4_10c_speeds.png']
    assert all((tmp_path / n).stat().st_size > 10_000 for n in names)
    assert [r['stable'] for r in res['lqr_delay']][:4] == [True] * 4
