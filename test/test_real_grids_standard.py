"""The real-grid CCT study on the standard-model plant (issue 22 item 5): ``tcsc_study kundur-cct
--dynamics full`` / ``ieee39-cct --dynamics full`` (tcsc_control.study.real_grids, ``dynamics``),
and the orderings on Kundur that hold over the round-off ensemble's angle members
(docs/standard-models.md, "The real-grid CCT study on the standard models")."""
from __future__ import annotations

import json

import pytest

from tcsc_control.study.real_grids import ANGLE_MEMBERS, FAULTS_FOR, _stable, study_case
from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase
from tcsc_sim.plants.standard_multimachine import StandardMultimachineCase


def test_study_case_dynamics():
    full = study_case('kundur_two_area', 'full')
    assert isinstance(full, StandardMultimachineCase)
    classical = study_case('kundur_two_area')
    assert isinstance(classical, ClassicalMultimachineCase)
    assert not isinstance(classical, StandardMultimachineCase)
    assert [t.line for t in full.tcscs] == [t.line for t in classical.tcscs]
    with pytest.raises(ValueError, match='dynamics must be one of'):
        study_case('kundur_two_area', 'detailed')
    with pytest.raises(KeyError, match='no fault table'):
        study_case('four_machine', 'full')


def test_cli_runs_on_the_full_plant(capsys):
    from tcsc_control.study.cli import main

    args = ['kundur-cct', '--faults', 'bus7_trip7-8:2', '--members', 'nominal', '--json',
            '--no-figures', '--tolerance', '0.01', '--duration', '1.5']
    assert main(args + ['--dynamics', 'full']) == 0
    full = json.loads(capsys.readouterr().out)
    assert full['dynamics'] == 'full'
    assert main(args) == 0
    classical = json.loads(capsys.readouterr().out)
    assert classical['dynamics'] == 'classical'
    cf = full['runs']['bus7_trip7-8:2']['none']['cct_s'][0]
    cc = classical['runs']['bus7_trip7-8:2']['none']['cct_s'][0]
    assert cf > 0 and cc > 0 and cf != cc          # the plants differ (GENROU: 7.7 vs 9.6 cycles)


def _verdicts(fault: str, clearing_s: float) -> dict[str, list[bool]]:
    """Stable? per controller per angle member at one clearing time, full dynamics."""
    c = study_case('kundur_two_area', 'full')
    bus, trip = FAULTS_FOR('kundur_two_area')[fault]
    return {ctrl: [_stable(c, bus, trip, ctrl, {}, m, 3.0, clearing_s) for m in ANGLE_MEMBERS]
            for ctrl in ('none', 'lqr', 'coordinated')}


@pytest.mark.slow
@pytest.mark.claims
def test_kundur_full_dynamics_cct_claims_over_the_ensemble():
    """On GENROU (constant EFD, PMECH): at bus 7 (7-8:2 opened) the LQR is above the coordinated
    controller and both far above no control, as on the classical plant; at bus 9 (8-9:2 opened)
    the coordinated controller is above both, and the LQR no longer doubles the CCT (28.6 vs 28.4
    cycles; not asserted: one lattice step). Each verdict in every angle member."""
    # clearing times between the CCTs (cycles: none 7.73, coordinated 16.88, LQR 18.63 at bus 7;
    # none 28.36, LQR 28.59, coordinated 32.34 at bus 9), not on them: a margin of >= 0.5 cycles
    # each side, so that a round-off-level change of a controller does not flip a verdict
    v7 = _verdicts('bus7_trip7-8:2', 17.75 / 60.0)
    assert all(v7['lqr']) and not any(v7['coordinated']) and not any(v7['none']), v7
    v7c = _verdicts('bus7_trip7-8:2', 12.0 / 60.0)
    assert all(v7c['coordinated']) and not any(v7c['none']), v7c
    v9 = _verdicts('bus9_trip8-9:2', 30.5 / 60.0)
    assert all(v9['coordinated']) and not any(v9['lqr']) and not any(v9['none']), v9


def _verdicts39(fault: str, clearing_s: float, controllers=('none', 'lqr', 'coordinated')):
    c = study_case('ieee39', 'full')
    bus, trip = FAULTS_FOR('ieee39')[fault]
    return {ctrl: [_stable(c, bus, trip, ctrl, {}, m, 3.0, clearing_s) for m in ANGLE_MEMBERS]
            for ctrl in controllers}


@pytest.mark.slow
@pytest.mark.claims
def test_ieee39_full_dynamics_cct_claims_over_the_ensemble():
    """On GENROU (constant EFD, PMECH) the classical study's gen30 conclusion survives (the
    coordinated controller above the LQR and no control: 18.16 vs 17.23 and 16.99 cycles), and
    its gen39 one does not: the coordinated controller no longer lowers the CCT (20.27–20.39 vs 20.04
    cycles without control; classical 27.66–27.77 vs 29.30). Clearing times between the CCTs."""
    v30 = _verdicts39('gen30', 17.7 / 60.0)
    assert all(v30['coordinated']) and not any(v30['lqr']) and not any(v30['none']), v30
    v39 = _verdicts39('gen39', 20.2 / 60.0, ('none', 'coordinated'))
    assert all(v39['coordinated']) and not any(v39['none']), v39
