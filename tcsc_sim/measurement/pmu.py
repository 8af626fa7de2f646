"""PMU measurements of the classical multimachine plant (issue 18, item 1): placement, frames, errors.

What a phasor measurement unit at bus b reports at each reporting instant t_n (C37.118.1):

* the bus voltage phasor V_b = |V_b| ∠θ_b, the angle against the *synchronously rotating
  reference* (the frame in which the plant integrates its absolute rotor angles, rotating at
  omega_b), **not** relative to machine 1;
* frequency f = f_hz (1 + θ̇_b / omega_b) and ROCOF = f_hz θ̈_b / omega_b (instantaneous values of
  the measurand, computed from the plant state — speeds and accelerations — not by differencing);
* the current phasors of the branch circuits it meters (current leaving b into the circuit,
  charging and end shunts included, the TCSC's j u included on its circuit) and of the generators
  it meters (the machine's current injected into b, I = (E∠δ - V_b) / (j x'd)).

The values come from the plant's state through the network algebra of the topology and command
in force at t_n: ``FullNetwork`` solves the whole augmented network (internal nodes behind j x'd,
every bus, loads as the plant's constant admittances, faulted buses grounded, tripped circuits
out, TCSC k adding j u_k to the series admittance of its circuit, (2.62)) — the network the PSP
reduction of ``tcsc_sim.grid.network`` eliminates exactly, so the TCSC-bus phasors and the
electrical powers agree with the plant's ``Sample`` to round-off (test_pmu.py checks it). It is
valid for plants with ``transconductances=True`` (the default): the G = 0 plant has no full-network
counterpart and is refused.

Plant attributes used (public unless noted): ``case``, ``scenario`` (its topology timeline),
``h_s``, ``state`` (absolute angles, speeds), ``E``, ``M``, ``D``, ``Pm0``, ``op``
(``tcsc_sim.grid.network.OperatingPoint``: the load admittances), ``omega_b``,
``transconductances``, ``topology(t)``; ``_pm_of_t`` (internal, only when the scenario modulates
Pm). The topology in force at a sample is the left limit, found with the plant's own rule
(``left_limit_topology``): a plant accessor ``topology_in_force`` would make this exact by
construction.

Reporting rate: ``rate_fps`` frames per second (default one per control sample); the reporting
instants t_n = n / rate_fps must be control-sample instants (the plant state exists only there),
i.e. rate_fps = (1 / h) / m for an integer m (60, 30, 20, 15, 12, 10 fps at h = 1/60 s).
Timestamps are the measurement instants.

Error model (seeded, off by default): ``PmuErrorModel`` per C37.118.1 class P or M (``C37118_LIMITS``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Sequence

import numpy as np

from tcsc_sim.events import parse_line
from tcsc_sim.sample import Sample

_TIME_TOL = 1e-9      # the plant's tolerance for switching instants at an interval end


# ---------------------------------------------------------------------------------- placement
@dataclass(frozen=True)
class PmuSpec:
    """One PMU: its bus and the currents it meters.

    Attributes
    ----------
    name : str
        Identifier (unique within a placement), e.g. ``'pmu3'``.
    bus : int
        Bus number whose voltage it measures.
    branches : tuple of (int, int, str)
        Circuits (min bus, max bus, ckt) incident to ``bus`` whose current leaving ``bus`` it meters.
    generators : tuple of int
        Machine numbers (1-based, case order) connected at ``bus`` whose current it meters.
    """

    name: str
    bus: int
    branches: tuple[tuple[int, int, str], ...] = ()
    generators: tuple[int, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {'name': self.name, 'bus': self.bus,
                'branches': [f'{a}-{b}:{c}' for a, b, c in self.branches],
                'generators': list(self.generators)}


@dataclass(frozen=True)
class PmuPlacement:
    """Which buses carry a PMU and which currents each meters (case data, as a plain mapping)."""

    pmus: tuple[PmuSpec, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.pmus)

    def by_name(self) -> dict[str, PmuSpec]:
        return {p.name: p for p in self.pmus}

    def without(self, *names: str) -> 'PmuPlacement':
        return PmuPlacement(tuple(p for p in self.pmus if p.name not in names))

    def to_dict(self) -> dict[str, Any]:
        return {'pmus': [p.to_dict() for p in self.pmus]}

    @classmethod
    def from_dict(cls, data: dict[str, Any] | Sequence[dict[str, Any]], case) -> 'PmuPlacement':
        """From ``{'pmus': [{bus, name?, branches: ['F-T[:CKT]', ...], generators: [i, ...]}]}``
        (or the bare list); branches are resolved against ``case`` (F-T without a circuit: every
        circuit between F and T)."""
        rows = data.get('pmus', []) if isinstance(data, dict) else list(data)
        pmus = []
        for r in rows:
            bus = int(r['bus'])
            br: list[tuple[int, int, str]] = []
            for text in r.get('branches', ()):
                spec = parse_line(text) if isinstance(text, str) else tuple(text)
                br.extend(case.circuit_keys(spec))
            pmus.append(PmuSpec(str(r.get('name', f'pmu{bus}')), bus, tuple(br),
                                tuple(int(g) for g in r.get('generators', ()))))
        out = cls(tuple(pmus))
        out.validate(case)
        return out

    def validate(self, case) -> None:
        """ValueError naming the PMU for a bus, circuit or generator the case does not have."""
        buses = set(case.bus_numbers)
        if len(set(self.names)) != len(self.names):
            raise ValueError(f'PMU names must be unique, got {list(self.names)}')
        keys = {ln.circuit_key for ln in case.lines}
        for p in self.pmus:
            if p.bus not in buses:
                raise ValueError(f'{p.name}: bus {p.bus} is not a bus of {case.name}')
            for key in p.branches:
                if key not in keys or p.bus not in key[:2]:
                    raise ValueError(f'{p.name}: circuit {key} is not a circuit at bus {p.bus}')
            for g in p.generators:
                if not 1 <= g <= case.n_gen or case.generators[g - 1].bus != p.bus:
                    raise ValueError(f'{p.name}: machine {g} is not connected at bus {p.bus}')


def _circuits_at(case, bus: int) -> tuple[tuple[int, int, str], ...]:
    return tuple(ln.circuit_key for ln in case.lines if bus in (ln.from_bus, ln.to_bus))


def terminal_placement(case, *, all_branches: bool = False) -> PmuPlacement:
    """A PMU at every generator terminal metering the generator current (and, with
    ``all_branches``, every circuit at the bus)."""
    by_bus: dict[int, list[int]] = {}
    for i, g in enumerate(case.generators):
        by_bus.setdefault(g.bus, []).append(i + 1)
    return PmuPlacement(tuple(
        PmuSpec(f'pmu{b}', b, _circuits_at(case, b) if all_branches else (), tuple(gens))
        for b, gens in by_bus.items()))


def tcsc_placement(case, *, all_branches: bool = False) -> PmuPlacement:
    """A PMU at both buses of every TCSC circuit metering the TCSC circuit's current (and, with
    ``all_branches``, every circuit at the bus); no generator current."""
    br: dict[int, list[tuple[int, int, str]]] = {}
    for t in case.tcscs:
        for b in t.line:
            lst = br.setdefault(b, [])
            for key in (_circuits_at(case, b) if all_branches else (t.circuit_key,)):
                if key not in lst:
                    lst.append(key)
    return PmuPlacement(tuple(PmuSpec(f'pmu{b}', b, tuple(keys), ()) for b, keys in br.items()))


def default_placement(case) -> PmuPlacement:
    """The case's own placement (its ``pmus:`` rows) when it has one; else generator terminals
    (generator current metered) and the TCSC buses (TCSC circuit current metered), merged per bus,
    in bus order of first appearance (generators first). Four-machine case: PMUs at buses 1, 2,
    3 (gen 3 + circuit 3-7), 4 and 7."""
    if getattr(case, 'pmus', None):
        return PmuPlacement.from_dict(case.pmus, case)
    merged: dict[int, PmuSpec] = {}
    for p in terminal_placement(case).pmus + tcsc_placement(case).pmus:
        q = merged.get(p.bus)
        if q is None:
            merged[p.bus] = p
        else:
            merged[p.bus] = replace(q, branches=tuple(dict.fromkeys(q.branches + p.branches)),
                                    generators=tuple(dict.fromkeys(q.generators + p.generators)))
    return PmuPlacement(tuple(merged.values()))


# ---------------------------------------------------------------------------------- frames
@dataclass(frozen=True)
class CurrentPhasor:
    """A metered current: ``kind`` 'branch' (key = circuit (min, max, ckt), current leaving the
    PMU's bus) or 'generator' (key = (machine number,), current injected into the bus)."""

    kind: str
    key: tuple
    magnitude_pu: float
    angle_rad: float

    @property
    def phasor(self) -> complex:
        return self.magnitude_pu * complex(math.cos(self.angle_rad), math.sin(self.angle_rad))

    @property
    def label(self) -> str:
        if self.kind == 'generator':
            return f'gen{self.key[0]}'
        a, b, c = self.key
        return f'{a}-{b}:{c}'


@dataclass(frozen=True)
class PmuFrame:
    """One PMU's data at one reporting instant (C37.118 data-frame block, in engineering units).

    ``t_s``: the measurement instant (the time tag); ``seq``: frame number n (t_s = n / rate);
    ``data_valid`` / ``sync``: STAT bit 15 clear (data valid) and bit 13 clear (in sync).
    Angles in rad against the synchronously rotating reference, wrapped to (-pi, pi].
    A bus at zero voltage (grounded by a fault) reports |V| = 0, angle 0, f = f_hz, ROCOF = 0.
    """

    pmu: str
    bus: int
    t_s: float
    seq: int
    v_pu: float
    v_angle_rad: float
    freq_hz: float
    rocof_hz_s: float
    currents: tuple[CurrentPhasor, ...] = ()
    data_valid: bool = True
    sync: bool = True

    @property
    def voltage(self) -> complex:
        return self.v_pu * complex(math.cos(self.v_angle_rad), math.sin(self.v_angle_rad))

    def current(self, kind: str, key: tuple) -> complex | None:
        for c in self.currents:
            if c.kind == kind and c.key == tuple(key):
                return c.phasor
        return None

    def finite(self) -> bool:
        isf = math.isfinite
        try:
            if not (isf(self.t_s) and isf(self.v_pu) and isf(self.v_angle_rad) and isf(self.freq_hz)
                    and isf(self.rocof_hz_s)):
                return False
            for c in self.currents:
                if not (isf(c.magnitude_pu) and isf(c.angle_rad)):
                    return False
        except TypeError:
            return False
        return True


# ---------------------------------------------------------------------------------- topology
def topology_key(case, topo) -> tuple[tuple[int, ...], tuple[tuple[int, int, str], ...]]:
    """(faulted buses, circuits out) of a ``tcsc_sim.events.Topology``, sorted — the classical
    plant's cache key (a trip without a circuit id opens every circuit between its buses)."""
    out: set[tuple[int, int, str]] = set()
    for key in topo.lines_out:
        out.update(case.circuit_keys(key))
    return tuple(sorted(topo.faulted)), tuple(sorted(out))


def left_limit_topology(case, scenario, t_s: float, h_s: float, *, timeline=None, keys=None):
    """The topology the plant's sample at t_s was computed with: that of the last integration
    segment of [t_s - h, t_s] (the plant's rule: a switching instant within 1e-9 s of an interval
    end does not split it). Returns the ``topology_key`` form. ``timeline`` / ``keys``: the
    scenario's ``topology_timeline()`` and its keys, precomputed (``TopologyClock`` caches them)."""
    if timeline is None:
        timeline = scenario.topology_timeline()
    if keys is None:
        keys = [topology_key(case, tp) for _, tp in timeline]
    t_b = float(t_s)
    if t_b <= _TIME_TOL or len(timeline) == 1:
        return keys[0]
    t_a = t_b - float(h_s)
    last = t_a
    for t, _ in timeline[1:]:
        if t_a + _TIME_TOL < t < t_b - _TIME_TOL:
            last = t
    mid = 0.5 * (last + t_b)
    key = keys[0]
    for (t, _), k in zip(timeline[1:], keys[1:]):
        if t <= mid:
            key = k
        else:
            break
    return key


class TopologyClock:
    """``left_limit_topology`` of one scenario with its timeline computed once."""

    def __init__(self, case, scenario, h_s: float) -> None:
        self.case, self.scenario, self.h_s = case, scenario, float(h_s)
        self.timeline = scenario.topology_timeline()
        self.keys = [topology_key(case, tp) for _, tp in self.timeline]

    def __call__(self, t_s: float):
        return left_limit_topology(self.case, self.scenario, t_s, self.h_s, timeline=self.timeline,
                                   keys=self.keys)


# ---------------------------------------------------------------------------------- network
class FullNetwork:
    """The whole augmented network of a classical case, per topology and TCSC command.

    ``bus_map(topo, u)`` is the (N, nG) matrix W with V = W e (e = E∠δ, case bus order; 0 rows for
    grounded buses). Branch currents from ``branch_current``; generator currents
    I_i = (e_i - V_bus(i)) / (j x'd_i).
    """

    def __init__(self, case, op) -> None:
        from tcsc_sim.grid.network import augmented_admittance
        from tcsc_sim.grid.powerflow import branch_matrix

        self.case = case
        self.op = op
        self.nG = case.n_gen
        self.idx = case.bus_index
        self.N = len(self.idx)
        self._aug = augmented_admittance
        self.xd = np.array([g.xd_prime for g in case.generators], float)
        self.gen_bus_row = np.array([self.idx[g.bus] for g in case.generators], int)
        self._lines = {ln.circuit_key: ln for ln in case.lines}
        self._branch = {key: branch_matrix(case, ln) for key, ln in self._lines.items()}
        self._tcsc_of = {t.circuit_key: k for k, t in enumerate(case.tcscs)}
        self.tcsc_rows = [(self.idx[t.line[0]], self.idx[t.line[1]]) for t in case.tcscs]
        self._base: dict[tuple, tuple] = {}
        self._maps: dict[tuple, np.ndarray] = {}

    def _topo_base(self, topo) -> tuple:
        base = self._base.get(topo)
        if base is None:
            faulted, out = topo
            Y = self._aug(self.case, self.op, out_of_service=out)
            grounded = {self.idx[b] for b in faulted}
            passive = [i for i in range(self.N) if i not in grounded]
            base = (Y, passive, out)
            self._base[topo] = base
        return base

    def bus_map(self, topo, u) -> np.ndarray:
        u = np.asarray(u, float).reshape(len(self.tcsc_rows))
        key = (topo, tuple(u.tolist()))
        W = self._maps.get(key)
        if W is not None:
            return W
        if len(self._maps) > 512:
            self._maps.clear()
        Y, passive, _ = self._topo_base(topo)
        nG = self.nG
        Y = Y.copy()
        for k, (a, b) in enumerate(self.tcsc_rows):
            if u[k] != 0.0:
                ju = 1j * u[k]
                a, b = nG + a, nG + b
                Y[a, a] += ju
                Y[b, b] += ju
                Y[a, b] -= ju
                Y[b, a] -= ju
        p = [nG + i for i in passive]
        Wp = -np.linalg.solve(Y[np.ix_(p, p)], Y[np.ix_(p, list(range(nG)))])
        W = np.zeros((self.N, nG), dtype=complex)
        W[passive] = Wp
        self._maps[key] = W
        return W

    def in_service(self, topo, key) -> bool:
        return key not in topo[1]

    def branch_current(self, topo, u, key, bus: int, V: np.ndarray) -> complex:
        """Current leaving ``bus`` into circuit ``key`` (0 when the circuit is out of service)."""
        if key in topo[1]:
            return 0j
        ln = self._lines[key]
        yff, yft, ytf, ytt = self._branch[key]
        vf, vt = V[self.idx[ln.from_bus]], V[self.idx[ln.to_bus]]
        k = self._tcsc_of.get(key)
        du = 0j if k is None else 1j * float(np.asarray(u).reshape(-1)[k])
        if bus == ln.from_bus:
            return complex(yff * vf + yft * vt + du * (vf - vt))
        return complex(ytf * vf + ytt * vt + du * (vt - vf))

    def generator_currents(self, e: np.ndarray, V: np.ndarray) -> np.ndarray:
        return (e - V[self.gen_bus_row]) / (1j * self.xd)


# ---------------------------------------------------------------------------------- errors
@dataclass(frozen=True)
class ClassLimits:
    """Compliance limits of a PMU class (maxima the error model keeps within)."""

    name: str
    tve: float            # total vector error, fraction (0.01 = 1 %)
    fe_hz: float          # frequency error (Hz)
    rfe_hz_s: float       # ROCOF error (Hz/s)
    source: str = ''


#: IEEE C37.118.1-2011 with amendment C37.118.1a-2014, the limits of the *frequency ramp* test
#: (±1 Hz/s ramp: TVE 1 %, FE 0.01 Hz for both classes; RFE 0.4 Hz/s class P, 0.2 Hz/s class M as
#: amended in 2014) — a post-fault swing is a dynamic condition, and these are the dynamic limits
#: that bound TVE, FE and RFE together. The steady-state limits (TVE 1 %, FE 0.005 Hz, RFE 0.01 Hz/s
#: for the signal-frequency-range test) are available as 'P-steady' / 'M-steady'. Values transcribed
#: from the standard's tables as summarized in the literature (the standard text itself is not in
#: this repository); check against the standard before citing them as normative.
C37118_LIMITS: dict[str, ClassLimits] = {
    'P': ClassLimits('P', 0.01, 0.01, 0.4, 'C37.118.1-2011/1a-2014, frequency ramp, class P'),
    'M': ClassLimits('M', 0.01, 0.01, 0.2, 'C37.118.1-2011/1a-2014, frequency ramp, class M'),
    'P-steady': ClassLimits('P-steady', 0.01, 0.005, 0.01,
                            'C37.118.1-2011/1a-2014, steady state (signal frequency), class P'),
    'M-steady': ClassLimits('M-steady', 0.01, 0.005, 0.01,
                            'C37.118.1-2011/1a-2014, steady state (signal frequency), class M'),
}
PMU_CLASSES = ('none', 'P', 'M')


class PmuErrorModel:
    """Seeded measurement errors within a class's limits.

    Per frame and phasor (voltage and each current) a relative complex error ε, X_meas = X (1 + ε),
    circular complex Gaussian with E|ε|² = (sigma_fraction · TVE_max)², truncated (scaled back) to
    |ε| ≤ TVE_max — so the TVE of every phasor is within the limit and its RMS is about
    sigma_fraction × the limit; frequency and ROCOF errors Gaussian with σ = sigma_fraction × FE_max
    (RFE_max), clipped at the limit. ``sigma_fraction`` 1/3 (default): a compliant PMU whose errors
    reach the limit at 3 σ; ``worst_case=True``: |ε| = TVE_max exactly (random phase) and
    FE, RFE = ± their limits (random sign) in every frame. Independent across frames and PMUs
    (no bias). ``pmu_class`` 'none': no error. The draws are a function of the seed and the frame
    order only.
    """

    def __init__(self, pmu_class: str = 'none', seed: int = 0, *, sigma_fraction: float = 1 / 3,
                 worst_case: bool = False, limits: ClassLimits | None = None) -> None:
        if limits is None:
            if pmu_class not in PMU_CLASSES and pmu_class not in C37118_LIMITS:
                raise ValueError(f"pmu_class must be one of {PMU_CLASSES + tuple(C37118_LIMITS)}, "
                                 f'got {pmu_class!r}')
            limits = None if pmu_class == 'none' else C37118_LIMITS[pmu_class]
        if not (0 < sigma_fraction <= 1):
            raise ValueError(f'sigma_fraction must be in (0, 1], got {sigma_fraction}')
        self.pmu_class = pmu_class if limits is None or limits.name == pmu_class else limits.name
        self.limits = limits
        self.seed = int(seed)
        self.sigma_fraction = float(sigma_fraction)
        self.worst_case = bool(worst_case)
        self.reset()

    @property
    def active(self) -> bool:
        return self.limits is not None

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def _phasor(self, x: complex) -> complex:
        lim = self.limits.tve
        if self.worst_case:
            eps = lim * np.exp(1j * self.rng.uniform(-math.pi, math.pi))
        else:
            s = self.sigma_fraction * lim / math.sqrt(2.0)
            eps = complex(self.rng.normal(0.0, s), self.rng.normal(0.0, s))
            a = abs(eps)
            if a > lim:
                eps *= lim / a
        return x * (1.0 + eps)

    def _scalar(self, lim: float) -> float:
        if self.worst_case:
            return lim if self.rng.random() < 0.5 else -lim
        return float(np.clip(self.rng.normal(0.0, self.sigma_fraction * lim), -lim, lim))

    def apply(self, frame: PmuFrame) -> PmuFrame:
        if self.limits is None:
            return frame
        v = self._phasor(frame.voltage)
        cur = []
        for c in frame.currents:
            x = self._phasor(c.phasor)
            cur.append(CurrentPhasor(c.kind, c.key, abs(x), math.atan2(x.imag, x.real)))
        return replace(frame, v_pu=abs(v), v_angle_rad=math.atan2(v.imag, v.real),
                       freq_hz=frame.freq_hz + self._scalar(self.limits.fe_hz),
                       rocof_hz_s=frame.rocof_hz_s + self._scalar(self.limits.rfe_hz_s),
                       currents=tuple(cur))


def tve(measured: complex, true: complex) -> float:
    """Total vector error |X_meas - X| / |X| (C37.118.1 (3)); 0 for X = X_meas = 0."""
    if true == 0:
        return 0.0 if measured == 0 else math.inf
    return abs(measured - true) / abs(true)


# ---------------------------------------------------------------------------------- the model
def _wrap(a: float) -> float:
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


class PmuModel:
    """PMU frames of a classical multimachine plant (module doc).

    ``frames(sample)``: the frames of the plant's current sample (call it right after the plant
    produced ``sample``, as a controller wrapper in ``run_closed_loop`` does): one per PMU at a
    reporting instant, else an empty list. ``truth(sample)``: the same frames without errors.
    """

    def __init__(self, sim, placement: PmuPlacement | None = None, *, rate_fps: float | None = None,
                 pmu_class: str = 'none', seed: int = 0, error_model: PmuErrorModel | None = None
                 ) -> None:
        if not getattr(sim, 'transconductances', True):
            raise ValueError('PMU frames need the plant network with transconductances (the G = 0 '
                             'design-model plant has no full-network counterpart)')
        self.sim = sim
        self.case = sim.case
        self.placement = default_placement(self.case) if placement is None else placement
        self.placement.validate(self.case)
        self.h_s = float(sim.h_s)
        f_ctrl = 1.0 / self.h_s
        rate = f_ctrl if rate_fps is None else float(rate_fps)
        m = round(f_ctrl / rate) if rate > 0 else 0
        if m < 1 or abs(m * rate * self.h_s - 1.0) > 1e-9:
            allowed = [round(f_ctrl / j, 6) for j in range(1, 13) if f_ctrl / j >= 1.0]
            raise ValueError(f'reporting rate {rate_fps!r} fps: the reporting instants must be control '
                             f'samples (h = {self.h_s:.6g} s); allowed: {allowed}')
        self.rate_fps = rate
        self.decimation = int(m)
        self.f_hz = float(getattr(self.case, 'f_hz', 60.0))
        self.omega_b = float(sim.omega_b)
        self.net = FullNetwork(self.case, sim.op)
        self.errors = error_model if error_model is not None else PmuErrorModel(pmu_class, seed)
        self._pm_mods = bool(getattr(sim, '_pm_mods', ()))
        self._clock: TopologyClock | None = None

    def reset(self) -> None:
        self.errors.reset()

    def is_reporting(self, k: int) -> bool:
        return int(k) % self.decimation == 0

    def topology_at(self, t_s: float):
        if self._clock is None or self._clock.scenario is not self.sim.scenario:
            self._clock = TopologyClock(self.case, self.sim.scenario, self.h_s)
        return self._clock(t_s)

    def frames(self, sample: Sample) -> list[PmuFrame]:
        if not self.is_reporting(sample.k):
            return []
        return [self.errors.apply(f) for f in self.truth(sample)]

    def truth(self, sample: Sample) -> list[PmuFrame]:
        """Error-free frames of the plant's current state at ``sample`` (any sample)."""
        sim = self.sim
        delta, omega = sim.state
        return self.frames_of_state(delta, omega, np.asarray(sample.u_pu, float), sample.t_s,
                                    sample.k // self.decimation)

    def frames_of_state(self, delta, omega, u, t_s: float, seq: int, topo=None) -> list[PmuFrame]:
        sim, net = self.sim, self.net
        if topo is None:
            topo = self.topology_at(t_s)
        delta = np.asarray(delta, float)
        omega = np.asarray(omega, float)
        e = sim.E * np.exp(1j * delta)
        W = net.bus_map(topo, u)
        V = W @ e
        Ig = net.generator_currents(e, V)
        # derivatives of the bus voltages along the motion: V' = W e', V'' = W e''
        ddot = self.omega_b * (omega - 1.0)
        pe = (e * np.conj(Ig)).real
        pm = sim._pm_of_t(t_s) if self._pm_mods else sim.Pm0
        wdot = (pm - pe - sim.D * (omega - 1.0)) / sim.M
        d2 = self.omega_b * wdot
        e1 = 1j * e * ddot
        e2 = 1j * e * d2 - e * ddot ** 2
        V1 = W @ e1
        V2 = W @ e2
        out = []
        idx = net.idx
        for p in self.placement.pmus:
            r = idx[p.bus]
            v = complex(V[r])
            av = abs(v)
            if av > 1e-12:
                q1 = V1[r] / v
                q2 = V2[r] / v
                thd = q1.imag
                thdd = (q2 - q1 * q1).imag
                ang = _wrap(math.atan2(v.imag, v.real))
                f = self.f_hz * (1.0 + thd / self.omega_b)
                rocof = self.f_hz * thdd / self.omega_b
            else:
                av, ang, f, rocof = 0.0, 0.0, self.f_hz, 0.0
            cur = []
            for key in p.branches:
                i = net.branch_current(topo, u, key, p.bus, V)
                cur.append(CurrentPhasor('branch', key, abs(i), math.atan2(i.imag, i.real)))
            for g in p.generators:
                i = complex(Ig[g - 1])
                cur.append(CurrentPhasor('generator', (g,), abs(i), math.atan2(i.imag, i.real)))
            out.append(PmuFrame(p.name, p.bus, float(t_s), int(seq), float(av), float(ang),
                                float(f), float(rocof), tuple(cur)))
        return out

    def bus_voltages(self, sample: Sample) -> np.ndarray:
        """All bus voltages (case bus order) of the plant's current state (checks, truth)."""
        delta, _ = self.sim.state
        e = self.sim.E * np.exp(1j * np.asarray(delta))
        return self.net.bus_map(self.topology_at(sample.t_s), sample.u_pu) @ e
