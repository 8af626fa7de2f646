"""Conversion conventions from PSS/E data onto the project's system per-unit base.

Pure functions on :mod:`tcsc_sim.psse.model` records; the converter into the project's case
schema uses them (``docs/psse-import.md``). Conventions:

Machines (PSS/E *Model Library*, GENCLS / GENROU; *POM* "Generator Data")
    H, D and the reactances of a DYR record are on the machine base MBASE; ZSORCE (ZR + jZX) of
    the RAW generator record too. On the system base SBASE:

    * ``H_sys = H * MBASE / SBASE`` (s), ``M = 2 * H_sys`` (s): the project's swing equation is
      ``M d(omega)/dt = Pm - Pe - D (omega - 1)`` with powers in p.u. of SBASE and omega in p.u.
    * ``D_sys = D * MBASE / SBASE``: PSS/E's D is p.u. power (MBASE) per p.u. speed deviation, the
      project's D p.u. power (SBASE) per p.u. speed.
    * reactances ``x_sys = x * SBASE / MBASE`` (same voltage base: the bus base voltage).
    * GENCLS: x'd = ZX (ZSORCE reactance); GENROU reduced to classical: H, D and X'd of the
      record (the RAW ZX of a GENROU machine is X''d and is not used for x'd).
    * machines are numbered 1..n in RAW generator order over the in-service generators
      (STAT = 1); the reference machine is the first in-service generator at the swing
      (IDE = 3) bus.

Loads and fixed shunts ("Load Data", "Fixed Bus Shunt Data")
    ``p = PL / SBASE``, ``q = QL / SBASE`` (consumed); IP/IQ, YP/YQ likewise (at 1 p.u. voltage).
    Fixed shunt admittance ``y = (GL + j BL) / SBASE`` (BL > 0 capacitive).

Non-transformer branches ("Non-Transformer Branch Data")
    R, X, B (total charging) and GI, BI, GJ, BJ are already in p.u. on SBASE; each circuit (CKT)
    is its own pi section.

Two-winding transformers ("Transformer Data", codes CW / CZ / CM)
    Model: bus I -- ideal ratio t1:1 -- series impedance Z -- ideal ratio 1:t2 -- bus J, with the
    phase shift ANG1 on winding 1 and the magnetizing admittance Ym at bus I. Reduced to one
    tap at bus I: complex ratio ``tap = (t1 / t2) * exp(j ANG1)`` and series impedance
    ``Z_eq = Z * t2**2`` (Z_eq = Z whenever t2 = 1, the usual case), i.e. the branch
    admittance matrix is ``[[y/|tap|^2 + Ym, -y/conj(tap)], [-y/tap, y]]`` with ``y = 1/Z_eq``.

    * winding ratios in p.u. of the bus base voltage: CW = 1: ``t = WINDV``;
      CW = 2 (kV): ``t = WINDV / BASKV``; CW = 3 (p.u. of NOMV): ``t = WINDV * NOMV / BASKV``
      (NOMV = 0 means BASKV).
    * impedance: CZ = 1: R1-2, X1-2 on SBASE; CZ = 2: on SBASE1-2 and the winding voltage
      NOMV1, ``Z = Z_w * (SBASE / SBASE1-2) * (NOMV1 / BASKV_I)**2``; CZ = 3: R1-2 is the load
      loss in W, ``R_w = R1-2 / 1e6 / SBASE1-2``, X1-2 is |Z_w| and ``X_w = sqrt(|Z_w|^2 - R_w^2)``,
      then as CZ = 2.
    * magnetizing admittance: CM = 1: ``Ym = MAG1 + j MAG2`` on SBASE; CM = 2: MAG1 no-load loss in
      W and MAG2 the exciting current in p.u. of SBASE1-2 at NOMV1: ``G_w = MAG1 / 1e6 /
      SBASE1-2``, ``B_w = -sqrt(MAG2^2 - G_w^2)``, ``Ym = (G_w + j B_w) * (SBASE1-2 / SBASE) *
      (BASKV_I / NOMV1)**2``.
"""
from __future__ import annotations

