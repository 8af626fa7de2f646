"""``tcsc_channel``: a wide-area link as a ROS 2 relay between the grid and a controller.

Topics (relative, so a namespace applies):
* in  ``grid/rotor_angles``, ``grid/rotor_speeds``, ``grid/tcsc_phasors`` (from the simulator / PMUs)
  → out ``<remote>/grid/...`` (to the controller);
* in  ``<remote>/tcsc/susceptance_cmd`` (from the controller) → out ``tcsc/susceptance_cmd`` (to the
  simulator / TCSC); ``<remote>`` is the ``remote_prefix`` parameter (default ``remote``).
Start the controller with ``--ros-args -r __ns:=/remote`` (or remap each of its four topics to the
``remote/`` names). ``/clock`` and ``grid/events`` are not relayed.

Impairments (``tcsc_control.channel.impairment``): parameters ``meas_<field>`` and ``cmd_<field>``
for every ImpairmentConfig field (delay_samples, delay_ms, jitter_samples, jitter_ms, loss,
ge_p_good_to_bad, ge_p_bad_to_good, ge_loss_good, ge_loss_bad, duplicate, reorder,
reorder_delay_samples), measurement noise ``noise_angle_rad``, ``noise_speed_pu``,
``noise_voltage_pu``, ``noise_phase_rad`` (never on the t_s/sample header), ``seed``.

Modes (``tcsc_control.channel.relay``, where the semantics are documented)
* ``lockstep``: deterministic, the same semantics and random draws as
  ``tcsc_control.channel.loop.run_impaired_loop``; the relay's clock is the plant's sample, and a
  controller that does not answer within ``answer_timeout_s`` gets nothing sent for that sample
  (``controller_timeouts``), so the simulator's own deadline and watchdog stay in charge;
* ``realtime``: the clock is time.monotonic(); messages leave unchanged when due (``poll_period_s``).
Malformed input is rejected by msg_defs.decode, counted (``rejected``) and never forwarded.
Diagnostics on /diagnostics every second: counters and per-link statistics (loss, latency).

Security (issue 17; tcsc_ros.guard, docs/security.md "The wide-area channel"):
* publisher watch on the four topics it consumes against ``allowed_publishers`` (default: the
  simulator and the package's controllers): an unlisted publisher raises an ``intrusion_alarm``
  on ``grid/events`` (plant side), an ERROR on ``/diagnostics``, ``intrusions`` and a log line;
  two different copies of one measurement sample or command are a conflict
  (``measurement_conflict`` / ``command_conflict``). While threatened, ``on_intrusion`` decides
  what the relay sends the plant: ``nominal`` (u = 0), ``hold`` (the command sent before) or
  ``alarm`` (the controller's); measurements are relayed unchanged (the controller has its own
  watch). With authentication on, an unlisted publisher cannot get a message relayed, so only a
  conflict engages the policy.
* ``auth_key_file`` set: the relay is a trusted hop holding the key. Every incoming message is
  verified (msg_defs.auth.Verifier: tag, nonce, freshness; rejected and counted as ``rejected``
  and ``auth_rejected``, never forwarded) and everything it sends is tagged with the run's nonce
  (``auth_nonce``, or adopted from the first valid message). The tag is a deterministic function
  of key, topic, labels, nonce and body, so a message relayed with its body unchanged (no noise,
  realtime) leaves with the very tag it came with; a frame with noise, and every lockstep command
  (re-stamped with the plant's sample), gets the tag of what it now carries.
"""
from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

import msg_defs
from msg_defs import MalformedMessage, decode, encode
from msg_defs.auth import AuthenticationError, Tagger, Verifier
from tcsc_ros.guard import NodeGuard, contract_name, declare_security_parameters, load_auth
from tcsc_ros.intrusion import Alarm
from tcsc_ros.qos import COMMAND_QOS, DIAGNOSTICS_QOS, EVENT_QOS, MEASUREMENT_QOS
from tcsc_ros.runtime import NodeConfigError, Throttle, check_choice, diagnostic_array, run_node
from tcsc_control.channel.impairment import ImpairmentConfig, ImpairmentConfigError
from tcsc_control.channel.loop import MeasurementNoise
from tcsc_control.channel.relay import INBOX_LIMIT, LockstepRelay, RealtimeRelay  # noqa: F401

