"""Classical multimachine plant with TCSCs: the Simulator for ``multimachine_classical`` cases.

Model (Sec. 2.5, (2.51)-(2.52)): every machine integrated, the reference included, in absolute angles,
    d delta_i/dt = omega_b (omega_i - 1),  M_i d omega_i/dt = Pm_i - Pe_i - D_i (omega_i - 1),
with Pe from the full network (transconductances and the full Yr1 coupling kept). The printed
(2.51)-(2.52) write the damping as D_i (omega_i - omega_1) with omega_1 = 1 (reference fixed); with
the reference integrated we damp against synchronous speed, which coincides with (2.52) when the
reference does not move and keeps the model physical (documented choice).

Per control interval the command u is held (zero-order hold) and the topology is fixed between
switching instants, so the dynamics are a Kron-reduced classical model with a fixed admittance
Yred(u, topology) = Yr1 - Yr2 Yr4(u)^-1 Yr3 (computed from the PSP partition, cached). Switching
instants inside an interval split it into segments, each integrated with sub-steps of a fixed-step
explicit RK method (RK4 by default).

Faults: a bolted fault grounds its bus (V = 0) between t_s and t_s + duration_s; ``trip_line``
opens that line at clearing: (F, T, CKT) exactly that circuit, (F, T) every circuit between F and T
(a ``LineTrip`` likewise). Measurements at sample k use the network as it was just before t_k
(left limit), so an event at t_k takes effect right after sample k.

Loss of synchronism: the case's region Omega_x, checked at every sample on the non-reference
machines: rel_angle_deg = delta_i - delta_ref within the bounds (Chapter 4: [-150, 50] deg) and
1 + omega_i - omega_ref within speed_pu (Chapter 4: [0.99, 1.01]). Without rel_angle_deg bounds
the angle test is |(delta_i - delta_ref) - (its initial value)| <= 180 deg. The flag is sticky.
"""
from __future__ import annotations

import bisect
import cmath
import math
from typing import TYPE_CHECKING

import numpy as np

from tcsc_sim.events import (Fault, MechanicalPowerModulation, ParameterOverride, Scenario,
                             ScenarioError, Topology, VoltageModulation)
from tcsc_sim.plants.integrators import CompiledClassicalRK, classical_advance, get_tableau
from tcsc_sim.grid.network import (NetworkError, PSPNetwork, build_psp_network, line_admittance_of,
                              operating_conditions)
from tcsc_sim.grid.woodbury import capacitance_matrix, incidence_columns, small_inverse
from tcsc_sim.sample import Sample

if TYPE_CHECKING:
    from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase

PARAMETER_NAMES = ('D', 'M', 'Pm', 'E')
_TIME_TOL = 1e-9
#: up to this many machines the generated plain-Python integrator is faster than the numpy one
#: (bench_real_grids: 4 machines 11 ms against 22 ms per 600 RK6 steps, 10 machines 45 against 23)
_PY_BACKEND_MAX_GEN = 7
#: below this many machines the per-sample outputs (Pe, TCSC bus phasors) are summed in plain
#: complex arithmetic (the four-machine outputs, bit for bit as before); from it on numpy is cheaper
_LIST_OUTPUT_MAX_GEN = 8


