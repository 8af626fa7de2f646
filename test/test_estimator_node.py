"""The state estimator node (issue 18): the PMU loop over ROS equals the in-process loop on
estimates; bad PMU frames are counted, never fatal."""
from __future__ import annotations


import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

import msg_defs
from tcsc_ros.qos import MEASUREMENT_QOS

pytestmark = pytest.mark.ros

SCENARIO = {'case': 'four_machine', 'fault_bus': 3, 'fault_cycles': 3.0, 'duration_s': 1.5}
REMAP = ['--ros-args', '-r', 'grid/rotor_angles:=est/grid/rotor_angles',
         '-r', 'grid/rotor_speeds:=est/grid/rotor_speeds']


def _params(d: dict) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in d.items()]


def _in_process(duration_s: float, **options):
    from tcsc_control.estimation.loop import run_estimated_loop
    from tcsc_control.registry import make_controller
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator

    scen = Scenario.from_options(fault_bus=SCENARIO['fault_bus'], fault_cycles=SCENARIO['fault_cycles'],
                                 duration_s=duration_s)
    sim = make_simulator(SCENARIO['case'], scen)
    ctrl = make_controller('coordinated', make_simulator(SCENARIO['case'], scen))
    return run_estimated_loop(sim, ctrl, measurement='pmu', **options)


def _pmu_loop(ros_context, executor, spin, tmp_path, pmu: dict, timeout: float = 120.0):
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_control.nodes.estimator_node import StateEstimatorNode
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    sim = SimulatorNode(context=ros_context, parameter_overrides=_params(dict(
        SCENARIO, mode='lockstep', trajectory_out=str(tmp_path / 'traj.json'),
        relay_nodes=['tcsc_state_estimator'], **pmu)))
    est = StateEstimatorNode(context=ros_context, parameter_overrides=_params(dict(SCENARIO, **pmu)))
    ctrl = CoordinatedControllerNode(context=ros_context, cli_args=REMAP,
                                     parameter_overrides=_params(dict(SCENARIO, policy='coordinated')))
    nodes = (sim, est, ctrl)
    for n in nodes:
        executor.add_node(n)
    try:
        assert spin(executor, lambda: sim.done, timeout=timeout), 'PMU loop did not finish'
        last = sim.session.sample.k  # the last sample needs no command: let its estimate arrive
        spin(executor, lambda: est.session.last_k == last and last in est.session.errors_rad, timeout=5.0)
    finally:
        for n in nodes:
            executor.remove_node(n)
    return nodes


def test_pmu_loop_over_ros_equals_in_process_loop_on_estimates(ros_context, executor, spin, tmp_path):
    sim, est, ctrl = _pmu_loop(ros_context, executor, spin, tmp_path, {})
    ref, fb = _in_process(SCENARIO['duration_s'], rate_fps=60.0)
    hist = sim.session.history
    assert len(hist) == ref.samples
    ros_angles = np.array([h['rel_angles_rad'] for h in hist])
    ros_u = np.array([h['u_pu'] for h in hist])
    assert np.max(np.abs(ros_angles - ref.rel_angles_rad)) < 1e-9
    assert np.max(np.abs(ros_u[1:] - ref.u_pu[:-1])) < 1e-9
    assert np.abs(ros_u).max() > 0.01          # the controller did act
    c = est.counters()
    assert sim.missed == 0 and sim.rejected == 0 and ctrl.fallbacks == 0 and ctrl.rejected == 0
    assert c['rejected'] == 0 and c['no_estimate'] == 0 and c['est_invalid'] == 0
    assert c['published'] == len(hist)
    assert c['est_error_samples'] == len(hist) and c['est_error_max_deg'] < 1e-9
    assert ctrl.guard.watch.counters()['intrusions'] == 0
    for n in (sim, est, ctrl):
        n.destroy_node()


def test_pmu_loop_at_30_fps_publishes_every_sample(ros_context, executor, spin, tmp_path):
    sim, est, ctrl = _pmu_loop(ros_context, executor, spin, tmp_path, {'pmu_rate_fps': 30.0})
    ref, fb = _in_process(SCENARIO['duration_s'], rate_fps=30.0)
    hist = sim.session.history
    c = est.counters()
    assert sim.missed == 0 and ctrl.fallbacks == 0 and c['missed_instants'] == 0
    assert c['published'] == len(hist) == ref.samples
    # between frames the estimate is carried forward: the same loop as in-process (the tick order
    # over ROS cannot change it), so the trajectories agree to round-off
    ros_angles = np.array([h['rel_angles_rad'] for h in hist])
    assert np.max(np.abs(ros_angles - ref.rel_angles_rad)) < 1e-9
    # the error the node reports is the in-process loop's (carried-forward angles between frames)
    ref_err = fb.error_summary()
    assert c['est_error_max_deg'] > 0.01
    assert abs(c['est_error_max_deg'] - ref_err['max_deg']) < 1e-6
    assert c['est_error_samples'] == len(hist)
    # the in-process loop sees samples 0..n-1 (the last one gets no command)
    node_err = np.degrees(np.array([est.session.errors_rad[k] for k in range(len(hist) - 1)]))
    assert np.max(np.abs(node_err - np.degrees(np.array(fb.errors_rad)))) < 1e-7
    for n in (sim, est, ctrl):
        n.destroy_node()


