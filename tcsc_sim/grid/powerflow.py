"""Bus admittance matrix, Newton-Raphson AC power flow and line flows (Appendix B data, real grids).

Bus types: the slack bus (the reference machine's bus unless the case names ``slack_bus``) holds
V = its generator's v_pu and the angle ``slack_angle_deg`` (0 unless given; PSS/E: the swing
bus's VA); the other generator buses are PV (scheduled P = p_pu - local load, |V| = v_pu, i.e.
PSS/E's PG and VS; Q limits are not enforced); all other buses are PQ with the case loads. Fixed
bus shunts and branch end shunts are part of the Ybus. The start is flat unless the buses carry
``v_start_pu``/``angle_start_deg`` (a RAW file's VM/VA): only the start, never the answer.
``operating_point(case)`` returns the bus voltages the dynamics are initialized from: the case's
printed ``powerflow`` solution when ``initialization: given`` (the reference choice for
Appendix B), else the solved flow.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tcsc_sim.case import CaseError

if TYPE_CHECKING:
    from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase


class PowerFlowError(CaseError, RuntimeError):
    """Newton-Raphson did not converge (message gives iterations, the final mismatch and the bus
    where it is largest, ``bus``). A CaseError: the case's schedule has no solution from its start."""

    def __init__(self, message: str, bus: int | None = None) -> None:
        super().__init__(message)
        self.bus = bus


def line_admittance(case: ClassicalMultimachineCase, line) -> complex:
    """Series admittance of ``line`` at nominal TCSC compensation."""
    return 1.0 / case.tcsc_line_impedance(line)


def branch_matrix(case: ClassicalMultimachineCase, ln) -> tuple[complex, complex, complex, complex]:
    """(Yff, Yft, Ytf, Ytt) of one branch circuit (the ``Line`` docstring's pi / transformer model)."""
    y = line_admittance(case, ln)
    ysh = 0.5j * ln.b_pu
    if not ln.is_transformer:
        return (y + ysh + complex(ln.g_from_pu, ln.b_from_pu), -y, -y,
                y + ysh + complex(ln.g_to_pu, ln.b_to_pu))
    a = ln.tap * np.exp(1j * np.radians(ln.shift_deg))
    return ((y + ysh) / abs(a) ** 2 + complex(ln.g_from_pu, ln.b_from_pu), -y / np.conj(a),
            -y / a, y + ysh + complex(ln.g_to_pu, ln.b_to_pu))


def build_ybus(case: ClassicalMultimachineCase, *, out_of_service=(),
               shunts: dict[int, complex] | None = None) -> np.ndarray:
    """Ybus (N x N, case bus order) of the branches (charging, taps and end shunts included) and
    the case's fixed bus shunts, plus optional extra bus shunts (the load admittances).

    ``out_of_service``: iterable of lines left out (line trips): (from, to) = every circuit
    between the two buses, (from, to, ckt) = that circuit.
    """
    idx = case.bus_index
    n = len(idx)
    off = case.circuits_out(out_of_service)
    Y = np.zeros((n, n), dtype=complex)
    for ln in case.lines:
        if ln.circuit_key in off:
            continue
        i, j = idx[ln.from_bus], idx[ln.to_bus]
        if ln.is_transformer or ln.has_end_shunts:
            yff, yft, ytf, ytt = branch_matrix(case, ln)
            Y[i, i] += yff
            Y[j, j] += ytt
            Y[i, j] += yft
            Y[j, i] += ytf
            continue
        y = line_admittance(case, ln)
        ysh = 0.5j * ln.b_pu
        Y[i, i] += y + ysh
        Y[j, j] += y + ysh
        Y[i, j] -= y
        Y[j, i] -= y
    for sh in case.shunts:
        Y[idx[sh.bus], idx[sh.bus]] += complex(sh.g_pu, sh.b_pu)
    for bus, y in (shunts or {}).items():
        Y[idx[bus], idx[bus]] += y
    return Y


def bus_injections(Y: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Complex power injections S = V conj(Y V)."""
    return V * np.conj(Y @ V)


def line_flows(case: ClassicalMultimachineCase, V: np.ndarray) -> list[dict]:
    """Flow at the from end of each branch circuit: {from, to, ckt, p_pu, q_pu}
    (S_from = V_f conj(I_f), I_f = Yff V_f + Yft V_t)."""
    idx = case.bus_index
    out = []
    for ln in case.lines:
        vf, vt = V[idx[ln.from_bus]], V[idx[ln.to_bus]]
        if ln.is_transformer or ln.has_end_shunts:
            yff, yft, _, _ = branch_matrix(case, ln)
            i_from = yff * vf + yft * vt
        else:
            i_from = (vf - vt) * line_admittance(case, ln) + vf * 0.5j * ln.b_pu
        s = vf * np.conj(i_from)
        out.append({'from': ln.from_bus, 'to': ln.to_bus, 'ckt': ln.ckt, 'p_pu': float(s.real),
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
    """Newton-Raphson power flow in polar coordinates (slack / PV / PQ).

    Parameters
    ----------
    case : ClassicalMultimachineCase
    tol : float
        Largest allowed P/Q mismatch (p.u.).
    max_iter : int
    V0 : complex ndarray, optional
        Start (case bus order); default the buses' ``v_start_pu``/``angle_start_deg`` where given,
        else flat, with the slack at ``slack_angle_deg``. PV and slack magnitudes are always their
        set-points.

    Raises
    ------
    PowerFlowError
        No convergence in ``max_iter`` iterations, a singular Jacobian or a diverging iterate
        (the message names the bus of the largest mismatch).
    """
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
    else:
        for k, b in enumerate(case.buses):
            if b.v_start_pu is not None:
                vm[k] = b.v_start_pu
            if b.angle_start_deg is not None:
                va[k] = np.radians(b.angle_start_deg)
    for g in case.generators:
        vm[idx[g.bus]] = g.v_pu
    va[slack] = (np.radians(case.slack_angle_deg) if case.slack_angle_deg else 0.0) \
        if V0 is None else va[slack]
    non_slack = [i for i in range(n) if i != slack]
    mismatch = np.inf
    for it in range(max_iter + 1):
        V = vm * np.exp(1j * va)
        S = bus_injections(Y, V)
        dS = S_sched - S
        mis = np.concatenate([dS.real[non_slack], dS.imag[pq]])
        mismatch = float(np.max(np.abs(mis))) if mis.size else 0.0
        if not np.isfinite(mismatch):
            raise PowerFlowError(f'{case.source}: Newton-Raphson diverged (non-finite mismatch at '
                                 f'iteration {it}); the schedule has no solution from this start')
        err = np.zeros(n)
        err[non_slack] = np.abs(dS.real[non_slack])
        err[pq] = np.maximum(err[pq], np.abs(dS.imag[pq]))
        worst = case.bus_numbers[int(np.argmax(err))]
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
            raise PowerFlowError(f'{case.source}: singular power-flow Jacobian at iteration {it}',
                                 worst) from None
        va[non_slack] += dx[:len(non_slack)]
        vm[pq] += dx[len(non_slack):]
    raise PowerFlowError(f'{case.source}: Newton-Raphson did not converge in {max_iter} iterations '
                         f'(max mismatch {mismatch:.3e} p.u., largest at bus {worst})', worst)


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
