"""Classical network: internal nodes, Kron reduction and the partial structure-preserving (PSP) form.

Sec. 2.5, (2.53)-(2.64). The augmented network has the nG generator internal nodes (behind
j x'd), every case bus, loads as constant admittances y = -conj(S_load)/|V|^2 at the initialization
voltage, and a bolted fault as a grounded bus (V = 0, the bus is removed). The PSP partition keeps
the internal nodes and the TCSC buses and eliminates every other bus (first-stage reduction
(2.59)); u enters linearly as Yr4(u) = Yr4(0) + j sum_k u_k F_k (2.62), and the TCSC bus phasors
follow from the direct solve of (2.64) — no iteration.

Sign convention (literal (2.62)): TCSC k adds j u_k to the series admittance of its line, so
u_k > 0 makes the line's (inductive, negative) susceptance smaller in magnitude.

Electrical power keeps the full Yr1 coupling (a choice: the printed (2.63) keeps only its
diagonal): Pe_i = Re{E_i conj(I_i)}, I = Yr1 E + Yr2 V_TCSC.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from tcsc_sim.grid.powerflow import build_ybus, bus_injections, operating_point

if TYPE_CHECKING:
    from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase


class NetworkError(ValueError):
    """The network cannot be built or solved (singular reduction, bad fault bus, ...)."""


@dataclass
class OperatingPoint:
    """Initialization from the bus voltages: EMFs, angles, mechanical powers, load admittances."""

    V: np.ndarray                      # complex bus voltages (case bus order)
    E: np.ndarray                      # complex internal EMFs (angle = absolute rotor angle)
    Pm: np.ndarray                     # mechanical power = electrical power at the equilibrium
    load_admittance: dict[int, complex]
    S_gen: np.ndarray                  # generator complex output at the terminal


def operating_conditions(case: ClassicalMultimachineCase) -> OperatingPoint:
    """E_i = V_i + j x'd_i conj(S_i / V_i) (2.53 ff), Pm_i = Re S_i, loads as admittances.

    The injections are those the network gives at the initialization voltages (S = V conj(Y V));
    with the printed Appendix B voltages they differ from the printed S by up to ~1e-3 p.u. (bus 4).
    Using the network values makes the initial state an exact equilibrium. Load buses (no generator)
    get y = -conj(S)/|V|^2 from their network injection; a load on a generator bus is the case load.
    """
    V = operating_point(case)
    idx = case.bus_index
    S = bus_injections(build_ybus(case), V)
    gen_buses = {g.bus for g in case.generators}
    loads: dict[int, complex] = {}
    for b in case.bus_numbers:
        if b not in gen_buses:
            s = S[idx[b]]
            if abs(s) > 0:
                loads[b] = -np.conj(s) / abs(V[idx[b]]) ** 2
    local: dict[int, complex] = {}
    for ld in case.loads:          # several loads on one bus add up, as in the power flow
        if ld.bus in gen_buses:
            local[ld.bus] = local.get(ld.bus, 0j) + complex(ld.p_pu, ld.q_pu)
    for b, s in local.items():
        loads[b] = np.conj(s) / abs(V[idx[b]]) ** 2
    S_gen = np.array([S[idx[g.bus]] + local.get(g.bus, 0.0) for g in case.generators])
    Vg = np.array([V[idx[g.bus]] for g in case.generators])
    xd = np.array([g.xd_prime for g in case.generators])
    I = np.conj(S_gen / Vg)
    E = Vg + 1j * xd * I
    Pm = (E * np.conj(I)).real
    return OperatingPoint(V=V, E=E, Pm=Pm, load_admittance=loads, S_gen=S_gen)


def initial_conditions(case: ClassicalMultimachineCase) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(|E|, absolute rotor angles delta0 (rad), Pm), machine order."""
    op = operating_conditions(case)
    return np.abs(op.E), np.angle(op.E), op.Pm


def augmented_admittance(case: ClassicalMultimachineCase, op: OperatingPoint | None = None, *,
                         out_of_service=()) -> np.ndarray:
    """(nG + N) square admittance: internal nodes first, then the case buses (loads included)."""
    if op is None:
        op = operating_conditions(case)
    Yb = build_ybus(case, out_of_service=out_of_service, shunts=op.load_admittance)
    nG, N = case.n_gen, len(case.buses)
    idx = case.bus_index
    Y = np.zeros((nG + N, nG + N), dtype=complex)
    Y[nG:, nG:] = Yb
    for i, g in enumerate(case.generators):
        y = 1.0 / (1j * g.xd_prime)
        b = nG + idx[g.bus]
        Y[i, i] += y
        Y[b, b] += y
        Y[i, b] -= y
        Y[b, i] -= y
    return Y


