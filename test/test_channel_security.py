"""tcsc_channel under attack (issue 17): the relay's publisher watch, authentication and policy.

* An authenticated lockstep chain simulator → tcsc_channel (delay, loss, noise) → controller equals
  the offline impaired loop to 1e-9 rad (the relay verifies and re-tags every hop).
* The relay rejects untagged, forged, wrong-nonce and replayed messages (counted per reason, never
  forwarded), raises the intrusion alarm (event, diagnostics, counter) and relays the rest with a
  valid tag (the very tag it came with when the body is unchanged).
* A spoofer injecting into the channel's input (grid/*, remote/tcsc/susceptance_cmd) and output
  (remote/grid/*, tcsc/susceptance_cmd) of a running authenticated chain: every forged message is
  rejected by the node that consumes it, every node raises the alarm, the run is unchanged.
* Without authentication, a spoofer on the controller-side command topic is alarmed and the
  relay's default policy sends the plant nominal compensation (u = 0) instead of any command.
"""
from __future__ import annotations

import os
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

import msg_defs
from msg_defs.auth import Tagger, Verifier, load_key_file, write_key_file
from tcsc_ros.qos import COMMAND_QOS, EVENT_QOS, MEASUREMENT_QOS

pytestmark = pytest.mark.ros

SCENARIO = {'case': 'four_machine', 'fault_bus': 4, 'fault_cycles': 10.0, 'duration_s': 1.5}
LINK = {'meas_delay_samples': 2, 'meas_loss': 0.1, 'cmd_delay_samples': 1, 'cmd_loss': 0.05,
        'noise_angle_rad': 1e-3, 'noise_speed_pu': 1e-5, 'seed': 11}
NS = f'/chsec{os.getpid()}'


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


@pytest.fixture
def key_file(tmp_path):
    return str(write_key_file(tmp_path / 'auth.key'))


def _assert_equals_offline(hist, ref):
    assert len(hist) == ref.samples
    ros_angles = np.array([h['rel_angles_rad'] for h in hist])
    ros_u = np.array([h['u_pu'] for h in hist])
    assert np.max(np.abs(ros_angles - ref.rel_angles_rad)) < 1e-9
    assert np.max(np.abs(ros_u[1:] - ref.u_pu[:-1])) < 1e-9


def test_authenticated_chain_equals_offline_impaired_loop(key_file, tmp_path):
    from tcsc_control.nodes.inprocess import run_channel_chain, unique_namespace

    link = {k: v for k, v in LINK.items() if k not in ('meas_delay_samples', 'meas_loss', 'cmd_delay_samples', 'seed')}
    out = run_channel_chain(SCENARIO, 'lqr', namespace=unique_namespace('chsecauth', 0),
                            trajectory_out=str(tmp_path / 'trajectory.json'), meas_delay_samples=2, meas_loss=0.1,
                            cmd_delay_samples=1, seed=11, timeout_s=120.0, auth_key_file=key_file,
                            channel_params=link)
    ref = _offline('lqr')
    _assert_equals_offline(out['history'], ref)
    sim, ch, ctrl = out['counters'], out['channel_counters'], out['controller_counters']
    assert sim['authenticated'] and ch['authenticated'] and ctrl['authenticated']
    assert sim['missed'] == 0 and sim['rejected'] == 0 and sim['auth_rejected'] == 0 and out['controller_timeouts'] == 0
    assert sim['auth_verified'] == ref.samples - 1        # one command per step, every one the relay's
    assert ch['auth_rejected'] == 0 and ch['rejected'] == 0 and ch['intrusions'] == 0 and ch['conflicts'] == 0
    assert ch['auth_verified'] >= 3 * ref.samples          # three measurements per sample + the commands
    assert ctrl['auth_rejected'] == 0 and ctrl['intrusions'] == 0 and ctrl['fallbacks'] == 0
    assert ch['held'] == ref.held > 0 and ch['overridden'] == 0


