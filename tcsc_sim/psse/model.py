"""A neutral, frozen data model of the PSS/E data this package reads (RAW v32/v33 + DYR).

Field names follow the PSS/E manual (lower case); units are those of the file (MW, Mvar, kV,
per unit on the base the record's codes say). Conversions onto the project's system base live in
:mod:`tcsc_sim.psse.convert`. Every record carries ``file`` and ``line`` (1-based, first line of
the record); they are excluded from equality, so ``read(write(case)) == case`` compares data only.
"""
from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ['CaseIdentification', 'Bus', 'Load', 'FixedShunt', 'Generator', 'Branch',
           'Transformer', 'Gencls', 'Genrou', 'DynamicRecord', 'ControlRecord', 'Omission',
           'PsseCase', 'normalize_id']


def normalize_id(value: str) -> str:
    """PSS/E identifiers (CKT, load/shunt/machine ID) compare stripped and upper-cased."""
    return value.strip().upper()


@dataclass(frozen=True)
class CaseIdentification:
    """Case Identification Data (records 1-3): IC, SBASE, REV, XFRRAT, NXFRAT, BASFRQ; titles."""

    ic: int = 0
    sbase: float = 100.0
    rev: int = 33
    xfrrat: int = 0
    nxfrat: int = 0
    basfrq: float = 60.0
    title1: str = ''
    title2: str = ''
    file: str = field(default='', compare=False)
    line: int = field(default=0, compare=False)


@dataclass(frozen=True)
class Bus:
    """Bus Data record: I, 'NAME', BASKV, IDE, AREA, ZONE, OWNER, VM, VA (+ NVHI..EVLO in v33)."""

    i: int
    name: str = ''
    baskv: float = 0.0
    ide: int = 1
    area: int = 1
    zone: int = 1
    owner: int = 1
    vm: float = 1.0
    va: float = 0.0
    nvhi: float = 1.1
    nvlo: float = 0.9
    evhi: float = 1.1
    evlo: float = 0.9
    file: str = field(default='', compare=False)
    line: int = field(default=0, compare=False)


@dataclass(frozen=True)
class Load:
    """Load Data record: I, ID, STATUS, AREA, ZONE, PL, QL, IP, IQ, YP, YQ, OWNER, SCALE, INTRPT.

    PL/QL constant power (MW/Mvar); IP/IQ constant current and YP/YQ constant admittance (MW/Mvar
    at 1 p.u. voltage).
    """

    i: int
    id: str = '1'
    status: int = 1
    area: int = 1
    zone: int = 1
    pl: float = 0.0
    ql: float = 0.0
    ip: float = 0.0
    iq: float = 0.0
    yp: float = 0.0
    yq: float = 0.0
    owner: int = 1
    scale: int = 1
    intrpt: int = 0
    file: str = field(default='', compare=False)
    line: int = field(default=0, compare=False)


@dataclass(frozen=True)
class FixedShunt:
    """Fixed Bus Shunt Data record: I, ID, STATUS, GL, BL.

    GL, BL in MW / Mvar at 1 p.u. voltage; BL > 0 is capacitive.
    """

    i: int
    id: str = '1'
    status: int = 1
    gl: float = 0.0
    bl: float = 0.0
    file: str = field(default='', compare=False)
    line: int = field(default=0, compare=False)


Owners = tuple[tuple[int, float], ...]


@dataclass(frozen=True)
class Generator:
    """Generator Data record.

    I, ID, PG, QG, QT, QB, VS, IREG, MBASE, ZR, ZX, RT, XT, GTAP, STAT, RMPCT, PT, PB, O1, F1, ...,
    O4, F4, WMOD, WPF. ZR + jZX is ZSORCE in p.u. on MBASE.
    """

    i: int
    id: str = '1'
    pg: float = 0.0
    qg: float = 0.0
    qt: float = 9999.0
    qb: float = -9999.0
    vs: float = 1.0
    ireg: int = 0
    mbase: float = 100.0
    zr: float = 0.0
    zx: float = 1.0
    rt: float = 0.0
    xt: float = 0.0
    gtap: float = 1.0
    stat: int = 1
    rmpct: float = 100.0
    pt: float = 9999.0
    pb: float = -9999.0
    owners: Owners = ((1, 1.0),)
    wmod: int = 0
    wpf: float = 1.0
    file: str = field(default='', compare=False)
    line: int = field(default=0, compare=False)


