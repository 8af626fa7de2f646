"""``tcsc_pmu_server``: the simulator's ``grid/pmu_frames`` served as an IEEE C37.118.2 PMU/PDC (TCP).

Subscribes to ``frames_topic`` (default ``grid/pmu_frames``), translates each message into one
C37.118.2 data frame (:class:`tcsc_control.c37118.mapping.StreamLayout`: one PMU block per case
PMU, IDCODE = bus number, station name = PMU name) and hands it to
:class:`tcsc_control.c37118.server.PmuServer`, which serves it to every connected PDC whose data
are on (``bind_address`` default 127.0.0.1, ``port`` default 4712).  The case, placement and
reporting rate come from the same grid and ``pmu_*`` parameters as the simulator and the
estimator.  Messages that cannot be translated are counted and logged at a throttled rate.
Diagnostics once a second: the server's counters (clients, frames sent, drops, malformed input,
timeouts) and its frame latency (publish -> last byte accepted by the socket).

C37.118.2 has no authentication or encryption: outside loopback, run it inside a VPN or IPsec
tunnel (docs/c37118.md).
"""
from __future__ import annotations

import ipaddress
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

import msg_defs
from msg_defs import MalformedMessage, decode, pmu_blocks
from msg_defs.auth import AuthenticationError, Verifier
from tcsc_ros.guard import NodeGuard, declare_security_parameters, load_auth
from tcsc_ros.qos import DIAGNOSTICS_QOS, MEASUREMENT_QOS
from tcsc_ros.runtime import NodeConfigError, Throttle, check_choice, diagnostic_array, run_node, write_stats
from tcsc_sim.nodes.grid_params import (declare_grid_parameters, declare_pmu_parameters,
                                        float_param, int_param, plant_from_parameters,
                                        pmu_options_from_parameters)

DEFAULT_PUBLISHERS = ('tcsc_simulator', 'tcsc_channel')


def declare_stream_parameters(node) -> None:
    """The C37.118.2 stream layout (shared by the server and the client node)."""
    from tcsc_control.c37118 import mapping as m

    d = ParameterDescriptor
    node.declare_parameter('stream_idcode', m.DEFAULT_STREAM_IDCODE, int_param(
        'IDCODE of the C37.118.2 stream (the PMU blocks: their bus numbers)', 1, 65534))
    node.declare_parameter('phasor_format', 'float', d(description='float | int (16-bit, PHUNIT scaled)'))
    node.declare_parameter('phasor_notation', 'polar', d(description='polar | rectangular'))
    node.declare_parameter('freq_format', 'float', d(description='FREQ/DFREQ: float | int'))
    node.declare_parameter('base_kv', m.DEFAULT_BASE_KV, float_param(
        'base voltage (kV, line-to-line) of buses whose case base_kv is 0', 1e-3, 1e4))
    node.declare_parameter('base_mva', m.DEFAULT_BASE_MVA, float_param('system base (MVA)', 1e-3, 1e6))
    node.declare_parameter('soc_epoch', m.DEFAULT_SOC_EPOCH, int_param(
        'UNIX second of sample 0 (SOC = soc_epoch + t_s)', 0, 2**32 - 1))
    node.declare_parameter('time_base', m.DEFAULT_TIME_BASE, int_param('TIME_BASE (FRACSEC units per s)',
                                                                      1, 0xFFFFFF))


def layout_from_parameters(node, plant):
    """The StreamLayout the node's parameters describe (NodeConfigError naming the problem)."""
    from tcsc_control.c37118.mapping import StreamLayout, data_format
    from tcsc_sim.measurement.stream import reporting_decimation

    p = lambda name: node.get_parameter(name).value  # noqa: E731
    opts = pmu_options_from_parameters(node, plant.case)
    try:
        m = reporting_decimation(plant.h_s, opts['rate_fps'])
        fmt = data_format(check_choice('phasor_format', p('phasor_format'), ('float', 'int')),
                          check_choice('phasor_notation', p('phasor_notation'), ('polar', 'rectangular')),
                          check_choice('freq_format', p('freq_format'), ('float', 'int')))
        return StreamLayout.from_case(plant.case, opts['placement'], rate_fps=round(1.0 / (m * plant.h_s), 9),
                                      h_s=plant.h_s, idcode=p('stream_idcode'), fmt=fmt,
                                      base_kv=p('base_kv'), base_mva=p('base_mva'),
                                      soc_epoch=p('soc_epoch'), time_base=p('time_base'))
    except ValueError as exc:
        raise NodeConfigError(str(exc)) from exc


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == 'localhost'


