"""Rotor angles and speeds from PMU frames (issue 18, item 2): the ROS-free estimator.

Per reporting instant t the estimator takes the frames of that instant (``tcsc_sim.measurement``)
and returns every machine's absolute rotor angle δ_i (against the PMUs' synchronously rotating
reference), its speed, how it was obtained, and a residual. ``sample()`` turns the latest estimate
into the ``tcsc_sim.sample.Sample`` the controllers read (δ_i - δ_ref), so they run unchanged.

How each machine is estimated, in order of preference:

1. **terminal** — a valid frame at the machine's bus metering its current: E∠δ = V + j x'd I,
   exact for the classical machine (no network model, no topology needed; a grounded terminal,
   V = 0, still gives E∠δ = j x'd I).
2. **terminal-kcl** — a valid frame at the bus of a machine that is alone on its bus, the bus not
   faulted, and every circuit at the bus metered: I = Σ I_circuit + y_shunt V (load admittance and
   fixed shunts of the plant model), then as in 1. (On the four-machine case: gen 3 from the PMU at
   TCSC bus 3, which meters circuit 3-7, the only circuit at bus 3.)
3. **network** (Remark 2.2) — the remaining machines from the retained (TCSC) bus phasors through
   the PSP network of the topology and command in force: 0 = Yr3 E∠δ + Yr4(u) V_T (2.64), with
   the metered TCSC-circuit currents I = (y + j u)(V_f - V_t) (+ charging) as further equations,
   the known |E_i| of the classical machines, the machines of 1.-2. fixed at their estimates,
   unmetered retained-bus voltages as further unknowns; weighted Gauss-Newton from the previous
   estimate (the start of a run: the pre-fault equilibrium). A machine is **observable** when its
   angle has no component in the null space of the weighted Jacobian (rank by SVD, relative
   tolerance 1e-9): the angle is locally unique. Locally unique is not globally unique — the
   |E| circles can intersect twice — the tracking start picks the branch.
4. a machine not estimated at t but estimated within ``max_prediction_s`` is **predicted**
   (δ + omega_b (ω - 1) Δt, the estimate flagged degraded); older than that: **none** — NaN in
   the sample, which the controllers refuse (``ControllerInputError``) and the loop then falls
   back as the controller node does (nominal compensation).

Speed: ``'derivative'`` (default) ω = 1 + (δ_t - δ_prev) / (omega_b Δt) over the last two
estimates (with an optional first-order filter ``speed_filter_tau_s``), ``'frequency'`` the
terminal PMU's frequency f / f_hz (the bus, not the rotor: it lags the rotor in a swing).

Bad input (``counters``): a frame of an unknown PMU, flagged invalid (data_valid false or not in
sync), non-finite, or not newer than that PMU's last accepted frame (out of order / duplicate) is
counted and skipped; an expected PMU without a frame at t is counted missing. The estimator keeps
going on the frames that remain and flags the estimate ``degraded`` when any machine is predicted
or unobservable.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

from tcsc_sim.measurement.pmu import (PmuFrame, PmuPlacement, default_placement)
from tcsc_sim.sample import Sample

METHODS = ('terminal', 'terminal-kcl', 'network', 'predicted', 'none')
_FRESH = frozenset(METHODS[:3])
_COUNTERS = ('frames', 'accepted', 'invalid', 'non_finite', 'out_of_order', 'unknown', 'missing',
             'future', 'degraded_estimates', 'unobservable_machine_estimates', 'network_solves',
             'network_not_converged')


@dataclass
class Estimate:
    """The estimate at ``t_s`` (the measurement instant of the frames it was computed from)."""

    t_s: float
    delta_abs: np.ndarray            # (nG,) rad, NaN when not estimated
    omega_pu: np.ndarray             # (nG,) p.u., NaN when not estimated
    method: tuple[str, ...]          # per machine, one of METHODS
    degraded: bool
    residual: float                  # RMS of the weighted residuals of the equations used (p.u.)
    observable: tuple[bool, ...] = ()
    pe_pu: np.ndarray | None = None  # terminal electrical power Re(V conj I) where metered

    def rel_angles(self, ref: int) -> np.ndarray:
        return np.array([self.delta_abs[i] - self.delta_abs[ref] for i in range(self.delta_abs.size)
                         if i != ref])


def _wrap(a: float) -> float:
    return math.remainder(a, 2.0 * math.pi)


class _NetworkPath:
    """Remark 2.2 on one topology's network model (see the module doc, 3.).

    Model rows: KCL at the retained buses R with every other (passive) bus eliminated,
    0 = M_e E∠δ + M_V(u) V_R, M_V(u) = M_V(0) + j Σ u_k F_k. ``model='psp'``: R = the TCSC buses,
    M_e = Yr3, M_V = Yr4 (the PSP network of Sec. 2.5, (2.64)); ``model='full'``: R = every bus
    not grounded (the whole augmented network, nothing eliminated), so every metered circuit
    current can enter. Measurement rows: metered voltages of retained buses and metered currents of
    circuits whose both ends are retained (or grounded).
    """

    def __init__(self, case, op, topo, E: np.ndarray, model: str = 'psp') -> None:
        from tcsc_sim.grid.network import augmented_admittance, build_psp_network
        from tcsc_sim.grid.powerflow import branch_matrix

        faulted, out = topo
        nG = case.n_gen
        self.model = model
        if model == 'psp':
            net = build_psp_network(case, transconductances=True, faulted_bus=faulted or None,
                                    out_of_service=out, op=op)
            self.buses = list(net.bus_order)
            self.Me = net.Yr3
            self.MV0 = net.Yr4_0
            self.F = [net.F[k] for k in range(net.F.shape[0])]
            usable = {t.circuit_key for t in case.tcscs}
        elif model == 'full':
            Y = augmented_admittance(case, op, out_of_service=out)
            idx = case.bus_index
            self.buses = [b for b in case.bus_numbers if b not in set(faulted)]
            rows = [nG + idx[b] for b in self.buses]
            self.Me = Y[np.ix_(rows, list(range(nG)))]
            self.MV0 = Y[np.ix_(rows, rows)]
            self.F = []
            pos = {b: i for i, b in enumerate(self.buses)}
            for t in case.tcscs:
                vec = np.zeros(len(self.buses))
                if t.line[0] in pos:
                    vec[pos[t.line[0]]] = 1.0
                if t.line[1] in pos:
                    vec[pos[t.line[1]]] = -1.0
                self.F.append(np.outer(vec, vec))
            usable = {ln.circuit_key for ln in case.lines}
        else:
            raise ValueError(f"network model must be 'psp' or 'full', got {model!r}")
        self.row = {b: i for i, b in enumerate(self.buses)}
        self.E = np.asarray(E, float)
        tcsc_of = {t.circuit_key: k for k, t in enumerate(case.tcscs)}
        grounded = set(faulted)
        self.circuits = {}
        for ln in case.lines:
            key = ln.circuit_key
            if key not in usable or key in set(out):
                continue
            ends = (ln.from_bus, ln.to_bus)
            if not all(b in self.row or b in grounded for b in ends):
                continue
            self.circuits[key] = (ln.from_bus, ln.to_bus, branch_matrix(case, ln), tcsc_of.get(key))
        self._MV: dict[tuple, np.ndarray] = {}

    def MV(self, u: np.ndarray) -> np.ndarray:
        key = tuple(u.tolist())
        Y = self._MV.get(key)
        if Y is None:
            if len(self._MV) > 256:
                self._MV.clear()
            Y = self.MV0.astype(complex)
            for k, Fk in enumerate(self.F):
                if u[k] != 0.0:
                    Y = Y + 1j * u[k] * Fk
            self._MV[key] = Y
        return Y

    def solve(self, unknown: list[int], delta: np.ndarray, volt: dict[int, complex],
              cur: dict[tuple, complex], u: np.ndarray, *, max_iter: int = 8,
              w_model: float = 100.0) -> tuple[np.ndarray, np.ndarray, float, bool]:
        """Weighted Gauss-Newton on δ_unknown and the retained-bus voltages (min-norm steps).

        Returns (delta with the unknown entries updated, observable mask over ``unknown``,
        RMS weighted residual, converged)."""
        nT = len(self.buses)
        nJ = len(unknown)
        Me, MV = self.Me, self.MV(u)
        d = delta.copy()
        e = self.E * np.exp(1j * d)
        V = -np.linalg.solve(MV, Me @ e) if nT else np.zeros(0, complex)
        meas_b = [b for b in volt if b in self.row]
        for b in meas_b:
            V[self.row[b]] = volt[b]
        cur_rows = []
        for (key, bus), meas in cur.items():
            c = self.circuits.get(key)
            if c is None:
                continue
            fb, tb, (yff, yft, ytf, ytt), k = c
            du = 0j if k is None else 1j * u[k]
            if bus == fb:
                a_self, a_other, other = yff + du, yft - du, tb
            else:
                a_self, a_other, other = ytt + du, ytf - du, fb
            cur_rows.append((meas, bus, other, a_self, a_other))
        n_rows = nT + len(meas_b) + len(cur_rows)
        A = np.zeros((n_rows, nJ + nT), complex)
        A[:nT, nJ:] = w_model * MV
        row = nT
        for b in meas_b:
            A[row, nJ + self.row[b]] = 1.0
            row += 1
        for meas, bus, other, a_self, a_other in cur_rows:
            if bus in self.row:
                A[row, nJ + self.row[bus]] = a_self
            if other in self.row:
                A[row, nJ + self.row[other]] = a_other
            row += 1
        target = np.zeros(n_rows, complex)
        target[nT:nT + len(meas_b)] = [volt[b] for b in meas_b]
        target[nT + len(meas_b):] = [m for m, *_ in cur_rows]
        Mu = Me[:, unknown]
        converged = False
        obs = np.zeros(nJ, bool)
        rms = math.nan
        for it in range(max_iter):
            e = self.E * np.exp(1j * d)
            A[:nT, :nJ] = w_model * Mu * (1j * e[unknown])
            r = A[:, nJ:] @ V - target
            r[:nT] += w_model * (Me @ e)
            Jc = np.hstack([A, 1j * A[:, nJ:]])
            Jr = np.vstack([Jc.real, Jc.imag])
            rr = np.concatenate([r.real, r.imag])
            rms = float(np.sqrt(np.mean(rr ** 2))) if rr.size else 0.0
            U, s, Vt = np.linalg.svd(Jr, full_matrices=Jr.shape[0] < Jr.shape[1])
            tol = 1e-9 * (s[0] if s.size else 1.0)
            rank = int(np.count_nonzero(s > tol))
            null = Vt[rank:]
            obs = np.array([np.linalg.norm(null[:, c]) < 1e-6 for c in range(nJ)], bool) \
                if null.size else np.ones(nJ, bool)
            if not obs.any():
                converged = True        # nothing observable to converge
                break
            inv = 1.0 / s[:rank]
            step = -(Vt[:rank].T * inv) @ (U[:, :rank].T @ rr)
            d[unknown] += step[:nJ]
            V = V + step[nJ:nJ + nT] + 1j * step[nJ + nT:]
            if np.max(np.abs(step), initial=0.0) < 1e-11:
                converged = True
                break
        return d, obs, rms, converged


class RotorAngleEstimator:
    """Rotor angles and speeds from PMU frames (module doc).

    Parameters
    ----------
    plant : object
        A simulator or ``tcsc_sim.plant.PlantDescription`` (reads ``case``, and ``scenario`` and
        ``h_s`` for the topology in force when ``update`` is not given one).
    placement : PmuPlacement, optional
        The PMUs it expects (default ``default_placement(case)``).
    speed : 'derivative' | 'frequency'
    speed_filter_tau_s : float
        Time constant of the first-order filter on the derivative speed (0: none).
    max_prediction_s : float
        How long a machine without a fresh estimate is predicted before it gets none.
    network : 'psp' | 'full' | False
        The network path (3.) for machines without terminal data: on the PSP network (default,
        Remark 2.2's model), on the full augmented network, or not at all.
    """

    def __init__(self, plant, placement: PmuPlacement | None = None, *, speed: str = 'derivative',
                 speed_filter_tau_s: float = 0.0, max_prediction_s: float = 0.05,
                 network: bool = True) -> None:
        from tcsc_sim.grid.network import operating_conditions

        if speed not in ('derivative', 'frequency'):
            raise ValueError(f"speed must be 'derivative' or 'frequency', got {speed!r}")
        if not (speed_filter_tau_s >= 0 and math.isfinite(speed_filter_tau_s)):
            raise ValueError(f'speed_filter_tau_s must be >= 0, got {speed_filter_tau_s}')
        self.plant = plant
        self.case = case = plant.case
        self.placement = default_placement(case) if placement is None else placement
        self.placement.validate(case)
        self.speed = speed
        self.tau = float(speed_filter_tau_s)
        self.max_prediction_s = float(max_prediction_s)
        if network is True:
            network = 'psp'
        if network not in (False, None, 'psp', 'full'):
            raise ValueError(f"network must be 'psp', 'full' or False, got {network!r}")
        self.use_network = bool(network)
        self.network_model = network or ''
        self.op = getattr(plant, 'op', None) or operating_conditions(case)
        self.nG = case.n_gen
        self.ref = int(getattr(case, 'reference', 0))
        self.omega_b = float(getattr(case, 'omega_b', 377.0))
        self.f_hz = float(getattr(case, 'f_hz', 60.0))
        E = getattr(plant, 'E', None)     # the plant's |E| (overrides included) when it has one
        self.E = np.abs(self.op.E) if E is None else np.asarray(E, float).copy()
        self.delta0 = np.angle(self.op.E)
        self.xd = np.array([g.xd_prime for g in case.generators], float)
        self.gen_bus = [g.bus for g in case.generators]
        self._pmus = self.placement.by_name()
        gens_at: dict[int, list[int]] = {}
        for i, b in enumerate(self.gen_bus):
            gens_at.setdefault(b, []).append(i)
        self._alone = {i: len(gens_at[b]) == 1 for i, b in enumerate(self.gen_bus)}
        circuits_at: dict[int, set] = {}
        for ln in case.lines:
            for b in (ln.from_bus, ln.to_bus):
                circuits_at.setdefault(b, set()).add(ln.circuit_key)
        self._circuits_at = circuits_at
        idx = case.bus_index
        ysh: dict[int, complex] = {}
        for b, y in self.op.load_admittance.items():
            ysh[b] = ysh.get(b, 0j) + complex(y)
        for sh in getattr(case, 'shunts', ()):
            ysh[sh.bus] = ysh.get(sh.bus, 0j) + complex(sh.g_pu, sh.b_pu)
        self._ysh = ysh
        self._idx = idx
        self._paths: dict[tuple, _NetworkPath] = {}
        self._gens_at = gens_at
        self._xd_l = self.xd.tolist()
        self._E_l = self.E.tolist()
        self._delta0_l = self.delta0.tolist()
        self._tcsc_buses = [tuple(t.line) for t in case.tcscs]
        self.counters: dict[str, int] = {}
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        self.counters = {k: 0 for k in _COUNTERS}
        self._last_t: dict[str, float] = {}
        n = self.nG
        self._delta = self.delta0.tolist()          # last estimate (absolute, unwrapped)
        self._delta_t = [-math.inf] * n             # when each machine was last estimated
        self._omega = [1.0] * n
        self._have = [False] * n
        self._started = False
        self.last: Estimate | None = None
        self._last_frames: dict[int, PmuFrame] = {}  # latest accepted frame per bus
        self._clock = None

    def path(self, topo) -> _NetworkPath:
        p = self._paths.get(topo)
        if p is None:
            p = _NetworkPath(self.case, self.op, topo, self.E, self.network_model)
            self._paths[topo] = p
        return p

    def topology_at(self, t_s: float):
        from tcsc_sim.measurement.pmu import TopologyClock

        if self._clock is None:
            self._clock = TopologyClock(self.case, self.plant.scenario, float(self.plant.h_s))
        return self._clock(t_s)

    # ------------------------------------------------------------------ frames
    def _accept(self, frames: Iterable[PmuFrame], t_s: float) -> dict[str, PmuFrame]:
        c = self.counters
        got: dict[str, PmuFrame] = {}
        pmus, last_t = self._pmus, self._last_t
        for f in frames:
            c['frames'] += 1
            name = getattr(f, 'pmu', None)
            if name not in pmus:
                c['unknown'] += 1
                continue
            if not (f.data_valid and f.sync):
                c['invalid'] += 1
                continue
            try:
                ok = f.finite()
            except Exception:  # noqa: BLE001 - a malformed frame is counted, never fatal
                ok = False
            if not ok:
                c['non_finite'] += 1
                continue
            ft = f.t_s
            if ft <= last_t.get(name, -math.inf) + 1e-12 or name in got:
                c['out_of_order'] += 1
                continue
            if ft > t_s + 1e-9:
                c['future'] += 1
                continue
            if ft < t_s - 1e-9:          # older than this instant but newer than the last one
                c['out_of_order'] += 1
                continue
            got[name] = f
            last_t[name] = ft
            c['accepted'] += 1
        c['missing'] += len(pmus) - len(got)
        return got

    def _terminal(self, got: dict[str, PmuFrame], faulted) -> tuple[dict, dict, dict]:
        emf: dict[int, complex] = {}
        how: dict[int, str] = {}
        pe: dict[int, float] = {}
        gen_bus, xd = self.gen_bus, self._xd_l
        for f in got.values():
            v = None
            for c in f.currents:
                if c.kind == 'generator':
                    i = c.key[0] - 1
                    if 0 <= i < self.nG and gen_bus[i] == f.bus:
                        if v is None:
                            v = f.voltage
                        I = c.phasor
                        emf[i] = v + 1j * xd[i] * I
                        how[i] = 'terminal'
                        pe[i] = (v * I.conjugate()).real
        for f in got.values():
            for i in self._gens_at.get(f.bus, ()):
                b = f.bus
                if i in emf or not self._alone[i] or b in faulted:
                    continue
                metered = {c.key: c.phasor for c in f.currents if c.kind == 'branch'}
                need = self._circuits_at.get(b)
                if not need or not need <= set(metered):
                    continue
                v = f.voltage
                I = sum(metered[k] for k in need) + self._ysh.get(b, 0j) * v
                emf[i] = v + 1j * xd[i] * I
                how[i] = 'terminal-kcl'
                pe[i] = (v * I.conjugate()).real
        return emf, how, pe

    # ------------------------------------------------------------------ update
    def predicted(self, t_s: float) -> np.ndarray:
        """The last estimate carried to ``t_s`` with the estimated speeds (NaN: never estimated)."""
        return np.array(self._predicted(t_s))

    def _predicted(self, t_s: float) -> list[float]:
        wb = self.omega_b
        return [d + wb * (w - 1.0) * (t_s - t) if h else math.nan
                for d, w, t, h in zip(self._delta, self._omega, self._delta_t, self._have)]

    def update(self, frames: Sequence[PmuFrame], t_s: float, u=None, topology=None) -> Estimate:
        """The estimate at ``t_s`` from the frames of that instant (bad frames counted, skipped).

        ``u``: the TCSC command in force at t_s (default 0); ``topology``: the topology key in force
        (default: the plant scenario's left limit at t_s) — the network path and the KCL path need
        it; the terminal path does not.
        """
        t_s = float(t_s)
        c = self.counters
        n = self.nG
        got = self._accept(frames, t_s)
        for f in got.values():
            self._last_frames[f.bus] = f
        if topology is None and hasattr(self.plant, 'scenario'):
            topology = self.topology_at(t_s)
        faulted = topology[0] if topology is not None else ()
        emf, how, pe = self._terminal(got, faulted)
        d0 = self._delta0_l
        prior = [p if p == p else d for p, d in zip(self._predicted(t_s), d0)] if self._started \
            else list(d0)
        delta = [math.nan] * n
        method = ['none'] * n
        resid: list[float] = []
        E = self._E_l
        for i, e in emf.items():
            p = prior[i]
            delta[i] = p + math.remainder(math.atan2(e.imag, e.real) - p, 2.0 * math.pi)
            method[i] = how[i]
            resid.append(abs(e) - E[i])
        observable = [i in emf for i in range(n)]
        rest = [i for i in range(n) if i not in emf]
        if rest and self.use_network and got and topology is not None:
            volt = {f.bus: f.voltage for f in got.values()}
            cur = {}
            for f in got.values():
                for cp in f.currents:
                    if cp.kind == 'branch':
                        cur[(cp.key, f.bus)] = cp.phasor
            path = self.path(topology)
            uu = np.zeros(len(self.case.tcscs)) if u is None else np.asarray(u, float).reshape(-1)
            start = np.array([p if d != d else d for p, d in zip(prior, delta)])
            c['network_solves'] += 1
            d, obs, rms, conv = path.solve(rest, start, volt, cur, uu)
            if not conv:
                c['network_not_converged'] += 1
            resid.append(rms)
            for m, i in enumerate(rest):
                if obs[m] and conv and math.isfinite(d[i]):
                    delta[i] = float(d[i])
                    method[i] = 'network'
                    observable[i] = True
        fresh = [m in _FRESH for m in method]
        for i in range(n):
            if method[i] == 'none':
                c['unobservable_machine_estimates'] += 1
                if self._have[i] and t_s - self._delta_t[i] <= self.max_prediction_s + 1e-9:
                    delta[i] = prior[i]
                    method[i] = 'predicted'
        omega = self._speeds(delta, fresh, got, t_s)
        for i in range(n):
            if fresh[i]:
                self._delta[i] = delta[i]
                self._delta_t[i] = t_s
                self._omega[i] = omega[i]
                self._have[i] = True
        self._started = True
        degraded = not all(fresh)
        if degraded:
            c['degraded_estimates'] += 1
        pe_l = [pe.get(i, math.nan) for i in range(n)]
        r = math.sqrt(sum(x * x for x in resid) / len(resid)) if resid else math.nan
        om = [w if d == d else math.nan for w, d in zip(omega, delta)]
        est = Estimate(t_s, np.array(delta), np.array(om), tuple(method), degraded, r,
                       tuple(observable), np.array(pe_l))
        self.last = est
        return est

    def _speeds(self, delta: list, fresh: list, got: dict[str, PmuFrame], t_s: float) -> list:
        omega = list(self._omega)
        freq: dict[int, float] = {}
        if self.speed == 'frequency':
            for f in got.values():
                for cp in f.currents:
                    if cp.kind == 'generator' and self.gen_bus[cp.key[0] - 1] == f.bus:
                        freq[cp.key[0] - 1] = f.freq_hz / self.f_hz
        wb, tau = self.omega_b, self.tau
        for i in range(self.nG):
            if not fresh[i]:
                continue
            if i in freq:
                omega[i] = freq[i]
                continue
            dt = t_s - self._delta_t[i]
            if not self._have[i] or not (dt > 0 and math.isfinite(dt)):
                omega[i] = 1.0
                continue
            w = 1.0 + (delta[i] - self._delta[i]) / (wb * dt)
            if tau > 0:
                w = self._omega[i] + dt / (tau + dt) * (w - self._omega[i])
            omega[i] = w
        return omega

    # ------------------------------------------------------------------ output
    def sample(self, k: int, t_s: float, u_pu, plant_sample: Sample | None = None) -> Sample:
        """The controllers' Sample at (k, t_s) from the latest estimate (carried forward to t_s
        with the estimated speeds when the estimate is older, within ``max_prediction_s``; NaN
        beyond). TCSC phasors from the latest TCSC-bus frames (angles against the estimated
        reference machine; NaN without a frame). ``plant_sample``: its loss-of-synchronism and
        fault flags are passed on (plant status for the loop; the controllers' laws do not read
        them)."""
        est = self.last
        n = self.nG
        nan = math.nan
        if est is None:
            delta = [nan] * n
            omega = [nan] * n
            pe = [nan] * n
        else:
            delta = est.delta_abs.tolist()
            omega = est.omega_pu.tolist()
            pe = est.pe_pu.tolist() if est.pe_pu is not None else [nan] * n
            if t_s > est.t_s + 1e-12:
                lim = self.max_prediction_s + 1e-9
                carried = self._predicted(t_s)
                ok = [h and t_s - t <= lim for h, t in zip(self._have, self._delta_t)]
                delta = [d if o else nan for d, o in zip(carried, ok)]
                omega = [w if o else nan for w, o in zip(self._omega, ok)]
        ref = self.ref
        dref = delta[ref]
        rel = [delta[i] - dref for i in range(n) if i != ref]
        ph = [[nan] * 4 for _ in self._tcsc_buses]
        for row, buses in zip(ph, self._tcsc_buses):
            for j, b in enumerate(buses):
                f = self._last_frames.get(b)
                if f is not None:
                    row[2 * j] = f.v_pu
                    row[2 * j + 1] = math.remainder(f.v_angle_rad - dref, 2 * math.pi) if f.v_pu > 0 else 0.0
        return Sample(k=int(k), t_s=float(t_s), rel_angles_rad=np.array(rel), speeds_pu=np.array(omega),
                      tcsc_phasors=np.array(ph).reshape(len(self._tcsc_buses), 4),
                      u_pu=np.array(u_pu, dtype=float), electrical_power_pu=np.array(pe),
                      lost_synchronism=bool(plant_sample.lost_synchronism) if plant_sample else False,
                      fault_on=bool(plant_sample.fault_on) if plant_sample else False)

    def diagnostics(self) -> dict[str, Any]:
        est = self.last
        out: dict[str, Any] = {f'est_{k}': v for k, v in self.counters.items()}
        if est is not None:
            out.update({'est_residual': est.residual, 'est_degraded': est.degraded,
                        'est_methods': ','.join(est.method)})
        return out


def observability(case, placement: PmuPlacement, *, topology=((), ()), u=None, delta_abs=None,
                  network: bool | str = 'psp') -> dict[str, Any]:
    """Which machines the PMU set determines, and how (noise-free frames of the equilibrium, or
    of ``delta_abs``): {'methods': per machine, 'observable': per machine, 'rank': rank of the
    network-path Jacobian, 'unknowns': its columns}. Uses the estimator itself, so it states
    exactly what the estimator will do."""
    from tcsc_sim.grid.network import operating_conditions
    from tcsc_sim.measurement.pmu import FullNetwork, PmuModel  # noqa: F401

    op = operating_conditions(case)

    class _Plant:
        pass

    plant = _Plant()
    plant.case = case
    plant.op = op
    plant.E = np.abs(op.E)
    est = RotorAngleEstimator(plant, placement, network=network)
    d = np.angle(op.E) if delta_abs is None else np.asarray(delta_abs, float)
    uu = np.zeros(len(case.tcscs)) if u is None else np.asarray(u, float)
    frames = _ideal_frames(case, op, placement, d, uu, topology)
    e = est.update(frames, 0.0, u=uu, topology=topology)
    return {'methods': e.method, 'observable': e.observable,
            'observable_machines': [i + 1 for i, o in enumerate(e.observable) if o]}


def _ideal_frames(case, op, placement: PmuPlacement, delta, u, topology) -> list[PmuFrame]:
    """Noise-free frames of a state (angles only; f = f_hz, ROCOF = 0) — for observability checks."""
    from tcsc_sim.measurement.pmu import CurrentPhasor, FullNetwork

    net = FullNetwork(case, op)
    e = np.abs(op.E) * np.exp(1j * np.asarray(delta, float))
    V = net.bus_map(topology, u) @ e
    Ig = net.generator_currents(e, V)
    out = []
    for p in placement.pmus:
        v = complex(V[net.idx[p.bus]])
        cur = []
        for key in p.branches:
            i = net.branch_current(topology, u, key, p.bus, V)
            cur.append(CurrentPhasor('branch', key, abs(i), math.atan2(i.imag, i.real)))
        for g in p.generators:
            i = complex(Ig[g - 1])
            cur.append(CurrentPhasor('generator', (g,), abs(i), math.atan2(i.imag, i.real)))
        out.append(PmuFrame(p.name, p.bus, 0.0, 0, abs(v), math.atan2(v.imag, v.real),
                            float(getattr(case, 'f_hz', 60.0)), 0.0, tuple(cur)))
    return out
