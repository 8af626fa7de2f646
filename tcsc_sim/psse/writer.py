"""Writer of PSS/E v33 RAW and DYR files from a :class:`~tcsc_sim.psse.model.PsseCase`.

The output is plain PSS/E v33 syntax (PSS/E 33 *Program Operation Manual*, "Power Flow Raw Data
File Contents", and the *Model Library* GENCLS / GENROU record layouts): comma-separated items,
character items in single quotes, every data category written (empty ones as their ``0``
terminator record, with the customary ``/ END OF ... DATA, BEGIN ... DATA`` comment) and a final
``Q`` record; DYR records ``BUS 'MODEL' 'ID' CONs /``, one per line. Reals are written with
Python's shortest round-trip representation, so reading the output back gives the same values
bit for bit (``read(write(case)) == case``).

Only what :class:`PsseCase` models is written: records the reader skipped under
``allow_omissions`` (``case.omissions``) and the ignored categories (areas, zones, owners,
inter-area transfers) are not. Use :func:`tcsc_sim.psse.convert.classical_case` first for a
GENCLS-only DYR file.

References for the layout: Siemens PTI, *PSS(R)E 33.5 Program Operation Manual*, chapter 5
"Reading Power Flow Raw Data into the Working Case", Figure 5-1 "Power Flow Raw Data Input
Structure" (copy at https://vdocuments.net/psse-335-power-flow-data-entry-modification-and-.html);
the record field lists as documented by PowerFlowData.jl (``Buses33``, ``Loads``,
``Generators``, ``Branches33``, ``Transformers``: https://docs.rs/power_flow_data and
github.com/nickrobinson251/PowerFlowData.jl ``src/types.jl``); MATPOWER ``save2psse.m`` writes the
same v33 layout (two-winding transformer lines ``I,J,K,CKT,CW,CZ,CM,MAG1,MAG2,NMETR,'NAME',STAT,
O1,F1,...,O4,F4,VECGRP`` / ``R1-2,X1-2,SBASE1-2`` / ``WINDV1,NOMV1,ANG1,...,CNXA1`` /
``WINDV2,NOMV2``).
"""
from __future__ import annotations

import os

from tcsc_sim.psse.errors import PsseError
from tcsc_sim.psse.model import Gencls, Genrou, PsseCase
from tcsc_sim.psse.raw import SECTIONS

__all__ = ['raw_text', 'dyr_text', 'write_raw', 'write_dyr']


def _f(x: float) -> str:
    return repr(float(x))


def _q(s: str, what: str, limit: int | None = None) -> str:
    if "'" in s or '\n' in s:
        raise PsseError(f'{what} {s!r} contains a quote or newline; PSS/E character items '
                        f'cannot hold them')
    if limit is not None and len(s) > limit:
        raise PsseError(f'{what} {s!r} is longer than {limit} characters (PSS/E limit)')
    return f"'{s}'"


def _owners(owners) -> list[str]:
    pairs = list(owners)
    if len(pairs) > 4:
        raise PsseError(f'at most 4 owners are allowed, got {len(pairs)}')
    pairs += [(0, 1.0)] * (4 - len(pairs))
    out: list[str] = []
    for o, f in pairs:
        out += [str(int(o)), _f(f)]
    return out


def _join(items: list[str]) -> str:
    return ', '.join(items)


