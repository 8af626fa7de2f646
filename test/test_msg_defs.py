"""The wire contract: layouts round-trip over real rclpy pub/sub; malformed arrays are rejected."""
from __future__ import annotations

import math

import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

import msg_defs
from msg_defs import MalformedMessage, decode, encode
from tcsc_ros.qos import COMMAND_QOS, EVENT_QOS, MEASUREMENT_QOS
from tcsc_ros.env import apply_network_defaults

CASES = [
    (msg_defs.ROTOR_ANGLES, np.array([-1.218, -0.981, -1.513]), (2, 3, 4)),
    (msg_defs.ROTOR_SPEEDS, np.array([1.0, 1.001, 0.999, 1.002]), (1, 2, 3, 4)),
    (msg_defs.TCSC_PHASORS, np.array([[0.977, -1.03, 0.933, -1.26]]), (1,)),
    (msg_defs.SUSCEPTANCE_CMD, np.array([0.25, -0.5]), (1, 2)),
    (msg_defs.GRID_EVENTS, np.array([1.0, 3.0, 0.0]), (1,)),
]


@pytest.mark.parametrize('spec,values,ids', CASES, ids=[c[0].kind for c in CASES])
def test_encode_decode_roundtrip(spec, values, ids):
    msg = encode(spec, 0.05, 3, values, ids)
    out = decode(spec, msg, expected_items=len(ids))
    assert out.t_s == 0.05 and out.sample == 3 and out.item_ids == ids
    np.testing.assert_array_equal(out.flat, values.reshape(-1))
    assert msg.layout.dim[0].label.split(',')[:2] == ['t_s', 'sample']


def test_labels_name_every_element():
    msg = encode(msg_defs.TCSC_PHASORS, 0.0, 0, np.zeros((2, 4)))
    assert msg.layout.dim[0].label.split(',') == [
        't_s', 'sample',
        'tcsc1_v_from_pu', 'tcsc1_theta_from_rad', 'tcsc1_v_to_pu', 'tcsc1_theta_to_rad',
        'tcsc2_v_from_pu', 'tcsc2_theta_from_rad', 'tcsc2_v_to_pu', 'tcsc2_theta_to_rad']


def _good() -> Float64MultiArray:
    return encode(msg_defs.ROTOR_ANGLES, 0.1, 6, [0.1, 0.2, 0.3], (2, 3, 4))


def _mutations():
    def wrong_length(m):
        m.data = list(m.data) + [1.0]

    def wrong_label(m):
        m.layout.dim[0].label = m.layout.dim[0].label.replace('delta_3_rad', 'omega_3_pu')

    def nan(m):
        d = list(m.data); d[3] = math.nan; m.data = d

    def inf(m):
        d = list(m.data); d[4] = math.inf; m.data = d

    def empty(m):
        m.data = []
        m.layout.dim = []

    def header_only(m):
        m.data = [0.1, 6.0]
        m.layout.dim = [MultiArrayDimension(label='t_s,sample', size=2, stride=2)]

    def two_dims(m):
        m.layout.dim = list(m.layout.dim) + [MultiArrayDimension(label='x', size=1, stride=1)]

    def fractional_sample(m):
        d = list(m.data); d[1] = 6.5; m.data = d

    def decreasing_ids(m):
        m.layout.dim[0].label = 't_s,sample,delta_3_rad,delta_2_rad,delta_4_rad'

    def offset(m):
        m.layout.data_offset = 1

    return {f.__name__: f for f in (wrong_length, wrong_label, nan, inf, empty, header_only,
                                     two_dims, fractional_sample, decreasing_ids, offset)}


@pytest.mark.parametrize('name', sorted(_mutations()))
def test_malformed_rejected(name):
    msg = _good()
    _mutations()[name](msg)
    with pytest.raises(MalformedMessage):
        decode(msg_defs.ROTOR_ANGLES, msg)


def test_wrong_item_count_and_wrong_topic_rejected():
    with pytest.raises(MalformedMessage, match='expected 4 items'):
        decode(msg_defs.ROTOR_ANGLES, _good(), expected_items=4)
    with pytest.raises(MalformedMessage, match='does not match'):
        decode(msg_defs.SUSCEPTANCE_CMD, _good())
    with pytest.raises(MalformedMessage, match='not a topic'):
        msg_defs.decode_any(_good(), 'grid/unknown')
    assert msg_defs.decode_any(_good(), '/ns/grid/rotor_angles').item_ids == (2, 3, 4)
    with pytest.raises(MalformedMessage, match='not the expected'):
        decode(msg_defs.ROTOR_ANGLES, _good(), expected_ids=(2, 3, 5))
    assert decode(msg_defs.ROTOR_ANGLES, _good(), expected_ids=(2, 3, 4)).item_ids == (2, 3, 4)


