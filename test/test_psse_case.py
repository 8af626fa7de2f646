"""PSS/E data in the case schema: the schema's real-grid fields, import (RAW + DYR -> case), export
(case -> RAW + GENCLS DYR) and its exact re-import, ``psse:`` case YAMLs, and malformed input at
the command line (a message naming file, line and what is wrong; exit code 2; no traceback)."""
from __future__ import annotations

import copy
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

from tcsc_sim.case import CaseError, case_from_dict, load_case
from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase
from tcsc_sim.grid.network import build_psp_network, operating_conditions
from tcsc_sim.grid.powerflow import PowerFlowError, build_ybus, solve_power_flow
from tcsc_sim.psse import builtin_path, read_case, write_dyr, write_raw
from tcsc_sim.psse.convert import classical_multimachine_case, psse_from_case, transformer_pu
from tcsc_sim.psse.model import Transformer

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _four_machine_data():
    with open(os.path.join(ROOT, 'tcsc_sim', 'cases', 'four_machine.yaml'), encoding='utf-8') as fh:
        return yaml.safe_load(fh)


# ----------------------------------------------------------------------------- schema
def test_parallel_circuits_are_separate_branches():
    case = load_case('kundur_two_area')
    assert [ln.ckt for ln in case.circuits(7, 8)] == ['1', '2']
    Y = build_ybus(case)
    idx = case.bus_index
    one = 1 / complex(0.011, 0.11)
    assert abs(Y[idx[7], idx[8]] + 2 * one) < 1e-12
    Y1 = build_ybus(case, out_of_service=[(7, 8, '2')])
    assert abs(Y1[idx[7], idx[8]] + one) < 1e-12
    Y0 = build_ybus(case, out_of_service=[(7, 8)])       # every circuit between 7 and 8
    assert Y0[idx[7], idx[8]] == 0
    with pytest.raises(CaseError, match="circuits between 7 and 8"):
        build_ybus(case, out_of_service=[(7, 8, '3')])
    with pytest.raises(CaseError, match='2 parallel circuits'):
        case.line(7, 8)
    assert case.line(7, 8, '2').ckt == '2'


def test_tcsc_on_a_parallel_branch_names_its_circuit():
    data = _four_machine_data()
    data['lines'].append({'from': 3, 'to': 7, 'ckt': '2', 'x_pu': 0.5})
    with pytest.raises(CaseError, match='parallel circuits'):
        case_from_dict(copy.deepcopy(data), 'four_machine_parallel')
    data['tcscs'][0]['line'] = '3-7:2'
    case = case_from_dict(copy.deepcopy(data), 'four_machine_parallel')
    assert case.tcscs[0].ckt == '2' and case.tcsc_branch(0).ckt == '2'
    data['tcscs'][0]['line'] = [3, 7, '3']
    with pytest.raises(CaseError, match="no circuit '3'"):
        case_from_dict(copy.deepcopy(data), 'x')
    data['lines'].append({'from': 3, 'to': 7, 'ckt': '2', 'x_pu': 0.4})
    data['tcscs'][0]['line'] = '3-7:2'
    with pytest.raises(CaseError, match='duplicate line 3-7 circuit'):
        case_from_dict(copy.deepcopy(data), 'x')


def test_transformer_branch_matches_the_two_winding_model():
    """A branch with tap and shift gives PSS/E's reduced two-winding matrix (CW = CZ = CM = 1)."""
    data = _four_machine_data()
    data['lines'][0].update({'tap': 0.98, 'shift_deg': -3.0, 'g_from_pu': 0.001, 'b_from_pu': -0.02})
    data['initialization'] = 'solved'
    case = case_from_dict(data, 'xfmr')
    ln = case.lines[0]
    assert ln.is_transformer
    tr = Transformer(1, 5, '1', mag1=0.001, mag2=-0.02, r12=0.0, x12=0.25, windv1=0.98, ang1=-3.0)
    pc = read_case(builtin_path('kundur_two_area', 'raw'))          # any case: CW = CZ = 1 needs no base
    (a, b), (c, d) = transformer_pu(tr, pc).admittance_matrix()
    Y = build_ybus(case)
    plain = build_ybus(case_from_dict(_four_machine_data() | {'initialization': 'solved'}, 'plain'))
    y = 1 / 0.25j                                  # the plain line 1-5 in ``plain``
    idx = case.bus_index
    i, j = idx[1], idx[5]
    D = Y - plain
    assert abs(D[i, i] - (a - y)) < 1e-12 and abs(D[i, j] - (b + y)) < 1e-12
    assert abs(D[j, i] - (c + y)) < 1e-12 and abs(D[j, j] - (d - y)) < 1e-12
    assert np.count_nonzero(np.abs(D) > 1e-15) == 3          # nothing changes at the to end
    res = solve_power_flow(case)
    assert res.max_mismatch_pu < 1e-10
    data['tcscs'][0]['line'] = [1, 5]
    with pytest.raises(CaseError, match='is a transformer'):
        case_from_dict(data, 'x')


