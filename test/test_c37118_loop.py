"""The loop over C37.118.2 (issue 19): simulator -> tcsc_pmu_server -> TCP (127.0.0.1) ->
tcsc_pdc_client -> tcsc_state_estimator -> coordinated controller -> simulator, lockstep, the
gen-3 3-cycle contingency, in one process (real rclpy pub/sub, real sockets).

The verdict asserted is the one that holds in every member of the round-off ensemble of the
in-ROS PMU loop (docs/pmu.md: coordinated, exact PMUs at 60 fps, gen3_3c stable in all five
members; class-M errors of 1 % TVE too).  The C37.118.2 hop adds IEEE single-precision rounding of
the phasors (relative 6e-8), far inside that: the run must stay stable, track the in-process loop
on estimates closely, and lose no frame on the way.
"""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.parameter import Parameter

pytestmark = [pytest.mark.ros, pytest.mark.claims, pytest.mark.slow]

SCENARIO = {'case': 'four_machine', 'fault_bus': 3, 'fault_cycles': 3.0, 'duration_s': 10.0}
REMAP = ['--ros-args', '-r', 'grid/rotor_angles:=est/grid/rotor_angles',
         '-r', 'grid/rotor_speeds:=est/grid/rotor_speeds']
SIM_FRAMES = 'sim/grid/pmu_frames'


def _params(d: dict) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in d.items()]


def test_c37118_loop_keeps_gen3_3c_stable_like_the_in_ros_pmu_loop(ros_context, executor, spin, tmp_path):
    from tcsc_control.estimation.loop import run_estimated_loop
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_control.nodes.estimator_node import DEFAULT_PUBLISHERS, StateEstimatorNode
    from tcsc_control.nodes.pdc_client_node import PdcClientNode
    from tcsc_control.nodes.pmu_server_node import PmuServerNode
    from tcsc_control.registry import make_controller
    from tcsc_sim.events import Scenario
    from tcsc_sim.nodes.simulator_node import SimulatorNode
    from tcsc_sim.simulator import make_simulator

    server = PmuServerNode(context=ros_context, parameter_overrides=_params(dict(
        SCENARIO, port=0, frames_topic=SIM_FRAMES)))
    client = PdcClientNode(context=ros_context, parameter_overrides=_params(dict(
        SCENARIO, port=server.address[1], backoff_initial_s=0.05)))
    est = StateEstimatorNode(context=ros_context, parameter_overrides=_params(dict(
        SCENARIO, allowed_publishers=list(DEFAULT_PUBLISHERS) + ['tcsc_pdc_client'])))
    ctrl = CoordinatedControllerNode(context=ros_context, cli_args=REMAP,
                                     parameter_overrides=_params(dict(SCENARIO, policy='coordinated')))
    nodes = [server, client, est, ctrl]
    for n in nodes:
        executor.add_node(n)
    try:
        # the TCP session first (CFG-2 accepted, data on), then the simulator starts the run
        assert spin(executor, lambda: server.server.streaming_clients() == 1, 10.0), client.counters()
        sim = SimulatorNode(context=ros_context, cli_args=['--ros-args', '-r', f'grid/pmu_frames:={SIM_FRAMES}'],
                            parameter_overrides=_params(dict(
                                SCENARIO, mode='lockstep', trajectory_out=str(tmp_path / 'traj.json'),
                                relay_nodes=['tcsc_state_estimator', 'tcsc_pmu_server'])))
        nodes.append(sim)
        executor.add_node(sim)
        assert spin(executor, lambda: sim.done, timeout=240.0), 'the C37.118 loop did not finish'
        last = sim.session.sample.k
        spin(executor, lambda: est.session.last_k == last, timeout=5.0)
    finally:
        for n in nodes:
            executor.remove_node(n)
    hist = sim.session.history
    scen = Scenario.from_options(fault_bus=3, fault_cycles=3.0, duration_s=SCENARIO['duration_s'])
    ref, _ = run_estimated_loop(make_simulator('four_machine', scen),
                                make_controller('coordinated', make_simulator('four_machine', scen)),
                                measurement='pmu', rate_fps=60.0)
    # the verdict: stable, as the in-ROS PMU loop (and the in-process loop on estimates here)
    assert sim.session.lost_synchronism_at_s is None
    assert ref.stable and ref.lost_synchronism_at_s is None
    # nothing lost on the way: every sample's frames crossed TCP and became an estimate
    assert len(hist) == ref.samples == 601
    sc, cc, ec = server.counters(), client.counters(), est.counters()
    assert sc['served'] == 601 and sc['frames_sent'] == 601 and sc['dropped'] == 0 and sc['malformed'] == 0
    assert cc['published'] == 601 and cc['off_grid'] == 0 and cc['client_malformed'] == 0
    assert ec['published'] == 601 and ec['rejected'] == 0 and ec['no_estimate'] == 0 and ec['intrusions'] == 0
    assert sim.missed == 0 and ctrl.fallbacks == 0
    # and the trajectory is the in-process one up to the single-precision rounding of the hop
    ros = np.array([h['rel_angles_rad'] for h in hist])
    gap = float(np.max(np.abs(ros - ref.rel_angles_rad)))
    print(f'C37.118 loop vs in-process loop on estimates: max |d delta| = {gap:.3g} rad; '
          f'estimation error max {ec["est_error_max_deg"]:.3g} deg; server latency p99 '
          f'{sc["latency_p99_ms"]:.3f} ms')
    assert 0 < gap < 1e-5                        # measured 9e-8 rad
    assert ec['est_error_max_deg'] < 1e-4        # measured 7e-6 deg (exact PMUs: 3e-14)
    for n in nodes:
        n.destroy_node()
