"""Classical single-machine infinite-bus plant with a series TCSC (Sec. 2.4, Chapter 3).

Deviation form (3.12)-(3.13), with δ and ω deviations from δe and synchronous speed::

    dδ/dt = ωb ω
    dω/dt = (1/M) [Tm - E V sin(δe + δ)(Be + u) - D ω],   Be = 1/(X'd + Xt + Xe - Xce)

u is the incremental series susceptance (u > 0: more compensation), held over each control sample.

Circuit and buses (used for the TCSC bus phasors and fault locations)::

    E∠(δe+δ) --jX'd-- [1] terminal --jXt-- [2] TCSC from --(-jXc)-- [3] TCSC to --jXe-- [4] V∠0

The series reactance is X(u) = 1/(Be + u), so the capacitor reactance is Xc(u) = X'd + Xt + Xe - X(u).
The infinite bus is the angle reference. A fault (at any of the buses 1-4) is represented as E = 0
for its duration (Sec. 3.7); bus phasors during the fault are those of the same circuit with E = 0.

Sample conventions (documented choice):

* ``rel_angles_rad = [δe + δ]``: the absolute rotor angle w.r.t. the infinite bus (the reference);
* ``speeds_pu = [1 + ω]``: rotor speed in p.u. (the infinite bus turns at 1);
* ``tcsc_phasors = [[|V2|, ∠V2, |V3|, ∠V3]]``; ``electrical_power_pu = [E V sin(δe+δ)(Be+u)]``;
* ``machine_ids = (1,)``; ``extra`` holds delta_dev_rad, omega_dev_pu, E_pu, V_pu, Tm_pu, D_pu;
* ``lost_synchronism`` once |δe + δ| > π (the rotor has slipped past the unstable equilibrium
  π - δe and half a turn further; it cannot come back without a pole slip);
* ``fault_on`` is true when the fault is applied at t_k (right-continuous).

Integrators: ``'rk4'`` (default, the reference): classical RK4 with ``substeps`` sub-steps per
sample (default 10, i.e. 1 ms at h = 0.01 s), with the interval split exactly at fault switching
times. ``'euler'``: one forward-Euler step per sample, parameters and fault status evaluated at t_k
(so a fault of duration T covers ceil(T/h) samples: 10 cycles = 0.1667 s become 0.17 s).
``'euler_semi'``: semi-implicit (symplectic) Euler at the sample, ω first then δ with the new ω;
eliminating ω gives exactly the structure of the discrete design model (3.23) (u_k acts on δ_{k+1}),
whereas with forward Euler u_k first acts on δ_{k+2}.
"""
from __future__ import annotations

import bisect
import cmath
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tcsc_sim.case import CaseError, _keys, _num
from tcsc_sim.events import (Fault, LineTrip, MechanicalPowerModulation, ParameterOverride,
                             Scenario, ScenarioError, VoltageModulation)
from tcsc_sim.sample import Sample

__all__ = ['ClassicalSmibCase', 'ClassicalSmibSimulator', 'SmibInputError']

OVERRIDABLE = ('D', 'M', 'E', 'V', 'Tm')
BUSES = (1, 2, 3, 4)


class SmibInputError(ValueError):
    """A command given to the SMIB simulator is malformed (wrong size or not finite)."""