def test_fixed_shunts_bus_numbers_and_slack_angle():
    """Renumbered buses (not 1..n, not sorted), a zero shunt and a swing angle of 20 deg give the
    same relative dynamics as the original."""
    data = _four_machine_data()
    data['initialization'] = 'solved'
    data.pop('powerflow')
    base = case_from_dict(copy.deepcopy(data), 'base')
    num = {b: 1000 - 7 * b for b in data['buses']}
    ren = copy.deepcopy(data)
    ren['buses'] = [num[b] for b in data['buses']]
    for ln in ren['lines']:
        ln['from'], ln['to'] = num[ln['from']], num[ln['to']]
    for row in ren['loads'] + ren['generators']:
        row['bus'] = num[row['bus']]
    ren['tcscs'][0]['line'] = [num[b] for b in ren['tcscs'][0]['line']]
    ren['shunts'] = [{'bus': num[6], 'g_pu': 0.0, 'b_pu': 0.0}]
    ren['slack_angle_deg'] = 20.0
    case = case_from_dict(ren, 'renumbered')
    assert np.allclose(build_ybus(case), build_ybus(base), atol=0, rtol=0)
    v0, v1 = solve_power_flow(base).V, solve_power_flow(case).V
    assert np.allclose(v1, v0 * np.exp(1j * math.radians(20.0)), atol=1e-12)
    op0, op1 = operating_conditions(base), operating_conditions(case)
    assert np.allclose(op0.Pm, op1.Pm, atol=1e-12)
    d0, d1 = np.angle(op0.E), np.angle(op1.E)
    assert np.allclose(np.angle(np.exp(1j * (d1 - d0 - math.radians(20)))), 0, atol=1e-12)
    # a real shunt changes the flow
    ren['shunts'] = [{'bus': num[6], 'b_pu': 0.05}]
    shunted = case_from_dict(ren, 'shunted')
    Y = build_ybus(shunted) - build_ybus(case)
    k = shunted.bus_index[num[6]]
    assert abs(Y[k, k] - 0.05j) < 1e-12 and np.count_nonzero(np.abs(Y) > 1e-12) == 1


def test_power_flow_errors_are_case_errors():
    data = _four_machine_data()
    data['initialization'] = 'solved'
    data.pop('powerflow')
    for ld in data['loads']:
        ld['p_pu'] *= 50
    case = case_from_dict(data, 'heavy')
    with pytest.raises(PowerFlowError, match='did not converge|diverged|singular') as info:
        solve_power_flow(case)
    assert isinstance(info.value, CaseError)
    data = _four_machine_data()
    data['initialization'] = 'solved'
    data.pop('powerflow')
    data['buses'].append(9)
    with pytest.raises(CaseError, match=r'bus\(es\) \[9\] are not connected .*islanded'):
        case_from_dict(data, 'island')


# ----------------------------------------------------------------------------- import
def test_import_conventions_on_kundur():
    pc = read_case(builtin_path('kundur_two_area', 'raw'), builtin_path('kundur_two_area', 'dyr'))
    case = classical_multimachine_case(pc)
    assert [g.bus for g in case.generators] == [1, 2, 3, 4]          # RAW generator order
    assert case.reference == 2 and case.slack_bus == 3               # G3 on the swing bus
    assert case.slack_angle_deg == -6.8
    assert np.allclose([g.M for g in case.generators], [2 * 6.5 * 9, 2 * 6.5 * 9,
                                                         2 * 6.175 * 9, 2 * 6.175 * 9])
    assert np.allclose([g.xd_prime for g in case.generators], 0.3 / 9)
    assert [ln.label for ln in case.lines if ln.is_transformer] == ['1-5:1', '2-6:1', '3-11:1',
                                                                    '4-10:1']
    assert np.isclose(case.line(1, 5).x_pu, 0.15 / 9)               # CZ = 2 on 900 MVA
    assert [(s.bus, s.b_pu) for s in case.shunts] == [(7, 2.0), (9, 3.5)]
    assert math.isclose(case.omega_b, 2 * math.pi * 60)


