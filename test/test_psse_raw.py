"""PSS/E RAW reader (tcsc_sim.psse.raw): v32/v33 samples, syntax, defaults, every malformed-input
kind with its specific error (file, line, field), omissions, bundled files."""
from __future__ import annotations

import pytest

from tcsc_sim.psse import (PsseFormatError, PsseUnsupportedError, builtin_path, parse_raw,
                           read_case, read_raw)
from tcsc_sim.psse.raw import sections_for

TERMS33 = [f'0 / END OF {a} DATA' for a in (
    'AREA', 'TWO-TERMINAL DC', 'VSC DC', 'IMPEDANCE CORRECTION', 'MULTI-TERMINAL DC',
    'MULTI-SECTION LINE', 'ZONE', 'INTER-AREA', 'OWNER', 'FACTS', 'SWITCHED SHUNT', 'GNE',
    'INDUCTION MACHINE')]


def raw33(buses=None, loads=None, shunts=None, gens=None, branches=None, xfmrs=None,
          tail=None, rev=33) -> str:
    """A small valid v33 (or v32) RAW text; sections can be replaced."""
    if buses is None:
        if rev >= 33:
            buses = ["1,'ONE',230.0,3,1,1,1,1.02,0.0,1.1,0.9,1.1,0.9",
                     "2,'TWO',230.0,1,1,1,1,1.0,-5.0,1.1,0.9,1.1,0.9",
                     "3,'THREE',20.0,2,2,1,1,1.01,3.0,1.1,0.9,1.1,0.9"]
        else:
            buses = ["1,'ONE',230.0,3,1,1,1,1.02,0.0",
                     "2,'TWO',230.0,1,1,1,1,1.0,-5.0",
                     "3,'THREE',20.0,2,2,1,1,1.01,3.0"]
    loads = loads if loads is not None else ["2,'1',1,1,1,150.0,50.0,0,0,0,0,1,1"]
    shunts = shunts if shunts is not None else ["2,'1',1,0.0,30.0"]
    gens = gens if gens is not None else [
        "1,'1',100.0,20.0,999.0,-999.0,1.02,0,200.0,0.0,0.3",
        "3,'1',60.0,5.0,99.0,-99.0,1.01,0,100.0,0.0,0.25,0,0,1,1,100,200,0,1,1.0"]
    branches = branches if branches is not None else [
        "1,2,'1',0.01,0.1,0.02,100,100,100",
        "1,2,'2',0.01,0.1,0.02,100,100,100"]
    xfmrs = xfmrs if xfmrs is not None else [
        "3,2,0,'1',1,2,1,0.0,0.0,2,'T32',1,1,1.0",
        "0.002,0.15,200.0",
        "1.05,20.0,5.0,100,100,100,0,0,1.1,0.9,1.1,0.9,33,0,0,0,0",
        "1.0,230.0"]
    if rev < 33:
        xfmrs = [x for x in xfmrs]
    lines = [f'0, 100.0, {rev}, 0, 0, 60.0 / test case', 'TITLE ONE', 'TITLE TWO']
    lines += buses + ['0 / END OF BUS DATA, BEGIN LOAD DATA'] + loads + ['0 / END OF LOAD']
    lines += shunts + ['0 / END OF FIXED SHUNT'] + gens + ['0 / END OF GENERATOR']
    lines += branches + ['0 / END OF BRANCH'] + xfmrs + ['0 / END OF TRANSFORMER']
    terms = TERMS33 if rev >= 33 else TERMS33[:-1]
    lines += tail if tail is not None else terms + ['Q']
    return '\n'.join(lines) + '\n'


def err(text: str, **kw) -> PsseFormatError:
    with pytest.raises(PsseFormatError) as info:
        parse_raw(text, 'case.raw', **kw)
    e = info.value
    assert e.file == 'case.raw' and str(e).startswith(f'case.raw:{e.line}: field {e.field}: ')
    return e


def line_of(text: str, needle: str) -> int:
    for n, ln in enumerate(text.splitlines(), start=1):
        if ln.startswith(needle):
            return n
    raise AssertionError(needle)


# ----------------------------------------------------------------------------------------------

