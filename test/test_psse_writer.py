"""PSS/E v33 RAW / DYR writer (tcsc_sim.psse.writer): read(write(case)) == case for every field,
plain PSS/E syntax of the output."""
from __future__ import annotations

import dataclasses
import math
import random

import pytest

from tcsc_sim.psse import (PsseError, builtin_path, dyr_text, parse_case, parse_dyr, parse_raw,
                           raw_text, read_case, write_dyr, write_raw)
from tcsc_sim.psse.convert import classical_case
from tcsc_sim.psse.errors import tokenize
from tcsc_sim.psse.model import Gencls, PsseCase

from test_psse_raw import raw33


def assert_same(a, b, path='case'):
    """Field-by-field comparison (floats to 1e-12) that names the first differing field."""
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            if f.compare:
                assert_same(getattr(a, f.name), getattr(b, f.name), f'{path}.{f.name}')
    elif isinstance(a, tuple):
        assert len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f'{path}[{k}]')
    elif isinstance(a, float):
        assert isinstance(b, float) and abs(a - b) <= 1e-12 * max(1.0, abs(a)), path
    else:
        assert a == b, path


def roundtrip(case: PsseCase) -> PsseCase:
    back = parse_case(raw_text(case), dyr_text(case) if case.dynamics else None)
    assert_same(case, back)
    assert back == case
    return back


def test_sample_roundtrip():
    case = parse_case(raw33(), "1 'GENCLS' 1 5.0 1.0 /\n3 'GENROU' 1 8.0 0.03 0.4 0.05 6.5 0.0 "
                               "1.8 1.7 0.3 0.55 0.25 0.2 0.0392 0.2227 /\n")
    roundtrip(case)


def test_v32_case_written_as_v33():
    text = raw33(rev=32, xfmrs=["3,2,0,'1',1,1,1,0,0,2,'T32',1,1,1.0", "0.0,0.1",
                                "1.0,0,0,100,100,100", "1.0"])
    case = parse_raw(text, 'v32.raw')
    back = parse_raw(raw_text(case), 'w.raw')
    assert back.case_id.rev == 33
    assert back == dataclasses.replace(case, case_id=dataclasses.replace(case.case_id, rev=33))


@pytest.mark.parametrize('name', ['kundur_two_area', 'ieee39'])
def test_bundled_roundtrip(name, tmp_path):
    case = read_case(builtin_path(name, 'raw'), builtin_path(name, 'dyr'))
    write_raw(case, tmp_path / 'x.raw')
    write_dyr(case, tmp_path / 'x.dyr')
    back = read_case(tmp_path / 'x.raw', tmp_path / 'x.dyr')
    assert_same(case, back)
    assert back == case
    # the classical (GENCLS-only) version round-trips too
    cls = classical_case(case)
    assert all(isinstance(d, Gencls) for d in cls.dynamics)
    roundtrip(cls)


def test_random_values_roundtrip_exactly():
    rng = random.Random(7)
    case = parse_case(raw33(), "1 'GENCLS' 1 5.0 1.0 /\n3 'GENCLS' 1 3.0 0.0 /\n")

    def scramble(rec):
        kw = {}
        for f in dataclasses.fields(rec):
            v = getattr(rec, f.name)
            if f.compare and isinstance(v, float):
                kw[f.name] = rng.choice([1 / 3, 1e-17, -123456.789012345678, math.pi * 1e8,
                                         rng.uniform(-1e3, 1e3), 5e-324])
        return dataclasses.replace(rec, **kw)

    case = dataclasses.replace(
        case, buses=tuple(map(scramble, case.buses)), loads=tuple(map(scramble, case.loads)),
        generators=tuple(dataclasses.replace(scramble(g), mbase=abs(g.mbase) + 1e-9)
                         for g in case.generators),
        branches=tuple(map(scramble, case.branches)),
        transformers=tuple(dataclasses.replace(scramble(t), sbase12=123.456)
                           for t in case.transformers),
        dynamics=tuple(dataclasses.replace(d, h=rng.uniform(0.1, 10), d=rng.uniform(-1, 1))
                       for d in case.dynamics))
    roundtrip(case)


def test_output_is_plain_psse_v33():
    case = read_case(builtin_path('kundur_two_area', 'raw'), builtin_path('kundur_two_area', 'dyr'))
    lines = raw_text(case).splitlines()
    assert lines[0].startswith('0, 100.0, 33, 0, 0, 60.0')
    assert lines[-1] == 'Q'
    terms = [ln for ln in lines if ln.startswith('0 /')]
    assert len(terms) == 19                       # every v33 data category is terminated
    assert terms[0] == '0 / END OF BUS DATA, BEGIN LOAD DATA'
    assert terms[-1] == '0 / END OF INDUCTION MACHINE DATA'
    bus_lines = lines[3:3 + len(case.buses)]
    for ln in bus_lines:                          # I, 'NAME', BASKV, IDE, ..., EVLO: 13 items
        toks, _ = tokenize(ln, 'w', 1)
        assert len(toks) == 13 and toks[1].quoted and all(t is not None for t in toks)
    for ln in dyr_text(case).splitlines():
        toks, slash = tokenize(ln, 'w', 1)
        assert slash and toks[1].quoted and toks[1].text == 'GENROU' and len(toks) == 17


def test_writer_refuses_what_psse_cannot_hold():
    case = parse_raw(raw33(), 'x')
    bad = dataclasses.replace(case, buses=(dataclasses.replace(case.buses[0], name="O'NEIL"),)
                              + case.buses[1:])
    with pytest.raises(PsseError, match='quote'):
        raw_text(bad)
    bad = dataclasses.replace(case, buses=(dataclasses.replace(case.buses[0], name='X' * 13),)
                              + case.buses[1:])
    with pytest.raises(PsseError, match='12 characters'):
        raw_text(bad)


def test_dyr_text_parses_alone():
    d = parse_dyr(dyr_text(read_case(builtin_path('ieee39', 'raw'),
                                     builtin_path('ieee39', 'dyr'))), 'w.dyr')
    assert len(d.records) == 10


def test_control_records_round_trip():
    """Exciter, governor and stabilizer records (issue 22) are written back and re-read equal."""
    from tcsc_sim.psse import builtin_path, parse_case
    from tcsc_sim.psse.writer import dyr_text

    raw = open(builtin_path('kundur_two_area', 'raw'), encoding='utf-8').read()
    dyr = open(builtin_path('kundur_two_area', 'dyr'), encoding='utf-8').read()
    dyr += ("1 'SEXS' 1 0.1 10 100 0.05 0 5 /\n2 'TGOV1' 1 0.05 0.5 1 0 2.1 7 0 /\n"
            "3 'IEEEX1' 1 0.02 400 0.02 0 0 7.3 -7.3 1 0.8 0.03 1 0 2.47 0.035 4.5 0.47 /\n"
            "1 'IEEEST' 1 1 0 0 0 0 0 0 0 0.15 0.05 0.15 0.05 1 1 5 0.1 -0.1 0 0 /\n")
    case = parse_case(raw, dyr)
    assert [(c.bus, c.model, c.kind) for c in case.controls] == [
        (1, 'SEXS', 'exciter'), (1, 'IEEEST', 'stabilizer'), (2, 'TGOV1', 'governor'),
        (3, 'IEEEX1', 'exciter')]
    assert case.controls_of(1, '1')['stabilizer'].icons == (1, 0)
    again = parse_case(raw, dyr_text(case))
    assert again == case and again.controls == case.controls
