"""Chapter 4 acceptance on the four-machine plant (transconductances in the plant; the controllers'
design model keeps them too by default — see docs/issue6.md). Slow: closed-loop 10 s runs."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tcsc_control.study import chapter4
from tcsc_control.study.cli import build_parser, main
from tcsc_sim import ensemble

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def results():
    """{contingency: {controller: {metric: [value per round-off member]}}} (tcsc_sim.ensemble)."""
    return {key: {name: chapter4.contingency_ensemble(key, name) for name in chapter4.CONTROLLERS}
            for key in chapter4.CONTINGENCIES}


def stable(cell) -> bool | str:
    return ensemble.verdict(cell['stable'])


def better(lower, upper, machine: int) -> bool | str:
    """``lower`` damps ``machine`` better than ``upper`` across the whole ensemble, with a margin."""
    return chapter4.damping_ordering(lower, upper, machine)


@pytest.mark.claims
def test_gen2_20_cycles(results):
    r = results['gen2_20c']
    assert stable(r['none']) is True                 # stable but poorly damped without control
    assert stable(r['nmpc']) is True and stable(r['coordinated']) is True
    # With the text's 10-iteration cap the coordinated law damps gens 2 and 4 better than NMPC in
    # every member; gen 3 (spreads 1.74-1.85 against 1.92-2.14 e-3) is fragile: not asserted.
    assert better(r['coordinated'], r['nmpc'], 2) is True
    assert better(r['coordinated'], r['nmpc'], 4) is True
    # both controllers damp every generator better than no control
    for name in ('nmpc', 'coordinated'):
        for machine in (2, 3, 4):
            assert better(r[name], r['none'], machine) is True, (name, machine)
    # not reproduced: LQR alone (not reported in the text) loses synchronism here
    assert stable(r['lqr']) is False


@pytest.mark.claims
def test_gen2_20_cycles_converged_solves():
    """With converged per-sample solves (≤ 50 iterations, tol 1e-8) the picture changes: the
    coordinated law now damps gen 3 better than NMPC across the ensemble, and its gen-4 advantage of
    the capped runs is gone (no separated ordering any more)."""
    n = chapter4.contingency_ensemble('gen2_20c', 'nmpc', params=chapter4.CONVERGED)
    c = chapter4.contingency_ensemble('gen2_20c', 'coordinated', params=chapter4.CONVERGED)
    assert stable(n) is True and stable(c) is True
    assert better(c, n, 3) is True
    assert better(c, n, 4) is not True


@pytest.mark.claims
def test_gen3_3_cycles(results):
    r = results['gen3_3c']
    assert stable(r['none']) is False
    assert stable(r['lqr']) is False                 # LQR alone fails (Q, R of the text)
    assert stable(r['nmpc']) is True
    assert stable(r['coordinated']) is True
    # NOT reproduced: "coordinated damps better near the equilibrium than NMPC alone". With the
    # design model that keeps G, NMPC alone already damps the local modes; the coordinated law's
    # ∫|ωi - ω1| over 2-10 s is larger, for every generator, in every member.
    for machine in (2, 3, 4):
        assert better(r['nmpc'], r['coordinated'], machine) is True, machine


@pytest.mark.claims
def test_gen4_10_cycles(results):
    r = results['gen4_10c']
    assert stable(r['none']) is False
    assert stable(r['nmpc']) is True and stable(r['coordinated']) is True
    assert stable(r['lqr']) is False


@pytest.mark.claims
def test_constrained_mode_stabilizes_all_three():
    """mode='constrained' (active-set bounds, the predicted total command saturated): NMPC and
    the coordinated law keep synchronism in all three contingencies, in every member (4 s runs:
    the losses of synchronism this guards against came at 2.6-3.4 s)."""
    for key in chapter4.CONTINGENCIES:
        for name in ('nmpc', 'coordinated'):
            m = chapter4.contingency_ensemble(key, name, duration_s=4.0,
                                              params={'mode': 'constrained'})
            assert stable(m) is True, (key, name)
            assert m['fallbacks'] == [0] * len(ensemble.ROUND_OFF)


def test_metrics_schema():
    m = chapter4.run_contingency('gen3_3c', 'coordinated')[0]
    for key in ('stable', 'peak_deg', 'settling_s', 'speed_dev_integral', 'control_energy',
                'time_at_limit_s', 'step_time_ms', 'iterations_mean'):
        assert key in m
    assert set(m['step_time_ms']) == {'median', 'p99'} and len(m['peak_deg']) == 3
    assert 0 < m['iterations_mean'] <= 10 and m['fallbacks'] == 0
    # an unstable run reports no swing metrics (they would measure the pole slip)
    u = chapter4.run_contingency('gen3_3c', 'none')[0]
    assert u['stable'] is False and u['peak_deg'] is None and u['speed_dev_integral'] is None
    assert u['lost_synchronism_at_s'] is not None


@pytest.mark.claims
def test_g0_design_model_destabilizes():
    """The text's G = 0 design model: NMPC loses synchronism, in every member, even for the
    contingency that is stable without control (wrong sign of the TCSC effect, see test_ch4_design)."""
    m = chapter4.contingency_ensemble('gen2_20c', 'nmpc', params={'transconductances': False})
    assert stable(m) is False


@pytest.mark.claims
def test_cct_enlarged_by_coordinated_all_terminals():
    """CCT with the coordinated law larger than with no control and than with the LQR alone, at
    every generator terminal, in every member of the angle ensemble: the smallest coordinated CCT
    exceeds the largest of the others by more than the bisection tolerance (coarse 1-cycle
    bisection here; the docs table uses 1 ms)."""
    tol = 1 / 60
    table = chapter4.cct_ensemble(tolerance_s=tol)
    for bus in ('gen2', 'gen3', 'gen4'):
        row = table[bus]
        assert 'upper' not in row['coordinated']['bracket_hit'], bus
        for other in ('none', 'lqr'):
            assert min(row['coordinated']['cct_s']) > max(row[other]['cct_s']) + tol, (bus, other)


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
