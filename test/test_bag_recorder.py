"""The tcsc_recorder node over real DDS: round trip, late topics, sim time, signals, refusals."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from msg_defs.contract import (EVENT_CODES, GRID_EVENTS, ROTOR_ANGLES, ROTOR_SPEEDS,
                               SUSCEPTANCE_CMD, TCSC_PHASORS, encode)
from tcsc_control.bag import BagExistsError
from tcsc_control.bag.reader import read_run

pytestmark = pytest.mark.ros


@pytest.fixture(autouse=True)
def private_domain(monkeypatch):
    """A domain of this test process only (set before ros_context starts rclpy): these tests
    count exact messages on /clock and the contract topics, so another suite running at the same
    time on the shared test domain must not be heard."""
    # next to the suite's own domain (TCSC_WAC_TEST_DOMAIN_ID): private, and <= 101
    domain = int(os.environ['ROS_DOMAIN_ID']) % 100 + 3
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))

N = 40
SPECS = {ROTOR_ANGLES: ([2, 3, 4], 3), ROTOR_SPEEDS: (None, 4), TCSC_PHASORS: (None, 4),
         SUSCEPTANCE_CMD: (None, 1)}


def _values(spec, k: int, width: int) -> np.ndarray:
    return np.arange(width, dtype=float) * 0.01 + k * 1e-3 + (0.5 if spec is ROTOR_SPEEDS else 0)


def _recorder(ctx, output, **params):
    from rclpy.parameter import Parameter

    from tcsc_control.bag.recorder_node import RecorderNode
    overrides = [Parameter('output', value=str(output))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return RecorderNode(context=ctx, parameter_overrides=overrides)


def _publisher_node(ctx, name='bag_test_pub'):
    from rclpy.node import Node
    return Node(name, context=ctx)


def test_round_trip_every_topic(ros_context, executor, spin, tmp_path):
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray

    from tcsc_ros.qos import CLOCK_PUB_QOS, EVENT_QOS, MEASUREMENT_QOS
    assert ros_context.get_domain_id() == int(os.environ['ROS_DOMAIN_ID'])   # private domain
    pub_node = _publisher_node(ros_context)
    pubs = {spec: pub_node.create_publisher(Float64MultiArray, spec.name, MEASUREMENT_QOS)
            for spec in SPECS}
    ev_pub = pub_node.create_publisher(Float64MultiArray, GRID_EVENTS.name, EVENT_QOS)
    clock_pub = pub_node.create_publisher(Clock, '/clock', CLOCK_PUB_QOS)
    ev_pub.publish(encode(GRID_EVENTS, 0.0, 0, [EVENT_CODES['fault_applied'], 3, 0]))  # latched
    rec = _recorder(ros_context, tmp_path / 'bag')
    executor.add_node(pub_node)
    executor.add_node(rec)
    wanted = {'/' + s.name for s in SPECS} | {'/grid/events', '/clock'}
    assert spin(executor, lambda: wanted <= set(rec.recorded_topics), 10.0), rec.recorded_topics
    assert spin(executor, lambda: all(p.get_subscription_count() for p in pubs.values())
                and clock_pub.get_subscription_count() > 0, 5.0)
    for k in range(N):
        for spec, (ids, width) in SPECS.items():
            pubs[spec].publish(encode(spec, k / 60, k, _values(spec, k, width), ids))
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = 0, int(k / 60 * 1e9)
        clock_pub.publish(msg)
        executor.spin_once(timeout_sec=0.0)
    ev_pub.publish(encode(GRID_EVENTS, N / 60, N, [EVENT_CODES['scenario_end'], 0, 0]))
    assert spin(executor, lambda: rec.stats()['messages_written'] >= 4 * N + N + 2, 10.0), rec.stats()
    stats = rec.close()
    assert stats['messages_dropped'] == 0 and stats['error'] is None
    run = read_run(tmp_path / 'bag')
    assert run.types['/grid/rotor_angles'] == 'std_msgs/msg/Float64MultiArray'
    assert run.types['/clock'] == 'rosgraph_msgs/msg/Clock'
    assert run.messages['/clock'] == N
    for spec, (ids, width) in SPECS.items():
        s = run.series[spec.name]
        assert run.messages['/' + spec.name] == N
        np.testing.assert_array_equal(s.sample, np.arange(N))          # exactly N, in order
        np.testing.assert_array_equal(s.t_s, np.arange(N) / 60)
        expected = np.array([_values(spec, k, width) for k in range(N)])
        np.testing.assert_array_equal(s.values, expected)
    assert [e.name for e in run.events] == ['fault_applied', 'scenario_end']
    assert run.series['grid/rotor_angles'].item_ids == (2, 3, 4)
    # the recorder's own diagnostics are in the bag and report what it wrote
    recs = [d for d in run.diagnostics if d.name.startswith('tcsc_recorder')]
    assert recs and all(int(d.values['messages_dropped']) == 0 for d in recs)
    assert run.custom_data['tcsc_wac.messages_written'] == str(stats['messages_written'])


def test_late_topic_and_sim_time_stamps(ros_context, executor, spin, tmp_path):
    """Known topics are subscribed before any publisher exists; other selected topics (regex) are
    discovered when they appear; stamps are the node clock, i.e. sim time from /clock."""
    from rosbags.rosbag2 import Reader
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray, String

    from tcsc_ros.qos import CLOCK_PUB_QOS, MEASUREMENT_QOS
    rec = _recorder(ros_context, tmp_path / 'late', use_sim_time=True,
                    topics=['grid/rotor_speeds', '/clock'], regex='/late/.*')
    executor.add_node(rec)
    spin(executor, lambda: False, 0.3)
    assert rec.recorded_topics == ['/clock', '/grid/rotor_speeds']   # pre-subscribed
    assert rec.topics_in_bag == []
    pub_node = _publisher_node(ros_context, 'late_pub')
    clock_pub = pub_node.create_publisher(Clock, '/clock', CLOCK_PUB_QOS)
    pub = pub_node.create_publisher(Float64MultiArray, 'grid/rotor_speeds', MEASUREMENT_QOS)
    other = pub_node.create_publisher(Float64MultiArray, 'grid/rotor_angles', MEASUREMENT_QOS)
    late = pub_node.create_publisher(String, '/late/chatter', MEASUREMENT_QOS)
    executor.add_node(pub_node)
    assert spin(executor, lambda: '/late/chatter' in rec.recorded_topics, 10.0), rec.recorded_topics
    assert spin(executor, lambda: pub.get_subscription_count() > 0
                and late.get_subscription_count() > 0 and clock_pub.get_subscription_count() > 1,
                5.0)
    sim_ns = []
    for k in range(1, 11):
        ns = 100_000_000_000 + k * 16_666_667
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
        clock_pub.publish(msg)
        # wait until the recorder's clock has this time, then publish the sample
        assert spin(executor, lambda: rec.get_clock().now().nanoseconds == ns, 5.0)
        pub.publish(encode(ROTOR_SPEEDS, ns / 1e9, k, [1.0, 1.0]))
        other.publish(encode(ROTOR_ANGLES, ns / 1e9, k, [0.1], [2]))
        late.publish(String(data=f'late {k}'))
        assert spin(executor, lambda: rec.stats()['topics'].get('/grid/rotor_speeds', 0) == k
                    and rec.stats()['topics'].get('/late/chatter', 0) == k, 5.0)
        sim_ns.append(ns)
    rec.close()
    with Reader(tmp_path / 'late') as r:
        assert set(r.topics) == {'/clock', '/grid/rotor_speeds', '/late/chatter'}   # selection
        conn = [c for c in r.connections if c.topic == '/grid/rotor_speeds']
        stamps = [t for _, t, _ in r.messages(conn)]
        (qos,) = conn[0].ext.offered_qos_profiles      # offered QoS stored at the first message
        assert qos.reliability.name == 'RELIABLE' and qos.durability.name == 'VOLATILE'
        assert r.topics['/late/chatter'].msgcount == 10
    assert stamps == sim_ns                                          # node clock = sim time


def test_existing_output_refused(ros_context, tmp_path):
    out = tmp_path / 'exists'
    out.mkdir()
    (out / 'metadata.yaml').write_text('x')
    with pytest.raises(BagExistsError, match='overwrite:=true'):
        _recorder(ros_context, out)
    rec = _recorder(ros_context, out, overwrite=True)
    rec.close()
    assert (out / 'metadata.yaml').read_text() != 'x'


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env['PYTHONUNBUFFERED'] = '1'
    return env


@pytest.mark.parametrize('param,expected', [
    (None, 'exists already'),
    ('regex:=([', 'not a valid regular expression'),
    ('topics:=grid/rotor_angles', "expecting type 'STRING_ARRAY'"),
], ids=['existing', 'bad-regex', 'topics-not-a-list'])
def test_cli_refusals_are_one_line_errors(tmp_path, param, expected):
    out = tmp_path / 'exists'
    if param is None:
        out.mkdir()
    extra = ['-p', param] if param else []
    proc = subprocess.run([sys.executable, '-m', 'tcsc_control.bag.recorder_node', '--ros-args',
                           '-p', f'output:={out}'] + extra, capture_output=True, text=True,
                          timeout=60, env=_env())
    assert proc.returncode == 2
    assert expected in proc.stderr and 'Traceback' not in proc.stderr
    assert (out.exists()) == (param is None)     # nothing created on a refused start


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_leaves_complete_bag(ros_context, executor, spin, tmp_path, sig):
    """Publish continuously; stop the recorder process mid-stream. The bag reads back with every
    sample published before the signal, without gaps, from the first one the recorder received."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64MultiArray

    from tcsc_ros.qos import DIAGNOSTICS_QOS, MEASUREMENT_QOS
    out = tmp_path / 'sigbag'
    proc = subprocess.Popen([sys.executable, '-m', 'tcsc_control.bag.recorder_node', '--ros-args',
                             '-p', f'output:={out}', '-p', 'discovery_period_s:=0.2',
                             '-p', 'diagnostics_period_s:=0.2'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    written = {}

    def on_diag(msg):
        for st in msg.status:
            if st.name.startswith('tcsc_recorder'):
                written.update({kv.key: kv.value for kv in st.values})

    try:
        node = _publisher_node(ros_context, 'sig_pub')
        pub = node.create_publisher(Float64MultiArray, ROTOR_SPEEDS.name, MEASUREMENT_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, DIAGNOSTICS_QOS)
        executor.add_node(node)
        k = 0

        def publish_for(seconds):
            nonlocal k
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                pub.publish(encode(ROTOR_SPEEDS, k / 500, k, [1.0, 1.0 + k * 1e-6]))
                k += 1
                executor.spin_once(timeout_sec=0.002)
                if proc.poll() is not None:
                    return

        deadline = time.monotonic() + 30
        while int(written.get('written /grid/rotor_speeds', 0)) == 0:   # recorder receives
            assert time.monotonic() < deadline and proc.poll() is None, 'recorder not recording'
            publish_for(0.05)
        publish_for(1.5)
        k_signal = k
        spin(executor, lambda: False, 0.2)       # everything before the signal is delivered
        proc.send_signal(sig)
        publish_for(1.0)                          # keep publishing while it shuts down
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert 'Traceback' not in err and 'messages written' in err
    run = read_run(out, required=('grid/rotor_speeds',))
    s = run.series['grid/rotor_speeds']
    assert s.count >= 300, s.count
    np.testing.assert_array_equal(s.sample, s.sample[0] + np.arange(s.count))   # no gap
    assert s.sample[-1] >= k_signal - 1                    # complete up to the stop
    np.testing.assert_array_equal(s.values[:, 1], 1.0 + s.sample * 1e-6)
    final = [d for d in run.diagnostics if d.name.startswith('tcsc_recorder')][-1]
    assert final.values['messages_dropped'] == '0'


def test_best_effort_publisher_on_a_presubscribed_topic(ros_context, executor, spin, tmp_path):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    rec = _recorder(ros_context, tmp_path / 'be')
    node = _publisher_node(ros_context, 'be_pub')
    pub = node.create_publisher(Float64MultiArray, ROTOR_SPEEDS.name, QoSProfile(
        depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    executor.add_node(rec)
    executor.add_node(node)
    assert spin(executor, lambda: pub.get_subscription_count() > 0, 10.0)   # re-subscribed
    spin(executor, lambda: False, 0.3)
    for k in range(5):
        pub.publish(encode(ROTOR_SPEEDS, k / 60, k, [1.0]))
        spin(executor, lambda: False, 0.02)
    assert spin(executor, lambda: rec.stats()['topics'].get('/grid/rotor_speeds', 0) == 5, 5.0)
    rec.close()
    from rosbags.rosbag2 import Reader
    with Reader(tmp_path / 'be') as r:
        (conn,) = [c for c in r.connections if c.topic == '/grid/rotor_speeds']
        assert conn.ext.offered_qos_profiles[0].reliability.name == 'BEST_EFFORT'


def test_contract_topic_with_a_foreign_type_is_reported(ros_context, executor, spin, tmp_path):
    """A default-set topic published with another type never matches the pre-subscription: the
    recorder says so (once) instead of silently recording nothing."""
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import String

    other = Context()  # one DDS participant cannot hold a topic with two types
    rclpy.init(context=other)
    rec = _recorder(ros_context, tmp_path / 'foreign', discovery_period_s=0.1)
    pub_node = _publisher_node(other, 'foreign_pub')
    pub_node.create_publisher(String, 'grid/rotor_angles', 10)
    executor.add_node(rec)
    try:
        assert spin(executor, lambda: '/grid/rotor_angles' in rec._warned, 10.0)
        assert '/grid/rotor_angles' not in rec.topics_in_bag
    finally:
        executor.remove_node(rec)
        rec.destroy_node()
        pub_node.destroy_node()
        rclpy.shutdown(context=other)