@dataclass(frozen=True)
class ClassicalSmibCase:
    """Data of the Chapter 3 SMIB (Sec 3.7). Reactances in p.u., M in s, angles in rad.

    ``compensation_min``/``compensation_max`` are the TCSC range as fractions of Xe (0-100 % in the
    text), from which u_min = 1/(X'd+Xt+Xe(1-cmin)) - Be and u_max = 1/(X'd+Xt+Xe(1-cmax)) - Be.
    Tm is the equilibrium torque E V Be sin δe unless given.
    """

    name: str
    xd_prime: float
    xt: float
    xe: float
    xc_nominal: float
    M: float
    D: float
    E: float
    V: float
    delta_e_rad: float
    omega_b: float
    compensation_min: float
    compensation_max: float
    Tm: float
    model: str = 'smib_classical'
    description: str = ''

    @property
    def Be(self) -> float:
        return 1.0 / (self.xd_prime + self.xt + self.xe - self.xc_nominal)

    def _u_at(self, compensation: float) -> float:
        return 1.0 / (self.xd_prime + self.xt + self.xe * (1.0 - compensation)) - self.Be

    @property
    def u_min(self) -> float:
        return self._u_at(self.compensation_min)

    @property
    def u_max(self) -> float:
        return self._u_at(self.compensation_max)

    def with_overrides(self, **values: float) -> 'ClassicalSmibCase':
        """A copy with some parameters changed (validated like the YAML)."""
        data = self.to_dict()
        for key, value in values.items():
            section = {'xd_prime': 'network', 'xt': 'network', 'xe': 'network',
                       'xc_nominal': 'network', 'M': 'machine', 'D': 'machine', 'E': 'machine',
                       'delta_e_deg': 'machine', 'Tm': 'machine', 'V': 'infinite_bus'}.get(key)
            if section is None:
                raise CaseError(f'{self.name}: cannot override {key!r}')
            data[section][key] = value
        return ClassicalSmibCase.from_dict(data, f'{self.name} (overridden)')

    def to_dict(self) -> dict:
        return {
            'name': self.name, 'model': self.model, 'description': self.description,
            'omega_b': self.omega_b,
            'network': {'xd_prime': self.xd_prime, 'xt': self.xt, 'xe': self.xe,
                        'xc_nominal': self.xc_nominal},
            'machine': {'M': self.M, 'D': self.D, 'E': self.E,
                        'delta_e_deg': math.degrees(self.delta_e_rad), 'Tm': self.Tm},
            'infinite_bus': {'V': self.V},
            'tcsc': {'compensation_min': self.compensation_min,
                     'compensation_max': self.compensation_max},
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = '<dict>') -> 'ClassicalSmibCase':
        d = _keys(source, 'case', data, {'model', 'network', 'machine', 'infinite_bus', 'tcsc'},
                  {'name', 'description', 'omega_b'})
        if d['model'] != 'smib_classical':
            raise CaseError(f'{source}: model: expected "smib_classical", got {d["model"]!r}')
        net = _keys(source, 'network', d['network'], {'xd_prime', 'xt', 'xe', 'xc_nominal'}, set())
        mach = _keys(source, 'machine', d['machine'], {'M', 'D', 'E', 'delta_e_deg'}, {'Tm'})
        ib = _keys(source, 'infinite_bus', d['infinite_bus'], {'V'}, set())
        tc = _keys(source, 'tcsc', d['tcsc'], {'compensation_min', 'compensation_max'}, set())
        xd = _num(source, 'network.xd_prime', net['xd_prime'], positive=True)
        xt = _num(source, 'network.xt', net['xt'], nonneg=True)
        xe = _num(source, 'network.xe', net['xe'], positive=True)
        xc = _num(source, 'network.xc_nominal', net['xc_nominal'], nonneg=True)
        if xd + xt + xe - xc <= 0:
            raise CaseError(f'{source}: network.xc_nominal = {xc} leaves a non-positive series '
                            f'reactance X\'d + Xt + Xe - Xc = {xd + xt + xe - xc}; need > 0')
        M = _num(source, 'machine.M', mach['M'], positive=True)
        D = _num(source, 'machine.D', mach['D'])
        E = _num(source, 'machine.E', mach['E'], positive=True)
        de_deg = _num(source, 'machine.delta_e_deg', mach['delta_e_deg'])
        if not -90.0 < de_deg < 90.0:
            raise CaseError(f'{source}: machine.delta_e_deg = {de_deg} must be in (-90, 90) '
                            '(a stable equilibrium)')
        V = _num(source, 'infinite_bus.V', ib['V'], positive=True)
        cmin = _num(source, 'tcsc.compensation_min', tc['compensation_min'])
        cmax = _num(source, 'tcsc.compensation_max', tc['compensation_max'])
        cnom = xc / xe
        if not cmin <= cnom <= cmax:
            raise CaseError(f'{source}: tcsc: the nominal compensation Xc/Xe = {cnom} must lie in '
                            f'[compensation_min, compensation_max] = [{cmin}, {cmax}]')
        if cmin >= cmax:
            raise CaseError(f'{source}: tcsc.compensation_min = {cmin} must be < '
                            f'compensation_max = {cmax}')
        if xd + xt + xe * (1.0 - cmax) <= 0:
            raise CaseError(f'{source}: tcsc.compensation_max = {cmax} makes the series reactance '
                            'non-positive (resonance); lower it')
        wb = _num(source, 'omega_b', d.get('omega_b', 377.0), positive=True)
        Be = 1.0 / (xd + xt + xe - xc)
        de = math.radians(de_deg)
        Tm_eq = E * V * Be * math.sin(de)
        Tm = _num(source, 'machine.Tm', mach['Tm']) if mach.get('Tm') is not None else Tm_eq
        return cls(name=str(d.get('name', 'smib_classical')), xd_prime=xd, xt=xt, xe=xe,
                   xc_nominal=xc, M=M, D=D, E=E, V=V, delta_e_rad=de, omega_b=wb,
                   compensation_min=cmin, compensation_max=cmax, Tm=Tm,
                   description=str(d.get('description', '')))

    def make_simulator(self, scenario: Scenario | None = None, h_s: float = 0.01,
                       **options: Any) -> 'ClassicalSmibSimulator':
        return ClassicalSmibSimulator(self, scenario, h_s=h_s, **options)


