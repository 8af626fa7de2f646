"""Shared pieces of the standard (PSS/E) dynamic models: data errors, parameter checks, blocks.

The blocks are the elementary transfer functions of the PSS/E *Model Library* block diagrams and
of IEEE Std 421.5-2016 (Annex E, "Block diagram representation of limiters"):

* first-order lag ``K/(1 + sT)`` (:func:`lag_rhs`);
* lag with a **non-windup** limit (IEEE 421.5-2016 Annex E.3: the state itself is held at the
  limit while the input pushes outward, and leaves it as soon as the input reverses;
  :func:`nonwindup_lag_rhs`);
* lag with a **windup** limit (Annex E.2: the state integrates freely, only the output is
  clipped; :func:`windup_lag_output`);
* lead-lag ``(1 + sT1)/(1 + sT2)`` (:func:`lead_lag_rhs`, :func:`lead_lag_output`), with the
  PSS/E convention that ``T2 = 0`` (and ``T1 = 0``) bypasses the block;
* washout / rate feedback ``sK/(1 + sT)`` (:func:`washout_rhs`, :func:`washout_output`);
* the PSS/E scaled quadratic saturation ``S(x) = B (x - A)^2 / x`` through two points
  (:class:`QuadraticSaturation`; GENROU's S(1.0), S(1.2), the exciters' E1, SE(E1), E2, SE(E2)).

Every function works elementwise on floats or numpy arrays (trailing batch axes broadcast), so
the models built from them can be evaluated for a batch of states at once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tcsc_sim.psse.errors import PsseFormatError

__all__ = [
    'ModelDataError',
    'ModelInitError',
    'QuadraticSaturation',
    'RecordInfo',
    'check_finite',
    'check_lead_lag',
    'check_limits',
    'check_nonnegative',
    'check_positive',
    'lag_rhs',
    'lead_lag_output',
    'lead_lag_rhs',
    'nonwindup_lag_rhs',
    'nonwindup_output',
    'washout_output',
    'washout_rhs',
    'windup_lag_output',
]


class ModelDataError(PsseFormatError):
    """Dynamic data that a standard model cannot run with.

    A :class:`tcsc_sim.psse.errors.PsseFormatError` (so the CLI reports it like any other bad
    PSS/E input): ``str`` is ``file:line: field F: MODEL at bus B ID 'I': message``.

    Parameters
    ----------
    record : RecordInfo
        The DYR record (model name, bus, machine ID, file, line).
    field : str
        The PSS/E CON name of the offending parameter (``"T'do"``, ``'VRMAX'``...).
    message : str
        What is wrong and what is allowed.
    """

    def __init__(self, record: RecordInfo, field: str, message: str) -> None:
        self.record = record
        super().__init__(record.file or f'<{record.model}>', record.line, field,
                         f'{record.label}: {message}')
        self.message = message

    def __reduce__(self):
        return (self.__class__, (self.record, self.field, self.message))


class ModelInitError(ModelDataError):
    """A power-flow operating point that violates a limit of the model at equilibrium.

    ``field`` names the limit (``'EMAX'``, ``'VRMIN'``, ``'VMAX'``...)."""


@dataclass(frozen=True)
class RecordInfo:
    """Where a model's data came from (used in error messages only)."""

    model: str
    bus: int = 0
    id: str = '1'
    file: str = ''
    line: int = 0

    @property
    def label(self) -> str:
        return f"{self.model} at bus {self.bus} ID {self.id!r}"


# -- parameter checks ------------------------------------------------------------------------

def check_finite(rec: RecordInfo, name: str, value: float) -> float:
    if not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
        raise ModelDataError(rec, name, f'{name} = {value!r} is not a finite number')
    return float(value)


def check_positive(rec: RecordInfo, name: str, value: float, why: str = '') -> None:
    if not value > 0.0:
        raise ModelDataError(rec, name, f'{name} = {value} is not > 0'
                             + (f' ({why})' if why else '') + '; a positive value is required')


def check_nonnegative(rec: RecordInfo, name: str, value: float, why: str = '') -> None:
    if value < 0.0:
        raise ModelDataError(rec, name, f'{name} = {value} is negative'
                             + (f' ({why})' if why else '') + '; a value >= 0 is required')


def check_limits(rec: RecordInfo, lo_name: str, lo: float, hi_name: str, hi: float) -> None:
    """Limits that cross (or coincide) are an error naming the lower limit's field."""
    if not lo < hi:
        raise ModelDataError(rec, lo_name, f'{lo_name} = {lo} is not below {hi_name} = {hi}; '
                                           f'the limits cross (min < max is required)')


