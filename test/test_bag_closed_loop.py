"""A bag recorded during a lockstep closed-loop run over ROS analyses to the same metrics as the
in-process run of the same scenario."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

from tcsc_sim.routines import metrics

pytestmark = pytest.mark.ros

SCENARIO = {'case': 'four_machine', 'fault_bus': 3, 'fault_cycles': 3.0, 'duration_s': 1.5}


@pytest.fixture(autouse=True)
def private_domain(monkeypatch):
    """Exact message counts: keep other suites running at the same time off this domain."""
    # next to the suite's own domain (TCSC_WAC_TEST_DOMAIN_ID): private, and <= 101
    domain = int(os.environ['ROS_DOMAIN_ID']) % 100 + 4
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))


def _in_process(policy: str):
    from tcsc_control.registry import make_controller
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    scen = Scenario.from_options(fault_bus=SCENARIO['fault_bus'],
                                 fault_cycles=SCENARIO['fault_cycles'],
                                 duration_s=SCENARIO['duration_s'])
    sim = make_simulator(SCENARIO['case'], scen)
    ctrl = make_controller(policy, make_simulator(SCENARIO['case'], scen)) if policy != 'none' \
        else None
    return run_closed_loop(sim, ctrl), sim


@pytest.mark.parametrize('policy', ['coordinated'])
def test_recorded_closed_loop_matches_in_process_metrics(ros_context, executor, spin, tmp_path,
                                                         policy):
    from rclpy.parameter import Parameter

    from tcsc_control.bag.analyze import analyze_bags
    from tcsc_control.bag.reader import read_run
    from tcsc_control.bag.recorder_node import RecorderNode
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    def params(d):
        return [Parameter(k, value=v) for k, v in d.items()]

    bag = tmp_path / 'closed_loop'
    rec = RecorderNode(context=ros_context, parameter_overrides=params(
        {'output': str(bag), 'use_sim_time': True}))
    executor.add_node(rec)
    ctrl = CoordinatedControllerNode(context=ros_context, parameter_overrides=params(
        dict(SCENARIO, policy=policy, use_sim_time=True)))
    executor.add_node(ctrl)
    sim = SimulatorNode(context=ros_context, parameter_overrides=params(
        dict(SCENARIO, mode='lockstep')))
    executor.add_node(sim)
    assert spin(executor, lambda: sim.done, 90.0), 'lockstep run did not finish'
    ref, plant = _in_process(policy)
    n = ref.samples
    assert spin(executor, lambda: rec.stats()['topics'].get('/tcsc/susceptance_cmd', 0) >= n - 1
                and rec.stats()['topics'].get('/grid/rotor_angles', 0) >= n, 10.0), rec.stats()
    spin(executor, lambda: False, 0.3)
    stats = rec.close()
    for node in (sim, ctrl, rec):
        executor.remove_node(node)
        node.destroy_node()
    assert stats['messages_dropped'] == 0 and stats['error'] is None

    run = read_run(bag)
    ang = run.series['grid/rotor_angles']
    np.testing.assert_array_equal(ang.sample, np.arange(n))          # every sample, in order
    assert np.max(np.abs(ang.values - ref.rel_angles_rad)) < 1e-9

    (m,) = analyze_bags([str(bag)], u_limits=(float(np.min(plant.u_min)),
                                              float(np.max(plant.u_max))))['runs']
    h = float(ref.t_s[1] - ref.t_s[0])
    assert m['stable'] == ref.stable
    ref_peak = metrics.peak_deviation(ref.t_s, ref.rel_angles_rad, ref.rel_angles_rad[0])
    assert np.max(np.abs(np.radians(m['peak_deg']) - ref_peak)) < 1e-6
    assert np.radians(m['rel_angle_deg']['max']) == pytest.approx(
        ref.rel_angles_rad.max(axis=0), abs=1e-6)
    ref_settle = (metrics.settling_time(ref.t_s, ref.rel_angles_rad, ref.rel_angles_rad[-1],
                                        math.radians(1.0)) if ref.stable else None)
    assert m['settling_s'] == (pytest.approx(ref_settle, abs=1e-9) if ref_settle is not None
                               else None)
    # u_pu[k] of the in-process trajectory is the command held over [t_k, t_k+1]
    assert m['control_energy'] == pytest.approx(metrics.control_energy(ref.u_pu[:-1], h),
                                                rel=1e-9, abs=1e-12)
    assert m['time_at_limit_s'] == pytest.approx(
        metrics.time_at_limit(ref.u_pu[:-1], plant.u_min, plant.u_max, h), abs=1e-9)
    assert m['missing_samples']['grid/rotor_angles'] == 0
    assert m['messages']['/grid/rotor_angles'] == n
