"""Strict reader of PSS/E power-flow RAW files, versions 32 and 33.

Follows the PSS/E *Program Operation Manual* chapter "Power Flow Raw Data File Contents"
(v33: section 5.2.1, Figure 5-1 "Power Flow Raw Data Input Structure"): Case Identification Data
(three records), then the data categories in the order below, each ended by a record whose first
item is ``0`` (the ``0 / END OF BUS DATA, BEGIN LOAD DATA`` terminators), and a ``Q`` record that
ends the file (it may also come early: the remaining categories are then empty).

==========================================  ==================================================
Data category                                Treatment
==========================================  ==================================================
Bus, Load, Fixed Bus Shunt, Generator,       read into :class:`~tcsc_sim.psse.model.PsseCase`
Non-Transformer Branch, two-winding
Transformer
Area Interchange, Zone, Interarea Transfer,  read and ignored
Owner
Two-Terminal DC, VSC DC, Transformer         :class:`PsseUnsupportedError` naming file, line
Impedance Correction, Multi-Terminal DC,     and kind; with ``allow_omissions=True`` the records
Multi-Section Line Grouping, FACTS Device,   are skipped and listed in ``PsseCase.omissions``
Switched Shunt, GNE Device, Induction
Machine (v33), three-winding transformers
==========================================  ==================================================

Syntax: items separated by commas and/or blanks, character items in single (or double) quotes,
an empty item between two commas takes its default, trailing items omitted take their defaults
(the PSS/E defaults, listed in the record specifications below), and ``/`` starts a comment.
Blank lines are skipped. Malformed input raises :class:`PsseFormatError` (file, line, field and
what is allowed); never a bare IndexError/ValueError.
"""
from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from tcsc_sim.psse.errors import (PsseFormatError, PsseUnsupportedError, Token, parse_float,
                                  parse_int, tokenize)
from tcsc_sim.psse.model import (Branch, Bus, CaseIdentification, FixedShunt, Generator, Load,
                                 Omission, PsseCase, Transformer, normalize_id)

__all__ = ['read_raw', 'parse_raw', 'SUPPORTED_VERSIONS', 'SECTIONS']

SUPPORTED_VERSIONS = (32, 33)

# (key, label used in messages / terminators, treatment)
SECTIONS: tuple[tuple[str, str, str], ...] = (
    ('bus', 'BUS', 'read'),
    ('load', 'LOAD', 'read'),
    ('fixed shunt', 'FIXED SHUNT', 'read'),
    ('generator', 'GENERATOR', 'read'),
    ('branch', 'BRANCH', 'read'),
    ('transformer', 'TRANSFORMER', 'read'),
    ('area', 'AREA', 'ignore'),
    ('two-terminal dc', 'TWO-TERMINAL DC', 'unsupported'),
    ('vsc dc', 'VSC DC LINE', 'unsupported'),
    ('impedance correction', 'IMPEDANCE CORRECTION', 'unsupported'),
    ('multi-terminal dc', 'MULTI-TERMINAL DC', 'unsupported'),
    ('multi-section line', 'MULTI-SECTION LINE', 'unsupported'),
    ('zone', 'ZONE', 'ignore'),
    ('inter-area transfer', 'INTER-AREA TRANSFER', 'ignore'),
    ('owner', 'OWNER', 'ignore'),
    ('facts device', 'FACTS DEVICE', 'unsupported'),
    ('switched shunt', 'SWITCHED SHUNT', 'unsupported'),
    ('gne device', 'GNE', 'unsupported'),
    ('induction machine', 'INDUCTION MACHINE', 'unsupported'),   # v33 only
)


def sections_for(rev: int) -> tuple[tuple[str, str, str], ...]:
    """The data categories of a RAW file of version ``rev`` in file order."""
    return SECTIONS if rev >= 33 else SECTIONS[:-1]


# ----------------------------------------------------------------------------------------------
# record specifications
# ----------------------------------------------------------------------------------------------