def check_lead_lag(rec: RecordInfo, t_lead: str, t1: float, t_lag: str, t2: float) -> None:
    """(1 + s T1)/(1 + s T2): T2 = 0 is PSS/E's bypass and needs T1 = 0 too (else improper)."""
    check_nonnegative(rec, t_lead, t1)
    check_nonnegative(rec, t_lag, t2)
    if t2 == 0.0 and t1 != 0.0:
        raise ModelDataError(rec, t_lag, f'{t_lag} = 0 with {t_lead} = {t1}: the lead-lag '
                                         f'(1 + s{t_lead})/(1 + s{t_lag}) would be a pure '
                                         f'derivative; {t_lag} > 0, or {t_lead} = {t_lag} = 0 '
                                         f'(block bypassed) is required')


# -- saturation ------------------------------------------------------------------------------

class QuadraticSaturation:
    """PSS/E scaled quadratic saturation ``S(x) = B (x - A)^2 / x`` for ``x > A``, else 0.

    Through the two points ``S(e1) = s1`` and ``S(e2) = s2`` (GENROU: e1 = 1.0, e2 = 1.2, S(1.0),
    S(1.2); exciters: E1, SE(E1), E2, SE(E2)), i.e. ``B (e1 - A)^2 = s1 e1`` and
    ``B (e2 - A)^2 = s2 e2``. ``s1 = 0``: no saturation, whatever the second point (PSS/E's
    convention, as OpenIPSL's PSS/E ``SE`` function and ANDES's ``ExcQuadSat`` read it: a DYR
    with ``E1 = 0, SE(E1) = 0, E2 = 1, SE(E2) = 1`` means an unsaturated exciter).

    Raises
    ------
    ModelDataError
        Negative values, ``e2 <= e1``, ``s2 < s1`` (points out of order), a point at x <= 0.
    """

    def __init__(self, rec: RecordInfo, e1: float, s1: float, e2: float, s2: float,
                 names: tuple[str, str, str, str]) -> None:
        n_e1, n_s1, n_e2, n_s2 = names
        check_nonnegative(rec, n_s1, s1, 'a saturation factor')
        check_nonnegative(rec, n_s2, s2, 'a saturation factor')
        self.e1, self.s1, self.e2, self.s2 = e1, s1, e2, s2
        if s1 == 0.0:
            self.a, self.b, self.active = 0.0, 0.0, False
            return
        if s2 < s1:
            raise ModelDataError(rec, n_s2, f'{n_s2} = {s2} is below {n_s1} = {s1}: saturation '
                                            f'points out of order ({n_s2} >= {n_s1} is required)')
        if not e1 > 0.0:
            raise ModelDataError(rec, n_e1, f'{n_e1} = {e1} is not > 0; saturation points at '
                                            f'positive voltages are required')
        if not e2 > e1:
            raise ModelDataError(rec, n_e2, f'{n_e2} = {e2} is not above {n_e1} = {e1}: '
                                            f'saturation points out of order')
        r = math.sqrt(s1 * e1 / (s2 * e2))   # (e1 - A)/(e2 - A), < 1 since s2 e2 > s1 e1
        self.a = (e1 - r * e2) / (1.0 - r)
        self.b = s2 * e2 / (e2 - self.a) ** 2
        self.active = True

    def __call__(self, x):
        """S(x) (elementwise); 0 for x <= A."""
        if not self.active:
            return np.zeros_like(np.asarray(x, dtype=float)) if np.ndim(x) else 0.0
        x = np.asarray(x, dtype=float)
        xs = np.where(x > 0.0, x, 1.0)
        out = np.where(x > self.a, self.b * (xs - self.a) ** 2 / xs, 0.0)
        return out if out.ndim else float(out)

    def __repr__(self) -> str:
        return f'QuadraticSaturation(A={self.a!r}, B={self.b!r})'


# -- blocks ----------------------------------------------------------------------------------

def lag_rhs(x, u, K: float, T: float):
    """d/dt of the state of ``K/(1 + sT)``: ``(K u - x)/T`` (T > 0)."""
    return (K * u - x) / T


