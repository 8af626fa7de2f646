"""IEEEST: IEEE stabilizing model (PSS/E *Model Library*, "IEEEST"; IEEE 421.5-1992 PSS1A form).

DYR record: ICONs (input signal code, remote bus) select the input signal; the plant supplies
it (``PssInputs.u``). CONs (PSS/E order)::

    A1 A2 A3 A4 A5 A6 T1 T2 T3 T4 T5 T6 KS LSMAX LSMIN VCU VCL

Block diagram::

    u -> (1 + A5 s + A6 s^2) / ((1 + A1 s + A2 s^2)(1 + A3 s + A4 s^2))   (filter, <= 4 states)
      -> (1 + s T1)/(1 + s T2) -> (1 + s T3)/(1 + s T4)                  (two lead-lags)
      -> KS s T5/(1 + s T6)                                              (washout)
      -> clip to [LSMIN, LSMAX]                                          (static output limit)
    VSS = that, or 0 when VCU > 0 and VCT > VCU, or VCL > 0 and VCT < VCL (output cut-out)

The filter is realized in controllable canonical form of the order n of its denominator
(n = 0..4; unused filter states are held at 0). A lead-lag with T2 = T1 = 0 (T4 = T3 = 0) is
bypassed, as in PSS/E.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from tcsc_sim.plants.standard.base import (ModelDataError, RecordInfo, StandardModel,
                                           check_lead_lag, check_limits, check_nonnegative,
                                           check_positive, lead_lag_output, lead_lag_rhs,
                                           washout_output, washout_rhs)

__all__ = ['PssInputs', 'PssInit', 'Ieeest']


class PssInputs(NamedTuple):
    """``u``: the selected input signal; ``vct``: terminal voltage for the cut-out (None: no
    cut-out test)."""

    u: float
    vct: float | None = None


class PssInit(NamedTuple):
    x: np.ndarray


@dataclass(frozen=True)
class Ieeest(StandardModel):
    """IEEEST data (17 CONs) and equations (module docstring)."""

    a1: float
    a2: float
    a3: float
    a4: float
    a5: float
    a6: float
    t1: float
    t2: float
    t3: float
    t4: float
    t5: float
    t6: float
    ks: float
    lsmax: float
    lsmin: float
    vcu: float
    vcl: float
    record: RecordInfo | None = None

    MODEL = 'IEEEST'
    CON_NAMES = ('A1', 'A2', 'A3', 'A4', 'A5', 'A6', 'T1', 'T2', 'T3', 'T4', 'T5', 'T6', 'KS',
                 'LSMAX', 'LSMIN', 'VCU', 'VCL')
    STATE_NAMES = ('z1', 'z2', 'z3', 'z4', 'x_ll1', 'x_ll2', 'x_wo')
    LIMITS = (('vss', 'LSMIN', 'LSMAX', 'static output'),)

    def __post_init__(self) -> None:
        rec = self._check_common()
        for name in ('A1', 'A2', 'A3', 'A4', 'A5', 'A6'):
            check_nonnegative(rec, name, getattr(self, name.lower()))
        check_lead_lag(rec, 'T1', self.t1, 'T2', self.t2)
        check_lead_lag(rec, 'T3', self.t3, 'T4', self.t4)
        check_nonnegative(rec, 'T5', self.t5)
        check_positive(rec, 'T6', self.t6, 'the washout KS sT5/(1 + sT6) divides by it')
        check_limits(rec, 'LSMIN', self.lsmin, 'LSMAX', self.lsmax)
        check_nonnegative(rec, 'VCU', self.vcu, '0 disables the upper cut-out')
        check_nonnegative(rec, 'VCL', self.vcl, '0 disables the lower cut-out')
        # (1 + A1 s + A2 s^2)(1 + A3 s + A4 s^2) = 1 + a1 s + a2 s^2 + a3 s^3 + a4 s^4
        den = (1.0, self.a1 + self.a3, self.a2 + self.a4 + self.a1 * self.a3,
               self.a1 * self.a4 + self.a2 * self.a3, self.a2 * self.a4)
        n = max((k for k in range(5) if den[k] != 0.0), default=0)
        m = 2 if self.a6 != 0.0 else (1 if self.a5 != 0.0 else 0)
        if m > n:
            field = 'A6' if m == 2 else 'A5'
            raise ModelDataError(rec, field, f'the filter numerator 1 + A5 s + A6 s^2 has order '
                                             f'{m} above its denominator order {n} (improper); '
                                             f'{field} = 0 or a higher-order denominator '
                                             f'(A1..A4) is required')
        object.__setattr__(self, '_den', den)
        object.__setattr__(self, '_order', n)

    @property
    def filter_order(self) -> int:
        return self._order

    def _filter(self, x, u):
        """(derivatives of z1..z4, filter output)."""
        n, a = self._order, self._den
        z = [x[k] for k in range(4)]
        zero = 0.0 * x[0]
        if n == 0:
            return [zero] * 4, u + zero
        top = (u - z[0] - sum(a[k] * z[k] for k in range(1, n))) / a[n]
        w = z[:n] + [top]                       # z, z', ..., z^(n)
        dz = [w[k + 1] + zero for k in range(n)] + [zero] * (4 - n)
        num = [1.0, self.a5, self.a6]
        y = sum(num[k] * w[k] for k in range(min(3, n + 1)))
        return dz, y + zero

    def _unlimited(self, x, u):
        dz, v4 = self._filter(x, u)
        v5 = lead_lag_output(x[4], v4, self.t1, self.t2)
        v6 = lead_lag_output(x[5], v5, self.t3, self.t4)
        v7 = self.ks * washout_output(x[6], v6, self.t5, self.t6)
        return dz, v4, v5, v6, v7

    def output(self, x, inputs: PssInputs):
        """VSS (limited, with the cut-out)."""
        v7 = self._unlimited(x, inputs.u)[4]
        vss = np.clip(v7, self.lsmin, self.lsmax)
        if inputs.vct is not None:
            cut = ((self.vcu > 0.0) & (inputs.vct > self.vcu)) | (
                (self.vcl > 0.0) & (inputs.vct < self.vcl))
            vss = np.where(cut, 0.0, vss)
        return vss if np.ndim(vss) else float(vss)

    def derivatives(self, x, inputs: PssInputs):
        dz, v4, v5, v6, _ = self._unlimited(x, inputs.u)
        return np.array(dz + [lead_lag_rhs(x[4], v4, self.t1, self.t2),
                              lead_lag_rhs(x[5], v5, self.t3, self.t4),
                              washout_rhs(x[6], v6, self.t6)])

    def initialize(self, u0: float) -> PssInit:
        """Equilibrium for a constant input ``u0`` (output 0)."""
        x = np.zeros(7)
        if self._order >= 1:
            x[0] = u0
        x[4:7] = u0
        return PssInit(x)