def test_v33_sample_reads_every_field():
    c = parse_raw(raw33(), 'case.raw')
    cid = c.case_id
    assert (cid.ic, cid.sbase, cid.rev, cid.basfrq) == (0, 100.0, 33, 60.0)
    assert (cid.title1, cid.title2) == ('TITLE ONE', 'TITLE TWO')
    assert [b.i for b in c.buses] == [1, 2, 3] and c.buses[2].name == 'THREE'
    assert c.buses[0].ide == 3 and c.buses[0].line == 4 and c.buses[0].file == 'case.raw'
    assert c.loads[0].pl == 150.0 and c.loads[0].ql == 50.0 and c.loads[0].intrpt == 0
    assert c.shunts[0].bl == 30.0
    g1, g3 = c.generators
    assert (g1.pg, g1.qt, g1.qb, g1.vs, g1.mbase, g1.zx) == (100.0, 999.0, -999.0, 1.02, 200.0, 0.3)
    # defaults of the omitted trailing generator fields (PSS/E defaults)
    assert (g1.rt, g1.xt, g1.gtap, g1.stat, g1.rmpct, g1.pt, g1.pb) == (0, 0, 1.0, 1, 100.0,
                                                                        9999.0, -9999.0)
    assert g1.owners == ((1, 1.0),) and (g1.wmod, g1.wpf) == (0, 1.0)
    assert g3.pt == 200.0 and g3.pb == 0.0
    # parallel circuits stay separate
    assert [(b.i, b.j, b.ckt) for b in c.branches] == [(1, 2, '1'), (1, 2, '2')]
    assert c.branches[0].st == 1 and c.branches[0].met == 1
    t = c.transformers[0]
    assert (t.i, t.j, t.cw, t.cz, t.cm, t.name, t.r12, t.x12, t.sbase12) == (
        3, 2, 1, 2, 1, 'T32', 0.002, 0.15, 200.0)
    assert (t.windv1, t.nomv1, t.ang1, t.windv2, t.nomv2) == (1.05, 20.0, 5.0, 1.0, 230.0)
    assert t.line == line_of(raw33(), "3,2,0,'1'")
    assert c.omissions == () and c.notes == ()


def test_v32_sample():
    text = raw33(rev=32, xfmrs=["3,2,0,'1',1,1,1,0,0,2,'T32',1,1,1.0", "0.0,0.1",
                                "1.0,0,0,100,100,100", "1.0"])
    c = parse_raw(text, 'v32.raw')
    assert c.case_id.rev == 32 and len(c.buses) == 3
    assert c.buses[0].nvhi == 1.1 and c.buses[0].evlo == 0.9       # v33 fields take defaults
    t = c.transformers[0]
    assert t.sbase12 == 100.0 and t.vecgrp == '' and t.cod1 == 0 and t.rma1 == 1.1
    # a v33-only field in a v32 file is refused (13 bus items: v32 has 9)
    e = err(raw33(rev=32, buses=["1,'ONE',230.0,3,1,1,1,1.0,0.0,1.1,0.9,1.1,0.9"],
                  loads=[], shunts=[], gens=["1,'1'"], branches=[], xfmrs=[]))
    assert e.line == 4 and e.field == 'item 10' and 'at most 9' in e.message and 'v32' in e.message


def test_syntax_quotes_blanks_empty_items_and_comments():
    text = raw33(buses=["1 'A B, /C' 230.0 3 / blanks as separators, a comment",
                        "2,\"TWO\",230.0,,,,,0.99",         # empty items: defaults
                        "",                                  # blank line skipped
                        "3,'THREE',20.0,2"],
                 loads=["2, '1', 1, 1, 1, 1.5D2, 50.0"],   # Fortran D exponent
                 xfmrs=[], shunts=[])
    c = parse_raw(text, 'x.raw')
    assert c.buses[0].name == 'A B, /C' and c.buses[0].ide == 3
    assert c.buses[1].name == 'TWO' and c.buses[1].ide == 1 and c.buses[1].vm == 0.99
    assert c.loads[0].pl == 150.0
    assert c.loads[0].area == 1 and c.loads[0].owner == 1


def test_defaults_from_context():
    text = raw33(gens=["1", "3,'2'"], xfmrs=["3,2,0,'1',2", "0.0,0.1", "21.0", ","])
    c = parse_raw(text, 'x.raw')
    g = c.generators[0]
    assert g.id == '1' and g.mbase == 100.0 and g.zx == 1.0 and g.vs == 1.0
    t = c.transformers[0]
    assert t.cw == 2 and t.windv1 == 21.0 and t.windv2 == 230.0    # CW = 2: default = BASKV


def test_load_constant_current_admittance_reported():
    c = parse_raw(raw33(loads=["2,'1',1,1,1,150.0,50.0,10.0,0,0,-5.0"]), 'x.raw')
    assert c.loads[0].ip == 10.0 and c.loads[0].yq == -5.0
    assert len(c.notes) == 1 and 'constant-current' in c.notes[0] and 'x.raw:' in c.notes[0]