class _Required:
    def __repr__(self) -> str:
        return 'REQUIRED'


REQUIRED = _Required()
BUS_RANGE = 'a bus number 1..999997'


@dataclass(frozen=True)
class F:
    """One item of a record: PSS/E name, type ('i', 'f', 's'), default, allowed values."""

    name: str
    typ: str
    default: Any = REQUIRED           # value, REQUIRED or callable(values_so_far) -> value
    allowed: Any = None               # None, tuple of values, or (predicate, description)


def _positive(v: float) -> bool:
    return v > 0.0


POS = (_positive, 'a number > 0')
BUSNO = (lambda v: 1 <= v <= 999997, BUS_RANGE)
STATUS = (0, 1)


def _owner_fields(first_default: Callable[[dict], int]) -> list[F]:
    out = [F('O1', 'i', first_default, (lambda v: v >= 0, 'an owner number >= 0')),
           F('F1', 'f', 1.0)]
    for k in (2, 3, 4):
        out += [F(f'O{k}', 'i', 0, (lambda v: v >= 0, 'an owner number >= 0')),
                F(f'F{k}', 'f', 1.0)]
    return out


def _bus_spec(rev: int) -> list[F]:
    spec = [F('I', 'i', REQUIRED, BUSNO), F('NAME', 's', ''), F('BASKV', 'f', 0.0),
            F('IDE', 'i', 1, (1, 2, 3, 4)), F('AREA', 'i', 1), F('ZONE', 'i', 1),
            F('OWNER', 'i', 1), F('VM', 'f', 1.0), F('VA', 'f', 0.0)]
    if rev >= 33:
        spec += [F('NVHI', 'f', 1.1), F('NVLO', 'f', 0.9), F('EVHI', 'f', 1.1),
                 F('EVLO', 'f', 0.9)]
    return spec


def _load_spec(rev: int, ctx: '_Context') -> list[F]:
    return [F('I', 'i', REQUIRED, BUSNO), F('ID', 's', '1'), F('STATUS', 'i', 1, STATUS),
            F('AREA', 'i', lambda v: ctx.bus_attr(v['I'], 'area')),
            F('ZONE', 'i', lambda v: ctx.bus_attr(v['I'], 'zone')),
            F('PL', 'f', 0.0), F('QL', 'f', 0.0), F('IP', 'f', 0.0), F('IQ', 'f', 0.0),
            F('YP', 'f', 0.0), F('YQ', 'f', 0.0),
            F('OWNER', 'i', lambda v: ctx.bus_attr(v['I'], 'owner')),
            F('SCALE', 'i', 1, STATUS), F('INTRPT', 'i', 0, STATUS)]


def _shunt_spec() -> list[F]:
    return [F('I', 'i', REQUIRED, BUSNO), F('ID', 's', '1'), F('STATUS', 'i', 1, STATUS),
            F('GL', 'f', 0.0), F('BL', 'f', 0.0)]


def _generator_spec(ctx: '_Context') -> list[F]:
    return ([F('I', 'i', REQUIRED, BUSNO), F('ID', 's', '1'), F('PG', 'f', 0.0),
             F('QG', 'f', 0.0), F('QT', 'f', 9999.0), F('QB', 'f', -9999.0), F('VS', 'f', 1.0),
             F('IREG', 'i', 0, (lambda v: 0 <= v <= 999997, '0 or ' + BUS_RANGE)),
             F('MBASE', 'f', lambda v: ctx.sbase, POS), F('ZR', 'f', 0.0), F('ZX', 'f', 1.0),
             F('RT', 'f', 0.0), F('XT', 'f', 0.0), F('GTAP', 'f', 1.0),
             F('STAT', 'i', 1, STATUS), F('RMPCT', 'f', 100.0), F('PT', 'f', 9999.0),
             F('PB', 'f', -9999.0)]
            + _owner_fields(lambda v: ctx.bus_attr(v['I'], 'owner'))
            + [F('WMOD', 'i', 0, (0, 1, 2, 3, 4)), F('WPF', 'f', 1.0)])