import cmath
import math
import os
from dataclasses import dataclass, replace

from tcsc_sim.psse.errors import PsseError, PsseFormatError
from tcsc_sim.psse.model import (Branch, FixedShunt, Gencls, Generator, Genrou, Load, PsseCase,
                                 Transformer, normalize_id)

__all__ = ['h_system', 'inertia_m', 'damping_system', 'impedance_system', 'ClassicalMachine',
           'machines', 'reference_machine', 'classical_machine', 'LoadPu', 'load_pu', 'shunt_pu',
           'BranchPu', 'branch_pu', 'TransformerPu', 'winding_ratio', 'transformer_pu',
           'classical_case', 'case_data', 'classical_multimachine_case', 'psse_from_case',
           'DYNAMICS', 'default_dynamics']


# ------------------------------------------------------------------ machine base -> system base

def h_system(h: float, mbase: float, sbase: float) -> float:
    """Inertia constant on the system base: ``H * MBASE / SBASE`` (s)."""
    return h * mbase / sbase


def inertia_m(h: float, mbase: float, sbase: float) -> float:
    """The project's inertia ``M = 2 H_sys`` (s), ``H_sys = H * MBASE / SBASE``."""
    return 2.0 * h_system(h, mbase, sbase)


def damping_system(d: float, mbase: float, sbase: float) -> float:
    """Damping on the system base: ``D * MBASE / SBASE`` (p.u. power per p.u. speed)."""
    return d * mbase / sbase


def impedance_system(z, mbase: float, sbase: float):
    """An impedance (real or complex) in p.u. on MBASE to p.u. on SBASE: ``z * SBASE / MBASE``."""
    return z * sbase / mbase


@dataclass(frozen=True)
class ClassicalMachine:
    """A machine reduced to the classical model, on the system base.

    ``number`` is 1-based in RAW generator order (in-service generators); ``M = 2 H`` (s),
    ``D`` p.u. power per p.u. speed, ``xd_prime`` and ``ra`` p.u.; ``p_pu``/``q_pu`` the RAW
    PG/QG over SBASE, ``vs`` the voltage set point; ``model`` the DYR model it came from.
    """

    number: int
    bus: int
    id: str
    h: float
    M: float
    D: float
    xd_prime: float
    ra: float
    p_pu: float
    q_pu: float
    vs: float
    mbase: float
    model: str


def _in_service(case: PsseCase) -> list[Generator]:
    return [g for g in case.generators if g.stat == 1]


def classical_machine(case: PsseCase, gen: Generator, number: int = 0) -> ClassicalMachine:
    """The classical-model parameters of ``gen`` on the system base (needs its DYR record)."""
    try:
        rec = case.machine_record(gen.i, gen.id)
    except KeyError:
        raise PsseFormatError(gen.file or case.raw_file, gen.line, 'ID',
                              f'generator at bus {gen.i} ID {gen.id!r} has no machine model '
                              f'(GENCLS or GENROU) in the DYR data') from None
    sb, mb = case.sbase, gen.mbase
    if isinstance(rec, Gencls):
        xd = gen.zx
        what = 'ZX (ZSORCE) of the generator record'
    elif isinstance(rec, Genrou):
        xd = rec.xd_p
        what = "X'd of the GENROU record"
    else:  # pragma: no cover - only the two models exist
        raise PsseError(f'unsupported machine model {rec!r}')
    if rec.h <= 0:
        raise PsseFormatError(rec.file, rec.line, 'H',
                              f'{rec.model} H = {rec.h}: H = 0 (an infinite bus in PSS/E) is not '
                              f'supported by the classical model; H > 0 is allowed')
    if xd <= 0:
        raise PsseFormatError(rec.file if isinstance(rec, Genrou) else gen.file,
                              rec.line if isinstance(rec, Genrou) else gen.line,
                              "X'd" if isinstance(rec, Genrou) else 'ZX',
                              f'{what} = {xd} is not > 0; a positive transient reactance is '
                              f'allowed')
    return ClassicalMachine(number=number, bus=gen.i, id=gen.id, h=h_system(rec.h, mb, sb),
                            M=inertia_m(rec.h, mb, sb), D=damping_system(rec.d, mb, sb),
                            xd_prime=impedance_system(xd, mb, sb),
                            ra=impedance_system(gen.zr, mb, sb), p_pu=gen.pg / sb,
                            q_pu=gen.qg / sb, vs=gen.vs, mbase=mb, model=rec.model)


