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


def _andes() -> tuple[str, dict]:
    """ANDES's interpreter and the paths of its Kundur files (one probe), or a skip saying why."""
    default = os.path.join(os.environ.get('TMPDIR', '/tmp'), 'andes_venv', 'bin', 'python')
    py = os.environ.get('TCSC_WAC_ANDES_PYTHON', default)
    if not os.access(py, os.X_OK):
        pytest.skip(f'ANDES (the oracle) not installed: no interpreter {py}; install it outside the '
                    f'project venv (python3 -m venv {os.path.dirname(os.path.dirname(py))} && '
                    f'.../bin/pip install andes==2.0.0) or set TCSC_WAC_ANDES_PYTHON')
    code = ("import andes, json; print(json.dumps({'version': andes.__version__, "
            "'raw': andes.get_case('kundur/kundur.raw'), "
            "'dyr': andes.get_case('kundur/kundur_full.dyr')}))")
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


@pytest.mark.slow
def test_kundur_agrees_with_andes_within_half_a_degree(tmp_path):
    py, files = _andes()
    raw = files['raw']
    dyr_text = Path(files['dyr']).read_text(encoding='utf-8')
    assert dyr_text.count("'GENROU'") == 4 and dyr_text.count('EXDC2') == 4
    assert dyr_text.count("'TGOV1'") == 4
    dyr = tmp_path / 'kundur_full_both.dyr'
    dyr.write_text(prepare_dyr(dyr_text))

    # ours: the standard-model plant on the same files
    case_yaml = tmp_path / 'andes_kundur.yaml'
    case_yaml.write_text(yaml.safe_dump({'psse': {'raw': raw, 'dyr': str(dyr)},
                                         'dynamics': 'full', 'name': 'andes_kundur'}))
    case = load_case(str(case_yaml))
    assert isinstance(case, StandardMultimachineCase)
    scenario = Scenario(events=(Fault(bus=FAULT_BUS, t_s=T_FAULT, duration_s=FAULT_S,
                                      trip_line=TRIP),), duration_s=T_END)
    sim = case.make_simulator(scenario, h_s=1 / 60, substeps=8)
    traj = run_closed_loop(sim, duration_s=T_END)
    assert traj.stable
    ours = np.asarray(traj.rel_angles_rad)
    t = np.asarray(traj.t_s)

    # ANDES
    spec = {'raw': raw, 'dyr': str(dyr), 't_end': T_END, 'h': 0.002, 'tol': 1e-8,
            'faults': [{'bus': FAULT_BUS, 'tf': T_FAULT, 'tc': T_FAULT + FAULT_S, 'xf': 1e-4}],
            'trips': [{'from': TRIP[0], 'to': TRIP[1], 'ckt': TRIP[2], 't': T_FAULT + FAULT_S}],
            'rename': {'EXDC2': 'ESDC2A'}, 'psse_swing': True}
    (tmp_path / 'spec.json').write_text(json.dumps(spec))
    run = subprocess.run([py, str(ORACLE), str(tmp_path / 'spec.json'), str(tmp_path / 'out.json')],
                         check=False, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    ref = json.loads((tmp_path / 'out.json').read_text())
    ta = np.asarray(ref['t'])

    # the same machines in the same order, angles relative to the reference (the swing bus 1)
    buses = [g.bus for g in case.generators]
    ref_bus = buses[case.reference]
    assert ref_bus == 1                                   # the RAW's swing bus
    others = [b for b in buses if b != ref_bus]
    dev = []
    for j, bus in enumerate(others):
        theirs = np.interp(t, ta, np.asarray(ref['delta'][str(bus)])
                           - np.asarray(ref['delta'][str(ref_bus)]))
        assert abs(ours[0, j] - theirs[0]) < np.radians(1e-3)       # the same power flow
        dev.append(np.degrees(np.abs(ours[:, j] - theirs)).max())
    print('max |d delta| per machine (deg):', dict(zip(others, np.round(dev, 4))),
          file=sys.stderr)
    # a swing worth comparing (a test that can fail): the area-2 machines swing > 30 deg
    assert np.degrees(np.ptp(ours[:, -1])) > 30.0
    assert max(dev) < 0.5, dev