def _branch_spec(ctx: '_Context') -> list[F]:
    return ([F('I', 'i', REQUIRED, BUSNO), F('J', 'i', REQUIRED, BUSNO), F('CKT', 's', '1'),
             F('R', 'f', 0.0), F('X', 'f', REQUIRED), F('B', 'f', 0.0), F('RATEA', 'f', 0.0),
             F('RATEB', 'f', 0.0), F('RATEC', 'f', 0.0), F('GI', 'f', 0.0), F('BI', 'f', 0.0),
             F('GJ', 'f', 0.0), F('BJ', 'f', 0.0), F('ST', 'i', 1, STATUS),
             F('MET', 'i', 1, (1, 2)), F('LEN', 'f', 0.0)]
            + _owner_fields(lambda v: ctx.bus_attr(v['I'], 'owner')))


def _xf_line1_spec(rev: int, ctx: '_Context') -> list[F]:
    spec = ([F('I', 'i', REQUIRED, BUSNO), F('J', 'i', REQUIRED, BUSNO), F('K', 'i', 0),
             F('CKT', 's', '1'), F('CW', 'i', 1, (1, 2, 3)), F('CZ', 'i', 1, (1, 2, 3)),
             F('CM', 'i', 1, (1, 2)), F('MAG1', 'f', 0.0), F('MAG2', 'f', 0.0),
             F('NMETR', 'i', 2, (1, 2)), F('NAME', 's', ''), F('STAT', 'i', 1, STATUS)]
            + _owner_fields(lambda v: ctx.bus_attr(v['I'], 'owner')))
    if rev >= 33:
        spec.append(F('VECGRP', 's', ''))
    return spec


def _xf_line2_spec(ctx: '_Context') -> list[F]:
    return [F('R1-2', 'f', 0.0), F('X1-2', 'f', REQUIRED), F('SBASE1-2', 'f', lambda v: ctx.sbase,
                                                               POS)]


def _winding_default(ctx: '_Context', cw: int, bus: int) -> Callable[[dict], float]:
    # WINDVn: 1.0 for CW = 1 or 3, the bus base voltage (kV) for CW = 2
    return lambda v: ctx.bus_attr(bus, 'baskv') if cw == 2 else 1.0


def _xf_line3_spec(ctx: '_Context', cw: int, bus: int) -> list[F]:
    return [F('WINDV1', 'f', _winding_default(ctx, cw, bus)), F('NOMV1', 'f', 0.0),
            F('ANG1', 'f', 0.0), F('RATA1', 'f', 0.0), F('RATB1', 'f', 0.0),
            F('RATC1', 'f', 0.0), F('COD1', 'i', 0, (lambda v: -5 <= v <= 5, '-5..5')),
            F('CONT1', 'i', 0), F('RMA1', 'f', 1.1), F('RMI1', 'f', 0.9), F('VMA1', 'f', 1.1),
            F('VMI1', 'f', 0.9), F('NTP1', 'i', 33), F('TAB1', 'i', 0), F('CR1', 'f', 0.0),
            F('CX1', 'f', 0.0), F('CNXA1', 'f', 0.0)]


def _xf_line4_spec(ctx: '_Context', cw: int, bus: int) -> list[F]:
    return [F('WINDV2', 'f', _winding_default(ctx, cw, bus)), F('NOMV2', 'f', 0.0)]


# ----------------------------------------------------------------------------------------------
# the reader
# ----------------------------------------------------------------------------------------------

class _Context:
    def __init__(self, file: str, sbase: float) -> None:
        self.file = file
        self.sbase = sbase
        self.buses: dict[int, Bus] = {}

    def bus_attr(self, number: int, attr: str):
        b = self.buses.get(number)
        return getattr(b, attr) if b is not None else (0.0 if attr == 'baskv' else 1)


