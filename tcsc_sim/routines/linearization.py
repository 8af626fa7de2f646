"""Linearization of the classical multimachine model (Sec. 2.5) and its modes.

Linearization of the classical multimachine model at an equilibrium with the TCSC bus variables
eliminated: since (2.64) is linear in V_TCSC, eliminating y is exact through
Yred(u) = Yr1 - Yr2 Yr4(u)^-1 Yr3 and dYred/du_k = Yr2 Yr4^-1 (j F_k) Yr4^-1 Yr3
(implicit-function derivative of (4.9): H' = -(dg/dy)^-1 dg/ddelta).

Two formulations:
* ``absolute``: all nG machines, x = [delta_1..delta_nG, omega_1..omega_nG] (the plant). It has a
  zero eigenvalue (common angle) and a real common-speed eigenvalue; these are not reported as modes.
* ``relative``: the dissertation's (2.51)-(2.52) with the reference fixed (delta_ref, omega_ref = 1),
  x = [delta_i - delta_ref, omega_i] for i != ref (dimension 2(nG-1)), the controllers' design form.

Outputs C: relative rotor angles (rad). B: d(dx/dt)/du per TCSC.

The eigen-analysis is ``tcsc_sim.routines.modes`` and the critical clearing time ``tcsc_sim.routines.cct``; both are
re-exported here (``Mode``, ``critical_clearing_time``, ``is_stable_after_fault``, ``CctResult``)
for the importers of this module.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from tcsc_sim.events import Scenario
from tcsc_sim.routines.modes import Mode, eigen_modes, participation_factors
from tcsc_sim.grid.network import PSPNetwork, build_psp_network, operating_conditions

if TYPE_CHECKING:
    from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase


@dataclass
class LinearModel:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    state_names: list[str]
    x0: np.ndarray                  # equilibrium state (angles rad, speeds p.u.)
    formulation: str
    transconductances: bool


def power_jacobians(net: PSPNetwork, delta_abs: np.ndarray, u) -> tuple[np.ndarray, np.ndarray]:
    """(dPe/ddelta (nG x nG), dPe/du (nG x m)) with the TCSC bus phasors eliminated."""
    u = np.asarray(u, dtype=float).reshape(net.n_tcsc)
    e = net.E * np.exp(1j * np.asarray(delta_abs, dtype=float))
    Y = net.reduced_admittance(u)
    I = Y @ e
    # Pe_i = Re(conj(e_i) I_i); d/d delta_j: conj(e_i) Y_ij (j e_j) + delta_ij (-j conj(e_i)) I_i
    dP_dd = (np.conj(e)[:, None] * Y * (1j * e)[None, :]).real
    dP_dd[np.diag_indices_from(dP_dd)] += (-1j * np.conj(e) * I).real
    m = net.n_tcsc
    dP_du = np.zeros((len(e), m))
    if m and net.Yr4_0.shape[0] and net.F.shape[1]:
        Yr4 = net.Yr4(u)
        X = np.linalg.solve(Yr4, net.Yr3)                      # Yr4^-1 Yr3
        L = np.linalg.solve(Yr4.T, net.Yr2.T).T                # Yr2 Yr4^-1
        for k in range(m):
            dY = L @ (1j * net.F[k]) @ X
            dP_du[:, k] = (np.conj(e) * (dY @ e)).real
    return dP_dd, dP_du


def kron_g_free(net: PSPNetwork) -> PSPNetwork:
    """The network whose fully reduced admittance is j Im(Yred(0)) (G zeroed after the Kron
    reduction (2.54)-(2.55)); it has no TCSC input (B = 0)."""
    nG = net.Yr1.shape[0]
    Y = net.reduced_admittance(np.zeros(net.n_tcsc))
    return PSPNetwork(Yr1=1j * Y.imag, Yr2=np.zeros((nG, 0), complex), Yr3=np.zeros((0, nG), complex),
                      Yr4_0=np.zeros((0, 0), complex), F=np.zeros((net.n_tcsc, 0, 0)),
                      tcsc_buses=list(net.tcsc_buses), E=net.E, transconductances=False,
                      bus_order=[], phasor_index=-np.ones(2 * net.n_tcsc, dtype=int))


class EquilibriumError(RuntimeError):
    """Newton's method found no equilibrium (message gives the residual)."""


