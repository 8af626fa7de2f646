"""Case loading, validation errors and the model dispatch."""
from __future__ import annotations

import copy

import pytest
import yaml

from tcsc_sim.case import CaseError, MODEL_TYPES, builtin_cases, load_case
from tcsc_sim.events import (Fault, LineTrip, MechanicalPowerModulation, ParameterOverride,
                             Scenario, ScenarioError, VoltageModulation)


@pytest.fixture(scope='module')
def four_dict() -> dict:
    import importlib.resources
    text = (importlib.resources.files('tcsc_sim') / 'cases' / 'four_machine.yaml').read_text()
    return yaml.safe_load(text)


def test_builtin_four_machine_loads():
    assert 'four_machine' in builtin_cases()
    case = load_case('four_machine')
    assert case.model == 'multimachine_classical' and case.name == 'four_machine'
    assert case.n_gen == 4 and len(case.buses) == 8 and len(case.lines) == 8
    assert case.reference == 0 and case.machine_ids == (1, 2, 3, 4)
    # the default TCSC: line 3-7 (lossless, x = 0.5, B0 = -2), rated 20 % capacitive / 20 %
    # inductive: X in [0.4, 0.6] -> u = -1/X - B0 in [-2.5 + 2, -1/0.6 + 2] = [-0.5, +1/3]
    assert [tuple(t.line) for t in case.tcscs] == [(3, 7)]
    assert case.tcscs[0].u_min == pytest.approx(-0.5, abs=1e-12)
    assert case.tcscs[0].u_max == pytest.approx(1.0 / 3.0, abs=1e-12)
    assert case.tcscs[0].compensation == (0.2, 0.2)
    assert case.tcscs[0].allow_overcompensation == ''
    assert case.stability_region.rel_angle_deg == (-150.0, 50.0)
    assert [g.M for g in case.generators] == [290.0, 2.95, 5.0, 3.95]


def test_builtin_four_machine_tcsc67_loads():
    """The first version's placement (line 6-7, u in [-0.5, 0.5]), kept as its own case."""
    assert 'four_machine_tcsc67' in builtin_cases()
    case = load_case('four_machine_tcsc67')
    assert case.model == 'multimachine_classical' and case.name == 'four_machine_tcsc67'
    assert case.n_gen == 4 and len(case.buses) == 8 and len(case.lines) == 8
    assert case.reference == 0 and case.machine_ids == (1, 2, 3, 4)
    assert [tuple(t.line) for t in case.tcscs] == [(6, 7)]
    assert case.tcscs[0].u_min == -0.5 and case.tcscs[0].u_max == 0.5
    assert case.tcscs[0].compensation is None and case.tcscs[0].allow_overcompensation
    assert case.stability_region.rel_angle_deg == (-150.0, 50.0)
    assert [g.M for g in case.generators] == [290.0, 2.95, 5.0, 3.95]


def test_load_from_path(tmp_path, four_dict):
    p = tmp_path / 'mine.yaml'
    p.write_text(yaml.safe_dump(four_dict))
    case = load_case(str(p))
    assert case.n_gen == 4


def write(tmp_path, d) -> str:
    p = tmp_path / 'bad.yaml'
    p.write_text(yaml.safe_dump(d))
    return str(p)


@pytest.mark.parametrize('mutate, fragment', [
    (lambda d: d['lines'].append({'from': 6, 'to': 99, 'x_pu': 0.1}), 'unknown bus 99'),
    (lambda d: d['lines'][0].__setitem__('x_pu', 0.0), 'x_pu must be > 0'),
    (lambda d: d['lines'][0].__setitem__('x_pu', -0.2), 'x_pu must be > 0'),
    (lambda d: d['lines'].append({'from': 5, 'to': 1, 'x_pu': 0.3}), 'duplicate line 5-1'),
    (lambda d: d['tcscs'].__setitem__(0, {'line': [2, 3], 'u_min': -0.5, 'u_max': 0.5}),
     'tcscs[0].line: no line 2-3'),
    (lambda d: d['tcscs'].__setitem__(0, {'line': d['tcscs'][0]['line'], 'u_min': 0.9, 'u_max': 0.3}),
     'u_min (0.9) must be <= u_max'),
    (lambda d: d['generators'][1].__setitem__('bus', 42), 'generators[1].bus: unknown bus 42'),
    (lambda d: d['generators'][1].__setitem__('M', 0), 'generators[1].M must be > 0'),
    (lambda d: d['loads'][0].__setitem__('bus', 77), 'loads[0].bus: unknown bus 77'),
    (lambda d: d.__setitem__('lines', [ln for ln in d['lines'] if ln['from'] != 4]),
     'singular network: bus(es) [4]'),
    (lambda d: d['lines'][2].__setitem__('oops', 1), "unknown field(s) ['oops']"),
    (lambda d: d.__setitem__('reference_machine', 7), 'reference_machine must be in 1..4'),
    (lambda d: d['powerflow'].pop(), 'powerflow: no solution for bus(es) [8]'),
    (lambda d: d.__setitem__('model', 'no_such_model'), "unknown model 'no_such_model'"),
])
def test_malformed_case_raises_case_error(tmp_path, four_dict, mutate, fragment):
    d = copy.deepcopy(four_dict)
    mutate(d)
    with pytest.raises(CaseError) as err:
        load_case(write(tmp_path, d))
    assert fragment in str(err.value)


