"""Disturbances as data: a scenario is a tuple of timed events.

Times are seconds from the scenario start (t = 0); control sample k is at t = k*h. Every event is a
frozen dataclass with a ``kind`` tag in its dict form so that a scenario round-trips through YAML or
ROS parameters (``Scenario.to_dict`` / ``Scenario.from_dict``).

The network side of a scenario is one piecewise-constant topology (``Scenario.topology_timeline``):
bolted three-phase faults ground their bus between application and clearing (the fault-on network
of Sec. 2.5 and Sec. 3.7), a fault's ``trip_line`` opens at clearing (the post-fault network), and
``LineTrip`` opens a line without a fault. Every plant maps that timeline onto its own network.

Lines are written ``F-T`` (or ``F–T``, en dash) with bus numbers, optionally ``F-T:CKT`` with a
circuit id for parallel circuits (``parse_line``).
"""
from __future__ import annotations

import bisect
import math
import re
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Union


class ScenarioError(ValueError):
    """A scenario or event is malformed (message names the field and what is allowed)."""


def _finite(name: str, value: Any, *, min_value: float | None = None) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(f'{name} must be a number, got {value!r}') from None
    if not math.isfinite(v):
        raise ScenarioError(f'{name} must be finite, got {value!r}')
    if min_value is not None and v < min_value:
        raise ScenarioError(f'{name} must be >= {min_value}, got {v}')
    return v


def _bus(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
        raise ScenarioError(f'{name} must be an integer bus number, got {value!r}')
    return int(value)


# ---- lines -----------------------------------------------------------------------------------

#: A line: (from, to) or (from, to, circuit id).
LineSpec = Union[tuple[int, int], tuple[int, int, str]]

_LINE_RE = re.compile(r'^\s*(\d+)\s*[-\u2013]\s*(\d+)\s*(?::\s*([A-Za-z0-9_]+)\s*)?$')
_LINE_FORM = 'FROM-TO or FROM-TO:CIRCUIT with bus numbers, e.g. 6-7 or 6-7:2'


def parse_line(text: str | None) -> LineSpec | None:
    """Parse a line written as text.

    Parameters
    ----------
    text : str or None
        ``'F-T'`` or ``'F–T'`` (en dash), optionally with a circuit id ``'F-T:CKT'``.

    Returns
    -------
    tuple or None
        ``(F, T)``, or ``(F, T, 'CKT')`` with the circuit id as a string; None for '' or None.

    Raises
    ------
    ScenarioError
        Anything else; the message names the text and the allowed form.
    """
    if text is None or not str(text).strip():
        return None
    m = _LINE_RE.match(str(text))
    if m is None:
        raise ScenarioError(f'a line is written {_LINE_FORM}; got {text!r}')
    a, b, ckt = int(m.group(1)), int(m.group(2)), m.group(3)
    return (a, b) if ckt is None else (a, b, ckt)


def _circuit(name: str, value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (str, int)) or not str(value).strip():
        raise ScenarioError(f'{name} must be a circuit id (a non-empty string), got {value!r}')
    return str(value).strip()


def _line_spec(name: str, value: Any) -> LineSpec:
    """(from, to) or (from, to, circuit) from a tuple/list or from 'F-T[:CKT]' text."""
    if isinstance(value, str):
        try:
            spec = parse_line(value)
        except ScenarioError as exc:
            raise ScenarioError(f'{name}: {exc}') from None
        if spec is None:
            raise ScenarioError(f'{name} must be a line ({_LINE_FORM}), got {value!r}')
        return spec
    try:
        tl = tuple(value)
    except TypeError:
        tl = ()
    if len(tl) not in (2, 3):
        raise ScenarioError(f'{name} must be (from, to) or (from, to, circuit), got {value!r}')
    a, b = _bus(f'{name}[0]', tl[0]), _bus(f'{name}[1]', tl[1])
    ckt = _circuit(f'{name}[2]', tl[2]) if len(tl) == 3 else None
    return (a, b) if ckt is None else (a, b, ckt)


def line_key(a: int, b: int, circuit: str | None = None) -> tuple:
    """The normalized key of a line: (min, max), or (min, max, circuit) with a circuit id."""
    lo, hi = (a, b) if a <= b else (b, a)
    return (lo, hi) if circuit is None else (lo, hi, circuit)


def require_no_circuit(where: str, circuit: str | None, network: str) -> None:
    """For networks without circuit ids: circuit None or '1' is the line; others are refused."""
    if circuit not in (None, '1'):
        raise ScenarioError(f'{where}: circuit {circuit!r}: {network} has no parallel circuits '
                            "(a line's only circuit is '1')")


@dataclass(frozen=True)
class Fault:
    """Bolted three-phase fault at ``bus`` from ``t_s`` for ``duration_s``.

    ``trip_line`` = (from, to), or (from, to, circuit), is the line opened when the fault clears
    (None: no line switching); 'F-T[:CKT]' text is accepted too. A fault on a generator terminal bus
    of the classical model grounds that bus (its internal EMF then feeds the fault through x'd); the
    SMIB classical model treats it as E = 0 (Sec. 3.7).
    """

    bus: int
    t_s: float = 0.0
    duration_s: float = 0.0
    trip_line: LineSpec | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, 'bus', _bus('Fault.bus', self.bus))
        object.__setattr__(self, 't_s', _finite('Fault.t_s', self.t_s, min_value=0.0))
        object.__setattr__(self, 'duration_s',
                           _finite('Fault.duration_s', self.duration_s, min_value=0.0))
        if self.trip_line is not None:
            object.__setattr__(self, 'trip_line', _line_spec('Fault.trip_line', self.trip_line))

    @classmethod
    def cycles(cls, bus: int, n_cycles: float, t_s: float = 0.0,
               trip_line: LineSpec | None = None, f_hz: float = 60.0) -> 'Fault':
        """A fault lasting ``n_cycles`` periods of the ``f_hz`` system frequency."""
        n = _finite('n_cycles', n_cycles, min_value=0.0)
        f = _finite('f_hz', f_hz, min_value=1e-9)
        return cls(bus=bus, t_s=t_s, duration_s=n / f, trip_line=trip_line)

    @property
    def clear_s(self) -> float:
        return self.t_s + self.duration_s

    @property
    def trip_circuit(self) -> str | None:
        """The circuit id of ``trip_line`` (None when not given)."""
        return None if self.trip_line is None or len(self.trip_line) == 2 else self.trip_line[2]