def test_q_may_end_the_file_early():
    text = raw33(tail=['Q'])
    assert len(parse_raw(text, 'x.raw').transformers) == 1
    lines = raw33().splitlines()
    k = lines.index('0 / END OF BUS DATA, BEGIN LOAD DATA')
    c = parse_raw('\n'.join(lines[:k] + ['Q', 'garbage after Q is ignored']), 'x.raw')
    assert len(c.buses) == 3 and c.loads == ()


# ---------------------------------------------------------------------------------- malformed

def test_truncated_record():
    text = raw33(branches=["1,2"])
    e = err(text)
    assert e.field == 'X' and e.line == line_of(text, '1,2') and 'truncated' in e.message


def test_truncated_transformer():
    text = raw33(xfmrs=["3,2,0,'1',1,1,1", "0.0,0.1", "1.0"])
    e = err(text)
    assert e.field == 'record' and 'truncated' in e.message
    assert e.line == line_of(text, '0 / END OF TRANSFORMER')


def test_non_numeric_field():
    text = raw33(gens=["1,'1',abc"])
    e = err(text)
    assert e.field == 'PG' and e.line == line_of(text, "1,'1',abc")
    assert "'abc' is not a number" in e.message and 'finite real number' in e.message
    e = err(raw33(buses=["1.5,'A'"]))
    assert e.field == 'I' and 'bus number' in e.message
    e = err(raw33(gens=["1,'1',nan"]))
    assert e.field == 'PG' and 'finite' in e.message


def test_value_not_allowed():
    e = err(raw33(buses=["1,'A',230.0,7"]))
    assert e.field == 'IDE' and 'one of 1, 2, 3, 4' in e.message
    e = err(raw33(xfmrs=["3,2,0,'1',1,4,1", "0.0,0.1", "1.0", "1.0"]))
    assert e.field == 'CZ' and 'one of 1, 2, 3' in e.message
    e = err(raw33(xfmrs=["3,2,0,'1',1,1,3", "0.0,0.1", "1.0", "1.0"]))
    assert e.field == 'CM'
    e = err(raw33(gens=["1,'1',0,0,0,0,1.0,0,-5.0"]))
    assert e.field == 'MBASE' and '> 0' in e.message


@pytest.mark.parametrize('section, record, field', [
    ('loads', "9,'1',1,1,1,10,1", 'I'),
    ('shunts', "9,'1',1,0,1", 'I'),
    ('gens', "9,'1',10", 'I'),
    ('gens', "1,'1',10,0,0,0,1.0,9", 'IREG'),
    ('branches', "1,9,'1',0,0.1", 'J'),
    ('xfmrs', None, 'J'),
])
def test_unknown_bus(section, record, field):
    kw = {section: [record] if record else ["3,9,0,'1'", "0,0.1", "1.0", "1.0"]}
    text = raw33(**kw)
    e = err(text)
    assert e.field == field and 'bus 9' in e.message and 'not in the BUS DATA' in e.message


def test_duplicate_bus():
    text = raw33(buses=["1,'A',230,3", "2,'B',230", "3,'C',20,2", "2,'D',230"])
    e = err(text)
    assert e.field == 'I' and e.line == line_of(text, "2,'D'") and 'defined twice' in e.message
    assert f'line {line_of(text, "2,")}' in e.message


def test_duplicate_generator():
    text = raw33(gens=["1,'1',10", "3,'1',10", "1,'1 ',20"])   # same bus and (normalized) ID
    e = err(text)
    assert e.field == 'ID' and 'duplicate generator' in e.message
    assert e.line == line_of(text, "1,'1 ',20")
    assert parse_raw(raw33(gens=["1,'1',10", "1,'2',10"]), 'x').generators[1].id == '2'


def test_duplicate_branch_circuit_and_others():
    e = err(raw33(branches=["1,2,'1',0,0.1", "2,1,'1',0,0.2"]))
    assert e.field == 'CKT' and 'duplicate branch' in e.message
    e = err(raw33(loads=["2,'1',1,1,1,1", "2,'1',1,1,1,2"]))
    assert e.field == 'ID' and 'duplicate load' in e.message
    e = err(raw33(branches=["1,1,'1',0,0.1"]))
    assert e.field == 'J' and 'itself' in e.message


def test_missing_section_terminator():
    lines = raw33().splitlines()
    lines.remove('0 / END OF BUS DATA, BEGIN LOAD DATA')
    e = err('\n'.join(lines))
    assert e.field == 'section terminator' and 'BUS DATA' in e.message
    assert e.line == 7                                     # the load record read as a bus
    e = err('\n'.join(raw33().splitlines()[:9]))          # file ends inside the load data
    assert e.field == 'section terminator' and 'ends inside' in e.message
    e = err(raw33(tail=TERMS33 + ['1, 2, 3']))
    assert e.field == 'record' and "'Q'" in e.message


