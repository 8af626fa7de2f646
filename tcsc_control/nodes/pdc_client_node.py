"""``tcsc_pdc_client``: a remote IEEE C37.118.2 PMU/PDC stream published as ``grid/pmu_frames``.

:class:`tcsc_control.c37118.client.PdcClient` connects to ``host``:``port`` (default
127.0.0.1:4712), requests the CFG-2, turns data on and decodes the data frames; reconnects with
exponential back-off.  Each CFG-2 is bound to the case placement
(:meth:`tcsc_control.c37118.mapping.StreamLayout.bind`: stations mapped to the case PMUs by name,
by IDCODE (``match_by``) or by ``station_map`` entries ``REMOTE=pmuN``, where REMOTE is a station
name or an IDCODE); a configuration that does not match the case is refused with the list of
mismatches (logged as an error, counted, retried after the back-off).  Each data frame becomes
one ``grid/pmu_frames`` message on ``frames_topic`` with the sample index of its time stamp
(``soc_epoch``): the estimator and the controllers run on it unchanged.  Blocks flagged absent or
with non-finite values are left out (the estimator counts the PMU missing); frames off the
control-sample grid are counted and dropped.  Data is turned on only once the publisher has
matched its listeners and the ``wait_for_nodes`` (the recorder, the estimator) among them, up to
``start_timeout_s``; the log line ``configuration accepted`` follows that wait.

Publishing happens in the client's I/O thread (rclpy publishers may be used from any thread).
With ``auth_key_file`` the messages are tagged with ``auth_nonce`` (the run's nonce, which the
C37.118.2 stream cannot carry: it must be given).
"""
from __future__ import annotations

import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

import msg_defs
from msg_defs import MalformedMessage, encode_pmu_frames
from tcsc_control.nodes.pmu_server_node import declare_stream_parameters, layout_from_parameters
from tcsc_ros.qos import DIAGNOSTICS_QOS, MEASUREMENT_PUB_QOS
from tcsc_ros.runtime import NodeConfigError, Throttle, check_choice, diagnostic_array, run_node, write_stats
from tcsc_sim.nodes.grid_params import (declare_grid_parameters, declare_pmu_parameters,
                                        float_param, int_param, plant_from_parameters)
from tcsc_sim.stepping import audience_ready


def parse_station_map(entries: list[str]) -> dict[str, str]:
    """``['REMOTE=pmuN', ...]`` -> {REMOTE: pmuN} (NodeConfigError for a malformed entry)."""
    out: dict[str, str] = {}
    for e in entries:
        if not e.strip():
            continue
        remote, sep, pmu = e.partition('=')
        if not sep or not remote.strip() or not pmu.strip():
            raise NodeConfigError(f'station_map entry {e!r}: expected REMOTE=pmuN (REMOTE a station '
                                  'name or an IDCODE)')
        if remote.strip() in out:
            raise NodeConfigError(f'station_map names {remote.strip()!r} twice')
        out[remote.strip()] = pmu.strip()
    return out


