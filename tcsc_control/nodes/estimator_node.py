"""``tcsc_state_estimator``: rotor angles and speeds from PMU frames, as a node (issue 18).

Subscribes to ``grid/pmu_frames`` (msg_defs), hands each decoded message to
:class:`tcsc_control.estimation.session.EstimatorSession` (the ROS-free logic: the estimator, the
reporting schedule, bad-input rules) and publishes the estimates in the existing
``grid/rotor_angles`` / ``grid/rotor_speeds`` layouts on ``angles_topic`` / ``speeds_topic``
(default ``est/grid/rotor_angles``, ``est/grid/rotor_speeds``), tagged with the t_s and k of the
measurement instant: a controller runs on estimates by remapping its measurement topics alone.
Also heard: ``/clock`` (the control-sample tick between reporting instants), the command (the
TCSC command in force, for the network path) and, when on the bus, the simulator's rotor angles
(``truth_topic``: the estimation error in diagnostics).

Diagnostics: the session's and the estimator's counters, the residual, the degraded flag, the
methods per machine, the error against the truth. Bad frames are counted and logged at a throttled
rate; nothing is fatal. Security as every consuming node (tcsc_ros.guard): the publishers of the
consumed topics are checked against ``allowed_publishers`` (alarms on ``grid/events``); with
``auth_key_file`` the frames, the truth and the command must be authenticated and the estimates are
tagged with the run's nonce. While a threat is engaged (``on_intrusion`` nominal or hold, an
unlisted publisher on an open run) no estimate is published (``withheld``): the simulator's
watchdog then applies nominal compensation.
"""
from __future__ import annotations

import math
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

import msg_defs
from msg_defs import MalformedMessage, decode, encode, pmu_blocks
from msg_defs.auth import AuthenticationError, Tagger, Verifier
from tcsc_ros.guard import NodeGuard, declare_security_parameters, load_auth
from tcsc_ros.intrusion import Alarm
from tcsc_ros.qos import COMMAND_QOS, DIAGNOSTICS_QOS, EVENT_QOS, MEASUREMENT_PUB_QOS, MEASUREMENT_QOS
from tcsc_ros.runtime import NodeConfigError, Throttle, check_choice, diagnostic_array, run_node, write_stats
from tcsc_sim.nodes.grid_params import (declare_grid_parameters, declare_pmu_parameters, float_param,
                                        plant_from_parameters, pmu_options_from_parameters)
from tcsc_sim.routines.latency import StepTimer
from tcsc_sim.sample import Sample

#: The nodes of the package that publish what the estimator consumes (the default allow-list).
DEFAULT_PUBLISHERS = ('tcsc_simulator', 'tcsc_channel', 'tcsc_pdc_client', 'tcsc_coordinated_controller',
                      'tcsc_stc_controller')
NETWORK_MODELS = ('psp', 'full', 'off')


