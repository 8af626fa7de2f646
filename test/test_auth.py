"""Authenticated messages (msg_defs.auth): trailer layout, tag, nonce, replay, key files; fuzzed."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import msg_defs
from msg_defs import AUTH_LABELS, MalformedMessage, decode, encode
from msg_defs.auth import (AuthenticationError, KeyFileError, Tagger, Verifier, compute_tag, load_key_file,
                           new_nonce, write_key_file)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
CMD = msg_defs.SUSCEPTANCE_CMD
ANGLES = msg_defs.ROTOR_ANGLES
FUZZ = settings(max_examples=300, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])


def _cmd(k: int, u: float = 0.25, nonce: int = 77, key: bytes = KEY, t_s: float | None = None):
    return encode(CMD, k / 60 if t_s is None else t_s, k, [u], auth=Tagger(key, nonce))


def test_trailer_is_labelled_and_decodes_for_readers_without_the_key():
    msg = _cmd(5)
    labels = msg.layout.dim[0].label.split(',')
    assert labels == ['t_s', 'sample', 'u_1_pu', *AUTH_LABELS]
    assert msg.layout.dim[0].size == msg.layout.dim[0].stride == len(msg.data) == 3 + 9
    arr = decode(CMD, msg, expected_items=1, expected_ids=(1,))     # a plain decoder strips it
    assert arr.sample == 5 and arr.flat.tolist() == [0.25]
    assert arr.auth is not None and arr.auth.nonce == 77 and len(arr.auth.tag) == 32
    assert all(float(x).is_integer() and 0 <= x < 2**32 for x in list(msg.data)[4:])
    # the tag is HMAC-SHA256 over scheme, topic, body label, nonce and the body doubles
    assert arr.auth.tag == compute_tag(KEY, CMD.name, 't_s,sample,u_1_pu', 77, list(msg.data), 3)
    assert decode(CMD, encode(CMD, 0.1, 5, [0.25])).auth is None


def test_verifier_accepts_valid_and_rejects_each_violation_with_its_reason():
    v = Verifier(KEY, nonce=77)
    assert v.verify(CMD, _cmd(1)).sample == 1
    cases = {
        'untagged': encode(CMD, 2 / 60, 2, [0.25]),
        'bad_tag': _cmd(2, key=OTHER_KEY),
        'wrong_nonce': _cmd(2, nonce=78),
        'replayed': _cmd(1),          # the same message again
    }
    for reason, msg in cases.items():
        with pytest.raises(AuthenticationError) as exc:
            v.verify(CMD, msg)
        assert exc.value.reason == reason, (reason, str(exc.value))
    tampered = _cmd(3)
    tampered.data[2] = 0.5            # payload changed after tagging
    with pytest.raises(AuthenticationError, match='does not verify'):
        v.verify(CMD, tampered)
    retimed = _cmd(3)
    retimed.data[0] = 99.0            # t_s is covered
    with pytest.raises(AuthenticationError, match='does not verify'):
        v.verify(CMD, retimed)
    relabelled = encode(CMD, 0.0, 4, [0.25], item_ids=(2,), auth=Tagger(KEY, 77))
    relabelled.layout.dim[0].label = relabelled.layout.dim[0].label.replace('u_2_pu', 'u_1_pu')
    with pytest.raises(AuthenticationError, match='does not verify'):   # item ids are covered
        v.verify(CMD, relabelled)
    other_topic = encode(ANGLES, 0.0, 9, [0.1], item_ids=(2,), auth=Tagger(KEY, 77))
    other_topic.layout.dim[0].label = other_topic.layout.dim[0].label.replace('delta_2_rad', 'u_1_pu')
    with pytest.raises(AuthenticationError, match='does not verify'):   # the topic is covered
        v.verify(CMD, other_topic)
    assert v.counts == {'untagged': 1, 'bad_tag': 5, 'wrong_nonce': 1, 'replayed': 1}
    assert v.verify(CMD, _cmd(5)).sample == 5 and v.verified == 2
    with pytest.raises(AuthenticationError, match='not newer'):
        v.verify(CMD, _cmd(4))        # an older sample, validly tagged: a replay


def test_same_sample_with_different_valid_content_passes_for_the_conflict_check():
    v = Verifier(KEY, nonce=77)
    v.verify(CMD, _cmd(3, u=0.1))
    assert v.verify(CMD, _cmd(3, u=-0.5)).flat.tolist() == [-0.5]   # a key holder disagreeing
    with pytest.raises(AuthenticationError):
        v.verify(CMD, _cmd(3, u=0.1))


def test_adopted_nonce_changes_only_at_sample_zero():
    v = Verifier(KEY)                 # a controller: adopts the simulator's nonce
    v.verify(CMD, _cmd(4, nonce=10))
    with pytest.raises(AuthenticationError) as exc:
        v.verify(CMD, _cmd(5, nonce=11))
    assert exc.value.reason == 'wrong_nonce'
    v.verify(CMD, _cmd(0, nonce=11))  # a new run
    assert v.nonce == 11 and v.nonce_changes == 1
    v.verify(CMD, _cmd(1, nonce=11))
    fixed = Verifier(KEY, nonce=10)
    with pytest.raises(AuthenticationError):
        fixed.verify(CMD, _cmd(0, nonce=11))


def test_events_may_repeat_a_sample():
    v = Verifier(KEY, nonce=5)
    t = Tagger(KEY, 5)
    for code in (1, 3):
        v.verify(msg_defs.GRID_EVENTS, encode(msg_defs.GRID_EVENTS, 0.0, 0, [code, 2, 0], auth=t))
    assert v.verified == 2


def test_malformed_trailer_elements_are_rejected_by_decode():
    for pos, value in ((3, -1.0), (3, 2.0**53), (3, 0.5), (4, 2.0**32), (5, -3.0), (6, 1.5)):
        msg = _cmd(2)
        msg.data[pos] = value
        with pytest.raises(MalformedMessage):
            decode(CMD, msg)
    msg = _cmd(2)
    msg.data[7] = math.nan
    with pytest.raises(MalformedMessage, match='non-finite'):
        decode(CMD, msg)
    with pytest.raises(MalformedMessage, match='already tagged'):
        Tagger(KEY, 1).tag(CMD, _cmd(2))


def test_key_file_must_be_owner_only_and_long_enough(tmp_path):
    path = write_key_file(tmp_path / 'key')
    assert (os.stat(path).st_mode & 0o777) == 0o600
    assert len(load_key_file(path)) == 32
    with pytest.raises(FileExistsError):
        write_key_file(path)
    os.chmod(path, 0o640)
    with pytest.raises(KeyFileError, match='group or others'):
        load_key_file(path)
    os.chmod(path, 0o604)
    with pytest.raises(KeyFileError, match='group or others'):
        load_key_file(path)
    short = tmp_path / 'short'
    short.write_bytes(b'0123456789')
    os.chmod(short, 0o600)
    with pytest.raises(KeyFileError, match='at least 32'):
        load_key_file(short)
    raw = tmp_path / 'raw'
    raw.write_bytes(bytes(range(40)))
    os.chmod(raw, 0o600)
    assert load_key_file(raw) == bytes(range(40))
    with pytest.raises(KeyFileError):
        load_key_file(tmp_path / 'missing')
    nonces = {new_nonce() for _ in range(100)}
    assert len(nonces) == 100 and all(0 < n < 2**53 for n in nonces)


# -- fuzz: the tagged decoders -------------------------------------------------------------
SPECS = list(msg_defs.TOPICS.values())


@st.composite
def tagged_and_mutated(draw):
    spec = draw(st.sampled_from(SPECS))
    n_items = draw(st.integers(1, 4))
    ids = sorted(draw(st.sets(st.integers(1, 30), min_size=n_items, max_size=n_items)))
    values = draw(st.lists(st.floats(-1e6, 1e6), min_size=n_items * spec.width, max_size=n_items * spec.width))
    if spec is msg_defs.PMU_FRAMES:   # its values are range-checked: |V|, f > 0, angles, an integral STAT
        values = [abs(x) % math.pi + (1.0 if j % 5 == 2 else 0.0) if j % 5 != 4 else 0.0
                  for j, x in enumerate(values)]
    k = draw(st.integers(0, 10**6))
    msg = encode(spec, draw(st.floats(0, 1e5)), k, values, ids, auth=Tagger(KEY, 123))
    data = list(msg.data)
    how = draw(st.sampled_from(('none', 'flip_value', 'flip_tag', 'nonce', 'drop_last', 'label', 'extend',
                                'nan', 'huge_word')))
    pos = draw(st.integers(0, len(data) - 1))
    if how == 'flip_value':
        data[pos % (len(data) - 9)] = draw(st.floats(-1e6, 1e6).filter(lambda x: x != data[pos % (len(data) - 9)]))
    elif how == 'flip_tag':
        i = len(data) - 1 - draw(st.integers(0, 7))
        data[i] = float((int(data[i]) + draw(st.integers(1, 2**32 - 1))) % 2**32)
    elif how == 'nonce':
        data[-9] = float(draw(st.integers(0, 2**53 - 1).filter(lambda x: x != 123)))
    elif how == 'drop_last':
        data = data[:-1]
    elif how == 'label':
        msg.layout.dim[0].label = msg.layout.dim[0].label.replace('auth_hmac8', 'auth_hmac9')
    elif how == 'extend':
        data.append(1.0)
    elif how == 'nan':
        data[pos] = math.nan
    elif how == 'huge_word':
        data[-1] = 2.0**40
    msg.data = data
    if how in ('drop_last', 'extend'):
        msg.layout.dim[0].size = msg.layout.dim[0].stride = len(data)
    return spec, msg, how


@FUZZ
@given(case=tagged_and_mutated())
def test_tagged_messages_fuzzed(case):
    """Only MalformedMessage escapes; every mutation is rejected, the clean message verifies."""
    spec, msg, how = case
    v = Verifier(KEY, nonce=123)
    try:
        arr = v.verify(spec, msg)
    except AuthenticationError as exc:
        assert how != 'none', exc
        assert exc.reason in ('untagged', 'bad_tag', 'wrong_nonce')
        return
    except MalformedMessage:
        assert how != 'none'
        return
    assert how == 'none', f'mutation {how!r} was accepted'
    assert np.all(np.isfinite(arr.values)) and arr.auth.nonce == 123


# -- bags: the recorder stores tags as they came; the reader verifies with the key ---------------
def _cdr(msg) -> bytes:
    from tcsc_control.bag.writer import typestore

    store = typestore()
    d = msg.layout.dim[0]
    rmsg = store.types['std_msgs/msg/Float64MultiArray'](
        layout=store.types['std_msgs/msg/MultiArrayLayout'](
            dim=[store.types['std_msgs/msg/MultiArrayDimension'](label=d.label, size=d.size, stride=d.stride)],
            data_offset=0),
        data=np.asarray(msg.data, dtype=np.float64))
    return bytes(store.serialize_cdr(rmsg, 'std_msgs/msg/Float64MultiArray'))


def test_bag_with_tags_reads_without_key_and_verifies_with_it(tmp_path):
    from tcsc_control.bag.analyze import main as analyze_main
    from tcsc_control.bag.reader import read_run
    from tcsc_control.bag.writer import BagWriter, make_qos

    qos = [make_qos(history=1, depth=10, reliability=1, durability=2)]
    w = BagWriter(tmp_path / 'bag')
    for spec in (ANGLES, msg_defs.ROTOR_SPEEDS, CMD):
        w.add_topic('/' + spec.name, 'std_msgs/msg/Float64MultiArray', qos)
    t = Tagger(KEY, 99)
    n = 50
    for k in range(n):
        stamp = k * 16_666_667
        w.write('/grid/rotor_angles', stamp, _cdr(encode(ANGLES, k / 60, k, [0.1, 0.2, 0.3], (2, 3, 4), auth=t)))
        w.write('/grid/rotor_speeds', stamp, _cdr(encode(msg_defs.ROTOR_SPEEDS, k / 60, k, [1.0] * 4, auth=t)))
        w.write('/tcsc/susceptance_cmd', stamp + 1, _cdr(encode(CMD, k / 60, k, [0.01 * k], auth=t)))
        if k % 5 == 0:   # an intruder without the key
            w.write('/tcsc/susceptance_cmd', stamp + 2, _cdr(encode(CMD, k / 60, k, [0.5])))
    w.write('/tcsc/susceptance_cmd', n * 16_666_667, _cdr(encode(CMD, 3 / 60, 3, [0.03], auth=t)))  # a replay
    w.write('/tcsc/susceptance_cmd', n * 16_666_668, _cdr(encode(CMD, 9.0, n, [0.5], auth=Tagger(OTHER_KEY, 99))))
    w.close()
    plain = read_run(tmp_path / 'bag')
    assert plain.require('tcsc/susceptance_cmd').count == n + n // 5 + 2 and plain.auth is None
    v = read_run(tmp_path / 'bag', auth_key=KEY)
    assert v.auth == {'verified': 3 * n, 'nonce': 99,
                      'rejected': {'untagged': {'tcsc/susceptance_cmd': n // 5},
                                   'replayed': {'tcsc/susceptance_cmd': 1},
                                   'bad_tag': {'tcsc/susceptance_cmd': 1}}}
    cmd = v.require('tcsc/susceptance_cmd')
    assert cmd.sample.tolist() == list(range(n))
    np.testing.assert_array_equal(cmd.values[:, 0], 0.01 * np.arange(n))
    key_file = tmp_path / 'psk'
    key_file.write_text(KEY.hex())
    os.chmod(key_file, 0o600)
    assert analyze_main([str(tmp_path / 'bag'), '--auth-key-file', str(key_file), '--json']) == 0
    other = write_key_file(tmp_path / 'other')       # nothing verifies: no valid angles, exit 2
    assert analyze_main([str(tmp_path / 'bag'), '--auth-key-file', str(other)]) == 2
    os.chmod(key_file, 0o644)
    assert analyze_main([str(tmp_path / 'bag'), '--auth-key-file', str(key_file)]) == 2   # key file refused
