"""Detailed synchronous machine in current state space with the IEEE Type I AVR (Sec. 2.2).

One machine has 11 states, in this order (``STATE_NAMES``)::

    x = [id, iq, iF, ikD, ikQ, omega, delta, V1, EF, VR, V3]

Generator convention (stator currents flow out of the machine), per unit on the machine base, time
in seconds, ωb = 377 rad/s. The machine is driven by its terminal voltage components (vd, vq) in its
own rotor frame; the plants (``detailed_smib``, ``detailed_multimachine``) compute them from the
network. The electrical equations (2.24)-(2.28) are ``Lmat · di/dt = ωb · g(x, vd, vq)`` with the
constant matrix ``Lmat`` of the left-hand-side reactances; we precompute ``Lmat⁻¹``.

Signs (re-derived where the printed equations lose them; each is checked against the steady
state in the tests):

* flux linkages (2.6)-(2.7): ψd = -xd id + xad iF + xad ikD, ψq = -xq iq + xaq ikQ;
* (2.24) -xd did + xad diF + xad dikD = ωb[vd + ra id + ω(xaq ikQ - xq iq)]   (= dψd/dt)
* (2.25) -xad did + xF diF + xad dikD = ωb[rF EF/xad - rF iF]                  (= dψF/dt, vF = rF EF/xad)
* (2.26) -xad did + xad diF + xkD dikD = -ωb rkD ikD
* (2.27) -xq diq + xaq dikQ = ωb[vq + ra iq + ω(xd id - xad iF - xad ikD)]     (= dψq/dt)
* (2.28) -xaq diq + xkQ dikQ = -ωb rkQ ikQ
* (2.29) dδ/dt = ωb(ω - 1);  (2.30) M dω/dt = Tm - Te - D(ω - 1),
  Te = ψd iq - ψq id = (xq - xd) id iq + xad iF iq + xad ikD iq - xaq id ikQ  (2.10).
  The SMIB of the text has no D (dampers are explicit); ``D`` defaults to 0 and is used by the
  multimachine plant only when its case asks for Appendix B's damping.

In steady state (all d/dt = 0, ω = 1, ikD = ikQ = 0) these give vd = -ra id + xq iq and
vq = -ra iq - xd id + xad iF, and Te = Pe + ra It² with Pe = vd id + vq iq.

IEEE Type I AVR (2.31)-(2.34) [R: "Ka" in (2.34) read as KE]::

    TR dV1/dt = Vt - V1
    TE dEF/dt = VR - KE EF
    TA dVR/dt = KA (Vref - V1 - V3) - VR,     VRMIN <= VR <= VRMAX  (non-windup limit)
    TF dV3/dt = (KF/TE)(VR - KE EF) - V3

EF is the field voltage in the "xad base" (EF = xad iF in steady state; Sec. 2.2, assumption 4).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from types import SimpleNamespace

import numpy as np

OMEGA_B = 377.0

STATE_NAMES: tuple[str, ...] = ('id', 'iq', 'iF', 'ikD', 'ikQ', 'omega', 'delta', 'V1', 'EF', 'VR', 'V3')
N_STATES = len(STATE_NAMES)
ID, IQ, IF, IKD, IKQ, OMEGA, DELTA, V1, EF, VR, V3 = range(N_STATES)


class MachineDataError(ValueError):
    """Machine or AVR data out of range (message names the parameter and what is allowed)."""


@dataclass(frozen=True)
class MachineParams:
    """Per-unit electrical data (machine base), inertia M = 2H (s) and optional damping D (p.u.)."""

    xd: float = 1.7
    xq: float = 1.64
    xF: float = 1.651
    xad: float = 1.55
    xaq: float = 1.49
    xkD: float = 1.526
    xkQ: float = 1.526
    ra: float = 0.0011
    rF: float = 0.00074
    rkD: float = 0.0131
    rkQ: float = 0.054
    M: float = 3.25
    D: float = 0.0
    omega_b: float = OMEGA_B

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise MachineDataError(f'machine parameter {f.name} must be a finite number, got {v!r}')
            if f.name not in ('D',) and v <= 0.0 and f.name != 'ra':
                raise MachineDataError(f'machine parameter {f.name} must be > 0, got {v}')
        if self.ra < 0.0:
            raise MachineDataError(f'machine parameter ra must be >= 0, got {self.ra}')
        ld = np.array([[self.xd, self.xad, self.xad], [self.xad, self.xF, self.xad],
                       [self.xad, self.xad, self.xkD]])
        lq = np.array([[self.xq, self.xaq], [self.xaq, self.xkQ]])
        if np.linalg.eigvalsh(ld).min() <= 0.0 or np.linalg.eigvalsh(lq).min() <= 0.0:
            raise MachineDataError('the d- or q-axis inductance matrix [[xd, xad, xad], [xad, xF, xad], '
                                   '[xad, xad, xkD]] / [[xq, xaq], [xaq, xkQ]] is not positive definite')

    @property
    def xd_transient(self) -> float:
        """x'd = xd - xad²/xF."""
        return self.xd - self.xad ** 2 / self.xF

    @property
    def xd_subtransient(self) -> float:
        """x''d = xd - [xad xad] [[xF, xad], [xad, xkD]]⁻¹ [xad xad]ᵀ."""
        det = self.xF * self.xkD - self.xad ** 2
        return self.xd - self.xad ** 2 * (self.xkD + self.xF - 2.0 * self.xad) / det

    def scaled_to_transient_reactance(self, xd_transient: float) -> 'MachineParams':
        """All reactances and resistances multiplied by s = x'd_target / x'd (time constants kept).

        This is how the multimachine plant puts Appendix A's machine on Appendix B's x'd.
        """
        if not (xd_transient > 0.0 and math.isfinite(xd_transient)):
            raise MachineDataError(f"target x'd must be > 0, got {xd_transient!r}")
        s = xd_transient / self.xd_transient
        names = ('xd', 'xq', 'xF', 'xad', 'xaq', 'xkD', 'xkQ', 'ra', 'rF', 'rkD', 'rkQ')
        return replace(self, **{n: getattr(self, n) * s for n in names})