class StateEstimatorNode(Node):
    """The estimator over ROS 2. kwargs go to Node (context=, parameter_overrides=, ...)."""

    def __init__(self, node_name: str = 'tcsc_state_estimator', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        d = ParameterDescriptor
        declare_grid_parameters(self)
        declare_pmu_parameters(self)
        self.declare_parameter('angles_topic', 'est/' + msg_defs.ROTOR_ANGLES.name, d(
            description='where the estimated rotor angles go (grid/rotor_angles layout)'))
        self.declare_parameter('speeds_topic', 'est/' + msg_defs.ROTOR_SPEEDS.name, d(
            description="where the estimated rotor speeds go (grid/rotor_speeds layout); '' = not published"))
        self.declare_parameter('truth_topic', msg_defs.ROTOR_ANGLES.name, d(
            description="the simulator's rotor angles, for the estimation error ('' = none)"))
        self.declare_parameter('command_topic', msg_defs.SUSCEPTANCE_CMD.name, d(
            description="the TCSC command, for the network path ('' = u = 0)"))
        self.declare_parameter('speed', 'derivative', d(description='derivative | frequency'))
        self.declare_parameter('speed_filter_tau_s', 0.0, float_param('filter of the derivative speed (s)', 0.0, 10.0))
        self.declare_parameter('max_prediction_s', 0.05, float_param(
            'predict a machine without fresh data this long, then no estimate (s)', 0.0, 10.0))
        self.declare_parameter('network', 'psp', d(description='network path: psp | full | off'))
        self.declare_parameter('stats_out', '', d(description='write the counters and errors (JSON) here on close'))
        declare_security_parameters(self, DEFAULT_PUBLISHERS)
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        key, nonce = load_auth(self)
        self.verifier = Verifier(key, nonce) if key is not None else None
        self.tagger = Tagger(key, nonce or 0) if key is not None else None
        self.auth_rejected = 0
        self.withheld = 0
        self.stats_out = p('stats_out')
        self.plant = plant_from_parameters(self)
        opts = pmu_options_from_parameters(self, self.plant.case)
        network = check_choice('network', p('network'), NETWORK_MODELS)
        from tcsc_control.estimation.session import EstimatorSession

        try:
            self.session = EstimatorSession(self.plant, opts['placement'], rate_fps=opts['rate_fps'], log=self._log,
                                            estimator_options={
                                                'speed': check_choice('speed', p('speed'), ('derivative', 'frequency')),
                                                'speed_filter_tau_s': p('speed_filter_tau_s'),
                                                'max_prediction_s': p('max_prediction_s'),
                                                'network': False if network == 'off' else network})
        except ValueError as exc:
            raise NodeConfigError(str(exc)) from exc
        self.angle_ids, self.machine_ids = self.plant.angle_ids, self.plant.machine_ids
        self._log_throttle = Throttle(2.0)
        self.timer = StepTimer()   # frames message -> estimate (ms): decode excluded

        self.pub_angles = self.create_publisher(Float64MultiArray, p('angles_topic'), MEASUREMENT_PUB_QOS)
        self.pub_speeds = (self.create_publisher(Float64MultiArray, p('speeds_topic'), MEASUREMENT_PUB_QOS)
                           if p('speeds_topic') else None)
        self.pub_diag = self.create_publisher(DiagnosticArray, msg_defs.DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self.pub_events = self.create_publisher(Float64MultiArray, msg_defs.GRID_EVENTS.name, EVENT_QOS)
        sub = self.create_subscription
        self.sub_pmu = sub(Float64MultiArray, msg_defs.PMU_FRAMES.name, self._on_frames, MEASUREMENT_QOS)
        watched = [self.sub_pmu]
        if p('truth_topic'):
            self.sub_truth = sub(Float64MultiArray, p('truth_topic'), self._on_truth, MEASUREMENT_QOS)
            watched.append(self.sub_truth)
        if p('command_topic'):
            self.sub_cmd = sub(Float64MultiArray, p('command_topic'), self._on_command, COMMAND_QOS)
            watched.append(self.sub_cmd)
        self.sub_clock = sub(Clock, msg_defs.CLOCK_TOPIC, self._on_clock, MEASUREMENT_QOS)
        self.guard = NodeGuard(self, watched, self._on_alarm, lambda suspicious: None)
        self.guard.policy.authenticated = self.verifier is not None
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(
            f'estimating {p("case")!r} from PMUs {list(self.session.placement.names)} at '
            f'{self.session.rate_fps:g} fps; estimates on {self.pub_angles.topic_name}')

    # -- messages in ---------------------------------------------------------------------------
    def _log(self, level: str, text: str, throttled: bool) -> None:
        if throttled and not self._log_throttle():
            return
        if level == 'warning':  # one call site per severity (rclpy refuses a change of severity)
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    def _decode(self, spec, msg, sub, **kw):
        self.guard.poke(sub)
        try:
            return self.verifier.verify(spec, msg, **kw) if self.verifier is not None else decode(spec, msg, **kw)
        except AuthenticationError as exc:
            self.auth_rejected += 1
            self.session.reject(f'{exc} (unauthenticated)')
        except MalformedMessage as exc:
            self.session.reject(str(exc))
        return None

    def _on_frames(self, msg: Float64MultiArray) -> None:
        arr = self._decode(msg_defs.PMU_FRAMES, msg, self.sub_pmu)
        if arr is not None:
            try:
                blocks = pmu_blocks(arr)
            except MalformedMessage as exc:
                self.session.reject(str(exc))
                return
            t0 = time.perf_counter()
            out = self.session.frames(arr.sample, arr.t_s, blocks)
            self.timer.add((time.perf_counter() - t0) * 1e3)
            self._publish(out)

    def _on_clock(self, msg: Clock) -> None:
        t = msg.clock.sec + msg.clock.nanosec * 1e-9
        k = int(round(t / self.session.h_s))
        if math.isfinite(t) and abs(k * self.session.h_s - t) < 1e-6:
            self._publish(self.session.tick(k, k * self.session.h_s))

    def _on_truth(self, msg: Float64MultiArray) -> None:
        arr = self._decode(msg_defs.ROTOR_ANGLES, msg, self.sub_truth, expected_ids=self.angle_ids)
        if arr is not None:
            self.session.truth(arr.sample, arr.flat)

    def _on_command(self, msg: Float64MultiArray) -> None:
        arr = self._decode(msg_defs.SUSCEPTANCE_CMD, msg, self.sub_cmd, expected_items=self.session.n_tcsc)
        if arr is not None:
            self.session.command(arr.sample, arr.flat)

    # -- estimates out -------------------------------------------------------------------------
    def _tagger(self):
        if self.tagger is not None and self.verifier.nonce is not None:
            self.tagger.nonce = self.verifier.nonce
        return self.tagger

    def _publish(self, samples: list[Sample]) -> None:
        for s in samples:
            if self.guard.policy.engaged(self.guard.suspicious, False):
                self.withheld += 1
                continue
            a = self._tagger()
            self.pub_angles.publish(encode(msg_defs.ROTOR_ANGLES, s.t_s, s.k, s.rel_angles_rad, self.angle_ids, auth=a))
            if self.pub_speeds is not None and all(math.isfinite(w) for w in s.speeds_pu):
                self.pub_speeds.publish(encode(msg_defs.ROTOR_SPEEDS, s.t_s, s.k, s.speeds_pu, self.machine_ids,
                                               auth=a))

    # -- intrusion and reporting -----------------------------------------------------------------
    def _on_alarm(self, alarm: Alarm) -> None:
        name = next((n for n in msg_defs.TOPICS if alarm.topic == n or alarm.topic.endswith('/' + n)), '')
        kind = 'intrusion_cleared' if alarm.kind == 'cleared' else 'intrusion_alarm'
        if alarm.kind == 'cleared':
            self.get_logger().warning(alarm.text)
        else:
            self.get_logger().error(alarm.text)
        k = max(self.session.last_k, 0)
        self.pub_events.publish(encode(msg_defs.GRID_EVENTS, k * self.session.h_s, k, [
            msg_defs.EVENT_CODES[kind], msg_defs.TOPIC_NUMBERS.get(name, 0), self.guard.watch.offenders()],
            auth=self._tagger()))
        self._publish_diagnostics()

    def counters(self) -> dict[str, Any]:
        c = self.session.diagnostics()
        c.update(self.guard.watch.counters())
        c.update(authenticated=self.verifier is not None, auth_rejected=self.auth_rejected, withheld=self.withheld,
                 pmus=','.join(self.session.placement.names))
        if self.verifier is not None:
            c.update(self.verifier.counters())
        c.update({f'step_{k}': v for k, v in self.timer.stats().items()})
        return c

    def _publish_diagnostics(self) -> None:
        c = self.counters()
        warn = bool(c['rejected'] or c.get('est_degraded') or c['no_estimate'] or c['missed_instants'])
        error = bool(c['intrusion_active'] or c['intrusions'])
        message = (f"INTRUSION ({c['intrusions']} intruders): {c['last_alarm']}" if error else
                   'degraded estimate' if c.get('est_degraded') else 'ok')
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), self.get_name(),
                                               self.get_fully_qualified_name(), c, level_warn=warn,
                                               level_error=error, message=message))

    def close(self) -> None:
        write_stats(self.stats_out, {'counters': self.counters()})


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: StateEstimatorNode(), args)


if __name__ == '__main__':
    raise SystemExit(main())
