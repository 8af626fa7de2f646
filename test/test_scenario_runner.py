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
    from tcsc_sim import metrics
    from tcsc_sim.scenario_options import scenario_from_options
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    out = tmp_path / 'run'
    domain = str(150 + os.getpid() % 80)  # a domain of its own: no other test's traffic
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

    scen = scenario_from_options(fault_bus=3, fault_cycles=3, duration_s=10)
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