def test_unknown_model_lists_known_models(tmp_path, four_dict):
    d = copy.deepcopy(four_dict)
    d['model'] = 'quantum'
    with pytest.raises(CaseError, match='multimachine_classical'):
        load_case(write(tmp_path, d))


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(CaseError, match='neither a built-in case'):
        load_case('no_such_case_anywhere')
    p = tmp_path / 'broken.yaml'
    p.write_text('model: [unclosed')
    with pytest.raises(CaseError, match='not valid YAML'):
        load_case(str(p))


def test_model_table_names_the_other_helpers_classes():
    assert MODEL_TYPES['multimachine_classical'] == 'tcsc_sim.grid.multimachine_case:ClassicalMultimachineCase'
    assert set(MODEL_TYPES) >= {'smib_classical', 'smib_detailed', 'multimachine_detailed'}


def test_tcsc_location_is_a_case_parameter():
    from tcsc_sim.grid.multimachine_case import Tcsc
    case = load_case('four_machine').with_tcscs([Tcsc((6, 8), -0.2, 0.3)])
    assert case.tcscs[0].line == (6, 8)
    with pytest.raises(CaseError, match='no line 1-2'):
        load_case('four_machine').with_tcscs([Tcsc((1, 2), -0.2, 0.3)])


def test_scenario_round_trip_and_errors():
    scen = Scenario(events=(Fault.cycles(3, 3), Fault(4, 0.5, 0.1, trip_line=(4, 8)),
                            LineTrip(7, 8, 1.0), VoltageModulation(0.125, 3.77),
                            MechanicalPowerModulation(0.1, 2.0, machine=2),
                            ParameterOverride('D', -1.91)), duration_s=5.0, name='s')
    d = yaml.safe_load(yaml.safe_dump(scen.to_dict()))
    assert Scenario.from_dict(d) == scen
    assert scen.events[0].duration_s == pytest.approx(0.05)
    with pytest.raises(ScenarioError, match='unknown event kind'):
        Scenario.from_dict({'events': [{'kind': 'earthquake'}]})
    with pytest.raises(ScenarioError, match='duration_s must be >= 0'):
        Fault(2, 0.0, -1.0)
    with pytest.raises(ScenarioError, match='integer bus'):
        Fault('two')
    with pytest.raises(ScenarioError, match='unknown field'):
        Scenario.from_dict({'events': [{'kind': 'fault', 'bus': 2, 'cycles': 3}]})


@pytest.mark.parametrize('text', ['3-7', '3–7', ' 3 - 7 ', '3-7:1'])
def test_tcsc_line_as_text(four_dict, text):
    from tcsc_sim.case import case_from_dict

    d = copy.deepcopy(four_dict)
    d['tcscs'][0]['line'] = text
    assert case_from_dict(d).tcscs[0].line == (3, 7)


@pytest.mark.parametrize('text, match', [('3/7', 'FROM-TO'), ('3-7:2', "circuit '2'"),
                                         ('', 'FROM-TO')])
def test_tcsc_line_text_errors(four_dict, text, match):
    from tcsc_sim.case import case_from_dict

    d = copy.deepcopy(four_dict)
    d['tcscs'][0]['line'] = text
    with pytest.raises(CaseError, match=match) as info:
        case_from_dict(d)
    assert 'tcscs[0].line' in str(info.value)


def test_case_registry_imports_no_model():
    """case.py is generic: importing it loads no plant and no schema (no import circle)."""
    import subprocess
    import sys

    code = ('import sys, tcsc_sim.case; '
            'print(sorted(m for m in sys.modules if m.startswith("tcsc_sim")))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "['tcsc_sim', 'tcsc_sim.case']"
    # the schema imports the registry's helpers, not a plant
    code = ('import sys, tcsc_sim.grid.multimachine_case; '
            'print(sorted(m for m in sys.modules if m.startswith("tcsc_sim")))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert 'tcsc_sim.plants.classical_multimachine' not in out.stdout and 'tcsc_sim.grid.network' not in out.stdout


def test_case_registry_holds_no_schema():
    from tcsc_sim import case

    for name in ('ClassicalMultimachineCase', 'Tcsc', 'Line', 'CASES_PACKAGE'):
        assert not hasattr(case, name), name