@dataclass
class Equilibrium:
    delta_abs: np.ndarray        # absolute angles (reference machine at its case angle)
    omega_pu: float              # common speed (1 unless the topology changes the power balance)
    residual_pu: float
    iterations: int


def find_equilibrium(case: ClassicalMultimachineCase, u=None, *, out_of_service=(),
                     transconductances: bool = True, delta_guess: np.ndarray | None = None,
                     tol: float = 1e-12, max_iter: int = 50) -> Equilibrium:
    """Steady state of the plant (all machines integrated, damping D_i (omega_i - 1)).

    Unknowns: the nG - 1 angles relative to the reference and the common speed omega_s; equations
    Pm_i - Pe_i(delta, u) - D_i (omega_s - 1) = 0 for every machine (Newton, analytic Jacobian).
    With the pre-fault topology and u = 0 this returns the case equilibrium (omega_s = 1); after a
    line trip the losses change and the classical model without governors settles at omega_s != 1.
    """
    op = operating_conditions(case)
    net = build_psp_network(case, transconductances=transconductances,
                            out_of_service=out_of_service, op=op)
    nG, m = case.n_gen, len(case.tcscs)
    u = np.zeros(m) if u is None else np.asarray(u, dtype=float).reshape(m)
    if transconductances:
        Pm = op.Pm
    else:      # as in the G = 0 plant: Pm = Pe of the pre-fault G = 0 network at the case angles
        Pm = build_psp_network(case, transconductances=False, op=op).electrical_power(
            np.angle(op.E), np.zeros(m))
    Dv = np.array([g.D for g in case.generators])
    d = np.angle(op.E) if delta_guess is None else np.array(delta_guess, dtype=float)
    ref = case.reference
    o = [i for i in range(nG) if i != ref]
    w = 1.0
    res = np.inf
    for it in range(max_iter + 1):
        F = Pm - net.electrical_power(d, u) - Dv * (w - 1.0)
        res = float(np.max(np.abs(F)))
        if res < tol:
            return Equilibrium(d, w, res, it)
        dP_dd, _ = power_jacobians(net, d, u)
        J = np.hstack([-dP_dd[:, o], -Dv[:, None]])
        try:
            step = np.linalg.solve(J, -F)
        except np.linalg.LinAlgError:
            break
        d = d.copy()
        d[o] += step[:-1]
        w += step[-1]
    raise EquilibriumError(f'no equilibrium found (max mismatch {res:.3e} p.u. after {max_iter} '
                           'Newton iterations)')