def raw_text(case: PsseCase) -> str:
    """The PSS/E v33 RAW text of ``case``."""
    c = case.case_id
    for t in (c.title1, c.title2):
        if '\n' in t:
            raise PsseError('a case title cannot contain a newline')
    lines = [f'{c.ic}, {_f(c.sbase)}, 33, {int(c.xfrrat)}, {int(c.nxfrat)}, {_f(c.basfrq)}'
             f'     / PSS/E-33 RAW written by tcsc_sim.psse',
             c.title1, c.title2]
    body: dict[str, list[str]] = {k: [] for k, _, _ in SECTIONS}
    for b in case.buses:
        body['bus'].append(_join([str(b.i), _q(b.name, 'bus name', 12), _f(b.baskv), str(b.ide),
                                  str(b.area), str(b.zone), str(b.owner), _f(b.vm), _f(b.va),
                                  _f(b.nvhi), _f(b.nvlo), _f(b.evhi), _f(b.evlo)]))
    for ld in case.loads:
        body['load'].append(_join([str(ld.i), _q(ld.id, 'load ID', 2), str(ld.status),
                                   str(ld.area), str(ld.zone), _f(ld.pl), _f(ld.ql), _f(ld.ip),
                                   _f(ld.iq), _f(ld.yp), _f(ld.yq), str(ld.owner),
                                   str(ld.scale), str(ld.intrpt)]))
    for s in case.shunts:
        body['fixed shunt'].append(_join([str(s.i), _q(s.id, 'shunt ID', 2), str(s.status),
                                          _f(s.gl), _f(s.bl)]))
    for g in case.generators:
        body['generator'].append(_join(
            [str(g.i), _q(g.id, 'machine ID', 2), _f(g.pg), _f(g.qg), _f(g.qt), _f(g.qb),
             _f(g.vs), str(g.ireg), _f(g.mbase), _f(g.zr), _f(g.zx), _f(g.rt), _f(g.xt),
             _f(g.gtap), str(g.stat), _f(g.rmpct), _f(g.pt), _f(g.pb)]
            + _owners(g.owners) + [str(g.wmod), _f(g.wpf)]))
    for br in case.branches:
        body['branch'].append(_join(
            [str(br.i), str(br.j), _q(br.ckt, 'circuit ID', 2), _f(br.r), _f(br.x), _f(br.b),
             _f(br.ratea), _f(br.rateb), _f(br.ratec), _f(br.gi), _f(br.bi), _f(br.gj),
             _f(br.bj), str(br.st), str(br.met), _f(br.len)] + _owners(br.owners)))
    for t in case.transformers:
        body['transformer'] += [
            _join([str(t.i), str(t.j), '0', _q(t.ckt, 'circuit ID', 2), str(t.cw), str(t.cz),
                   str(t.cm), _f(t.mag1), _f(t.mag2), str(t.nmetr),
                   _q(t.name, 'transformer name', 12), str(t.stat)] + _owners(t.owners)
                  + [_q(t.vecgrp, 'vector group', 12)]),
            _join([_f(t.r12), _f(t.x12), _f(t.sbase12)]),
            _join([_f(t.windv1), _f(t.nomv1), _f(t.ang1), _f(t.rata1), _f(t.ratb1),
                   _f(t.ratc1), str(t.cod1), str(t.cont1), _f(t.rma1), _f(t.rmi1), _f(t.vma1),
                   _f(t.vmi1), str(t.ntp1), str(t.tab1), _f(t.cr1), _f(t.cx1), _f(t.cnxa1)]),
            _join([_f(t.windv2), _f(t.nomv2)]),
        ]
    for k, (key, label, _) in enumerate(SECTIONS):
        lines += body[key]
        if k + 1 < len(SECTIONS):
            lines.append(f'0 / END OF {label} DATA, BEGIN {SECTIONS[k + 1][1]} DATA')
        else:
            lines.append(f'0 / END OF {label} DATA')
    lines.append('Q')
    return '\n'.join(lines) + '\n'


def dyr_text(case: PsseCase) -> str:
    """The DYR text of the machine records of ``case`` (GENCLS and GENROU), then its exciter,
    governor and stabilizer records."""
    out = []
    for r in case.dynamics:
        if not isinstance(r, (Gencls, Genrou)):  # pragma: no cover - only two models exist
            raise PsseError(f'cannot write dynamic record {r!r}')
        params = ' '.join(_f(p) for p in r.params)
        out.append(f"{r.bus} '{r.model}' {_q(r.id, 'machine ID', 2)} {params} /")
    for c in case.controls:
        params = ' '.join([str(int(i)) for i in c.icons] + [_f(p) for p in c.cons])
        out.append(f"{c.bus} '{c.model}' {_q(c.id, 'machine ID', 2)} {params} /")
    return '\n'.join(out) + ('\n' if out else '')


def write_raw(case: PsseCase, path: str | os.PathLike) -> None:
    """Write ``case`` as a PSS/E v33 RAW file at ``path``."""
    text = raw_text(case)
    with open(path, 'w', encoding='utf-8', newline='\n') as fh:
        fh.write(text)


def write_dyr(case: PsseCase, path: str | os.PathLike) -> None:
    """Write the machine records of ``case`` as a DYR file at ``path``."""
    text = dyr_text(case)
    with open(path, 'w', encoding='utf-8', newline='\n') as fh:
        fh.write(text)
