"""Controller nodes: measurements in (msg_defs), one core Controller call per sample, command out.

The node subscribes to the measurement topics its controller feeds back (``measurement_parts``),
hands each decoded message to a :class:`tcsc_control.sample_assembly.SampleAssembler` (sample k
from its parts; out-of-order, duplicate and new-run rules there), calls
``controller.compute(sample)`` for every completed sample and publishes ``tcsc/susceptance_cmd``
tagged with the same t_s and k. The Chapter 4 controllers telemeter the relative rotor angles only
(Section 4.10); the STC node what its ``signals`` name.

Bad input and faults (documented behaviour):
* a malformed or non-finite message, or one naming other machines/TCSCs, is rejected by
  msg_defs.decode, counted and logged (throttled); no command is produced for it (the simulator
  holds the last command until its deadline, then its watchdog applies);
* a new run of the plant (sample 0 again) resets the controller (``restarts``);
* an exception in the controller, a non-finite or wrongly sized command, or (when
  ``step_budget_ms`` > 0) a step slower than the budget publishes the fallback: nominal
  compensation u = 0, counted (``fallbacks``) and reported in diagnostics.
Security (issue 17; tcsc_ros.guard): the publishers of every consumed topic are checked against
``allowed_publishers`` (an unlisted one: an ``intrusion_alarm`` on ``grid/events``, an ERROR on
``/diagnostics``, ``intrusions``, a log line with node, namespace and GID); two different copies of
one measurement sample are a ``measurement_conflict``. While threatened, ``on_intrusion`` decides
the command published: ``nominal`` (u = 0), ``hold`` (the last command before the threat) or
``alarm`` (as computed); counted ``overridden``. With ``auth_key_file`` the measurements must be
authenticated (msg_defs.auth) and the commands are tagged with the run's nonce.
The design data (case, post-fault topology, limits: a tcsc_sim.plant.PlantDescription) come from
the same case/scenario parameters as the simulator's; the plant state only ever comes over the wire.
"""
from __future__ import annotations

import math
import time
from typing import Any, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

import msg_defs
from msg_defs import MalformedMessage, decode, encode, encode_serialized
from msg_defs.auth import AuthenticationError, Tagger, Verifier
from tcsc_ros.guard import NodeGuard, declare_security_parameters, load_auth
from tcsc_ros.intrusion import Alarm
from tcsc_ros.qos import COMMAND_PUB_QOS, DIAGNOSTICS_QOS, EVENT_QOS, MEASUREMENT_QOS
from tcsc_ros.runtime import NodeConfigError, Throttle, check_choice, diagnostic_array, write_stats
from tcsc_sim.routines.latency import StepTimer
from tcsc_control.sample_assembly import SampleAssembler
from tcsc_sim.sample import Sample
from tcsc_sim.nodes.grid_params import declare_grid_parameters, float_param, plant_from_parameters

#: The nodes of the package that publish measurements (the default allow-list).
DEFAULT_MEASUREMENT_PUBLISHERS = ('tcsc_simulator', 'tcsc_channel', 'tcsc_state_estimator')
_PART_SPECS = {'angles': msg_defs.ROTOR_ANGLES, 'speeds': msg_defs.ROTOR_SPEEDS,
               'phasors': msg_defs.TCSC_PHASORS, 'currents': msg_defs.ARMATURE_CURRENTS}