@dataclass
class _PlantParams:
    D: float
    M: float
    E: float
    V: float
    Tm: float


class ClassicalSmibSimulator:
    """Step API over the classical SMIB (Simulator protocol of tcsc_sim.simulator)."""

    n_tcsc = 1
    machine_ids = (1,)

    def __init__(self, case: ClassicalSmibCase, scenario: Scenario | None = None,
                 h_s: float = 0.01, integrator: str = 'rk4', substeps: int = 10,
                 slip_limit_rad: float = math.pi) -> None:
        if not isinstance(case, ClassicalSmibCase):
            raise CaseError(f'ClassicalSmibSimulator needs a ClassicalSmibCase, got {type(case).__name__}')
        if not (isinstance(h_s, (int, float)) and math.isfinite(h_s) and h_s > 0):
            raise ValueError(f'h_s must be a positive number of seconds, got {h_s!r}')
        if integrator not in ('rk4', 'accurate', 'euler', 'euler_semi'):
            raise ValueError("integrator must be 'rk4' (alias 'accurate'), 'euler' or 'euler_semi', "
                             f'got {integrator!r}')
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f'substeps must be an integer >= 1, got {substeps!r}')
        self.case = case
        self.scenario = scenario if scenario is not None else Scenario()
        self.h_s = float(h_s)
        self.integrator = 'rk4' if integrator == 'accurate' else integrator
        self.substeps = substeps
        self.slip_limit_rad = float(slip_limit_rad)
        self.u_min = np.array([case.u_min])
        self.u_max = np.array([case.u_max])
        #: added to the equilibrium rotor angle at reset (round-off ensembles, tcsc_sim.routines.ensemble)
        self.angle_offset_rad = np.zeros(1)
        self._faults: list[Fault] = []
        self._vmods: list[VoltageModulation] = []
        self._pmods: list[MechanicalPowerModulation] = []
        params = _PlantParams(D=case.D, M=case.M, E=case.E, V=case.V, Tm=case.Tm)
        for ev in self.scenario.events:
            if isinstance(ev, Fault):
                if ev.bus not in BUSES:
                    raise ScenarioError(f'Fault.bus = {ev.bus}: the SMIB has buses {BUSES}')
                if ev.trip_line is not None:
                    raise ScenarioError('Fault.trip_line: the SMIB has a single line; tripping it '
                                        'islands the machine (not supported)')
                self._faults.append(ev)
            elif isinstance(ev, LineTrip):
                raise ScenarioError('LineTrip: the SMIB has a single line (not supported)')
            elif isinstance(ev, VoltageModulation):
                self._vmods.append(ev)
            elif isinstance(ev, MechanicalPowerModulation):
                if ev.machine not in (None, 1):
                    raise ScenarioError(f'MechanicalPowerModulation.machine = {ev.machine}: the '
                                        'SMIB has machine 1 only')
                self._pmods.append(ev)
            elif isinstance(ev, ParameterOverride):
                if ev.name not in OVERRIDABLE:
                    raise ScenarioError(f'ParameterOverride.name = {ev.name!r}; the SMIB plant '
                                        f'accepts {list(OVERRIDABLE)}')
                if ev.machine not in (None, 1):
                    raise ScenarioError(f'ParameterOverride.machine = {ev.machine}: machine 1 only')
                if ev.name == 'M' and ev.value <= 0:
                    raise ScenarioError(f'ParameterOverride(M) = {ev.value} must be > 0')
                setattr(params, ev.name, ev.value)
        self.params = params
        timeline = self.scenario.topology_timeline()
        self._switch_times = [t for t, _ in timeline[1:]]
        self._fault_epochs = [topo.fault_on for _, topo in timeline]
        self.reset()

    # ---------------------------------------------------------------- time-varying data
    def fault_on(self, t: float) -> bool:
        """A fault is on at t (right-continuous: a fault applied at t is on, one cleared at t off)."""
        return self._fault_epochs[bisect.bisect_right(self._switch_times, t)]

    def _E(self, t: float) -> float:
        return 0.0 if self.fault_on(t) else self.params.E

    def _V(self, t: float) -> float:
        v = self.params.V
        for m in self._vmods:
            v += m.value(t)
        return v

    def _Tm(self, t: float) -> float:
        tm = self.params.Tm
        for m in self._pmods:
            tm += m.value(t)
        return tm

    # ---------------------------------------------------------------- dynamics
    def _rhs(self, t: float, delta: float, omega: float, u: float, E: float) -> tuple[float, float]:
        """(3.12)-(3.13); E passed in so a sub-interval with constant fault status uses one value."""
        p = self.params
        V = self._V(t) if self._vmods else p.V
        Tm = self._Tm(t) if self._pmods else p.Tm
        pe = E * V * math.sin(self.case.delta_e_rad + delta) * (self.case.Be + u)
        return self.case.omega_b * omega, (Tm - pe - p.D * omega) / p.M

    def _rk4(self, t0: float, t1: float, n: int, x: tuple[float, float], u: float,
             E: float) -> tuple[float, float]:
        d, w = x
        hh = (t1 - t0) / n
        f = self._rhs
        t = t0
        for _ in range(n):
            k1d, k1w = f(t, d, w, u, E)
            k2d, k2w = f(t + 0.5 * hh, d + 0.5 * hh * k1d, w + 0.5 * hh * k1w, u, E)
            k3d, k3w = f(t + 0.5 * hh, d + 0.5 * hh * k2d, w + 0.5 * hh * k2w, u, E)
            k4d, k4w = f(t + hh, d + hh * k3d, w + hh * k3w, u, E)
            d += hh / 6.0 * (k1d + 2.0 * k2d + 2.0 * k3d + k4d)
            w += hh / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
            t += hh
        return d, w

    def _advance(self, u: float) -> None:
        t0 = self.t_s
        t1 = (self.k + 1) * self.h_s
        x = (self.delta, self.omega)
        if self.integrator == 'euler':
            dd, dw = self._rhs(t0, x[0], x[1], u, self._E(t0))
            x = (x[0] + self.h_s * dd, x[1] + self.h_s * dw)
        elif self.integrator == 'euler_semi':
            _, dw = self._rhs(t0, x[0], x[1], u, self._E(t0))
            w1 = x[1] + self.h_s * dw
            x = (x[0] + self.h_s * self.case.omega_b * w1, w1)
        else:
            cuts = [t0] + [s for s in self._switch_times if t0 < s < t1 - 1e-12] + [t1]
            for a, b in zip(cuts[:-1], cuts[1:]):
                n = max(1, math.ceil(self.substeps * (b - a) / self.h_s - 1e-9))
                x = self._rk4(a, b, n, x, u, self._E(a))
        self.delta, self.omega = x
        self.k += 1
        self.t_s = self.k * self.h_s

    # ---------------------------------------------------------------- circuit
    def bus_phasors(self, delta: float, u: float, E: float, V: float) -> np.ndarray:
        """Complex voltages of buses 1-4 (infinite bus = angle reference)."""
        c = self.case
        X = 1.0 / (c.Be + u)
        e = cmath.rect(E, c.delta_e_rad + delta)
        i = (e - V) / (1j * X)
        v1 = e - 1j * c.xd_prime * i
        v2 = v1 - 1j * c.xt * i
        v4 = complex(V, 0.0)
        v3 = v4 + 1j * c.xe * i
        return np.array([v1, v2, v3, v4])

    def _sample(self) -> Sample:
        t = self.t_s
        E, V = self._E(t), self._V(t)
        u = float(self.u_held[0])
        abs_angle = self.case.delta_e_rad + self.delta
        if not self.lost_synchronism and abs(abs_angle) > self.slip_limit_rad:
            self.lost_synchronism = True
            self.lost_synchronism_at_s = t
        v = self.bus_phasors(self.delta, u, E, V)
        phasors = np.array([[abs(v[1]), cmath.phase(v[1]), abs(v[2]), cmath.phase(v[2])]])
        pe = E * V * math.sin(abs_angle) * (self.case.Be + u)
        return Sample(k=self.k, t_s=t, rel_angles_rad=np.array([abs_angle]),
                      speeds_pu=np.array([1.0 + self.omega]), tcsc_phasors=phasors,
                      u_pu=self.u_held.copy(), electrical_power_pu=np.array([pe]),
                      lost_synchronism=self.lost_synchronism, fault_on=self.fault_on(t),
                      extra={'delta_dev_rad': self.delta, 'omega_dev_pu': self.omega,
                             'E_pu': E, 'V_pu': V, 'Tm_pu': self._Tm(t), 'D_pu': self.params.D})

    # ---------------------------------------------------------------- protocol
    def reset(self) -> Sample:
        """Back to the equilibrium (δ = ω = 0) at t = 0, k = 0."""
        self.k = 0
        self.t_s = 0.0
        self.delta = float(self.angle_offset_rad[0])
        self.omega = 0.0
        self.u_held = np.zeros(1)
        self.clamped_commands = 0
        self.lost_synchronism = False
        self.lost_synchronism_at_s: float | None = None
        return self._sample()

    def step(self, u) -> Sample:
        """Hold u (clamped to [u_min, u_max]) over one sample and return the next Sample."""
        arr = np.asarray(u, dtype=float).reshape(-1) if np.ndim(u) <= 1 else None
        if arr is None or arr.size != 1:
            raise SmibInputError(f'the SMIB has one TCSC: u must have 1 element, got shape {np.shape(u)}')
        val = float(arr[0])
        if not math.isfinite(val):
            raise SmibInputError(f'u must be finite, got {val!r}')
        clamped = min(max(val, self.case.u_min), self.case.u_max)
        if clamped != val:
            self.clamped_commands += 1
        self.u_held = np.array([clamped])
        self._advance(clamped)
        return self._sample()

    @property
    def stable(self) -> bool:
        return not self.lost_synchronism


def load_chapter3_case() -> ClassicalSmibCase:
    """The built-in Chapter 3 case (convenience wrapper around tcsc_sim.case.load_case)."""
    from tcsc_sim.case import load_case

    case = load_case('smib_classical')
    if not isinstance(case, ClassicalSmibCase):
        raise CaseError(f'built-in smib_classical loaded as {type(case).__name__}')
    return case

