"""tcsc_pmu_server and tcsc_pdc_client nodes: grid/pmu_frames -> C37.118.2 over loopback TCP ->
grid/pmu_frames, in one process (real rclpy pub/sub, real sockets on 127.0.0.1)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

import msg_defs
from tcsc_ros.qos import MEASUREMENT_QOS

pytestmark = pytest.mark.ros

SCENARIO = {'case': 'four_machine', 'fault_bus': 3, 'fault_cycles': 3.0, 'duration_s': 1.0}
SIM_TOPIC = 'sim/grid/pmu_frames'


def _params(d: dict) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in d.items()]


def _messages(n: int):
    from tcsc_sim.events import Scenario
    from tcsc_sim.measurement.stream import PmuStream, frame_fields
    from tcsc_sim.simulator import make_simulator

    sim = make_simulator('four_machine', Scenario.from_options(fault_bus=3, fault_cycles=3.0, duration_s=1.0))
    s = sim.reset()
    stream = PmuStream(sim)
    out = []
    for _ in range(n):
        out.append(msg_defs.encode_pmu_frames(s.t_s, s.k, [frame_fields(f) for f in stream.frames(s)]))
        s = sim.step(np.full(sim.n_tcsc, -0.1))
    return out


@pytest.fixture
def pair(ros_context, executor, spin):
    import rclpy
    from tcsc_control.nodes.pdc_client_node import PdcClientNode
    from tcsc_control.nodes.pmu_server_node import PmuServerNode

    made = []

    def make(server: dict | None = None, client: dict | None = None):
        srv = PmuServerNode(context=ros_context, parameter_overrides=_params(dict(
            SCENARIO, port=0, frames_topic=SIM_TOPIC, allowed_publishers=['*'], **(server or {}))))
        cl = PdcClientNode(context=ros_context, parameter_overrides=_params(dict(
            SCENARIO, port=srv.address[1], backoff_initial_s=0.05, backoff_max_s=0.2, **(client or {}))))
        tester = rclpy.create_node('pmu_tester', context=ros_context)
        got: list = []
        tester.create_subscription(Float64MultiArray, msg_defs.PMU_FRAMES.name, got.append, MEASUREMENT_QOS)
        pub = tester.create_publisher(Float64MultiArray, SIM_TOPIC, MEASUREMENT_QOS)
        for n in (srv, cl, tester):
            executor.add_node(n)
        made.extend([srv, cl, tester])
        return srv, cl, pub, got

    yield make
    for n in made:
        executor.remove_node(n)
        n.destroy_node()


def test_frames_survive_the_c37118_hop(pair, executor, spin):
    srv, cl, pub, got = pair()
    assert spin(executor, lambda: srv.server.streaming_clients() == 1 and pub.get_subscription_count() > 0
                and cl.pub.get_subscription_count() > 0, 10.0)
    sent = _messages(30)
    for i, m in enumerate(sent):            # the topic's QoS keeps the last 10: pace it
        pub.publish(m)
        spin(executor, lambda: len(got) > i, 2.0)
    assert spin(executor, lambda: len(got) == 30, 10.0), (len(got), srv.counters(), cl.counters())
    for a, b in zip(sent, got):
        x, y = msg_defs.decode(msg_defs.PMU_FRAMES, a), msg_defs.decode(msg_defs.PMU_FRAMES, b)
        assert x.sample == y.sample and x.t_s == y.t_s
        assert list(x.item_ids) == list(y.item_ids)
        np.testing.assert_allclose(y.values, x.values, rtol=1e-6, atol=1e-6)   # IEEE single
        for cx, cy in zip(x.channels, y.channels):
            assert [c[0] for c in cx] == [c[0] for c in cy]
            for u, v in zip(cx, cy):
                assert v[1] == pytest.approx(u[1], rel=1e-6, abs=1e-7)
                assert abs(math.remainder(v[2] - u[2], 2 * math.pi)) < 1e-6
    assert spin(executor, lambda: cl.client.header is not None, 5.0)   # requested after the first frame
    c, s = cl.counters(), srv.counters()
    assert s['served'] == 30 and s['rejected'] == 0 and s['frames_sent'] == 30 and s['dropped'] == 0
    assert c['published'] == 30 and c['off_grid'] == 0 and c['client_malformed'] == 0
    assert c['client_configs'] == 1 and c['client_headers'] == 1
    assert cl.client.header.text.startswith("tcsc_wac four_machine PMUs pmu1,pmu2,pmu3,pmu4,pmu7")


def test_client_turns_data_on_only_for_a_matched_audience(pair, ros_context, executor, spin):
    """wait_for_nodes: no data-on (so no frame lost to a reader that matched late) until the named
    listener is matched; after start_timeout_s data goes on anyway, with a warning."""
    import time

    import rclpy

    srv, cl, pub, got = pair(client={'wait_for_nodes': ['late_listener'], 'start_timeout_s': 30.0})
    t_end = time.monotonic() + 1.5
    spin(executor, lambda: time.monotonic() > t_end, 3.0)
    assert cl.client.state == 'configuring' and srv.server.streaming_clients() == 0
    late = rclpy.create_node('late_listener', context=ros_context)
    try:
        late.create_subscription(Float64MultiArray, msg_defs.PMU_FRAMES.name, lambda m: None, MEASUREMENT_QOS)
        executor.add_node(late)
        assert spin(executor, lambda: srv.server.streaming_clients() == 1, 10.0), cl.client.state
        assert cl.pub.get_subscription_count() == 2
    finally:
        executor.remove_node(late)
        late.destroy_node()
    srv2, cl2, _, _ = pair(client={'wait_for_nodes': ['nobody'], 'start_timeout_s': 0.3})
    assert spin(executor, lambda: srv2.server.streaming_clients() == 1, 10.0), cl2.client.state


def test_server_counts_what_it_cannot_serve_and_a_missing_pmu_is_absent(pair, executor, spin):
    srv, cl, pub, got = pair()
    assert spin(executor, lambda: srv.server.streaming_clients() == 1 and pub.get_subscription_count() > 0
                and cl.pub.get_subscription_count() > 0, 10.0)
    m = _messages(2)
    arr = msg_defs.decode(msg_defs.PMU_FRAMES, m[0])
    wrong = [(bus, head, cur[:1]) for bus, head, cur in msg_defs.pmu_blocks(arr)]   # pmu3 lost a current
    pub.publish(msg_defs.encode_pmu_frames(arr.t_s, arr.sample, wrong))
    arr = msg_defs.decode(msg_defs.PMU_FRAMES, m[1])
    blocks = [b for b in msg_defs.pmu_blocks(arr) if b[0] != 4]
    pub.publish(msg_defs.encode_pmu_frames(arr.t_s, arr.sample, blocks))
    assert spin(executor, lambda: len(got) == 1 and srv.counts['rejected'] == 1, 10.0), (srv.counters(), cl.counters())
    y = msg_defs.decode(msg_defs.PMU_FRAMES, got[0])
    assert list(y.item_ids) == [1, 2, 3, 7] and y.sample == 1
    assert cl.counts['absent_blocks'] == 1


def test_a_value_the_integer_format_cannot_carry_is_rejected_not_fatal(pair, executor, spin):
    srv, cl, pub, got = pair(server={'phasor_format': 'int', 'freq_format': 'int'},
                             client={'phasor_format': 'int', 'freq_format': 'int'})
    assert spin(executor, lambda: srv.server.streaming_clients() == 1 and pub.get_subscription_count() > 0
                and cl.pub.get_subscription_count() > 0, 10.0)
    m = _messages(2)
    arr = msg_defs.decode(msg_defs.PMU_FRAMES, m[0])
    blocks = msg_defs.pmu_blocks(arr)
    bus, head, cur = blocks[0]
    blocks[0] = (bus, head[:3] + [500.0] + head[4:], cur)     # ROCOF 500 Hz/s: beyond +-327.67
    pub.publish(msg_defs.encode_pmu_frames(arr.t_s, arr.sample, blocks))
    assert spin(executor, lambda: srv.counts['rejected'] == 1, 10.0)
    pub.publish(m[1])                                          # and the next one is served
    assert spin(executor, lambda: len(got) == 1, 10.0)
    assert msg_defs.decode(msg_defs.PMU_FRAMES, got[0]).sample == 1


def test_client_refuses_a_stream_that_does_not_match_its_case(pair, executor, spin):
    srv, cl, pub, got = pair(client={'pmu_rate_fps': 30.0})
    assert spin(executor, lambda: cl.client.counters['config_refused'] >= 1, 10.0)
    assert 'DATA_RATE 60, the case expects 30 frames/s' in cl.client.last_error
    assert srv.server.streaming_clients() == 0
    assert cl.counters()['client_state'] in ('backoff', 'connecting', 'configuring')


def test_client_maps_stations_by_idcode_or_station_map(pair, executor, spin):
    srv, cl, pub, got = pair(client={'match_by': 'idcode', 'pmu_placement': 'terminals'})
    assert spin(executor, lambda: srv.server.streaming_clients() == 1, 10.0)
    assert cl.binding.ignored == ("'pmu7' (IDCODE 7)",)
    from tcsc_control.nodes.pdc_client_node import parse_station_map
    from tcsc_ros.runtime import NodeConfigError

    assert parse_station_map(['SUB 1=pmu1', '7=pmu7', '']) == {'SUB 1': 'pmu1', '7': 'pmu7'}
    with pytest.raises(NodeConfigError, match='REMOTE=pmuN'):
        parse_station_map(['pmu1'])


def test_bad_parameters_are_refused(ros_context):
    from tcsc_control.nodes.pdc_client_node import PdcClientNode
    from tcsc_control.nodes.pmu_server_node import PmuServerNode
    from tcsc_ros.runtime import NodeConfigError

    with pytest.raises(NodeConfigError, match='phasor_format'):
        PmuServerNode(context=ros_context, parameter_overrides=_params(dict(SCENARIO, port=0, phasor_format='double')))
    with pytest.raises(NodeConfigError, match='auth_nonce'):
        PdcClientNode(context=ros_context, parameter_overrides=_params(dict(SCENARIO, auth_key_file='/nonexistent')))
