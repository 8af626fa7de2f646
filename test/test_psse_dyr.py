"""PSS/E DYR reader (tcsc_sim.psse.dyr): GENCLS/GENROU, multi-line records, errors with line
numbers, omissions, RAW + DYR consistency."""
from __future__ import annotations

import pytest

from tcsc_sim.psse import (PsseConsistencyError, PsseFormatError, PsseUnsupportedError, combine,
                           parse_case, parse_dyr, parse_raw)
from tcsc_sim.psse.model import Gencls, Genrou

from test_psse_raw import raw33

GENROU_1 = "1 'GENROU' 1 8.0 0.03 0.4 0.05 6.5 0.0 1.8 1.7 0.3 0.55 0.25 0.2 0.0392 0.2227 /"


def derr(text: str, **kw) -> PsseFormatError:
    with pytest.raises(PsseFormatError) as info:
        parse_dyr(text, 'case.dyr', **kw)
    assert info.value.file == 'case.dyr'
    return info.value


def test_gencls_and_genrou_spanning_lines():
    text = ("3 'GENCLS' '1' 3.0 2.0 / classical\n"
            "\n"
            "1 'GENROU' 1 8.0 0.03 0.4 0.05\n"
            "   6.5, 0.0, 1.8, 1.7 0.3 0.55\n"
            "   0.25 0.2 0.0392 0.2227 / comment\n")
    d = parse_dyr(text, 'x.dyr')
    g3, g1 = d.records
    assert isinstance(g3, Gencls) and (g3.bus, g3.id, g3.h, g3.d, g3.line) == (3, '1', 3.0, 2.0, 1)
    assert isinstance(g1, Genrou) and g1.line == 3 and g1.id == '1'
    assert (g1.tdo_p, g1.tdo_pp, g1.tqo_p, g1.tqo_pp, g1.h, g1.d, g1.xd, g1.xq, g1.xd_p, g1.xq_p,
            g1.xd_pp, g1.xl, g1.s10, g1.s12) == (8.0, 0.03, 0.4, 0.05, 6.5, 0.0, 1.8, 1.7, 0.3,
                                                 0.55, 0.25, 0.2, 0.0392, 0.2227)


def test_unsupported_model_error_or_omission():
    text = GENROU_1 + "\n1 'IEEET1' 1 0 400 0.04 7.3 -7.3 1 0.8 0 0.03 1 0 0 0 0 /\n"
    with pytest.raises(PsseUnsupportedError) as info:
        parse_dyr(text, 'case.dyr')
    e = info.value
    assert (e.file, e.line, e.kind) == ('case.dyr', 2, 'IEEET1') and 'IEEET1' in str(e)
    d = parse_dyr(text, 'case.dyr', allow_omissions=True)
    assert len(d.records) == 1 and [(o.kind, o.line) for o in d.omissions] == [('IEEET1', 2)]


def test_not_dyr_syntax():
    e = derr(GENROU_1 + "\n@! extension line of another tool\n3 'GENCLS' 1 3 0 /\n")
    assert e.line == 2 and e.field == 'record' and 'PSS/E DYR syntax' in e.message
    e = derr("3 GENCLS 1 3 0 /\n")
    assert e.line == 1 and 'quoted model name' in e.message
    e = derr("3 'GENCLS' 1 3.0 0.0\n")                     # no terminating slash
    assert e.line == 1 and "ends with '/'" in e.message
    e = derr("/ a lone comment line\n")
    assert e.line == 1


def test_parameter_errors():
    e = derr("3 'GENCLS' 1 3.0 /\n")
    assert e.field == 'D' and 'truncated' in e.message
    e = derr("3 'GENCLS' 1 3.0 0 7 /\n")
    assert 'takes 2 parameters' in e.message
    e = derr("3 'GENCLS' 1 abc 0 /\n")
    assert e.field == 'H' and 'not a number' in e.message
    e = derr("\n\n3 'GENROU' 1 8.0 0.03 0.4 0.05 6.5 0.0 1.8 1.7 -0.3 0.55 0.25 0.2 0 0 /\n")
    assert e.field == "X'd" and e.line == 3
    e = derr("3 'GENCLS' 1 3 0 /\n3 'GENROU' '1 ' 8.0 0.03 0.4 0.05 6.5 0.0 1.8 1.7 0.3 0.55 "
             "0.25 0.2 0 0 /\n")
    assert e.field == 'ID' and e.line == 2 and 'second machine model' in e.message


DYR_OK = "1 'GENCLS' 1 5.0 1.0 /\n3 'GENCLS' 1 3.0 0.0 /\n"


def test_combine_ok_and_order():
    c = parse_case(raw33(), "3 'GENCLS' 1 3.0 0.0 /\n1 'GENCLS' '1' 5.0 1.0 /\n")
    assert [(r.bus, r.h) for r in c.dynamics] == [(1, 5.0), (3, 3.0)]   # RAW generator order
    assert c.machine_record(3, '1').h == 3.0


def test_generator_without_dyr_record():
    raw = parse_raw(raw33(), 'case.raw')
    with pytest.raises(PsseConsistencyError) as info:
        combine(raw, parse_dyr("1 'GENCLS' 1 5.0 1.0 /\n", 'case.dyr'))
    e = info.value
    assert e.file == 'case.raw' and e.line == raw.generators[1].line and e.field == 'ID'
    assert 'bus 3' in e.message and 'no machine model' in e.message
    # an out-of-service generator needs none
    off = raw33(gens=["1,'1',100.0,20.0,999.0,-999.0,1.02,0,200.0,0.0,0.3",
                      "3,'1',60.0,5.0,99.0,-99.0,1.01,0,100.0,0.0,0.25,0,0,1,0"])
    assert len(parse_case(off, "1 'GENCLS' 1 5.0 1.0 /\n").dynamics) == 1


def test_dyr_record_for_missing_generator():
    with pytest.raises(PsseConsistencyError) as info:
        parse_case(raw33(), DYR_OK + "2 'GENCLS' 1 3.0 0.0 /\n", dyr_file='case.dyr')
    e = info.value
    assert (e.file, e.line, e.field) == ('case.dyr', 3, 'ID') and 'no generator at bus 2' in str(e)
    with pytest.raises(PsseConsistencyError) as info:
        parse_case(raw33(), DYR_OK + "3 'GENCLS' 2 3.0 0.0 /\n", dyr_file='case.dyr')
    assert "IDs ['1']" in str(info.value)


def test_omitted_model_satisfies_its_generator():
    dyr = "1 'GENCLS' 1 5.0 1.0 /\n3 'GENSAL' 1 5 0.05 0.1 3 0 1 0.6 0.3 0.25 0.15 0.1 0.3 /\n"
    c = parse_case(raw33(), dyr, allow_omissions=True)
    assert [o.kind for o in c.omissions] == ['GENSAL'] and len(c.dynamics) == 1