def machines(case: PsseCase) -> list[ClassicalMachine]:
    """The in-service machines, numbered 1..n in RAW generator order, on the system base."""
    return [classical_machine(case, g, k) for k, g in enumerate(_in_service(case), start=1)]


def reference_machine(case: PsseCase) -> int:
    """1-based number (as in :func:`machines`) of the reference machine: the first in-service
    generator at the swing bus (IDE = 3). Exactly one swing bus is allowed."""
    swing = [b for b in case.buses if b.ide == 3]
    if len(swing) != 1:
        where = ', '.join(f'{b.i} (line {b.line})' for b in swing) or 'none'
        line = swing[1].line if len(swing) > 1 else (case.buses[0].line if case.buses else 1)
        raise PsseFormatError(case.raw_file, line, 'IDE',
                              f'{len(swing)} swing buses (IDE = 3): {where}; exactly one is '
                              f'allowed')
    sw = swing[0]
    for k, g in enumerate(_in_service(case), start=1):
        if g.i == sw.i:
            return k
    raise PsseFormatError(case.raw_file, sw.line, 'IDE',
                          f'swing bus {sw.i} has no in-service generator; the swing bus needs one')


def classical_case(case: PsseCase) -> PsseCase:
    """The case with every GENROU record replaced by GENCLS (H, D) and that generator's ZX set to
    its X'd (the GENCLS convention), so :func:`tcsc_sim.psse.writer.write_dyr` writes a
    GENCLS-only DYR file describing the same classical machines."""
    recs = {(r.bus, normalize_id(r.id)): r for r in case.dynamics}
    gens = []
    for g in case.generators:
        r = recs.get((g.i, normalize_id(g.id)))
        gens.append(replace(g, zx=r.xd_p) if isinstance(r, Genrou) else g)
    dyn = tuple(Gencls(r.bus, r.id, r.h, r.d, file=r.file, line=r.line)
                if isinstance(r, Genrou) else r for r in case.dynamics)
    return replace(case, generators=tuple(gens), dynamics=dyn, controls=())


# ------------------------------------------------------------------ loads, shunts, branches

@dataclass(frozen=True)
class LoadPu:
    """A load in p.u. of SBASE (consumed): constant power p, q; constant current ip, iq and
    constant admittance yp, yq (at 1 p.u. voltage)."""

    bus: int
    id: str
    in_service: bool
    p: float
    q: float
    ip: float
    iq: float
    yp: float
    yq: float


def load_pu(load: Load, sbase: float) -> LoadPu:
    """``PL / SBASE``, ``QL / SBASE`` (and IP, IQ, YP, YQ likewise)."""
    return LoadPu(load.i, load.id, load.status == 1, load.pl / sbase, load.ql / sbase,
                  load.ip / sbase, load.iq / sbase, load.yp / sbase, load.yq / sbase)


def shunt_pu(shunt: FixedShunt, sbase: float) -> complex:
    """Fixed shunt admittance ``(GL + j BL) / SBASE`` (B > 0 capacitive); 0 when out of service."""
    return complex(shunt.gl, shunt.bl) / sbase if shunt.status == 1 else 0j


@dataclass(frozen=True)
class BranchPu:
    """A non-transformer branch circuit on SBASE: series r + jx, total charging b, line shunts
    yi = gi + j bi at bus i and yj at bus j."""

    i: int
    j: int
    ckt: str
    in_service: bool
    r: float
    x: float
    b: float
    yi: complex
    yj: complex