def _describe_allowed(allowed) -> str:
    if isinstance(allowed, tuple) and allowed and callable(allowed[0]):
        return allowed[1]
    return 'one of ' + ', '.join(str(a) for a in allowed)


def _parse_record(tokens: list[Token | None], spec: list[F], file: str, line: int, kind: str,
                  rev: int) -> dict[str, Any]:
    if len(tokens) > len(spec):
        raise PsseFormatError(
            file, line, f'item {len(spec) + 1}',
            f'{kind} record has {len(tokens)} items; at most {len(spec)} are allowed in PSS/E '
            f'v{rev} ({", ".join(f.name for f in spec)})')
    values: dict[str, Any] = {}
    for k, f in enumerate(spec):
        tok = tokens[k] if k < len(tokens) else None
        if tok is None:
            if f.default is REQUIRED:
                raise PsseFormatError(
                    file, line, f.name,
                    f'{kind} record is truncated: {f.name} (item {k + 1}) has no default and is '
                    f'required')
            val = f.default(values) if callable(f.default) else f.default
        elif f.typ == 'i':
            val = parse_int(tok, file, f.name,
                            BUS_RANGE if f.allowed is BUSNO else 'an integer')
        elif f.typ == 'f':
            val = parse_float(tok, file, f.name)
        else:
            val = tok.text
        if f.allowed is not None and tok is not None:
            if isinstance(f.allowed, tuple) and f.allowed and callable(f.allowed[0]):
                ok = f.allowed[0](val)
            else:
                ok = val in f.allowed
            if not ok:
                raise PsseFormatError(file, line, f.name,
                                      f'{kind} {f.name} = {val!r} is not allowed; '
                                      f'{_describe_allowed(f.allowed)} is allowed')
        values[f.name] = val
    return values


def _owners(v: dict[str, Any]) -> tuple[tuple[int, float], ...]:
    return tuple((v[f'O{k}'], v[f'F{k}']) for k in (1, 2, 3, 4) if v[f'O{k}'] != 0)


class _Lines:
    """Cursor over the file's lines, skipping blank ones."""

    def __init__(self, lines: list[str], start: int) -> None:
        self.lines = lines
        self.pos = start

    def next(self) -> tuple[int, str] | None:
        while self.pos < len(self.lines):
            text = self.lines[self.pos]
            self.pos += 1
            if text.strip():
                return self.pos, text       # 1-based line number
        return None


def _is_terminator(tokens: list[Token | None]) -> bool:
    t = tokens[0] if tokens else None
    return t is not None and not t.quoted and t.text.strip() in ('0', '00', '000')


def _is_q(tokens: list[Token | None]) -> bool:
    t = tokens[0] if tokens else None
    return t is not None and not t.quoted and t.text.strip().upper() == 'Q'