@dataclass
class PSPNetwork:
    """Partial structure-preserving network (2.57)-(2.64) for m TCSCs.

    The retained TCSC buses are the distinct buses of the TCSC lines, ordered
    [tcsc1_from, tcsc1_to, tcsc2_from, ...] with repeats dropped (``bus_order``); with distinct
    buses this is the 2m ordering of the spec. ``phasor_index[p]`` maps phasor position p of that
    2m list to its row in ``bus_order`` (-1 for a faulted, grounded TCSC bus, whose phasor is 0).
    F[k] = a_k a_k^T with a_k = e_from - e_to (the [[1,-1],[-1,1]] block).
    """

    Yr1: np.ndarray
    Yr2: np.ndarray
    Yr3: np.ndarray
    Yr4_0: np.ndarray
    F: np.ndarray
    tcsc_buses: list[tuple[int, int]]
    E: np.ndarray
    transconductances: bool = True
    bus_order: list[int] = field(default_factory=list)
    phasor_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    @property
    def n_tcsc(self) -> int:
        return len(self.tcsc_buses)

    def Yr4(self, u) -> np.ndarray:
        """Yr4(u) = Yr4(0) + j sum_k u_k F_k (2.62)."""
        u = np.asarray(u, dtype=float).reshape(self.n_tcsc)
        if self.n_tcsc == 0:
            return self.Yr4_0
        return self.Yr4_0 + 1j * np.tensordot(u, self.F, axes=1)

    def retained_voltages(self, delta_abs: np.ndarray, u) -> np.ndarray:
        """Phasors of the retained TCSC buses (``bus_order``): V = -Yr4(u)^-1 Yr3 E (2.64)."""
        e = self.E * np.exp(1j * np.asarray(delta_abs, dtype=float))
        if self.Yr4_0.shape[0] == 0:
            return np.zeros(0, dtype=complex)
        return -np.linalg.solve(self.Yr4(u), self.Yr3 @ e)

    def tcsc_voltages(self, delta_abs: np.ndarray, u) -> np.ndarray:
        """Complex (2m,) TCSC bus phasors [tcsc1_from, tcsc1_to, ...] (angles absolute)."""
        v = self.retained_voltages(delta_abs, u)
        out = np.zeros(len(self.phasor_index), dtype=complex)
        ok = self.phasor_index >= 0
        out[ok] = v[self.phasor_index[ok]]
        return out

    def internal_currents(self, delta_abs: np.ndarray, u) -> np.ndarray:
        """I = Yr1 E + Yr2 V_TCSC (2.60)."""
        e = self.E * np.exp(1j * np.asarray(delta_abs, dtype=float))
        return self.Yr1 @ e + self.Yr2 @ self.retained_voltages(delta_abs, u)

    def electrical_power(self, delta_abs: np.ndarray, u) -> np.ndarray:
        """Pe_i = Re{E_i conj(I_i)} with the full Yr1 coupling ((2.63) with the full Yr1, Sec. 2.5)."""
        e = self.E * np.exp(1j * np.asarray(delta_abs, dtype=float))
        return (e * np.conj(self.internal_currents(delta_abs, u))).real

    def reduced_admittance(self, u) -> np.ndarray:
        """Kron-reduced internal-node admittance Yr1 - Yr2 Yr4(u)^-1 Yr3 (nG x nG)."""
        if self.Yr4_0.shape[0] == 0:
            return self.Yr1.copy()
        return self.Yr1 - self.Yr2 @ np.linalg.solve(self.Yr4(u), self.Yr3)


def _reduce(Y: np.ndarray, keep: list[int], drop: list[int]) -> np.ndarray:
    """Y_kk - Y_kd Y_dd^-1 Y_dk (Kron reduction)."""
    Ykk = Y[np.ix_(keep, keep)]
    if not drop:
        return Ykk
    Ydd = Y[np.ix_(drop, drop)]
    try:
        X = np.linalg.solve(Ydd, Y[np.ix_(drop, keep)])
    except np.linalg.LinAlgError:
        raise NetworkError('singular network: the eliminated buses form an isolated or '
                           'ungrounded island') from None
    if not np.all(np.isfinite(X)) or np.linalg.cond(Ydd) > 1e14:
        raise NetworkError('singular network: the eliminated-bus admittance is ill-conditioned '
                           f'(cond {np.linalg.cond(Ydd):.2e})')
    return Ykk - Y[np.ix_(keep, drop)] @ X


def _as_bus_set(faulted_bus) -> set[int]:
    if faulted_bus is None:
        return set()
    if isinstance(faulted_bus, (int, np.integer)):
        return {int(faulted_bus)}
    return {int(b) for b in faulted_bus}


def line_admittance_of(case: ClassicalMultimachineCase, line) -> complex:
    """Series admittance (nominal compensation) of the line (from, to) or circuit (from, to, ckt)."""
    return 1.0 / case.tcsc_line_impedance(case.line(*line))