@dataclass(frozen=True)
class LineTrip:
    """Opening of line from_bus-to_bus (circuit ``circuit``, None: the line) at t_s, no fault."""

    from_bus: int
    to_bus: int
    t_s: float = 0.0
    circuit: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, 'from_bus', _bus('LineTrip.from_bus', self.from_bus))
        object.__setattr__(self, 'to_bus', _bus('LineTrip.to_bus', self.to_bus))
        object.__setattr__(self, 't_s', _finite('LineTrip.t_s', self.t_s, min_value=0.0))
        object.__setattr__(self, 'circuit', _circuit('LineTrip.circuit', self.circuit))


@dataclass(frozen=True)
class VoltageModulation:
    """Infinite-bus voltage V(t) = V0 + a cos(omega (t - t_s)) for t >= t_s (SMIB models)."""

    amplitude_pu: float
    omega_rad_s: float
    t_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, 'amplitude_pu', _finite('VoltageModulation.amplitude_pu',
                                                         self.amplitude_pu))
        object.__setattr__(self, 'omega_rad_s', _finite('VoltageModulation.omega_rad_s',
                                                        self.omega_rad_s))
        object.__setattr__(self, 't_s', _finite('VoltageModulation.t_s', self.t_s, min_value=0.0))

    def value(self, t_s: float) -> float:
        """The increment a cos(omega (t - t_s)) (0 before t_s)."""
        if t_s < self.t_s:
            return 0.0
        return self.amplitude_pu * math.cos(self.omega_rad_s * (t_s - self.t_s))


@dataclass(frozen=True)
class MechanicalPowerModulation:
    """Pm(t) = Pm0 + a cos(omega (t - t_s)) for t >= t_s, on ``machine`` (1-based; None = all)."""

    amplitude_pu: float
    omega_rad_s: float
    machine: int | None = None
    t_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, 'amplitude_pu', _finite('MechanicalPowerModulation.amplitude_pu',
                                                         self.amplitude_pu))
        object.__setattr__(self, 'omega_rad_s', _finite('MechanicalPowerModulation.omega_rad_s',
                                                        self.omega_rad_s))
        if self.machine is not None:
            object.__setattr__(self, 'machine',
                               _bus('MechanicalPowerModulation.machine', self.machine))
        object.__setattr__(self, 't_s', _finite('MechanicalPowerModulation.t_s', self.t_s,
                                                min_value=0.0))

    def value(self, t_s: float) -> float:
        if t_s < self.t_s:
            return 0.0
        return self.amplitude_pu * math.cos(self.omega_rad_s * (t_s - self.t_s))