def test_encode_refuses_bad_values():
    with pytest.raises(MalformedMessage):
        encode(msg_defs.SUSCEPTANCE_CMD, 0.0, 0, [math.nan])
    with pytest.raises(MalformedMessage):
        encode(msg_defs.TCSC_PHASORS, 0.0, 0, [1.0, 2.0, 3.0])


def _padding(label: str) -> set[int]:
    """Byte offsets of the CDR alignment padding in a one-dimension Float64MultiArray (unspecified
    content: rclpy's serializer leaves it as it finds it)."""
    end_label = 4 + 8 + len(label.encode()) + 1
    after_label = end_label + (-(end_label - 4) % 4)
    start_data = after_label + 16
    return set(range(end_label, after_label)) | set(range(start_data, start_data + (-(start_data - 4) % 8)))


def _plain_message(label: str, data: list[float]) -> Float64MultiArray:
    """The message built the obvious way (the reference for encode's fast path)."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(data), stride=len(data))]
    msg.layout.data_offset = 0
    msg.data = [float(x) for x in data]
    return msg


def test_encode_fast_path_gives_the_plain_wire_bytes():
    """encode (cached labels, no per-element numpy) serializes to exactly the bytes of a message
    built element by element, on the first (uncached) and later (cached) calls, plain and
    channelled; the cached channelled path still refuses bad channels (issue 21)."""
    from rclpy.serialization import serialize_message

    def same_wire(a, b):    # outside the CDR alignment padding, whose content rclpy leaves as is
        pad = _padding(a.layout.dim[0].label)
        wa, wb = serialize_message(a), serialize_message(b)
        return len(wa) == len(wb) and all(x == y for i, (x, y) in enumerate(zip(wa, wb)) if i not in pad)

    angles = np.array([0.25, -1.5, 3.0])
    for _ in range(2):
        got = encode(msg_defs.ROTOR_ANGLES, 0.05, 3, angles, (2, 3, 4))
        ref = _plain_message('t_s,sample,delta_2_rad,delta_3_rad,delta_4_rad', [0.05, 3, *angles])
        assert same_wire(got, ref)
    blocks = [(7, [1.01, 0.2, 60.0, 0.0, 0.0], [('generator', (2,), 3.5, -0.1)]),
              (3, [0.98, -0.3, 59.9, 0.1, 0.0], [])]
    label = ('t_s,sample,pmu3_v_pu,pmu3_v_angle_rad,pmu3_freq_hz,pmu3_rocof_hz_s,pmu3_stat,'
             'pmu7_v_pu,pmu7_v_angle_rad,pmu7_freq_hz,pmu7_rocof_hz_s,pmu7_stat,pmu7_gen2_i_pu,pmu7_gen2_i_angle_rad')
    data = [1.0, 60, 0.98, -0.3, 59.9, 0.1, 0.0, 1.01, 0.2, 60.0, 0.0, 0.0, 3.5, -0.1]
    for _ in range(2):
        got = msg_defs.encode_pmu_frames(1.0, 60, blocks)
        assert same_wire(got, _plain_message(label, data))
    bad = [(7, [1.01, 0.2, 60.0, 0.0, 0.0], [('generator', (2,), math.inf, -0.1)]), blocks[1]]
    with pytest.raises(MalformedMessage, match='non-finite'):
        msg_defs.encode_pmu_frames(1.0, 60, bad)
    short = [(7, [1.01, 0.2, 60.0, 0.0, 0.0], [('gen2', 3.5)]), (3, blocks[1][1], [])]
    with pytest.raises(MalformedMessage, match='needs 2 values'):
        encode(msg_defs.PMU_FRAMES, 1.0, 60, [x for b in sorted(short) for x in b[1]], (3, 7),
               channels=[[], [('gen2', 3.5)]])
    with pytest.raises(MalformedMessage, match='angle'):
        msg_defs.encode_pmu_frames(1.0, 60, [(7, [1.01, 4.0, 60.0, 0.0, 0.0], [('generator', (2,), 3.5, -0.1)]),
                                             blocks[1]])


@pytest.mark.parametrize('spec,values,ids', CASES)
@pytest.mark.parametrize('tagged', [False, True])
def test_encode_serialized_is_the_wire_form_of_encode(spec, values, ids, tagged):
    """encode_serialized gives serialize_message(encode(...)) byte for byte outside the alignment
    padding, deserializes to the same message, and refuses what encode refuses."""
    from rclpy.serialization import deserialize_message, serialize_message

    from msg_defs.auth import Tagger

    def tagger():
        return Tagger(b'0123456789abcdef0123456789abcdef', 11) if tagged else None
    msg = encode(spec, 1.25, 75, values, ids, auth=tagger())
    ref = serialize_message(msg)
    for _ in range(2):               # the uncached, then the cached layout
        got = msg_defs.encode_serialized(spec, 1.25, 75, values, ids, auth=tagger())
        assert len(got) == len(ref)
        pad = _padding(msg.layout.dim[0].label)
        assert [b for i, b in enumerate(got) if i not in pad] == [b for i, b in enumerate(ref) if i not in pad]
        back = deserialize_message(got, Float64MultiArray)
        assert back == msg
        out = decode(spec, back, expected_items=len(ids))
        assert (out.t_s, out.sample, out.item_ids) == (1.25, 75, ids)
    bad = np.array(values, float).reshape(-1)
    bad[0] = math.nan
    with pytest.raises(MalformedMessage, match='non-finite'):
        msg_defs.encode_serialized(spec, 1.25, 75, bad, ids)
    with pytest.raises(MalformedMessage, match='item ids'):
        msg_defs.encode_serialized(spec, 1.25, 75, values, ids + (99,))


def test_encode_serialized_channelled():
    """A grid/pmu_frames message (an item with channels) in its wire form."""
    from rclpy.serialization import deserialize_message

    args = (msg_defs.PMU_FRAMES, 1.0, 60, [0.98, -0.3, 59.9, 0.1, 0.0, 1.01, 0.2, 60.0, 0.0, 0.0], (3, 7))
    channels = [[], [('gen2', 3.5, -0.1)]]
    got = deserialize_message(msg_defs.encode_serialized(*args, channels=channels), Float64MultiArray)
    assert got == encode(*args, channels=channels)
    assert got.layout.dim[0].label.endswith(',pmu7_gen2_i_pu,pmu7_gen2_i_angle_rad')


def test_topic_names_are_relative():
    for name in msg_defs.TOPICS:
        assert not name.startswith('/'), name


@pytest.mark.ros
def test_every_layout_roundtrips_over_rclpy(ros_context, executor, spin):
    """Real publisher -> subscription in one process: values, labels and sample time preserved."""
    import rclpy

    node = rclpy.create_node('contract_roundtrip', context=ros_context)
    executor.add_node(node)
    received: dict[str, list] = {spec.name: [] for spec, _, _ in CASES}
    pubs = {}
    for spec, _, _ in CASES:
        qos = EVENT_QOS if spec is msg_defs.GRID_EVENTS else (
            COMMAND_QOS if spec is msg_defs.SUSCEPTANCE_CMD else MEASUREMENT_QOS)
        node.create_subscription(Float64MultiArray, spec.name,
                                 lambda m, n=spec.name: received[n].append(m), qos)
        pubs[spec.name] = node.create_publisher(Float64MultiArray, spec.name, qos)
    assert spin(executor, lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 5.0)
    for spec, values, ids in CASES:
        pubs[spec.name].publish(encode(spec, 1.25, 75, values, ids))
    assert spin(executor, lambda: all(received.values()), 5.0)
    for spec, values, ids in CASES:
        out = decode(spec, received[spec.name][0], expected_items=len(ids))
        assert (out.t_s, out.sample, out.item_ids) == (1.25, 75, ids)
        np.testing.assert_array_equal(out.flat, values.reshape(-1))
    node.destroy_node()


def test_network_defaults_respect_user_settings():
    env = {'ROS_DOMAIN_ID': '5'}
    apply_network_defaults(env=env)
    assert env['ROS_DOMAIN_ID'] == '5' and env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    apply_network_defaults(domain_id=9, env=env)
    assert env == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'ROS_DOMAIN_ID': '9',
                   'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1'}


def test_contract_qos_is_data_and_maps_to_rclpy_profiles():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from msg_defs import qos as spec
    from msg_defs.qos import QosSpec
    from tcsc_ros import qos as ros_qos

    names = [n for n in dir(spec) if n.endswith('_QOS')]
    assert len(names) == 8
    for n in names:
        s, p = getattr(spec, n), getattr(ros_qos, n)
        assert isinstance(s, QosSpec) and p.depth == s.depth
        assert p.reliability == ReliabilityPolicy.RELIABLE
        assert p.durability == (DurabilityPolicy.TRANSIENT_LOCAL if n == 'EVENT_QOS'
                                else DurabilityPolicy.VOLATILE)
    with pytest.raises(ValueError, match='depth'):
        QosSpec(0)
    with pytest.raises(ValueError, match='reliability'):
        QosSpec(1, 'sometimes')