def parse_raw(text: str, file: str = '<string>', *, allow_omissions: bool = False) -> PsseCase:
    """Parse the text of a PSS/E RAW file (v32 or v33).

    Parameters
    ----------
    text : str
        The file contents.
    file : str
        Name used in error messages and in the records' ``file``.
    allow_omissions : bool
        Skip unsupported record kinds (three-winding transformers, DC lines, FACTS devices,
        switched shunts, impedance correction tables, multi-section lines, GNE devices,
        induction machines), listing them in ``PsseCase.omissions``, instead of raising
        :class:`PsseUnsupportedError`.

    Returns
    -------
    PsseCase
        With ``dynamics`` empty (see :func:`tcsc_sim.psse.read_case` for RAW + DYR).

    Raises
    ------
    PsseFormatError
        Malformed input (truncated record, non-numeric item, value out of its allowed set,
        unknown bus, duplicate bus / load / shunt / generator / branch / transformer, missing
        section terminator).
    PsseUnsupportedError
        An unsupported record kind without ``allow_omissions``.
    """
    lines = text.splitlines()
    if len(lines) < 3:
        raise PsseFormatError(file, max(len(lines), 1), 'record',
                              f'a RAW file starts with three Case Identification records (IC, '
                              f'SBASE, REV, ... and two title lines); the file has {len(lines)} '
                              f'line(s)')
    case_id = _parse_case_id(lines, file)
    rev = case_id.rev
    ctx = _Context(file, case_id.sbase)
    cursor = _Lines(lines, 3)
    out: dict[str, list] = {'bus': [], 'load': [], 'fixed shunt': [], 'generator': [],
                            'branch': [], 'transformer': []}
    omissions: list[Omission] = []
    notes: list[str] = []
    seen: dict[str, dict] = {k: {} for k in out}
    sections = sections_for(rev)
    q_seen = False

    for s_index, (key, label, treatment) in enumerate(sections):
        if q_seen:
            break
        omitted_first, omitted_n = 0, 0
        while True:
            got = cursor.next()
            if got is None:
                raise PsseFormatError(
                    file, len(lines), 'section terminator',
                    f'the file ends inside {label} DATA: each data category ends with a record '
                    f"'0' (e.g. '0 / END OF {label} DATA') and the file with a 'Q' record")
            line, raw_text = got
            tokens, _ = tokenize(raw_text, file, line)
            if _is_q(tokens):
                q_seen = True
                break
            if _is_terminator(tokens):
                break
            if treatment == 'ignore':
                continue
            if treatment == 'unsupported':
                if not allow_omissions:
                    raise PsseUnsupportedError(file, line, key, f'{label} DATA')
                if omitted_n == 0:
                    omitted_first = line
                omitted_n += 1
                continue
            if key == 'transformer':
                rec = _read_transformer(tokens, line, cursor, ctx, rev, allow_omissions, omissions)
                if rec is not None:
                    _add_unique(seen['transformer'], (min(rec.i, rec.j), max(rec.i, rec.j),
                                                      normalize_id(rec.ckt)), rec, file, 'CKT',
                                'transformer')
                    out['transformer'].append(rec)
                continue
            try:
                rec = _read_single(key, tokens, line, ctx, rev)
            except PsseFormatError as err:
                _maybe_missing_terminator(err, key, label, sections, s_index, tokens, line, ctx,
                                          rev)
                raise
            if key == 'bus':
                if rec.i in ctx.buses:
                    raise PsseFormatError(file, line, 'I',
                                          f'bus {rec.i} is defined twice (first at line '
                                          f'{ctx.buses[rec.i].line}); bus numbers are unique')
                ctx.buses[rec.i] = rec
            elif key == 'load':
                _add_unique(seen['load'], (rec.i, normalize_id(rec.id)), rec, file, 'ID', 'load')
                if any((rec.ip, rec.iq, rec.yp, rec.yq)):
                    notes.append(f'{file}:{line}: load {rec.i} {rec.id!r} has constant-current '
                                 f'(IP={rec.ip}, IQ={rec.iq}) or constant-admittance '
                                 f'(YP={rec.yp}, YQ={rec.yq}) components')
            elif key == 'fixed shunt':
                _add_unique(seen['fixed shunt'], (rec.i, normalize_id(rec.id)), rec, file, 'ID',
                            'fixed shunt')
            elif key == 'generator':
                _add_unique(seen['generator'], (rec.i, normalize_id(rec.id)), rec, file, 'ID',
                            'generator')
            elif key == 'branch':
                _add_unique(seen['branch'], (min(rec.i, rec.j), max(rec.i, rec.j),
                                             normalize_id(rec.ckt)), rec, file, 'CKT', 'branch')
            out[key].append(rec)
        if omitted_n:
            omissions.append(Omission(key, file, omitted_first, omitted_n, f'{label} DATA'))
    if not q_seen:
        got = cursor.next()
        if got is not None:
            line, raw_text = got
            tokens, _ = tokenize(raw_text, file, line)
            if not _is_q(tokens):
                raise PsseFormatError(file, line, 'record',
                                      f"after the last data category ({sections[-1][1]} DATA) "
                                      f"only the 'Q' record is allowed; got {raw_text.strip()!r}")
    return PsseCase(case_id=case_id, buses=tuple(out['bus']), loads=tuple(out['load']),
                    shunts=tuple(out['fixed shunt']), generators=tuple(out['generator']),
                    branches=tuple(out['branch']), transformers=tuple(out['transformer']),
                    omissions=tuple(omissions), notes=tuple(notes), raw_file=file)


