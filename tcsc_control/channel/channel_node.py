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
from tcsc_ros.qos import COMMAND_QOS, DIAGNOSTICS_QOS, MEASUREMENT_QOS
from tcsc_ros.runtime import NodeConfigError, Throttle, check_choice, diagnostic_array, run_node
from tcsc_control.channel.impairment import ImpairmentConfig, ImpairmentConfigError
from tcsc_control.channel.loop import MeasurementNoise
from tcsc_control.channel.relay import INBOX_LIMIT, LockstepRelay, RealtimeRelay  # noqa: F401

MODES = ('lockstep', 'realtime')
MEAS_SPECS = (msg_defs.ROTOR_ANGLES, msg_defs.ROTOR_SPEEDS, msg_defs.TCSC_PHASORS)
_SPEC = {s.name: s for s in MEAS_SPECS}
_CFG_FIELDS = [f for f in fields(ImpairmentConfig) if f.name != 'noise_std']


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

        self.pub_meas = {s.name: self.create_publisher(Float64MultiArray, _join(remote, s.name), MEASUREMENT_QOS)
                         for s in MEAS_SPECS}
        self.pub_cmd = self.create_publisher(Float64MultiArray, msg_defs.SUSCEPTANCE_CMD.name, COMMAND_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, msg_defs.DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        for s in MEAS_SPECS:
            self.create_subscription(Float64MultiArray, s.name,
                                     lambda m, s=s: self.on_measurement(s, m), MEASUREMENT_QOS)
        self.sub_cmd = self.create_subscription(Float64MultiArray, _join(remote, msg_defs.SUSCEPTANCE_CMD.name),
                                                self.on_command, COMMAND_QOS)

        self._log_throttle = Throttle(2.0)
        topics = tuple(spec.name for spec in MEAS_SPECS)
        if self.mode == 'lockstep':
            self.relay = LockstepRelay(topics, self.meas_cfg, self.cmd_cfg, self.h_s, self.seed, self.noise,
                                       answer_timeout_s=self.answer_timeout_s, publish_frame=self._publish_frame,
                                       publish_command=self._publish_command,
                                       downstream_ready=self._downstream_ready, log=self._warn)
            self.create_timer(0.005, self.relay.tick)
        else:
            self.relay = RealtimeRelay(topics, self.meas_cfg, self.cmd_cfg, self.h_s, self.seed, self.noise,
                                       publish_measurement=self._publish_measurement,
                                       publish_command=self._publish_command, log=self._warn)
            self.create_timer(float(p('poll_period_s')), self.relay.tick)
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(f'{self.mode} link: measurements {self.meas_cfg.to_dict()}, '
                               f'commands {self.cmd_cfg.to_dict()}, noise {self.noise}, seed {self.seed}; '
                               f'controller side under {remote!r}')

    # The relay's counters and links, for callers that watch the run (tests, studies).
    rejected = property(lambda self: self.relay.rejected)
    forwarded = property(lambda self: self.relay.forwarded)
    held = property(lambda self: self.relay.held)
    controller_timeouts = property(lambda self: self.relay.controller_timeouts)
    meas_link = property(lambda self: self.relay.meas_link)
    links = property(lambda self: self.relay.meas_links)

    def _warn(self, text: str) -> None:
        if self._log_throttle():
            self.get_logger().warning(text)

    # -- messages in -------------------------------------------------------------------------
    def on_measurement(self, spec: msg_defs.TopicSpec, msg: Float64MultiArray) -> None:
        try:
            arr = decode(spec, msg)
        except MalformedMessage as exc:
            self.relay.reject(spec.name, exc)
            return
        self.relay.measurement(spec.name, arr)

    def on_command(self, msg: Float64MultiArray) -> None:
        try:
            cmd = decode(msg_defs.SUSCEPTANCE_CMD, msg)
        except MalformedMessage as exc:
            self.relay.reject('command', exc)
            return
        self.relay.command(cmd.t_s, cmd.sample, cmd.flat)

    def _downstream_ready(self) -> bool:
        # A controller subscribes only to the measurements it feeds back (e.g. the rotor angles).
        return (any(p.get_subscription_count() > 0 for p in self.pub_meas.values())
                and self.sub_cmd.get_publisher_count() > 0)

    # -- messages out ------------------------------------------------------------------------
    def _publish_frame(self, t_s: float, k: int, parts: list) -> bool:
        try:
            msgs = [(topic, encode(_SPEC[topic], t_s, k, values, ids)) for topic, values, ids in parts]
        except MalformedMessage as exc:  # noise cannot make finite data non-finite, but never crash
            self.relay.reject('frame after noise', exc)
            return False
        for topic, m in msgs:
            self.pub_meas[topic].publish(m)
        return True

    def _publish_measurement(self, topic: str, t_s: float, k: int, values: np.ndarray, ids: tuple) -> bool:
        try:
            self.pub_meas[topic].publish(encode(_SPEC[topic], t_s, k, values, ids))
            return True
        except MalformedMessage as exc:
            self.relay.reject(f'{topic} after noise', exc)
            return False

    def _publish_command(self, t_s: float, k: int, u: np.ndarray) -> None:
        self.pub_cmd.publish(encode(msg_defs.SUSCEPTANCE_CMD, t_s, k, u))

    # -- reporting ---------------------------------------------------------------------------
    def counters(self) -> dict[str, Any]:
        return {'mode': self.mode, **self.relay.counters()}

    def publish_diagnostics(self) -> None:
        c = self.counters()
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), self.get_name(),
                                               self.get_fully_qualified_name(), c,
                                               level_warn=bool(self.relay.rejected or self.relay.controller_timeouts)))


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: ChannelNode(), args)


if __name__ == '__main__':
    raise SystemExit(main())
