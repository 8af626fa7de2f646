"""TGOV1: steam turbine-governor (PSS/E *Model Library*, "TGOV1").

DYR CONs (PSS/E order; per unit on the machine base MBASE, time constants in s)::

    R T1 VMAX VMIN T2 T3 Dt

Block diagram::

    (PREF - Δω)/R -> 1/(1 + s T1), non-windup limits VMIN, VMAX   -> valve (state)
    valve -> (1 + s T2)/(1 + s T3)                                 -> x_ll  (state)
    PMECH = y_ll - Dt Δω

Δω is the machine's per-unit speed deviation (GENROU's ``speed``); at equilibrium (Δω = 0)
valve = x_ll = PMECH0 and PREF = R PMECH0 (PSS/E's reference is in the speed units of the
summing junction).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from tcsc_sim.plants.standard.base import (ModelInitError, RecordInfo, StandardModel,
                                           check_limits, check_nonnegative, check_positive,
                                           lead_lag_output, lead_lag_rhs, nonwindup_lag_rhs,
                                           nonwindup_output)

__all__ = ['GovernorInputs', 'GovernorInit', 'Tgov1']


class GovernorInputs(NamedTuple):
    """``speed``: per-unit speed deviation Δω; ``pref``: the reference from ``initialize``."""

    speed: float
    pref: float


class GovernorInit(NamedTuple):
    x: np.ndarray
    pref: float


@dataclass(frozen=True)
class Tgov1(StandardModel):
    """TGOV1 data (CONs R, T1, VMAX, VMIN, T2, T3, Dt) and equations (module docstring)."""

    r: float
    t1: float
    vmax: float
    vmin: float
    t2: float
    t3: float
    dt: float
    record: RecordInfo | None = None

    MODEL = 'TGOV1'
    CON_NAMES = ('R', 'T1', 'VMAX', 'VMIN', 'T2', 'T3', 'Dt')
    STATE_NAMES = ('valve', 'x_ll')
    LIMITS = (('valve', 'VMIN', 'VMAX', 'non-windup'),)

    def __post_init__(self) -> None:
        rec = self._check_common()
        check_positive(rec, 'R', self.r, 'the droop divides the speed error')
        check_positive(rec, 'T1', self.t1, 'the valve lag 1/(1 + sT1) divides by it')
        check_limits(rec, 'VMIN', self.vmin, 'VMAX', self.vmax)
        check_nonnegative(rec, 'T2', self.t2)
        check_positive(rec, 'T3', self.t3, 'the turbine lead-lag (1 + sT2)/(1 + sT3) divides '
                                           'by it')

    def output(self, x, inputs: GovernorInputs):
        """PMECH."""
        valve = nonwindup_output(x[0], self.vmin, self.vmax)
        return lead_lag_output(x[1], valve, self.t2, self.t3) - self.dt * inputs.speed

    def derivatives(self, x, inputs: GovernorInputs):
        u = (inputs.pref - inputs.speed) / self.r
        d_valve = nonwindup_lag_rhs(x[0], u, 1.0, self.t1, self.vmin, self.vmax)
        valve = nonwindup_output(x[0], self.vmin, self.vmax)
        d_ll = lead_lag_rhs(x[1], valve, self.t2, self.t3)
        return np.array([d_valve + 0.0 * x[1], d_ll + 0.0 * x[0]])

    def project(self, x):
        x = np.array(x, dtype=float, copy=True)
        x[0] = np.clip(x[0], self.vmin, self.vmax)
        return x

    def initialize(self, pm0: float) -> GovernorInit:
        """Equilibrium delivering ``pm0`` (p.u. MBASE) at Δω = 0.

        Raises
        ------
        ModelInitError
            PMECH0 above VMAX or below VMIN (the valve would have to sit outside its limits).
        """
        rec = self._rec()
        for name, lim, bad in (('VMAX', self.vmax, pm0 > self.vmax),
                               ('VMIN', self.vmin, pm0 < self.vmin)):
            if bad:
                raise ModelInitError(rec, name, f'the power-flow operating point needs the valve '
                                                f'at PMECH0 = {pm0:.6g}, beyond {name} = {lim:.6g};'
                                                f' the set point violates {name}')
        return GovernorInit(np.array([pm0, pm0]), self.r * pm0)
