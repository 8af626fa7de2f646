"""Excitation systems SEXS, IEEEX1 and EXDC2 (PSS/E *Model Library*; IEEE Std 421.5-2016).

Common inputs (:class:`ExciterInputs`): ``ecomp`` (PSS/E ECOMP, the terminal voltage magnitude;
no load compensation here), ``vref`` (the set point found by ``initialize``), ``vs`` (VOTHSG, a
stabilizer output, 0 by default) and ``vt`` (ETERM, used by EXDC2's limits; ``ecomp`` when
omitted). The output is EFD (:meth:`output`), on the machine's EFD base.

SEXS (PSS/E "SEXS", simplified excitation system; CONs TA/TB, TB, K, TE, EMIN, EMAX)::

    u = VREF - ECOMP + VOTHSG
    (1 + s TA)/(1 + s TB), TA = (TA/TB) TB        -> x_ll (lead-lag state)
    K/(1 + s TE), non-windup limits EMIN, EMAX    -> EFD   (TE = 0: EFD = clip(K y_ll))

IEEEX1 (PSS/E "IEEEX1", 1979 IEEE Type 1 / 1981 IEEE DC1; IEEE 421.5-2016 Sec. 5.1 DC1A) and
EXDC2 (PSS/E "EXDC2", 1981 IEEE DC2; IEEE 421.5-2016 Sec. 5.2 DC2A). CONs, both::

    TR KA TA TB TC VRMAX VRMIN KE TE KF TF1 SWITCH E1 SE(E1) E2 SE(E2)

    1/(1 + s TR) on ECOMP                          -> vm     (TR = 0: bypassed, vm = ECOMP)
    u = VREF - vm + VOTHSG - VF
    (1 + s TC)/(1 + s TB)                          -> x_ll   (TB = TC = 0: bypassed)
    KA/(1 + s TA), non-windup limits               -> VR     (TA = 0: VR = clip(KA y_ll))
        IEEEX1 (DC1A): VRMIN <= VR <= VRMAX
        EXDC2  (DC2A): VRMIN ETERM <= VR <= VRMAX ETERM  (limits proportional to terminal voltage)
    T_E dEFD/dt = VR - (KE + SE(EFD)) EFD          -> EFD    (SE: PSS/E quadratic through
                                                               (E1, SE(E1)), (E2, SE(E2)))
    VF = s KF/(1 + s TF1) EFD                      -> xf     (KF = 0: no feedback)

SWITCH is read and not used (it does not appear in either block diagram). KE = 0: PSS/E sets an
effective KE at initialization so that VR = VRMAX/10 (KE = VRMAX/(10 EFD0) - SE(EFD0); PSS/E
PAGV2 Sec. 15.2.4 as OpenIPSL's ``calculate_dc_exciter_params`` reads it); the effective value is
in ``ExciterInit.model``, which the caller integrates with.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from tcsc_sim.plants.standard.base import (ModelDataError, ModelInitError, QuadraticSaturation,
                                           RecordInfo, StandardModel, check_lead_lag,
                                           check_limits, check_nonnegative, check_positive,
                                           lead_lag_output, lead_lag_rhs, nonwindup_lag_rhs,
                                           nonwindup_output, washout_output, washout_rhs)

__all__ = ['ExciterInputs', 'ExciterInit', 'Sexs', 'Ieeex1', 'Exdc2']


class ExciterInputs(NamedTuple):
    ecomp: float
    vref: float
    vs: float = 0.0
    vt: float | None = None


class ExciterInit(NamedTuple):
    """States at equilibrium, the reference that holds them, and the model to integrate (the
    same model, or a copy with PSS/E's effective KE when KE = 0)."""

    x: np.ndarray
    vref: float
    model: 'StandardModel'


def _limit_error(rec, name, limit, value, what, label=None):
    side = 'above' if name.endswith('MAX') else 'below'
    return ModelInitError(rec, name, f'the power-flow operating point needs {what} = {value:.6g} '
                                     f'at equilibrium, {side} the limit {label or name} = '
                                     f'{limit:.6g}; the set point violates {name}')


@dataclass(frozen=True)
class Sexs(StandardModel):
    """SEXS data (PSS/E CONs TA/TB, TB, K, TE, EMIN, EMAX) and equations (module docstring)."""

    ta_tb: float
    tb: float
    k: float
    te: float
    emin: float
    emax: float
    record: RecordInfo | None = None

    MODEL = 'SEXS'
    CON_NAMES = ('TA/TB', 'TB', 'K', 'TE', 'EMIN', 'EMAX')
    STATE_NAMES = ('x_ll', 'efd')
    LIMITS = (('efd', 'EMIN', 'EMAX', 'non-windup'),)

    def __post_init__(self) -> None:
        rec = self._check_common()
        check_nonnegative(rec, 'TA/TB', self.ta_tb)
        check_positive(rec, 'TB', self.tb, 'SEXS gives TA as TA/TB and divides by TB')
        check_positive(rec, 'K', self.k, 'the set point is ECOMP + EFD/K')
        check_nonnegative(rec, 'TE', self.te, 'TE = 0 makes the exciter a static gain')
        check_limits(rec, 'EMIN', self.emin, 'EMAX', self.emax)

    @property
    def ta(self) -> float:
        return self.ta_tb * self.tb

    def _u(self, inputs):
        return inputs.vref - inputs.ecomp + inputs.vs

    def output(self, x, inputs: ExciterInputs | None = None):
        """EFD."""
        if self.te == 0.0:
            y = lead_lag_output(x[0], self._u(inputs), self.ta, self.tb)
            return nonwindup_output(self.k * y, self.emin, self.emax)
        return nonwindup_output(x[1], self.emin, self.emax)

    def derivatives(self, x, inputs: ExciterInputs):
        u = self._u(inputs)
        y = lead_lag_output(x[0], u, self.ta, self.tb)
        d_ll = lead_lag_rhs(x[0], u, self.ta, self.tb)
        if self.te == 0.0:
            d_efd = 0.0 * x[1]
        else:
            d_efd = nonwindup_lag_rhs(x[1], y, self.k, self.te, self.emin, self.emax)
        return np.array([d_ll + 0.0 * x[1], d_efd + 0.0 * x[0]])

    def project(self, x):
        x = np.array(x, dtype=float, copy=True)
        x[1] = np.clip(x[1], self.emin, self.emax)
        return x

    def initialize(self, efd0: float, ecomp0: float) -> ExciterInit:
        rec = self._rec()
        if efd0 > self.emax:
            raise _limit_error(rec, 'EMAX', self.emax, efd0, 'EFD')
        if efd0 < self.emin:
            raise _limit_error(rec, 'EMIN', self.emin, efd0, 'EFD')
        u0 = efd0 / self.k
        return ExciterInit(np.array([u0, efd0]), ecomp0 + u0, self)


@dataclass(frozen=True)
class _DcExciter(StandardModel):
    """IEEEX1 / EXDC2: the DC commutator exciter with rate feedback (module docstring)."""

    tr: float
    ka: float
    ta: float
    tb: float
    tc: float
    vrmax: float
    vrmin: float
    ke: float
    te: float
    kf: float
    tf1: float
    switch: float
    e1: float
    se1: float
    e2: float
    se2: float
    record: RecordInfo | None = None
    #: PSS/E's effective KE when the record has KE = 0 (set by ``initialize``)
    ke_effective: float | None = None

    CON_NAMES = ('TR', 'KA', 'TA', 'TB', 'TC', 'VRMAX', 'VRMIN', 'KE', 'TE', 'KF', 'TF1',
                 'SWITCH', 'E1', 'SE(E1)', 'E2', 'SE(E2)')
    STATE_NAMES = ('vm', 'x_ll', 'vr', 'efd', 'xf')
    LIMITS = (('vr', 'VRMIN', 'VRMAX', 'non-windup'),)
    #: VR limits multiplied by ETERM (EXDC2)
    LIMITS_TIMES_VT = False

    def __post_init__(self) -> None:
        rec = self._check_common()
        check_nonnegative(rec, 'TR', self.tr, 'TR = 0 bypasses the transducer')
        check_positive(rec, 'KA', self.ka, 'the set point is ECOMP + VR/KA')
        check_nonnegative(rec, 'TA', self.ta, 'TA = 0 makes the regulator a static gain')
        check_lead_lag(rec, 'TC', self.tc, 'TB', self.tb)
        check_limits(rec, 'VRMIN', self.vrmin, 'VRMAX', self.vrmax)
        check_positive(rec, 'TE', self.te, 'the exciter integrates (VR - VFE)/TE')
        check_nonnegative(rec, 'KF', self.kf)
        if self.kf != 0.0:
            check_positive(rec, 'TF1', self.tf1, 'the rate feedback sKF/(1 + sTF1) divides by it')
        else:
            check_nonnegative(rec, 'TF1', self.tf1)
        sat = QuadraticSaturation(rec, self.e1, self.se1, self.e2, self.se2,
                                  ('E1', 'SE(E1)', 'E2', 'SE(E2)'))
        object.__setattr__(self, '_sat', sat)

    @property
    def saturation(self) -> QuadraticSaturation:
        return self._sat

    @property
    def ke_used(self) -> float:
        return self.ke if self.ke_effective is None else self.ke_effective

    def vr_limits(self, inputs: ExciterInputs | None = None):
        if not self.LIMITS_TIMES_VT:
            return self.vrmin, self.vrmax
        vt = inputs.ecomp if inputs.vt is None else inputs.vt
        return self.vrmin * vt, self.vrmax * vt

    def _feedback(self, x):
        if self.kf == 0.0:
            return 0.0 * x[3]
        return washout_output(x[4], x[3], self.kf, self.tf1)

    def output(self, x, inputs: ExciterInputs | None = None):
        """EFD (the exciter's integrator output; not limited in DC1A/DC2A)."""
        return x[3]

    def regulator_output(self, x, inputs: ExciterInputs):
        lo, hi = self.vr_limits(inputs)
        if self.ta == 0.0:
            return nonwindup_output(self.ka * self._y_ll(x, inputs), lo, hi)
        return nonwindup_output(x[2], lo, hi)

    def _vm(self, x, inputs):
        return inputs.ecomp + 0.0 * x[0] if self.tr == 0.0 else x[0]

    def _u(self, x, inputs):
        return inputs.vref - self._vm(x, inputs) + inputs.vs - self._feedback(x)

    def _y_ll(self, x, inputs):
        return lead_lag_output(x[1], self._u(x, inputs), self.tc, self.tb)

    def derivatives(self, x, inputs: ExciterInputs):
        vm, x_ll, vr_state, efd, xf = x[0], x[1], x[2], x[3], x[4]
        z = 0.0 * efd
        d_vm = z if self.tr == 0.0 else (inputs.ecomp - vm) / self.tr + z
        u = self._u(x, inputs)
        d_ll = lead_lag_rhs(x_ll, u, self.tc, self.tb) + z
        y = lead_lag_output(x_ll, u, self.tc, self.tb)
        lo, hi = self.vr_limits(inputs)
        if self.ta == 0.0:
            d_vr = z
            vr = nonwindup_output(self.ka * y, lo, hi)
        else:
            d_vr = nonwindup_lag_rhs(vr_state, y, self.ka, self.ta, lo, hi) + z
            vr = nonwindup_output(vr_state, lo, hi)
        d_efd = (vr - (self.ke_used + self._sat(efd)) * efd) / self.te
        d_xf = z if self.kf == 0.0 else washout_rhs(xf, efd, self.tf1)
        return np.array([d_vm, d_ll, d_vr, d_efd, d_xf])

    def project(self, x, inputs: ExciterInputs | None = None):
        x = np.array(x, dtype=float, copy=True)
        if self.LIMITS_TIMES_VT and inputs is None:
            return x
        lo, hi = self.vr_limits(inputs)
        x[2] = np.clip(x[2], lo, hi)
        return x

    def initialize(self, efd0: float, ecomp0: float, vt0: float | None = None) -> ExciterInit:
        """Equilibrium for the field voltage ``efd0`` (from GENROU) at ``ecomp0``.

        Raises
        ------
        ModelInitError
            VR0 = (KE + SE(EFD0)) EFD0 outside the regulator limits (naming VRMAX or VRMIN).
        """
        rec = self._rec()
        model = self
        se0 = float(self._sat(efd0))
        if self.ke == 0.0:
            if efd0 == 0.0:
                raise ModelDataError(rec, 'KE', 'KE = 0 asks PSS/E to compute KE from VRMAX/(10 '
                                                'EFD0), but EFD0 = 0')
            model = replace(self, ke_effective=self.vrmax / (10.0 * efd0) - se0)
        vr0 = (model.ke_used + se0) * efd0
        inputs = ExciterInputs(ecomp0, 0.0, 0.0, ecomp0 if vt0 is None else vt0)
        lo, hi = self.vr_limits(inputs)
        tag = '*ETERM' if self.LIMITS_TIMES_VT else ''
        if vr0 > hi:
            raise _limit_error(rec, 'VRMAX', hi, vr0, 'VR = (KE + SE(EFD)) EFD', 'VRMAX' + tag)
        if vr0 < lo:
            raise _limit_error(rec, 'VRMIN', lo, vr0, 'VR = (KE + SE(EFD)) EFD', 'VRMIN' + tag)
        y0 = vr0 / self.ka
        x = np.array([ecomp0, y0, vr0, efd0, efd0])
        return ExciterInit(x, ecomp0 + y0, model)


@dataclass(frozen=True)
class Ieeex1(_DcExciter):
    """IEEEX1: 1979 IEEE Type 1 / 1981 IEEE DC1 (IEEE 421.5-2016 DC1A); constant VR limits."""

    MODEL = 'IEEEX1'
    LIMITS_TIMES_VT = False


@dataclass(frozen=True)
class Exdc2(_DcExciter):
    """EXDC2: 1981 IEEE DC2 (IEEE 421.5-2016 DC2A); VR limits proportional to ETERM."""

    MODEL = 'EXDC2'
    LIMITS_TIMES_VT = True
    LIMITS = (('vr', 'VRMIN*ETERM', 'VRMAX*ETERM', 'non-windup'),)