@dataclass(frozen=True)
class ParameterOverride:
    """Plant parameter override from t = 0 (e.g. name='D', value=-1.91; machine 1-based or None=all).

    Which names a plant accepts is the plant's business; an unknown name raises ScenarioError there.
    """

    name: str
    value: float
    machine: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ScenarioError(f'ParameterOverride.name must be a non-empty string, got {self.name!r}')
        object.__setattr__(self, 'value', _finite(f'ParameterOverride({self.name}).value', self.value))
        if self.machine is not None:
            object.__setattr__(self, 'machine', _bus('ParameterOverride.machine', self.machine))


Event = Union[Fault, LineTrip, VoltageModulation, MechanicalPowerModulation, ParameterOverride]

EVENT_KINDS: dict[str, type] = {
    'fault': Fault,
    'line_trip': LineTrip,
    'voltage_modulation': VoltageModulation,
    'mechanical_power_modulation': MechanicalPowerModulation,
    'parameter_override': ParameterOverride,
}
_KIND_OF = {cls: kind for kind, cls in EVENT_KINDS.items()}


def event_to_dict(event: Event) -> dict:
    """{'kind': ..., field: value, ...}; tuples become lists (YAML friendly)."""
    try:
        kind = _KIND_OF[type(event)]
    except KeyError:
        raise ScenarioError(f'not a scenario event: {event!r}') from None
    d = {'kind': kind}
    for key, value in asdict(event).items():
        if key == 'circuit' and value is None:
            continue            # dicts without circuit ids read as before
        d[key] = list(value) if isinstance(value, tuple) else value
    return d


def event_from_dict(d: dict) -> Event:
    if not isinstance(d, dict) or 'kind' not in d:
        raise ScenarioError(f'an event must be a mapping with a "kind" key, got {d!r}')
    kind = d['kind']
    if kind not in EVENT_KINDS:
        raise ScenarioError(f'unknown event kind {kind!r}; allowed: {sorted(EVENT_KINDS)}')
    cls = EVENT_KINDS[kind]
    allowed = {f.name for f in fields(cls)}
    extra = set(d) - allowed - {'kind'}
    if extra:
        raise ScenarioError(f'{kind} event: unknown field(s) {sorted(extra)}; allowed: {sorted(allowed)}')
    kwargs = {k: v for k, v in d.items() if k != 'kind'}
    if kind == 'fault' and isinstance(kwargs.get('trip_line'), list):
        kwargs['trip_line'] = tuple(kwargs['trip_line'])
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ScenarioError(f'{kind} event: {exc}') from None