class PmuServerNode(Node):
    """The C37.118.2 server over ROS 2. kwargs go to Node (context=, parameter_overrides=, ...)."""

    def __init__(self, node_name: str = 'tcsc_pmu_server', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        d = ParameterDescriptor
        declare_grid_parameters(self)
        declare_pmu_parameters(self)
        declare_stream_parameters(self)
        self.declare_parameter('frames_topic', msg_defs.PMU_FRAMES.name, d(
            description='the grid/pmu_frames topic served'))
        self.declare_parameter('bind_address', '127.0.0.1', d(
            description='listen address (C37.118.2 is unauthenticated: loopback unless tunnelled)'))
        self.declare_parameter('port', 4712, int_param('TCP port (0 = ephemeral)', 0, 65535))
        self.declare_parameter('max_clients', 8, int_param('simultaneous PDC connections', 1, 1024))
        self.declare_parameter('handshake_timeout_s', 10.0, float_param(
            'a client must send a command frame within this time (s)', 0.01, 86400.0))
        self.declare_parameter('idle_timeout_s', 120.0, float_param(
            'close a connection without progress for this long (s)', 0.01, 86400.0))
        self.declare_parameter('queue_frames', 256, int_param('per-client queue (frames)', 1, 1_000_000))
        self.declare_parameter('queue_bytes', 1 << 20, int_param('per-client queue (bytes)', 1 << 16, 1 << 30))
        self.declare_parameter('strict_idcode', False, d(
            description='ignore commands addressed to another IDCODE (default: honour, count)'))
        self.declare_parameter('header', '', d(description="header frame text ('' = a description)"))
        self.declare_parameter('stats_out', '', d(description='write the counters (JSON) here on close'))
        declare_security_parameters(self, DEFAULT_PUBLISHERS)
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        key, nonce = load_auth(self)
        self.verifier = Verifier(key, nonce) if key is not None else None
        self.stats_out = p('stats_out')
        self.plant = plant_from_parameters(self)
        self.layout = layout_from_parameters(self, self.plant)
        from tcsc_control.c37118.server import PmuServer, ServerOptions

        self.config = self.layout.config()
        host = p('bind_address')
        header = p('header') or (f'tcsc_wac {p("case")} PMUs '
                                 f'{",".join(s.name for s in self.layout.stations)} at '
                                 f'{self.layout.rate_fps} fps')
        self._last_time = self.config.time
        try:
            self.server = PmuServer(self.config, ServerOptions(
                host=host, port=p('port'), max_clients=p('max_clients'),
                handshake_timeout_s=p('handshake_timeout_s'), idle_timeout_s=p('idle_timeout_s'),
                queue_frames=p('queue_frames'), queue_bytes=p('queue_bytes'),
                strict_idcode=p('strict_idcode')), header=header[:60000], log=self._log,
                config_time=lambda: self._last_time)
            self.address = self.server.start()
        except (ValueError, OSError) as exc:
            raise NodeConfigError(str(exc)) from exc
        if not is_loopback(host):
            self.get_logger().warning(
                f'C37.118.2 server bound to {host}: the protocol has no authentication or '
                'encryption; expose it only inside a VPN or IPsec tunnel (docs/c37118.md)')
        self.counts = {'messages': 0, 'served': 0, 'rejected': 0, 'unknown_pmus': 0, 'withheld': 0}
        self._throttle = Throttle(2.0)
        self.sub = self.create_subscription(Float64MultiArray, p('frames_topic'), self._on_frames,
                                            MEASUREMENT_QOS)
        self.guard = NodeGuard(self, [self.sub], self._on_alarm, lambda suspicious: None)
        self.guard.policy.authenticated = self.verifier is not None
        self.pub_diag = self.create_publisher(DiagnosticArray, msg_defs.DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS)
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(
            f'C37.118.2 server on {self.address[0]}:{self.address[1]}: stream IDCODE '
            f'{self.layout.idcode}, PMUs {[s.name for s in self.layout.stations]} '
            f'(IDCODEs {[s.idcode for s in self.layout.stations]}) at {self.layout.rate_fps} fps, '
            f'from {self.sub.topic_name}')

    def _log(self, level: str, text: str) -> None:
        log = self.get_logger()
        if level == 'error':
            log.error(text)
        elif level == 'warning':
            log.warning(text)
        else:
            log.info(text)

    def _reject(self, text: str) -> None:
        self.counts['rejected'] += 1
        if self._throttle():
            self.get_logger().warning(f'frames not served ({self.counts["rejected"]} so far): {text}')

    def _on_frames(self, msg: Float64MultiArray) -> None:
        from tcsc_control.c37118.mapping import MappingError

        self.guard.poke(self.sub)
        self.counts['messages'] += 1
        try:
            arr = (self.verifier.verify(msg_defs.PMU_FRAMES, msg) if self.verifier is not None
                   else decode(msg_defs.PMU_FRAMES, msg))
            frame, unknown = self.layout.data_frame(arr.t_s, pmu_blocks(arr), self.config)
        except (AuthenticationError, MalformedMessage, MappingError) as exc:
            self._reject(str(exc))
            return
        if unknown:
            self.counts['unknown_pmus'] += len(unknown)
            if self._throttle():
                self.get_logger().warning(f'PMUs at buses {unknown} are not in the served layout')
        self._last_time = frame.time
        if self.guard.policy.engaged(self.guard.suspicious, False):
            self.counts['withheld'] += 1       # an unlisted publisher on the served topic
            return
        try:
            self.server.publish(frame)
        except ValueError as exc:              # a value the configured format cannot carry
            self._reject(f'{exc} (FORMAT {self.layout.format})')
            return
        self.counts['served'] += 1

    def _on_alarm(self, alarm) -> None:
        self.get_logger().error(alarm.text)

    def counters(self) -> dict[str, Any]:
        c = dict(self.counts)
        c.update(self.server.stats())
        c.update(self.guard.watch.counters())
        c.update(address=f'{self.address[0]}:{self.address[1]}', authenticated=self.verifier is not None)
        return c

    def _publish_diagnostics(self) -> None:
        c = self.counters()
        warn = bool(c['rejected'] or c['dropped'] or c['malformed'])
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(), self.get_name(),
                                               self.get_fully_qualified_name(), c, level_warn=warn,
                                               level_error=bool(c.get('intrusions')),
                                               message=f'{c["streaming_clients"]} PDCs streaming'))

    def close(self) -> None:
        self.server.stop()
        write_stats(self.stats_out, {'counters': self.counters()})

    def destroy_node(self) -> None:
        self.server.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: PmuServerNode(), args)


if __name__ == '__main__':
    raise SystemExit(main())
