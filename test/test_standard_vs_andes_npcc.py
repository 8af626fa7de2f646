"""The standard-model plant against ANDES 2.0.0 on ANDES's NPCC 140-bus, 48-machine files.

``andes/cases/npcc/npcc.raw`` (PSS/E v32, CURENT's NPCC testbed) + ``npcc_full.dyr`` (GENCLS,
GENROU, IEEEX1, TGOV1): a grid the project did not write, bigger than Kundur. Two bridges are
needed before our plant reads it (docs/standard-models.md, "Against ANDES"); both simulators run
the same bridged pair of files (:func:`bridge`):

* buses 23 and 54 carry two in-service generators each; valid PSS/E, but the case schema holds
  one machine per bus (``convert.case_data`` refuses it, naming the RAW line). The second
  generator of each moves to a new bus (``SPLITS``) joined to its bus by a branch of X =
  ``TIE_X`` p.u.;
* ZSORCE ZX != X''d on the GENROU machines (our plant refuses it): ZX := X''d (ANDES's GENROU
  reads no ZX, so nothing changes for ANDES).

(TGOV1 on two GENCLS machines, refused by our plant before, now runs on both sides.)

Otherwise the bridges are the Kundur test's: PSS/E's swing equation in ANDES (``psse_swing``),
constant-impedance loads in ANDES, its fault reactance 1e-4 p.u. (ours bolted).

Measured (2026-12-17): power flow against ANDES on the unmodified files 1.7e-7 p.u., 2.5e-5 deg;
rotor angles (fault at bus 1 for 5 cycles, 1-2 opened, 3 s) max |d delta| 0.245 deg (GENROU,
machine 23:2) and 0.108 deg (GENCLS); the same over 10 s; 0.255 / 0.114 deg at ANDES's 1 ms step;
0.058 / 0.023 deg against ANDES extrapolated to a bolted fault (xf 1e-4 and 2e-4).
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from test_standard_vs_andes import (_andes, _andes_result, _andes_spec, _deviations, _our_run,
                                    _start_andes, dyr_records, parse_record)
from tcsc_sim.case import load_case
from tcsc_sim.grid.network import operating_conditions
from tcsc_sim.psse import parse_case
from tcsc_sim.psse.convert import case_data

TIE_X = 1e-3                       # p.u. on 100 MVA: 0.1 % of the base impedance
# (bus, generator ID, new bus): the second generators of buses 23 and 54, to the first bus
# numbers npcc.raw does not use (1..140)
SPLITS = ((23, '2', 141), (54, '2', 142))


def _gen_key(fields: list[str]) -> tuple[int, str]:
    return int(fields[0]), fields[1].strip().strip("'\"").strip()


def split_raw(text: str, splits=SPLITS, x: float = TIE_X) -> str:
    """The RAW text with each generator ``(bus, id)`` of ``splits`` on its own ``new_bus`` (a
    copy of ``bus``'s record: base kV, area, VM, VA; type 2), joined to ``bus`` by a branch of
    reactance ``x`` (CKT '1', R = B = 0)."""
    want = {(b, g): nb for b, g, nb in splits}
    lines = text.splitlines()
    out, section, bus_lines, moved = [], 0, {}, set()
    for k, line in enumerate(lines):
        if k >= 3 and re.match(r'\s*0\s*(/|$)', line):
            if section == 0:                               # end of bus data
                for b, g, nb in splits:
                    if b not in bus_lines:
                        raise ValueError(f'no bus {b} in the RAW text')
                    fields = bus_lines[b].split(',')
                    fields[0], fields[1], fields[3] = f'{nb:6d}', f"'SPLIT {b}:{g}'", '2'
                    out.append(','.join(fields))
            if section == 4:                               # end of branch data
                missing = set(want) - moved
                if missing:
                    raise ValueError(f'no generator(s) {sorted(missing)} in the RAW text')
                for b, _, nb in splits:
                    out.append(f"{b:6d},{nb:7d},'1 ', 0.00000E+0, {x:.5E},   0.00000,    0.00,"
                               f"    0.00,    0.00,  0.00000,  0.00000,  0.00000,  0.00000,1,2,"
                               f"   0.00,   1,1.0000")
            section += 1
            out.append(line)
            continue
        fields = line.split(',')
        if k >= 3 and section == 0:
            bus_lines[int(fields[0])] = line
        if k >= 3 and section == 3 and _gen_key(fields) in want:
            moved.add(_gen_key(fields))
            fields[0] = f'{want[_gen_key(fields)]:6d}'
            line = ','.join(fields)
        out.append(line)
    return '\n'.join(out) + '\n'


def split_dyr(text: str, splits=SPLITS) -> str:
    """The DYR text with the records of each machine ``(bus, id)`` of ``splits`` at ``new_bus``."""
    for b, g, nb in splits:
        pat = re.compile(rf"^(\s*){b}(\s+'[^']*'\s+'?{re.escape(g)}'?\s)", flags=re.M)
        text, n = pat.subn(lambda m, nb=nb: f'{m.group(1)}{nb}{m.group(2)}', text)
        if n == 0:
            raise ValueError(f'no DYR record of machine {b}:{g}')
    return text


def zsorce_as_xdpp(raw: str, dyr: str) -> str:
    """The RAW text with ZX (ZSORCE reactance) of every GENROU machine set to its DYR X''d.

    PSS/E's Norton source of a GENROU is ZR + j X''d; npcc.raw's ZX differ from X''d (e.g.
    bus 21: 0.2175 against 0.2327), which our plant refuses. ANDES's GENROU takes X''d from the
    DYR and reads no ZX (its ``psse-dyr.yaml``), so setting ZX = X''d changes nothing for ANDES
    and gives both simulators the same machine."""
    xdpp = {}
    for rec in dyr_records(dyr):
        bus, model, gid, cons = parse_record(rec)
        if model == 'GENROU':
            xdpp[(bus, gid.strip("'").strip())] = cons[10]
    lines = raw.splitlines()
    out, section, done = [], 0, set()
    for k, line in enumerate(lines):
        if k >= 3 and re.match(r'\s*0\s*(/|$)', line):
            section += 1
        elif k >= 3 and section == 3:
            fields = line.split(',')
            key = _gen_key(fields)
            if key in xdpp:
                fields[10] = f' {xdpp[key]}'
                line = ','.join(fields)
                done.add(key)
        out.append(line)
    if set(xdpp) - done:
        raise ValueError(f'GENROU records without a RAW generator: {sorted(set(xdpp) - done)}')
    return '\n'.join(out) + '\n'


def bridge(raw: str, dyr: str) -> tuple[str, str]:
    """npcc.raw + npcc_full.dyr as both simulators run them (the two bridges above)."""
    dyr = split_dyr(dyr)
    return zsorce_as_xdpp(split_raw(raw), dyr), dyr


# --- the bridges on a small text (fast) -----------------------------------------------------

RAW = """0,   100.00,  32, 0, 1, 60.00     / v32
TITLE 1
TITLE 2
     1,'B1          ', 345.0000,3,   1,   1,   1,1.00000,   0.0000
     2,'B2          ',  20.0000,2,   1,   1,   1,1.02000,   5.0000
 0 /End of Bus data, Begin Load data
     1,'1 ',1,   1,   1,   100.000,    20.000,     0.000,     0.000,     0.000,     0.000,   1,1
 0 /End of Load data, Begin Fixed shunt data
 0 /End of Fixed shunt data, Begin Generator data
     1,'1 ',   0.000,   0.000,   999.000,  -999.000,1.00000,     0,   100.000, 0.00000E+0, 2.00000E-1, 0.00000E+0, 0.00000E+0,1.00000,1,  100.0,  9999.000, -9999.000,   1,1.0000
     2,'1 ',   50.000,   0.000,   999.000,  -999.000,1.02000,     0,   100.000, 0.00000E+0, 2.50000E-1, 0.00000E+0, 0.00000E+0,1.00000,1,  100.0,  9999.000, -9999.000,   1,1.0000
     2,'2 ',   40.000,   0.000,   999.000,  -999.000,1.02000,     0,   100.000, 0.00000E+0, 1.50000E-1, 0.00000E+0, 0.00000E+0,1.00000,1,  100.0,  9999.000, -9999.000,   1,1.0000
 0 /End of Generator data, Begin Branch data
     1,      2,'1 ', 1.00000E-3, 1.00000E-1,   0.00000,    0.00,    0.00,    0.00,  0.00000,  0.00000,  0.00000,  0.00000,1,2,   0.00,   1,1.0000
 0 /End of Branch data, Begin Transformer data
 0 /End of Transformer data
Q
"""
DYR = """1 'GENCLS' 1 5.0 0.0 /
1 'TGOV1' 1 0.05 0.5 1.2 0.3 1.0 5.0 0.0 /
2 'GENROU' 1 6.0 0.05 0.4 0.05 4.0 0.0 1.8 1.7 0.3 0.55 0.25 0.2 0.0 0.0 /
2 'GENROU' 2 6.0 0.05 0.4 0.05
  4.0 0.0 1.8 1.7 0.3 0.55 0.16 0.1 0.0 0.0 /
2 'TGOV1' 2 0.05 0.5 1.2 0.3 1.0 5.0 0.0 /
"""


def test_bridges_give_one_machine_per_bus_and_zx_xdpp():
    with pytest.raises(ValueError, match='a.raw:12: field I: a second in-service generator at '
                                         'bus 2'):
        case_data(parse_case(RAW, DYR, raw_file='a.raw'))
    splits = ((2, '2', 3),)
    dyr = split_dyr(DYR, splits)
    case = parse_case(zsorce_as_xdpp(split_raw(RAW, splits), dyr), dyr)
    gens = [(g.i, g.id.strip(), g.zx, g.pg) for g in case.generators]
    assert gens == [(1, '1', 0.2, 0.0), (2, '1', 0.25, 50.0), (3, '2', 0.16, 40.0)]
    assert [(b.i, b.ide, b.baskv, b.vm, b.va) for b in case.buses][-1] == (3, 2, 20.0, 1.02, 5.0)
    ties = [(br.i, br.j, br.r, br.x, br.b) for br in case.branches]
    assert ties == [(1, 2, 1e-3, 0.1, 0.0), (2, 3, 0.0, TIE_X, 0.0)]
    assert [(r.bus, r.model) for r in case.controls] == [(1, 'TGOV1'), (3, 'TGOV1')]
    case_data(case)                                                       # one machine per bus
    with pytest.raises(ValueError, match=r"no generator\(s\) \[\(2, '3'\)\]"):
        split_raw(RAW, splits=((2, '3', 3),))
    with pytest.raises(ValueError, match='no DYR record of machine 2:3'):
        split_dyr(DYR, splits=((2, '3', 3),))


# --- against ANDES on its files (slow) ------------------------------------------------------

CASES = {'raw': 'npcc/npcc.raw', 'dyr': 'npcc/npcc_full.dyr'}
# a bolted fault at bus 1 (Millstone Pt 345 kV, machine 21's high side) at 1 s for 5 cycles,
# cleared by opening 1-2 (the network stays connected: 1-4 and the 345 kV ring remain)
FAULT = (1, 1.0, 5 / 60, (1, 2, '1'))
T_END = 3.0           # ANDES on 140 buses: ~12 s of CPU per simulated second at its 2 ms step


@pytest.fixture(scope='module')
def npcc_files(tmp_path_factory):
    """(ANDES's interpreter, its original npcc.raw, the bridged RAW and DYR paths)."""
    py, files = _andes(CASES)
    folder = tmp_path_factory.mktemp('npcc')
    raw, dyr = bridge(Path(files['raw']).read_text(encoding='utf-8'),
                      Path(files['dyr']).read_text(encoding='utf-8'))
    (folder / 'npcc_bridged.raw').write_text(raw)
    (folder / 'npcc_bridged.dyr').write_text(dyr)
    return py, files, folder / 'npcc_bridged.raw', folder / 'npcc_bridged.dyr'


@pytest.mark.slow
def test_npcc_power_flow_equals_andes(npcc_files, tmp_path):
    """Our Newton-Raphson on the bridged files against ANDES's on the unmodified npcc.raw +
    npcc_full.dyr (the bridges must not move the power flow): 1e-4 p.u., 0.01 deg."""
    py, files, raw, dyr = npcc_files
    proc = _start_andes(py, {'raw': files['raw'], 'dyr': files['dyr'], 'powerflow_only': True,
                             't_end': 0, 'h': 0}, tmp_path / 'andes')
    (tmp_path / 'npcc.yaml').write_text(yaml.safe_dump(
        {'psse': {'raw': str(raw), 'dyr': str(dyr)}, 'dynamics': 'full', 'name': 'npcc'}))
    case = load_case(str(tmp_path / 'npcc.yaml'))
    op = operating_conditions(case)
    ref = _andes_result(proc, tmp_path / 'andes')['pflow']
    assert len(ref) == 140
    dv, da = [], []
    for k, bus in enumerate(b.number for b in case.buses):
        if str(bus) in ref:
            v, a = ref[str(bus)]
            dv.append(abs(abs(op.V[k]) - v))
            da.append(abs(np.degrees(np.angle(op.V[k]) - a)))
    print(f'npcc power flow: max |dV| {max(dv):.2e} p.u., max |d angle| {max(da):.2e} deg',
          file=sys.stderr)
    assert len(dv) == 140
    assert max(dv) < 1e-4 and max(da) < 1e-2, (max(dv), max(da))


@pytest.mark.slow
def test_npcc_rotor_angles_agree_with_andes(npcc_files, tmp_path):
    py, files, raw, dyr = npcc_files
    proc = _start_andes(py, _andes_spec(str(raw), dyr, fault=FAULT, t_end=T_END), tmp_path / 'a')
    case, t, ours, _ = _our_run(str(raw), dyr, tmp_path, 'npcc', substeps=4, fault=FAULT,
                                t_end=T_END)
    ref = _andes_result(proc, tmp_path / 'a')
    assert ref['devices'] == {'GENCLS': 21, 'GENROU': 27, 'IEEEX1': 24, 'TGOV1': 29}
    swing = case.generators[case.reference].bus
    assert swing == 78
    dev = _deviations(case, t, ours, ref, swing_bus=swing)
    kind = {g.i: type(case.psse.machine_record(g.i, g.id)).__name__ for g in _machines(case)}
    worst = {}
    for bus, d in dev.items():
        if d > worst.get(kind[bus], (0.0, None))[0]:
            worst[kind[bus]] = (round(d, 4), bus)
    print('npcc: max |d delta| (deg, bus) per machine model:', worst, file=sys.stderr)
    # a swing worth comparing: machine 21 (at the faulted bus) swings > 30 deg
    j = [g.bus for g in case.generators if g.bus != swing].index(21)
    assert np.degrees(np.ptp(ours[:, j])) > 30.0
    assert max(dev.values()) < 0.5, worst


def _machines(case):
    """The in-service RAW generators (bus, id) in machine order."""
    return [g for g in case.psse.generators if g.stat == 1]