@dataclass(frozen=True)
class Scenario:
    """A named list of timed events over ``duration_s`` seconds."""

    events: tuple = ()
    duration_s: float = 10.0
    name: str = ''

    def __post_init__(self) -> None:
        events = tuple(self.events)
        for ev in events:
            if type(ev) not in _KIND_OF:
                raise ScenarioError(f'Scenario.events: not an event: {ev!r}; allowed kinds: '
                                    f'{sorted(EVENT_KINDS)}')
        object.__setattr__(self, 'events', events)
        object.__setattr__(self, 'duration_s', _finite('Scenario.duration_s', self.duration_s,
                                                       min_value=0.0))
        object.__setattr__(self, 'name', str(self.name))

    def to_dict(self) -> dict:
        return {'name': self.name, 'duration_s': self.duration_s,
                'events': [event_to_dict(e) for e in self.events]}

    @classmethod
    def from_dict(cls, d: dict) -> 'Scenario':
        if not isinstance(d, dict):
            raise ScenarioError(f'a scenario must be a mapping, got {type(d).__name__}')
        extra = set(d) - {'name', 'duration_s', 'events'}
        if extra:
            raise ScenarioError(f'scenario: unknown field(s) {sorted(extra)}; '
                                "allowed: ['duration_s', 'events', 'name']")
        events = d.get('events') or []
        if not isinstance(events, (list, tuple)):
            raise ScenarioError('scenario.events must be a list of event mappings')
        return cls(events=tuple(event_from_dict(e) for e in events),
                   duration_s=d.get('duration_s', 10.0), name=d.get('name', ''))

    @classmethod
    def from_options(cls, *, scenario_file: str = '', fault_bus: int = 0, fault_cycles: float = 0.0,
                     fault_at_s: float = 0.0, trip_line: Any = '', duration_s: float = 10.0,
                     f_hz: float = 60.0) -> 'Scenario':
        """The scenario of the simple options shared by the nodes and the scenario runner.

        Parameters
        ----------
        scenario_file : str
            A YAML file in ``Scenario.to_dict`` form; when given it wins over the other options.
        fault_bus : int
            Bus of one bolted three-phase fault; 0 means no disturbance.
        fault_cycles : float
            Fault duration in periods of ``f_hz`` (must be > 0 with a fault).
        fault_at_s : float
            Fault application time (s).
        trip_line : str or sequence or None
            Line opened at clearing, ``'F-T'`` / ``'F-T:CKT'`` (``parse_line``); '' or None: none.
        duration_s : float
            Scenario length (s), > 0.
        f_hz : float
            System frequency for ``fault_cycles``.

        Raises
        ------
        ScenarioError
            A missing or malformed file, or an inconsistent option.
        """
        if scenario_file:
            import yaml

            path = Path(scenario_file)
            if not path.is_file():
                raise ScenarioError(f'scenario file {scenario_file!r} does not exist')
            try:
                data = yaml.safe_load(path.read_text())
            except yaml.YAMLError as exc:
                raise ScenarioError(f'scenario file {scenario_file!r} is not valid YAML: {exc}') \
                    from None
            return cls.from_dict(data)
        if not duration_s > 0:
            raise ScenarioError(f'duration_s must be > 0, got {duration_s}')
        events = ()
        if int(fault_bus) != 0:
            if not fault_cycles > 0:
                raise ScenarioError(f'fault_cycles must be > 0 for a fault at bus {fault_bus}, '
                                    f'got {fault_cycles}')
            trip = parse_line(trip_line) if trip_line is None or isinstance(trip_line, str) \
                else _line_spec('trip_line', trip_line)
            events = (Fault.cycles(int(fault_bus), float(fault_cycles), t_s=float(fault_at_s),
                                   trip_line=trip, f_hz=f_hz),)
        return cls(events=events, duration_s=float(duration_s))

    def of_type(self, cls: type) -> tuple:
        return tuple(e for e in self.events if isinstance(e, cls))

    # ---- network switching ----------------------------------------------------------------
    def _switchings(self) -> list[tuple[float, str, int, int, str | None]]:
        """(t_s, name, bus_from, bus_to, circuit) of every discrete event, in time order (stable
        in event order); the one source of ``switching_events`` and ``topology_timeline``."""
        out: list[tuple[float, str, int, int, str | None]] = []
        for ev in self.events:
            if isinstance(ev, Fault):
                out.append((ev.t_s, 'fault_applied', ev.bus, 0, None))
                out.append((ev.clear_s, 'fault_cleared', ev.bus, 0, None))
                if ev.trip_line is not None:
                    out.append((ev.clear_s, 'line_tripped', ev.trip_line[0], ev.trip_line[1],
                                ev.trip_circuit))
            elif isinstance(ev, LineTrip):
                out.append((ev.t_s, 'line_tripped', ev.from_bus, ev.to_bus, ev.circuit))
        return sorted(out, key=lambda e: e[0])

    def switching_events(self) -> list[tuple[float, str, int, int]]:
        """(t_s, name, bus_from, bus_to) of every discrete event, in time order; names are those of
        the ``grid/events`` contract: fault_applied, fault_cleared (bus_to 0), line_tripped."""
        return [(t, name, a, b) for t, name, a, b, _ in self._switchings()]

    def line_trips(self) -> list[tuple[str, int, int, str | None]]:
        """(where, from, to, circuit) of every line opening (fault ``trip_line``, ``LineTrip``), in
        event order; ``where`` names the event field for a plant's error messages."""
        out: list[tuple[str, int, int, str | None]] = []
        for ev in self.events:
            if isinstance(ev, Fault) and ev.trip_line is not None:
                out.append(('Fault.trip_line', ev.trip_line[0], ev.trip_line[1], ev.trip_circuit))
            elif isinstance(ev, LineTrip):
                out.append(('LineTrip', ev.from_bus, ev.to_bus, ev.circuit))
        return out

    def check_line_trips(self, case, plant: str) -> None:
        """ScenarioError for a line opening the multimachine ``case`` cannot do: no such line, no
        such circuit, or a circuit that carries a TCSC (``plant`` names who refuses it)."""
        tlines = {t.circuit_key for t in case.tcscs}
        lines = sorted({ln.key for ln in case.lines})
        for where, a, b, circuit in self.line_trips():
            what = f'{a}-{b}' if circuit is None else f'{a}-{b}:{circuit}'
            if not case.circuits(a, b):
                raise ScenarioError(f'{where}: trip of line {what}: no such line in {case.name}; '
                                    f'lines: {lines}')
            try:
                keys = case.circuit_keys((a, b) if circuit is None else (a, b, circuit))
            except ValueError:
                raise ScenarioError(f'{where}: trip of line {what}: {case.name} has no circuit '
                                    f'{circuit!r} between {a} and {b}; circuits: '
                                    f'{[ln.ckt for ln in case.circuits(a, b)]}') from None
            if tlines & set(keys):
                raise ScenarioError(f'{where}: line {what} carries a TCSC; tripping it is not '
                                    f'supported by the {plant}')

    def topology_timeline(self) -> list[tuple[float, 'Topology']]:
        """The piecewise-constant network topology of the scenario.

        Returns
        -------
        list of (t_s, Topology)
            In increasing time; each topology holds from its time until the next entry's. The first
            entry, at t = -inf, is the pre-event network (the one of sample 0); an entry follows at
            every instant where the topology changes (events at equal times are applied together).

        Notes
        -----
        Faults are counted per bus, so overlapping faults on one bus keep it grounded until the
        last clears, and a zero-length fault grounds nothing (its ``trip_line`` still opens at
        clearing). A tripped line stays out (a second trip of it changes nothing).
        """
        count: dict[int, int] = {}
        out: set[tuple] = set()
        timeline: list[tuple[float, Topology]] = [(-math.inf, Topology())]
        sw = self._switchings()
        i = 0
        while i < len(sw):
            t = sw[i][0]
            while i < len(sw) and sw[i][0] == t:
                _, name, a, b, ckt = sw[i]
                i += 1
                if name == 'line_tripped':
                    out.add(line_key(a, b, ckt))
                    continue
                count[a] = count.get(a, 0) + (1 if name == 'fault_applied' else -1)
            topo = Topology(frozenset(bus for bus, n in count.items() if n > 0), frozenset(out))
            if topo != timeline[-1][1]:
                timeline.append((t, topo))
        return timeline

    def topology_at(self, t_s: float) -> 'Topology':
        """The topology in force at ``t_s`` (a change at exactly ``t_s`` counts)."""
        timeline = self.topology_timeline()
        i = bisect.bisect_right([te for te, _ in timeline], t_s) - 1
        return timeline[max(i, 0)][1]

    def lines_out_at_end(self) -> tuple[tuple, ...]:
        """Lines out of service once every event has happened (fault trip_line, LineTrip), in
        event order: the post-fault topology a controller is designed for (the same lines as the
        last entry of ``topology_timeline``). Each is (from, to) — every circuit between the two
        buses — or (from, to, circuit) when the event named a circuit (the form
        ``build_psp_network(out_of_service=...)`` takes)."""
        return tuple((a, b) if ckt is None else (a, b, ckt)
                     for _, name, a, b, ckt in self._switchings() if name == 'line_tripped')

    def switching_times(self) -> list[float]:
        """Sorted times at which the network topology changes (``topology_timeline``)."""
        return [t for t, _ in self.topology_timeline()[1:]]


@dataclass(frozen=True)
class Topology:
    """The network topology between two switching instants.

    Attributes
    ----------
    faulted : frozenset of int
        Buses grounded by a bolted three-phase fault.
    lines_out : frozenset of tuple
        Lines out of service, as ``line_key`` (from, to) normalized to (min, max), or
        (min, max, circuit) when the event named a circuit.
    """

    faulted: frozenset = field(default_factory=frozenset)
    lines_out: frozenset = field(default_factory=frozenset)

    @property
    def fault_on(self) -> bool:
        return bool(self.faulted)