@dataclass(frozen=True)
class Branch:
    """Non-Transformer Branch Data record (one per circuit: parallel circuits stay separate).

    I, J, CKT, R, X, B, RATEA, RATEB, RATEC, GI, BI, GJ, BJ, ST, MET, LEN, O1, F1, ..., O4, F4.
    R, X, B (total charging) and the line shunts GI..BJ in p.u. on the system base.
    """

    i: int
    j: int
    ckt: str = '1'
    r: float = 0.0
    x: float = 0.0
    b: float = 0.0
    ratea: float = 0.0
    rateb: float = 0.0
    ratec: float = 0.0
    gi: float = 0.0
    bi: float = 0.0
    gj: float = 0.0
    bj: float = 0.0
    st: int = 1
    met: int = 1
    len: float = 0.0
    owners: Owners = ((1, 1.0),)
    file: str = field(default='', compare=False)
    line: int = field(default=0, compare=False)


@dataclass(frozen=True)
class Transformer:
    """Two-winding Transformer Data record (four lines).

    Line 1: I, J, K(=0), CKT, CW, CZ, CM, MAG1, MAG2, NMETR, 'NAME', STAT, O1, F1, ..., O4, F4,
    VECGRP (v33). Line 2: R1-2, X1-2, SBASE1-2. Line 3: WINDV1, NOMV1, ANG1, RATA1, RATB1, RATC1,
    COD1, CONT1, RMA1, RMI1, VMA1, VMI1, NTP1, TAB1, CR1, CX1, CNXA1. Line 4: WINDV2, NOMV2.
    """

    i: int
    j: int
    ckt: str = '1'
    cw: int = 1
    cz: int = 1
    cm: int = 1
    mag1: float = 0.0
    mag2: float = 0.0
    nmetr: int = 2
    name: str = ''
    stat: int = 1
    owners: Owners = ((1, 1.0),)
    vecgrp: str = ''
    r12: float = 0.0
    x12: float = 0.0
    sbase12: float = 100.0
    windv1: float = 1.0
    nomv1: float = 0.0
    ang1: float = 0.0
    rata1: float = 0.0
    ratb1: float = 0.0
    ratc1: float = 0.0
    cod1: int = 0
    cont1: int = 0
    rma1: float = 1.1
    rmi1: float = 0.9
    vma1: float = 1.1
    vmi1: float = 0.9
    ntp1: int = 33
    tab1: int = 0
    cr1: float = 0.0
    cx1: float = 0.0
    cnxa1: float = 0.0
    windv2: float = 1.0
    nomv2: float = 0.0
    file: str = field(default='', compare=False)
    line: int = field(default=0, compare=False)


@dataclass(frozen=True)
class Gencls:
    """DYR ``BUS 'GENCLS' ID H D /``: classical machine; H (s) and D (p.u.) on MBASE."""

    bus: int
    id: str
    h: float
    d: float
    file: str = field(default='', compare=False)
    line: int = field(default=0, compare=False)

    model = 'GENCLS'

    @property
    def params(self) -> tuple[float, ...]:
        return (self.h, self.d)


GENROU_PARAMS = ('tdo_p', 'tdo_pp', 'tqo_p', 'tqo_pp', 'h', 'd', 'xd', 'xq', 'xd_p', 'xq_p',
                 'xd_pp', 'xl', 's10', 's12')


@dataclass(frozen=True)
class Genrou:
    """DYR ``BUS 'GENROU' ID T'do T''do T'qo T''qo H D Xd Xq X'd X'q X''d Xl S(1.0) S(1.2) /``.

    Round-rotor machine; time constants in s, H in s and reactances in p.u., on MBASE.
    """

    bus: int
    id: str
    tdo_p: float
    tdo_pp: float
    tqo_p: float
    tqo_pp: float
    h: float
    d: float
    xd: float
    xq: float
    xd_p: float
    xq_p: float
    xd_pp: float
    xl: float
    s10: float
    s12: float
    file: str = field(default='', compare=False)
    line: int = field(default=0, compare=False)

    model = 'GENROU'

    @property
    def params(self) -> tuple[float, ...]:
        return tuple(getattr(self, n) for n in GENROU_PARAMS)