def linearize(case: ClassicalMultimachineCase, *, transconductances: bool = True, u0=None,
              formulation: str = 'absolute', delta_abs: np.ndarray | None = None,
              net: PSPNetwork | None = None, D: np.ndarray | None = None,
              g_zero_stage: str = 'psp') -> LinearModel:
    """A, B, C at the case equilibrium (pre-fault network, u = u0 = 0 by default).

    ``transconductances=False`` zeroes G: with ``g_zero_stage='psp'`` in Yr1..Yr4 after the first
    reduction (the controllers' design model (4.2)-(4.11)); with ``'kron'`` in the fully reduced
    Yint (2.55) (no TCSC input then). Only the Jacobians enter A, B, C; the angles are the case
    equilibrium angles in both variants.
    """
    if formulation not in ('absolute', 'relative'):
        raise ValueError(f"formulation must be 'absolute' or 'relative', got {formulation!r}")
    if g_zero_stage not in ('psp', 'kron'):
        raise ValueError(f"g_zero_stage must be 'psp' or 'kron', got {g_zero_stage!r}")
    op = operating_conditions(case)
    if net is None:
        if transconductances or g_zero_stage == 'psp':
            net = build_psp_network(case, transconductances=transconductances, op=op)
        else:
            net = kron_g_free(build_psp_network(case, op=op))
    nG, m = case.n_gen, len(case.tcscs)
    u0 = np.zeros(m) if u0 is None else np.asarray(u0, dtype=float).reshape(m)
    if delta_abs is None:
        d0 = np.angle(op.E) if not np.any(u0) else \
            find_equilibrium(case, u0, transconductances=net.transconductances).delta_abs
    else:
        d0 = np.asarray(delta_abs, dtype=float)
    M = np.array([g.M for g in case.generators])
    Dv = np.array([g.D for g in case.generators]) if D is None else np.asarray(D, dtype=float)
    dP_dd, dP_du = power_jacobians(net, d0, u0)
    wb = case.omega_b
    ids = case.machine_ids
    if formulation == 'absolute':
        A = np.zeros((2 * nG, 2 * nG))
        A[:nG, nG:] = wb * np.eye(nG)
        A[nG:, :nG] = -dP_dd / M[:, None]
        A[nG:, nG:] = -np.diag(Dv / M)
        B = np.zeros((2 * nG, m))
        B[nG:] = -dP_du / M[:, None]
        others = [i for i in range(nG) if i != case.reference]
        C = np.zeros((nG - 1, 2 * nG))
        for r, i in enumerate(others):
            C[r, i] = 1.0
            C[r, case.reference] = -1.0
        names = [f'delta_{ids[i]}' for i in range(nG)] + [f'omega_{ids[i]}' for i in range(nG)]
        x0 = np.concatenate([d0, np.ones(nG)])
    else:
        o = [i for i in range(nG) if i != case.reference]
        n = len(o)
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = wb * np.eye(n)
        A[n:, :n] = -dP_dd[np.ix_(o, o)] / M[o][:, None]
        A[n:, n:] = -np.diag(Dv[o] / M[o])
        B = np.zeros((2 * n, m))
        B[n:] = -dP_du[o] / M[o][:, None]
        C = np.hstack([np.eye(n), np.zeros((n, n))])
        names = [f'delta_{ids[i]}' for i in o] + [f'omega_{ids[i]}' for i in o]
        x0 = np.concatenate([d0[o] - d0[case.reference], np.ones(n)])
    return LinearModel(A=A, B=B, C=C, state_names=names, x0=x0, formulation=formulation,
                       transconductances=net.transconductances)


def modes(model: LinearModel, *, min_freq_hz: float = 1e-3, top_participants: int = 3) -> list[Mode]:
    """Oscillatory modes (Im > 0) of ``model.A``, lowest damping ratio first, with participation
    factors by state name (``tcsc_sim.routines.modes.eigen_modes``)."""
    return eigen_modes(model.A, model.state_names, min_freq_hz=min_freq_hz,
                       top_participants=top_participants, order='damping')


def machine_participation(model: LinearModel, mode: Mode) -> dict[str, float]:
    """Participation of each machine (angle + speed factors summed) in ``mode``."""
    lam, pf = participation_factors(model.A)
    i = int(np.argmin(np.abs(lam - mode.eigenvalue)))
    p = pf[:, i] / pf[:, i].sum()
    out: dict[str, float] = {}
    for name, val in zip(model.state_names, p):
        mach = name.split('_', 1)[1]
        out[mach] = out.get(mach, 0.0) + float(val)
    return out


def step_convergence(case, scenario: Scenario, *, controller_factory: Callable | None = None,
                     h_s: float | None = None, substeps: int = 1, **sim_options) -> float:
    """Max |relative-angle change| (rad) when the integration step is halved (substeps x 2).

    The accuracy criterion of the plants: < 1e-6 rad over the run. The control sampling h_s is
    unchanged; only the integration sub-steps inside each interval are doubled.
    """
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    runs = []
    for n in (substeps, 2 * substeps):
        sim = make_simulator(case, scenario, h_s=h_s, substeps=n, **sim_options)
        ctrl = controller_factory(sim) if controller_factory is not None else None
        runs.append(run_closed_loop(sim, ctrl).rel_angles_rad)
    return float(np.max(np.abs(runs[0] - runs[1])))
