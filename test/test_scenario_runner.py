"""The main job across processes (simulator, controller, recorder) matches the in-process loop."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros


def test_scenario_across_processes_matches_in_process(tmp_path):
    from tcsc_control.registry import make_controller
    from tcsc_sim.routines import metrics
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    out = tmp_path / 'run'
    domain = str(int(os.environ['ROS_DOMAIN_ID']) % 100 + 1)  # next to the suite's: no other test's traffic
    proc = subprocess.run([sys.executable, '-m', 'tcsc_control.scenario_runner', '--case', 'four_machine',
                           '--fault-bus', '3', '--fault-cycles', '3', '--controller', 'coordinated',
                           '--mode', 'lockstep', '--duration', '10', '--out', str(out), '--json',
                           '--domain-id', domain],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads(proc.stdout)
    for key in ('stable', 'rel_angle_deg', 'settling_s', 'control_energy', 'step_time_ms', 'rejected',
                'missed', 'bag', 'wall_time_s', 'sim_time_s'):
        assert key in summary, key

    scen = Scenario.from_options(fault_bus=3, fault_cycles=3, duration_s=10)
    ref = run_closed_loop(make_simulator('four_machine', scen),
                          make_controller('coordinated', make_simulator('four_machine', scen)))
    assert summary['stable'] == ref.stable is True
    assert summary['missed'] == 0 and summary['rejected'] == 0
    deg = np.rad2deg(ref.rel_angles_rad)
    np.testing.assert_allclose(summary['rel_angle_deg']['max'], deg.max(axis=0), atol=1e-7)
    np.testing.assert_allclose(summary['rel_angle_deg']['min'], deg.min(axis=0), atol=1e-7)
    np.testing.assert_allclose(summary['rel_angle_deg']['final'], deg[-1], atol=1e-7)
    assert summary['control_energy'] == pytest.approx(metrics.control_energy(ref.u_pu[:-1], ref.t_s[1]), rel=1e-9)
    assert (out / 'run.png').stat().st_size > 10_000
    assert summary['bag'] and (out / 'bag' / 'metadata.yaml').exists()
    # The bag holds the whole run (the simulator waited for the recorder) and analyses alike.
    from tcsc_control.bag.reader import read_run
    run = read_run(str(out / 'bag'))
    assert run.require('grid/rotor_angles').sample.tolist() == list(range(ref.samples))
    np.testing.assert_allclose(run.require('grid/rotor_angles').values, ref.rel_angles_rad, atol=1e-12)
    bag = summary['bag_analysis']
    assert isinstance(bag, dict), bag
    r = bag['runs'][0]
    assert r['stable'] is True
    np.testing.assert_allclose(r['rel_angle_deg']['max'], deg.max(axis=0), atol=1e-7)
    events = [(e.name, e.bus_from) for e in run.events]
    assert events[:2] == [('fault_applied', 3), ('fault_cleared', 3)], events
    assert events[-1][0] == 'scenario_end'


def test_scenario_on_pmu_estimates_stays_stable(tmp_path):
    """``--measurement pmu`` (issue 18): simulator -> grid/pmu_frames -> tcsc_state_estimator ->
    est/grid/rotor_angles -> the coordinated controller (remapped), class-M PMUs at 60 fps, the gen-3
    3-cycle fault. Asserted only what holds in every member of the round-off ensemble
    (docs/pmu.md, the study table: stable with class-M errors at 60 fps in all five members) and
    what does not depend on the trajectory (every sample estimated, class-M error within 1 deg RMS)."""
    out = tmp_path / 'pmu'
    domain = str((int(os.environ['ROS_DOMAIN_ID']) + 2) % 100 + 1)
    proc = subprocess.run([sys.executable, '-m', 'tcsc_control.scenario_runner', '--case', 'four_machine',
                           '--fault-bus', '3', '--fault-cycles', '3', '--controller', 'coordinated',
                           '--measurement', 'pmu', '--pmu-rate', '60', '--pmu-class', 'M',
                           '--duration', '10', '--out', str(out), '--json', '--domain-id', domain],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads(proc.stdout)
    assert s['measurement'] == 'pmu' and s['stable'] is True
    assert s['missed'] == 0 and s['rejected'] == 0 and s['fallbacks'] == 0 and s['intrusions'] == 0
    est = s['estimator']
    assert est['published'] == s['samples'] == 601 and est['no_estimate'] == 0 and est['rejected'] == 0
    assert est['pmu_class'] == 'M' and est['rate_fps'] == 60.0
    assert est['est_error_samples'] == 601 and 0.01 < est['est_error_rms_deg'] < 1.0
    from tcsc_control.bag.reader import read_run
    run = read_run(str(out / 'bag'))
    frames = run.require('grid/pmu_frames')
    assert frames.sample.tolist() == list(range(601)) and frames.item_ids == (1, 2, 3, 4, 7)
    assert s['bag_analysis']['runs'][0]['missing_samples']['grid/pmu_frames'] == 0


def test_scenario_refuses_pmu_measurement_for_the_stc(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'tcsc_control.scenario_runner', '--case', 'smib_detailed',
                           '--controller', 'stc', '--measurement', 'pmu', '--out', str(tmp_path / 'x')],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and 'pmu' in proc.stderr        # a usage error


def test_scenario_publishes_what_the_run_consumes(tmp_path):
    """Issue 21: an ideal-measurement run publishes no PMU frames unless asked, a PMU run does (and
    refuses --pmu-frames off); the controller gets no /clock subscription unless a parameter file
    asks for it. (No processes: the generated node parameters.)"""
    from tcsc_control.scenario_runner import ScenarioRunError, _node_params, _pmu_params, build_parser

    def params(*argv):
        args = build_parser().parse_args(['--out', str(tmp_path), *argv])
        return args, _node_params(args, tmp_path)

    _, (sim, ctrl, rec) = params()
    assert sim['pmu_frames'] == 'off' and 'use_sim_time' not in ctrl and rec['use_sim_time'] is True
    assert params('--pmu-frames', 'on')[1][0]['pmu_frames'] == 'on'
    args, (sim, ctrl, _) = params('--measurement', 'pmu')
    assert sim['pmu_frames'] == 'on'
    assert _pmu_params(args, tmp_path, {}, {}, 'tcsc_coordinated_controller')[0]['pmu_frames'] == 'on'
    args, _ = params('--measurement', 'pmu', '--pmu-frames', 'off')
    with pytest.raises(ScenarioRunError, match='pmu-frames off'):
        _pmu_params(args, tmp_path, {}, {}, 'tcsc_coordinated_controller')


def _plan(tmp_path, *argv):
    from tcsc_control.scenario_runner import build_parser, plan_nodes

    args = build_parser().parse_args(['--out', str(tmp_path), *argv])
    return args, plan_nodes(args, tmp_path)


def test_dynamics_full_reaches_the_nodes_as_the_standard_model_plant(tmp_path):
    """``--dynamics full`` on kundur_two_area (issue 22): the simulator and the controller load the
    standard-model case (``tcsc_sim.case.with_dynamics``); ``classical`` the classical reduction;
    no option the case as named. (No processes: the parameters the runner hands the nodes.)"""
    from tcsc_sim.case import load_case
    from tcsc_sim.events import Scenario
    from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase
    from tcsc_sim.plants.standard_multimachine import (StandardMultimachineCase,
                                                       StandardMultimachineSimulator)

    args, plan = _plan(tmp_path, '--case', 'kundur_two_area', '--dynamics', 'full')
    case = plan['simulator'].params['case']
    assert plan['controller'].params['case'] == case and Path(case).parent == tmp_path
    c = load_case(case)
    assert isinstance(c, StandardMultimachineCase) and c.name == 'kundur_two_area'
    assert isinstance(c.make_simulator(Scenario(duration_s=0.1)), StandardMultimachineSimulator)
    assert args.case == 'kundur_two_area'                      # the summary names the case asked for
    _, plan = _plan(tmp_path, '--case', 'kundur_two_area', '--dynamics', 'classical')
    assert type(load_case(plan['simulator'].params['case'])) is ClassicalMultimachineCase
    _, plan = _plan(tmp_path, '--case', 'kundur_two_area')
    assert plan['simulator'].params['case'] == 'kundur_two_area'


def test_bad_dynamics_and_transport_options_exit_2(tmp_path, capsys):
    from tcsc_control.scenario_runner import main

    out = ['--out', str(tmp_path / 'x')]
    assert main(['--case', 'four_machine', '--dynamics', 'full', *out]) == 2
    err = capsys.readouterr().err
    assert '--dynamics full --case four_machine' in err and 'no psse: data' in err and 'PSS/E-backed' in err
    assert not list((tmp_path / 'x').glob('*.yaml'))          # refused before any node file
    with pytest.raises(SystemExit) as exc:
        main(['--case', 'kundur_two_area', '--dynamics', 'fast', *out])
    assert exc.value.code == 2 and "invalid choice: 'fast'" in capsys.readouterr().err
    assert main(['--transport', 'c37118', *out]) == 2
    assert 'needs --measurement pmu' in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(['--transport', 'udp', '--measurement', 'pmu', *out])
    assert exc.value.code == 2
    assert main(['--transport', 'c37118', '--measurement', 'pmu', '--c37118-port', '70000', *out]) == 2
    assert '--c37118-port' in capsys.readouterr().err


def test_dynamics_full_runs_the_standard_plant_over_ros(tmp_path):
    """One short run (1 s of the Kundur bus-8 fault): the trajectory over ROS is the in-process
    loop on the standard-model plant, not on the classical one."""
    from tcsc_control.registry import make_controller
    from tcsc_sim.case import load_case, with_dynamics
    from tcsc_sim.events import Fault, Scenario
    from tcsc_sim.simulator import run_closed_loop

    out = tmp_path / 'run'
    domain = str(int(os.environ['ROS_DOMAIN_ID']) % 100 + 1)
    proc = subprocess.run([sys.executable, '-m', 'tcsc_control.scenario_runner', '--case', 'kundur_two_area',
                           '--dynamics', 'full', '--fault-bus', '8', '--fault-cycles', '6', '--trip-line', '8-9:2',
                           '--duration', '1', '--no-record', '--out', str(out), '--json', '--domain-id', domain],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    assert s['dynamics'] == 'full' and s['case'] == 'kundur_two_area' and s['missed'] == 0
    got = np.asarray([r['rel_angles_rad'] for r in json.loads((out / 'trajectory.json').read_text())['samples']])
    scen = Scenario(events=(Fault(bus=8, t_s=0.0, duration_s=0.1, trip_line=(8, 9, '2')),), duration_s=1.0)
    refs = {}
    for dyn in ('full', 'classical'):
        sim = load_case(with_dynamics('kundur_two_area', dyn, str(tmp_path))).make_simulator(scen)
        refs[dyn] = np.asarray(run_closed_loop(sim, make_controller('coordinated', sim), duration_s=1.0).rel_angles_rad)
    assert got.shape == refs['full'].shape
    np.testing.assert_allclose(got, refs['full'], rtol=0.0, atol=1e-9)
    assert np.abs(got - refs['classical']).max() > 1e-3


@pytest.mark.parametrize('extra,needle', [
    (['--params-file', 'no_such_parameter_set'], 'neither a file nor a shipped parameter set'),
    (['--auth-key-file', '/nonexistent/psk'], 'psk'),
    (['--measurement', 'pmu', '--pmu-frames', 'off'], 'pmu-frames off'),
])
def test_option_refusals_are_usage_errors(tmp_path, capsys, extra, needle):
    """Options that do not fit: exit code 2 with one line naming the problem, no process started."""
    from tcsc_control.scenario_runner import main

    assert main(['--out', str(tmp_path / 'x'), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith('tcsc_scenario: error:') and needle in err, err
    assert not (tmp_path / 'x' / 'simulator.log').exists()
