"""tcsc_channel over ROS: lockstep through the relay equals the offline impaired loop sample by sample;
realtime delay is measured; malformed input is counted and never forwarded."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

import msg_defs
from tcsc_ros.qos import COMMAND_QOS, MEASUREMENT_QOS
from tcsc_ros.runtime import NodeConfigError

pytestmark = pytest.mark.ros

SCENARIO = {'case': 'four_machine', 'fault_bus': 4, 'fault_cycles': 10.0, 'duration_s': 1.5}
LINK = {'meas_delay_samples': 2, 'meas_loss': 0.1, 'cmd_delay_samples': 1, 'cmd_loss': 0.05,
        'noise_angle_rad': 1e-3, 'noise_speed_pu': 1e-5, 'seed': 11}


# Other test runs on this machine share the DDS domain: a namespace per test run keeps their
# grid/* traffic out of these checks.
NS = f'/chtest{os.getpid()}'


def _params(d: dict) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in d.items()]


def _offline(policy: str):
    from tcsc_control.channel import ImpairmentConfig
    from tcsc_control.channel.loop import MeasurementNoise, run_impaired_loop
    from tcsc_control.registry import make_controller
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator

    scen = Scenario.from_options(fault_bus=SCENARIO['fault_bus'], fault_cycles=SCENARIO['fault_cycles'],
                                 duration_s=SCENARIO['duration_s'])
    return run_impaired_loop(
        make_simulator('four_machine', scen), make_controller(policy, make_simulator('four_machine', scen)),
        measurement=ImpairmentConfig(delay_samples=2, loss=0.1), command=ImpairmentConfig(delay_samples=1, loss=0.05),
        noise=MeasurementNoise(angle_rad=1e-3, speed_pu=1e-5), seed=11)


@pytest.mark.parametrize('policy', ['lqr'])
def test_lockstep_relay_equals_offline_impaired_loop(ros_context, executor, spin, policy, tmp_path):
    from tcsc_control.channel.channel_node import ChannelNode
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    # trajectory_out: the node keeps its per-sample history only when it will write it
    sim = SimulatorNode(context=ros_context, namespace=NS, parameter_overrides=_params(dict(
        SCENARIO, mode='lockstep', trajectory_out=str(tmp_path / 'trajectory.json'))))
    relay = ChannelNode(context=ros_context, namespace=NS, parameter_overrides=_params(LINK))
    ctrl = CoordinatedControllerNode(context=ros_context, namespace=NS + '/remote',
                                     parameter_overrides=_params(dict(SCENARIO, policy=policy)))
    for n in (sim, relay, ctrl):
        executor.add_node(n)
    try:
        assert spin(executor, lambda: sim.done, timeout=90.0), 'lockstep run through the relay did not finish'
    finally:
        for n in (sim, relay, ctrl):
            executor.remove_node(n)
    ref = _offline(policy)
    hist = sim.session.history
    assert len(hist) == ref.samples
    ros_angles = np.array([h['rel_angles_rad'] for h in hist])
    ros_u = np.array([h['u_pu'] for h in hist])
    assert np.max(np.abs(ros_angles - ref.rel_angles_rad)) < 1e-9
    assert np.max(np.abs(ros_u[1:] - ref.u_pu[:-1])) < 1e-9
    assert sim.missed == 0 and sim.rejected == 0 and relay.controller_timeouts == 0
    assert relay.held == ref.held > 0
    st = relay.meas_link.stats()
    assert st == ref.measurement_stats
    assert st['latency_samples_mean'] == pytest.approx(2.0) and st['dropped'] > 0
    assert ctrl.fallbacks == 0
    for n in (sim, relay, ctrl):
        n.destroy_node()


def test_realtime_delay_is_imposed_and_malformed_input_counted(ros_context, executor, spin):
    import rclpy
    from tcsc_control.channel.channel_node import ChannelNode

    relay = ChannelNode(context=ros_context, namespace=NS, parameter_overrides=_params(
        {'mode': 'realtime', 'meas_delay_ms': 80.0, 'cmd_delay_ms': 30.0}))
    peer = rclpy.create_node('peer', context=ros_context, namespace=NS)
    executor.add_node(relay)
    executor.add_node(peer)
    got: list[tuple[float, int]] = []
    cmds: list[tuple[float, int]] = []
    peer.create_subscription(Float64MultiArray, 'remote/grid/rotor_angles',
                             lambda m: got.append((time.monotonic(), msg_defs.decode(msg_defs.ROTOR_ANGLES, m).sample)),
                             MEASUREMENT_QOS)
    peer.create_subscription(Float64MultiArray, 'tcsc/susceptance_cmd',
                             lambda m: cmds.append((time.monotonic(), msg_defs.decode(msg_defs.SUSCEPTANCE_CMD, m).sample)),
                             COMMAND_QOS)
    pub = peer.create_publisher(Float64MultiArray, 'grid/rotor_angles', MEASUREMENT_QOS)
    pub_cmd = peer.create_publisher(Float64MultiArray, 'remote/tcsc/susceptance_cmd', COMMAND_QOS)
    assert spin(executor, lambda: pub.get_subscription_count() and pub_cmd.get_subscription_count()
                and relay.pub_meas['grid/rotor_angles'].get_subscription_count()
                and relay.pub_cmd.get_subscription_count(), 5.0)
    bad = msg_defs.encode(msg_defs.ROTOR_ANGLES, 0.0, 0, [0.1, 0.2, 0.3], (2, 3, 4))
    bad.data = [0.0, 0.0, float('inf'), 0.2, 0.3]
    pub.publish(bad)
    assert spin(executor, lambda: relay.rejected == 1, 5.0)
    sent: dict[int, float] = {}
    sent_cmd: dict[int, float] = {}
    for k in range(10):
        sent[k] = time.monotonic()
        pub.publish(msg_defs.encode(msg_defs.ROTOR_ANGLES, k / 60, k, [0.1, 0.2, 0.3], (2, 3, 4)))
        sent_cmd[k] = time.monotonic()
        pub_cmd.publish(msg_defs.encode(msg_defs.SUSCEPTANCE_CMD, k / 60, k, [0.1]))
        spin(executor, lambda: False, 0.02)
    assert spin(executor, lambda: len(got) == 10 and len(cmds) == 10, 5.0)
    lat = np.array([t - sent[k] for t, k in got]) * 1e3
    lat_cmd = np.array([t - sent_cmd[k] for t, k in cmds]) * 1e3
    assert [k for _, k in got] == list(range(10))
    # the imposed delay is a lower bound; the upper slack covers DDS, the 1 ms poll and a loaded box
    assert lat.min() >= 80.0 and np.median(lat) < 80.0 + 40.0, lat
    assert lat_cmd.min() >= 30.0 and np.median(lat_cmd) < 30.0 + 40.0, lat_cmd
    assert relay.rejected == 1 and relay.forwarded == 10
    c = relay.counters()
    assert c['grid/rotor_angles.latency_ms_min'] >= 80.0
    relay.destroy_node()
    peer.destroy_node()


def test_invalid_link_parameters_refused(ros_context):
    from tcsc_control.channel.channel_node import ChannelNode

    with pytest.raises(NodeConfigError, match='loss'):
        ChannelNode(context=ros_context, parameter_overrides=_params({'meas_loss': 2.0}))
    with pytest.raises(NodeConfigError, match='mode'):
        ChannelNode(context=ros_context, parameter_overrides=_params({'mode': 'fast'}))
    with pytest.raises(NodeConfigError, match='h_s'):
        ChannelNode(context=ros_context, parameter_overrides=_params({'h_s': 0.0}))


def test_delay_study_ros_variant_equals_offline():
    from tcsc_control.study.delay import ros_check

    (row,) = ros_check(['lqr'], ['gen2_20cyc'], delays=[1], loss=0.1, seed=3, duration_s=1.0)
    assert row['finished'] and row['missed'] == 0 and row['controller_timeouts'] == 0
    assert row['max_angle_difference_rad'] < 1e-9


def test_link_statistics_on_diagnostics(ros_context, executor, spin):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from tcsc_control.channel.channel_node import ChannelNode
    from tcsc_ros.qos import DIAGNOSTICS_QOS

    relay = ChannelNode(context=ros_context, namespace=NS, parameter_overrides=_params({'meas_loss': 0.25}))
    peer = rclpy.create_node('diag_listener', context=ros_context, namespace=NS)
    mine: list = []
    peer.create_subscription(DiagnosticArray, '/diagnostics', lambda m: mine.extend(
        s for s in m.status if s.hardware_id == relay.get_fully_qualified_name()), DIAGNOSTICS_QOS)
    executor.add_node(relay)
    executor.add_node(peer)
    assert spin(executor, lambda: bool(mine), 5.0)
    values = {kv.key: kv.value for kv in mine[-1].values}
    for key in ('rejected', 'held', 'controller_timeouts', 'measurement.loss_fraction',
                'measurement.expected_loss_fraction', 'measurement.latency_ms_mean', 'command.dropped'):
        assert key in values, key
    assert float(values['measurement.expected_loss_fraction']) == pytest.approx(0.25)
    relay.destroy_node()
    peer.destroy_node()


def test_realtime_jitter_and_loss_statistics_over_dds(ros_context, executor, spin):
    import rclpy
    from tcsc_control.channel.channel_node import ChannelNode

    relay = ChannelNode(context=ros_context, namespace=NS, parameter_overrides=_params(
        {'mode': 'realtime', 'meas_delay_ms': 20.0, 'meas_jitter_ms': 30.0, 'meas_loss': 0.3, 'seed': 4}))
    peer = rclpy.create_node('jitter_peer', context=ros_context, namespace=NS)
    executor.add_node(relay)
    executor.add_node(peer)
    got: dict[int, float] = {}
    peer.create_subscription(Float64MultiArray, 'remote/grid/rotor_speeds',
                             lambda m: got.setdefault(msg_defs.decode(msg_defs.ROTOR_SPEEDS, m).sample, time.monotonic()),
                             MEASUREMENT_QOS)
    pub = peer.create_publisher(Float64MultiArray, 'grid/rotor_speeds', MEASUREMENT_QOS)
    assert spin(executor, lambda: pub.get_subscription_count() and
                relay.pub_meas['grid/rotor_speeds'].get_subscription_count(), 5.0)
    sent: dict[int, float] = {}
    n = 200
    for k in range(n):
        sent[k] = time.monotonic()
        pub.publish(msg_defs.encode(msg_defs.ROTOR_SPEEDS, k / 60, k, [1.0, 1.0, 1.0, 1.0]))
        spin(executor, lambda: False, 0.005)
    link = relay.links['grid/rotor_speeds']
    assert spin(executor, lambda: link.submitted == n and link.pending == 0 and len(got) == link.delivered, 10.0)
    p = 0.3
    assert abs(link.dropped / n - p) < 4 * (p * (1 - p) / n) ** 0.5
    lat = np.array([got[k] - sent[k] for k in got]) * 1e3
    assert lat.min() >= 20.0 and np.median(lat) < 20.0 + 30.0 + 20.0
    # jitter reorders: some later samples overtake earlier ones on the wire
    order = sorted(got, key=got.get)
    assert order != sorted(order) and link.reordered > 0
    relay.destroy_node()
    peer.destroy_node()
