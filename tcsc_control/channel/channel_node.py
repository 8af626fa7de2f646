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

Modes
* ``lockstep`` (deterministic, the same semantics and random draws as
  ``tcsc_control.channel.loop.run_impaired_loop``): the relay's clock is the plant's sample. When all
  three measurements of plant sample k have arrived, their frame enters the measurement link at t_k
  (one PMU frame: lost/delayed as a whole); the frames due at t_k are published to the controller;
  the relay waits (``answer_timeout_s`` wall) for the controller's commands to the frames it released
  (predicted as the controller node does: a complete frame newer than the last one it used), puts
  them into the command link, and publishes to the simulator the newest command the link has delivered
  by t_k, stamped (t_k, k) so the lockstep simulator advances — the TCSC actuator's zero-order hold.
  If no command arrived (delay, loss) the held command is repeated (``held``). If the controller does
  not answer in time nothing is published for that sample (``controller_timeouts``), so the
  simulator's own deadline and watchdog stay in charge of a dead controller.
* ``realtime``: the clock is time.monotonic(); each topic has its own link (seed derived from
  ``seed`` and the topic name) and messages leave unchanged (header kept) when due (``poll_period_s``).
Malformed input is rejected by msg_defs.decode, counted (``rejected``) and never forwarded.
Diagnostics on /diagnostics every second: counters and per-link statistics (loss, latency).
"""
from __future__ import annotations

import math
import time
import zlib
from dataclasses import fields
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

import msg_defs
from msg_defs import MalformedMessage, decode, encode
from msg_defs.qos import COMMAND_QOS, DIAGNOSTICS_QOS, MEASUREMENT_QOS
from tcsc_ros.runtime import NodeConfigError, Throttle, check_choice, diagnostic_array, run_node
from tcsc_control.channel.impairment import ImpairedChannel, ImpairmentConfig, ImpairmentConfigError
from tcsc_control.channel.loop import MeasurementNoise, command_seed, measurement_seed

MODES = ('lockstep', 'realtime')
MEAS_SPECS = (msg_defs.ROTOR_ANGLES, msg_defs.ROTOR_SPEEDS, msg_defs.TCSC_PHASORS)
INBOX_LIMIT = 64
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

        self.rejected = 0
        self.stale_input = 0
        self.forwarded = 0
        self.held = 0
        self.controller_timeouts = 0
        self.commands_to_plant = 0
        self.command_age_max = 0
        self._log_throttle = Throttle(2.0)
        self._u_hold: np.ndarray | None = None
        if self.mode == 'lockstep':
            self.meas_link = ImpairedChannel(self.meas_cfg, self.h_s, measurement_seed(self.seed), 'measurement')
            self.cmd_link = ImpairedChannel(self.cmd_cfg, self.h_s, command_seed(self.seed), 'command')
            self._inbox: dict[int, dict[str, msg_defs.LabelledArray]] = {}
            self._ready_frames: list[int] = []
            self._plant: tuple[float, int] | None = None
            self._last_plant_k = -1
            self._ctrl_last_used = -1
            self._awaiting: set[int] = set()
            self._await_t0 = 0.0
            self._last_cmd_in = -1
            self.create_timer(0.005, self._lockstep_tick)
        else:
            self.links = {s.name: ImpairedChannel(self.meas_cfg, self.h_s, self._topic_seed(s.name), s.name)
                          for s in MEAS_SPECS}
            self.cmd_link = ImpairedChannel(self.cmd_cfg, self.h_s, command_seed(self.seed), 'command')
            self.create_timer(float(p('poll_period_s')), self._realtime_tick)
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(f'{self.mode} link: measurements {self.meas_cfg.to_dict()}, '
                               f'commands {self.cmd_cfg.to_dict()}, noise {self.noise}, seed {self.seed}; '
                               f'controller side under {remote!r}')

    def _topic_seed(self, topic: str) -> int:
        return (measurement_seed(self.seed) * 1_000_003 + zlib.crc32(topic.encode())) % (2**63)

    def _noise_std(self, spec: msg_defs.TopicSpec, arr: msg_defs.LabelledArray) -> np.ndarray | None:
        if not self.noise.any:
            return None
        n = len(arr.item_ids)
        if spec is msg_defs.ROTOR_ANGLES:
            return np.full(n, self.noise.angle_rad)
        if spec is msg_defs.ROTOR_SPEEDS:
            return np.full(n, self.noise.speed_pu)
        return self.noise.frame_std(0, 0, n)

    def _reject(self, what: str, exc: Exception) -> None:
        self.rejected += 1
        if self._log_throttle():
            self.get_logger().warning(f'rejected {what} ({self.rejected} so far): {exc}')

    # -- input callbacks ---------------------------------------------------------------------
    def on_measurement(self, spec: msg_defs.TopicSpec, msg: Float64MultiArray) -> None:
        try:
            arr = decode(spec, msg)
        except MalformedMessage as exc:
            self._reject(f'{spec.name}', exc)
            return
        if self.mode == 'realtime':
            self.links[spec.name].submit((arr.t_s, arr.sample, arr.item_ids), time.monotonic(),
                                         values=arr.flat, noise_std=self._noise_std(spec, arr))
            return
        k = arr.sample
        if k <= self._last_plant_k:
            self.stale_input += 1
            return
        parts = self._inbox.setdefault(k, {})
        if spec.name in parts:
            self.stale_input += 1
            return
        parts[spec.name] = arr
        if len(parts) == len(MEAS_SPECS):
            self._ready_frames.append(k)
            self._lockstep_tick()
        if len(self._inbox) > INBOX_LIMIT:   # bounded memory when no downstream ever appears
            del self._inbox[min(self._inbox)]
            self._ready_frames = [j for j in self._ready_frames if j in self._inbox]

    def on_command(self, msg: Float64MultiArray) -> None:
        try:
            cmd = decode(msg_defs.SUSCEPTANCE_CMD, msg)
        except MalformedMessage as exc:
            self._reject('command', exc)
            return
        if self._u_hold is not None and cmd.flat.size != self._u_hold.size:
            self._reject('command', MalformedMessage(f'{cmd.flat.size} TCSC values, the plant has {self._u_hold.size}'))
            return
        if self.mode == 'realtime':
            self.cmd_link.submit((cmd.t_s, cmd.sample), time.monotonic(), values=cmd.flat)
            return
        if cmd.sample <= self._last_cmd_in or self._plant is None:
            self.stale_input += 1
            return
        self._last_cmd_in = cmd.sample
        self.cmd_link.submit((cmd.t_s, cmd.sample), self._plant[0], values=cmd.flat)
        if self._awaiting:
            self._awaiting = {j for j in self._awaiting if j > cmd.sample}
            if not self._awaiting:
                self._deliver_command()

    # -- lockstep ----------------------------------------------------------------------------
    def _downstream_ready(self) -> bool:
        # A controller subscribes only to the measurements it feeds back (e.g. the rotor angles).
        return (any(p.get_subscription_count() > 0 for p in self.pub_meas.values())
                and self.sub_cmd.get_publisher_count() > 0)

    def _lockstep_tick(self) -> None:
        if self._awaiting:
            if time.monotonic() - self._await_t0 > self.answer_timeout_s:
                self.controller_timeouts += 1
                if self._log_throttle():
                    self.get_logger().warning(f'controller did not answer frames {sorted(self._awaiting)} '
                                              f'within {self.answer_timeout_s} s')
                self._awaiting = set()
                self._plant = None  # nothing is sent for this sample: the simulator's deadline applies
            return
        # Frames complete in arrival order; one older than the plant's current sample, or trimmed
        # from the inbox, can never be a plant sample any more.
        while self._ready_frames and (self._ready_frames[0] <= self._last_plant_k
                                      or self._ready_frames[0] not in self._inbox):
            self._ready_frames.pop(0)
            self.stale_input += 1
        if not self._ready_frames or not self._downstream_ready():
            return
        k = self._ready_frames.pop(0)
        parts = self._inbox.pop(k)
        for old in [j for j in self._inbox if j < k]:
            del self._inbox[old]
        self._last_plant_k = k
        a, w, ph = (parts[s.name] for s in MEAS_SPECS)
        if self._u_hold is None:
            self._u_hold = np.zeros(len(ph.item_ids))
        t = a.t_s
        self._plant = (t, k)
        frame = np.concatenate([a.flat, w.flat, ph.flat])
        std = self.noise.frame_std(a.flat.size, w.flat.size, len(ph.item_ids)) if self.noise.any else None
        self.meas_link.submit((t, k, a.item_ids, w.item_ids, ph.item_ids), t, values=frame, noise_std=std)
        expected: set[int] = set()
        for dlv in self.meas_link.poll(t):
            t_j, j, ia, iw, ip = dlv.payload
            na, nw = len(ia), len(iw)
            v = dlv.values
            try:
                msgs = [encode(msg_defs.ROTOR_ANGLES, t_j, j, v[:na], ia),
                        encode(msg_defs.ROTOR_SPEEDS, t_j, j, v[na:na + nw], iw),
                        encode(msg_defs.TCSC_PHASORS, t_j, j, v[na + nw:], ip)]
            except MalformedMessage as exc:  # noise cannot make finite data non-finite, but never crash
                self._reject('frame after noise', exc)
                continue
            for spec, m in zip(MEAS_SPECS, msgs):
                self.pub_meas[spec.name].publish(m)
            self.forwarded += 1
            if j > self._ctrl_last_used:   # the controller node computes a complete, newer frame
                self._ctrl_last_used = j
                expected.add(j)
        if expected:
            self._awaiting = expected
            self._await_t0 = time.monotonic()
        else:
            self._deliver_command()

    def _deliver_command(self) -> None:
        if self._plant is None:
            return
        t, k = self._plant
        arrived = self.cmd_link.poll(t)
        if arrived:
            self._u_hold = np.asarray(arrived[-1].values, float)
            self.command_age_max = max(self.command_age_max, k - int(arrived[-1].payload[1]))
        else:
            self.held += 1
        self.pub_cmd.publish(encode(msg_defs.SUSCEPTANCE_CMD, t, k, self._u_hold))
        self.commands_to_plant += 1
        self._plant = None

    # -- realtime ----------------------------------------------------------------------------
    def _realtime_tick(self) -> None:
        now = time.monotonic()
        for spec in MEAS_SPECS:
            for dlv in self.links[spec.name].poll(now):
                t_j, j, ids = dlv.payload
                try:
                    self.pub_meas[spec.name].publish(encode(spec, t_j, j, dlv.values, ids))
                    self.forwarded += 1
                except MalformedMessage as exc:
                    self._reject(f'{spec.name} after noise', exc)
        for dlv in self.cmd_link.poll(now):
            t_j, j = dlv.payload
            self.pub_cmd.publish(encode(msg_defs.SUSCEPTANCE_CMD, t_j, j, dlv.values))
            self.commands_to_plant += 1

    # -- reporting ---------------------------------------------------------------------------
    def counters(self) -> dict[str, Any]:
        out: dict[str, Any] = {'mode': self.mode, 'rejected': self.rejected, 'stale_input': self.stale_input,
                               'forwarded': self.forwarded, 'commands_to_plant': self.commands_to_plant,
                               'held': self.held, 'controller_timeouts': self.controller_timeouts,
                               'command_age_max_samples': self.command_age_max}
        links = ({'measurement': self.meas_link} if self.mode == 'lockstep' else dict(self.links))
        links['command'] = self.cmd_link
        for name, link in links.items():
            for key, value in link.stats().items():
                out[f'{name}.{key}'] = value
        return out

    def publish_diagnostics(self) -> None:
        c = self.counters()
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), self.get_name(),
                                               self.get_fully_qualified_name(), c,
                                               level_warn=bool(self.rejected or self.controller_timeouts)))


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: ChannelNode(), args)


if __name__ == '__main__':
    raise SystemExit(main())