def read_raw(path: str | os.PathLike, *, allow_omissions: bool = False) -> PsseCase:
    """Read a PSS/E RAW file (v32 or v33) from ``path``; see :func:`parse_raw`."""
    file = os.fspath(path)
    with open(file, encoding='utf-8', errors='replace') as fh:
        text = fh.read()
    return parse_raw(text, file, allow_omissions=allow_omissions)


# ----------------------------------------------------------------------------------------------

def _parse_case_id(lines: list[str], file: str) -> CaseIdentification:
    tokens, _ = tokenize(lines[0], file, 1)
    spec = [F('IC', 'i', 0, (0, 1)), F('SBASE', 'f', 100.0, POS), F('REV', 'i', REQUIRED),
            F('XFRRAT', 'i', 0), F('NXFRAT', 'i', 0), F('BASFRQ', 'f', 60.0, POS)]
    # a REV written as 33.0 or a XFRRAT written as 0.0 is accepted as the integer it is
    for k in (2, 3, 4):
        t = tokens[k] if k < len(tokens) else None
        if t is not None and not t.quoted:
            try:
                fv = float(t.text)
            except ValueError:
                continue
            if fv == int(fv):
                tokens[k] = Token(str(int(fv)), False, t.line)
    v = _parse_record(tokens, spec, file, 1, 'Case Identification', 33)
    if v['IC'] != 0:
        raise PsseFormatError(file, 1, 'IC', f'IC = {v["IC"]} (add data to the working case) is '
                                             f'not supported; IC = 0 (base case) is allowed')
    if v['REV'] not in SUPPORTED_VERSIONS:
        raise PsseFormatError(file, 1, 'REV', f'PSS/E version {v["REV"]} is not supported; '
                                              f'REV = 32 or 33 is allowed')
    return CaseIdentification(ic=v['IC'], sbase=v['SBASE'], rev=v['REV'], xfrrat=v['XFRRAT'],
                              nxfrat=v['NXFRAT'], basfrq=v['BASFRQ'], title1=lines[1].rstrip(),
                              title2=lines[2].rstrip(), file=file, line=1)


def _check_bus(ctx: _Context, number: int, line: int, field: str, kind: str) -> None:
    if number not in ctx.buses:
        raise PsseFormatError(ctx.file, line, field,
                              f'{kind} refers to bus {number}, which is not in the BUS DATA; '
                              f'a bus defined in the BUS DATA is allowed')


def _add_unique(seen: dict, key, rec, file: str, field: str, kind: str) -> None:
    if key in seen:
        raise PsseFormatError(file, rec.line, field,
                              f'duplicate {kind} {key} (first at line {seen[key].line}); '
                              f'each {kind} needs a distinct identifier ({field})')
    seen[key] = rec


