"""``tcsc_simulator``: the grid simulator as a ROS 2 node (thin: the physics is tcsc_sim's Simulator).

Publishes every control sample on the msg_defs topics and ``/clock``; applies the susceptance command
(zero-order hold, clamped to the TCSC range by the Simulator, clamps counted).

Modes
* ``lockstep``: publish sample k, wait for the command naming sample k (or until ``command_timeout_s``
  of wall time, then hold the last valid command and count a miss), then advance. Deterministic.
* ``realtime``: samples advance on the wall clock every h / ``realtime_factor``; the latest valid
  command is applied when it arrives (a late command still applies, a stale one — older than the
  last applied — is ignored and counted).
Watchdog: after ``watchdog_samples`` consecutive samples without a valid command the TCSC returns to
nominal compensation (u = 0); a ``watchdog_nominal`` event is published once.
The run ends at the scenario duration with a ``scenario_end`` event; the node then reports done and
its console script exits.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray
from diagnostic_msgs.msg import DiagnosticArray

import msg_defs
from msg_defs import MalformedMessage, decode, encode
from msg_defs.qos import CLOCK_PUB_QOS, COMMAND_QOS, DIAGNOSTICS_QOS, EVENT_QOS, MEASUREMENT_PUB_QOS
from tcsc_ros.runtime import StepTimer, Throttle, check_choice, diagnostic_array, run_node
from tcsc_sim.sample import Sample
from tcsc_sim.nodes.grid_params import declare_grid_parameters, float_param, int_param, simulator_from_parameters

MODES = ('lockstep', 'realtime')


class SimulatorNode(Node):
    """The plant over ROS 2. kwargs go to Node (context=, parameter_overrides=, ...)."""

    def __init__(self, node_name: str = 'tcsc_simulator', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        d = ParameterDescriptor
        declare_grid_parameters(self)
        self.declare_parameter('mode', 'lockstep', d(description='lockstep | realtime'))
        self.declare_parameter('command_timeout_s', 2.0,
                               float_param('lockstep: wall time to wait for a command', 0.001, 60.0))
        self.declare_parameter('watchdog_samples', 30,
                               int_param('samples without a valid command before nominal compensation', 1, 10**9))
        self.declare_parameter('realtime_factor', 1.0, float_param('realtime: simulated/wall speed', 0.01, 100.0))
        self.declare_parameter('start_timeout_s', 10.0,
                               float_param('wait this long (wall) for a command publisher before starting', 0.0, 600.0))
        self.declare_parameter('trajectory_out', '', d(description='write the run (JSON) here at the end'))
        self.declare_parameter('wait_for_nodes', [''], d(
            description='names of nodes (e.g. the recorder) that must subscribe to every measurement '
                        'and event topic before sample 0 is published'))
        self.add_on_set_parameters_callback(self._on_set_parameters)

        p = self.get_parameter
        self.mode = check_choice('mode', p('mode').value, MODES)
        self.sim = simulator_from_parameters(self)
        scenario = self.scenario = self.sim.scenario
        self.duration_s = float(scenario.duration_s)
        self.n_samples = int(round(self.duration_s / self.sim.h_s))
        self.command_timeout_s = float(p('command_timeout_s').value)
        self.watchdog_samples = int(p('watchdog_samples').value)
        self.realtime_factor = float(p('realtime_factor').value)
        self.start_timeout_s = float(p('start_timeout_s').value)
        self.trajectory_out = p('trajectory_out').value
        self.wait_for_nodes = {n.strip().lstrip('/') for n in p('wait_for_nodes').value if n.strip()}
        self.machine_ids = tuple(self.sim.machine_ids)
        self.tcsc_ids = tuple(range(1, self.sim.n_tcsc + 1))

        self.pub_angles = self.create_publisher(Float64MultiArray, msg_defs.ROTOR_ANGLES.name, MEASUREMENT_PUB_QOS)
        self.pub_speeds = self.create_publisher(Float64MultiArray, msg_defs.ROTOR_SPEEDS.name, MEASUREMENT_PUB_QOS)
        self.pub_phasors = self.create_publisher(Float64MultiArray, msg_defs.TCSC_PHASORS.name, MEASUREMENT_PUB_QOS)
        self.pub_events = self.create_publisher(Float64MultiArray, msg_defs.GRID_EVENTS.name, EVENT_QOS)
        self.pub_clock = self.create_publisher(Clock, msg_defs.CLOCK_TOPIC, CLOCK_PUB_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, msg_defs.DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self.sub_cmd = self.create_subscription(Float64MultiArray, msg_defs.SUSCEPTANCE_CMD.name,
                                                self._on_command, COMMAND_QOS)

        # Counters reported in diagnostics and in the trajectory file.
        self.rejected = 0
        self.stale = 0
        self.missed = 0          # lockstep: command deadline passed; realtime: samples published late
        self.late = 0            # realtime: no new command by the next sample
        self.watchdog_trips = 0
        self._log_throttle = Throttle(2.0)
        self._held_u = np.zeros(self.sim.n_tcsc)
        self._last_cmd_sample = -1
        self._samples_without_cmd = 0
        self._watchdog_active = False
        self._pending_cmd: tuple[int, np.ndarray] | None = None
        self.done = False
        self.started = False
        self._t_wall_start = time.monotonic()
        self._t_wait = 0.0
        self._history: list[dict[str, Any]] = []
        self.latency = StepTimer()          # measurement publish -> command arrival (wall ms)
        self.period = StepTimer()           # realtime: wall interval between samples (ms)
        self._t_published: dict[int, float] = {}
        self._t_last_tick: float | None = None
        self._lost_published = False
        self.lost_synchronism_at_s: float | None = None

        self.sample = self.sim.reset()
        # Machines whose relative angle is published: all but the reference machine, or (SMIB:
        # the reference is the infinite bus) the machine itself.
        self.angle_ids = self.machine_ids[len(self.machine_ids) - self.sample.rel_angles_rad.size:]
        self._current_keys = self._armature_current_keys(self.sample)
        self.pub_currents = (self.create_publisher(Float64MultiArray, msg_defs.ARMATURE_CURRENTS.name,
                                                   MEASUREMENT_PUB_QOS) if self._current_keys else None)
        self._pending_events = scenario.switching_events()
        self.start_retries = 0
        self._ready_since: float | None = None
        if self.mode == 'lockstep':
            self._timer = self.create_timer(0.005, self._lockstep_tick)
        else:
            self._timer = self.create_timer(self.sim.h_s / self.realtime_factor, self._realtime_tick)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(
            f'{self.mode} simulation of {p("case").value!r}: {self.n_samples} samples of '
            f'{self.sim.h_s * 1e3:.3f} ms, scenario {self.scenario.to_dict()}')

    # -- parameters -------------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        runtime = {'command_timeout_s', 'watchdog_samples'}
        for prm in params:
            if hasattr(self, 'sim') and prm.name not in runtime:
                return SetParametersResult(successful=False,
                                           reason=f'{prm.name} can only be set at start-up')
            if prm.name == 'mode' and prm.value not in MODES:
                return SetParametersResult(successful=False, reason=f'mode must be one of {MODES}')
        for prm in params:
            if prm.name == 'command_timeout_s' and hasattr(self, 'sim'):
                self.command_timeout_s = float(prm.value)
            elif prm.name == 'watchdog_samples' and hasattr(self, 'sim'):
                self.watchdog_samples = int(prm.value)
        return SetParametersResult(successful=True)

    # -- command path ------------------------------------------------------------------------
    def _on_command(self, msg: Float64MultiArray) -> None:
        try:
            cmd = decode(msg_defs.SUSCEPTANCE_CMD, msg, expected_items=self.sim.n_tcsc,
                         expected_ids=self.tcsc_ids)
        except MalformedMessage as exc:
            self.rejected += 1
            if self._log_throttle():
                self.get_logger().warning(f'rejected command ({self.rejected} so far): {exc}')
            return
        if cmd.sample <= self._last_cmd_sample:
            self.stale += 1
            return
        if cmd.sample > self.sample.k:
            self.rejected += 1
            if self._log_throttle():
                self.get_logger().warning(f'rejected command for future sample {cmd.sample} '
                                          f'(current sample {self.sample.k})')
            return
        t_pub = self._t_published.pop(cmd.sample, None)
        if t_pub is not None:
            self.latency.add((time.monotonic() - t_pub) * 1e3)
        self._pending_cmd = (cmd.sample, cmd.flat.copy())
        if self.mode == 'lockstep' and self.started and not self.done and self._take_command(self.sample.k):
            self._watchdog(True)
            self._advance()

    def _take_command(self, for_sample: int | None) -> bool:
        """Adopt the pending command (lockstep: only if it names ``for_sample``)."""
        if self._pending_cmd is None:
            return False
        k, u = self._pending_cmd
        if for_sample is not None and k != for_sample:
            if k < for_sample:
                self.stale += 1
                self._pending_cmd = None
            return False
        self._pending_cmd = None
        self._last_cmd_sample = k
        self._held_u = u
        self._samples_without_cmd = 0
        if self._watchdog_active:
            self._watchdog_active = False
            self.get_logger().info('valid commands again: watchdog released')
        return True

    def _watchdog(self, got_command: bool) -> None:
        if got_command:
            return
        self._samples_without_cmd += 1
        if self._samples_without_cmd >= self.watchdog_samples and not self._watchdog_active:
            self._watchdog_active = True
            self.watchdog_trips += 1
            self._held_u = np.zeros(self.sim.n_tcsc)
            self._publish_event('watchdog_nominal')
            self.get_logger().warning(
                f'no valid command for {self._samples_without_cmd} samples: nominal compensation (u = 0)')

    # -- sample path -------------------------------------------------------------------------
    def _publish_sample(self, s: Sample) -> None:
        t, k = s.t_s, s.k
        clock = Clock()
        sec = math.floor(t)
        clock.clock.sec = int(sec)
        clock.clock.nanosec = min(int(round((t - sec) * 1e9)), 999_999_999)
        self.pub_clock.publish(clock)
        self.pub_angles.publish(encode(msg_defs.ROTOR_ANGLES, t, k, s.rel_angles_rad, self.angle_ids))
        self.pub_speeds.publish(encode(msg_defs.ROTOR_SPEEDS, t, k, s.speeds_pu, self.machine_ids))
        self.pub_phasors.publish(encode(msg_defs.TCSC_PHASORS, t, k, s.tcsc_phasors, self.tcsc_ids))
        if self.pub_currents is not None:
            self.pub_currents.publish(encode(msg_defs.ARMATURE_CURRENTS, t, k,
                                             [s.extra[key] for key in self._current_keys], self.machine_ids))
        if s.lost_synchronism and not self._lost_published:
            self._lost_published = True
            self.lost_synchronism_at_s = t
            self._publish_event('lost_synchronism')
        self._t_published[k] = time.monotonic()
        if len(self._t_published) > 256:
            self._t_published.pop(min(self._t_published))
        if self.trajectory_out:
            self._history.append({'k': k, 't_s': t, 'rel_angles_rad': s.rel_angles_rad.tolist(),
                                  'speeds_pu': s.speeds_pu.tolist(), 'u_pu': s.u_pu.tolist(),
                                  'tcsc_phasors': np.asarray(s.tcsc_phasors).tolist()})

    def _armature_current_keys(self, s: Sample) -> list[str]:
        """Sample.extra keys of the armature currents (detailed plants), in machine order, or []."""
        if len(self.machine_ids) == 1 and 'It_pu' in s.extra:
            return ['It_pu']
        keys = [f'It_pu_{m}' for m in self.machine_ids]
        return keys if all(k in s.extra for k in keys) else []

    def _publish_scenario_events(self, t_from: float, t_to: float) -> None:
        """Events taking effect in [t_from, t_to) (the interval being simulated), stamped with
        their own time and the index of the sample that starts the interval."""
        while self._pending_events and self._pending_events[0][0] < t_to - 1e-12:
            t_ev, name, a, b = self._pending_events.pop(0)
            self._publish_event(name, a, b, t_s=max(t_ev, t_from))

    def _publish_event(self, name: str, bus_from: int = 0, bus_to: int = 0, t_s: float | None = None) -> None:
        self.pub_events.publish(encode(msg_defs.GRID_EVENTS, self.sample.t_s if t_s is None else t_s,
                                       self.sample.k, [msg_defs.EVENT_CODES[name], bus_from, bus_to]))

    def _ready_to_start(self) -> bool:
        """Start when every node publishing the command listens to (some of) the measurements.

        Checking the graph (not just "some subscriber") avoids publishing sample 0 before the
        controller has matched, e.g. when the recorder was discovered first; nodes named in
        ``wait_for_nodes`` (the scenario runner names the recorder) must listen to every
        measurement and event topic. Every discovered listener must be matched. After
        ``start_timeout_s`` the run starts anyway (the watchdog then handles a missing controller).
        """
        if time.monotonic() - self._t_wall_start > self.start_timeout_s:
            return True
        commanders = {(i.node_namespace, i.node_name)
                      for i in self.get_publishers_info_by_topic(self.sub_cmd.topic_name)}
        if not commanders or self.sub_cmd.get_publisher_count() < len(commanders):
            return False
        listening_commanders: set = set()
        for pub in (self.pub_angles, self.pub_speeds, self.pub_phasors, self.pub_currents, self.pub_events):
            if pub is None:
                continue
            listeners = {(i.node_namespace, i.node_name)
                         for i in self.get_subscriptions_info_by_topic(pub.topic_name)}
            if pub.get_subscription_count() < len(listeners):
                return False  # discovered but not matched yet
            if pub is not self.pub_events:
                listening_commanders |= commanders & listeners
            if not self.wait_for_nodes <= {n for _, n in listeners}:
                return False
        # every commanding node listens to the measurements it needs (at least one topic)
        return listening_commanders == commanders

    def _start(self) -> None:
        self.started = True
        self._t_wall_start = time.monotonic()
        self._publish_sample(self.sample)
        self._t_wait = time.monotonic()

    def _advance(self) -> None:
        self._publish_scenario_events(self.sample.t_s, self.sample.t_s + self.sim.h_s)
        self.sample = self.sim.step(self._held_u)
        if self.sample.k >= self.n_samples:
            self._publish_sample(self.sample)
            self._finish()
            return
        self._publish_sample(self.sample)
        self._t_wait = time.monotonic()

    def _waiting_to_start(self) -> bool:
        """True while the run has not started (starting it once the graph has been ready for
        0.2 s, so that both ends of every match are set up) or is over."""
        if self.done:
            return True
        if not self.started:
            now = time.monotonic()
            if not self._ready_to_start():
                self._ready_since = None
            elif self._ready_since is None:
                self._ready_since = now
            elif now - self._ready_since >= 0.2 or now - self._t_wall_start > self.start_timeout_s:
                self._start()
            return True
        return False

    def _lockstep_tick(self) -> None:
        """Start-up and the command deadline; a timely command advances from _on_command."""
        if self._waiting_to_start():
            return
        if time.monotonic() - self._t_wait >= self.command_timeout_s:
            if self.sample.k == 0 and self.start_retries < 3:
                # A command publisher matched in the graph may still miss a VOLATILE sample 0.
                self.start_retries += 1
                self._history.clear()
                self._publish_sample(self.sample)
                self._t_wait = time.monotonic()
                return
            self.missed += 1
            if self._log_throttle():
                self.get_logger().warning(
                    f'no command for sample {self.sample.k} within {self.command_timeout_s} s '
                    f'({self.missed} missed): holding the last command')
            self._watchdog(False)
            self._advance()

    def _realtime_tick(self) -> None:
        if self._waiting_to_start():
            return
        now = time.monotonic()
        if self._t_last_tick is not None:
            self.period.add((now - self._t_last_tick) * 1e3)
        self._t_last_tick = now
        # The plant follows the wall clock: rclpy timers skip (not queue) missed periods, so a late
        # tick advances every sample that is due, holding the command; the extra ones are counted
        # as missed (their measurements went out late).
        due = int((now - self._t_wall_start) * self.realtime_factor / self.sim.h_s + 1e-9)
        steps = max(1, due - self.sample.k)
        self.missed += steps - 1
        for _ in range(steps):
            got = self._take_command(None)
            if not got:
                self.late += 1
            self._watchdog(got)
            self._advance()
            if self.done:
                return

    def _finish(self) -> None:
        self.done = True
        self._publish_event('scenario_end')
        self._publish_diagnostics()
        self.get_logger().info(
            f'scenario finished at t = {self.sample.t_s:.3f} s after {time.monotonic() - self._t_wall_start:.2f} s '
            f'wall; missed {self.missed}, rejected {self.rejected}, stale {self.stale}, '
            f'clamped {self.sim.clamped_commands}, watchdog trips {self.watchdog_trips}')
        self.write_trajectory()

    def counters(self) -> dict[str, Any]:
        return {'samples': self.sample.k, 'sim_time_s': self.sample.t_s, 'missed': self.missed, 'late': self.late,
                'rejected': self.rejected, 'stale': self.stale,
                'clamped': int(self.sim.clamped_commands), 'watchdog_trips': self.watchdog_trips,
                'start_retries': self.start_retries, 'finished': self.done,
                'watchdog_active': self._watchdog_active, 'mode': self.mode,
                'lost_synchronism_at_s': self.lost_synchronism_at_s,
                'u_min_pu': [float(x) for x in np.asarray(self.sim.u_min).reshape(-1)],
                'u_max_pu': [float(x) for x in np.asarray(self.sim.u_max).reshape(-1)],
                'wall_time_s': time.monotonic() - self._t_wall_start,
                **{f'latency_{k}': v for k, v in self.latency.stats().items()},
                **({f'period_{k}': v for k, v in self.period.stats().items()} if self.mode == 'realtime' else {})}

    def close(self) -> None:
        """On shutdown before the end (SIGINT/SIGTERM): keep what was simulated."""
        if not self.done:
            self.write_trajectory()

    def write_trajectory(self) -> None:
        if not self.trajectory_out:
            return
        path = Path(self.trajectory_out)
        path.parent.mkdir(parents=True, exist_ok=True)
        out = {'counters': self.counters(), 'h_s': self.sim.h_s, 'machine_ids': list(self.machine_ids),
               'angle_ids': list(self.angle_ids),
               'u_min': np.asarray(self.sim.u_min).tolist(), 'u_max': np.asarray(self.sim.u_max).tolist(),
               'scenario': self.scenario.to_dict(), 'samples': self._history}
        path.write_text(json.dumps(out))

    def _publish_diagnostics(self) -> None:
        c = self.counters()
        warn = bool(c['missed'] or c['rejected'] or c['watchdog_active'])
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), 'tcsc_simulator',
                                               self.get_fully_qualified_name(), c, level_warn=warn,
                                               message='watchdog: nominal compensation'
                                               if c['watchdog_active'] else 'ok'))


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: SimulatorNode(), args, done=lambda n: n.done)


if __name__ == '__main__':
    raise SystemExit(main())
