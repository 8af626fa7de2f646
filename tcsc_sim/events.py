"""Disturbances as data: a scenario is a tuple of timed events (SPEC §1, issue 3 item 5).

Times are seconds from the scenario start (t = 0); control sample k is at t = k*h. Every event is a
frozen dataclass with a ``kind`` tag in its dict form so that a scenario round-trips through YAML or
ROS parameters (``Scenario.to_dict`` / ``Scenario.from_dict``).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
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


@dataclass(frozen=True)
class Fault:
    """Bolted three-phase fault at ``bus`` from ``t_s`` for ``duration_s``.

    ``trip_line`` = (from, to) is the line opened when the fault clears (None: no line switching).
    A fault on a generator terminal bus of the classical model grounds that bus (its internal EMF then
    feeds the fault through x'd); the SMIB classical model treats it as E = 0 (SPEC §3).
    """

    bus: int
    t_s: float = 0.0
    duration_s: float = 0.0
    trip_line: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, 'bus', _bus('Fault.bus', self.bus))
        object.__setattr__(self, 't_s', _finite('Fault.t_s', self.t_s, min_value=0.0))
        object.__setattr__(self, 'duration_s',
                           _finite('Fault.duration_s', self.duration_s, min_value=0.0))
        if self.trip_line is not None:
            tl = tuple(self.trip_line)
            if len(tl) != 2:
                raise ScenarioError(f'Fault.trip_line must be (from, to), got {self.trip_line!r}')
            object.__setattr__(self, 'trip_line', (_bus('Fault.trip_line[0]', tl[0]),
                                                   _bus('Fault.trip_line[1]', tl[1])))

    @classmethod
    def cycles(cls, bus: int, n_cycles: float, t_s: float = 0.0,
               trip_line: tuple[int, int] | None = None, f_hz: float = 60.0) -> 'Fault':
        """A fault lasting ``n_cycles`` periods of the ``f_hz`` system frequency."""
        n = _finite('n_cycles', n_cycles, min_value=0.0)
        f = _finite('f_hz', f_hz, min_value=1e-9)
        return cls(bus=bus, t_s=t_s, duration_s=n / f, trip_line=trip_line)

    @property
    def clear_s(self) -> float:
        return self.t_s + self.duration_s


@dataclass(frozen=True)
class LineTrip:
    """Opening of line from_bus-to_bus at t_s (without a fault)."""

    from_bus: int
    to_bus: int
    t_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, 'from_bus', _bus('LineTrip.from_bus', self.from_bus))
        object.__setattr__(self, 'to_bus', _bus('LineTrip.to_bus', self.to_bus))
        object.__setattr__(self, 't_s', _finite('LineTrip.t_s', self.t_s, min_value=0.0))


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
    if kind == 'fault' and kwargs.get('trip_line') is not None:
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

    def of_type(self, cls: type) -> tuple:
        return tuple(e for e in self.events if isinstance(e, cls))

    def switching_events(self) -> list[tuple[float, str, int, int]]:
        """(t_s, name, bus_from, bus_to) of every discrete event, in time order; names are those of
        the ``grid/events`` contract: fault_applied, fault_cleared (bus_to 0), line_tripped."""
        out: list[tuple[float, str, int, int]] = []
        for ev in self.events:
            if isinstance(ev, Fault):
                out.append((ev.t_s, 'fault_applied', ev.bus, 0))
                out.append((ev.clear_s, 'fault_cleared', ev.bus, 0))
                if ev.trip_line is not None:
                    out.append((ev.clear_s, 'line_tripped', ev.trip_line[0], ev.trip_line[1]))
            elif isinstance(ev, LineTrip):
                out.append((ev.t_s, 'line_tripped', ev.from_bus, ev.to_bus))
        return sorted(out, key=lambda e: e[0])

    def lines_out_at_end(self) -> tuple[tuple[int, int], ...]:
        """Lines out of service once every event has happened (fault trip_line, LineTrip), as
        (from, to) in event order: the post-fault topology a controller is designed for."""
        return tuple((a, b) for _, name, a, b in self.switching_events() if name == 'line_tripped')

    def switching_times(self) -> list[float]:
        """Sorted times at which the network topology changes (fault on/off, line trips)."""
        times: set[float] = set()
        for e in self.events:
            if isinstance(e, Fault):
                times.add(e.t_s)
                times.add(e.clear_s)
            elif isinstance(e, LineTrip):
                times.add(e.t_s)
        return sorted(times)
