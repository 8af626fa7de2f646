"""tcsc_control.bag.recording: the recorder's topic selection and reporting, without ROS."""
from __future__ import annotations

import types

import pytest

from msg_defs.contract import TOPICS
from tcsc_control.bag.recording import (RecorderConfigError, TopicSelection, check_periods, contract_types,
                                        default_output, offered_qos, recorder_status, refusal, summary_line)


def resolve(t: str) -> str:
    return t if t.startswith('/') else '/' + t


def test_default_selection_is_the_contract_clock_and_diagnostics():
    sel = TopicSelection.build(None, '', resolve)
    assert sel.names == frozenset({resolve(t) for t in TOPICS} | {'/clock', '/diagnostics'})
    assert sel.wanted('/grid/rotor_angles') and not sel.wanted('/chatter')


def test_explicit_topics_and_regex():
    sel = TopicSelection.build(['grid/rotor_speeds', ''], r'/late/.*', resolve)
    assert sel.names == {'/grid/rotor_speeds'}
    assert sel.wanted('/late/chatter') and sel.wanted('/grid/rotor_speeds') and not sel.wanted('/clock')
    assert TopicSelection.build([], r'/x', resolve).names == frozenset()


def test_bad_regex_and_periods_refused():
    with pytest.raises(RecorderConfigError, match='not a valid regular expression'):
        TopicSelection.build(None, '([', resolve)
    with pytest.raises(RecorderConfigError, match='max_queue'):
        check_periods(0.5, 1.0, 0)
    with pytest.raises(RecorderConfigError):
        check_periods(0.0, 1.0, 10)
    check_periods(0.5, 1.0, 1)


def test_refusal_and_types():
    assert refusal('/a', ['x/msg/A', 'y/msg/B'], {'x/msg/A'}) == "not recording /a: several types ['x/msg/A', 'y/msg/B']"
    assert 'unknown to the bag type store' in refusal('/a', ['z/msg/C'], {'x/msg/A'})
    assert refusal('/a', ['x/msg/A'], {'x/msg/A'}) is None
    known = contract_types(resolve)
    assert known['/clock'] == 'rosgraph_msgs/msg/Clock' and known['/grid/rotor_angles'].endswith('Float64MultiArray')


def _stats(**kw):
    st = {'output': 'bag', 'messages_received': 3, 'messages_written': 3, 'messages_dropped': 0,
          'messages_lost': 0, 'queue_length': 0, 'queue_high_water': 2, 'topics': {'/b': 2, '/a': 1},
          'topic_errors': {}, 'error': ''}
    st.update(kw)
    return st


def test_status_levels_and_values():
    level, message, values = recorder_status(_stats(), 2)
    assert (level, message) == ('ok', 'recording')
    assert values[-3:] == [('topics_recorded', 2), ('written /a', 1), ('written /b', 2)]
    assert recorder_status(_stats(messages_lost=1), 2)[0] == 'warn'
    assert recorder_status(_stats(error='disk full'), 2)[:2] == ('error', 'disk full')


def test_summary_line():
    assert summary_line('rec', _stats()) == "rec: bag 'bag': 3 messages written, 0 dropped, 0 lost"
    assert summary_line('rec', _stats(error='x')).endswith(', error: x')


def test_default_output_and_offered_qos():
    assert default_output(0.0) == 'tcsc_bag_19700101_000000'
    d = types.SimpleNamespace(nanoseconds=0)
    profile = types.SimpleNamespace(history=1, depth=10, reliability=1, durability=2, deadline=d, lifespan=d,
                                    liveliness=1, liveliness_lease_duration=d,
                                    avoid_ros_namespace_conventions=False)
    q = offered_qos(profile)
    assert q.depth == 10 and q.reliability.name == 'RELIABLE' and q.durability.name == 'VOLATILE'