class ControllerNode(Node):
    """Generic controller node; subclasses declare their controller parameters.

    ``policies`` are registry names (tcsc_control.registry) this node may run.
    ``controller_params()`` maps the node's parameters to the factory's keyword arguments.
    kwargs go to Node (context=, parameter_overrides=, ...).
    """

    policies: Sequence[str] = ('none',)
    default_policy = 'none'

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        d = ParameterDescriptor
        declare_grid_parameters(self)  # the design model's case and post-fault topology
        self.declare_parameter('policy', self.default_policy, d(description=f'one of {list(self.policies)}'))
        self.declare_parameter('step_budget_ms', 0.0,
                               float_param('publish the fallback if a step takes longer (0 = no budget)', 0.0, 1e4))
        self.declare_parameter('stats_out', '', d(description='write step-time statistics (JSON) here on close'))
        self.declare_parameter('conflict_hold_samples', 30, ParameterDescriptor(
            description='samples the on_intrusion policy stays engaged after a measurement conflict'))
        declare_security_parameters(self, DEFAULT_MEASUREMENT_PUBLISHERS)
        self.declare_controller_parameters()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        key, nonce = load_auth(self)
        self.verifier = Verifier(key, nonce) if key is not None else None
        self.tagger = Tagger(key, nonce or 0) if key is not None else None
        self.auth_rejected = 0

        p = self.get_parameter
        self.policy = check_choice('policy', p('policy').value, self.policies)
        self.step_budget_ms = float(p('step_budget_ms').value)
        self.stats_out = p('stats_out').value
        self.plant = plant_from_parameters(self)
        self.controller = self._build_controller()
        self.n_tcsc = self.plant.n_tcsc

        self.pub_cmd = self.create_publisher(Float64MultiArray, msg_defs.SUSCEPTANCE_CMD.name, COMMAND_PUB_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, msg_defs.DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self.pub_events = self.create_publisher(Float64MultiArray, msg_defs.GRID_EVENTS.name, EVENT_QOS)
        self.assembler = SampleAssembler(self.measurement_parts(), self.plant, on_restart=self._on_restart,
                                         on_conflict=self._on_conflict)
        self._subs: dict[str, Any] = {}
        for part in self.assembler.parts:
            spec = _PART_SPECS[part]
            self._subs[part] = self.create_subscription(
                Float64MultiArray, spec.name, lambda m, part=part, spec=spec: self._on_part(part, spec, m),
                MEASUREMENT_QOS)
        self.on_intrusion = check_choice('on_intrusion', p('on_intrusion').value, ('alarm', 'nominal', 'hold'))
        self.conflict_hold_samples = int(p('conflict_hold_samples').value)
        self.guard = NodeGuard(self, list(self._subs.values()), self._on_alarm, self._on_threat)
        self.guard.policy.authenticated = self.verifier is not None
        self._threat_external = False
        self._conflict_until = -1
        self._threat_on = False
        self._hold_u = np.zeros(self.plant.n_tcsc)
        self.overridden = 0
        self._last_sample_k = -1
        self.fallbacks = 0
        self.over_budget = 0
        self.last_fallback_reason = ''
        self.timer = StepTimer()
        self._log_throttle = Throttle(2.0)
        self._last_diag: dict[str, Any] = {}
        self._diag_stale = False
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(f'policy {self.policy!r} on case {p("case").value!r}')

    # -- subclass hooks ----------------------------------------------------------------------
    def declare_controller_parameters(self) -> None:
        """Declare the controller's own parameters (with descriptors and ranges)."""

    def controller_params(self) -> dict[str, Any]:
        """Keyword arguments for the registry factory of ``self.policy``."""
        return {}

    def measurement_parts(self) -> tuple[str, ...]:
        """The measurement topics a sample is assembled from (subset of _PART_SPECS); the
        Sample fields of the others are NaN. Default: angles, speeds and TCSC phasors."""
        return ('angles', 'speeds', 'phasors')

    # -- construction ------------------------------------------------------------------------
    def _build_controller(self):
        """The registry's controller for ``self.plant`` (NodeConfigError on bad parameters)."""
        from tcsc_control.registry import make_controller

        try:
            controller = make_controller(self.policy, self.plant, **self.controller_params())
        except ValueError as exc:  # ControllerConfigError
            raise NodeConfigError(str(exc)) from exc
        controller.reset()
        return controller

    def _on_set_parameters(self, params) -> SetParametersResult:
        if not hasattr(self, 'controller'):
            return SetParametersResult(successful=True)
        for prm in params:
            if prm.name == 'step_budget_ms':
                if not (isinstance(prm.value, float) and 0.0 <= prm.value <= 1e4):
                    return SetParametersResult(successful=False, reason='step_budget_ms must be in [0, 1e4]')
                continue
            return SetParametersResult(successful=False,
                                       reason=f'{prm.name} can only be set at start-up (restart the node)')
        for prm in params:
            self.step_budget_ms = float(prm.value)
        return SetParametersResult(successful=True)

    # -- measurement path --------------------------------------------------------------------
    rejected = property(lambda self: self.assembler.rejected)
    out_of_order = property(lambda self: self.assembler.out_of_order)
    duplicates = property(lambda self: self.assembler.duplicates)
    restarts = property(lambda self: self.assembler.restarts)

    def _on_part(self, part: str, spec: msg_defs.TopicSpec, msg: Float64MultiArray) -> None:
        if part not in self.assembler.parts:
            return  # not a topic this controller feeds back (the node does not subscribe to it)
        sub = self._subs.get(part)
        if sub is not None:
            self.guard.poke(sub)
        try:
            if self.verifier is not None:
                arr = self.verifier.verify(spec, msg, expected_ids=self.assembler.expected_ids[part])
            else:
                arr = decode(spec, msg, expected_ids=self.assembler.expected_ids[part])
        except AuthenticationError as exc:
            self.auth_rejected += 1
            self.assembler.reject()
            if self._log_throttle():
                self.get_logger().warning(f'rejected measurement ({self.rejected} so far, '
                                          f'{self.auth_rejected} unauthenticated): {exc}')
            return
        except MalformedMessage as exc:
            self.assembler.reject()
            if self._log_throttle():
                self.get_logger().warning(f'rejected measurement ({self.rejected} so far): {exc}')
            return
        sample = self.assembler.add(part, arr)
        if sample is not None:
            self._compute(sample)

    # -- intrusion ---------------------------------------------------------------------------
    def _event(self, name: str, topic: str, count: int) -> None:
        k = max(self._last_sample_k, 0)
        self.pub_events.publish(encode(msg_defs.GRID_EVENTS, k * self.plant.h_s, k,
                                       [msg_defs.EVENT_CODES[name], msg_defs.TOPIC_NUMBERS.get(topic, 0), count],
                                       auth=self._tagger()))

    def _contract_name(self, topic: str) -> str:
        for name in msg_defs.TOPICS:
            if topic == name or topic.endswith('/' + name):
                return name
        return topic

    def _on_alarm(self, alarm: Alarm) -> None:
        name = self._contract_name(alarm.topic)
        if alarm.kind == 'cleared':
            self.get_logger().warning(alarm.text)
            self._event('intrusion_cleared', name, self.guard.watch.offenders())
        else:
            self.get_logger().error(f'{alarm.text}; on_intrusion={self.on_intrusion}')
            self._event('intrusion_alarm', name, self.guard.watch.offenders())
        self._publish_diagnostics()

    def _on_threat(self, suspicious: bool) -> None:
        self._threat_external = self.guard.policy.engaged(suspicious, False)

    def _on_conflict(self, part: str, k: int) -> None:
        first = self._conflict_until < k
        self._conflict_until = max(self._conflict_until, k + self.conflict_hold_samples)
        if self._log_throttle():
            self.get_logger().error(f'CONFLICT: two different {part} for sample {k} '
                                    f'({self.assembler.conflicts} so far); on_intrusion={self.on_intrusion}')
        if first:
            self._event('measurement_conflict', _PART_SPECS[part].name, 2)

    def _threat_engaged(self, k: int) -> bool:
        if self.on_intrusion == 'alarm':
            return False
        on = self._threat_external or k <= self._conflict_until
        if on and not self._threat_on:
            self._hold_u = np.asarray(self.assembler.last_u, dtype=float).copy()
        self._threat_on = on
        return on

    def _tagger(self):
        if self.tagger is None:
            return None
        if self.verifier.nonce is not None:
            self.tagger.nonce = self.verifier.nonce
        return self.tagger

    def _on_restart(self, previous: int) -> None:
        self._conflict_until = -1
        self.controller.reset()
        self.get_logger().info(f'sample 0 after sample {previous}: new run, controller reset')

    def _compute(self, sample: Sample) -> None:
        k, t_s = sample.k, sample.t_s
        t0 = time.perf_counter()
        reason = ''
        try:
            u = np.asarray(self.controller.compute(sample), dtype=float).reshape(-1)
            if u.size != self.n_tcsc or not np.all(np.isfinite(u)):
                reason = f'controller returned {u.tolist()} (need {self.n_tcsc} finite values)'
        except Exception as exc:  # noqa: BLE001 — a node never dies on a controller step
            reason = f'controller step failed: {type(exc).__name__}: {exc}'
        ms = (time.perf_counter() - t0) * 1e3
        self.timer.add(ms)
        if not reason and self.step_budget_ms > 0 and ms > self.step_budget_ms:
            self.over_budget += 1
            reason = f'step took {ms:.2f} ms > budget {self.step_budget_ms:.2f} ms'
        if reason:
            self.fallbacks += 1
            self.last_fallback_reason = reason
            u = np.zeros(self.n_tcsc)
            if self._log_throttle():
                self.get_logger().warning(f'sample {k}: {reason}; publishing nominal compensation')
        u = np.clip(u, self.plant.u_min, self.plant.u_max)
        self._last_sample_k = k
        if self._threat_engaged(k):
            self.overridden += 1
            u = self._hold_u.copy() if self.on_intrusion == 'hold' else np.zeros(self.n_tcsc)
        self.assembler.last_u = u
        self.pub_cmd.publish(encode_serialized(msg_defs.SUSCEPTANCE_CMD, t_s, k, u, auth=self._tagger()))
        self._diag_stale = True   # read when reported (1 Hz), not copied every sample (issue 21)

    def _controller_diagnostics(self) -> dict[str, Any]:
        """The controller's diagnostics of its last step."""
        if self._diag_stale:
            self._diag_stale = False
            try:
                self._last_diag = dict(self.controller.diagnostics())
            except Exception:  # noqa: BLE001
                self._last_diag = {}
        return self._last_diag

    # -- reporting ---------------------------------------------------------------------------
    def counters(self) -> dict[str, Any]:
        a = self.assembler
        out: dict[str, Any] = {'policy': self.policy, 'last_sample': a.last_k, 'rejected': a.rejected,
                               'out_of_order': a.out_of_order, 'duplicates': a.duplicates,
                               'fallbacks': self.fallbacks, 'over_budget': self.over_budget,
                               'restarts': a.restarts, 'last_fallback_reason': self.last_fallback_reason,
                               'conflicts': a.conflicts, 'overridden': self.overridden,
                               'on_intrusion': self.on_intrusion, 'threat_engaged': self._threat_on,
                               'authenticated': self.verifier is not None, 'auth_rejected': self.auth_rejected}
        out.update(self.guard.watch.counters())
        if self.verifier is not None:
            out.update(self.verifier.counters())
        out.update({f'step_{k}': v for k, v in self.timer.stats().items()})
        for key, value in self._controller_diagnostics().items():
            if isinstance(value, (int, float, str, bool)) and not (isinstance(value, float) and not math.isfinite(value)):
                out[f'ctrl_{key}'] = value
        return out

    def _publish_diagnostics(self) -> None:
        c = self.counters()
        warn = bool(self.rejected or self.fallbacks)
        error = bool(c['intrusion_active'] or c['intrusions'] or c['conflicts'] or c['threat_engaged'])
        message = (f"INTRUSION/CONFLICT ({c['intrusions']} intruders, {c['conflicts']} conflicts; "
                   f"on_intrusion={self.on_intrusion}): {c['last_alarm']}" if error else 'ok')
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), self.get_name(),
                                               self.get_fully_qualified_name(), c, level_warn=warn,
                                               level_error=error, message=message))

    def close(self) -> None:
        write_stats(self.stats_out, {'counters': self.counters(), 'step_times_ms': self.timer.values()})