@dataclass(frozen=True)
class AvrParams:
    """IEEE Type I exciter/regulator data (Appendix A)."""

    KA: float = 400.0
    KE: float = 1.0
    KF: float = 0.04
    TA: float = 0.05
    TE: float = 0.5
    TF: float = 0.715
    TR: float = 0.01
    VRmax: float = 2.0
    VRmin: float = -2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise MachineDataError(f'AVR parameter {f.name} must be a finite number, got {v!r}')
        for name in ('KA', 'TA', 'TE', 'TF', 'TR'):
            if getattr(self, name) <= 0.0:
                raise MachineDataError(f'AVR parameter {name} must be > 0, got {getattr(self, name)}')
        if self.KF < 0.0:
            raise MachineDataError(f'AVR parameter KF must be >= 0, got {self.KF}')
        if not self.VRmin < self.VRmax:
            raise MachineDataError(f'AVR limits need VRmin < VRmax, got {self.VRmin}, {self.VRmax}')


APPENDIX_A_MACHINE = MachineParams()
APPENDIX_A_AVR = AvrParams()


def machine_from_dict(d: dict | None, base: MachineParams = APPENDIX_A_MACHINE) -> MachineParams:
    """Appendix A data with the keys of ``d`` overriding (unknown keys raise MachineDataError)."""
    d = dict(d or {})
    allowed = {f.name for f in fields(MachineParams)}
    bad = set(d) - allowed
    if bad:
        raise MachineDataError(f'unknown machine parameter(s) {sorted(bad)}; allowed: {sorted(allowed)}')
    return replace(base, **{k: float(v) for k, v in d.items()})


def avr_from_dict(d: dict | None, base: AvrParams = APPENDIX_A_AVR) -> AvrParams:
    d = dict(d or {})
    allowed = {f.name for f in fields(AvrParams)}
    bad = set(d) - allowed
    if bad:
        raise MachineDataError(f'unknown AVR parameter(s) {sorted(bad)}; allowed: {sorted(allowed)}')
    return replace(base, **{k: float(v) for k, v in d.items()})