def test_header_errors():
    e = err('0, 100.0, 30, 0, 0, 60.0\nA\nB\n')
    assert e.field == 'REV' and e.line == 1 and '32 or 33' in e.message
    e = err('0, 100.0\nA\nB\n')
    assert e.field == 'REV' and 'required' in e.message
    e = err('0, 100.0, 33\n')
    assert e.field == 'record' and 'three Case Identification' in e.message
    e = err("0, 100.0, 33, 0, 0, 60.0\nA\nB\n1,'unterminated")
    assert e.line == 4 and 'unterminated quoted string' in e.message
    e = err('1, 100.0, 33, 0, 0, 60.0\nA\nB\n')
    assert e.field == 'IC'


@pytest.mark.parametrize('kind, index', [(k, i) for i, (k, _, t) in enumerate(sections_for(33))
                                         if t == 'unsupported'])
def test_unsupported_sections_error_or_omission(kind, index):
    tail = list(TERMS33)
    tail.insert(index - 6, "1, 2, 3, 'SOMETHING'")   # a record in that section
    text = raw33(tail=tail + ['Q'])
    with pytest.raises(PsseUnsupportedError) as info:
        parse_raw(text, 'u.raw')
    e = info.value
    assert e.kind == kind and e.file == 'u.raw' and e.line == line_of(text, '1, 2, 3')
    assert kind in str(e) and 'allow_omissions' in str(e)
    c = parse_raw(text, 'u.raw', allow_omissions=True)
    assert [(o.kind, o.line, o.n_lines) for o in c.omissions] == [(kind, e.line, 1)]
    assert len(c.buses) == 3


def test_three_winding_transformer_error_or_omission():
    x3 = ["3,2,1,'1',1,1,1", "0,0.1,100,0,0.1,100,0,0.1,100", "1.0", "1.0", "1.0"]
    text = raw33(xfmrs=x3 + ["3,2,0,'2',1,1,1", "0,0.1", "1.0", "1.0"])
    with pytest.raises(PsseUnsupportedError) as info:
        parse_raw(text, 'u.raw')
    assert info.value.kind == 'three-winding transformer' and info.value.line == line_of(
        text, "3,2,1,'1'")
    c = parse_raw(text, 'u.raw', allow_omissions=True)
    assert [t.ckt for t in c.transformers] == ['2']
    assert c.omissions[0].kind == 'three-winding transformer' and c.omissions[0].n_lines == 5


def test_areas_zones_owners_are_ignored():
    tail = list(TERMS33)
    tail.insert(0, "1, 1, 0.0, 10.0, 'AREA ONE'")           # AREA DATA
    tail.insert(7, "1, 'ZONE ONE'")                          # ZONE DATA
    tail.insert(9, "1, 2, 'A', 10.0")                        # INTER-AREA TRANSFER DATA
    tail.insert(11, "1, 'OWNER ONE'")                        # OWNER DATA
    c = parse_raw(raw33(tail=tail + ['Q']), 'x.raw')
    assert len(c.buses) == 3 and c.omissions == ()


def test_errors_are_never_bare():
    base = raw33()
    for cut in range(1, len(base), 7):
        try:
            parse_raw(base[:cut], 'cut.raw')
        except PsseFormatError:
            pass


# ---------------------------------------------------------------------------------- bundled

def test_bundled_kundur_reads():
    c = read_case(builtin_path('kundur_two_area', 'raw'), builtin_path('kundur_two_area', 'dyr'))
    assert len(c.buses) == 11 and len(c.generators) == 4 and len(c.transformers) == 4
    assert [(b.i, b.j, b.ckt) for b in c.branches if (b.i, b.j) == (7, 8)] == [(7, 8, '1'),
                                                                              (7, 8, '2')]
    assert sum(b.len for b in c.branches) == 25 + 10 + 4 * 110 + 10 + 25
    assert [s.bl for s in c.shunts] == [200.0, 350.0]
    assert c.bus(3).ide == 3 and c.generators[2].pg == 719.0
    assert all(t.cz == 2 and t.sbase12 == 900.0 and t.x12 == 0.15 for t in c.transformers)
    assert [d.model for d in c.dynamics] == ['GENROU'] * 4


def test_bundled_ieee39_reads():
    c = read_raw(builtin_path('ieee39', 'raw'))
    assert len(c.buses) == 39 and len(c.generators) == 10
    assert len(c.branches) + len(c.transformers) == 46 and len(c.transformers) == 12
    assert sum(ld.pl for ld in c.loads) == pytest.approx(6254.23, abs=1e-6)
    assert c.bus(31).ide == 3
    assert {(t.i, t.j): t.windv1 for t in c.transformers}[(6, 31)] == 1.07