def _read_single(key: str, tokens, line: int, ctx: _Context, rev: int):
    file = ctx.file
    if key == 'bus':
        v = _parse_record(tokens, _bus_spec(rev), file, line, 'bus', rev)
        return Bus(i=v['I'], name=v['NAME'], baskv=v['BASKV'], ide=v['IDE'], area=v['AREA'],
                   zone=v['ZONE'], owner=v['OWNER'], vm=v['VM'], va=v['VA'],
                   nvhi=v.get('NVHI', 1.1), nvlo=v.get('NVLO', 0.9), evhi=v.get('EVHI', 1.1),
                   evlo=v.get('EVLO', 0.9), file=file, line=line)
    if key == 'load':
        v = _parse_record(tokens, _load_spec(rev, ctx), file, line, 'load', rev)
        _check_bus(ctx, v['I'], line, 'I', 'load')
        return Load(i=v['I'], id=v['ID'], status=v['STATUS'], area=v['AREA'], zone=v['ZONE'],
                    pl=v['PL'], ql=v['QL'], ip=v['IP'], iq=v['IQ'], yp=v['YP'], yq=v['YQ'],
                    owner=v['OWNER'], scale=v['SCALE'], intrpt=v['INTRPT'], file=file,
                    line=line)
    if key == 'fixed shunt':
        v = _parse_record(tokens, _shunt_spec(), file, line, 'fixed shunt', rev)
        _check_bus(ctx, v['I'], line, 'I', 'fixed shunt')
        return FixedShunt(i=v['I'], id=v['ID'], status=v['STATUS'], gl=v['GL'], bl=v['BL'],
                          file=file, line=line)
    if key == 'generator':
        v = _parse_record(tokens, _generator_spec(ctx), file, line, 'generator', rev)
        _check_bus(ctx, v['I'], line, 'I', 'generator')
        if v['IREG'] != 0:
            _check_bus(ctx, v['IREG'], line, 'IREG', 'generator (regulated bus IREG)')
        return Generator(i=v['I'], id=v['ID'], pg=v['PG'], qg=v['QG'], qt=v['QT'], qb=v['QB'],
                         vs=v['VS'], ireg=v['IREG'], mbase=v['MBASE'], zr=v['ZR'], zx=v['ZX'],
                         rt=v['RT'], xt=v['XT'], gtap=v['GTAP'], stat=v['STAT'],
                         rmpct=v['RMPCT'], pt=v['PT'], pb=v['PB'], owners=_owners(v),
                         wmod=v['WMOD'], wpf=v['WPF'], file=file, line=line)
    if key == 'branch':
        v = _parse_record(tokens, _branch_spec(ctx), file, line, 'branch', rev)
        _check_bus(ctx, v['I'], line, 'I', 'branch')
        _check_bus(ctx, v['J'], line, 'J', 'branch')
        if v['I'] == v['J']:
            raise PsseFormatError(file, line, 'J', f'branch from bus {v["I"]} to itself; a bus '
                                                   f'other than I is allowed')
        return Branch(i=v['I'], j=v['J'], ckt=v['CKT'], r=v['R'], x=v['X'], b=v['B'],
                      ratea=v['RATEA'], rateb=v['RATEB'], ratec=v['RATEC'], gi=v['GI'],
                      bi=v['BI'], gj=v['GJ'], bj=v['BJ'], st=v['ST'], met=v['MET'],
                      len=v['LEN'], owners=_owners(v), file=file, line=line)
    raise AssertionError(key)