def branch_pu(br: Branch) -> BranchPu:
    """The branch as stored (RAW branch data are already in p.u. on SBASE)."""
    return BranchPu(br.i, br.j, br.ckt, br.st == 1, br.r, br.x, br.b, complex(br.gi, br.bi),
                    complex(br.gj, br.bj))


# ------------------------------------------------------------------ transformers

def winding_ratio(cw: int, windv: float, nomv: float, baskv: float) -> float:
    """Winding ratio in p.u. of the bus base voltage for the winding data I/O code CW."""
    if cw == 1:
        return windv
    if baskv <= 0:
        raise PsseError(f'CW = {cw} needs the bus base voltage BASKV > 0 (got {baskv})')
    if cw == 2:
        return windv / baskv
    if cw == 3:
        return windv * (nomv if nomv > 0 else baskv) / baskv
    raise PsseError(f'CW = {cw}; 1, 2 or 3 is allowed')


@dataclass(frozen=True)
class TransformerPu:
    """A two-winding transformer on SBASE reduced to one off-nominal tap at bus i.

    ``tap`` (magnitude, p.u.) and ``shift_deg`` (ANG1) form the complex ratio
    ``tap * exp(j shift)`` at bus i; ``r + j x`` is the series impedance Z_eq on the bus-j side
    of the ideal transformer; ``ym`` the magnetizing admittance at bus i. ``z_winding`` is the
    series impedance between the windings (before the ``t2**2`` referral), ``t1``/``t2`` the
    winding ratios in p.u. of the bus base voltages.
    """

    i: int
    j: int
    ckt: str
    in_service: bool
    r: float
    x: float
    tap: float
    shift_deg: float
    ym: complex
    t1: float
    t2: float
    z_winding: complex

    @property
    def ratio(self) -> complex:
        """The complex off-nominal ratio ``tap * exp(j shift)``."""
        return self.tap * cmath.exp(1j * math.radians(self.shift_deg))

    def admittance_matrix(self) -> tuple[tuple[complex, complex], tuple[complex, complex]]:
        """The 2x2 branch admittance matrix [[Yii, Yij], [Yji, Yjj]] on SBASE."""
        y = 1.0 / complex(self.r, self.x)
        a = self.ratio
        return ((y / abs(a) ** 2 + self.ym, -y / a.conjugate()), (-y / a, y))


def transformer_pu(tr: Transformer, case: PsseCase) -> TransformerPu:
    """The transformer ``tr`` of ``case`` converted per its CW / CZ / CM codes (module doc)."""
    sbase = case.sbase
    kv_i = case.bus(tr.i).baskv
    kv_j = case.bus(tr.j).baskv
    t1 = winding_ratio(tr.cw, tr.windv1, tr.nomv1, kv_i)
    t2 = winding_ratio(tr.cw, tr.windv2, tr.nomv2, kv_j)
    if t1 <= 0 or t2 <= 0:
        raise PsseFormatError(tr.file or case.raw_file, tr.line, 'WINDV1' if t1 <= 0 else 'WINDV2',
                              f'winding ratio {t1 if t1 <= 0 else t2} is not > 0; a positive '
                              f'winding voltage/ratio is allowed')
    v1 = tr.nomv1 if tr.nomv1 > 0 else kv_i

    def winding_to_system() -> float:
        if kv_i <= 0 and tr.nomv1 > 0:
            raise PsseFormatError(tr.file or case.raw_file, tr.line, 'NOMV1',
                                  f'NOMV1 = {tr.nomv1} kV with bus {tr.i} BASKV = 0; a bus base '
                                  f'voltage is needed to convert')
        volt = (v1 / kv_i) ** 2 if kv_i > 0 else 1.0
        return sbase / tr.sbase12 * volt

    if tr.cz == 1:
        z = complex(tr.r12, tr.x12)
    elif tr.cz == 2:
        z = complex(tr.r12, tr.x12) * winding_to_system()
    elif tr.cz == 3:
        r_w = tr.r12 / 1e6 / tr.sbase12
        if tr.x12 < r_w:
            raise PsseFormatError(tr.file or case.raw_file, tr.line, 'X1-2',
                                  f'CZ = 3: |Z| = X1-2 = {tr.x12} is smaller than the resistance '
                                  f'{r_w} p.u. implied by the load loss R1-2 = {tr.r12} W; '
                                  f'|Z| >= R is allowed')
        z = complex(r_w, math.sqrt(tr.x12 ** 2 - r_w ** 2)) * winding_to_system()
    else:
        raise PsseFormatError(tr.file or case.raw_file, tr.line, 'CZ',
                              f'CZ = {tr.cz}; 1, 2 or 3 is allowed')
    if tr.cm == 1:
        ym = complex(tr.mag1, tr.mag2)
    elif tr.cm == 2:
        g_w = tr.mag1 / 1e6 / tr.sbase12
        if tr.mag2 < g_w:
            raise PsseFormatError(tr.file or case.raw_file, tr.line, 'MAG2',
                                  f'CM = 2: exciting current MAG2 = {tr.mag2} p.u. is smaller than '
                                  f'the conductance {g_w} p.u. implied by the no-load loss MAG1 = '
                                  f'{tr.mag1} W; MAG2 >= G is allowed')
        b_w = -math.sqrt(tr.mag2 ** 2 - g_w ** 2)
        ym = complex(g_w, b_w) / winding_to_system()
    else:
        raise PsseFormatError(tr.file or case.raw_file, tr.line, 'CM',
                              f'CM = {tr.cm}; 1 or 2 is allowed')
    z_eq = z * t2 ** 2
    if z_eq == 0:
        raise PsseFormatError(tr.file or case.raw_file, tr.line, 'X1-2',
                              'series impedance R1-2 + j X1-2 is zero; a nonzero impedance is '
                              'allowed')
    return TransformerPu(tr.i, tr.j, tr.ckt, tr.stat == 1, z_eq.real, z_eq.imag, t1 / t2,
                         tr.ang1, ym, t1, t2, z)