def test_relay_rejects_unauthenticated_input_and_alarms(ros_context, executor, spin, key_file):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from tcsc_control.channel.channel_node import ChannelNode
    from tcsc_ros.qos import DIAGNOSTICS_QOS

    key, nonce = load_key_file(key_file), 12345
    relay = ChannelNode(context=ros_context, namespace=NS, parameter_overrides=_params(
        {'mode': 'realtime', 'auth_key_file': key_file, 'auth_nonce': nonce}))
    peer = rclpy.create_node('spoof_peer', context=ros_context, namespace=NS)
    executor.add_node(relay)
    executor.add_node(peer)
    got: list[Float64MultiArray] = []
    events: list = []
    diags: list = []
    peer.create_subscription(Float64MultiArray, 'remote/grid/rotor_angles', got.append, MEASUREMENT_QOS)
    peer.create_subscription(Float64MultiArray, 'grid/events', lambda m: events.append(
        msg_defs.decode(msg_defs.GRID_EVENTS, m)), EVENT_QOS)
    peer.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diags.extend(
        s for s in m.status if s.hardware_id == relay.get_fully_qualified_name()), DIAGNOSTICS_QOS)
    pub = peer.create_publisher(Float64MultiArray, 'grid/rotor_angles', MEASUREMENT_QOS)
    pub_cmd = peer.create_publisher(Float64MultiArray, 'remote/tcsc/susceptance_cmd', COMMAND_QOS)
    assert spin(executor, lambda: pub.get_subscription_count() and pub_cmd.get_subscription_count()
                and relay.pub_meas['grid/rotor_angles'].get_subscription_count(), 5.0)

    good, forger, other_run = Tagger(key, nonce), Tagger(b'k' * 32, nonce), Tagger(key, nonce + 1)
    angles = lambda k, auth: msg_defs.encode(msg_defs.ROTOR_ANGLES, k / 60, k, [0.1, 0.2, 0.3], (2, 3, 4),  # noqa: E731
                                             auth=auth)
    pub.publish(angles(1, None))           # untagged
    pub.publish(angles(2, forger))         # a tag made with another key
    pub.publish(angles(3, other_run))      # another run's nonce
    valid = angles(4, good)
    pub.publish(valid)
    pub.publish(angles(4, good))           # the same message again: a replay
    pub.publish(angles(2, good))           # older than the last accepted
    pub_cmd.publish(msg_defs.encode(msg_defs.SUSCEPTANCE_CMD, 4 / 60, 4, [0.5]))   # an untagged command
    assert spin(executor, lambda: relay.rejected == 6 and len(got) == 1, 5.0), relay.counters()
    c = relay.counters()
    assert (c['auth_untagged'], c['auth_bad_tag'], c['auth_wrong_nonce'], c['auth_replayed']) == (2, 1, 1, 2)
    assert c['auth_rejected'] == 6 and c['forwarded'] == 1 and c['commands_to_plant'] == 0
    # relayed unchanged (no noise): the same body and the very same tag; a receiver verifies it
    assert list(got[0].data) == list(valid.data) and got[0].layout.dim[0].label == valid.layout.dim[0].label
    Verifier(key, nonce).verify(msg_defs.ROTOR_ANGLES, got[0])
    # the spoofing peer is not on the allow-list: alarm (event, ERROR diagnostics, counter)
    assert spin(executor, lambda: relay.counters()['intrusions'] >= 2 and any(
        int(e.values[0, 0]) == msg_defs.EVENT_CODES['intrusion_alarm'] for e in events) and any(
        d.level == DiagnosticStatus.ERROR for d in diags), 5.0)
    topics = {int(e.values[0, 1]) for e in events if int(e.values[0, 0]) == msg_defs.EVENT_CODES['intrusion_alarm']}
    assert topics == {msg_defs.TOPIC_NUMBERS['grid/rotor_angles'], msg_defs.TOPIC_NUMBERS['tcsc/susceptance_cmd']}
    # events are tagged too
    assert all(e.auth is not None for e in events)
    # with authentication, an intruder does not engage the policy: its messages cannot be relayed
    assert not relay.relay.threat_engaged and c['threat_engaged'] is False
    relay.destroy_node()
    peer.destroy_node()


class _Spoofer:
    """A foreign node answering every plant sample it sees (as issue 17's spoofer does) with forged
    messages for that sample and the next on ``topics``: tagged with ``auth`` (another key) or
    untagged (``auth`` None). One burst per sample: a flood would be denial of service, which
    authentication does not claim to stop (the subscriptions keep 10 messages)."""

    ALL = ('grid/rotor_angles', 'remote/tcsc/susceptance_cmd', 'remote/grid/rotor_angles', 'tcsc/susceptance_cmd')

    def __init__(self, ros_context, namespace: str, auth: Tagger | None, u: float = 0.5, topics=ALL) -> None:
        import rclpy

        self.node = rclpy.create_node('spoofer', context=ros_context, namespace=namespace)
        self.auth, self.u, self.sent = auth, u, 0
        self.node.create_subscription(Float64MultiArray, 'grid/rotor_speeds', self._seen, MEASUREMENT_QOS)
        self.pubs = {t: self.node.create_publisher(Float64MultiArray, t, COMMAND_QOS if 'cmd' in t else MEASUREMENT_QOS)
                     for t in topics}

    def _seen(self, m) -> None:
        k0 = msg_defs.decode(msg_defs.ROTOR_SPEEDS, m).sample
        for k in (k0, k0 + 1):
            for topic, pub in self.pubs.items():
                if 'cmd' in topic:
                    msg = msg_defs.encode(msg_defs.SUSCEPTANCE_CMD, k / 60, k, [self.u], auth=self.auth)
                else:
                    msg = msg_defs.encode(msg_defs.ROTOR_ANGLES, k / 60, k, [0.9, -0.9, 0.9], (2, 3, 4), auth=self.auth)
                pub.publish(msg)
                self.sent += 1