def test_case_yaml_with_psse_paths_and_overlay(tmp_path):
    for ext in ('raw', 'dyr'):
        os.makedirs(tmp_path / 'grid', exist_ok=True)
        with open(builtin_path('kundur_two_area', ext), encoding='utf-8') as src, \
                open(tmp_path / 'grid' / f'k.{ext}', 'w', encoding='utf-8') as dst:
            dst.write(src.read())
    path = tmp_path / 'mine.yaml'
    path.write_text(yaml.safe_dump({
        'psse': {'raw': 'grid/k.raw', 'dyr': 'grid/k.dyr'},
        'tcscs': [{'line': '7-8:2', 'u_min': -1.0, 'u_max': 0.5}],
        'stability_region': {'rel_angle_deg': [-170, 170]}, 'reference_machine': 1}))
    case = load_case(str(path))
    assert case.name == 'mine' and case.reference == 0
    assert case.tcscs[0].circuit_key == (7, 8, '2')
    assert case.stability_region.rel_angle_deg == (-170.0, 170.0)
    path.write_text(yaml.safe_dump({'psse': {'raw': 'grid/none.raw', 'dyr': 'grid/k.dyr'}}))
    with pytest.raises(CaseError, match='psse.raw: no file'):
        load_case(str(path))
    # a base_case on a psse case
    over = tmp_path / 'over.yaml'
    over.write_text(yaml.safe_dump({'base_case': 'kundur_two_area', 'tcscs': []}))
    assert load_case(str(over)).tcscs == []


# ----------------------------------------------------------------------------- export
def _round_trip(case: ClassicalMultimachineCase, tmp_path):
    raw, dyr = tmp_path / f'{case.name}.raw', tmp_path / f'{case.name}.dyr'
    pc = psse_from_case(case)
    write_raw(pc, raw)
    write_dyr(pc, dyr)
    return classical_multimachine_case(read_case(raw, dyr), name=case.name)


@pytest.mark.parametrize('name', ['four_machine', 'four_machine_tcsc67', 'kundur_two_area',
                                  'ieee39'])
def test_export_reimports_the_case(name, tmp_path):
    case = load_case(name)
    back = _round_trip(case, tmp_path)
    assert back.bus_numbers == case.bus_numbers
    assert [g.bus for g in back.generators] == [g.bus for g in case.generators]
    assert back.reference == case.reference
    assert np.max(np.abs(build_ybus(back) - build_ybus(case))) < 1e-9
    op0, op1 = operating_conditions(case), operating_conditions(back)
    E0 = op0.E * np.exp(-1j * np.angle(op0.E[case.reference]))
    E1 = op1.E * np.exp(-1j * np.angle(op1.E[back.reference]))
    assert np.max(np.abs(E1 - E0)) < 1e-9
    assert np.max(np.abs(op1.Pm - op0.Pm)) < 1e-9
    for attr in ('M', 'D', 'xd_prime'):
        assert np.max(np.abs(np.array([getattr(g, attr) for g in back.generators])
                             - [getattr(g, attr) for g in case.generators])) < 1e-9
    # the reduced network of the dynamics too (loads as admittances at the solved voltages)
    n0 = build_psp_network(case.with_tcscs([]))
    n1 = build_psp_network(back)
    assert np.max(np.abs(n1.Yr1 - n0.Yr1)) < 1e-9


def test_export_subcommand_and_reimport(tmp_path, capsys):
    from tcsc_control.study.cli import main

    raw, dyr = str(tmp_path / 'fm.raw'), str(tmp_path / 'fm.dyr')
    assert main(['export', '--case', 'four_machine', '--raw', raw, '--dyr', dyr]) == 0
    assert 'GENCLS' in open(dyr, encoding='utf-8').read()
    capsys.readouterr()
    assert main(['powerflow', '--raw', raw, '--dyr', dyr, '--json']) == 0
    import json

    pf = json.loads(capsys.readouterr().out)
    given = load_case('four_machine').powerflow
    for row in pf['buses']:
        assert abs(row['v_pu'] - given[row['bus']][0]) < 1e-9
        assert abs(math.radians(row['angle_deg']) - given[row['bus']][1]) < 1e-9
    assert main(['export', '--case', 'smib_classical', '--raw', raw, '--dyr', dyr]) == 2
    assert 'multimachine_classical' in capsys.readouterr().err