DynamicRecord = Gencls | Genrou


@dataclass(frozen=True)
class ControlRecord:
    """A DYR record of an exciter, governor or stabilizer at a machine (bus, ID).

    ``model`` is the PSS/E name (``'SEXS'``, ``'IEEEX1'``, ``'EXDC2'``, ``'TGOV1'``,
    ``'IEEEST'``), ``icons`` its integer CONs (IEEEST: ICS, IB), ``cons`` its real CONs in PSS/E
    order (``tcsc_sim.plants.standard.MODELS[model].CON_NAMES``); ``kind`` is ``'exciter'``,
    ``'governor'`` or ``'stabilizer'``. Checked on reading by the model class
    (``MODELS[model].from_cons``).
    """

    bus: int
    id: str
    model: str
    cons: tuple[float, ...]
    icons: tuple[int, ...] = ()
    kind: str = ''
    file: str = field(default='', compare=False)
    line: int = field(default=0, compare=False)

    @property
    def params(self) -> tuple:
        """The record's items after BUS 'MODEL' ID: ICONs then CONs."""
        return tuple(self.icons) + tuple(self.cons)


@dataclass(frozen=True)
class Omission:
    """A record (or a section's records) skipped under ``allow_omissions=True``.

    ``kind`` is the PSS/E record kind (``'switched shunt'``, ``'three-winding transformer'``,
    ``'GENSAL'``...), ``file``/``line`` the first line, ``n_lines`` how many lines were skipped.
    """

    kind: str
    file: str
    line: int
    n_lines: int = 1
    detail: str = ''


@dataclass(frozen=True)
class PsseCase:
    """A PSS/E case: the RAW data this package models plus the DYR machine records.

    ``omissions`` (records skipped under ``allow_omissions``) and ``notes`` (non-fatal
    observations, e.g. loads with constant-current / constant-admittance parts) are not part of
    equality, and neither are the source file names.
    """

    case_id: CaseIdentification
    buses: tuple[Bus, ...] = ()
    loads: tuple[Load, ...] = ()
    shunts: tuple[FixedShunt, ...] = ()
    generators: tuple[Generator, ...] = ()
    branches: tuple[Branch, ...] = ()
    transformers: tuple[Transformer, ...] = ()
    dynamics: tuple[DynamicRecord, ...] = ()
    #: exciter / governor / stabilizer records (RAW generator order, then DYR order)
    controls: tuple[ControlRecord, ...] = ()
    omissions: tuple[Omission, ...] = field(default=(), compare=False)
    notes: tuple[str, ...] = field(default=(), compare=False)
    raw_file: str = field(default='', compare=False)
    dyr_file: str = field(default='', compare=False)

    @property
    def sbase(self) -> float:
        return self.case_id.sbase

    def bus(self, number: int) -> Bus:
        """The bus record numbered ``number`` (KeyError if absent)."""
        for b in self.buses:
            if b.i == number:
                return b
        raise KeyError(number)

    def generator(self, bus: int, gid: str) -> Generator:
        """The generator record at ``bus`` with machine identifier ``gid`` (KeyError if absent)."""
        key = normalize_id(gid)
        for g in self.generators:
            if g.i == bus and normalize_id(g.id) == key:
                return g
        raise KeyError((bus, gid))

    def machine_record(self, bus: int, gid: str) -> DynamicRecord:
        """The DYR machine record of generator (``bus``, ``gid``) (KeyError if absent)."""
        key = normalize_id(gid)
        for d in self.dynamics:
            if d.bus == bus and normalize_id(d.id) == key:
                return d
        raise KeyError((bus, gid))

    def controls_of(self, bus: int, gid: str) -> dict[str, ControlRecord]:
        """The exciter / governor / stabilizer records of machine (``bus``, ``gid``), by kind."""
        key = normalize_id(gid)
        return {c.kind: c for c in self.controls if c.bus == bus and normalize_id(c.id) == key}
