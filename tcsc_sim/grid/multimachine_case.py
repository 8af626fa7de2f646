"""The classical multimachine case (Sec. 2.5, Appendix B): buses, branches, loads, shunts,
generators, TCSCs.

``ClassicalMultimachineCase`` is the ``multimachine_classical`` model of the case registry
(``tcsc_sim.case``); its YAML fields are documented in ``tcsc_sim/cases/four_machine.yaml`` and
``docs/grid-models.md``. A TCSC is rated either by its incremental series susceptance bounds
``u_min``/``u_max`` or by the compensation of its line's reactance (``tcsc_sim.grid.tcsc_rating``).

Real grids (PSS/E RAW, ``tcsc_sim.psse``) need more than Appendix B: every branch is one circuit
(``ckt``; parallel circuits are separate branches identified by (from, to, ckt)), a branch with an
off-nominal complex ratio (``tap``, ``shift_deg``) is a two-winding transformer (MATPOWER/PSS/E
pi model with the ratio at the from bus, PSS/E POM "Transformer Data"), branches may carry end
shunts (the line shunts GI..BJ of PSS/E, or a transformer's magnetizing admittance at the from
end), fixed bus shunts enter the Ybus, bus numbers are arbitrary positive integers, and the swing
bus may hold a non-zero angle.
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tcsc_sim.grid import tcsc_rating
from tcsc_sim.case import CaseError, _int, _keys, _list, _num, plant_class
from tcsc_sim.events import ScenarioError, parse_line

__all__ = ['Bus', 'Generator', 'Line', 'Load', 'Shunt', 'ClassicalMultimachineCase', 'StabilityRegion',
           'Tcsc', 'normalize_ckt']


def normalize_ckt(ckt) -> str:
    """Circuit identifiers compare stripped and upper-cased (as PSS/E compares CKT)."""
    return str(ckt).strip().upper()


@dataclass(frozen=True)
class Bus:
    """A bus: its number (any positive integer), name, base voltage (kV, informative) and the
    power-flow start voltage (``v_start_pu``, ``angle_start_deg``; None: flat start). The start
    is only where Newton-Raphson begins; the solved voltages follow from the schedule."""

    number: int
    name: str = ''
    base_kv: float = 0.0
    v_start_pu: float | None = None
    angle_start_deg: float | None = None


@dataclass(frozen=True)
class Line:
    """A branch circuit: a pi line, or a two-winding transformer when ``tap != 1`` or
    ``shift_deg != 0``.

    Branch admittance matrix (MATPOWER's ``makeYbus`` convention; PSS/E POM "Transformer Data"
    with the ratio on the from winding; ``transformer: true`` marks a transformer record even at
    tap 1 without shift): with ``y = 1/(r + j x)``, ``a = tap exp(j shift)``,
    ``[[(y + j b/2)/|a|^2 + y_from, -y/conj(a)], [-y/a, y + j b/2 + y_to]]``; ``y_from = g_from +
    j b_from`` and ``y_to`` are end shunts (PSS/E line shunts, or a transformer's magnetizing
    admittance at the from bus).
    """

    from_bus: int
    to_bus: int
    r_pu: float
    x_pu: float
    b_pu: float = 0.0          # total line charging
    ckt: str = '1'             # circuit id: parallel circuits are separate branches
    tap: float = 1.0           # off-nominal ratio magnitude at the from bus (p.u.)
    shift_deg: float = 0.0     # phase shift of the ratio (deg, from-bus voltage leading)
    g_from_pu: float = 0.0     # end shunt at the from bus
    b_from_pu: float = 0.0
    g_to_pu: float = 0.0       # end shunt at the to bus
    b_to_pu: float = 0.0
    transformer: bool = False  # a transformer record (also at tap 1, no shift): no TCSC in it

    @property
    def key(self) -> tuple[int, int]:
        """The bus pair (min, max): all circuits between the two buses."""
        return (min(self.from_bus, self.to_bus), max(self.from_bus, self.to_bus))

    @property
    def circuit_key(self) -> tuple[int, int, str]:
        """(min, max, normalized ckt): this one circuit."""
        return self.key + (normalize_ckt(self.ckt),)

    @property
    def is_transformer(self) -> bool:
        return self.transformer or self.tap != 1.0 or self.shift_deg != 0.0

    @property
    def has_end_shunts(self) -> bool:
        return bool(self.g_from_pu or self.b_from_pu or self.g_to_pu or self.b_to_pu)

    @property
    def label(self) -> str:
        return f'{self.from_bus}-{self.to_bus}:{self.ckt}'


@dataclass(frozen=True)
class Shunt:
    """A fixed bus shunt admittance g + j b (p.u. on the system base; b > 0 capacitive)."""

    bus: int
    g_pu: float = 0.0
    b_pu: float = 0.0


@dataclass(frozen=True)
class Load:
    bus: int
    p_pu: float                # consumed active power (at the initialization voltage)
    q_pu: float                # consumed reactive power


@dataclass(frozen=True)
class Generator:
    bus: int
    M: float                   # inertia constant M = 2H (s), Appendix B
    D: float                   # damping (p.u. power per p.u. speed)
    xd_prime: float            # transient reactance (p.u.)
    p_pu: float | None = None  # scheduled active power (PV buses of the power flow)
    v_pu: float = 1.0          # scheduled terminal voltage magnitude
    name: str = ''


@dataclass(frozen=True)
class Tcsc:
    line: tuple[int, int]      # (from, to) of the line it sits in; "from"/"to" order of the phasors
    u_min: float
    u_max: float
    nominal_compensation_pu: float = 0.0   # series capacitive reactance of the TCSC at u = 0; it is
                                           # subtracted from the line's x_pu (x_pu = uncompensated line)
    #: (capacitive_max, inductive_max) of X0 when rated by compensation (None: by u_min / u_max)
    compensation: tuple[float, float] | None = None
    #: non-empty: the case's reason for bounds that over-compensate the line (tcsc_sim.grid.tcsc_rating)
    allow_overcompensation: str = ''
    #: circuit of the branch between line[0] and line[1] the TCSC sits in
    ckt: str = '1'

    @property
    def circuit_key(self) -> tuple[int, int, str]:
        return (min(self.line), max(self.line), normalize_ckt(self.ckt))


@dataclass(frozen=True)
class StabilityRegion:
    """Omega_x: relative angles (deg) and speeds relative to the reference machine (p.u.)."""

    rel_angle_deg: tuple[float, float] | None = None   # None: +-180 deg around the initial angles
    speed_pu: tuple[float, float] = (0.95, 1.05)


@dataclass
class ClassicalMultimachineCase:
    """Classical multimachine case (Sec. 2.5, Appendix B).

    Generators are listed in case order; ``reference`` (0-based index into ``generators``) is the
    reference machine (machine 1 by default). ``powerflow`` optionally holds a printed/solved
    solution {bus: (V, angle_rad)} used to initialize E and Pm (``initialization: given``), else the
    Newton-Raphson power flow of the schedule is used (``initialization: solved``).
    """

    name: str
    buses: list[Bus]
    lines: list[Line]
    loads: list[Load]
    generators: list[Generator]
    tcscs: list[Tcsc]
    reference: int = 0
    slack_bus: int | None = None
    powerflow: dict[int, tuple[float, float]] | None = None
    initialization: str = 'given'
    omega_b: float = 377.0
    f_hz: float = 60.0
    stability_region: StabilityRegion = field(default_factory=StabilityRegion)
    description: str = ''
    source: str = '<dict>'
    model: str = 'multimachine_classical'
    shunts: list[Shunt] = field(default_factory=list)
    slack_angle_deg: float = 0.0
    #: PMU placement as case data (``pmus:`` rows, ``measurement.pmu.PmuPlacement.from_dict``);
    #: empty = the default placement (generator terminals and TCSC buses)
    pmus: list[dict] = field(default_factory=list)

    # ---- derived helpers
    @property
    def bus_numbers(self) -> list[int]:
        return [b.number for b in self.buses]

    @property
    def bus_index(self) -> dict[int, int]:
        return {b.number: i for i, b in enumerate(self.buses)}

    @property
    def n_gen(self) -> int:
        return len(self.generators)

    @property
    def machine_ids(self) -> tuple[int, ...]:
        """1-based machine numbers in case order (reference first by convention of the YAML)."""
        return tuple(range(1, self.n_gen + 1))

    def circuits(self, a: int, b: int) -> list[Line]:
        """Every circuit between buses ``a`` and ``b`` (case order; empty if none)."""
        key = (min(a, b), max(a, b))
        return [ln for ln in self.lines if ln.key == key]

    def line(self, a: int, b: int, ckt: str | None = None) -> Line:
        """The branch between ``a`` and ``b``: circuit ``ckt``, or the only one when ``ckt`` is
        None (CaseError when absent, or when ``ckt`` is None and there are parallel circuits)."""
        found = self.circuits(a, b)
        if ckt is not None:
            found = [ln for ln in found if normalize_ckt(ln.ckt) == normalize_ckt(ckt)]
        if len(found) == 1:
            return found[0]
        if not found:
            what = f'{a}-{b}' if ckt is None else f'{a}-{b}:{ckt}'
            raise CaseError(f'{self.source}: no line {what}; lines: '
                            f'{[l.label if len(self.circuits(l.from_bus, l.to_bus)) > 1 else f"{l.from_bus}-{l.to_bus}" for l in self.lines]}')
        raise CaseError(f'{self.source}: line {a}-{b} has {len(found)} parallel circuits '
                        f'({[ln.ckt for ln in found]}); name one as {a}-{b}:CKT')

    def tcsc_branch(self, k: int) -> Line:
        """The branch circuit TCSC ``k`` (0-based) sits in."""
        t = self.tcscs[k]
        return self.line(t.line[0], t.line[1], t.ckt)

    def circuit_keys(self, spec) -> list[tuple[int, int, str]]:
        """The circuits a line specification opens: (a, b) = every circuit between a and b,
        (a, b, ckt) = that circuit (CaseError naming the line when there is none)."""
        spec = tuple(spec)
        a, b = int(spec[0]), int(spec[1])
        ckt = spec[2] if len(spec) > 2 else None
        found = self.circuits(a, b)
        if ckt is not None:
            found = [ln for ln in found if normalize_ckt(ln.ckt) == normalize_ckt(ckt)]
        if not found:
            what = f'{a}-{b}' if ckt is None else f'{a}-{b}:{ckt}'
            raise CaseError(f'{self.source}: no line {what}; circuits between {a} and {b}: '
                            f'{[ln.ckt for ln in self.circuits(a, b)] or "none"}')
        return [ln.circuit_key for ln in found]

    def circuits_out(self, out_of_service) -> set[tuple[int, int, str]]:
        """Union of :meth:`circuit_keys` over line specifications (line trips)."""
        out: set[tuple[int, int, str]] = set()
        for spec in out_of_service:
            out.update(self.circuit_keys(spec))
        return out

    def with_tcscs(self, tcscs: list[Tcsc]) -> 'ClassicalMultimachineCase':
        """A copy with another TCSC placement (validated)."""
        new = dataclasses.replace(self, tcscs=list(tcscs))
        new._validate()
        return new

    # ---- construction
    @classmethod
    def from_dict(cls, data: dict, source: str = '<dict>') -> 'ClassicalMultimachineCase':
        top_req = {'model', 'buses', 'lines', 'generators'}
        top_opt = {'name', 'description', 'loads', 'tcscs', 'reference_machine', 'slack_bus',
                   'powerflow', 'initialization', 'omega_b', 'f_hz', 'stability_region', 'shunts',
                   'slack_angle_deg', 'source_notes', 'pmus'}
        _keys(source, 'case', data, top_req, top_opt)
        if data['model'] != 'multimachine_classical':
            raise CaseError(f'{source}: model: expected multimachine_classical, got {data["model"]!r}')
        name = str(data.get('name') or os.path.splitext(os.path.basename(source))[0])

        buses = []
        for i, b in enumerate(_list(source, 'buses', data['buses'])):
            if isinstance(b, dict):
                w = f'buses[{i}]'
                _keys(source, w, b, {'bus'}, {'name', 'base_kv', 'v_start_pu', 'angle_start_deg'})
                buses.append(Bus(_int(source, f'{w}.bus', b['bus']), str(b.get('name', '')),
                                 _num(source, f'{w}.base_kv', b.get('base_kv', 0.0), nonneg=True),
                                 None if b.get('v_start_pu') is None else
                                 _num(source, f'{w}.v_start_pu', b['v_start_pu'], positive=True),
                                 None if b.get('angle_start_deg') is None else
                                 _num(source, f'{w}.angle_start_deg', b['angle_start_deg'])))
            else:
                buses.append(Bus(_int(source, f'buses[{i}]', b)))
        seen: set[int] = set()
        for i, b in enumerate(buses):
            if b.number in seen:
                raise CaseError(f'{source}: buses[{i}]: duplicate bus {b.number}')
            seen.add(b.number)

        lines = []
        for i, ln in enumerate(_list(source, 'lines', data['lines'])):
            w = f'lines[{i}]'
            _keys(source, w, ln, {'from', 'to', 'x_pu'},
                  {'r_pu', 'b_pu', 'ckt', 'tap', 'shift_deg', 'g_from_pu', 'b_from_pu', 'g_to_pu',
                   'b_to_pu', 'transformer'})
            if not isinstance(ln.get('transformer', False), bool):
                raise CaseError(f'{source}: {w}.transformer must be true or false')
            ckt = ln.get('ckt', '1')
            if isinstance(ckt, bool) or not isinstance(ckt, (str, int)) or not str(ckt).strip():
                raise CaseError(f'{source}: {w}.ckt must be a circuit id (a non-empty string), '
                                f'got {ckt!r}')
            lines.append(Line(_int(source, f'{w}.from', ln['from']), _int(source, f'{w}.to', ln['to']),
                              _num(source, f'{w}.r_pu', ln.get('r_pu', 0.0), nonneg=True),
                              _num(source, f'{w}.x_pu', ln['x_pu']),
                              _num(source, f'{w}.b_pu', ln.get('b_pu', 0.0)),
                              str(ckt).strip(),
                              _num(source, f'{w}.tap', ln.get('tap', 1.0), positive=True),
                              _num(source, f'{w}.shift_deg', ln.get('shift_deg', 0.0)),
                              *(_num(source, f'{w}.{k}', ln.get(k, 0.0)) for k in
                                ('g_from_pu', 'b_from_pu', 'g_to_pu', 'b_to_pu')),
                              ln.get('transformer', False)))

        shunts = []
        for i, sh in enumerate(_list(source, 'shunts', data.get('shunts'), allow_empty=True)):
            w = f'shunts[{i}]'
            _keys(source, w, sh, {'bus'}, {'g_pu', 'b_pu'})
            shunts.append(Shunt(_int(source, f'{w}.bus', sh['bus']),
                                _num(source, f'{w}.g_pu', sh.get('g_pu', 0.0)),
                                _num(source, f'{w}.b_pu', sh.get('b_pu', 0.0))))

        loads = []
        for i, ld in enumerate(_list(source, 'loads', data.get('loads'), allow_empty=True)):
            w = f'loads[{i}]'
            _keys(source, w, ld, {'bus'}, {'p_pu', 'q_pu'})
            loads.append(Load(_int(source, f'{w}.bus', ld['bus']),
                              _num(source, f'{w}.p_pu', ld.get('p_pu', 0.0)),
                              _num(source, f'{w}.q_pu', ld.get('q_pu', 0.0))))

        gens = []
        for i, g in enumerate(_list(source, 'generators', data['generators'])):
            w = f'generators[{i}]'
            _keys(source, w, g, {'bus', 'M', 'D', 'xd_prime'}, {'p_pu', 'v_pu', 'name'})
            gens.append(Generator(_int(source, f'{w}.bus', g['bus']),
                                  _num(source, f'{w}.M', g['M'], positive=True),
                                  _num(source, f'{w}.D', g['D']),
                                  _num(source, f'{w}.xd_prime', g['xd_prime'], positive=True),
                                  None if g.get('p_pu') is None else _num(source, f'{w}.p_pu', g['p_pu']),
                                  _num(source, f'{w}.v_pu', g.get('v_pu', 1.0), positive=True),
                                  str(g.get('name', ''))))

        tcscs = [_parse_tcsc(source, f'tcscs[{i}]', t, lines) for i, t in
                 enumerate(_list(source, 'tcscs', data.get('tcscs'), allow_empty=True))]

        ref_machine = _int(source, 'reference_machine', data.get('reference_machine', 1))
        if not 1 <= ref_machine <= len(gens):
            raise CaseError(f'{source}: reference_machine must be in 1..{len(gens)}, got {ref_machine}')

        pf = None
        if data.get('powerflow') is not None:
            pf = {}
            for i, row in enumerate(_list(source, 'powerflow', data['powerflow'])):
                w = f'powerflow[{i}]'
                _keys(source, w, row, {'bus', 'v_pu', 'angle_deg'}, set())
                bus = _int(source, f'{w}.bus', row['bus'])
                if bus in pf:
                    raise CaseError(f'{source}: {w}.bus: duplicate bus {bus}')
                pf[bus] = (_num(source, f'{w}.v_pu', row['v_pu'], positive=True),
                           math.radians(_num(source, f'{w}.angle_deg', row['angle_deg'])))
        init = data.get('initialization', 'given' if pf is not None else 'solved')
        if init not in ('given', 'solved'):
            raise CaseError(f"{source}: initialization must be 'given' or 'solved', got {init!r}")
        if init == 'given' and pf is None:
            raise CaseError(f"{source}: initialization: 'given' needs a powerflow: section")

        region = StabilityRegion()
        if data.get('stability_region') is not None:
            sr = _keys(source, 'stability_region', data['stability_region'], set(),
                       {'rel_angle_deg', 'speed_pu'})
            ra = sr.get('rel_angle_deg')
            sp = sr.get('speed_pu', [0.95, 1.05])
            for key, val in (('rel_angle_deg', ra), ('speed_pu', sp)):
                if val is not None and (not isinstance(val, list) or len(val) != 2):
                    raise CaseError(f'{source}: stability_region.{key} must be [low, high]')
            region = StabilityRegion(
                None if ra is None else (_num(source, 'stability_region.rel_angle_deg[0]', ra[0]),
                                         _num(source, 'stability_region.rel_angle_deg[1]', ra[1])),
                (_num(source, 'stability_region.speed_pu[0]', sp[0]),
                 _num(source, 'stability_region.speed_pu[1]', sp[1])))

        case = cls(name=name, buses=buses, lines=lines, loads=loads, generators=gens, tcscs=tcscs,
                   reference=ref_machine - 1,
                   slack_bus=None if data.get('slack_bus') is None
                   else _int(source, 'slack_bus', data['slack_bus']),
                   powerflow=pf, initialization=init,
                   omega_b=_num(source, 'omega_b', data.get('omega_b', 377.0), positive=True),
                   f_hz=_num(source, 'f_hz', data.get('f_hz', 60.0), positive=True),
                   stability_region=region, description=str(data.get('description', '')),
                   source=source, shunts=shunts,
                   slack_angle_deg=_num(source, 'slack_angle_deg', data.get('slack_angle_deg', 0.0)))
        case._validate()
        case.pmus = case._pmu_rows(data.get('pmus'))
        return case

    def _pmu_rows(self, rows: Any) -> list[dict]:
        """The ``pmus:`` rows checked against the network and put in canonical form
        (``{name, bus, branches: ['a-b:ckt', ...], generators: [i, ...]}``; CaseError naming
        ``pmus[i].field``). A branch ``F-T`` without a circuit meters every circuit between F and T;
        each metered circuit and machine must be at the PMU's bus."""
        s = self.source
        out: list[dict] = []
        for i, r in enumerate(_list(s, 'pmus', rows, allow_empty=True)):
            w = f'pmus[{i}]'
            _keys(s, w, r, {'bus'}, {'name', 'branches', 'generators'})
            bus = _int(s, f'{w}.bus', r['bus'])
            if bus not in self.bus_index:
                raise CaseError(f'{s}: {w}.bus: unknown bus {bus}; buses: {self.bus_numbers}')
            name = str(r.get('name', f'pmu{bus}'))
            if any(o['name'] == name for o in out):
                raise CaseError(f'{s}: {w}.name: {name!r} is already a PMU of this case (names are unique)')
            branches: list[str] = []
            for j, text in enumerate(_list(s, f'{w}.branches', r.get('branches'), allow_empty=True)):
                try:
                    keys = self.circuit_keys(parse_line(text) if isinstance(text, str) else text)
                except (ScenarioError, CaseError, TypeError, ValueError, IndexError) as exc:
                    raise CaseError(f'{s}: {w}.branches[{j}]: {text!r}: {exc} (allowed: "F-T" or '
                                    f'"F-T:CKT", a circuit at bus {bus})') from None
                for a, b, c in keys:
                    if bus not in (a, b):
                        raise CaseError(f'{s}: {w}.branches[{j}]: circuit {a}-{b}:{c} is not at bus {bus}')
                    branches.append(f'{a}-{b}:{c}')
            gens: list[int] = []
            for j, g in enumerate(_list(s, f'{w}.generators', r.get('generators'), allow_empty=True)):
                g = _int(s, f'{w}.generators[{j}]', g)
                if not 1 <= g <= self.n_gen or self.generators[g - 1].bus != bus:
                    at = [k + 1 for k, gen in enumerate(self.generators) if gen.bus == bus]
                    raise CaseError(f'{s}: {w}.generators[{j}]: machine {g} is not connected at bus '
                                    f'{bus} (machines there: {at or "none"})')
                gens.append(g)
            out.append({'name': name, 'bus': bus, 'branches': branches, 'generators': gens})
        return out

    def _validate(self) -> None:
        s = self.source
        idx = self.bus_index
        keys: dict[tuple[int, int], int] = {}
        ckeys: dict[tuple[int, int, str], int] = {}
        for i, ln in enumerate(self.lines):
            for end, bus in (('from', ln.from_bus), ('to', ln.to_bus)):
                if bus not in idx:
                    raise CaseError(f'{s}: lines[{i}].{end}: unknown bus {bus}; buses: {self.bus_numbers}')
            if ln.from_bus == ln.to_bus:
                raise CaseError(f'{s}: lines[{i}]: from and to are the same bus {ln.from_bus}')
            if ln.x_pu <= 0:
                raise CaseError(f'{s}: lines[{i}].x_pu must be > 0 (inductive series reactance), '
                                f'got {ln.x_pu}')
            if ln.circuit_key in ckeys:
                raise CaseError(f'{s}: lines[{i}]: duplicate line {ln.from_bus}-{ln.to_bus} circuit '
                                f'{ln.ckt!r} (also lines[{ckeys[ln.circuit_key]}]); give parallel '
                                'circuits distinct ckt ids')
            ckeys[ln.circuit_key] = i
            keys.setdefault(ln.key, i)
        for i, sh in enumerate(self.shunts):
            if sh.bus not in idx:
                raise CaseError(f'{s}: shunts[{i}].bus: unknown bus {sh.bus}')
        for i, ld in enumerate(self.loads):
            if ld.bus not in idx:
                raise CaseError(f'{s}: loads[{i}].bus: unknown bus {ld.bus}')
        gen_buses: set[int] = set()
        for i, g in enumerate(self.generators):
            if g.bus not in idx:
                raise CaseError(f'{s}: generators[{i}].bus: unknown bus {g.bus}')
            if g.bus in gen_buses:
                raise CaseError(f'{s}: generators[{i}].bus: a second generator on bus {g.bus}')
            gen_buses.add(g.bus)
        slack = self.slack_bus if self.slack_bus is not None else self.generators[self.reference].bus
        if slack not in gen_buses:
            raise CaseError(f'{s}: slack_bus: bus {slack} has no generator')
        seen_t: set[tuple[int, int, str]] = set()
        for i, t in enumerate(self.tcscs):
            key = t.circuit_key
            if key not in ckeys:
                raise CaseError(f'{s}: tcscs[{i}].line: no line {t.line[0]}-{t.line[1]} circuit '
                                f'{t.ckt!r} in the case; lines: {sorted(keys)}')
            if key in seen_t:
                raise CaseError(f'{s}: tcscs[{i}].line: a second TCSC on line {t.line[0]}-{t.line[1]}'
                                + (f' circuit {t.ckt!r}' if len(self.circuits(*t.line)) > 1 else ''))
            seen_t.add(key)
            if not t.u_min <= t.u_max:
                raise CaseError(f'{s}: tcscs[{i}]: u_min ({t.u_min}) must be <= u_max ({t.u_max})')
            ln = self.lines[ckeys[key]]
            if ln.is_transformer:
                raise CaseError(f'{s}: tcscs[{i}].line: {ln.label} is a transformer (tap {ln.tap}, '
                                f'shift {ln.shift_deg} deg); a TCSC sits in a line (tap 1, no shift)')
            if t.nominal_compensation_pu >= ln.x_pu:
                raise CaseError(f'{s}: tcscs[{i}].nominal_compensation_pu ({t.nominal_compensation_pu}) '
                                f'must be < the line reactance {ln.x_pu}')
            try:
                tcsc_rating.check(self.tcsc_rating(i), where=f'{s}: tcscs[{i}] (line '
                                  f'{t.line[0]}-{t.line[1]})')
            except tcsc_rating.RatingError as exc:
                raise CaseError(str(exc)) from None
        if self.powerflow is not None:
            for bus in self.powerflow:
                if bus not in idx:
                    raise CaseError(f'{s}: powerflow: unknown bus {bus}')
            missing = set(idx) - set(self.powerflow)
            if missing:
                raise CaseError(f'{s}: powerflow: no solution for bus(es) {sorted(missing)}')
        for i, g in enumerate(self.generators):
            if g.p_pu is None and g.bus != slack and self.initialization == 'solved':
                raise CaseError(f'{s}: generators[{i}].p_pu is needed (PV bus) for initialization: solved')
        # connectivity and a nonsingular network
        self._check_connected()

    def _check_connected(self) -> None:
        idx = self.bus_index
        adj: dict[int, set[int]] = {b: set() for b in idx}
        for ln in self.lines:
            adj[ln.from_bus].add(ln.to_bus)
            adj[ln.to_bus].add(ln.from_bus)
        start = self.slack_bus if self.slack_bus is not None else self.generators[self.reference].bus
        seen = {start}
        stack = [start]
        while stack:
            for nb in adj[stack.pop()]:
                if nb not in seen:
                    seen.add(nb)
                    stack.append(nb)
        if len(seen) != len(idx):
            raise CaseError(f'{self.source}: singular network: bus(es) {sorted(set(idx) - seen)} are '
                            'not connected to the slack bus (an islanded network)')

    # ---- simulator
    def make_simulator(self, scenario=None, h_s: float = 1 / 60, **options):
        return plant_class('multimachine_classical', self.source)(self, scenario, h_s=h_s, **options)

    def tcsc_line_impedance(self, ln: Line) -> complex:
        """Series impedance of a line in the network (nominal TCSC compensation subtracted)."""
        xc = 0.0
        for t in self.tcscs:
            if t.circuit_key == ln.circuit_key:
                xc = t.nominal_compensation_pu
        return complex(ln.r_pu, ln.x_pu - xc)

    def tcsc_rating(self, i: int) -> 'tcsc_rating.Rating':
        """TCSC ``i``'s bounds with the line they act on (tcsc_sim.grid.tcsc_rating)."""
        t = self.tcscs[i]
        ln = self.tcsc_branch(i)
        return tcsc_rating.Rating(t.u_min, t.u_max, ln.r_pu, ln.x_pu - t.nominal_compensation_pu,
                                  'compensation' if t.compensation else 'susceptance',
                                  t.allow_overcompensation)

    @property
    def u_min(self) -> np.ndarray:
        return np.array([t.u_min for t in self.tcscs], dtype=float)

    @property
    def u_max(self) -> np.ndarray:
        return np.array([t.u_max for t in self.tcscs], dtype=float)