# ------------------------------------------------------------------ into the case schema

def case_data(case: PsseCase, name: str | None = None) -> dict:
    """The PSS/E case as a ``multimachine_classical`` case mapping (the YAML schema of
    :class:`tcsc_sim.grid.multimachine_case.ClassicalMultimachineCase`, ``docs/grid-models.md``).

    Conventions (module docstring and ``docs/psse-import.md``): in-service records only
    (STATUS / STAT / ST = 1); machines 1..n in RAW generator order, the swing-bus generator the
    reference machine; the swing bus is the power-flow slack with its VA; PV set-points PG, VS
    (QT/QB not enforced; a remote IREG is regulated locally); the RAW VM/VA only as the
    Newton-Raphson start; loads PL + jQL, constant-admittance parts YP + jYQ and fixed shunts
    GL + jBL as bus shunts; branches as pi circuits with their line shunts; two-winding
    transformers reduced to one complex tap at the from bus (:func:`transformer_pu`), the
    magnetizing admittance as the from-end shunt. The classical model ignores ZR (the machine's
    armature resistance).

    Raises
    ------
    PsseFormatError
        With file and line: no or several swing buses, a generator without a machine model, two
        in-service machines on one bus, constant-current load parts, a branch with X <= 0 or
        R < 0, an islanded network.
    """
    sb = case.sbase
    raw = case.raw_file or '<raw>'
    ref = reference_machine(case)
    ms = machines(case)
    gens = _in_service(case)
    by_bus: dict[int, Generator] = {}
    for g in gens:
        if g.i in by_bus:
            raise PsseFormatError(g.file or raw, g.line, 'I',
                                  f'a second in-service generator at bus {g.i} (ID {g.id!r}; the '
                                  f'first is ID {by_bus[g.i].id!r}, line {by_bus[g.i].line}): the '
                                  f'classical multimachine case holds one machine per bus; combine '
                                  f'them into one record or set STAT = 0')
        by_bus[g.i] = g
    swing = next(b for b in case.buses if b.ide == 3)
    buses = [{'bus': b.i, 'name': b.name.strip(), 'base_kv': b.baskv, 'v_start_pu': b.vm,
              'angle_start_deg': b.va} for b in case.buses]
    loads, shunts = [], []
    for ld in case.loads:
        if ld.status != 1:
            continue
        if ld.ip or ld.iq:
            raise PsseFormatError(ld.file or raw, ld.line, 'IP' if ld.ip else 'IQ',
                                  f'load {ld.id!r} at bus {ld.i} has a constant-current part (IP '
                                  f'{ld.ip}, IQ {ld.iq}); constant power (PL, QL) and constant '
                                  f'admittance (YP, YQ) are supported')
        lp = load_pu(ld, sb)
        if lp.p or lp.q:
            loads.append({'bus': ld.i, 'p_pu': lp.p, 'q_pu': lp.q})
        if lp.yp or lp.yq:
            # YQ < 0 for an inductive load (POM "Load Data"): the shunt susceptance is YQ itself
            shunts.append({'bus': ld.i, 'g_pu': lp.yp, 'b_pu': lp.yq})
    for sh in case.shunts:
        y = shunt_pu(sh, sb)
        if y:
            shunts.append({'bus': sh.i, 'g_pu': y.real, 'b_pu': y.imag})
    lines = []
    adj: dict[int, set[int]] = {b.i: set() for b in case.buses}
    for br in case.branches:
        if br.st != 1:
            continue
        if br.x <= 0:
            raise PsseFormatError(br.file or raw, br.line, 'X',
                                  f'branch {br.i}-{br.j} circuit {br.ckt!r}: X = {br.x}; the case '
                                  f'schema allows an inductive series reactance X > 0 only')
        if br.r < 0:
            raise PsseFormatError(br.file or raw, br.line, 'R',
                                  f'branch {br.i}-{br.j} circuit {br.ckt!r}: R = {br.r}; R >= 0 is '
                                  f'allowed')
        bp = branch_pu(br)
        row = {'from': br.i, 'to': br.j, 'ckt': br.ckt.strip(), 'r_pu': bp.r, 'x_pu': bp.x,
               'b_pu': bp.b}
        for key, val in (('g_from_pu', bp.yi.real), ('b_from_pu', bp.yi.imag),
                         ('g_to_pu', bp.yj.real), ('b_to_pu', bp.yj.imag)):
            if val:
                row[key] = val
        lines.append(row)
        adj[br.i].add(br.j)
        adj[br.j].add(br.i)
    for tr in case.transformers:
        if tr.stat != 1:
            continue
        tp = transformer_pu(tr, case)
        if tp.x <= 0 or tp.r < 0:
            raise PsseFormatError(tr.file or raw, tr.line, 'X1-2' if tp.x <= 0 else 'R1-2',
                                  f'transformer {tr.i}-{tr.j} circuit {tr.ckt!r}: series impedance '
                                  f'{complex(tp.r, tp.x)} p.u.; R >= 0 and X > 0 are allowed')
        row = {'from': tr.i, 'to': tr.j, 'ckt': tr.ckt.strip(), 'r_pu': tp.r, 'x_pu': tp.x,
               'transformer': True}
        if tp.tap != 1.0:
            row['tap'] = tp.tap
        if tp.shift_deg != 0.0:
            row['shift_deg'] = tp.shift_deg
        if tp.ym:
            row['g_from_pu'] = tp.ym.real
            row['b_from_pu'] = tp.ym.imag
        lines.append(row)
        adj[tr.i].add(tr.j)
        adj[tr.j].add(tr.i)
    seen, stack = {swing.i}, [swing.i]
    while stack:
        for nb in adj[stack.pop()]:
            if nb not in seen:
                seen.add(nb)
                stack.append(nb)
    island = [b for b in case.buses if b.i not in seen]
    if island:
        raise PsseFormatError(island[0].file or raw, island[0].line, 'I',
                              f'bus {island[0].i} is not connected to the swing bus {swing.i} '
                              f'through in-service branches (an islanded network; unconnected '
                              f'buses: {[b.i for b in island]}); one connected network is allowed')
    generators = [{'bus': m.bus, 'name': f'{m.bus}:{m.id}', 'M': m.M, 'D': m.D,
                   'xd_prime': m.xd_prime, 'p_pu': m.p_pu, 'v_pu': m.vs} for m in ms]
    title = ' / '.join(t.strip() for t in (case.case_id.title1, case.case_id.title2) if t.strip())
    data = {'model': 'multimachine_classical',
            'name': name or 'psse',
            'description': f'PSS/E RAW {os.path.basename(raw)}'
                           + (f' + DYR {os.path.basename(case.dyr_file)}' if case.dyr_file else '')
                           + (f': {title}' if title else ''),
            'omega_b': 2.0 * math.pi * case.case_id.basfrq, 'f_hz': case.case_id.basfrq,
            'buses': buses, 'lines': lines, 'loads': loads, 'shunts': shunts,
            'generators': generators, 'reference_machine': ref, 'slack_bus': swing.i,
            'slack_angle_deg': swing.va, 'initialization': 'solved'}
    return data


