"""``tcsc_simulator``: the grid simulator as a ROS 2 node.

The physics is tcsc_sim's Simulator and the command protocol (lockstep / realtime, deadline,
watchdog, command acceptance) is :class:`tcsc_sim.stepping.SteppingSession`; this node translates:
every emitted sample goes out on the msg_defs measurement topics and ``/clock``, the PMU frames of
its reporting instants (``tcsc_sim.measurement.stream.PmuStream``) on ``grid/pmu_frames``, events on
``grid/events``, ``tcsc/susceptance_cmd`` messages come in. It starts the run once its
controllers are connected, and its console script exits when the scenario has ended.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import SetParametersResult
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray
from diagnostic_msgs.msg import DiagnosticArray

import msg_defs
from msg_defs import MalformedMessage, decode, encode, encode_pmu_frames, encode_serialized
from msg_defs.auth import AuthenticationError
from tcsc_ros.qos import CLOCK_PUB_QOS, COMMAND_QOS, DIAGNOSTICS_QOS, EVENT_QOS, MEASUREMENT_PUB_QOS
from tcsc_ros.guard import NodeGuard, declare_security_parameters, load_auth
from tcsc_ros.intrusion import Alarm
from tcsc_ros.runtime import NodeConfigError, Throttle, check_choice, diagnostic_array, run_node
from tcsc_sim.measurement.stream import PmuStream, frame_fields, pmu_unsupported
from tcsc_sim.sample import Sample
from tcsc_sim.stepping import MODES, GridEvent, SteppingSession, diagnostic_status
from tcsc_sim.nodes.graph import start_condition
from tcsc_sim.nodes.grid_params import (declare_simulator_parameters, pmu_options_from_parameters,
                                        simulator_from_parameters)

_RUNTIME_PARAMETERS = ('command_timeout_s', 'watchdog_samples')
#: The nodes of the package that publish the command (the default allow-list).
DEFAULT_COMMANDERS = ('tcsc_coordinated_controller', 'tcsc_stc_controller', 'tcsc_channel')


class SimulatorNode(Node):
    """The plant over ROS 2. kwargs go to Node (context=, parameter_overrides=, ...)."""

    def __init__(self, node_name: str = 'tcsc_simulator', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        declare_simulator_parameters(self)
        declare_security_parameters(self, DEFAULT_COMMANDERS)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        p = lambda name: self.get_parameter(name).value  # noqa: E731
        mode = check_choice('mode', p('mode'), MODES)
        from msg_defs.auth import Tagger, Verifier, new_nonce
        key, nonce = load_auth(self)
        self.auth_nonce = (nonce or new_nonce()) if key is not None else None
        self.tagger = Tagger(key, self.auth_nonce) if key is not None else None
        self.verifier = Verifier(key, self.auth_nonce) if key is not None else None
        self.on_intrusion = check_choice('on_intrusion', p('on_intrusion'), ('alarm', 'nominal', 'hold'))
        self.trajectory_out = p('trajectory_out')
        self.wait_for_nodes = {n.strip().lstrip('/') for n in p('wait_for_nodes') if n.strip()}
        self.relay_nodes = {n.strip().lstrip('/') for n in p('relay_nodes') if n.strip()}
        self._log_throttle = Throttle(2.0)
        self.session = SteppingSession(
            simulator_from_parameters(self), mode, command_timeout_s=p('command_timeout_s'),
            watchdog_samples=p('watchdog_samples'), realtime_factor=p('realtime_factor'),
            start_timeout_s=p('start_timeout_s'), keep_history=bool(self.trajectory_out),
            on_sample=self._publish_sample, on_event=self._publish_event, log=self._log,
            on_intrusion=self.on_intrusion, conflict_hold_samples=p('conflict_hold_samples'))
        plant = self.session.plant
        self.machine_ids, self.angle_ids, self.tcsc_ids = plant.machine_ids, plant.angle_ids, plant.tcsc_ids

        self.pub_angles = self.create_publisher(Float64MultiArray, msg_defs.ROTOR_ANGLES.name, MEASUREMENT_PUB_QOS)
        self.pub_speeds = self.create_publisher(Float64MultiArray, msg_defs.ROTOR_SPEEDS.name, MEASUREMENT_PUB_QOS)
        self.pub_phasors = self.create_publisher(Float64MultiArray, msg_defs.TCSC_PHASORS.name, MEASUREMENT_PUB_QOS)
        self.pub_currents = (self.create_publisher(Float64MultiArray, msg_defs.ARMATURE_CURRENTS.name,
                                                   MEASUREMENT_PUB_QOS) if plant.armature_current_keys else None)
        self.pmu = self._pmu_stream(check_choice('pmu_frames', p('pmu_frames'), ('auto', 'on', 'off')))
        self.pub_pmu = (self.create_publisher(Float64MultiArray, msg_defs.PMU_FRAMES.name, MEASUREMENT_PUB_QOS)
                        if self.pmu is not None else None)
        self.pub_events = self.create_publisher(Float64MultiArray, msg_defs.GRID_EVENTS.name, EVENT_QOS)
        self.pub_clock = self.create_publisher(Clock, msg_defs.CLOCK_TOPIC, CLOCK_PUB_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, msg_defs.DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self.sub_cmd = self.create_subscription(Float64MultiArray, msg_defs.SUSCEPTANCE_CMD.name,
                                                self._on_command, COMMAND_QOS)
        self.guard = NodeGuard(self, [self.sub_cmd], self._on_alarm, self._on_threat)
        self.guard.policy.authenticated = self.verifier is not None
        self.auth_rejected = 0
        period = 0.005 if mode == 'lockstep' else self.session.sim.h_s / self.session.realtime_factor
        self.create_timer(period, lambda: self.session.tick(self._ready_to_start))
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(
            f'{mode} simulation of {p("case")!r}: {self.session.n_samples} samples of '
            f'{plant.h_s * 1e3:.3f} ms, scenario {plant.scenario.to_dict()}')

    # The protocol state, for callers that watch the run (tests, studies, the console script).
    done = property(lambda self: self.session.done)
    started = property(lambda self: self.session.started)
    sample = property(lambda self: self.session.sample)
    missed = property(lambda self: self.session.missed)
    rejected = property(lambda self: self.session.rejected)
    watchdog_trips = property(lambda self: self.session.watchdog_trips)

    def _pmu_stream(self, want: str) -> PmuStream | None:
        """The PMU frames of the plant (None: off, or auto on a plant without a full network)."""
        why = pmu_unsupported(self.session.sim) if want != 'off' else 'pmu_frames=off'
        if why and want == 'on':
            raise NodeConfigError(f'pmu_frames=on: {why}')
        if why:
            return None
        try:
            return PmuStream(self.session.sim, **pmu_options_from_parameters(self, self.session.sim.case))
        except ValueError as exc:  # a reporting rate the control rate does not allow
            raise NodeConfigError(str(exc)) from exc

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        running = hasattr(self, 'session')
        for prm in params:
            if running and prm.name not in _RUNTIME_PARAMETERS:
                return SetParametersResult(successful=False, reason=f'{prm.name} can only be set at start-up')
            if prm.name == 'mode' and prm.value not in MODES:
                return SetParametersResult(successful=False, reason=f'mode must be one of {MODES}')
        for prm in params:
            if running and prm.name == 'command_timeout_s':
                self.session.command_timeout_s = float(prm.value)
            elif running and prm.name == 'watchdog_samples':
                self.session.watchdog_samples = int(prm.value)
        return SetParametersResult(successful=True)

    def _log(self, level: str, text: str, throttled: bool) -> None:
        if throttled and not self._log_throttle():
            return
        if level == 'warning':
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    # -- messages in and out -----------------------------------------------------------------
    def _on_command(self, msg: Float64MultiArray) -> None:
        self.guard.poke(self.sub_cmd)
        try:
            if self.verifier is not None:
                cmd = self.verifier.verify(msg_defs.SUSCEPTANCE_CMD, msg, expected_items=len(self.tcsc_ids),
                                           expected_ids=self.tcsc_ids)
            else:
                cmd = decode(msg_defs.SUSCEPTANCE_CMD, msg, expected_items=len(self.tcsc_ids),
                             expected_ids=self.tcsc_ids)
        except AuthenticationError as exc:
            self.auth_rejected += 1
            self.session.reject(str(exc))
            return
        except MalformedMessage as exc:
            self.session.reject(str(exc))
            return
        self.session.receive_command(cmd.sample, cmd.flat, cmd.item_ids)

    # -- intrusion ---------------------------------------------------------------------------
    def _on_alarm(self, alarm: Alarm) -> None:
        topic_no = msg_defs.TOPIC_NUMBERS[msg_defs.SUSCEPTANCE_CMD.name]
        if alarm.kind == 'cleared':
            self.get_logger().warning(alarm.text)
            self.session.emit_event('intrusion_cleared', topic_no, self.guard.watch.offenders())
        else:
            self.get_logger().error(f'{alarm.text}; on_intrusion={self.on_intrusion}'
                                    + (' (commands are authenticated: its commands are rejected)'
                                       if self.verifier is not None else ''))
            self.session.emit_event('intrusion_alarm', topic_no, self.guard.watch.offenders())
        self._publish_diagnostics()

    def _on_threat(self, suspicious: bool) -> None:
        self.session.set_threat(self.guard.policy.engaged(suspicious, False))

    def _publish_sample(self, s: Sample) -> None:
        t, k = s.t_s, s.k
        clock = Clock()
        sec = math.floor(t)
        clock.clock.sec = int(sec)
        clock.clock.nanosec = min(int(round((t - sec) * 1e9)), 999_999_999)
        self.pub_clock.publish(clock)
        a = self.tagger
        wire = encode_serialized   # the CDR bytes: publish() skips building a Python message
        self.pub_angles.publish(wire(msg_defs.ROTOR_ANGLES, t, k, s.rel_angles_rad, self.angle_ids, auth=a))
        self.pub_speeds.publish(wire(msg_defs.ROTOR_SPEEDS, t, k, s.speeds_pu, self.machine_ids, auth=a))
        self.pub_phasors.publish(wire(msg_defs.TCSC_PHASORS, t, k, s.tcsc_phasors, self.tcsc_ids, auth=a))
        if self.pub_currents is not None:
            self.pub_currents.publish(wire(msg_defs.ARMATURE_CURRENTS, t, k, [
                s.extra[key] for key in self.session.plant.armature_current_keys], self.machine_ids, auth=a))
        if self.pmu is not None:
            frames = self.pmu.frames(s)
            if frames:  # t_s = the measurement instant
                self.pub_pmu.publish(encode_pmu_frames(frames[0].t_s, k, [frame_fields(f) for f in frames], auth=a))

    def _publish_event(self, ev: GridEvent) -> None:
        # Events are tagged like the measurements but repeat a sample index, so a verifier of
        # grid/events must accept equal samples; the recorder and tcsc_analyze read them as data.
        self.pub_events.publish(encode(msg_defs.GRID_EVENTS, ev.t_s, ev.k,
                                       [msg_defs.EVENT_CODES[ev.name], ev.bus_from, ev.bus_to], auth=self.tagger))
        if ev.name == 'scenario_end':
            self._publish_diagnostics()
            self.write_trajectory()

    def _ready_to_start(self) -> bool:
        """Start when every controller listens to (some of) the measurements, or to a relay node
        that does, and the ``wait_for_nodes`` (the recorder) listen to every topic
        (``tcsc_sim.stepping.ready_to_start``); after ``start_timeout_s`` the session starts anyway."""
        pubs = [p for p in (self.pub_angles, self.pub_speeds, self.pub_phasors, self.pub_currents, self.pub_pmu)
                if p is not None]
        return start_condition(self, self.sub_cmd, pubs, self.pub_events, self.guard.watch.allow,
                               self.wait_for_nodes, self.relay_nodes)

    # -- reporting ---------------------------------------------------------------------------
    def counters(self) -> dict[str, Any]:
        c = self.session.counters()
        c.update(self.guard.watch.counters())
        c['authenticated'] = self.verifier is not None
        c['auth_rejected'] = self.auth_rejected
        if self.pmu is not None:
            c.update(self.pmu.counters())
        if self.verifier is not None:
            c.update(self.verifier.counters())
        return c

    def close(self) -> None:
        """On shutdown before the end (SIGINT/SIGTERM): keep what was simulated."""
        if not self.session.done:
            self.write_trajectory()

    def write_trajectory(self) -> None:
        if not self.trajectory_out:
            return
        path = Path(self.trajectory_out)
        path.parent.mkdir(parents=True, exist_ok=True)
        trajectory = self.session.trajectory()
        trajectory['counters'] = self.counters()
        path.write_text(json.dumps(trajectory))

    def _publish_diagnostics(self) -> None:
        c = self.counters()
        warn, error, message = diagnostic_status(c)
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), 'tcsc_simulator',
                                               self.get_fully_qualified_name(), c, level_warn=warn,
                                               message=message, level_error=error))


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: SimulatorNode(), args, done=lambda n: n.done)


if __name__ == '__main__':
    raise SystemExit(main())