def _parse_tcsc(source: str, where: str, t: Any, lines: list) -> 'Tcsc':
    """One ``tcscs`` entry: the line, and the rating either as ``u_min``/``u_max`` or as
    ``compensation: {capacitive_max, inductive_max}`` of the line's reactance (tcsc_sim.grid.tcsc_rating)."""
    _keys(source, where, t, {'line'}, {'u_min', 'u_max', 'compensation', 'nominal_compensation_pu',
                                       'allow_overcompensation', 'overcompensation_reason'})
    line = t['line']
    if isinstance(line, str):
        try:
            line = parse_line(line)
        except ScenarioError as exc:
            raise CaseError(f'{source}: {where}.line: {exc}') from None
        if line is None:
            raise CaseError(f'{source}: {where}.line must be [from, to] or "FROM-TO[:CKT]", got ""')
    if not isinstance(line, (list, tuple)) or len(line) not in (2, 3):
        raise CaseError(f'{source}: {where}.line must be [from, to], [from, to, ckt] or '
                        f'"FROM-TO[:CKT]", got {t["line"]!r}')
    a, b = _int(source, f'{where}.line[0]', line[0]), _int(source, f'{where}.line[1]', line[1])
    pair = [ln for ln in lines if ln.key == (min(a, b), max(a, b))]
    if len(line) == 3:
        ckt = str(line[2]).strip()
        match = [ln for ln in pair if normalize_ckt(ln.ckt) == normalize_ckt(ckt)]
        if pair and not match:
            raise CaseError(f'{source}: {where}.line: no circuit {ckt!r} between {a} and {b}; '
                            f'circuits: {[ln.ckt for ln in pair]}')
    elif len(pair) > 1:
        raise CaseError(f'{source}: {where}.line: {a}-{b} has {len(pair)} parallel circuits '
                        f'{[ln.ckt for ln in pair]}; name the one the TCSC sits in as '
                        f'"{a}-{b}:CKT" or [{a}, {b}, CKT]')
    else:
        ckt = pair[0].ckt if pair else '1'
    same = [ln for ln in pair if normalize_ckt(ln.ckt) == normalize_ckt(ckt)]
    xc0 = _num(source, f'{where}.nominal_compensation_pu', t.get('nominal_compensation_pu', 0.0),
               nonneg=True)
    allow = t.get('allow_overcompensation', False)
    if not isinstance(allow, bool):
        raise CaseError(f'{source}: {where}.allow_overcompensation must be true or false, got {allow!r}')
    reason = t.get('overcompensation_reason', '')
    if allow and not (isinstance(reason, str) and reason.strip()):
        raise CaseError(f'{source}: {where}: allow_overcompensation: true needs '
                        'overcompensation_reason: <why these bounds are wanted>')
    if 'overcompensation_reason' in t and not allow:
        raise CaseError(f'{source}: {where}: overcompensation_reason given without '
                        'allow_overcompensation: true')
    has_u = {'u_min', 'u_max'} & set(t)
    if 'compensation' in t:
        if has_u:
            raise CaseError(f'{source}: {where}: give either compensation or u_min/u_max, not both')
        comp = _keys(source, f'{where}.compensation', t['compensation'], {'capacitive_max'},
                     {'inductive_max'})
        k_cap = _num(source, f'{where}.compensation.capacitive_max', comp['capacitive_max'], nonneg=True)
        k_ind = _num(source, f'{where}.compensation.inductive_max', comp.get('inductive_max', 0.0),
                     nonneg=True)
        ln = same[0] if same else None
        if ln is None:
            raise CaseError(f'{source}: {where}.line: no line {a}-{b} in the case')
        if not xc0 < ln.x_pu:
            raise CaseError(f'{source}: {where}.nominal_compensation_pu ({xc0}) must be < the line '
                            f'reactance {ln.x_pu}')
        try:
            u_min, u_max = tcsc_rating.from_compensation(ln.r_pu, ln.x_pu - xc0, k_cap, k_ind,
                                                         where=f'{source}: {where}')
        except tcsc_rating.RatingError as exc:
            raise CaseError(str(exc)) from None
        return Tcsc((a, b), u_min, u_max, xc0, (k_cap, k_ind), reason.strip() if allow else '',
                    ckt)
    if has_u != {'u_min', 'u_max'}:
        raise CaseError(f'{source}: {where}: a rating is needed: compensation: {{capacitive_max, '
                        'inductive_max}} (fractions of the line reactance) or both u_min and u_max')
    return Tcsc((a, b), _num(source, f'{where}.u_min', t['u_min']),
                _num(source, f'{where}.u_max', t['u_max']), xc0, None,
                reason.strip() if allow else '', ckt)
