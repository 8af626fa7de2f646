"""Property-based fuzzing of the wire contract and of every node's message callback.

Random Float64MultiArray messages — near-valid ones with one mutation (labels, sizes, offsets,
extra dimensions, truncation, NaN/Inf/huge values, wrong item counts) and fully random ones — go
into msg_defs.decode/decode_any and into the callbacks of the simulator node (command), the
controller node (three measurement topics) and the tcsc_channel relay (measurements and command,
both modes). Properties: no exception other than MalformedMessage escapes a decoder, none at all
escapes a callback, and a callback counts exactly one rejection per message decode rejects.
Fixed example counts, derandomized (same examples every run), no deadline (the box is loaded).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

import msg_defs
from msg_defs import MalformedMessage, decode, decode_any, encode

SPECS = list(msg_defs.TOPICS.values())
FUZZ = settings(max_examples=300, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
NODE_FUZZ = settings(FUZZ, max_examples=150)
UINT32 = st.integers(0, 2**32 - 1)
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)
NICE_FLOAT = st.one_of(st.floats(-10, 10), st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, 1e15]),
                       ANY_FLOAT)
LABEL_TEXT = st.text(alphabet='abcdefghijklmnopqrstuvwxyz_,0123456789{} -', max_size=60)
MUTATIONS = ('none', 'nan', 'inf', 'huge', 'size', 'stride', 'offset', 'extra_dim', 'no_dim', 'truncate',
             'extend', 'label_text', 'swap_header', 'item_order', 'item_zero', 'sample_fraction',
             'sample_negative', 'wrong_template', 'duplicate_label')


def _valid_parts(draw, spec, ids=None, k_max=10**9):
    if ids is None:
        n_items = draw(st.integers(1, 5))
        ids = sorted(draw(st.sets(st.integers(1, 40), min_size=n_items, max_size=n_items)))
    n_items = len(ids)
    if spec is msg_defs.PMU_FRAMES:   # a PMU block: V >= 0, |angle| <= pi, f > 0, STAT an integer
        values = []
        for _ in ids:
            values += [draw(st.floats(0, 2)), draw(st.floats(-math.pi, math.pi)), draw(st.floats(1, 100)),
                       draw(st.floats(-1e3, 1e3)),
                       float(draw(st.sampled_from([0, msg_defs.PMU_STAT_INVALID, msg_defs.PMU_STAT_UNSYNC, 65535])))]
    else:
        values = draw(st.lists(st.floats(-1e6, 1e6), min_size=n_items * spec.width, max_size=n_items * spec.width))
    t_s = draw(st.floats(0, 1e5))
    k = draw(st.integers(0, k_max))
    return list(ids), values, t_s, k


PMU_CHANNEL_NAMES = st.sampled_from(['gen1', 'gen3', 'gen12', 'line3_7_1', 'line1_5_1', 'line7_8_A2'])


def _channels(draw, spec, ids):
    """Metered currents per item of a topic with channels (None for the others)."""
    if not spec.channel_labels:
        return None
    return [[(name, draw(st.floats(0, 50)), draw(st.floats(-math.pi, math.pi)))
             for name in draw(st.lists(PMU_CHANNEL_NAMES, max_size=3, unique=True))] for _ in ids]


def _n_channel_values(arr) -> int:
    return sum(len(ch) - 1 for row in arr.channels for ch in row)


@st.composite
def near_valid(draw, spec=None, ids=None, k_max=10**9, p_clean=0.0):
    """A valid message of ``spec`` (drawn if None; items ``ids`` if given, sample index <= k_max)
    with one random mutation, or none with probability ``p_clean``."""
    spec = spec or draw(st.sampled_from(SPECS))
    ids, values, t_s, k = _valid_parts(draw, spec, ids, k_max)
    msg = encode(spec, t_s, k, values, ids, channels=_channels(draw, spec, ids))
    data = list(msg.data)
    dim = msg.layout.dim[0]
    labels = dim.label.split(',')
    clean = p_clean > 0 and draw(st.floats(0, 1)) < p_clean
    m = 'none' if clean else draw(st.sampled_from(MUTATIONS))
    pos = draw(st.integers(0, len(data) - 1))
    if m == 'nan':
        data[pos] = math.nan
    elif m == 'inf':
        data[pos] = draw(st.sampled_from([math.inf, -math.inf]))
    elif m == 'huge':
        data[pos] = draw(st.sampled_from([1e308, -1e308, 1.7976931348623157e308, 1e300]))
    elif m == 'size':
        dim.size = draw(UINT32)
    elif m == 'stride':
        dim.stride = draw(UINT32)
    elif m == 'offset':
        msg.layout.data_offset = draw(st.integers(1, 2**32 - 1))
    elif m == 'extra_dim':
        msg.layout.dim = [dim, MultiArrayDimension(label=draw(LABEL_TEXT), size=draw(UINT32), stride=draw(UINT32))]
    elif m == 'no_dim':
        msg.layout.dim = []
    elif m == 'truncate':
        data = data[:pos]
    elif m == 'extend':
        data = data + draw(st.lists(NICE_FLOAT, min_size=1, max_size=4))
    elif m == 'label_text':
        dim.label = draw(LABEL_TEXT)
    elif m == 'swap_header':
        labels[0], labels[1] = labels[1], labels[0]
        dim.label = ','.join(labels)
    elif m == 'item_order' and len(ids) > 1:
        labels[2:2 + spec.width], labels[2 + spec.width:2 + 2 * spec.width] = \
            labels[2 + spec.width:2 + 2 * spec.width], labels[2:2 + spec.width]
        dim.label = ','.join(labels)
    elif m == 'item_zero':
        labels[2] = spec.item_labels[0].format(i=0)
        dim.label = ','.join(labels)
    elif m == 'sample_fraction':
        data[1] = k + 0.5
    elif m == 'sample_negative':
        data[1] = -1.0 - k
    elif m == 'wrong_template':
        other = draw(st.sampled_from([s for s in SPECS if s is not spec]))
        labels[2] = other.item_labels[0].format(i=ids[0])
        dim.label = ','.join(labels)
    elif m == 'duplicate_label' and len(labels) > 3:
        labels[3] = labels[2]
        dim.label = ','.join(labels)
    msg.data = [float(x) for x in data]
    return msg


@st.composite
def random_msg(draw):
    """A message with random layout and data (mostly invalid)."""
    msg = Float64MultiArray()
    n_dims = draw(st.integers(0, 3))
    n = draw(st.integers(0, 24))
    msg.data = draw(st.lists(NICE_FLOAT, min_size=n, max_size=n))
    dims = []
    for _ in range(n_dims):
        size = draw(st.one_of(st.just(n), UINT32))
        dims.append(MultiArrayDimension(label=draw(LABEL_TEXT), size=size,
                                        stride=draw(st.one_of(st.just(size), UINT32))))
    msg.layout.dim = dims
    msg.layout.data_offset = draw(st.one_of(st.just(0), UINT32))
    return msg


ANY_MSG = st.one_of(near_valid(), random_msg())


def _decodes(spec, msg, expected_items=None, expected_ids=None, max_sample=None) -> bool:
    try:
        arr = decode(spec, msg, expected_items, expected_ids=expected_ids)
    except MalformedMessage:
        return False
    return max_sample is None or arr.sample <= max_sample


# -- decoders ------------------------------------------------------------------------------
@FUZZ
@given(spec=st.sampled_from(SPECS), msg=ANY_MSG, expected=st.one_of(st.none(), st.integers(0, 6)))
def test_decode_raises_only_malformed_and_accepts_only_consistent_messages(spec, msg, expected):
    try:
        arr = decode(spec, msg, expected_items=expected)
    except MalformedMessage:
        return
    assert np.all(np.isfinite(arr.values)) and math.isfinite(arr.t_s)
    assert arr.values.shape == (len(arr.item_ids), spec.width)
    assert len(msg.data) == 2 + arr.values.size + _n_channel_values(arr) and arr.sample >= 0
    assert list(arr.item_ids) == sorted(set(arr.item_ids)) and min(arr.item_ids) >= 1
    if expected is not None:
        assert len(arr.item_ids) == expected
    # what decodes re-encodes to the same message
    again = encode(spec, arr.t_s, arr.sample, arr.values, arr.item_ids, channels=arr.channels or None)
    assert list(again.data) == list(msg.data) and again.layout.dim[0].label == msg.layout.dim[0].label


@FUZZ
@given(topic=st.one_of(st.sampled_from(sorted(msg_defs.TOPICS)), LABEL_TEXT,
                       st.sampled_from(sorted(msg_defs.TOPICS)).map(lambda t: '/area1/' + t)),
       msg=ANY_MSG)
def test_decode_any_raises_only_malformed(topic, msg):
    try:
        decode_any(msg, topic)
    except MalformedMessage:
        pass


@FUZZ
@given(spec=st.sampled_from(SPECS), t_s=ANY_FLOAT, k=st.integers(0, 2**40),
       values=st.lists(NICE_FLOAT, max_size=12),
       ids=st.one_of(st.none(), st.lists(st.integers(1, 50), max_size=4)))
def test_encode_raises_only_malformed_and_round_trips(spec, t_s, k, values, ids):
    try:
        msg = encode(spec, t_s, k, values, ids)
    except MalformedMessage:
        return
    except ValueError as exc:   # np.reshape of an impossible shape is not reachable: report it
        pytest.fail(f'encode raised {type(exc).__name__}: {exc}')
    if ids is not None and (sorted(set(ids)) != list(ids)):
        # encode does not check item order; decode must then reject it
        assert not _decodes(spec, msg)
        return
    arr = decode(spec, msg)
    assert np.array_equal(arr.flat, np.asarray(values, float))


# -- node callbacks ------------------------------------------------------------------------
def _params(d: dict) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in d.items()]


SCEN = {'case': 'four_machine', 'fault_bus': 3, 'fault_cycles': 3.0, 'duration_s': 1.0}


def _fuzz_callback(callback, counter, rejects, strategy):
    """Run ``callback`` on fuzzed messages; ``counter()`` must grow by exactly one when
    ``rejects(msg)`` (what the node's documented checks refuse) and stay put otherwise."""
    seen = {'accepted': 0, 'rejected': 0}

    @NODE_FUZZ
    @given(msg=strategy)
    def run(msg):
        expected = 1 if rejects(msg) else 0
        before = counter()
        callback(msg)
        assert counter() - before == expected
        seen['rejected' if expected else 'accepted'] += 1

    run()
    # both paths are exercised (a property that only ever sees rejections proves little)
    assert seen['accepted'] >= 10 and seen['rejected'] >= 10, seen


def test_simulator_command_callback_fuzzed(ros_context):
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    node = SimulatorNode(context=ros_context, parameter_overrides=_params(dict(SCEN, start_timeout_s=600.0)))
    spec = msg_defs.SUSCEPTANCE_CMD
    try:
        # The simulator also rejects commands for other TCSCs and for samples it has not published
        # (sample 0 is the current one before the start).
        _fuzz_callback(node._on_command, lambda: node.rejected,
                       lambda m: not _decodes(spec, m, expected_ids=node.tcsc_ids, max_sample=node.sample.k),
                       st.one_of(near_valid(spec, ids=(1,), k_max=0, p_clean=0.5),
                                 near_valid(spec, ids=(1,), k_max=3, p_clean=0.5), near_valid(), random_msg()))
        assert not node.started  # nothing advanced the plant
    finally:
        node.destroy_node()


@pytest.mark.parametrize('part,spec,ids', [('angles', msg_defs.ROTOR_ANGLES, (2, 3, 4)),
                                           ('speeds', msg_defs.ROTOR_SPEEDS, (1, 2, 3, 4)),
                                           ('phasors', msg_defs.TCSC_PHASORS, (1,))])
def test_controller_measurement_callback_fuzzed(ros_context, part, spec, ids):
    from tcsc_control.nodes.controller_node import ControllerNode
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode

    if part == 'angles':  # the Chapter 4 node feeds back the rotor angles only
        node = CoordinatedControllerNode(context=ros_context, parameter_overrides=_params(dict(SCEN, policy='lqr')))
    else:                 # the generic node assembles angles, speeds and TCSC phasors
        node = ControllerNode('fuzzed_controller', context=ros_context, parameter_overrides=_params(SCEN))
    try:
        _fuzz_callback(lambda m: node._on_part(part, spec, m), lambda: node.rejected,
                       lambda m: not _decodes(spec, m, expected_ids=ids),
                       st.one_of(near_valid(spec, ids=ids, p_clean=0.5), near_valid(spec, ids=ids, p_clean=0.8),
                                 near_valid(), random_msg()))
        assert node.assembler.buffered <= 65  # bounded buffering of incomplete samples
    finally:
        node.destroy_node()


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_channel_relay_callbacks_fuzzed(ros_context, mode):
    from tcsc_control.channel.channel_node import INBOX_LIMIT, MEAS_SPECS, ChannelNode

    node = ChannelNode(context=ros_context, parameter_overrides=_params(
        {'mode': mode, 'meas_delay_samples': 1, 'meas_loss': 0.2, 'meas_duplicate': 0.1, 'meas_jitter_ms': 5.0,
         'noise_angle_rad': 0.01, 'noise_voltage_pu': 0.01}))
    try:
        # the relay forwards any well-formed contract message (the receivers check the item sets)
        for spec in MEAS_SPECS + (msg_defs.SUSCEPTANCE_CMD,):
            cb = node.on_command if spec is msg_defs.SUSCEPTANCE_CMD else (lambda m, spec=spec: node.on_measurement(spec, m))
            _fuzz_callback(cb, lambda: node.rejected, lambda m, spec=spec: not _decodes(spec, m),
                           st.one_of(near_valid(spec, p_clean=0.5), near_valid(), random_msg()))
        if mode == 'lockstep':
            assert len(node.relay.inbox) <= INBOX_LIMIT + 1 and len(node.relay.ready_frames) <= INBOX_LIMIT + 1
            assert node.forwarded == 0   # no controller side: nothing may leave in lockstep
    finally:
        node.destroy_node()


def test_estimator_pmu_callback_fuzzed(ros_context):
    """The state estimator's PMU-frame callback (issue 18): one rejection per message decode
    refuses; valid ones (any buses, STAT bits, currents) go to the estimator, never fatal."""
    from tcsc_control.nodes.estimator_node import StateEstimatorNode

    spec = msg_defs.PMU_FRAMES
    node = StateEstimatorNode(context=ros_context, parameter_overrides=_params(SCEN))
    try:
        _fuzz_callback(node._on_frames, lambda: node.session.counters['rejected'],
                       lambda m: not _decodes(spec, m),
                       st.one_of(near_valid(spec, ids=(1, 2, 3, 4, 7), p_clean=0.5), near_valid(spec, p_clean=0.5),
                                 near_valid(), random_msg()))
        assert node.session.counters['messages'] >= 10
    finally:
        node.destroy_node()


def test_stc_node_measurement_callback_fuzzed(ros_context):
    """The Chapter 5 STC node (detailed SMIB, rotor-speed feedback): same property."""
    from tcsc_control.nodes.stc_node import STCControllerNode

    spec = msg_defs.ROTOR_SPEEDS
    node = STCControllerNode(context=ros_context, parameter_overrides=_params(
        {'case': 'smib_detailed', 'fault_bus': 1, 'fault_cycles': 7.0, 'trip_line': '1-2',
         'signals': ['speed:0']}))
    try:
        _fuzz_callback(lambda m: node._on_part('speeds', spec, m), lambda: node.rejected,
                       lambda m: not _decodes(spec, m, expected_ids=(1,)),
                       st.one_of(near_valid(spec, ids=(1,), p_clean=0.5), near_valid(spec, ids=(1,), p_clean=0.8),
                                 near_valid(), random_msg()))
    finally:
        node.destroy_node()


def test_authenticated_callbacks_fuzzed(ros_context, tmp_path):
    """With auth_key_file set, the simulator's command callback and a controller's measurement
    callback count exactly one rejection per message that msg_defs.auth.Verifier refuses (tagged
    near-valid messages, their mutations, untagged and random ones)."""
    import copy

    from msg_defs.auth import Tagger, Verifier, load_key_file, write_key_file
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    key_file = str(write_key_file(tmp_path / 'key'))
    key = load_key_file(key_file)
    auth = {'auth_key_file': key_file, 'auth_nonce': 4242}

    counter = [0]

    @st.composite
    def tagged(draw, spec, ids, k_max):
        msg = draw(near_valid(spec, ids=ids, k_max=0, p_clean=1.0))
        if k_max > 0:   # increasing samples, so that freshness does not reject nearly everything
            counter[0] += draw(st.integers(1, 3))
            data = list(msg.data)
            data[1] = float(counter[0])
            msg.data = data
        msg = Tagger(key, draw(st.sampled_from([4242] * 7 + [17]))).tag(spec, msg)
        if draw(st.integers(0, 3)) == 0:
            data = list(msg.data)
            data[draw(st.integers(0, len(data) - 1))] = draw(NICE_FLOAT)
            msg.data = data
        return msg

    def expected_rejection(spec, shadow, ids, max_sample=None):
        def rejects(m):
            try:
                arr = shadow.verify(spec, copy.deepcopy(m), expected_ids=ids)
            except MalformedMessage:
                return True
            return max_sample is not None and arr.sample > max_sample()
        return rejects

    sim = SimulatorNode(context=ros_context, parameter_overrides=_params(dict(SCEN, start_timeout_s=600.0, **auth)))
    spec = msg_defs.SUSCEPTANCE_CMD
    try:
        _fuzz_callback(sim._on_command, lambda: sim.rejected,
                       expected_rejection(spec, Verifier(key, 4242), sim.tcsc_ids, lambda: sim.sample.k),
                       st.one_of(tagged(spec, (1,), 0), tagged(spec, (1,), 0), tagged(spec, (1,), 0),
                                 near_valid(spec, ids=(1,), k_max=0, p_clean=0.5), random_msg()))
        assert not sim.started and sim.auth_rejected > 0
    finally:
        sim.destroy_node()
    ctrl = CoordinatedControllerNode(context=ros_context, parameter_overrides=_params(dict(SCEN, policy='lqr', **auth)))
    spec = msg_defs.ROTOR_ANGLES
    try:
        _fuzz_callback(lambda m: ctrl._on_part('angles', spec, m), lambda: ctrl.rejected,
                       expected_rejection(spec, Verifier(key, 4242), (2, 3, 4)),
                       st.one_of(tagged(spec, (2, 3, 4), 10**6), tagged(spec, (2, 3, 4), 10**6),
                                 tagged(spec, (2, 3, 4), 10**6), near_valid(spec, ids=(2, 3, 4), p_clean=0.5),
                                 random_msg()))
        assert ctrl.auth_rejected > 0
    finally:
        ctrl.destroy_node()
