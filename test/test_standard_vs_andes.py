"""The standard-model plant against an established simulator: ANDES 2.0.0 on ANDES's own files.

Issue 22's acceptance: trajectories agree with an established simulator on the same RAW/DYR
files (GENROU + exciter + governor, constant-impedance loads, bolted faults) within 0.5 deg over
10 s. The files are the ones ANDES ships (``andes/cases/kundur/kundur.raw`` and
``kundur_full.dyr``: Kundur's two-area system with GENROU + EXDC2 + TGOV1 on every machine), not
the project's. ANDES is a test oracle installed outside the project venv; it runs in its own
interpreter (``$TCSC_WAC_ANDES_PYTHON``, default ``$TMPDIR/andes_venv/bin/python``) through
``test/andes_oracle.py``; the test skips, saying why, when that interpreter is absent.

What is adjusted, and why (docs/standard-models.md, "Against ANDES"):

* the ANDES-only ``Toggle`` record at the end of ``kundur_full.dyr`` is dropped (it is not PSS/E
  dynamic data; our reader refuses it; the scenario's own trip replaces it);
* ANDES's EXDC2 is not PSS/E's (constant VR limits, EFD multiplied by speed); the oracle runs the
  EXDC2 records as ANDES's ESDC2A, the IEEE DC2A block diagram of PSS/E's EXDC2 with the same 16
  CONs. ANDES's ESDC2A reads the bus voltage, not its transducer output, so the records' TR
  (0.02 s) is set to 0 for both simulators: the same block diagram on both sides;
* ANDES's swing equation is written in torque, PSS/E's in power (``PMECH/(1 + dw)``); the oracle
  adds PMECH0 to ANDES's D, which makes ANDES's the linearization of PSS/E's (``psse_swing``);
* loads constant impedance in ANDES (PQ p2z = q2z = 1), its fault reactance the smallest it
  converges with (xf = 1e-4 p.u.; ours bolted), its trapezoid at a 2 ms fixed step.

Measured (2026-12-17): max |d delta| 0.29 deg over 10 s at ANDES's 2 ms step, 0.17 deg at 1 ms
(ours converged: 8 RK4 steps per cycle, 0.002 deg from 16); ANDES as shipped (its EXDC2, its
swing equation, TR = 0.02 s) against ours on the unmodified file: 2.85 deg (fault only).

The other models ANDES also has (``test_other_model_sets_agree_with_andes_within_half_a_degree``;
DYRs derived from kundur_full.dyr and ANDES's kundur_sexs.xlsx / kundur_ieeest.xlsx; only the
swing equation bridged): GENROU + IEEEX1 + TGOV1 0.157 deg (0.104 at 1 ms), GENROU + SEXS +
TGOV1 + IEEEST 0.080 deg. ANDES 2.0.0's IEEEX1 declares VRMAX*v bounds but its limiter enforces
the constant VRMAX, VRMIN (PSS/E's IEEEX1, DC1A); the test asserts that from the oracle's report.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from tcsc_sim.case import load_case
from tcsc_sim.events import Fault, Scenario
from tcsc_sim.plants.standard_multimachine import StandardMultimachineCase
from tcsc_sim.simulator import run_closed_loop

HERE = Path(__file__).resolve().parent
ORACLE = HERE / 'andes_oracle.py'
FAULT_BUS, T_FAULT, FAULT_S = 7, 1.0, 0.1          # bus 7 ('3', the load bus of area 1), 6 cycles
TRIP = (7, 8, '1')                                 # cleared by opening one of the three 7-8 circuits
T_END = 10.0


def _andes(cases: dict | None = None) -> tuple[str, dict]:
    """ANDES's interpreter and the paths of its case files (one probe), or a skip saying why.

    ``cases``: {key: ANDES case name}; default the Kundur pair as ``raw`` and ``dyr``."""
    cases = cases or {'raw': 'kundur/kundur.raw', 'dyr': 'kundur/kundur_full.dyr'}
    default = os.path.join(os.environ.get('TMPDIR', '/tmp'), 'andes_venv', 'bin', 'python')
    py = os.environ.get('TCSC_WAC_ANDES_PYTHON', default)
    if not os.access(py, os.X_OK):
        pytest.skip(f'ANDES (the oracle) not installed: no interpreter {py}; install it outside the '
                    f'project venv (python3 -m venv {os.path.dirname(os.path.dirname(py))} && '
                    f'.../bin/pip install andes==2.0.0) or set TCSC_WAC_ANDES_PYTHON')
    code = ("import andes, json; print(json.dumps({'version': andes.__version__, "
            + ''.join(f"{k!r}: andes.get_case({v!r}), " for k, v in cases.items()) + "}))")
    probe = subprocess.run([py, '-c', code], check=False, capture_output=True, text=True,
                           timeout=120)
    if probe.returncode != 0:
        pytest.skip(f'ANDES does not import in {py}: {probe.stderr.strip()[-300:]}')
    return py, json.loads(probe.stdout.strip().splitlines()[-1])


def dyr_records(text: str) -> list[str]:
    """The records of a DYR text (each ends with '/')."""
    return [r.strip() + ' /' for r in text.split('/') if r.strip()]


def prepare_dyr(text: str) -> str:
    """ANDES's kundur_full.dyr for both simulators: the Toggle record dropped, EXDC2's TR = 0."""
    out = []
    for rec in dyr_records(text):
        fields = rec[:-1].split()
        model = fields[1].strip("'")
        if model == 'Toggle':
            continue
        if model == 'EXDC2':
            k = 4 if fields[2] == "'" else 3           # the CON after BUS 'MODEL' ID
            fields[k] = '0.0'
            rec = ' '.join(fields) + ' /'
        out.append(rec)
    return '\n'.join(out) + '\n'


def test_prepare_dyr_drops_toggle_and_zeroes_tr():
    text = ("      1 'EXDC2 ' 1    0.20000E-01   20.000  0.02 1 1 5.2 -4.16 1 0.83 0.0754 1.246 0"
            " 0 0 1 1 /\n   Line 'Toggle' Line_8     2.0  /\n 2 'TGOV1' 1 0.05 0.49 33 0.4 2.1 7 0 /")
    got = dyr_records(prepare_dyr(text))
    assert len(got) == 2
    assert re.match(r"1 'EXDC2 ' 1 0\.0 20\.000 0\.02 ", got[0]), got[0]
    assert got[1].startswith("2 'TGOV1' 1 0.05 0.49")


def _our_run(raw: str, dyr: Path, tmp_path: Path, name: str, substeps: int = 8,
             fault: tuple = (FAULT_BUS, T_FAULT, FAULT_S, TRIP), t_end: float = T_END):
    """The standard-model plant on RAW + DYR: the case, sample times, relative angles (rad) and
    the samples' extra channels (``efd_pu_<i>``, ...). ``fault``: (bus, t, duration, trip)."""
    case_yaml = tmp_path / f'{name}.yaml'
    case_yaml.write_text(yaml.safe_dump({'psse': {'raw': raw, 'dyr': str(dyr)},
                                         'dynamics': 'full', 'name': name}))
    case = load_case(str(case_yaml))
    assert isinstance(case, StandardMultimachineCase)
    bus, t_f, dur, trip = fault
    scenario = Scenario(events=(Fault(bus=bus, t_s=t_f, duration_s=dur, trip_line=trip),),
                        duration_s=t_end)
    sim = case.make_simulator(scenario, h_s=1 / 60, substeps=substeps)
    traj = run_closed_loop(sim, duration_s=t_end)
    assert traj.stable
    return case, np.asarray(traj.t_s), np.asarray(traj.rel_angles_rad), traj.extra


