"""Bag writing, reading and analysis without ROS: synthetic runs with known answers, error cases,
and an independent reader (the mcap library with its ROS 2 decoder)."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from msg_defs.contract import ROTOR_ANGLES, ROTOR_SPEEDS
from tcsc_control.bag import BagContentError, BagExistsError, BagReadError
from tcsc_control.bag.analyze import analyze_bags, main as analyze_main
from tcsc_control.bag.reader import read_run
from fixtures.synthetic_bag import SyntheticMode, array_cdr, write_synthetic_run
from tcsc_control.bag.writer import BagWriter, make_qos

MODES = (SyntheticMode(1.2, 0.08, 0.25), SyntheticMode(0.45, 0.04, 0.1))
ISSUE_KEYS = {'bag', 'stable', 'rel_angle_deg', 'settling_s', 'modes', 'control_energy',
              'time_at_limit_s', 'messages'}


@pytest.fixture(scope='module')
def synthetic(tmp_path_factory):
    path = tmp_path_factory.mktemp('bags') / 'run_a'
    truth = write_synthetic_run(path, duration_s=12.0, rate_hz=60.0, t_clear_s=0.05, modes=MODES)
    return path, truth


def test_metadata_is_rosbag2_v9_mcap_with_offered_qos(synthetic):
    path, _ = synthetic
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9
    assert meta['storage_identifier'] == 'mcap'
    assert meta['relative_file_paths'] == ['run_a.mcap']
    topics = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    angles = topics['/grid/rotor_angles']
    assert angles['message_count'] == 721
    tm = angles['topic_metadata']
    assert tm['serialization_format'] == 'cdr'
    assert tm['type'] == 'std_msgs/msg/Float64MultiArray'
    assert tm['type_description_hash'].startswith('RIHS01_')
    (qos,) = tm['offered_qos_profiles']      # Jazzy v9: a YAML list with policy names as strings
    assert (qos['history'], qos['reliability'], qos['durability']) == ('keep_last', 'reliable',
                                                                       'volatile')
    assert qos['deadline'] == {'sec': 9223372036, 'nsec': 854775807}   # RMW_DURATION_INFINITE


def test_reader_recovers_values_and_metrics(synthetic):
    path, truth = synthetic
    run = read_run(path)
    ang = run.series['grid/rotor_angles']
    assert ang.item_ids == (2, 3, 4)
    np.testing.assert_array_equal(ang.values, truth['rel_angles_rad'])
    np.testing.assert_array_equal(ang.t_s, truth['t_s'])
    np.testing.assert_array_equal(ang.sample, np.arange(721))
    np.testing.assert_array_equal(run.series['tcsc/susceptance_cmd'].values, truth['u_pu'])
    assert [e.name for e in run.events] == ['fault_applied', 'fault_cleared']

    result = analyze_bags([str(path)], u_limits=(-0.2, 0.2))
    (m,) = result['runs']
    assert ISSUE_KEYS <= set(m)
    assert m['stable'] is True
    delta = truth['rel_angles_rad']
    assert m['peak_deg'] == pytest.approx(np.degrees(np.max(np.abs(delta - delta[0]), 0)), abs=1e-9)
    assert m['rel_angle_deg']['max'] == pytest.approx(np.degrees(delta.max(0)).tolist(), abs=1e-9)
    assert m['rel_angle_deg']['final'] == pytest.approx(np.degrees(delta[-1]).tolist(), abs=1e-9)
    fitted = sorted(m['modes'], key=lambda x: x['freq_hz'])
    assert [x['freq_hz'] for x in fitted] == pytest.approx([0.45, 1.2], rel=1e-4)
    assert [x['damping_ratio'] for x in fitted] == pytest.approx([0.04, 0.08], rel=1e-3)
    assert fitted[0]['residual'] < 1e-6
    u = truth['u_pu'][:-1]       # the command of the last sample is never applied
    assert m['control_energy'] == pytest.approx(float(np.sum(u ** 2) / 60.0), rel=1e-12)
    at_limit = np.count_nonzero(np.abs(np.abs(u[:, 0]) - 0.2) < 1e-6) / 60.0
    assert m['time_at_limit_s'] == pytest.approx(at_limit)
    assert m['messages']['/grid/rotor_angles'] == 721
    assert m['missing_samples']['grid/rotor_angles'] == 0
    # settling: from t_clear, every angle within 1 deg of its final value
    dev = np.max(np.abs(np.degrees(delta - delta[-1])), axis=1)
    last_out = np.flatnonzero(dev > 1.0)[-1]
    assert m['settling_s'] == pytest.approx(truth['t_s'][last_out + 1], abs=1e-9)


def test_lost_synchronism_event_makes_run_unstable(tmp_path):
    write_synthetic_run(tmp_path / 'lost', duration_s=2.0, modes=MODES, lost_synchronism=True)
    (m,) = analyze_bags([str(tmp_path / 'lost')])['runs']
    assert m['stable'] is False and m['lost_synchronism'] is True


def test_cli_json_compare_csv_plot(synthetic, tmp_path, capsys):
    path, truth = synthetic
    other = tmp_path / 'run_b'
    write_synthetic_run(other, duration_s=6.0, modes=(SyntheticMode(0.8, 0.2, 0.2),))
    assert analyze_main([str(path), str(other), '--json', '--csv', str(tmp_path / 'csv'),
                         '--plot', str(tmp_path / 'fig')]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [Path(r['bag']).name for r in out['runs']] == ['run_a', 'run_b']
    for r in out['runs']:
        assert ISSUE_KEYS <= set(r)
        assert set(r['rel_angle_deg']) == {'min', 'max', 'final'}
        for mode in r['modes']:
            assert set(mode) == {'freq_hz', 'damping_ratio', 'residual'}
    rows = (tmp_path / 'csv' / 'run_a' / 'grid__rotor_angles.csv').read_text().splitlines()
    assert rows[0] == 'stamp_ns,t_s,sample,delta_2_rad,delta_3_rad,delta_4_rad'
    assert len(rows) == 722
    assert float(rows[5].split(',')[3]) == truth['rel_angles_rad'][4, 0]
    for name in ('rel_angles', 'speeds', 'susceptance_cmd', 'tcsc_phasors'):
        png = tmp_path / 'fig' / f'{name}.png'
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert analyze_main([str(path), str(other), '--compare']) == 0
    text = capsys.readouterr().out
    assert 'run_a' in text.splitlines()[0] and 'run_b' in text.splitlines()[0]
    assert 'first-swing peak' in text


def _cli_error(capsys, *argv) -> str:
    assert analyze_main(list(argv)) == 2
    err = capsys.readouterr().err
    assert 'Traceback' not in err
    return err


def test_missing_truncated_and_corrupted_bags(synthetic, tmp_path, capsys):
    path, _ = synthetic
    assert 'no bag at' in _cli_error(capsys, str(tmp_path / 'nothing'))
    with pytest.raises(BagReadError, match='no metadata.yaml'):
        read_run(tmp_path)
    data = (path / 'run_a.mcap').read_bytes()
    trunc = tmp_path / 'trunc'
    trunc.mkdir()
    (trunc / 'metadata.yaml').write_text((path / 'metadata.yaml').read_text()
                                         .replace('run_a.mcap', 'trunc.mcap'))
    (trunc / 'trunc.mcap').write_bytes(data[: len(data) // 2])
    with pytest.raises(BagReadError, match='truncated or corrupted'):
        read_run(trunc)
    assert 'error:' in _cli_error(capsys, str(trunc))
    corrupt = tmp_path / 'corrupt'
    corrupt.mkdir()
    (corrupt / 'metadata.yaml').write_text((path / 'metadata.yaml').read_text()
                                           .replace('run_a.mcap', 'corrupt.mcap'))
    blob = bytearray(data)
    mid = len(blob) // 3
    blob[mid:mid + 4096] = bytes(4096)
    (corrupt / 'corrupt.mcap').write_bytes(bytes(blob))
    with pytest.raises(BagReadError, match='corrupted'):
        read_run(corrupt)
    assert 'corrupted' in _cli_error(capsys, str(corrupt))


def test_bag_without_expected_topics(tmp_path, capsys):
    w = BagWriter(tmp_path / 'other')
    w.add_topic('/chatter', 'std_msgs/msg/Float64MultiArray')
    w.write('/chatter', 1, array_cdr(ROTOR_SPEEDS, 0.0, 0, [1.0]))
    w.close()
    with pytest.raises(BagContentError, match='grid/rotor_angles'):
        read_run(tmp_path / 'other')
    assert 'no' in _cli_error(capsys, str(tmp_path / 'other'))


def test_foreign_type_and_malformed_arrays(tmp_path, capsys):
    store_bag = tmp_path / 'foreign'
    w = BagWriter(store_bag)
    w.add_topic('/grid/rotor_angles', 'std_msgs/msg/String')
    w.add_topic('/grid/rotor_speeds', 'std_msgs/msg/Float64MultiArray')
    w.close()
    with pytest.raises(BagContentError, match="type 'std_msgs/msg/String'"):
        read_run(store_bag)

    bad = tmp_path / 'malformed'
    w = BagWriter(bad)
    w.add_topic('/grid/rotor_angles', 'std_msgs/msg/Float64MultiArray')
    w.add_topic('/grid/rotor_speeds', 'std_msgs/msg/Float64MultiArray')
    for k in range(10):
        w.write('/grid/rotor_angles', k, array_cdr(ROTOR_ANGLES, k / 60, k, [0.1, 0.2], [2, 3]))
        # speeds labelled as angles: a foreign array on this topic
        payload = (array_cdr(ROTOR_ANGLES, k / 60, k, [1.0, 1.0], [2, 3]) if k == 4
                   else array_cdr(ROTOR_SPEEDS, k / 60, k, [1.0, 1.0, 1.0]))
        w.write('/grid/rotor_speeds', k, payload)
    w.close()
    with pytest.raises(BagContentError, match=r"message #4 on 'grid/rotor_speeds'.*omega"):
        read_run(bad)
    assert 'rejected' in _cli_error(capsys, str(bad))
    run = read_run(bad, strict=False)
    assert run.rejected == {'grid/rotor_speeds': 1}
    assert run.series['grid/rotor_speeds'].count == 9
    assert run.series['grid/rotor_speeds'].missing_samples() == 1


def test_existing_output_is_refused_unless_overwrite(synthetic, tmp_path):
    path, _ = synthetic
    with pytest.raises(BagExistsError, match='exists already'):
        BagWriter(path)
    folder = tmp_path / 'notabag'
    folder.mkdir()
    (folder / 'precious.txt').write_text('keep me')
    with pytest.raises(BagExistsError, match='not a rosbag2 folder'):
        BagWriter(folder, overwrite=True)
    assert (folder / 'precious.txt').exists()
    target = tmp_path / 'replace'
    write_synthetic_run(target, duration_s=1.0)
    write_synthetic_run(target, duration_s=2.0, overwrite=True)
    assert read_run(target).series['grid/rotor_angles'].count == 121


def test_make_qos_maps_rmw_enums():
    q = make_qos(history=3, depth=0, reliability=2, durability=1, deadline_ns=2_500_000_000)
    assert q.history.name == 'UNKNOWN' and q.reliability.name == 'BEST_EFFORT'
    assert q.durability.name == 'TRANSIENT_LOCAL'
    assert (q.deadline.sec, q.deadline.nsec) == (2, 500_000_000)
    assert make_qos(history=9, depth=1, reliability=1, durability=2).history.name == 'UNKNOWN'


def test_analyzer_does_not_import_rclpy(synthetic):
    path, _ = synthetic
    code = ('import sys; from tcsc_control.bag.analyze import analyze_bags; '
            f'analyze_bags([{str(path)!r}]); print("rclpy" in sys.modules)')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == 'False'


def test_independent_mcap_reader_decodes_arrays(synthetic):
    try:
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
    except ImportError as exc:
        pytest.skip(f'second reader not installed (pip install mcap mcap-ros2-support): {exc}')
    path, truth = synthetic
    with open(path / 'run_a.mcap', 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        assert channels['/grid/rotor_angles'].message_encoding == 'cdr'
        assert 'offered_qos_profiles' in channels['/grid/rotor_angles'].metadata
        rows = [(m.data[0], list(m.data[2:]), m.layout.dim[0].label)
                for _, _, _, m in reader.iter_decoded_messages(topics=['/grid/rotor_angles'])]
    assert len(rows) == 721
    assert rows[0][2] == 't_s,sample,delta_2_rad,delta_3_rad,delta_4_rad'
    np.testing.assert_array_equal(np.array([r[1] for r in rows]), truth['rel_angles_rad'])
    assert all(math.isclose(r[0], t) for r, t in zip(rows, truth['t_s']))