class DetailedMachine:
    """Equations (2.24)-(2.34) of one machine with its AVR; vectorized over trailing batch axes.

    ``derivatives(x, vd, vq, Tm, Vref)`` accepts x of shape (11,) or (11, B) (then vd, vq of shape (B,)).
    """

    def __init__(self, params: MachineParams = APPENDIX_A_MACHINE, avr: AvrParams = APPENDIX_A_AVR):
        self.params = params
        self.avr = avr
        p = params
        lmat = np.array([
            [-p.xd, 0.0, p.xad, p.xad, 0.0],    # (2.24)
            [-p.xad, 0.0, p.xF, p.xad, 0.0],    # (2.25)
            [-p.xad, 0.0, p.xad, p.xkD, 0.0],   # (2.26)
            [0.0, -p.xq, 0.0, 0.0, p.xaq],      # (2.27)
            [0.0, -p.xaq, 0.0, 0.0, p.xkQ],     # (2.28)
        ])
        self.lmat = lmat
        # ωb·Lmat⁻¹ maps the right-hand sides g of (2.24)-(2.28) to the current derivatives.
        self.wb_linv = p.omega_b * np.linalg.inv(lmat)
        # d and q axes decouple in Lmat: rows 0, 2, 3 use columns 0-2, rows 1, 4 columns 3-4.
        self._linv_rows = self.wb_linv.tolist()
        lm = self.wb_linv
        if np.max(np.abs(lm[np.ix_([0, 2, 3], [3, 4])])) > 0 or np.max(np.abs(lm[np.ix_([1, 4], [0, 1, 2])])) > 0:
            raise MachineDataError('internal: d/q blocks of Lmat⁻¹ are not decoupled')

    # -- algebraic outputs ---------------------------------------------------------------------
    def electrical_torque(self, x: np.ndarray) -> np.ndarray | float:
        """Te (2.10)/(2.30)."""
        p = self.params
        i_d, i_q, i_f, i_kd, i_kq = x[ID], x[IQ], x[IF], x[IKD], x[IKQ]
        return ((p.xq - p.xd) * i_d * i_q + p.xad * i_f * i_q + p.xad * i_kd * i_q
                - p.xaq * i_d * i_kq)

    # -- dynamics ------------------------------------------------------------------------------
    def current_rhs(self, x: np.ndarray, vd, vq) -> np.ndarray:
        """g(x, vd, vq): the bracketed right-hand sides of (2.24)-(2.28) (without ωb)."""
        p = self.params
        i_d, i_q, i_f, i_kd, i_kq, w = x[ID], x[IQ], x[IF], x[IKD], x[IKQ], x[OMEGA]
        return np.array([
            vd + p.ra * i_d + w * (p.xaq * i_kq - p.xq * i_q),
            p.rF * x[EF] / p.xad - p.rF * i_f,
            -p.rkD * i_kd,
            vq + p.ra * i_q + w * (p.xd * i_d - p.xad * i_f - p.xad * i_kd),
            -p.rkQ * i_kq,
        ])

    def derivatives(self, x: np.ndarray, vd, vq, Tm, Vref, vr_hold=False) -> np.ndarray:
        """dx/dt of the 11 states (2.24)-(2.34) given the terminal voltage components (vd, vq).

        ``vr_hold`` (bool, or bool array over the batch) freezes the regulator output at its limit
        (dVR/dt = 0). The limiter is handled by the integrating plant per step, so that the
        right-hand side stays smooth inside the implicit solve (see ``limiter_hold``).
        """
        if x.ndim == 1:
            return self._derivatives_1d(x, float(vd), float(vq), float(Tm), float(Vref),
                                        bool(vr_hold))
        p, a = self.params, self.avr
        dx = np.empty_like(x, dtype=float)
        dx[ID:IKQ + 1] = self.wb_linv @ self.current_rhs(x, vd, vq)
        w = x[OMEGA]
        dx[OMEGA] = (Tm - self.electrical_torque(x) - p.D * (w - 1.0)) / p.M
        dx[DELTA] = p.omega_b * (w - 1.0)
        vt = np.sqrt(vd * vd + vq * vq)
        dx[V1] = (vt - x[V1]) / a.TR
        dx[EF] = (x[VR] - a.KE * x[EF]) / a.TE
        dvr = (a.KA * (Vref - x[V1] - x[V3]) - x[VR]) / a.TA
        dx[VR] = np.where(vr_hold, 0.0, dvr) if not isinstance(vr_hold, bool) else (
            0.0 * dvr if vr_hold else dvr)
        dx[V3] = ((a.KF / a.TE) * (x[VR] - a.KE * x[EF]) - x[V3]) / a.TF
        return dx

    def _derivatives_1d(self, x: np.ndarray, vd: float, vq: float, Tm: float, Vref: float,
                        vr_hold: bool) -> np.ndarray:
        """Same equations as ``derivatives`` on plain floats (one state vector: the hot path)."""
        p, a = self.params, self.avr
        i_d, i_q, i_f, i_kd, i_kq, w, _d, v1, ef, vr, v3 = x.tolist()
        g0 = vd + p.ra * i_d + w * (p.xaq * i_kq - p.xq * i_q)
        g1 = p.rF * ef / p.xad - p.rF * i_f
        g2 = -p.rkD * i_kd
        g3 = vq + p.ra * i_q + w * (p.xd * i_d - p.xad * (i_f + i_kd))
        g4 = -p.rkQ * i_kq
        L = self._linv_rows
        te = ((p.xq - p.xd) * i_d + p.xad * (i_f + i_kd)) * i_q - p.xaq * i_d * i_kq
        efd = (vr - a.KE * ef) / a.TE
        return np.array([
            L[0][0] * g0 + L[0][1] * g1 + L[0][2] * g2,
            L[1][3] * g3 + L[1][4] * g4,
            L[2][0] * g0 + L[2][1] * g1 + L[2][2] * g2,
            L[3][0] * g0 + L[3][1] * g1 + L[3][2] * g2,
            L[4][3] * g3 + L[4][4] * g4,
            (Tm - te - p.D * (w - 1.0)) / p.M,
            p.omega_b * (w - 1.0),
            (math.sqrt(vd * vd + vq * vq) - v1) / a.TR,
            efd,
            0.0 if vr_hold else (a.KA * (Vref - v1 - v3) - vr) / a.TA,
            (a.KF * efd - v3) / a.TF,
        ])

    def limiter_hold(self, x: np.ndarray, Vref: float) -> bool:
        """True when VR sits at a limit and the regulator pushes it outward (non-windup limit)."""
        a = self.avr
        dvr = a.KA * (Vref - x[V1] - x[V3]) - x[VR]
        return bool((x[VR] >= a.VRmax and dvr > 0.0) or (x[VR] <= a.VRmin and dvr < 0.0))

    def clamp_limits(self, x: np.ndarray) -> bool:
        """Project VR onto [VRmin, VRmax] in place (after an integration step); True if VR was
        not inside the limits (out of them, or not a number)."""
        a = self.avr
        outside = not (a.VRmin <= x[VR] <= a.VRmax)
        if x[VR] > a.VRmax:
            x[VR] = a.VRmax
        elif x[VR] < a.VRmin:
            x[VR] = a.VRmin
        return outside

    # -- steady state --------------------------------------------------------------------------
    def steady_state(self, vt: complex, it: complex) -> tuple[np.ndarray, float, float, float]:
        """Equilibrium from the terminal voltage and current phasors (same arbitrary frame).

        Returns (x0, Tm, Vref, delta_frame): x0 with δ = the q-axis angle in that frame, Tm = Te,
        Vref = Vt + KE·EF/KA (the reference that makes this an exact AVR equilibrium).

        q-axis along E_Q = Vt + (ra + j xq) It; machine components via f_d + j f_q = j·F·e^{-jδ}
        (the q-axis leads the d-axis by 90°).
        """
        p, a = self.params, self.avr
        eq = vt + complex(p.ra, p.xq) * it
        delta = math.atan2(eq.imag, eq.real)
        rot = 1j * complex(math.cos(-delta), math.sin(-delta))
        idq = rot * it
        vdq = rot * vt
        i_d, i_q = idq.real, idq.imag
        vq = vdq.imag
        i_f = (vq + p.ra * i_q + p.xd * i_d) / p.xad
        ef = p.xad * i_f
        x0 = np.zeros(N_STATES)
        x0[ID], x0[IQ], x0[IF] = i_d, i_q, i_f
        x0[OMEGA] = 1.0
        x0[DELTA] = delta
        x0[V1] = abs(vt)
        x0[EF] = ef
        x0[VR] = a.KE * ef
        x0[V3] = 0.0
        if not a.VRmin <= x0[VR] <= a.VRmax:
            raise MachineDataError(f'equilibrium regulator output VR = {x0[VR]:.4f} is outside '
                                   f'[{a.VRmin}, {a.VRmax}]')
        tm = float(self.electrical_torque(x0))
        vref = abs(vt) + a.KE * ef / a.KA
        return x0, tm, vref, delta


