"""GENROU: round-rotor generator with quadratic saturation (PSS/E *Model Library*, "GENROU").

DYR record (PSS/E CON order, all on the machine base MBASE)::

    BUS 'GENROU' ID  T'do T''do T'qo T''qo H D Xd Xq X'd X'q X''d Xl S(1.0) S(1.2) /

X''q = X''d (the model has one subtransient reactance); the armature resistance is the RAW
generator's ZSORCE resistance ZR (PSS/E takes it from there, ``ra`` here), and ZSORCE's
reactance should be X''d.

States (``STATE_NAMES``), in this order::

    x = [E'q, E'd, psi_kd, psi_kq, speed, delta]

``speed`` is the per-unit speed deviation Δω (PSS/E's SPEED), ``delta`` the rotor angle in rad:
the angle of the q axis in the network frame. Machine quantities in the rotor frame use the
project's convention ``f_d + j f_q = j F e^{-jδ}`` (q axis at δ, d axis 90° behind), generator
convention (stator current out of the machine).

Equations (PSS/E GENROU block diagram; the same algebra as OpenIPSL's PSS/E-validated GENROU)::

    K3d = (X''d - Xl)/(X'd - Xl),  K4d = (X'd - X''d)/(X'd - Xl)       (q axis likewise)
    K1d = (X'd - X''d)(Xd - X'd)/(X'd - Xl)^2,  K1q = (X'q - X''q)(Xq - X'q)/(X'q - Xl)^2
    psi''d = K3d E'q + K4d psi_kd                 (d-axis subtransient flux)
    E''d   = K3q E'd + K4q psi_kq   (= -psi''q)   (q-axis subtransient flux, PSS/E sign)
    |psi''| = sqrt(psi''d^2 + E''d^2),  Se = S(|psi''|) = B (|psi''| - A)^2 / |psi''|
    XadIfd = E'q + (Xd - X'd) id + K1d (E'q - psi_kd - (X'd - Xl) id) + Se psi''d
    XaqIkq = E'd - (Xq - X'q) iq + K1q (E'd - psi_kq + (X'q - Xl) iq)
             + Se (Xq - Xl)/(Xd - Xl) E''d
    T'do  dE'q/dt    = EFD - XadIfd
    T'qo  dE'd/dt    = -XaqIkq
    T''do dpsi_kd/dt = E'q - psi_kd - (X'd - Xl) id
    T''qo dpsi_kq/dt = E'd - psi_kq + (X'q - Xl) iq
    2H dΔω/dt = (PMECH - D Δω)/(1 + Δω) - Te,    Te = psi''d iq + E''d id
    dδ/dt = ωb Δω

Stator (algebraic, no stator transients, no speed factor on the subtransient voltage, as PSS/E):
the voltage behind the subtransient impedance is ``E'' = (E''d + j psi''d) e^{j(δ - π/2)}`` in
the network frame, and ``V = E'' - (Ra + j X''d) I``. The network interface is therefore PSS/E's
Norton source ``I_source = E'' / (Ra + j X''d)`` behind the admittance ``1/(Ra + j X''d)``
(:meth:`Genrou.source_current`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from tcsc_sim.plants.standard.base import (ModelDataError, QuadraticSaturation, RecordInfo,
                                           StandardModel, check_finite, check_nonnegative,
                                           check_positive)

__all__ = ['Genrou', 'GenrouInputs', 'GenrouInit']

EQP, EDP, PSIKD, PSIKQ, SPEED, DELTA = range(6)


class GenrouInputs(NamedTuple):
    """Inputs of :meth:`Genrou.derivatives`.

    ``v``: terminal voltage phasor (network frame, p.u. on MBASE; complex, or complex array over
    a batch); ``efd``: field voltage EFD; ``pm``: mechanical power PMECH (p.u. on MBASE).
    """

    v: complex
    efd: float
    pm: float


class GenrouInit(NamedTuple):
    """Equilibrium of :meth:`Genrou.initialize`: states, the inputs that hold them, and the
    stator quantities (network frame and rotor frame)."""

    x: np.ndarray
    efd: float
    pm: float
    i: complex        # stator current phasor (network frame), out of the machine
    id: float
    iq: float
    xadifd: float     # = efd at equilibrium (PSS/E's field current output)


@dataclass(frozen=True)
class Genrou(StandardModel):
    """GENROU data (DYR CONs on MBASE) and its equations; see the module docstring.

    Parameters
    ----------
    tdo_p, tdo_pp, tqo_p, tqo_pp : float
        T'do, T''do, T'qo, T''qo (s), all > 0 (the model divides by each).
    h : float
        Inertia constant H (s), > 0 (PSS/E's H = 0 infinite bus is not a GENROU).
    d : float
        Speed damping D (p.u. power / p.u. speed deviation).
    xd, xq, xd_p, xq_p, xd_pp, xl : float
        Xd, Xq, X'd, X'q, X''d (= X''q), Xl with Xl < X'd, Xl < X'q, Xl <= X''d <= X'd <= Xd and
        X''d <= X'q <= Xq.
    s10, s12 : float
        S(1.0), S(1.2): the quadratic saturation through those points (0, 0: none).
    ra : float
        Armature resistance (ZSORCE ZR of the RAW generator record), >= 0.
    omega_b : float
        Base angular frequency (rad/s), 2π·60 by default.
    """

    tdo_p: float
    tdo_pp: float
    tqo_p: float
    tqo_pp: float
    h: float
    d: float
    xd: float
    xq: float
    xd_p: float
    xq_p: float
    xd_pp: float
    xl: float
    s10: float
    s12: float
    record: RecordInfo | None = None
    ra: float = 0.0
    omega_b: float = 2.0 * math.pi * 60.0

    MODEL = 'GENROU'
    CON_NAMES = ("T'do", "T''do", "T'qo", "T''qo", 'H', 'D', 'Xd', 'Xq', "X'd", "X'q", "X''d",
                 'Xl', 'S(1.0)', 'S(1.2)')
    STATE_NAMES = ("E'q", "E'd", 'psi_kd', 'psi_kq', 'speed', 'delta')

    def __post_init__(self) -> None:
        rec = self._check_common()
        for name, val in (("T'do", self.tdo_p), ("T''do", self.tdo_pp), ("T'qo", self.tqo_p),
                          ("T''qo", self.tqo_pp)):
            check_positive(rec, name, val, 'GENROU divides by every open-circuit time constant')
        check_positive(rec, 'H', self.h, "H = 0 is PSS/E's infinite bus, not a GENROU machine")
        for name, val in (('Xd', self.xd), ('Xq', self.xq), ("X'd", self.xd_p),
                          ("X'q", self.xq_p), ("X''d", self.xd_pp)):
            check_positive(rec, name, val)
        check_nonnegative(rec, 'Xl', self.xl)
        object.__setattr__(self, 'ra', check_finite(rec, 'ZR', self.ra))
        object.__setattr__(self, 'omega_b', check_finite(rec, 'omega_b', self.omega_b))
        check_nonnegative(rec, 'ZR', self.ra, 'armature resistance')
        if not self.xl <= self.xd_pp:
            raise ModelDataError(rec, 'Xl', f"Xl = {self.xl} exceeds X''d = {self.xd_pp}; "
                                            f"Xl <= X''d is required")
        if not self.xd_pp <= self.xd_p:
            raise ModelDataError(rec, "X''d", f"X''d = {self.xd_pp} exceeds X'd = {self.xd_p}; "
                                              f"X''d <= X'd <= Xd is required")
        if not self.xd_p <= self.xd:
            raise ModelDataError(rec, "X'd", f"X'd = {self.xd_p} exceeds Xd = {self.xd}; "
                                             f"X'd <= Xd is required")
        if not self.xd_pp <= self.xq_p:
            raise ModelDataError(rec, "X'q", f"X'q = {self.xq_p} is below X''q = X''d = "
                                             f"{self.xd_pp}; X''q <= X'q <= Xq is required")
        if not self.xq_p <= self.xq:
            raise ModelDataError(rec, "X'q", f"X'q = {self.xq_p} exceeds Xq = {self.xq}; "
                                             f"X'q <= Xq is required")
        if not self.xl < self.xd_p:
            raise ModelDataError(rec, 'Xl', f"Xl = {self.xl} is not below X'd = {self.xd_p} "
                                            f"(GENROU divides by X'd - Xl)")
        if not self.xl < self.xq_p:
            raise ModelDataError(rec, 'Xl', f"Xl = {self.xl} is not below X'q = {self.xq_p} "
                                            f"(GENROU divides by X'q - Xl)")
        if not self.xl < self.xd:
            raise ModelDataError(rec, 'Xl', f'Xl = {self.xl} is not below Xd = {self.xd}')
        check_positive(rec, 'omega_b', self.omega_b)
        sat = QuadraticSaturation(rec, 1.0, self.s10, 1.2, self.s12,
                                  ('1.0', 'S(1.0)', '1.2', 'S(1.2)'))
        c = dict(
            sat=sat,
            k3d=(self.xd_pp - self.xl) / (self.xd_p - self.xl),
            k4d=(self.xd_p - self.xd_pp) / (self.xd_p - self.xl),
            k3q=(self.xd_pp - self.xl) / (self.xq_p - self.xl),
            k4q=(self.xq_p - self.xd_pp) / (self.xq_p - self.xl),
            k1d=(self.xd_p - self.xd_pp) * (self.xd - self.xd_p) / (self.xd_p - self.xl) ** 2,
            k1q=(self.xq_p - self.xd_pp) * (self.xq - self.xq_p) / (self.xq_p - self.xl) ** 2,
            gqd=(self.xq - self.xl) / (self.xd - self.xl),
            zs=complex(self.ra, self.xd_pp),
        )
        object.__setattr__(self, '_c', c)

    @classmethod
    def from_record(cls, rec, *, ra: float = 0.0, omega_b: float = 2.0 * math.pi * 60.0
                    ) -> 'Genrou':
        """From a :class:`tcsc_sim.psse.model.Genrou` DYR record (and the RAW ZSORCE ZR)."""
        return cls.from_cons(rec.params, bus=rec.bus, id=rec.id, file=rec.file, line=rec.line,
                             ra=ra, omega_b=omega_b)

    # -- algebraic quantities ------------------------------------------------------------------
    @property
    def saturation(self) -> QuadraticSaturation:
        return self._c['sat']

    @property
    def source_impedance(self) -> complex:
        """Ra + j X''d (PSS/E ZSORCE)."""
        return self._c['zs']

    def subtransient_flux(self, x):
        """(psi''d, E''d = -psi''q) of the states."""
        c = self._c
        return (c['k3d'] * x[EQP] + c['k4d'] * x[PSIKD], c['k3q'] * x[EDP] + c['k4q'] * x[PSIKQ])

    def subtransient_voltage(self, x):
        """E'' in the network frame (p.u. MBASE): (E''d + j psi''d) e^{j(δ - π/2)}."""
        psi_d, e_d = self.subtransient_flux(x)
        delta = x[DELTA]
        return (e_d + 1j * psi_d) * (np.sin(delta) - 1j * np.cos(delta))

    def source_current(self, x):
        """Norton current E''/(Ra + j X''d) (network frame, p.u. MBASE)."""
        return self.subtransient_voltage(x) / self._c['zs']

    def stator_current(self, x, v):
        """Stator current I = (E'' - V)/(Ra + j X''d), out of the machine (network frame)."""
        return (self.subtransient_voltage(x) - v) / self._c['zs']

    def electrical_power(self, x, v):
        """Terminal power P + jQ (p.u. MBASE) delivered at the terminal voltage ``v``."""
        return v * np.conj(self.stator_current(x, v))

    # -- dynamics ------------------------------------------------------------------------------
    def derivatives(self, x, inputs: GenrouInputs):
        """dx/dt of the six states; x of shape (6,) or (6, *batch), inputs broadcast."""
        c = self._c
        v, efd, pm = inputs
        eqp, edp, psikd, psikq, dw, delta = x[EQP], x[EDP], x[PSIKD], x[PSIKQ], x[SPEED], x[DELTA]
        psi_d = c['k3d'] * eqp + c['k4d'] * psikd
        e_d = c['k3q'] * edp + c['k4q'] * psikq
        rot = np.sin(delta) - 1j * np.cos(delta)               # e^{j(δ - π/2)}
        i_net = ((e_d + 1j * psi_d) * rot - v) / c['zs']
        i_dq = i_net * np.conj(rot)
        i_d, i_q = np.real(i_dq), np.imag(i_dq)
        se = c['sat'](np.sqrt(psi_d * psi_d + e_d * e_d))
        xadifd = (eqp + (self.xd - self.xd_p) * i_d
                  + c['k1d'] * (eqp - psikd - (self.xd_p - self.xl) * i_d) + se * psi_d)
        xaqikq = (edp - (self.xq - self.xq_p) * i_q
                  + c['k1q'] * (edp - psikq + (self.xq_p - self.xl) * i_q)
                  + se * c['gqd'] * e_d)
        te = psi_d * i_q + e_d * i_d
        return np.array([
            (efd - xadifd) / self.tdo_p,
            -xaqikq / self.tqo_p,
            (eqp - psikd - (self.xd_p - self.xl) * i_d) / self.tdo_pp,
            (edp - psikq + (self.xq_p - self.xl) * i_q) / self.tqo_pp,
            ((pm - self.d * dw) / (1.0 + dw) - te) / (2.0 * self.h),
            self.omega_b * dw + 0.0 * te,
        ])

    def field_current(self, x, v):
        """XadIfd (PSS/E's field current output, p.u. of the air-gap line)."""
        c = self._c
        psi_d, e_d = self.subtransient_flux(x)
        i_dq = self.stator_current(x, v) * (np.sin(x[DELTA]) + 1j * np.cos(x[DELTA]))
        i_d = np.real(i_dq)
        se = c['sat'](np.sqrt(psi_d * psi_d + e_d * e_d))
        return (x[EQP] + (self.xd - self.xd_p) * i_d
                + c['k1d'] * (x[EQP] - x[PSIKD] - (self.xd_p - self.xl) * i_d) + se * psi_d)

    # -- equilibrium ---------------------------------------------------------------------------
    def initialize(self, v: complex, p: float, q: float) -> GenrouInit:
        """Equilibrium at the power-flow terminal voltage ``v`` (phasor, network frame) and the
        delivered power ``p + jq`` (p.u. on MBASE), with Δω = 0.

        The q axis lies along ``V + (Ra + j(X''d + c)) I`` with
        ``c = (Xq - X''d)/(1 + Se (Xq - Xl)/(Xd - Xl))`` (which makes the d component of
        that phasor vanish, i.e. dE'd/dt = dpsi_kq/dt = 0 with saturation); the flux states follow
        in closed form, EFD = XadIfd and PMECH = P + Ra |I|^2.
        """
        c = self._c
        v = complex(v)
        if abs(v) == 0.0:
            raise ModelDataError(self._rec(), 'V', 'terminal voltage is zero; an operating point '
                                                   'with |V| > 0 is required')
        i = complex(p, -q) / v.conjugate()
        e2 = v + c['zs'] * i
        se = float(c['sat'](abs(e2)))
        cq = (self.xq - self.xd_pp) / (1.0 + se * c['gqd'])
        f = e2 + 1j * cq * i
        delta = math.atan2(f.imag, f.real)
        to_dq = 1j * complex(math.cos(delta), -math.sin(delta))      # j e^{-jδ}
        i_dq, e_dq = i * to_dq, e2 * to_dq
        i_d, i_q = i_dq.real, i_dq.imag
        e_d, psi_d = e_dq.real, e_dq.imag
        eqp = psi_d + (self.xd_p - self.xd_pp) * i_d
        psikd = eqp - (self.xd_p - self.xl) * i_d
        edp = e_d - (self.xq_p - self.xd_pp) * i_q
        psikq = edp + (self.xq_p - self.xl) * i_q
        efd = eqp + (self.xd - self.xd_p) * i_d + se * psi_d
        pm = p + self.ra * abs(i) ** 2
        x = np.array([eqp, edp, psikd, psikq, 0.0, delta])
        return GenrouInit(x, efd, pm, i, i_d, i_q, efd)