def nonwindup_lag_rhs(x, u, K: float, T: float, lo, hi):
    """``K/(1 + sT)`` with a non-windup limit on its state (IEEE 421.5-2016 Fig. E.4).

    dx/dt = (K u - x)/T, except 0 when x >= hi and (K u - x) > 0, or x <= lo and (K u - x) < 0.
    The output is :func:`nonwindup_output` (x clipped onto [lo, hi]: an integrator may step a
    hair past a limit; the model's ``project`` puts it back).
    """
    f = (K * u - x) / T
    hold = ((x >= hi) & (f > 0.0)) | ((x <= lo) & (f < 0.0))
    return np.where(hold, 0.0, f) if np.ndim(f) else (0.0 if hold else float(f))


def nonwindup_output(x, lo, hi):
    return np.clip(x, lo, hi) if np.ndim(x) or np.ndim(lo) or np.ndim(hi) else (
        min(max(float(x), lo), hi))


def windup_lag_output(x, lo, hi):
    """Output of a lag with a windup limit (IEEE 421.5-2016 Fig. E.3): the state runs free, the
    output is clipped."""
    return nonwindup_output(x, lo, hi)


def lead_lag_rhs(x, u, T1: float, T2: float):
    """State of ``(1 + sT1)/(1 + sT2)`` realized as x' = (u - x)/T2, y = x + (T1/T2)(u - x).

    T2 = 0 (PSS/E bypass, T1 = 0 too): the state is unused and held (derivative 0).
    """
    if T2 == 0.0:
        return 0.0 * (u - x)
    return (u - x) / T2


def lead_lag_output(x, u, T1: float, T2: float):
    if T2 == 0.0:
        return u + 0.0 * x
    return x + (T1 / T2) * (u - x)


def washout_rhs(x, u, T: float):
    """State of ``sK/(1 + sT)`` realized as x' = (u - x)/T, y = (K/T)(u - x) (T > 0)."""
    return (u - x) / T


def washout_output(x, u, K: float, T: float):
    return (K / T) * (u - x)


# -- the common model frame ------------------------------------------------------------------

class StandardModel:
    """Mixin of the standard-model parameter dataclasses.

    Subclasses are frozen dataclasses whose first fields are the PSS/E CONs in DYR record order
    (``CON_NAMES`` gives their PSS/E spelling), followed by ``record``. They define
    ``STATE_NAMES``, ``derivatives(x, inputs)``, ``initialize(...)`` and ``project(x)``.
    """

    MODEL: str = ''
    CON_NAMES: tuple[str, ...] = ()
    STATE_NAMES: tuple[str, ...] = ()
    #: (state name, lower-limit CON, upper-limit CON, 'non-windup' | 'static output')
    LIMITS: tuple[tuple[str, str, str, str], ...] = ()

    @classmethod
    def from_cons(cls, values, *, bus: int = 0, id: str = '1', file: str = '', line: int = 0,
                  **extra):
        """Build the model from the CON values of a DYR record, in PSS/E order.

        ``extra`` passes non-CON data (GENROU's armature resistance ``ra`` from the RAW
        ZSORCE, the base frequency).
        """
        rec = RecordInfo(cls.MODEL, bus, str(id), file, line)
        values = list(values)
        if len(values) != len(cls.CON_NAMES):
            field = (cls.CON_NAMES[len(values)] if len(values) < len(cls.CON_NAMES)
                     else f'item {len(cls.CON_NAMES) + 4}')
            raise ModelDataError(rec, field, f'{cls.MODEL} takes {len(cls.CON_NAMES)} CONs '
                                             f'({", ".join(cls.CON_NAMES)}); got {len(values)}')
        return cls(*[float(v) for v in values], record=rec, **extra)

    @property
    def n_states(self) -> int:
        return len(self.STATE_NAMES)

    @property
    def cons(self) -> tuple[float, ...]:
        """The CON values in DYR record order."""
        from dataclasses import fields
        return tuple(getattr(self, f.name) for f in fields(self)[:len(self.CON_NAMES)])

    def _rec(self) -> RecordInfo:
        return self.record if self.record is not None else RecordInfo(self.MODEL)

    def _check_common(self) -> RecordInfo:
        """Finite CONs; sets ``record`` to a default when missing. Returns the record."""
        from dataclasses import fields
        rec = self._rec()
        object.__setattr__(self, 'record', rec)
        for f, name in zip(fields(self), self.CON_NAMES):
            object.__setattr__(self, f.name, check_finite(rec, name, getattr(self, f.name)))
        return rec

    def project(self, x):
        """Put the limited states back onto their limits (after an integration step); returns
        the projected copy."""
        return np.array(x, dtype=float, copy=True)