def _bus_line(case: PsseCase, bus: int | None) -> int:
    try:
        return case.bus(bus).line if bus is not None else 0
    except KeyError:
        return 0


def classical_multimachine_case(case: PsseCase, overlay: dict | None = None, *,
                                name: str | None = None, source: str | None = None):
    """A :class:`~tcsc_sim.grid.multimachine_case.ClassicalMultimachineCase` of a PSS/E case.

    Parameters
    ----------
    case : PsseCase
        RAW + DYR data (GENCLS or GENROU machines, reduced to the classical model: H, D, x'd).
    overlay : dict, optional
        Top-level case keys replacing the converted ones (``tcscs``, ``stability_region``,
        ``reference_machine``, ``name``, ``description``...).
    name, source : str, optional
        Case name (default ``'psse'``) and the source named in errors (default the RAW file).

    Raises
    ------
    PsseFormatError
        The conversion errors of :func:`case_data`, and a power flow that does not converge
        (named at the RAW line of the bus with the largest mismatch).
    CaseError
        An overlay that does not fit the case.
    """
    from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase
    from tcsc_sim.grid.powerflow import PowerFlowError, solve_power_flow

    data = case_data(case, name)
    data.update(overlay or {})
    src = source or case.raw_file or '<raw>'
    mm = ClassicalMultimachineCase.from_dict(data, src)
    try:
        solve_power_flow(mm)
    except PowerFlowError as exc:
        raise PsseFormatError(case.raw_file or '<raw>', _bus_line(case, exc.bus), 'PG/VS/PL/QL',
                              f'the Newton-Raphson power flow of the RAW set-points does not '
                              f'converge ({str(exc).split(": ", 1)[-1]}); a schedule with a '
                              f'power-flow solution near the RAW voltages is allowed') from None
    return mm


