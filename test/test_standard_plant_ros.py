"""The standard-model plant over ROS (issue 22 item 3): ``tcsc_scenario`` with a case YAML that
says ``dynamics: full`` runs the simulator node on GENROU and the coordinated controller node on
it, sample for sample the in-process loop."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_tcsc_scenario_runs_the_full_dynamics_case(tmp_path):
    from tcsc_control.registry import make_controller
    from tcsc_sim.case import load_case
    from tcsc_sim.events import Fault, Scenario
    from tcsc_sim.plants.standard_multimachine import StandardMultimachineSimulator
    from tcsc_sim.simulator import run_closed_loop

    case_yaml = tmp_path / 'kundur_full.yaml'
    case_yaml.write_text(yaml.safe_dump({'base_case': 'kundur_two_area', 'name': 'kundur_two_area',
                                         'dynamics': 'full'}))
    out = tmp_path / 'run'
    domain = str(int(os.environ['ROS_DOMAIN_ID']) % 100 + 7)   # the suite's own +7
    proc = subprocess.run([sys.executable, '-m', 'tcsc_control.scenario_runner',
                           '--case', str(case_yaml), '--fault-bus', '8', '--fault-cycles', '6',
                           '--trip-line', '8-9:2', '--controller', 'coordinated',
                           '--duration', '5', '--out', str(out), '--json', '--no-record',
                           '--domain-id', domain],
                          check=False, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary['stable'] is True
    assert summary['missed'] == 0 and summary['rejected'] == 0

    scen = Scenario(events=(Fault(bus=8, t_s=0.0, duration_s=0.1, trip_line=(8, 9, '2')),),
                    duration_s=5.0)
    sim = load_case(str(case_yaml)).make_simulator(scen)
    assert isinstance(sim, StandardMultimachineSimulator)
    ref = run_closed_loop(sim, make_controller('coordinated', sim), duration_s=5.0)
    ros = json.loads((out / 'trajectory.json').read_text())
    got = np.asarray([s['rel_angles_rad'] for s in ros['samples']])
    assert got.shape == np.asarray(ref.rel_angles_rad).shape
    np.testing.assert_allclose(got, ref.rel_angles_rad, rtol=0.0, atol=1e-9)
    # ... and it is not the classical plant of the same case (about 1 deg apart at the end)
    classical = load_case('kundur_two_area').make_simulator(scen)
    cref = run_closed_loop(classical, make_controller('coordinated', classical), duration_s=5.0)
    assert np.abs(got[-1] - np.asarray(cref.rel_angles_rad)[-1]).max() > np.radians(0.5)
