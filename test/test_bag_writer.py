"""ThreadedBagWriter: bounded queue (drops counted, never blocking), failures counted, clean close."""
from __future__ import annotations

import yaml

from msg_defs.contract import ROTOR_SPEEDS
from tcsc_control.bag.reader import read_run
from fixtures.synthetic_bag import array_cdr
from tcsc_control.bag.writer import BagWriter, ThreadedBagWriter

ARRAY = 'std_msgs/msg/Float64MultiArray'


def _msg(k: int) -> bytes:
    return array_cdr(ROTOR_SPEEDS, k / 60, k, [1.0, 1.0 + k])


def test_full_queue_drops_and_counts(tmp_path):
    tw = ThreadedBagWriter(BagWriter(tmp_path / 'b'), max_queue=6)
    tw.add_topic('/grid/rotor_speeds', ARRAY)          # occupies one queue slot
    accepted = [tw.submit('/grid/rotor_speeds', k, _msg(k)) for k in range(10)]
    assert accepted == [True] * 5 + [False] * 5
    tw.start()
    stats = tw.stop()
    assert (stats.received, stats.written, stats.dropped, stats.failed) == (5, 5, 5, 0)
    assert stats.error is None and stats.queue_high_water == 6
    assert not tw.submit('/grid/rotor_speeds', 99, _msg(99))   # closed: refused and counted
    assert tw.stats.dropped == 6
    meta = yaml.safe_load((tmp_path / 'b' / 'metadata.yaml').read_text())
    custom = meta['rosbag2_bagfile_information']['custom_data']
    assert custom['tcsc_wac.messages_dropped'] == '5'
    run = read_run(tmp_path / 'b', required=('grid/rotor_speeds',))
    assert list(run.series['grid/rotor_speeds'].sample) == [0, 1, 2, 3, 4]


def test_unknown_type_is_reported_and_its_messages_counted(tmp_path):
    tw = ThreadedBagWriter(BagWriter(tmp_path / 'c'))
    tw.start()
    tw.add_topic('/odd', 'not_a_pkg/msg/Thing')
    tw.add_topic('/grid/rotor_speeds', ARRAY)
    tw.submit('/odd', 1, b'\x00\x01\x00\x00')
    tw.submit('/grid/rotor_speeds', 2, _msg(0))
    stats = tw.stop()
    assert stats.failed == 1 and stats.written == 1 and stats.error is None
    assert 'not_a_pkg/msg/Thing' in tw.topic_errors['/odd']
    assert tw.stop() is stats                               # idempotent
    assert read_run(tmp_path / 'c', required=('grid/rotor_speeds',)).messages == {
        '/grid/rotor_speeds': 1}