MODES = ('lockstep', 'realtime')
MEAS_SPECS = (msg_defs.ROTOR_ANGLES, msg_defs.ROTOR_SPEEDS, msg_defs.TCSC_PHASORS)
_SPEC = {s.name: s for s in MEAS_SPECS}
_CFG_FIELDS = [f for f in fields(ImpairmentConfig) if f.name != 'noise_std']
#: Who may publish on the topics the relay consumes (the default allow-list): the simulator on
#: grid/* (or the state estimator, when the relay sits behind it), the package's controllers on
#: <remote>/tcsc/susceptance_cmd.
DEFAULT_CHANNEL_PUBLISHERS = ('tcsc_simulator', 'tcsc_state_estimator', 'tcsc_coordinated_controller',
                              'tcsc_stc_controller')


def _join(prefix: str, name: str) -> str:
    prefix = prefix.strip('/')
    return f'{prefix}/{name}' if prefix else name


class ChannelNode(Node):
    """The relay. kwargs go to Node (context=, parameter_overrides=, ...)."""

    def __init__(self, node_name: str = 'tcsc_channel', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        d = ParameterDescriptor
        self.declare_parameter('mode', 'lockstep', d(description='lockstep | realtime'))
        self.declare_parameter('h_s', 1 / 60, d(description='control sample (s): converts *_samples to time'))
        self.declare_parameter('remote_prefix', 'remote', d(description='prefix of the controller-side topics'))
        self.declare_parameter('seed', 0, d(description='random seed of the links'))
        self.declare_parameter('answer_timeout_s', 2.0,
                               d(description='lockstep: wall time to wait for the controller\'s command'))
        self.declare_parameter('poll_period_s', 0.001, d(description='realtime: delivery timer period (s)'))
        for side in ('meas', 'cmd'):
            for f in _CFG_FIELDS:
                self.declare_parameter(f'{side}_{f.name}', f.default, d(description=f'{side} link: {f.name}'))
        for name in ('noise_angle_rad', 'noise_speed_pu', 'noise_voltage_pu', 'noise_phase_rad'):
            self.declare_parameter(name, 0.0, d(description='std of the additive measurement noise'))
        self.declare_parameter('conflict_hold_samples', 30, d(
            description='samples the on_intrusion policy stays engaged after a conflict'))
        declare_security_parameters(self, DEFAULT_CHANNEL_PUBLISHERS)
        key, nonce = load_auth(self)
        self.verifier = Verifier(key, nonce) if key is not None else None
        self.tagger = Tagger(key, nonce or 0) if key is not None else None
        self.auth_rejected = 0

        p = lambda name: self.get_parameter(name).value  # noqa: E731
        self.mode = check_choice('mode', p('mode'), MODES)
        self.h_s = float(p('h_s'))
        if not (math.isfinite(self.h_s) and 0 < self.h_s <= 1.0):
            raise NodeConfigError(f'parameter h_s must be in (0, 1] s, got {self.h_s}')
        self.seed = int(p('seed'))
        self.answer_timeout_s = float(p('answer_timeout_s'))
        if self.seed < 0:
            raise NodeConfigError(f'parameter seed must be >= 0, got {self.seed}')
        if not (math.isfinite(self.answer_timeout_s) and self.answer_timeout_s > 0):
            raise NodeConfigError(f'parameter answer_timeout_s must be a positive number of seconds, '
                                  f'got {self.answer_timeout_s}')
        poll = float(p('poll_period_s'))
        if not (math.isfinite(poll) and poll > 0):
            raise NodeConfigError(f'parameter poll_period_s must be > 0 s, got {poll}')
        for name in ('noise_angle_rad', 'noise_speed_pu', 'noise_voltage_pu', 'noise_phase_rad'):
            v = float(p(name))
            if not (math.isfinite(v) and v >= 0):
                raise NodeConfigError(f'parameter {name} must be a finite standard deviation >= 0, got {v}')
        try:
            self.meas_cfg = ImpairmentConfig(**{f.name: (int(p(f'meas_{f.name}')) if f.name == 'delay_samples'
                                                         else float(p(f'meas_{f.name}'))) for f in _CFG_FIELDS})
            self.cmd_cfg = ImpairmentConfig(**{f.name: (int(p(f'cmd_{f.name}')) if f.name == 'delay_samples'
                                                        else float(p(f'cmd_{f.name}'))) for f in _CFG_FIELDS})
            self.noise = MeasurementNoise(float(p('noise_angle_rad')), float(p('noise_speed_pu')),
                                          float(p('noise_voltage_pu')), float(p('noise_phase_rad')))
        except (ImpairmentConfigError, TypeError, ValueError) as exc:
            raise NodeConfigError(str(exc)) from exc
        if min(self.noise.angle_rad, self.noise.speed_pu, self.noise.voltage_pu, self.noise.phase_rad) < 0:
            raise NodeConfigError('noise standard deviations must be >= 0')
        remote = p('remote_prefix')
        self.on_intrusion = check_choice('on_intrusion', p('on_intrusion'), ('alarm', 'nominal', 'hold'))
        hold = int(p('conflict_hold_samples'))
        if hold < 0:
            raise NodeConfigError(f'parameter conflict_hold_samples must be >= 0, got {hold}')
        security = dict(on_intrusion=self.on_intrusion, conflict_hold_samples=hold, on_conflict=self._on_conflict)

        self.pub_meas = {s.name: self.create_publisher(Float64MultiArray, _join(remote, s.name), MEASUREMENT_QOS)
                         for s in MEAS_SPECS}
        self.pub_cmd = self.create_publisher(Float64MultiArray, msg_defs.SUSCEPTANCE_CMD.name, COMMAND_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, msg_defs.DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self.pub_events = self.create_publisher(Float64MultiArray, msg_defs.GRID_EVENTS.name, EVENT_QOS)
        self.sub_meas = {s.name: self.create_subscription(Float64MultiArray, s.name,
                                                          lambda m, s=s: self.on_measurement(s, m), MEASUREMENT_QOS)
                         for s in MEAS_SPECS}
        self.sub_cmd = self.create_subscription(Float64MultiArray, _join(remote, msg_defs.SUSCEPTANCE_CMD.name),
                                                self.on_command, COMMAND_QOS)

        self._log_throttle = Throttle(2.0)
        self._ready_counts: tuple | None = None
        topics = tuple(spec.name for spec in MEAS_SPECS)
        if self.mode == 'lockstep':
            self.relay = LockstepRelay(topics, self.meas_cfg, self.cmd_cfg, self.h_s, self.seed, self.noise,
                                       answer_timeout_s=self.answer_timeout_s, publish_frame=self._publish_frame,
                                       publish_command=self._publish_command,
                                       downstream_ready=self._downstream_ready, log=self._warn, **security)
            self.create_timer(0.005, self.relay.tick)
        else:
            self.relay = RealtimeRelay(topics, self.meas_cfg, self.cmd_cfg, self.h_s, self.seed, self.noise,
                                       publish_measurement=self._publish_measurement,
                                       publish_command=self._publish_command, log=self._warn, **security)
            self.create_timer(float(p('poll_period_s')), self.relay.tick)
        self.guard = NodeGuard(self, [*self.sub_meas.values(), self.sub_cmd], self._on_alarm, self._on_threat)
        self.guard.policy.authenticated = self.verifier is not None
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(f'{self.mode} link: measurements {self.meas_cfg.to_dict()}, '
                               f'commands {self.cmd_cfg.to_dict()}, noise {self.noise}, seed {self.seed}; '
                               f'controller side under {remote!r}; on_intrusion={self.on_intrusion}, '
                               f'authenticated={self.verifier is not None}')

    # The relay's counters and links, for callers that watch the run (tests, studies).
    rejected = property(lambda self: self.relay.rejected)
    forwarded = property(lambda self: self.relay.forwarded)
    held = property(lambda self: self.relay.held)
    controller_timeouts = property(lambda self: self.relay.controller_timeouts)
    meas_link = property(lambda self: self.relay.meas_link)
    links = property(lambda self: self.relay.meas_links)
    conflicts = property(lambda self: self.relay.conflicts)
    overridden = property(lambda self: self.relay.overridden)

    def _warn(self, text: str) -> None:
        if self._log_throttle():
            self.get_logger().warning(text)

    # -- messages in -------------------------------------------------------------------------
    def _decode(self, spec: msg_defs.TopicSpec, msg: Float64MultiArray, what: str):
        """The decoded (and, with a key, verified) message; None when rejected (counted)."""
        try:
            return self.verifier.verify(spec, msg) if self.verifier is not None else decode(spec, msg)
        except AuthenticationError as exc:
            self.auth_rejected += 1
            self.relay.reject(f'{what} (authentication: {exc.reason})', exc)
        except MalformedMessage as exc:
            self.relay.reject(what, exc)
        return None

    def on_measurement(self, spec: msg_defs.TopicSpec, msg: Float64MultiArray) -> None:
        guard = getattr(self, 'guard', None)
        if guard is not None:
            guard.poke(self.sub_meas[spec.name])
        arr = self._decode(spec, msg, spec.name)
        if arr is not None:
            self.relay.measurement(spec.name, arr)

    def on_command(self, msg: Float64MultiArray) -> None:
        guard = getattr(self, 'guard', None)
        if guard is not None:
            guard.poke(self.sub_cmd)
        cmd = self._decode(msg_defs.SUSCEPTANCE_CMD, msg, 'command')
        if cmd is not None:
            self.relay.command(cmd.t_s, cmd.sample, cmd.flat)

    # -- intrusion ---------------------------------------------------------------------------
    def _tagger(self) -> Tagger | None:
        if self.tagger is not None and self.verifier.nonce is not None:
            self.tagger.nonce = self.verifier.nonce
        return self.tagger

    def _event(self, name: str, topic: str, count: int) -> None:
        k = max(getattr(self.relay, '_last_plant_k', 0), 0)
        try:
            self.pub_events.publish(encode(msg_defs.GRID_EVENTS, k * self.h_s, k,
                                           [msg_defs.EVENT_CODES[name], msg_defs.TOPIC_NUMBERS.get(topic, 0), count],
                                           auth=self._tagger()))
        except Exception as exc:  # noqa: BLE001 — an alarm must never take the relay down
            self._warn(f'could not publish the {name} event: {exc}')

    def _on_alarm(self, alarm: Alarm) -> None:
        name = contract_name(alarm.topic)
        if alarm.kind == 'cleared':
            self.get_logger().warning(alarm.text)
            self._event('intrusion_cleared', name, self.guard.watch.offenders())
        else:
            self.get_logger().error(
                f'{alarm.text}; on_intrusion={self.on_intrusion}'
                + (' (messages are authenticated: its messages are rejected)' if self.verifier is not None
                   else ' (commands to the plant overridden while it is present)'
                   if self.on_intrusion != 'alarm' else ''))
            self._event('intrusion_alarm', name, self.guard.watch.offenders())
        self.publish_diagnostics()

    def _on_threat(self, suspicious: bool) -> None:
        self.relay.set_threat(self.guard.policy.engaged(suspicious, False))

    def _on_conflict(self, topic: str, k: int) -> None:
        self.get_logger().error(f'CONFLICT: two different {topic} messages for sample {k}; '
                                f'on_intrusion={self.on_intrusion}')
        if topic == 'command':
            self._event('command_conflict', msg_defs.SUSCEPTANCE_CMD.name, 2)
        else:
            self._event('measurement_conflict', topic, 2)

    def _downstream_ready(self) -> bool:
        """A listed commander publishes on the controller-side command topic and listens to (some
        of) the measurements, every discovered endpoint matched. An unlisted publisher does not
        count (a spoofer must not make the relay release frames before the controller listens).
        A controller subscribes only to the measurements it feeds back (e.g. the rotor angles)."""
        counts = (self.sub_cmd.get_publisher_count(), *(p.get_subscription_count() for p in self.pub_meas.values()))
        if not (counts[0] > 0 and any(counts[1:])):
            return False
        if counts == self._ready_counts:   # the graph has not changed since it was ready (one query per change)
            return True
        ready = self._graph_ready()
        self._ready_counts = counts if ready else None
        return ready

    def _graph_ready(self) -> bool:
        allow = self.guard.watch.allow
        infos = self.get_publishers_info_by_topic(self.sub_cmd.topic_name)
        if self.sub_cmd.get_publisher_count() < len(infos):
            return False   # discovered but not matched yet
        commanders = {(i.node_namespace, i.node_name) for i in infos
                      if allow.everything or allow.allows(i.node_name, i.node_namespace)}
        for pub in self.pub_meas.values():
            listeners = {(i.node_namespace, i.node_name)
                         for i in self.get_subscriptions_info_by_topic(pub.topic_name)}
            if commanders & listeners:
                return pub.get_subscription_count() >= len(listeners)
        return False

    # -- messages out ------------------------------------------------------------------------
    def _publish_frame(self, t_s: float, k: int, parts: list) -> bool:
        try:
            auth = self._tagger()
            msgs = [(topic, encode(_SPEC[topic], t_s, k, values, ids, auth=auth)) for topic, values, ids in parts]
        except MalformedMessage as exc:  # noise cannot make finite data non-finite, but never crash
            self.relay.reject('frame after noise', exc)
            return False
        for topic, m in msgs:
            self.pub_meas[topic].publish(m)
        return True

    def _publish_measurement(self, topic: str, t_s: float, k: int, values: np.ndarray, ids: tuple) -> bool:
        try:
            self.pub_meas[topic].publish(encode(_SPEC[topic], t_s, k, values, ids, auth=self._tagger()))
            return True
        except MalformedMessage as exc:
            self.relay.reject(f'{topic} after noise', exc)
            return False

    def _publish_command(self, t_s: float, k: int, u: np.ndarray) -> None:
        self.pub_cmd.publish(encode(msg_defs.SUSCEPTANCE_CMD, t_s, k, u, auth=self._tagger()))

    # -- reporting ---------------------------------------------------------------------------
    def counters(self) -> dict[str, Any]:
        c: dict[str, Any] = {'mode': self.mode, **self.relay.counters(),
                             'authenticated': self.verifier is not None, 'auth_rejected': self.auth_rejected}
        guard = getattr(self, 'guard', None)
        if guard is not None:
            c.update(guard.watch.counters())
        if self.verifier is not None:
            c.update(self.verifier.counters())
        return c

    def publish_diagnostics(self) -> None:
        c = self.counters()
        error = bool(c.get('intrusion_active') or c.get('intrusions') or c['conflicts'] or c['threat_engaged'])
        message = (f"INTRUSION/CONFLICT ({c.get('intrusions', 0)} intruders, {c['conflicts']} conflicts; "
                   f"on_intrusion={self.on_intrusion}{', engaged' if c['threat_engaged'] else ''}): "
                   f"{c.get('last_alarm', '')}" if error else 'ok')
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), self.get_name(),
                                               self.get_fully_qualified_name(), c,
                                               level_warn=bool(self.relay.rejected or self.relay.controller_timeouts),
                                               level_error=error, message=message))


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: ChannelNode(), args)


if __name__ == '__main__':
    raise SystemExit(main())