def network_to_dq(f, delta):
    """(fd, fq) of a network phasor F: fd + j fq = j F e^{-jδ}."""
    z = 1j * f * np.exp(-1j * delta)
    return z.real, z.imag


class MachineBank:
    """n machines of (2.24)-(2.34) evaluated together; states as an (11, n, *batch) array.

    Each machine has its own data (``params[i]``, ``avrs[i]``); the arithmetic is the one of
    ``DetailedMachine`` with the scalars replaced by per-machine arrays (broadcast over the batch).
    """

    def __init__(self, params: list[MachineParams], avrs: list[AvrParams]):
        if len(params) != len(avrs) or not params:
            raise MachineDataError('MachineBank needs one AVR per machine and at least one machine')
        self.params = list(params)
        self.avrs = list(avrs)
        self.machines = [DetailedMachine(p, a) for p, a in zip(params, avrs)]
        self.n = len(params)
        col = lambda seq, name: np.array([getattr(o, name) for o in seq], dtype=float)
        for name in ('xd', 'xq', 'xF', 'xad', 'xaq', 'xkD', 'xkQ', 'ra', 'rF', 'rkD', 'rkQ', 'M', 'D',
                     'omega_b'):
            setattr(self, name, col(params, name))
        for name in ('KA', 'KE', 'KF', 'TA', 'TE', 'TF', 'TR', 'VRmax', 'VRmin'):
            setattr(self, name, col(avrs, name))
        self.wb_linv = np.stack([m.wb_linv for m in self.machines])       # (n, 5, 5)
        # Block form acting on g flattened row-major from shape (5, n): one matmul for all machines.
        n = self.n
        big = np.zeros((5 * n, 5 * n))
        for m in range(n):
            big[m::n, m::n] = self.wb_linv[m]
        self.wb_linv_big = big
        self.xqd = self.xq - self.xd
        self.rF_xad = self.rF / self.xad
        self.KF_TE = self.KF / self.TE
        self._shape_cache: dict = {}
        self._build_operators()

    _PARAM_NAMES = ('xd', 'xq', 'xad', 'xaq', 'ra', 'rF', 'rkD', 'rkQ', 'M', 'D', 'omega_b', 'KA',
                    'KE', 'KF', 'TA', 'TE', 'TF', 'TR', 'xqd', 'rF_xad')

    def _shaped(self, ndim: int) -> SimpleNamespace:
        """The per-machine parameters shaped (n, 1, ...) to broadcast against x[k] (cached)."""
        ns = self._shape_cache.get(ndim)
        if ns is None:
            shape = (self.n,) + (1,) * (ndim - 2)
            ns = SimpleNamespace(**{k: getattr(self, k).reshape(shape) for k in self._PARAM_NAMES})
            ns.shape = shape
            self._shape_cache[ndim] = ns
        return ns

    def electrical_torque(self, x: np.ndarray) -> np.ndarray:
        b = self._shaped(x.ndim)
        return (b.xqd * x[ID] + b.xad * (x[IF] + x[IKD])) * x[IQ] - b.xaq * x[ID] * x[IKQ]

    def _build_operators(self) -> None:
        """Block matrices of the linear parts of (2.24)-(2.28) and (2.31)-(2.34) for all machines.

        Per machine m (currents c = [id, iq, iF, ikD, ikQ]): ωb Lmat⁻¹ g = P c + p_EF EF + ω Q c
        + l_d vd + l_q vq, and the AVR states a = [V1, EF, VR, V3] obey da/dt = A a + inputs. Rows
        and columns are interleaved as k·n + m to match x[k, m] flattened row-major.
        """
        n = self.n
        P = np.zeros((5 * n, 5 * n))
        pef = np.zeros((5 * n, n))
        Q = np.zeros((5 * n, 5 * n))
        lv = np.zeros((5 * n, 2 * n))
        A = np.zeros((4 * n, 4 * n))
        for m, (p, a) in enumerate(zip(self.params, self.avrs)):
            linv = self.wb_linv[m]
            d = np.zeros((5, 5))
            d[0, 0] = p.ra
            d[1, 2] = -p.rF
            d[2, 3] = -p.rkD
            d[3, 1] = p.ra
            d[4, 4] = -p.rkQ
            w = np.zeros((5, 5))
            w[0, 1], w[0, 4] = -p.xq, p.xaq
            w[3, 0], w[3, 2], w[3, 3] = p.xd, -p.xad, -p.xad
            e = np.zeros(5)
            e[1] = p.rF / p.xad
            rows = [k * n + m for k in range(5)]
            P[np.ix_(rows, rows)] = linv @ d
            Q[np.ix_(rows, rows)] = linv @ w
            pef[rows, m] = linv @ e
            lv[rows, m] = linv[:, 0]
            lv[rows, n + m] = linv[:, 3]
            av = np.array([
                [-1.0 / a.TR, 0.0, 0.0, 0.0],
                [0.0, -a.KE / a.TE, 1.0 / a.TE, 0.0],
                [-a.KA / a.TA, 0.0, -1.0 / a.TA, -a.KA / a.TA],
                [0.0, -a.KF * a.KE / (a.TE * a.TF), a.KF / (a.TE * a.TF), -1.0 / a.TF],
            ])
            ar = [k * n + m for k in range(4)]
            A[np.ix_(ar, ar)] = av
        self._P, self._pef, self._Q, self._lv, self._A = P, pef, Q, lv, A
        self._inv_TR = 1.0 / self.TR
        self._KA_TA = self.KA / self.TA

    def derivatives(self, x: np.ndarray, vd, vq, Tm: np.ndarray, Vref: np.ndarray,
                    vr_hold: np.ndarray) -> np.ndarray:
        """dx/dt, x of shape (11, n, *batch); vd, vq of shape (n, *batch); Tm, Vref, vr_hold (n,).

        The same equations as ``DetailedMachine.derivatives`` written with the block operators of
        ``_build_operators`` (a handful of matrix products instead of ~40 small array operations).
        """
        n = self.n
        b = self._shaped(x.ndim)
        tail = x.shape[2:]
        cur = x[ID:IKQ + 1].reshape(5 * n, -1)
        w = x[OMEGA]
        v = np.concatenate((np.reshape(vd, (n, -1)), np.reshape(vq, (n, -1))))
        di = self._P @ cur + self._pef @ x[EF].reshape(n, -1) + self._lv @ v
        di += ((self._Q @ cur).reshape(5, n, -1) * w.reshape(1, n, -1)).reshape(5 * n, -1)
        dx = np.empty_like(x, dtype=float)
        dx[ID:IKQ + 1] = di.reshape((5, n) + tail)
        i_d, i_q = x[ID], x[IQ]
        te = (b.xqd * i_d + b.xad * (x[IF] + x[IKD])) * i_q - b.xaq * i_d * x[IKQ]
        dx[OMEGA] = (Tm.reshape(b.shape) - te - b.D * (w - 1.0)) / b.M
        dx[DELTA] = b.omega_b * (w - 1.0)
        da = self._A @ x[V1:V3 + 1].reshape(4 * n, -1)
        vt = np.sqrt(v[:n] * v[:n] + v[n:] * v[n:])
        da[:n] += vt * self._inv_TR.reshape(n, 1)
        da[2 * n:3 * n] += (self._KA_TA * Vref).reshape(n, 1)
        if vr_hold.any():
            da[2 * n:3 * n] *= (~vr_hold).reshape(n, 1)
        dx[V1:V3 + 1] = da.reshape((4, n) + tail)
        return dx

    def limiter_hold(self, x: np.ndarray, Vref: np.ndarray) -> np.ndarray:
        """Per machine: VR at a limit with the regulator pushing outward (x of shape (11, n))."""
        dvr = self.KA * (Vref - x[V1] - x[V3]) - x[VR]
        return ((x[VR] >= self.VRmax) & (dvr > 0.0)) | ((x[VR] <= self.VRmin) & (dvr < 0.0))

    def clamp_limits(self, x: np.ndarray) -> bool:
        """Project VR onto its limits in place; True if anything moved."""
        lo, hi = self.VRmin, self.VRmax
        out = (x[VR] < lo) | (x[VR] > hi)
        if out.any():
            x[VR] = np.clip(x[VR], lo, hi)
            return True
        return False