class ClassicalMultimachineSimulator:
    """Step API (tcsc_sim.simulator.Simulator) for a classical multimachine case.

    Options:
    * ``substeps``: integration steps per control interval (default 1; an interval split by an
      event gets proportionally many per segment, at least one);
    * ``method``: 'rk6' (default, Butcher's 7-stage 6th order) or 'rk4';
    * ``backend``: 'auto' (plain Python up to 7 machines, else compiled), 'python' or 'compiled';
    * ``transconductances``: True; False zeroes every G of the plant network (design-model
      studies) and takes Pm from that network so that the start is still an equilibrium.
    """

    def __init__(self, case: ClassicalMultimachineCase, scenario: Scenario | None = None, *,
                 h_s: float = 1 / 60, substeps: int = 1, method: str = 'rk6',
                 backend: str = 'auto', transconductances: bool = True) -> None:
        if not (isinstance(h_s, (int, float)) and math.isfinite(h_s) and h_s > 0):
            raise ValueError(f'h_s must be a positive number of seconds, got {h_s!r}')
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f'substeps must be an integer >= 1, got {substeps!r}')
        if backend not in ('auto', 'python', 'compiled'):
            raise ValueError(f"backend must be 'auto', 'python' or 'compiled', got {backend!r}")
        self.case = case
        self.scenario = scenario if scenario is not None else Scenario()
        self.h_s = float(h_s)
        self.substeps = int(substeps)
        self.tableau = get_tableau(method)
        self.transconductances = bool(transconductances)
        self.n_tcsc = len(case.tcscs)
        self.u_min = case.u_min
        self.u_max = case.u_max
        self._umin_l, self._umax_l = self.u_min.tolist(), self.u_max.tolist()
        self.machine_ids = case.machine_ids
        self.ref = case.reference
        self.others = [i for i in range(case.n_gen) if i != self.ref]
        self.omega_b = case.omega_b
        self.op = operating_conditions(case)
        self.E = np.abs(self.op.E)
        self.delta0 = np.angle(self.op.E)
        self.Pm0 = self.op.Pm.copy()
        if not self.transconductances:
            # G = 0 plant: Pm = Pe of that network at the case angles, so the start is an equilibrium
            self.Pm0 = build_psp_network(case, transconductances=False, op=self.op) \
                .electrical_power(self.delta0, np.zeros(self.n_tcsc))
        self.M = np.array([g.M for g in case.generators], dtype=float)
        self.D = np.array([g.D for g in case.generators], dtype=float)
        #: added to the equilibrium rotor angles at reset (round-off ensembles, tcsc_sim.routines.ensemble)
        self.angle_offset_rad = np.zeros(case.n_gen)
        self._apply_overrides()
        self._E_list = self.E.tolist()
        self._flow_keys = [(f'tcsc{k + 1}_p_pu', f'tcsc{k + 1}_q_pu') for k in range(self.n_tcsc)]
        self._validate_scenario()
        n = case.n_gen
        self._pm_mods = self.scenario.of_type(MechanicalPowerModulation)
        if backend == 'auto':
            backend = 'python' if n <= _PY_BACKEND_MAX_GEN else 'compiled'
        if self._pm_mods:
            backend = 'compiled'   # time-varying Pm inside an interval
        self.backend = backend
        if backend == 'python':
            self._advance = classical_advance(n, self.tableau.name)
        else:
            self._stepper = CompiledClassicalRK(self.tableau, self.omega_b, self.E, self.Pm0,
                                                self.D, self.M)
        timeline = self.scenario.topology_timeline()
        self._switch = [t for t, _ in timeline[1:]]
        self._epochs = [self._topo_key(topo) for _, topo in timeline[1:]]
        self._topo_initial = self._topo_key(timeline[0][1])
        self._nets: dict[tuple, PSPNetwork] = {}
        self._yred: dict[tuple, object] = {}
        self._topo_models: dict[tuple, _TopologyModel] = {}
        self._tcsc_y = [complex(line_admittance_of(case, t.line + (t.ckt,))) for t in case.tcscs]
        region = case.stability_region
        self._angle_bounds = None if region.rel_angle_deg is None else \
            (math.radians(region.rel_angle_deg[0]), math.radians(region.rel_angle_deg[1]))
        self._speed_bounds = region.speed_pu
        self.reset()

    # ------------------------------------------------------------------ set-up
    def _apply_overrides(self) -> None:
        for ov in self.scenario.of_type(ParameterOverride):
            if ov.name not in PARAMETER_NAMES:
                raise ScenarioError(f'parameter override {ov.name!r} is not a parameter of the '
                                    f'classical multimachine plant; allowed: {list(PARAMETER_NAMES)}')
            if ov.machine is not None and not 1 <= ov.machine <= self.case.n_gen:
                raise ScenarioError(f'parameter override {ov.name}: machine {ov.machine} not in '
                                    f'1..{self.case.n_gen}')
            sel = slice(None) if ov.machine is None else ov.machine - 1
            target = {'D': self.D, 'M': self.M, 'Pm': self.Pm0, 'E': self.E}[ov.name]
            if ov.name in ('M', 'E') and ov.value <= 0:
                raise ScenarioError(f'parameter override {ov.name} must be > 0, got {ov.value}')
            target[sel] = ov.value

    def _validate_scenario(self) -> None:
        case = self.case
        buses = set(case.bus_numbers)
        for ev in self.scenario.events:
            if isinstance(ev, VoltageModulation):
                raise ScenarioError('voltage_modulation needs an infinite bus; the multimachine '
                                    'classical case has none')
            if isinstance(ev, Fault):
                if ev.bus not in buses:
                    raise ScenarioError(f'fault bus {ev.bus} is not a bus of {case.name}; buses: '
                                        f'{sorted(buses)}')
            if isinstance(ev, MechanicalPowerModulation) and ev.machine is not None \
                    and not 1 <= ev.machine <= case.n_gen:
                raise ScenarioError(f'mechanical_power_modulation machine {ev.machine} not in '
                                    f'1..{case.n_gen}')
        self.scenario.check_line_trips(case, 'classical PSP plant')

    # ------------------------------------------------------------------ topology
    def topology(self, t: float) -> tuple[tuple[int, ...], tuple[tuple[int, int], ...]]:
        """(faulted buses, circuits (min, max, ckt) out of service) in force at time t (inside a segment)."""
        i = bisect.bisect_right(self._switch, t) - 1
        return self._topo_initial if i < 0 else self._epochs[i]

    def _topo_key(self, topo: Topology) -> tuple[tuple[int, ...], tuple[tuple[int, int, str], ...]]:
        """(faulted buses, circuits out of service) of a scenario topology, sorted (the cache key);
        a trip without a circuit id opens every circuit between its buses."""
        out: set[tuple[int, int, str]] = set()
        for key in topo.lines_out:
            out.update(self.case.circuit_keys(key))
        return tuple(sorted(topo.faulted)), tuple(sorted(out))

    def network(self, topo) -> PSPNetwork:
        net = self._nets.get(topo)
        if net is None:
            faulted, out = topo
            try:
                net = build_psp_network(self.case, transconductances=self.transconductances,
                                        faulted_bus=faulted, out_of_service=out, op=self.op)
            except NetworkError as exc:
                raise ScenarioError(f'topology faulted={list(faulted)} out={list(out)}: {exc}') from None
            net.E = self.E
            self._nets[topo] = net
        return net

    def _reduced(self, topo, u: np.ndarray) -> tuple:
        """(integrator parameters, Yred, W) for a topology and a held u, cached per (topo, u)."""
        key = (topo, tuple(u.tolist()))
        val = self._yred.get(key)
        if val is None:
            if len(self._yred) > 256:
                self._yred.clear()
            model = self._topo_models.get(topo)
            if model is None:
                if self.backend == 'python':
                    params = _python_parameters(self.E, self.Pm0, self.D, self.M, self.omega_b)
                else:
                    params = self._stepper.network
                model = _TopologyModel(self.network(topo), self.n_tcsc, params)
                self._topo_models[topo] = model
            val = model.at(u)
            self._yred[key] = val
        return val

    # ------------------------------------------------------------------ dynamics
    def _pm_of_t(self, t: float) -> np.ndarray:
        pm = self.Pm0.copy()
        for mod in self._pm_mods:
            v = mod.value(t)
            if mod.machine is None:
                pm += v
            else:
                pm[mod.machine - 1] += v
        return pm

    def _integrate(self, topo, u: np.ndarray, t0: float, t1: float) -> None:
        n = max(1, math.ceil(self.substeps * (t1 - t0) / self.h_s - 1e-6))
        h = (t1 - t0) / n
        Y = self._reduced(topo, u)[0]
        if self.backend == 'python':
            self._d, self._s = self._advance(self._d, self._s, n, h, Y)
        else:
            self._d, self._s = self._stepper.advance(self._d, self._s, n, h, Y,
                                                     self._pm_of_t if self._pm_mods else None, t0)

    # ------------------------------------------------------------------ API
    def reset(self) -> Sample:
        self.k = 0
        self.t_s = 0.0
        self.clamped_commands = 0
        self._d = (self.delta0 + self.angle_offset_rad).tolist()
        self._s = [0.0] * self.case.n_gen
        self._u = np.zeros(self.n_tcsc)
        self._cmd_in: list[float] | None = None    # the last command given (clamped: self._cmd)
        self._topo = self._topo_initial
        self.lost_synchronism_at_s: float | None = None
        self._rel0 = [self._d[i] - self._d[self.ref] for i in self.others]
        return self._sample()

    def step(self, u) -> Sample:
        ul = np.asarray(u, dtype=float).reshape(self.n_tcsc).tolist()
        if ul != self._cmd_in:                 # a new command (NaN never equals: always checked)
            if not all(math.isfinite(x) for x in ul):
                raise ValueError(f'TCSC command must be finite, got {ul}')
            cl = [min(max(x, lo), hi) for x, lo, hi in zip(ul, self._umin_l, self._umax_l)]
            self._cmd_in, self._cmd_clamped, self._cmd = ul, cl != ul, np.array(cl)
        if self._cmd_clamped:
            self.clamped_commands += 1
        uc = self._cmd
        t_a = self.k * self.h_s
        t_b = (self.k + 1) * self.h_s
        cuts = [t_a] + [t for t in self._switch if t_a + _TIME_TOL < t < t_b - _TIME_TOL] + [t_b]
        for t0, t1 in zip(cuts[:-1], cuts[1:]):
            topo = self.topology(0.5 * (t0 + t1))
            self._integrate(topo, uc, t0, t1)
            self._topo = topo
        self._u = uc
        self.k += 1
        self.t_s = t_b
        return self._sample()

    # ------------------------------------------------------------------ outputs
    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(absolute rotor angles rad, speeds p.u.)."""
        return np.array(self._d), 1.0 + np.array(self._s)

    def set_state(self, delta_abs, omega_pu) -> None:
        self._d = [float(x) for x in delta_abs]
        self._s = [float(x) - 1.0 for x in omega_pu]

    def _sample(self) -> Sample:
        d = self._d
        dref = d[self.ref]
        rel_l = [d[i] - dref for i in self.others]
        _, Y, W, Yl, Wl = self._reduced(self._topo, self._u)
        if Yl is not None:          # small systems: plain complex arithmetic beats numpy calls
            rect = cmath.rect
            e = [rect(Ei, di) for Ei, di in zip(self._E_list, d)]
            pe_l = []
            for ei, row in zip(e, Yl):
                acc = 0j
                for y, ej in zip(row, e):
                    acc += y * ej
                pe_l.append((ei.conjugate() * acc).real)
            pe = np.array(pe_l)
            V = []
            for row in Wl:
                acc = 0j
                for w, ej in zip(row, e):
                    acc += w * ej
                V.append(acc)
        else:
            ea = self.E * np.exp(1j * np.array(d))
            pe = (np.conj(ea) * Y.dot(ea)).real
            V = W.dot(ea).tolist()
        extra: dict[str, float] = {}
        rows = []
        u = self._u.tolist()
        phase = cmath.phase
        pi, tau = math.pi, 2.0 * math.pi
        for k, (kp, kq) in enumerate(self._flow_keys):
            vf, vt = V[2 * k], V[2 * k + 1]
            af, at = abs(vf), abs(vt)
            # angles relative to the reference machine, wrapped to [-pi, pi)
            rows.append((af, (phase(vf) - dref + pi) % tau - pi if af > 0 else 0.0,
                         at, (phase(vt) - dref + pi) % tau - pi if at > 0 else 0.0))
            sflow = vf * ((vf - vt) * (self._tcsc_y[k] + 1j * u[k])).conjugate()
            extra[kp] = sflow.real
            extra[kq] = sflow.imag
        ph = np.array(rows, dtype=float).reshape(self.n_tcsc, 4)
        lost = self._check_region(rel_l)
        speeds = np.array(self._s)
        speeds += 1.0
        return Sample(k=self.k, t_s=self.t_s, rel_angles_rad=np.array(rel_l),
                      speeds_pu=speeds, tcsc_phasors=ph, u_pu=self._u.copy(),
                      electrical_power_pu=pe, lost_synchronism=lost, fault_on=bool(self._topo[0]),
                      extra=extra)

    def _check_region(self, rel: list[float]) -> bool:
        if self.lost_synchronism_at_s is not None:
            return True
        s = self._s
        sref = s[self.ref]
        lo_w, hi_w = self._speed_bounds
        bad = False
        for n, i in enumerate(self.others):
            r = rel[n]
            w = 1.0 + s[i] - sref
            if not (lo_w <= w <= hi_w) or not math.isfinite(r):
                bad = True
                break
            if self._angle_bounds is not None:
                if not (self._angle_bounds[0] <= r <= self._angle_bounds[1]):
                    bad = True
                    break
            elif abs(r - self._rel0[n]) > math.pi:
                bad = True
                break
        if bad:
            self.lost_synchronism_at_s = self.t_s
        return bad


def _small_inverse(a: list[list[complex]]) -> np.ndarray:
    """``grid.woodbury.small_inverse`` as an array; a singular matrix is a NetworkError."""
    inv = small_inverse(a)
    if inv is None:
        raise NetworkError('I + diag(ju) C is singular (TCSC command at a series resonance)')
    return np.array(inv)


class _TopologyModel:
    """Yred(u) and W(u) of one topology as low-rank updates in u (Woodbury).

    Yr4(u) = Yr4(0) + A diag(j u) A^T (A: columns a_k of the F_k = a_k a_k^T), hence with
    S(u) = (I + diag(j u) C)^-1 diag(j u), C = A^T Yr4(0)^-1 A:
        Yred(u) = Yred(0) + P S(u) Q,   P = Yr2 Yr4(0)^-1 A,  Q = A^T Yr4(0)^-1 Yr3,
        W(u)    = W(0)    + R S(u) Q,   R = Yr4(0)^-1 A (rows expanded to the 2m phasor positions),
    exact for any u (no iteration); only an m x m solve per new command.
    """

    def __init__(self, net: PSPNetwork, n_tcsc: int, params) -> None:
        """``params(Yred)``: the integrator's parameters of a reduced admittance."""
        nG = net.Yr1.shape[0]
        self.m = n_tcsc
        self.params = params
        self.nG = nG
        nT = net.Yr4_0.shape[0]
        self.W0 = np.zeros((2 * n_tcsc, nG), dtype=complex)
        ok = net.phasor_index >= 0
        if nT:
            Z3 = np.linalg.solve(net.Yr4_0, net.Yr3)                    # Yr4^-1 Yr3
            self.Y0 = net.Yr1 - net.Yr2 @ Z3
            self.W0[ok] = -Z3[net.phasor_index[ok]]
            A = incidence_columns(net.F)
            if A is None:
                raise NetworkError('a TCSC incidence of the PSP network is not of the form a aᵀ')
            R4 = np.linalg.solve(net.Yr4_0, A.astype(complex))           # Yr4^-1 A
            self.C = A.T @ R4
            self.P = net.Yr2 @ R4
            self.Q = A.T @ Z3
            self.R = np.zeros((2 * n_tcsc, n_tcsc), dtype=complex)
            self.R[ok] = R4[net.phasor_index[ok]]
            self.active = bool(np.any(A))
        else:
            self.Y0 = net.Yr1.copy()
            self.active = False
        self._C_list = self.C.tolist() if self.active else []

    def _woodbury_factor(self, u: list[float]) -> np.ndarray:
        """S(u) = (I + diag(ju) C)^-1 diag(ju)."""
        if self.m == 1:        # numpy scalars (their complex division, as the first version)
            ju = 1j * np.float64(u[0])
            return np.array([[ju / (1.0 + ju * self.C[0, 0])]])
        ju = [1j * x for x in u]
        return _small_inverse(capacitance_matrix(ju, self._C_list)) * np.array(ju)

    def at(self, u: np.ndarray) -> tuple:
        """(integrator parameters, Yred, W, Yred and W as lists (small systems) or None)."""
        ul = u.tolist()
        if self.active and any(ul):
            SQ = self._woodbury_factor(ul) @ self.Q
            Y = self.Y0 + self.P @ SQ
            W = self.W0 + self.R @ SQ
        else:
            Y, W = self.Y0, self.W0
        if self.nG < _LIST_OUTPUT_MAX_GEN:     # plain-Python copies for the per-sample outputs
            return self.params(Y), Y, W, Y.tolist(), W.tolist()
        return self.params(Y), Y, W, None, None


def _python_parameters(E, Pm, D, M, omega_b: float):
    """Yred -> the flat parameter tuple of ``integrators.classical_advance``."""
    E = np.asarray(E, dtype=float)
    EE = np.outer(E, E)
    iu = np.triu_indices(len(E), 1)
    Pm = np.asarray(Pm, dtype=float)
    head = np.concatenate([np.zeros(len(E)), np.asarray(D, float), 1.0 / np.asarray(M, float),
                           [float(omega_b)]])

    def pack(Y: np.ndarray) -> tuple:
        K = EE * Y
        out = np.empty(head.size + 2 * len(iu[0]))
        out[:head.size] = head
        out[:len(E)] = Pm - np.diag(K).real
        pairs = K[iu]
        out[head.size::2] = pairs.real
        out[head.size + 1::2] = pairs.imag
        return tuple(out.tolist())
    return pack
