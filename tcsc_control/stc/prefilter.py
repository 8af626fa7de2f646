"""Lead-lag output prefilter (5.77): dyf/dt = [y + T1 dy/dt - yf] / T2, i.e. Yf/Y = (1 + s T1)/(1 + s T2).

[NS] The discretization is not given. Tustin (bilinear) discretization at the control period h is
used: it needs no separate derivative estimate of y, keeps the DC gain 1 and the high-frequency gain
T1/T2 exactly, and maps the stable pole -1/T2 inside the unit circle for every h > 0:

    yf_k = [(2 T1 + h) y_k + (h - 2 T1) y_{k-1} - (h - 2 T2) yf_{k-1}] / (2 T2 + h)

The filter starts in steady state at its first input (yf_0 = y_0).
"""
from __future__ import annotations

import math

from tcsc_control.interface import ControllerConfigError, ControllerInputError


class LeadLag:
    def __init__(self, t1_s: float = 0.2, t2_s: float = 0.05, h_s: float = 1.0 / 60.0) -> None:
        if not (t1_s >= 0 and t2_s > 0 and h_s > 0):
            raise ControllerConfigError(f'lead-lag needs T1 >= 0, T2 > 0, h > 0; got {t1_s}, {t2_s}, {h_s}')
        d = 2.0 * t2_s + h_s
        self.b0 = (2.0 * t1_s + h_s) / d
        self.b1 = (h_s - 2.0 * t1_s) / d
        self.a1 = (h_s - 2.0 * t2_s) / d
        self.t1_s, self.t2_s, self.h_s = t1_s, t2_s, h_s
        self.reset()

    def reset(self) -> None:
        self._y_prev: float | None = None
        self._yf_prev = 0.0

    def step(self, y: float) -> float:
        if not math.isfinite(y):
            raise ControllerInputError('lead-lag input must be finite (reject before filtering)')
        if self._y_prev is None:
            self._y_prev = y
            self._yf_prev = y
            return y
        yf = self.b0 * y + self.b1 * self._y_prev - self.a1 * self._yf_prev
        self._y_prev = y
        self._yf_prev = yf
        return yf