def _frames_msg(k: int, t_s: float | None = None, stat: int = 0, angle: float = 0.1):
    from tcsc_sim.events import Scenario
    from tcsc_sim.measurement.stream import PmuStream, frame_fields
    from tcsc_sim.simulator import make_simulator

    sim = make_simulator('four_machine', Scenario.from_options(duration_s=1.0))
    s = sim.reset()
    frames = PmuStream(sim).frames(s)
    blocks = [frame_fields(f) for f in frames]
    blocks = [(b, head[:4] + [float(stat)], cur) for b, head, cur in blocks]
    return msg_defs.encode_pmu_frames(k / 60.0 if t_s is None else t_s, k, blocks)


def test_estimator_rejects_and_counts_malformed_pmu_frames(ros_context, executor, spin):
    import rclpy
    from tcsc_control.nodes.estimator_node import StateEstimatorNode

    est = StateEstimatorNode(context=ros_context, parameter_overrides=_params(dict(SCENARIO, allowed_publishers=['*'])))
    tester = rclpy.create_node('pmu_injector', context=ros_context)
    executor.add_node(est)
    executor.add_node(tester)
    got: list = []
    tester.create_subscription(Float64MultiArray, 'est/grid/rotor_angles', got.append, MEASUREMENT_QOS)
    pub = tester.create_publisher(Float64MultiArray, msg_defs.PMU_FRAMES.name, MEASUREMENT_QOS)
    assert spin(executor, lambda: pub.get_subscription_count() > 0 and est.pub_angles.get_subscription_count() > 0, 5.0)
    good = _frames_msg(0)
    nan = _frames_msg(1)
    nan.data = list(nan.data)
    nan.data[3] = float('nan')
    short = _frames_msg(1)
    short.data = list(short.data)[:-1]
    label = _frames_msg(1)
    label.layout.dim[0].label = label.layout.dim[0].label.replace('pmu3_gen3', 'pmu3_gen9x')
    for m in (nan, short, label):
        pub.publish(m)
    assert spin(executor, lambda: est.session.counters['rejected'] >= 3, 5.0)
    assert not got
    pub.publish(good)
    assert spin(executor, lambda: len(got) == 1, 5.0)
    assert msg_defs.decode(msg_defs.ROTOR_ANGLES, got[0]).sample == 0
    pub.publish(_frames_msg(0))          # the same sample again: a duplicate, its estimate repeated
    assert spin(executor, lambda: len(got) == 2, 5.0)
    pub.publish(_frames_msg(2, stat=msg_defs.PMU_STAT_INVALID))   # every PMU flagged invalid
    assert spin(executor, lambda: est.session.estimator.counters['invalid'] >= 5, 5.0)
    spin(executor, lambda: len(got) == 3, 1.0)
    c = est.counters()
    assert c['rejected'] == 3 and c['duplicates'] == 1 and c['est_invalid'] == 5
    # the invalid instant is predicted from the last estimate (degraded), still published
    assert c['est_degraded'] is True and len(got) == 3
    pub.publish(_frames_msg(1))          # older than the last estimate: out of order
    assert spin(executor, lambda: est.session.counters['out_of_order'] == 1, 5.0)
    assert len(got) == 3
    est.destroy_node()
    tester.destroy_node()


def test_authenticated_estimator_rejects_untagged_frames_and_tags_its_estimates(ros_context, executor, spin,
                                                                               tmp_path):
    import rclpy
    from msg_defs.auth import Tagger, Verifier, load_key_file, write_key_file
    from tcsc_control.nodes.estimator_node import StateEstimatorNode

    key_file = str(write_key_file(tmp_path / 'key'))
    key = load_key_file(key_file)
    est = StateEstimatorNode(context=ros_context, parameter_overrides=_params(dict(
        SCENARIO, auth_key_file=key_file, auth_nonce=77, allowed_publishers=['*'])))
    tester = rclpy.create_node('pmu_injector', context=ros_context)
    executor.add_node(est)
    executor.add_node(tester)
    got: list = []
    tester.create_subscription(Float64MultiArray, 'est/grid/rotor_angles', got.append, MEASUREMENT_QOS)
    pub = tester.create_publisher(Float64MultiArray, msg_defs.PMU_FRAMES.name, MEASUREMENT_QOS)
    assert spin(executor, lambda: pub.get_subscription_count() > 0 and est.pub_angles.get_subscription_count() > 0, 5.0)
    pub.publish(_frames_msg(0))                                            # untagged
    pub.publish(Tagger(key, 78).tag(msg_defs.PMU_FRAMES, _frames_msg(0)))  # another run's nonce
    assert spin(executor, lambda: est.auth_rejected >= 2, 5.0)
    assert not got and est.session.counters['rejected'] == 2
    pub.publish(Tagger(key, 77).tag(msg_defs.PMU_FRAMES, _frames_msg(0)))
    assert spin(executor, lambda: len(got) == 1, 5.0)
    arr = Verifier(key, 77).verify(msg_defs.ROTOR_ANGLES, got[0], expected_ids=(2, 3, 4))
    assert arr.sample == 0 and arr.auth is not None
    est.destroy_node()
    tester.destroy_node()
