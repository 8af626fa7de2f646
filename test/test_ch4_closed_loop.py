"""Chapter 4 acceptance on the four-machine plant with the bundled TCSC: line 3-7, rated 20 %
capacitive / 20 % inductive (u in [-0.5, +1/3] p.u.; docs/tcsc-placement.md). Transconductances in
the plant; the controllers' design model keeps them too by default (docs/chapter4-multimachine.md). Every verdict
and ordering is asserted over the round-off ensemble (tcsc_sim.routines.ensemble). Slow: 10 s closed loops."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tcsc_control.study import chapter4
from tcsc_control.study.contingencies import CONTINGENCIES
from tcsc_control.study.cli import build_parser, main
from tcsc_sim.routines import ensemble

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def results():
    """{contingency: {controller: {metric: [value per round-off member]}}} (tcsc_sim.routines.ensemble)."""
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
    assert stable(r['coordinated']) is True
    # NOT reproduced on this placement: NMPC alone (text settings) loses synchronism after a fault
    # that is stable without control; the LQR alone (not reported in the text) too
    assert stable(r['nmpc']) is False
    assert stable(r['lqr']) is False
    # the coordinated law damps every generator far better than no control
    for machine in (2, 3, 4):
        assert better(r['coordinated'], r['none'], machine) is True, machine


@pytest.mark.claims
def test_gen2_20_cycles_converged_solves():
    """Converged per-sample solves (≤ 50 iterations, tol 1e-8) do not rescue NMPC here: its loss of
    synchronism is not an artefact of the 10-iteration cap."""
    n = chapter4.contingency_ensemble('gen2_20c', 'nmpc', params=chapter4.CONVERGED)
    c = chapter4.contingency_ensemble('gen2_20c', 'coordinated', params=chapter4.CONVERGED)
    assert stable(n) is False and stable(c) is True


@pytest.mark.claims
def test_gen3_3_cycles(results):
    r = results['gen3_3c']
    assert stable(r['none']) is False
    assert stable(r['lqr']) is False                 # LQR alone fails (Q, R of the text)
    assert stable(r['coordinated']) is True
    # NOT reproduced: "NMPC alone stabilizes" — it loses synchronism on this placement
    assert stable(r['nmpc']) is False


@pytest.mark.claims
def test_gen4_10_cycles(results):
    r = results['gen4_10c']
    assert stable(r['none']) is False
    assert stable(r['nmpc']) is True and stable(r['coordinated']) is True
    assert stable(r['lqr']) is True                  # not reported in the text
    # "better local damping than NMPC alone": gens 2 and 4 yes, gen 3 not (in every member)
    assert better(r['coordinated'], r['nmpc'], 2) is True
    assert better(r['coordinated'], r['nmpc'], 4) is True
    assert better(r['coordinated'], r['nmpc'], 3) is False


@pytest.mark.claims
def test_constrained_mode_keeps_the_verdicts():
    """mode='constrained' (active-set bounds, the predicted total command saturated) changes no
    verdict here: the coordinated law keeps synchronism in all three contingencies, NMPC loses it
    after the gen-2 and gen-3 faults (at 2.8 s and 3.4 s: 4 s runs suffice) and keeps it after the
    gen-4 fault, in every member; no fallback."""
    expected = {'gen2_20c': False, 'gen3_3c': False, 'gen4_10c': True}
    for key in chapter4.CONTINGENCIES:
        for name in ('nmpc', 'coordinated'):
            m = chapter4.contingency_ensemble(key, name, duration_s=4.0,
                                              params={'mode': 'constrained'})
            assert stable(m) is (True if name == 'coordinated' else expected[key]), (key, name)
            assert m['fallbacks'] == [0] * len(ensemble.ROUND_OFF)


@pytest.mark.claims
def test_text_weighting_rule_applied_to_this_placement_rescues_nmpc():
    """The text weights the generator the TCSC affects most (v4 = 10 with its TCSC near gen 4).
    The TCSC on 3-7 affects gen 3 most; v = (1, 10, 1) makes NMPC alone keep synchronism in the
    two contingencies it loses with the printed v = (1, 1, 10)."""
    for key in ('gen2_20c', 'gen3_3c'):
        m = chapter4.contingency_ensemble(key, 'nmpc', params={'v': [1.0, 10.0, 1.0]})
        assert stable(m) is True, key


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
def test_g0_design_model_destabilizes_on_the_first_placement():
    """The text's G = 0 design model with the first version's TCSC on 6-7: NMPC loses synchronism,
    in every member, even for the contingency that is stable without control (wrong sign of the
    TCSC effect, see test_ch4_design)."""
    m = chapter4.contingency_ensemble('gen2_20c', 'nmpc', params={'transconductances': False},
                                      case='four_machine_tcsc67')
    assert stable(m) is False


@pytest.mark.claims
def test_cct_enlarged_by_coordinated_at_gen3_only():
    """CCT over the angle ensemble (2 ms bisection here; the docs table uses 1 ms): the
    coordinated law enlarges the CCT beyond no control and the LQR alone at the gen-3 terminal, in
    every member, by more than the tolerance. At gen 2 and gen 4 it does not in any member (gen 2:
    below no control; gen 4: equal to the LQR alone)."""
    tol = 2e-3
    table = chapter4.cct_ensemble(tolerance_s=tol)
    for bus, expected in (('gen2', False), ('gen3', True), ('gen4', False)):
        row = table[bus]
        assert 'upper' not in row['coordinated']['bracket_hit'], bus
        assert chapter4.cct_larger(row, 'coordinated', ('none', 'lqr'), tol) is expected, bus


def test_cli_json(capsys, monkeypatch):
    monkeypatch.setattr(chapter4, 'CONTINGENCIES', {'gen3_3c': CONTINGENCIES['gen3_3c']})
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
    monkeypatch.setattr(chapter4, 'CONTINGENCIES', {'gen4_10c': CONTINGENCIES['gen4_10c']})
    res = chapter4.run_study(('none', 'nmpc'), duration_s=10.0, cct=False, out_dir=str(tmp_path))
    names = sorted(p.split('/')[-1] for p in res['figures'])
    assert names == ['gen4_10c_angles.png', 'gen4_10c_control.png', 'gen4_10c_speeds.png']
    assert all((tmp_path / n).stat().st_size > 10_000 for n in names)
    # the LQR loop (4.45)-(4.49) on this placement tolerates 2 samples of delay, not 3
    assert [r['stable'] for r in res['lqr_delay']][:4] == [True, True, True, False]