# ----------------------------------------------------------------------------- malformed input
def _bad_files(tmp_path):
    raw = open(builtin_path('kundur_two_area', 'raw'), encoding='utf-8').read()
    dyr = open(builtin_path('kundur_two_area', 'dyr'), encoding='utf-8').read()
    g1 = next(ln for ln in raw.splitlines(True) if ln.startswith("  1, '1',  700.0"))
    bus11 = next(ln for ln in raw.splitlines(True) if ln.startswith(' 11, '))
    b56 = "  5,   6, '1', 0.0025, 0.025, 0.04375"
    cases = {
        'truncated': (raw.replace(b56 + ', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1, 1, 25.0, 1, 1.0',
                                  "  5,   6, '1', 0.0025"), dyr, 27, 'truncated'),
        'non_numeric': (raw.replace("  6,   7, '1', 0.0010, 0.010,", "  6,   7, '1', 0.0010, 0.0x0,"),
                        dyr, 28, 'not a number'),
        'unknown_bus': (raw.replace("  9,  10, '1', 0.0010", "  9,  99, '1', 0.0010"), dyr, 33,
                        'bus 99'),
        'duplicate_generator': (raw.replace(g1, g1 + g1), dyr, 23, 'duplicate generator'),
        'missing_dyr_record': (raw, ''.join(ln for ln in dyr.splitlines(True)
                                            if not ln.startswith('4 ')), 25, 'no machine model'),
        'islanded': (raw.replace(bus11, bus11 + " 12, 'BUS 12', 230.0, 1, 1, 1, 1, 1.0, 0.0\n"),
                     dyr, 15, 'islanded'),
        'no_convergence': (raw.replace("  9, '1', 1, 1, 1, 1767.0", "  9, '1', 1, 1, 1, 17670.0"),
                           dyr, 12, 'does not converge'),
    }
    out = {}
    for key, (r, d, line, what) in cases.items():
        rp, dp = tmp_path / f'{key}.raw', tmp_path / f'{key}.dyr'
        rp.write_text(r)
        dp.write_text(d)
        out[key] = (str(rp), str(dp), line, what)
    return out


MALFORMED = ['truncated', 'non_numeric', 'unknown_bus', 'duplicate_generator',
             'missing_dyr_record', 'islanded', 'no_convergence']


@pytest.mark.parametrize('kind', MALFORMED)
def test_malformed_psse_input_exits_2_naming_file_and_line(kind, tmp_path, capsys):
    from tcsc_control.study.cli import main

    raw, dyr, line, what = _bad_files(tmp_path)[kind]
    assert main(['powerflow', '--raw', raw, '--dyr', dyr]) == 2
    err = capsys.readouterr().err
    named = raw if kind != 'missing_dyr_record' else raw      # the generator's RAW line
    assert f'{named}:{line}:' in err, err
    assert what in err, err
    assert 'Traceback' not in err
    # a study registered through add_study reads the files before it runs
    assert main(['placement', '--raw', raw, '--dyr', dyr]) == 2
    assert f'{named}:{line}:' in capsys.readouterr().err


def test_malformed_input_from_a_real_process_has_no_traceback(tmp_path):
    raw, dyr, line, _ = _bad_files(tmp_path)['non_numeric']
    proc = subprocess.run([sys.executable, '-m', 'tcsc_control.study.cli', 'powerflow', '--raw', raw,
                           '--dyr', dyr], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2
    assert f'{raw}:{line}: field X:' in proc.stderr and 'Traceback' not in proc.stderr
    proc = subprocess.run([sys.executable, '-m', 'tcsc_control.study.cli', 'simulate', '--raw', raw],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2 and '--raw and --dyr go together' in proc.stderr


# ----------------------------------------------------------------------------- detailed plant
def test_detailed_plant_opens_one_circuit(tmp_path):
    """The four-machine network with a second circuit 6-8 under the detailed machines: 6-8:2
    opens that circuit, 6-8 both; the TCSC's circuit cannot be opened."""
    from tcsc_sim.events import Fault, Scenario, ScenarioError
    from tcsc_sim.plants.detailed_multimachine import DetailedMultimachineCase

    data = _four_machine_data()
    data['lines'].append({'from': 6, 'to': 8, 'ckt': '2', 'r_pu': 1.0, 'x_pu': 1.0})
    data['name'] = 'four_machine_parallel'
    path = tmp_path / 'parallel.yaml'
    path.write_text(yaml.safe_dump(data))
    with open(os.path.join(ROOT, 'tcsc_sim', 'cases', 'four_machine_detailed.yaml'),
              encoding='utf-8') as fh:
        spec = yaml.safe_load(fh)
    spec['network_case'] = str(path)
    det = DetailedMultimachineCase.from_dict(spec, 'parallel_detailed')

    def run(trip):
        sim = det.make_simulator(Scenario((Fault.cycles(8, 3, trip_line=trip),), 0.3))
        sim.reset()
        for _ in range(18):
            s = sim.step(np.zeros(1))
        return s.rel_angles_rad

    one, both = run((6, 8, '2')), run((6, 8))
    assert np.all(np.isfinite(one)) and not np.allclose(one, both)
    with pytest.raises(ScenarioError, match='carries a TCSC'):
        det.make_simulator(Scenario((Fault.cycles(8, 3, trip_line=(3, 7)),), 0.2))
    with pytest.raises(ScenarioError, match="no circuit 'X'"):
        det.make_simulator(Scenario((Fault.cycles(8, 3, trip_line=(6, 8, 'X')),), 0.2))
