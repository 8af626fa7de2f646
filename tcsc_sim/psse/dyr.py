"""Strict reader of PSS/E dynamics data (DYR) files: machine models GENCLS, GENROU; exciters
SEXS, IEEEX1, EXDC2; governor TGOV1; stabilizer IEEEST.

PSS/E *Program Operation Manual*, "Dynamic Simulation Setup" / activity DYRE, and the *Model
Library* (sections "GENCLS" and "GENROU"): a DYR file is a sequence of records

    BUS 'MODEL' ID  CON(J) ... CON(J+n) /

free format (items separated by blanks or commas), a record may span several lines and ends at
the ``/``; text after the ``/`` on that line is a comment. Supported models:

* ``GENCLS``: H, D (machine base MBASE).
* ``GENROU``: T'do, T''do, T'qo, T''qo, H, D, Xd, Xq, X'd, X'q, X''d, Xl, S(1.0), S(1.2)
  (machine base MBASE; X''q = X''d).
* exciters ``SEXS`` (TA/TB, TB, K, TE, EMIN, EMAX), ``IEEEX1`` and ``EXDC2`` (TR, KA, TA, TB,
  TC, VRMAX, VRMIN, KE, TE, KF, TF1, SWITCH, E1, SE(E1), E2, SE(E2)); governor ``TGOV1`` (R, T1,
  VMAX, VMIN, T2, T3, Dt); stabilizer ``IEEEST`` (ICONs ICS, IB, then A1..A6, T1..T6, KS, LSMAX,
  LSMIN, VCU, VCL). Each is checked by its model class (``tcsc_sim.plants.standard.MODELS[name]
  .from_cons``: :class:`~tcsc_sim.plants.standard.base.ModelDataError` naming file, line, record
  and field) and kept as a :class:`~tcsc_sim.psse.model.ControlRecord`. At most one exciter, one
  governor and one stabilizer per machine (bus, ID), besides its one machine model.

Any other model raises :class:`PsseUnsupportedError` (file, line, model name) or, with
``allow_omissions=True``, is listed in the result's omissions. A record that is not of this
syntax (another tool's extension lines, a missing ``/``) raises :class:`PsseFormatError` with its
line number. :func:`combine` checks a DYR file against its RAW case: every in-service generator
needs one machine model, and every machine model needs its generator.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, replace

from tcsc_sim.psse.errors import (PsseConsistencyError, PsseFormatError, PsseUnsupportedError,
                                  Token, parse_float, parse_int, tokenize)
from tcsc_sim.psse.model import (GENROU_PARAMS, ControlRecord, DynamicRecord, Gencls, Genrou,
                                 Omission, PsseCase, normalize_id)

__all__ = ['DyrData', 'parse_dyr', 'read_dyr', 'combine', 'MODEL_PARAMS']

#: PSS/E CON names of the supported models, in record order
MODEL_PARAMS: dict[str, tuple[str, ...]] = {
    'GENCLS': ('H', 'D'),
    'GENROU': ("T'do", "T''do", "T'qo", "T''qo", 'H', 'D', 'Xd', 'Xq', "X'd", "X'q", "X''d",
               'Xl', 'S(1.0)', 'S(1.2)'),
    'SEXS': ('TA/TB', 'TB', 'K', 'TE', 'EMIN', 'EMAX'),
    'IEEEX1': ('TR', 'KA', 'TA', 'TB', 'TC', 'VRMAX', 'VRMIN', 'KE', 'TE', 'KF', 'TF1', 'SWITCH',
               'E1', 'SE(E1)', 'E2', 'SE(E2)'),
    'EXDC2': ('TR', 'KA', 'TA', 'TB', 'TC', 'VRMAX', 'VRMIN', 'KE', 'TE', 'KF', 'TF1', 'SWITCH',
              'E1', 'SE(E1)', 'E2', 'SE(E2)'),
    'TGOV1': ('R', 'T1', 'VMAX', 'VMIN', 'T2', 'T3', 'Dt'),
    'IEEEST': ('ICS', 'IB', 'A1', 'A2', 'A3', 'A4', 'A5', 'A6', 'T1', 'T2', 'T3', 'T4', 'T5',
               'T6', 'KS', 'LSMAX', 'LSMIN', 'VCU', 'VCL'),
}
#: integer CONs (ICONs) at the start of a record's parameters
MODEL_ICONS: dict[str, int] = {'IEEEST': 2}
#: machine models; every other supported model is a control of a machine (CONTROL_KIND)
MACHINE_MODELS = ('GENCLS', 'GENROU')
CONTROL_KIND: dict[str, str] = {'SEXS': 'exciter', 'IEEEX1': 'exciter', 'EXDC2': 'exciter',
                                'TGOV1': 'governor', 'IEEEST': 'stabilizer'}


@dataclass(frozen=True)
class DyrData:
    """The machine records of a DYR file and the records it skipped (``allow_omissions``)."""

    records: tuple[DynamicRecord, ...]
    omissions: tuple[Omission, ...] = ()
    file: str = ''
    #: (bus, normalized id) of the machines whose (unsupported) model was omitted
    omitted_machines: frozenset = frozenset()
    #: exciter / governor / stabilizer records, in file order
    controls: tuple[ControlRecord, ...] = ()


def _records(text: str, file: str):
    """Yield (first_line, tokens) for each ``/``-terminated record."""
    current: list[Token | None] = []
    start = 0
    for n, raw in enumerate(text.splitlines(), start=1):
        if not raw.strip():
            continue
        toks, slash = tokenize(raw, file, n)
        if toks and not current:
            start = n
        elif not toks and not current and slash:
            raise PsseFormatError(file, n, 'record', "a '/' with no record before it; a record "
                                                     "is BUS 'MODEL' ID parameters /")
        current.extend(toks)
        if slash:
            yield start, current
            current = []
    if current:
        raise PsseFormatError(file, start, 'record',
                              "record is not terminated: every DYR record ends with '/' "
                              "(BUS 'MODEL' ID parameters /)")


def parse_dyr(text: str, file: str = '<string>', *, allow_omissions: bool = False) -> DyrData:
    """Parse the text of a DYR file.

    Parameters
    ----------
    text : str
        The file contents.
    file : str
        Name used in error messages and the records' ``file``.
    allow_omissions : bool
        List records of unsupported models in ``DyrData.omissions`` instead of raising
        :class:`PsseUnsupportedError`.

    Raises
    ------
    PsseFormatError
        A record that is not ``BUS 'MODEL' ID parameters /``, a non-numeric or missing
        parameter, too many parameters, a machine with two machine models.
    """
    records: list[DynamicRecord] = []
    controls: list[ControlRecord] = []
    seen_ctrl: dict[tuple[int, str, str], ControlRecord] = {}
    omissions: list[Omission] = []
    omitted: set = set()
    seen: dict[tuple[int, str], DynamicRecord] = {}
    syntax = "a DYR record is BUS 'MODEL' ID parameters / (PSS/E dynamics data syntax)"
    for line, toks in _records(text, file):
        if len(toks) < 3 or toks[0] is None or toks[1] is None or toks[2] is None:
            raise PsseFormatError(file, line, 'record', f'not PSS/E DYR syntax; {syntax}')
        if toks[0].quoted or not toks[1].quoted:
            raise PsseFormatError(file, line, 'record',
                                  f'not PSS/E DYR syntax (expected an unquoted bus number and a '
                                  f'quoted model name, got {toks[0].text!r} {toks[1].text!r}); '
                                  f'{syntax}')
        model = toks[1].text.strip().upper()
        if model not in MODEL_PARAMS:
            try:
                bus_for_omit = int(toks[0].text)
            except ValueError:
                bus_for_omit = None
            if not allow_omissions:
                raise PsseUnsupportedError(file, line, model, 'DYR model')
            omissions.append(Omission(model, file, line, 1,
                                      f'bus {toks[0].text} ID {toks[2].text!r}'))
            if bus_for_omit is not None:
                omitted.add((bus_for_omit, normalize_id(toks[2].text)))
            continue
        bus = parse_int(toks[0], file, 'BUS', 'a bus number 1..999997')
        if not 1 <= bus <= 999997:
            raise PsseFormatError(file, line, 'BUS', f'{bus} is not a bus number; a bus number '
                                                     f'1..999997 is allowed')
        gid = toks[2].text
        names = MODEL_PARAMS[model]
        params = toks[3:]
        if len(params) > len(names):
            raise PsseFormatError(file, line, f'item {len(names) + 4}',
                                  f'{model} takes {len(names)} parameters '
                                  f'({", ".join(names)}); the record has {len(params)}')
        if len(params) < len(names):
            raise PsseFormatError(file, line, names[len(params)],
                                  f'{model} record is truncated: {names[len(params)]} (parameter '
                                  f'{len(params) + 1} of {len(names)}) is missing; DYR parameters '
                                  f'have no defaults')
        values = []
        n_icons = MODEL_ICONS.get(model, 0)
        for k, (name, tok) in enumerate(zip(names, params)):
            if tok is None:
                raise PsseFormatError(file, line, name, f'{model} {name} is empty; DYR '
                                                        f'parameters have no defaults')
            values.append(parse_int(tok, file, name, 'an integer (ICON)') if k < n_icons
                          else parse_float(tok, file, name))
        if model in CONTROL_KIND:
            ctrl = _make_control(model, bus, gid, values, n_icons, file, line)
            ckey = (bus, normalize_id(gid), ctrl.kind)
            if ckey in seen_ctrl:
                first = seen_ctrl[ckey]
                raise PsseFormatError(file, line, 'ID',
                                      f'machine at bus {bus} ID {gid!r} has a second {ctrl.kind} '
                                      f'({model}; first {first.model} at line {first.line}); one '
                                      f'{ctrl.kind} per machine is allowed')
            seen_ctrl[ckey] = ctrl
            controls.append(ctrl)
            continue
        rec = _make(model, bus, gid, values, file, line)
        key = (bus, normalize_id(gid))
        if key in seen:
            raise PsseFormatError(file, line, 'ID',
                                  f'machine at bus {bus} ID {gid!r} has a second machine model '
                                  f'({model}; first {seen[key].model} at line {seen[key].line}); '
                                  f'one machine model per generator is allowed')
        seen[key] = rec
        records.append(rec)
    return DyrData(tuple(records), tuple(omissions), file, frozenset(omitted), tuple(controls))


def _make_control(model: str, bus: int, gid: str, values: list, n_icons: int, file: str,
                  line: int) -> ControlRecord:
    """A control record, its CONs checked by the standard model class (ModelDataError)."""
    from tcsc_sim.plants.standard import MODELS

    icons, cons = tuple(values[:n_icons]), tuple(float(v) for v in values[n_icons:])
    if model == 'IEEEST':
        ics, ib = icons
        if not 1 <= ics <= 6:
            raise PsseFormatError(file, line, 'ICS', f'IEEEST ICS = {ics}; an input signal code '
                                                     f'1..6 is allowed')
        if ib < 0:
            raise PsseFormatError(file, line, 'IB', f'IEEEST IB = {ib}; 0 (own bus) or a bus '
                                                    f'number is allowed')
    MODELS[model].from_cons(cons, bus=bus, id=gid, file=file, line=line)
    return ControlRecord(bus, gid, model, cons, icons, CONTROL_KIND[model], file=file, line=line)


def _make(model: str, bus: int, gid: str, values: list[float], file: str, line: int
          ) -> DynamicRecord:
    if model == 'GENCLS':
        h, d = values
        if h < 0:
            raise PsseFormatError(file, line, 'H', f'GENCLS H = {h} is negative; H >= 0 is '
                                                   f'allowed')
        return Gencls(bus, gid, h, d, file=file, line=line)
    kw = dict(zip(GENROU_PARAMS, values))
    for name, pname in zip(GENROU_PARAMS, MODEL_PARAMS['GENROU']):
        if name in ('d', 's10', 's12'):
            continue
        if kw[name] <= 0 and name != 'h':
            raise PsseFormatError(file, line, pname, f'GENROU {pname} = {kw[name]} is not > 0; a '
                                                     f'positive number is allowed')
    if kw['h'] <= 0:
        raise PsseFormatError(file, line, 'H', f"GENROU H = {kw['h']} is not > 0; a positive "
                                               f"inertia constant is allowed")
    return Genrou(bus, gid, file=file, line=line, **kw)


def read_dyr(path: str | os.PathLike, *, allow_omissions: bool = False) -> DyrData:
    """Read a DYR file from ``path``; see :func:`parse_dyr`."""
    file = os.fspath(path)
    with open(file, encoding='utf-8', errors='replace') as fh:
        return parse_dyr(fh.read(), file, allow_omissions=allow_omissions)


def combine(case: PsseCase, dyr: DyrData) -> PsseCase:
    """Attach the DYR machine records to the RAW case, checking that they match.

    Raises
    ------
    PsseConsistencyError
        A machine record for a generator the RAW case does not have (file/line of the DYR
        record), or an in-service generator (STAT = 1) without a machine model (file/line of
        the RAW generator record). Generators whose model was omitted under
        ``allow_omissions`` are not reported.
    """
    gens = {(g.i, normalize_id(g.id)): g for g in case.generators}
    for rec in dyr.records:
        if (rec.bus, normalize_id(rec.id)) not in gens:
            at_bus = sorted(g.id for g in case.generators if g.i == rec.bus)
            hint = (f'the RAW generators at bus {rec.bus} have IDs {at_bus}' if at_bus
                    else f'the RAW case has no generator at bus {rec.bus}')
            raise PsseConsistencyError(rec.file or dyr.file, rec.line, 'ID',
                                       f'{rec.model} record for machine {rec.bus} ID {rec.id!r}, '
                                       f'which is not a generator of '
                                       f'{case.raw_file or "the RAW case"} ({hint})')
    have = {(r.bus, normalize_id(r.id)) for r in dyr.records}
    for key, g in gens.items():
        if g.stat == 1 and key not in have and key not in dyr.omitted_machines:
            raise PsseConsistencyError(g.file or case.raw_file, g.line, 'ID',
                                       f'generator at bus {g.i} ID {g.id!r} is in service but '
                                       f'{dyr.file or "the DYR data"} has no machine model for '
                                       f'it; a GENCLS or GENROU record is required')
    controls, dropped = [], []
    for c in dyr.controls:
        key = (c.bus, normalize_id(c.id))
        if key in have:
            controls.append(c)
        elif key in dyr.omitted_machines:
            dropped.append(Omission(c.model, c.file or dyr.file, c.line, 1,
                                    f'bus {c.bus} ID {c.id!r}: its machine model was omitted'))
        else:
            raise PsseConsistencyError(c.file or dyr.file, c.line, 'ID',
                                       f'{c.model} ({c.kind}) record for machine {c.bus} ID '
                                       f'{c.id!r}, which has no machine model (GENCLS or GENROU) '
                                       f'in {dyr.file or "the DYR data"}; a {c.kind} needs its '
                                       f'machine')
    # machine records in RAW generator order
    order = {key: k for k, key in enumerate(gens)}
    records = tuple(sorted(dyr.records, key=lambda r: order[(r.bus, normalize_id(r.id))]))
    controls.sort(key=lambda c: order[(c.bus, normalize_id(c.id))])
    return replace(case, dynamics=records, controls=tuple(controls),
                   omissions=case.omissions + dyr.omissions + tuple(dropped), dyr_file=dyr.file)
