"""tcsc_study powerflow / modes / simulate / cct: --json keys and the CSV header."""
from __future__ import annotations

import csv
import json

import pytest

from tcsc_control.study.cli import main


def run_json(capsys, *argv) -> dict:
    rc = main(list(argv) + ['--json'])
    out = capsys.readouterr().out
    assert rc == 0
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1                      # exactly one JSON object
    return json.loads(lines[0])


def test_powerflow_json(capsys):
    d = run_json(capsys, 'powerflow')
    assert [b['bus'] for b in d['buses']] == list(range(1, 9))
    b2 = d['buses'][1]
    assert set(b2) >= {'bus', 'v_pu', 'angle_deg', 'p_pu', 'q_pu'}
    assert b2['v_pu'] == pytest.approx(0.9999809) and b2['angle_deg'] == pytest.approx(-52.7222)
    l15 = d['lines'][0]
    assert (l15['from'], l15['to']) == (1, 5) and set(l15) >= {'p_pu', 'q_pu'}
    assert l15['p_pu'] == pytest.approx(1.0783, abs=5e-5)
    assert l15['q_pu'] == pytest.approx(0.30323, abs=5e-5)
    solved = run_json(capsys, 'powerflow', '--solve')
    assert solved['source'] == 'solved' and solved['max_schedule_mismatch_pu'] < 1e-10


def test_modes_json(capsys):
    d = run_json(capsys, 'modes')
    assert d['transconductances'] is True
    zetas = [m['damping_ratio'] for m in d['modes']]
    assert zetas == sorted(zetas) and len(zetas) == 3
    assert {'freq_hz', 'damping_ratio'} <= set(d['modes'][0])
    assert d['modes'][0]['freq_hz'] == pytest.approx(1.023, abs=1e-3)
    # G zeroed in the PSP matrices depends on which buses the reduction keeps (the TCSC buses):
    # these frequencies are pinned for the TCSC on 6-7 (four_machine_tcsc67)
    g0 = run_json(capsys, 'modes', '--case', 'four_machine_tcsc67', '--no-transconductances')
    assert g0['transconductances'] is False
    assert sorted(round(m['freq_hz'], 2) for m in g0['modes']) == [0.21, 0.72, 1.04]


def test_simulate_json_csv_plot(capsys, tmp_path):
    csv_path, png = tmp_path / 't.csv', tmp_path / 't.png'
    d = run_json(capsys, 'simulate', '--fault-bus', '3', '--fault-cycles', '3', '--duration', '5',
                 '--csv', str(csv_path), '--plot', str(png))
    assert d['stable'] is False and 0 < d['lost_synchronism_at_s'] < 5
    assert set(d['rel_angle_deg']) >= {'min', 'max', 'final'}
    assert len(d['rel_angle_deg']['final']) == 3
    assert d['samples'] == 301 and d['wall_time_s'] > 0
    with open(csv_path, newline='') as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ['t_s', 'rel_angle_deg_2', 'rel_angle_deg_3', 'rel_angle_deg_4',
                       'speed_pu_1', 'speed_pu_2', 'speed_pu_3', 'speed_pu_4', 'u_pu_1']
    assert len(rows) == 302 and float(rows[1][0]) == 0.0
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_simulate_time_column_from_first_event(capsys, tmp_path):
    p = tmp_path / 'e.csv'
    run_json(capsys, 'simulate', '--fault-bus', '2', '--fault-cycles', '20', '--fault-at', '0.5',
             '--duration', '2', '--csv', str(p))
    rows = list(csv.reader(open(p, newline='')))
    assert float(rows[1][0]) == pytest.approx(-0.5)


def test_simulate_without_fault_is_undisturbed(capsys):
    d = run_json(capsys, 'simulate', '--duration', '2')
    assert d['stable'] is True and d['lost_synchronism_at_s'] is None
    assert d['rel_angle_deg']['final'] == pytest.approx([-69.7943, -56.2019, -86.7232], abs=1e-3)
    assert d['scenario']['events'] == []


def test_simulate_with_a_registered_controller(capsys):
    d = run_json(capsys, 'simulate', '--fault-bus', '4', '--fault-cycles', '10', '--duration', '5',
                 '--controller', 'lyapunov_damping')
    assert d['stable'] is True and d['controller'] == 'lyapunov_damping'


def test_cct_json(capsys):
    d = run_json(capsys, 'cct', '--fault-bus', '3', '--duration', '3')
    assert set(d) >= {'cct_s', 'cct_cycles', 'tolerance_s'}
    assert d['tolerance_s'] == 1e-3 and 1.0 < d['cct_cycles'] < 3.0
    assert d['cct_cycles'] == pytest.approx(d['cct_s'] * 60)


@pytest.mark.parametrize('argv, fragment', [
    (['simulate', '--controller', 'nope'], "unknown controller 'nope'"),
    (['simulate', '--fault-bus', '4', '--trip-line', '4-x'], 'FROM-TO'),
    (['simulate', '--fault-bus', '42'], 'fault bus 42'),
    (['simulate', '--trip-line', '7-8'], 'needs --fault-bus'),
    (['powerflow', '--case', 'no_such_case'], 'neither a built-in case'),
    (['cct', '--fault-bus', '4', '--trip-line', '3-7'], 'line 3-7 carries a TCSC'),   # the default TCSC
])
def test_bad_input_exit_code_2(capsys, argv, fragment):
    assert main(argv) == 2
    assert fragment in capsys.readouterr().err


def test_simulate_other_plants_through_the_same_command(capsys, tmp_path):
    """The CLI is plant-agnostic: an SMIB case (angles against the infinite bus) works too."""
    p = tmp_path / 's.csv'
    d = run_json(capsys, 'simulate', '--case', 'smib_classical', '--fault-bus', '1',
                 '--fault-cycles', '10', '--duration', '2', '--csv', str(p))
    assert d['rel_angle_deg']['machines'] == [1] and isinstance(d['stable'], bool)
    assert list(csv.reader(open(p, newline='')))[0] == ['t_s', 'rel_angle_deg_1', 'speed_pu_1',
                                                        'u_pu_1']


def test_simulate_check_convergence(capsys):
    d = run_json(capsys, 'simulate', '--fault-bus', '2', '--fault-cycles', '20', '--duration', '10',
                 '--check-convergence')
    assert 0 <= d['step_halving_error_rad'] < 1e-6