def _read_transformer(tokens, line: int, cursor: _Lines, ctx: _Context, rev: int,
                      allow_omissions: bool, omissions: list[Omission]) -> Transformer | None:
    file = ctx.file
    v1 = _parse_record(tokens, _xf_line1_spec(rev, ctx), file, line, 'transformer (line 1)',
                       rev)
    n_lines = 5 if v1['K'] != 0 else 4
    more: list[tuple[int, list]] = []
    for k in range(2, n_lines + 1):
        got = cursor.next()
        if got is None:
            raise PsseFormatError(file, line, 'record',
                                  f'transformer record truncated: a two-winding transformer has '
                                  f'4 lines (a three-winding one 5), the file ends after line '
                                  f'{k - 1}')
        ln, text = got
        toks, _ = tokenize(text, file, ln)
        # inside the record a line may start with 0 (R1-2 = 0); only a bare '0' (or 'Q') is a
        # terminator that truncates it
        if (_is_terminator(toks) and len(toks) == 1) or (_is_q(toks) and len(toks) == 1):
            raise PsseFormatError(file, ln, 'record',
                                  f'transformer record starting at line {line} is truncated: '
                                  f'line {k} of {n_lines} expected, got {text.strip()!r}')
        more.append((ln, toks))
    if v1['K'] != 0:
        if not allow_omissions:
            raise PsseUnsupportedError(file, line, 'three-winding transformer',
                                       f'K = {v1["K"]}')
        omissions.append(Omission('three-winding transformer', file, line, 5,
                                  f'{v1["I"]}-{v1["J"]}-{v1["K"]} CKT {v1["CKT"]!r}'))
        return None
    _check_bus(ctx, v1['I'], line, 'I', 'transformer')
    _check_bus(ctx, v1['J'], line, 'J', 'transformer')
    if v1['I'] == v1['J']:
        raise PsseFormatError(file, line, 'J', f'transformer from bus {v1["I"]} to itself; a bus '
                                               f'other than I is allowed')
    (l2, t2), (l3, t3), (l4, t4) = more
    v2 = _parse_record(t2, _xf_line2_spec(ctx), file, l2, 'transformer (line 2)', rev)
    v3 = _parse_record(t3, _xf_line3_spec(ctx, v1['CW'], v1['I']), file, l3,
                       'transformer (line 3)', rev)
    v4 = _parse_record(t4, _xf_line4_spec(ctx, v1['CW'], v1['J']), file, l4,
                       'transformer (line 4)', rev)
    if v3['CONT1'] != 0:
        _check_bus(ctx, abs(v3['CONT1']), l3, 'CONT1', 'transformer (controlled bus CONT1)')
    return Transformer(
        i=v1['I'], j=v1['J'], ckt=v1['CKT'], cw=v1['CW'], cz=v1['CZ'], cm=v1['CM'],
        mag1=v1['MAG1'], mag2=v1['MAG2'], nmetr=v1['NMETR'], name=v1['NAME'], stat=v1['STAT'],
        owners=_owners(v1), vecgrp=v1.get('VECGRP', ''), r12=v2['R1-2'], x12=v2['X1-2'],
        sbase12=v2['SBASE1-2'], windv1=v3['WINDV1'], nomv1=v3['NOMV1'], ang1=v3['ANG1'],
        rata1=v3['RATA1'], ratb1=v3['RATB1'], ratc1=v3['RATC1'], cod1=v3['COD1'],
        cont1=v3['CONT1'], rma1=v3['RMA1'], rmi1=v3['RMI1'], vma1=v3['VMA1'], vmi1=v3['VMI1'],
        ntp1=v3['NTP1'], tab1=v3['TAB1'], cr1=v3['CR1'], cx1=v3['CX1'], cnxa1=v3['CNXA1'],
        windv2=v4['WINDV2'], nomv2=v4['NOMV2'], file=file, line=line)


def _maybe_missing_terminator(err: PsseFormatError, key: str, label: str,
                              sections: Iterable, s_index: int, tokens, line: int,
                              ctx: _Context, rev: int) -> None:
    """If a record that fails as ``key`` reads as a record of the next category, the likely cause
    is a missing ``0`` terminator: say so."""
    sections = tuple(sections)
    if s_index + 1 >= len(sections):
        return
    nxt = sections[s_index + 1][0]
    if nxt not in ('load', 'fixed shunt', 'generator', 'branch'):
        return
    try:
        _read_single(nxt, tokens, line, ctx, rev)
    except PsseFormatError:
        return
    raise PsseFormatError(ctx.file, line, 'section terminator',
                          f"{label} DATA has no '0' terminator record before this line, which "
                          f"reads as a {nxt} record ({err.field}: {err.message}); end {label} DATA "
                          f"with '0 / END OF {label} DATA, BEGIN "
                          f"{sections[s_index + 1][1]} DATA'") from err