def _chain(ros_context, ns: str, tmp_path, security: dict):
    from tcsc_control.channel.channel_node import ChannelNode
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    sim = SimulatorNode(context=ros_context, namespace=ns, parameter_overrides=_params(dict(
        SCENARIO, mode='lockstep', trajectory_out=str(tmp_path / 'trajectory.json'), **security)))
    relay = ChannelNode(context=ros_context, namespace=ns, parameter_overrides=_params(dict(LINK, **security)))
    ctrl = CoordinatedControllerNode(context=ros_context, namespace=ns + '/remote',
                                     parameter_overrides=_params(dict(SCENARIO, policy='lqr', **security)))
    return sim, relay, ctrl


def test_spoofer_on_both_sides_of_an_authenticated_channel_is_rejected(ros_context, executor, spin, key_file,
                                                                       tmp_path):
    ns = NS + 'spoof'
    security = {'auth_key_file': key_file, 'auth_nonce': 777}
    sim, relay, ctrl = _chain(ros_context, ns, tmp_path, security)
    spoofer = _Spoofer(ros_context, ns, Tagger(b'x' * 32, 777))
    nodes = (sim, relay, ctrl, spoofer.node)
    for n in nodes:
        executor.add_node(n)
    try:
        assert spin(executor, lambda: sim.done, timeout=120.0), 'the attacked run did not finish'
        spin(executor, lambda: False, 0.3)   # the last alarms
    finally:
        for n in nodes:
            executor.remove_node(n)
    assert spoofer.sent > 100
    _assert_equals_offline(sim.session.history, _offline('lqr'))
    s, ch, c = sim.counters(), relay.counters(), ctrl.counters()
    # every node consuming a spoofed topic rejected the forgeries (bad tag) and raised the alarm
    assert ch['auth_bad_tag'] > 0 and ch['forwarded'] > 0 and ch['intrusions'] >= 2    # its input: both sides
    assert c['auth_bad_tag'] > 0 and c['intrusions'] >= 1                              # the channel's output
    assert s['auth_bad_tag'] > 0 and s['intrusions'] >= 1                              # the channel's output
    assert ch['conflicts'] == 0 and ch['overridden'] == 0 and s['missed'] == 0 and relay.controller_timeouts == 0
    for n in nodes:
        n.destroy_node()


def test_unauthenticated_spoofer_on_the_controller_side_gets_the_plant_nominal(ros_context, executor, spin, tmp_path):
    """No key: the relay cannot tell the spoofer's commands from the controller's, but its watch
    sees the unlisted publisher; the default policy (nominal) sends u = 0 to the plant."""
    ns = NS + 'plain'
    # the spoofer is on the graph before the chain starts (it does not hold the start up)
    spoofer = _Spoofer(ros_context, ns, None, topics=('remote/tcsc/susceptance_cmd',))
    sim, relay, ctrl = _chain(ros_context, ns, tmp_path, {})
    nodes = (spoofer.node, sim, relay, ctrl)
    for n in nodes:
        executor.add_node(n)
    sent = [0]
    try:
        t0 = time.monotonic()
        assert spin(executor, lambda: sim.done, timeout=120.0), 'the attacked run did not finish'
        wall = time.monotonic() - t0
        sent[0] = spoofer.sent
    finally:
        for n in nodes:
            executor.remove_node(n)
    assert sent[0] > 10 and wall < 100
    ref = _offline('lqr')
    u = np.array([h['u_pu'] for h in sim.session.history])
    assert np.max(np.abs(ref.u_pu)) > 0.05                  # the controller does act in this scenario
    assert np.max(np.abs(u)) == 0.0                         # but the plant only ever got nominal compensation
    ch = relay.counters()
    assert ch['intrusions'] >= 1 and ch['threat_engaged'] and ch['overridden'] == ch['commands_to_plant'] > 0
    assert 'spoofer' in ch['last_alarm']
    for n in nodes:
        n.destroy_node()