#: the ``dynamics`` a ``psse:`` case may ask for (case key ``dynamics``, CLI ``--dynamics``)
DYNAMICS = ('full', 'classical')


def default_dynamics(case: PsseCase) -> str:
    """``'full'`` when the DYR data hold more than GENCLS (a GENROU, an exciter, a governor or a
    stabilizer record), else ``'classical'`` (issue 22)."""
    if case.controls or any(not isinstance(r, Gencls) for r in case.dynamics):
        return 'full'
    return 'classical'


# ------------------------------------------------------------------ out of the case schema

def psse_from_case(mm, *, title: str = '') -> PsseCase:
    """A classical multimachine case as PSS/E data (v33 records, GENCLS machines), the inverse of
    :func:`classical_multimachine_case` for what PSS/E can hold.

    The case's initialization voltages V (the printed solution or the solved flow) become the
    RAW set-points, so that the importer's Newton-Raphson returns V: VS = |V| at the generator
    buses, PG = the generator's electrical output at V, the swing bus (the slack) keeps its angle,
    and every load bus without a generator gets PL + jQL = the power the network draws there at V
    (what the dynamics model as the load admittance, ``tcsc_sim.grid.network.operating_conditions``).
    Loads at generator buses, fixed shunts, lines (series impedance at nominal TCSC compensation)
    and transformers are written as they are. MBASE = SBASE = 100 MVA, so H = M / 2, D and
    ZX = x'd carry over unchanged. Not written: the TCSCs, the stability region and other
    overlays (not PSS/E data: keep them in a case YAML with ``psse:``).

    Raises
    ------
    PsseError
        A branch PSS/E cannot hold exactly (a transformer with line charging or a to-end shunt).
    """
    from tcsc_sim.grid.network import operating_conditions
    from tcsc_sim.grid.powerflow import build_ybus, bus_injections
    from tcsc_sim.psse.model import Branch, Bus, CaseIdentification, FixedShunt, Load, Transformer

    sbase = 100.0
    op = operating_conditions(mm)
    V = op.V
    idx = mm.bus_index
    S = bus_injections(build_ybus(mm), V)
    gen_buses = {g.bus for g in mm.generators}
    slack = mm.slack_bus if mm.slack_bus is not None else mm.generators[mm.reference].bus
    buses = []
    for b in mm.buses:
        v = V[idx[b.number]]
        ide = 3 if b.number == slack else 2 if b.number in gen_buses else 1
        buses.append(Bus(b.number, (b.name or f'BUS {b.number}')[:12], b.base_kv, ide,
                         vm=float(abs(v)), va=math.degrees(cmath.phase(v))))
    loads = []
    for ld in mm.loads:
        if ld.bus in gen_buses:
            loads.append(Load(ld.bus, str(len([x for x in loads if x.i == ld.bus]) + 1),
                              pl=ld.p_pu * sbase, ql=ld.q_pu * sbase))
    for b in mm.bus_numbers:
        s = S[idx[b]]
        if b not in gen_buses and s != 0:
            loads.append(Load(b, '1', pl=-s.real * sbase, ql=-s.imag * sbase))
    loads.sort(key=lambda ld: idx[ld.i])
    shunts = [FixedShunt(sh.bus, str(k + 1), gl=sh.g_pu * sbase, bl=sh.b_pu * sbase)
              for k, sh in enumerate(mm.shunts)]
    gens, dyn = [], []
    for k, g in enumerate(mm.generators):
        sg = op.S_gen[k]
        gens.append(Generator(g.bus, '1', pg=float(sg.real) * sbase, qg=float(sg.imag) * sbase,
                              vs=float(abs(V[idx[g.bus]])), mbase=sbase, zr=0.0, zx=g.xd_prime))
        dyn.append(Gencls(g.bus, '1', g.M / 2.0, g.D))
    branches, transformers = [], []
    for ln in mm.lines:
        z = mm.tcsc_line_impedance(ln)
        if ln.is_transformer:
            if ln.b_pu or ln.g_to_pu or ln.b_to_pu:
                raise PsseError(f'{mm.source}: line {ln.label}: a transformer with line charging '
                                f'or a to-end shunt has no PSS/E two-winding transformer record')
            transformers.append(Transformer(ln.from_bus, ln.to_bus, ln.ckt, cw=1, cz=1, cm=1,
                                            mag1=ln.g_from_pu, mag2=ln.b_from_pu, r12=z.real,
                                            x12=z.imag, sbase12=sbase, windv1=ln.tap,
                                            ang1=ln.shift_deg, windv2=1.0))
        else:
            branches.append(Branch(ln.from_bus, ln.to_bus, ln.ckt, r=z.real, x=z.imag, b=ln.b_pu,
                                   gi=ln.g_from_pu, bi=ln.b_from_pu, gj=ln.g_to_pu,
                                   bj=ln.b_to_pu))
    def clean(text: str) -> str:
        return text.replace("'", ' ').replace('"', ' ').replace('/', ' ')[:60]

    cid = CaseIdentification(0, sbase, 33, 0, 0, mm.f_hz,
                             clean(title or f'{mm.name}: exported by tcsc_sim'),
                             clean(mm.description or ''))
    return PsseCase(cid, tuple(buses), tuple(loads), tuple(shunts), tuple(gens),
                    tuple(branches), tuple(transformers), tuple(dyn))
