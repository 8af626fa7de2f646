"""Bus admittance matrix, Newton-Raphson AC power flow and line flows (Appendix B data).

Bus types: the slack bus (the reference machine's bus unless the case names ``slack_bus``) holds
V and angle 0; the other generator buses are PV (scheduled P = p_pu - local load, |V| = v_pu); all
other buses are PQ with the case loads. ``operating_point(case)`` returns the bus voltages the
dynamics are initialized from: the case's printed ``powerflow`` solution when
``initialization: given`` (the reference choice for Appendix B), else the solved flow.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tcsc_sim.case import CaseError

if TYPE_CHECKING:
    from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase


class PowerFlowError(RuntimeError):
    """Newton-Raphson did not converge (message gives iterations and the final mismatch)."""


def line_admittance(case: ClassicalMultimachineCase, line) -> complex:
    """Series admittance of ``line`` at nominal TCSC compensation."""
    return 1.0 / case.tcsc_line_impedance(line)


def build_ybus(case: ClassicalMultimachineCase, *, out_of_service=(),
               shunts: dict[int, complex] | None = None) -> np.ndarray:
    """Ybus (N x N, case bus order) of the lines (charging included), plus optional bus shunts.

    ``out_of_service``: iterable of (from, to) lines left out (line trips).
    """
    idx = case.bus_index
    n = len(idx)
    off = {(min(a, b), max(a, b)) for a, b in out_of_service}
    keys = {ln.key for ln in case.lines}
    for k in off:
        if k not in keys:
            raise CaseError(f'{case.source}: out_of_service: no line {k[0]}-{k[1]}')
    Y = np.zeros((n, n), dtype=complex)
    for ln in case.lines:
        if ln.key in off:
            continue
        i, j = idx[ln.from_bus], idx[ln.to_bus]
        y = line_admittance(case, ln)
        ysh = 0.5j * ln.b_pu
        Y[i, i] += y + ysh
        Y[j, j] += y + ysh
        Y[i, j] -= y
        Y[j, i] -= y
    for bus, y in (shunts or {}).items():
        Y[idx[bus], idx[bus]] += y
    return Y


def bus_injections(Y: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Complex power injections S = V conj(Y V)."""
    return V * np.conj(Y @ V)


def line_flows(case: ClassicalMultimachineCase, V: np.ndarray) -> list[dict]:
    """Flow at the from end of each line: {from, to, p_pu, q_pu} (S_from = V_f conj(I_f))."""
    idx = case.bus_index
    out = []
    for ln in case.lines:
        vf, vt = V[idx[ln.from_bus]], V[idx[ln.to_bus]]
        i_from = (vf - vt) * line_admittance(case, ln) + vf * 0.5j * ln.b_pu
        s = vf * np.conj(i_from)
        out.append({'from': ln.from_bus, 'to': ln.to_bus, 'p_pu': float(s.real),
                    'q_pu': float(s.imag)})
    return out


@dataclass
class PowerFlowResult:
    V: np.ndarray              # complex bus voltages, case bus order
    S: np.ndarray              # complex injections V conj(Y V)
    iterations: int
    max_mismatch_pu: float
    slack_bus: int

    @property
    def v_pu(self) -> np.ndarray:
        return np.abs(self.V)

    @property
    def angle_rad(self) -> np.ndarray:
        return np.angle(self.V)


def slack_bus(case: ClassicalMultimachineCase) -> int:
    return case.slack_bus if case.slack_bus is not None else case.generators[case.reference].bus


def scheduled_injections(case: ClassicalMultimachineCase) -> np.ndarray:
    """Scheduled complex injections (generator P scheduled minus loads; Q of PQ loads)."""
    idx = case.bus_index
    S = np.zeros(len(idx), dtype=complex)
    for ld in case.loads:
        S[idx[ld.bus]] -= complex(ld.p_pu, ld.q_pu)
    for g in case.generators:
        if g.p_pu is not None:
            S[idx[g.bus]] += g.p_pu
    return S


def solve_power_flow(case: ClassicalMultimachineCase, *, tol: float = 1e-12, max_iter: int = 30,
                     V0: np.ndarray | None = None) -> PowerFlowResult:
    """Newton-Raphson power flow in polar coordinates (slack / PV / PQ)."""
    idx = case.bus_index
    n = len(idx)
    Y = build_ybus(case)
    S_sched = scheduled_injections(case)
    slack = idx[slack_bus(case)]
    pv = sorted(idx[g.bus] for g in case.generators if idx[g.bus] != slack)
    pq = [i for i in range(n) if i != slack and i not in pv]
    vm = np.ones(n)
    va = np.zeros(n)
    if V0 is not None:
        vm, va = np.abs(V0).astype(float), np.angle(V0).astype(float)
    for g in case.generators:
        vm[idx[g.bus]] = g.v_pu
    va[slack] = 0.0 if V0 is None else va[slack]
    non_slack = [i for i in range(n) if i != slack]
    mismatch = np.inf
    for it in range(max_iter + 1):
        V = vm * np.exp(1j * va)
        S = bus_injections(Y, V)
        dS = S_sched - S
        mis = np.concatenate([dS.real[non_slack], dS.imag[pq]])
        mismatch = float(np.max(np.abs(mis))) if mis.size else 0.0
        if mismatch < tol:
            return PowerFlowResult(V, S, it, mismatch, slack_bus(case))
        if it == max_iter:
            break
        # dS/dVa and dS/dVm (complex), standard polar Jacobian
        Ibus = Y @ V
        dS_dVa = 1j * np.diag(V) @ np.conj(np.diag(Ibus) - Y @ np.diag(V))
        dS_dVm = np.diag(V) @ np.conj(Y @ np.diag(V / vm)) + np.diag(np.conj(Ibus) * V / vm)
        J = np.block([[dS_dVa.real[np.ix_(non_slack, non_slack)], dS_dVm.real[np.ix_(non_slack, pq)]],
                      [dS_dVa.imag[np.ix_(pq, non_slack)], dS_dVm.imag[np.ix_(pq, pq)]]])
        try:
            dx = np.linalg.solve(J, mis)
        except np.linalg.LinAlgError:
            raise PowerFlowError(f'{case.source}: singular power-flow Jacobian at iteration {it}') from None
        va[non_slack] += dx[:len(non_slack)]
        vm[pq] += dx[len(non_slack):]
    raise PowerFlowError(f'{case.source}: Newton-Raphson did not converge in {max_iter} iterations '
                         f'(max mismatch {mismatch:.3e} p.u.)')


def given_voltages(case: ClassicalMultimachineCase) -> np.ndarray:
    if case.powerflow is None:
        raise CaseError(f'{case.source}: powerflow: the case has no printed solution')
    return np.array([case.powerflow[b][0] * np.exp(1j * case.powerflow[b][1])
                     for b in case.bus_numbers])


def operating_point(case: ClassicalMultimachineCase) -> np.ndarray:
    """Bus voltages used to initialize the dynamics (given or solved, per ``case.initialization``)."""
    if case.initialization == 'given':
        return given_voltages(case)
    return solve_power_flow(case).V