class PdcClientNode(Node):
    """The C37.118.2 client over ROS 2. kwargs go to Node (context=, parameter_overrides=, ...)."""

    def __init__(self, node_name: str = 'tcsc_pdc_client', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        d = ParameterDescriptor
        declare_grid_parameters(self)
        declare_pmu_parameters(self)
        declare_stream_parameters(self)
        self.declare_parameter('frames_topic', msg_defs.PMU_FRAMES.name, d(
            description='where the received frames are published (grid/pmu_frames layout)'))
        self.declare_parameter('host', '127.0.0.1', d(description='the PMU/PDC to connect to'))
        self.declare_parameter('port', 4712, int_param('its TCP port', 1, 65535))
        self.declare_parameter('station_map', [''], d(
            description="REMOTE=pmuN entries (REMOTE: station name or IDCODE); [''] = none"))
        self.declare_parameter('match_by', 'name', d(description='unmapped stations by: name | idcode'))
        self.declare_parameter('connect_timeout_s', 2.0, float_param('TCP connect timeout (s)', 0.01, 600.0))
        self.declare_parameter('handshake_timeout_s', 5.0, float_param('wait for the CFG-2 (s)', 0.01, 600.0))
        self.declare_parameter('data_timeout_s', 10.0, float_param(
            'reconnect after this long without a data frame (s)', 0.01, 86400.0))
        self.declare_parameter('backoff_initial_s', 0.5, float_param('first reconnect delay (s)', 0.01, 600.0))
        self.declare_parameter('backoff_max_s', 30.0, float_param('longest reconnect delay (s)', 0.01, 3600.0))
        self.declare_parameter('backoff_factor', 2.0, float_param('delay growth per failure', 1.0, 10.0))
        self.declare_parameter('auth_key_file', '', d(description='tag the published frames (HMAC key file)'))
        self.declare_parameter('auth_nonce', 0, int_param('the run nonce for the tags (required with a key)',
                                                          0, 2**53 - 1))
        self.declare_parameter('wait_for_nodes', [''], d(
            description="turn data on only once these nodes (e.g. tcsc_recorder) and every "
                        "discovered listener of frames_topic are matched; [''] = none"))
        self.declare_parameter('start_timeout_s', 30.0, float_param(
            'after this long waiting for wait_for_nodes, turn data on anyway (s)', 0.0, 3600.0))
        self.declare_parameter('stats_out', '', d(description='write the counters (JSON) here on close'))
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        self.tagger = None
        if p('auth_key_file'):
            from msg_defs.auth import KeyFileError, Tagger, load_key_file

            if not p('auth_nonce'):
                raise NodeConfigError('auth_key_file needs auth_nonce (the run nonce cannot travel '
                                      'in a C37.118.2 stream)')
            try:
                self.tagger = Tagger(load_key_file(p('auth_key_file')), int(p('auth_nonce')))
            except KeyFileError as exc:
                raise NodeConfigError(str(exc)) from exc
        self.stats_out = p('stats_out')
        self.wait_for_nodes = {n.strip().lstrip('/') for n in p('wait_for_nodes') if n.strip()}
        self.start_timeout_s = float(p('start_timeout_s'))
        self._closing = threading.Event()
        self.plant = plant_from_parameters(self)
        self.layout = layout_from_parameters(self, self.plant)
        self.station_map = parse_station_map(list(p('station_map')))
        self.match_by = check_choice('match_by', p('match_by'), ('name', 'idcode'))
        self.pub = self.create_publisher(Float64MultiArray, p('frames_topic'), MEASUREMENT_PUB_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, msg_defs.DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self.counts = {'data_frames': 0, 'published': 0, 'off_grid': 0, 'absent_blocks': 0,
                       'unpublishable': 0, 'duplicates': 0}
        self.binding = None
        self.last_k = -1
        self._lock = threading.Lock()
        self._throttle = Throttle(2.0)
        from tcsc_control.c37118.client import ClientOptions, PdcClient

        try:
            self.client = PdcClient(ClientOptions(
                host=p('host'), port=p('port'), idcode=p('stream_idcode'),
                connect_timeout_s=p('connect_timeout_s'), handshake_timeout_s=p('handshake_timeout_s'),
                data_timeout_s=p('data_timeout_s'), backoff_initial_s=p('backoff_initial_s'),
                backoff_max_s=p('backoff_max_s'), backoff_factor=p('backoff_factor')),
                self._on_data, self._on_config, log=self._log)
        except ValueError as exc:
            raise NodeConfigError(str(exc)) from exc
        self.create_timer(1.0, self._publish_diagnostics)
        self.client.start()
        self.get_logger().info(
            f'C37.118.2 client of {p("host")}:{p("port")} (stream IDCODE {self.layout.idcode}): PMUs '
            f'{[s.name for s in self.layout.stations]} at {self.layout.rate_fps} fps to {self.pub.topic_name}')

    def _log(self, level: str, text: str) -> None:
        log = self.get_logger()
        if level == 'error':
            log.error(text)
        elif level == 'warning':
            log.warning(text)
        else:
            log.info(text)

    # -- the client's thread -------------------------------------------------------------------
    def _on_config(self, cfg) -> None:
        binding = self.layout.bind(cfg, self.station_map, self.match_by)   # ConfigMismatch: refused
        with self._lock:
            self.binding = binding
        self._wait_for_audience()
        msg = (f'configuration accepted: stream IDCODE {cfg.idcode}, '
               f'{[f"{s.name}<-{cfg.pmus[i].station_name}" for s, i, _ in binding.slots]}')
        if binding.ignored:
            msg += f'; remote blocks not in the case, ignored: {list(binding.ignored)}'
        self.get_logger().info(msg)

    def _wait_for_audience(self) -> None:
        """Hold data-on (the client's thread returns from ``on_config`` only then) until the frames
        publisher has matched every discovered listener and ``wait_for_nodes`` listen
        (``tcsc_sim.stepping.audience_ready``): a RELIABLE VOLATILE writer sends a late-matching
        reader nothing of what came before, so a recorder that matched late lost the first frames."""
        deadline = time.monotonic() + self.start_timeout_s
        while not self._closing.is_set():
            try:
                infos = self.get_subscriptions_info_by_topic(self.pub.topic_name)
                names = {i.node_name for i in infos}
                if audience_ready(names, len(infos), self.pub.get_subscription_count(), self.wait_for_nodes):
                    return
            except Exception:  # noqa: BLE001 - the node is shutting down
                return
            if time.monotonic() > deadline:
                self.get_logger().warning(
                    f'turning data on without {sorted(self.wait_for_nodes - names)} matched on '
                    f'{self.pub.topic_name} after start_timeout_s {self.start_timeout_s:g} s')
                return
            time.sleep(0.02)

    def _on_data(self, frame, cfg) -> None:
        from tcsc_control.c37118.mapping import MappingError

        with self._lock:
            binding = self.binding
            self.counts['data_frames'] += 1
            try:
                k, t_s, blocks, absent = binding.blocks(frame)
            except MappingError as exc:
                self.counts['off_grid'] += 1
                if self._throttle():
                    self.get_logger().warning(f'data frame dropped: {exc}')
                return
            self.counts['absent_blocks'] += len(absent)
            if k <= self.last_k:
                self.counts['duplicates'] += 1      # passed on: the estimator answers or ignores
            self.last_k = max(self.last_k, k)
            if not blocks:
                return
            try:
                msg = encode_pmu_frames(t_s, k, blocks)
                if self.tagger is not None:
                    msg = self.tagger.tag(msg_defs.PMU_FRAMES, msg)
            except MalformedMessage as exc:
                self.counts['unpublishable'] += 1
                if self._throttle():
                    self.get_logger().warning(f'data frame not publishable: {exc}')
                return
            self.pub.publish(msg)
            self.counts['published'] += 1

    # -- reporting -----------------------------------------------------------------------------
    def counters(self) -> dict[str, Any]:
        c = dict(self.counts)
        c.update({f'client_{k}': v for k, v in self.client.stats().items()})
        return c

    def _publish_diagnostics(self) -> None:
        c = self.counters()
        warn = bool(c['off_grid'] or c['unpublishable'] or c.get('client_malformed')
                    or c.get('client_config_refused') or self.client.state != 'streaming')
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), self.get_name(),
                                               self.get_fully_qualified_name(), c, level_warn=warn,
                                               level_error=bool(c.get('client_config_refused')),
                                               message=f'{self.client.state}: {self.client.last_error}'
                                               if self.client.last_error else self.client.state))

    def close(self) -> None:
        self._closing.set()
        self.client.stop()
        write_stats(self.stats_out, {'counters': self.counters()})

    def destroy_node(self) -> None:
        self._closing.set()
        self.client.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: PdcClientNode(), args)


if __name__ == '__main__':
    raise SystemExit(main())