def _andes_spec(raw: str, dyr: Path, fault: tuple = (FAULT_BUS, T_FAULT, FAULT_S, TRIP),
                t_end: float = T_END, **options) -> dict:
    """The oracle's spec for the scenario (default this file's; ``fault`` as in
    :func:`_our_run`; options: rename, h, ...)."""
    bus, t_f, dur, trip = fault
    return {'raw': raw, 'dyr': str(dyr), 't_end': t_end, 'h': 0.002, 'tol': 1e-8,
            'faults': [{'bus': bus, 'tf': t_f, 'tc': t_f + dur, 'xf': 1e-4}],
            'trips': [{'from': trip[0], 'to': trip[1], 'ckt': trip[2], 't': t_f + dur}],
            'psse_swing': True, **options}


def _start_andes(py: str, spec: dict, folder: Path) -> subprocess.Popen:
    """Start the oracle on ``spec`` in ``folder`` (its result: :func:`_andes_result`)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / 'spec.json').write_text(json.dumps(spec))
    return subprocess.Popen([py, str(ORACLE), str(folder / 'spec.json'), str(folder / 'out.json')],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _andes_result(proc: subprocess.Popen, folder: Path) -> dict:
    """Wait for the oracle and read its ``out.json``."""
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, out[-2000:] + err[-2000:]
    return json.loads((folder / 'out.json').read_text())


def _deviations(case, t, ours, ref, swing_bus: int = 1) -> dict:
    """Max |d delta| (deg) over the run per machine bus, angles relative to the swing bus
    (``swing_bus``, the RAW's: 1 in ANDES's Kundur file)."""
    ta = np.asarray(ref['t'])
    buses = [g.bus for g in case.generators]
    ref_bus = buses[case.reference]
    assert ref_bus == swing_bus                           # the RAW's swing bus
    others = [b for b in buses if b != ref_bus]
    dev = {}
    for j, bus in enumerate(others):
        theirs = np.interp(t, ta, np.asarray(ref['delta'][str(bus)])
                           - np.asarray(ref['delta'][str(ref_bus)]))
        assert abs(ours[0, j] - theirs[0]) < np.radians(1e-3)       # the same power flow
        dev[bus] = float(np.degrees(np.abs(ours[:, j] - theirs)).max())
    return dev


@pytest.mark.slow
def test_kundur_agrees_with_andes_within_half_a_degree(tmp_path):
    py, files = _andes()
    raw = files['raw']
    dyr_text = Path(files['dyr']).read_text(encoding='utf-8')
    assert dyr_text.count("'GENROU'") == 4 and dyr_text.count('EXDC2') == 4
    assert dyr_text.count("'TGOV1'") == 4
    dyr = tmp_path / 'kundur_full_both.dyr'
    dyr.write_text(prepare_dyr(dyr_text))

    # ANDES in its own process while ours runs
    proc = _start_andes(py, _andes_spec(raw, dyr, rename={'EXDC2': 'ESDC2A'}), tmp_path / 'andes')
    case, t, ours, _ = _our_run(raw, dyr, tmp_path, 'andes_kundur')
    ref = _andes_result(proc, tmp_path / 'andes')

    # the same machines in the same order, angles relative to the reference (the swing bus 1)
    dev = list(_deviations(case, t, ours, ref).values())
    print('max |d delta| per machine (deg):', np.round(dev, 4), file=sys.stderr)
    # a swing worth comparing (a test that can fail): the area-2 machines swing > 30 deg
    assert np.degrees(np.ptp(ours[:, -1])) > 30.0
    assert max(dev) < 0.5, dev


# --- the other models ANDES also has: IEEEX1, SEXS, IEEEST (TGOV1 in every set) ---------------
#
# ANDES's DYR files use none of them, so each set's DYR is written from ANDES's kundur_full.dyr
# (GENROU, TGOV1 and the EXDC2 data as they are) and, for SEXS and IEEEST, from the data of
# ANDES's own xlsx cases of the same system (kundur_sexs.xlsx, kundur_ieeest.xlsx), read by the
# oracle in ANDES's interpreter: SEXS on every machine, IEEEST where ANDES puts it (machine 1;
# the same record on machine 3 as well halves its effect on the relative angles, 0.19 deg
# against 0.42 deg).


def parse_record(rec: str) -> tuple[int | str, str, str, list[str]]:
    """``BUS 'MODEL' ID CONs /`` -> (bus, model, id, cons as written); the bus stays text where
    it is not a number (ANDES's ``Line 'Toggle' ...``)."""
    m = re.fullmatch(r"\s*(\S+)\s+'([^']*)'\s+(\S+)\s+(.*?)\s*/\s*", rec, flags=re.S)
    if m is None:
        raise ValueError(f'not a DYR record: {rec!r}')
    bus = int(m.group(1)) if m.group(1).isdigit() else m.group(1)
    return bus, m.group(2).strip(), m.group(3), m.group(4).split()


def ieeex1_dyr(text: str) -> str:
    """kundur_full.dyr with its EXDC2 records as IEEEX1 (the same 16 CONs; TR kept), no Toggle."""
    out = []
    for rec in dyr_records(text):
        bus, model, gid, cons = parse_record(rec)
        if model == 'Toggle':
            continue
        if model == 'EXDC2':
            rec = f"{bus} 'IEEEX1' {gid} {' '.join(cons)} /"
        out.append(rec)
    return '\n'.join(out) + '\n'


def _bus_of(rows: list[dict], idx, what: str) -> int:
    """The bus of the GENROU row with ANDES idx ``idx``."""
    buses = [int(r['bus']) for r in rows if str(r['idx']) == str(idx)]
    if len(buses) != 1:
        raise ValueError(f'{what}: no single GENROU with idx {idx!r} in ANDES\'s sheet')
    return buses[0]


def sexs_ieeest_dyr(text: str, tables: dict) -> str:
    """kundur_full.dyr with each EXDC2 record replaced by the SEXS of ANDES's kundur_sexs.xlsx
    (same machine), plus the IEEEST records of ANDES's kundur_ieeest.xlsx at their machines; no
    Toggle.

    ``tables``: {'sexs': {'SEXS': rows, 'GENROU': rows}, 'ieeest': {'IEEEST', 'EXDC2', 'GENROU'}}
    (the oracle's ``--sheets`` output)."""
    sexs = {_bus_of(tables['sexs']['GENROU'], r['syn'], f"SEXS {r['idx']}"): r
            for r in tables['sexs']['SEXS']}
    exc_syn = {str(r['idx']): r['syn'] for r in tables['ieeest']['EXDC2']}
    pss = {_bus_of(tables['ieeest']['GENROU'], exc_syn[str(r['avr'])], f"IEEEST {r['idx']}"): r
           for r in tables['ieeest']['IEEEST']}
    out, ids = [], {}
    for rec in dyr_records(text):
        bus, model, gid, _ = parse_record(rec)
        if model == 'Toggle':
            continue
        if model == 'GENROU':
            ids[bus] = gid
        if model == 'EXDC2':
            if bus not in sexs:
                raise ValueError(f'kundur_sexs.xlsx has no SEXS for the machine at bus {bus}')
            r = sexs[bus]
            rec = (f"{bus} 'SEXS' {gid} {r['TATB']} {r['TB']} {r['K']} {r['TE']} {r['EMIN']} "
                   f"{r['EMAX']} /")
        out.append(rec)
    for bus, r in sorted(pss.items()):
        ib = 0 if r['busr'] is None else int(r['busr'])
        cons = ' '.join(str(r[k]) for k in ('A1', 'A2', 'A3', 'A4', 'A5', 'A6', 'T1', 'T2', 'T3',
                                            'T4', 'T5', 'T6', 'KS', 'LSMAX', 'LSMIN', 'VCU', 'VCL'))
        out.append(f"{bus} 'IEEEST' {ids[bus]} {int(r['MODE'])} {ib} {cons} /")
    return '\n'.join(out) + '\n'


def _andes_sheets(py: str, *cases: str) -> dict:
    """``{case: {sheet: rows}}`` of ANDES's xlsx cases, each ``'CASE.xlsx:SHEET,SHEET'``."""
    run = subprocess.run([py, str(ORACLE), '--sheets', *cases], check=False,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_ieeex1_dyr_renames_exdc2_and_keeps_tr():
    text = ("      1 'EXDC2 ' 1    0.20000E-01   20.000  0.02 1 1 5.2 -4.16 1 0.83 0.0754 1.246 0"
            " 0 0 1 1 /\n   Line 'Toggle' Line_8     2.0  /\n 2 'TGOV1' 1 0.05 0.49 33 0.4 2.1 7 0 /")
    got = dyr_records(ieeex1_dyr(text))
    assert len(got) == 2
    assert got[0] == "1 'IEEEX1' 1 0.20000E-01 20.000 0.02 1 1 5.2 -4.16 1 0.83 0.0754 1.246 0 0 0 1 1 /"
    assert parse_record(got[1]) == (2, 'TGOV1', '1', ['0.05', '0.49', '33', '0.4', '2.1', '7', '0'])


def test_sexs_ieeest_dyr_from_andes_tables():
    text = ("1 'GENROU' 1 8 0.03 0.4 0.05 6.5 0 1.8 1.7 0.3 0.55 0.25 0.06 0 0 /\n"
            "1 'EXDC2 ' 1 0.02 20 0.02 1 1 5.2 -4.16 1 0.83 0.0754 1.246 0 0 0 1 1 /\n"
            "3 'GENROU' 1 8 0.03 0.4 0.05 6.175 0 1.8 1.7 0.3 0.55 0.25 0.06 0 0 /\n"
            "3 'EXDC2 ' 1 0.02 20 0.02 1 1 5.2 -4.16 1 0.83 0.0754 1.246 0 0 0 1 1 /\n"
            "Line 'Toggle' Line_8 2.0 /\n")
    gen = [{'idx': 'G1', 'bus': 1}, {'idx': 'G3', 'bus': 3}]
    sexs = [{'idx': 1, 'syn': 'G3', 'TATB': 0.4, 'TB': 5, 'K': 20, 'TE': 0.83, 'EMIN': 0,
             'EMAX': 5},
            {'idx': 2, 'syn': 'G1', 'TATB': 0.5, 'TB': 6, 'K': 30, 'TE': 0.5, 'EMIN': -1,
             'EMAX': 4}]
    pss = [{'idx': 1, 'avr': 'E1', 'MODE': 1, 'busr': None, **{f'A{k}': k for k in range(1, 7)},
            **{f'T{k}': 10 + k for k in range(1, 7)}, 'KS': 2, 'LSMAX': 0.2, 'LSMIN': -0.2,
            'VCU': 1.2, 'VCL': 0.8}]
    tables = {'sexs': {'SEXS': sexs, 'GENROU': gen},
              'ieeest': {'IEEEST': pss, 'EXDC2': [{'idx': 'E1', 'syn': 'G1'}], 'GENROU': gen}}
    got = [parse_record(r) for r in dyr_records(sexs_ieeest_dyr(text, tables))]
    assert [(b, m) for b, m, _, _ in got] == [(1, 'GENROU'), (1, 'SEXS'), (3, 'GENROU'),
                                              (3, 'SEXS'), (1, 'IEEEST')]
    assert got[1][3] == ['0.5', '6', '30', '0.5', '-1', '4']          # machine 1's own row
    assert got[3][3] == ['0.4', '5', '20', '0.83', '0', '5']
    want = ['1', '0', '1', '2', '3', '4', '5', '6', '11', '12', '13', '14', '15', '16', '2', '0.2',
            '-0.2', '1.2', '0.8']
    assert got[4][3] == want
    with pytest.raises(ValueError, match='no SEXS for the machine at bus 3'):
        sexs_ieeest_dyr(text, {**tables, 'sexs': {'SEXS': sexs[1:], 'GENROU': gen}})


def _model_set_dyr(name: str, py: str, dyr_text: str) -> str:
    if name == 'ieeex1':
        return ieeex1_dyr(dyr_text)
    sexs, ieeest = 'kundur/kundur_sexs.xlsx', 'kundur/kundur_ieeest.xlsx'
    got = _andes_sheets(py, f'{sexs}:SEXS,GENROU', f'{ieeest}:IEEEST,EXDC2,GENROU')
    return sexs_ieeest_dyr(dyr_text, {'sexs': got[sexs], 'ieeest': got[ieeest]})


# what ANDES must have loaded from each set's DYR (a record it skipped would compare nothing)
MODEL_SETS = {
    'ieeex1': {'GENROU': 4, 'IEEEX1': 4, 'TGOV1': 4},
    'sexs_ieeest': {'GENROU': 4, 'SEXS': 4, 'TGOV1': 4, 'IEEEST': 1},
}


@pytest.fixture(scope='module')
def andes_model_sets(tmp_path_factory):
    """Per model set: (raw, dyr, the running oracle, its folder); both ANDES runs at once."""
    py, files = _andes()
    dyr_text = Path(files['dyr']).read_text(encoding='utf-8')
    runs = {}
    for name in MODEL_SETS:
        folder = tmp_path_factory.mktemp(f'andes_{name}')
        dyr = folder / f'kundur_{name}.dyr'
        dyr.write_text(_model_set_dyr(name, py, dyr_text))
        runs[name] = (files['raw'], dyr, _start_andes(py, _andes_spec(files['raw'], dyr), folder),
                      folder)
    yield runs
    for _, _, proc, _ in runs.values():
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.mark.slow
@pytest.mark.parametrize('name', list(MODEL_SETS))
def test_other_model_sets_agree_with_andes_within_half_a_degree(andes_model_sets, name, tmp_path):
    """GENROU + IEEEX1 + TGOV1 and GENROU + SEXS + TGOV1 + IEEEST, no definition bridged but the
    swing equation (``psse_swing``): ANDES's IEEEX1, SEXS, IEEEST and TGOV1 are PSS/E's block
    diagrams (docs/standard-models.md, "Against ANDES")."""
    raw, dyr, proc, folder = andes_model_sets[name]
    # 4 RK4 steps per cycle: 0.0014 deg (IEEEX1), 1e-6 deg (SEXS) from 8
    case, t, ours, extra = _our_run(raw, dyr, tmp_path, f'andes_kundur_{name}', substeps=4)
    ref = _andes_result(proc, folder)
    assert ref['devices'] == MODEL_SETS[name], ref['devices']
    if name == 'ieeex1':
        # ANDES 2.0.0's IEEEX1 declares the limits VRMAX*v (its EXDC2 with moving bounds), but
        # its limiter enforces the constant VRMAX, VRMIN: PSS/E's IEEEX1 (DC1A). Should a later
        # ANDES apply VRMAX*v, this set compares two definitions, and must be bridged anew.
        assert ref['limits']['IEEEX1'] == {'LA': ['VRMIN', 'VRMAX']}, ref['limits']
    dev = _deviations(case, t, ours, ref)
    print(f'{name}: max |d delta| per machine (deg):', {b: round(d, 4) for b, d in dev.items()},
          file=sys.stderr)
    efd = {str(g.bus): np.asarray(extra[f'efd_pu_{k + 1}']) for k, g in enumerate(case.generators)}
    print(f'{name}: max |d EFD| per machine (p.u.):',
          {b: round(float(np.abs(e - np.interp(t, np.asarray(ref['t']), ref['vf'][b])).max()), 5)
           for b, e in efd.items()}, file=sys.stderr)
    assert np.degrees(np.ptp(ours[:, -1])) > 30.0
    assert max(dev.values()) < 0.5, dev
