"""The main job across processes (simulator, controller, recorder) matches the in-process loop."""
from __future__ import annotations

import json
import os
import subprocess
import sys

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