def build_psp_network(case: ClassicalMultimachineCase, *, transconductances: bool = True,
                      faulted_bus: int | tuple[int, ...] | None = None, out_of_service=(),
                      op: OperatingPoint | None = None) -> PSPNetwork:
    """PSP network of ``case`` for a topology (fault = grounded bus, lines out of service).

    ``transconductances=False`` sets every G of Yr1..Yr4 to zero after the first-stage reduction
    (the controllers' design model (4.2)-(4.11)). ``out_of_service``: (from, to) opens every
    circuit between the buses, (from, to, ckt) one circuit. A TCSC in one circuit of a parallel
    branch adds j u to that circuit only; at the bus level this is the same F_k = a_k a_k^T (2.62).
    """
    if op is None:
        op = operating_conditions(case)
    idx = case.bus_index
    nG = case.n_gen
    faulted = _as_bus_set(faulted_bus)
    for fb in faulted:
        if fb not in idx:
            raise NetworkError(f'fault bus {fb} is not a bus of the case; buses: {case.bus_numbers}')
    try:
        off = case.circuits_out(out_of_service)
    except ValueError as exc:
        raise NetworkError(str(exc)) from None
    for t in case.tcscs:
        if t.circuit_key in off:
            raise NetworkError(f'line {t.line[0]}-{t.line[1]} (circuit {t.ckt!r}) carries a TCSC '
                               'and cannot be switched out in the PSP model')
    Y = augmented_admittance(case, op, out_of_service=out_of_service)
    tcsc_buses = [tuple(t.line) for t in case.tcscs]
    flat = [b for pair in tcsc_buses for b in pair]
    bus_order: list[int] = []
    for b in flat:
        if b not in bus_order and b not in faulted:
            bus_order.append(b)
    phasor_index = np.array([bus_order.index(b) if b in bus_order else -1 for b in flat], dtype=int)
    keep = list(range(nG)) + [nG + idx[b] for b in bus_order]
    grounded = {nG + idx[fb] for fb in faulted}
    drop = [i for i in range(nG, nG + len(idx)) if i not in keep and i not in grounded]
    Yr = _reduce(Y, keep, drop)
    if not transconductances:
        Yr = 1j * Yr.imag
    nT = len(bus_order)
    F = np.zeros((len(tcsc_buses), nT, nT))
    for k, (a, b) in enumerate(tcsc_buses):
        vec = np.zeros(nT)
        if a in bus_order:
            vec[bus_order.index(a)] = 1.0
        if b in bus_order:
            vec[bus_order.index(b)] = -1.0
        F[k] = np.outer(vec, vec)
    net = PSPNetwork(Yr1=Yr[:nG, :nG], Yr2=Yr[:nG, nG:], Yr3=Yr[nG:, :nG], Yr4_0=Yr[nG:, nG:],
                     F=F, tcsc_buses=tcsc_buses, E=np.abs(op.E), transconductances=transconductances,
                     bus_order=bus_order, phasor_index=phasor_index)
    if nT and np.linalg.cond(net.Yr4_0) > 1e14:
        raise NetworkError('singular network: Yr4(0) of the TCSC buses is singular')
    return net


def full_bus_voltages(case: ClassicalMultimachineCase, delta_abs: np.ndarray, u, *,
                      faulted_bus: int | None = None, out_of_service=(),
                      op: OperatingPoint | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Reference solution of the whole augmented network (for checks): (bus V, internal I).

    Solves Y_aug(u) [E; V] = [I; 0] with E given, V_fault = 0. Returns V in case bus order.
    """
    if op is None:
        op = operating_conditions(case)
    idx = case.bus_index
    nG = case.n_gen
    Y = augmented_admittance(case, op, out_of_service=out_of_service)
    u = np.asarray(u, dtype=float).reshape(len(case.tcscs))
    for k, t in enumerate(case.tcscs):
        a, b = nG + idx[t.line[0]], nG + idx[t.line[1]]
        Y[a, a] += 1j * u[k]
        Y[b, b] += 1j * u[k]
        Y[a, b] -= 1j * u[k]
        Y[b, a] -= 1j * u[k]
    e = np.abs(op.E) * np.exp(1j * np.asarray(delta_abs, dtype=float))
    grounded = {idx[b] for b in _as_bus_set(faulted_bus)}
    passive = [nG + i for i in range(len(idx)) if i not in grounded]
    Vp = -np.linalg.solve(Y[np.ix_(passive, passive)], Y[np.ix_(passive, list(range(nG)))] @ e)
    V = np.zeros(len(idx), dtype=complex)
    V[[p - nG for p in passive]] = Vp
    full = np.concatenate([e, V])
    I = Y[:nG] @ full
    return V, I

