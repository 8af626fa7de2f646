"""Standard dynamic models (tcsc_sim.plants.standard): each against an independent response.

* GENROU: a second writing of the PSS/E block diagram in the Park-matrix form and sign
  convention of OpenIPSL's PSS/E-validated GENROU (its K1d..K4q, PSIppq = -psi''q, its
  initial-angle formula), integrated side by side on a SMIB; the open-circuit steady state in
  closed form with saturation; initialization residuals on the Kundur and IEEE 39 data.
* SEXS, TGOV1: closed-form piecewise responses (limit hit and not hit).
* IEEEX1, EXDC2: a hybrid integration in which the non-windup limit is an event that switches
  the regulator between "free" and "held" (instead of the model's derivative gating).
* IEEEST: scipy.signal of the product transfer function (static limit = clip).
* Bad data: each error names the record and the field.
"""
from __future__ import annotations

import cmath
import math
import os

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from tcsc_sim.plants.standard import (Exdc2, ExciterInputs, Genrou, GenrouInputs,
                                      GovernorInputs, Ieeest, Ieeex1, ModelDataError,
                                      ModelInitError, PssInputs, Sexs, Tgov1)
from tcsc_sim.psse.dyr import read_dyr

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PSSE = os.path.join(HERE, 'tcsc_sim', 'cases', 'psse')
TOL = dict(rtol=1e-11, atol=1e-12)
WB = 2 * math.pi * 60


def kundur_genrou(k=0):
    recs = read_dyr(os.path.join(PSSE, 'kundur_two_area.dyr')).records
    return Genrou.from_record(recs[k], ra=0.0025)


# Kundur Example 12.6 power flow: P, Q (MW, Mvar), |V|, angle (deg) at the 20 kV terminals.
KUNDUR_PF = [(700.0, 185.0, 1.03, 20.2), (700.0, 235.0, 1.01, 10.5),
             (719.0, 176.0, 1.03, -6.8), (700.0, 202.0, 1.01, -17.0)]


# -- GENROU ----------------------------------------------------------------------------------

def test_genrou_saturation_through_its_points():
    g = kundur_genrou()
    s = g.saturation
    assert s(1.0) == pytest.approx(0.0392, abs=1e-14)
    assert s(1.2) == pytest.approx(0.2227, abs=1e-14)
    assert s(0.5 * s.a) == 0.0


@pytest.mark.parametrize('k', range(4))
def test_genrou_initialization_kundur(k):
    g = kundur_genrou(k)
    p, q, vm, va = KUNDUR_PF[k]
    v = cmath.rect(vm, math.radians(va))
    ini = g.initialize(v, p / 900.0, q / 900.0)
    dx = g.derivatives(ini.x, GenrouInputs(v, ini.efd, ini.pm))
    assert np.max(np.abs(dx)) < 1e-12
    s = g.electrical_power(ini.x, v)
    assert s.real == pytest.approx(p / 900.0, abs=1e-12)
    assert s.imag == pytest.approx(q / 900.0, abs=1e-12)
    assert ini.pm == pytest.approx(p / 900 + 0.0025 * abs(ini.i) ** 2, abs=1e-14)
    # the OpenIPSL closed form of the initial rotor angle (PSS/E GENROU initialization)
    assert _oipsl_delta0(g, v, p / 900.0, q / 900.0) == pytest.approx(ini.x[5], abs=1e-12)


def test_genrou_initialization_ieee39_and_random_points():
    recs = read_dyr(os.path.join(PSSE, 'ieee39.dyr')).records
    rng = np.random.default_rng(22)
    worst = 0.0
    for rec in recs:
        g = Genrou.from_record(rec, ra=0.001)
        for _ in range(5):
            v = cmath.rect(rng.uniform(0.95, 1.06), rng.uniform(-1.0, 1.0))
            p, q = rng.uniform(0.05, 1.0), rng.uniform(-0.3, 0.6)
            ini = g.initialize(v, p, q)
            worst = max(worst, np.max(np.abs(g.derivatives(ini.x, GenrouInputs(v, ini.efd,
                                                                               ini.pm)))))
    # saturated Kundur machine too, at heavy load
    g = kundur_genrou()
    v = cmath.rect(1.05, 0.3)
    ini = g.initialize(v, 1.0, 0.6)
    worst = max(worst, np.max(np.abs(g.derivatives(ini.x, GenrouInputs(v, ini.efd, ini.pm)))))
    assert worst < 1e-8


def _oipsl_delta0(g, v, p, q):
    zs = complex(g.ra, g.xd_pp)
    it = complex(p, -q) / v.conjugate()
    psi = zs * (it + v / zs)
    a_ = math.sqrt(g.s10 / (g.s12 * 1.2))
    A = 1.2 + 0.2 / (a_ - 1)
    B = 1.2 * g.s12 * (a_ - 1) ** 2 / 0.04
    u = abs(psi)
    dsat = B * (u - A) ** 2 / u if u > A else 0.0
    a = u + u * dsat * (g.xq - g.xl) / (g.xd - g.xl)
    b = abs(it) * (g.xd_pp - g.xq)
    th = cmath.phase(psi) - cmath.phase(it)
    return math.atan(b * math.cos(th) / (b * math.sin(th) - a)) + cmath.phase(psi)


def _oipsl_smib_rhs(g, vinf, xe, efd_of_t, pm):
    """GENROU in OpenIPSL's writing (PSS/E GENROU) on a SMIB: E'' behind X''d + Xe to V∞."""
    xd, xq, xpd, xpq, xpp, xl = g.xd, g.xq, g.xd_p, g.xq_p, g.xd_pp, g.xl
    k1d = (xpd - xpp) * (xd - xpd) / (xpd - xl) ** 2
    k1q = (xpq - xpp) * (xq - xpq) / (xpq - xl) ** 2
    k3d, k4d = (xpp - xl) / (xpd - xl), (xpd - xpp) / (xpd - xl)
    k3q, k4q = (xpp - xl) / (xpq - xl), (xpq - xpp) / (xpq - xl)
    a_ = math.sqrt(g.s10 / (g.s12 * 1.2)) if g.s12 else 0.0
    A = 1.2 + 0.2 / (a_ - 1)
    B = 1.2 * g.s12 * (a_ - 1) ** 2 / 0.04

    def se(u):
        return B * (u - A) ** 2 / u if (g.s10 and u > A) else 0.0

    def rhs(t, x):
        epq, epd, psikd, psikq, w, delta = x
        psippd = epq * k3d + psikd * k4d
        psippq = epd * k3q + psikq * k4q
        s, c = math.sin(delta), math.cos(delta)
        ud_inf = s * vinf.real - c * vinf.imag
        uq_inf = c * vinf.real + s * vinf.imag
        m = np.array([[g.ra, -(xpp + xe)], [xpp + xe, g.ra]])
        i_d, i_q = np.linalg.solve(m, [psippq - ud_inf, psippd - uq_inf])
        psid = psippd - xpp * i_d
        psiq = -psippq - xpp * i_q
        te = psid * i_q - psiq * i_d
        sat = se(math.hypot(psippd, psippq))
        xadifd = k1d * (epq - psikd - (xpd - xl) * i_d) + epq + i_d * (xd - xpd) + sat * psippd
        xaqilq = (k1q * (epd - psikq + (xpq - xl) * i_q) + epd - i_q * (xq - xpq)
                  + sat * psippq * (xq - xl) / (xd - xl))
        return [(efd_of_t(t) - xadifd) / g.tdo_p, -xaqilq / g.tqo_p,
                (epq - psikd - (xpd - xl) * i_d) / g.tdo_pp,
                (epd - psikq + (xpq - xl) * i_q) / g.tqo_pp,
                ((pm - g.d * w) / (w + 1) - te) / (2 * g.h), WB * w]
    return rhs


def _smib_rhs(g, vinf, xe, efd_of_t, pm):
    zt = g.source_impedance + 1j * xe

    def rhs(t, x):
        i = (g.subtransient_voltage(x) - vinf) / zt
        v = vinf + 1j * xe * i
        return g.derivatives(x, GenrouInputs(v, efd_of_t(t), pm))
    return rhs


@pytest.mark.parametrize('case', ['efd_step', 'pm_step'])
def test_genrou_matches_second_writing_on_smib(case):
    g = kundur_genrou()
    g = Genrou.from_cons(g.cons[:5] + (2.0,) + g.cons[6:], ra=0.0025)   # D = 2 exercised too
    xe = 0.3
    v = cmath.rect(1.03, 0.25)
    ini = g.initialize(v, 0.7, 0.2)
    vinf = v - 1j * xe * ini.i
    efd = (lambda t: ini.efd * (1.1 if t > 0.1 else 1.0)) if case == 'efd_step' else (
        lambda t: ini.efd)
    pm = ini.pm * (1.05 if case == 'pm_step' else 1.0)
    t_eval = np.linspace(0, 5, 501)
    ours = solve_ivp(_smib_rhs(g, vinf, xe, efd, pm), (0, 5), ini.x, method='DOP853',
                     t_eval=t_eval, max_step=0.01, **TOL)
    ref = solve_ivp(_oipsl_smib_rhs(g, vinf, xe, efd, pm), (0, 5), ini.x, method='DOP853',
                    t_eval=t_eval, max_step=0.01, **TOL)
    err = np.max(np.abs(ours.y - ref.y))
    assert err < 1e-8, err
    assert np.ptp(ours.y[5]) > 1e-3        # the rotor actually moved


def test_genrou_open_circuit_steady_state_with_saturation():
    g = kundur_genrou()
    efd = 1.3

    def rhs(t, x):
        return g.derivatives(x, GenrouInputs(g.subtransient_voltage(x), efd, 0.0))
    x0 = np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    sol = solve_ivp(rhs, (0, 150), x0, method='LSODA', rtol=1e-10, atol=1e-12)
    s = g.saturation
    # psi (1 + S(psi)) = EFD with S = B (psi - A)^2/psi: B psi^2 + (1 - 2AB) psi + B A^2 - EFD = 0
    roots = np.roots([s.b, 1 - 2 * s.a * s.b, s.b * s.a ** 2 - efd])
    psi = max(r.real for r in roots if abs(r.imag) < 1e-12)
    assert abs(g.subtransient_voltage(sol.y[:, -1])) == pytest.approx(psi, abs=1e-7)
    assert sol.y[1, -1] == pytest.approx(0.0, abs=1e-9)


def test_genrou_batch_equals_columns():
    g = kundur_genrou()
    rng = np.random.default_rng(1)
    x = rng.normal(0.5, 0.3, size=(6, 7))
    v = rng.normal(1, 0.1, 7) * np.exp(1j * rng.normal(0, 0.3, 7))
    efd, pm = rng.normal(2, 0.1, 7), rng.normal(0.7, 0.1, 7)
    batch = g.derivatives(x, GenrouInputs(v, efd, pm))
    for k in range(7):
        col = g.derivatives(x[:, k], GenrouInputs(v[k], efd[k], pm[k]))
        np.testing.assert_allclose(batch[:, k], col, rtol=0, atol=1e-14)


# -- SEXS ------------------------------------------------------------------------------------

SEXS = Sexs(0.1, 10.0, 100.0, 0.1, 0.0, 4.0)


def _sexs_closed_form(m: Sexs, efd0, du, t):
    """EFD(t) after a step du in VREF at t = 0 (equilibrium before), with the EMAX hold."""
    u0 = efd0 / m.k
    u1 = u0 + du
    r = m.ta / m.tb
    c = -m.k * (1 - r) * (u1 - u0)       # K y(t) = K u1 + c e^{-t/TB}
    a = c * m.tb / (m.tb - m.te)
    b = efd0 - m.k * u1 - a
    free = lambda tt: m.k * u1 + a * np.exp(-tt / m.tb) + b * np.exp(-tt / m.te)
    out = free(t)
    for lim, beyond in ((m.emax, m.k * u1 > m.emax), (m.emin, m.k * u1 < m.emin)):
        if beyond:     # K y(t) stays beyond the limit once EFD reaches it: held there
            ts = brentq(lambda tt: free(tt) - lim, 0.0, 100.0)
            out = np.where(t >= ts, lim, out)
    return out


@pytest.mark.parametrize('du', [0.001, 0.01, -0.005, 0.03, -0.03])
def test_sexs_step_closed_form(du):
    m = SEXS
    ini = m.initialize(2.0, 1.02)
    vref = ini.vref + du
    t = np.linspace(0, 40, 801)      # TB = 10 s: the lead-lag settles slowly

    def rhs(tt, x):
        return m.derivatives(x, ExciterInputs(1.02, vref))
    sol = solve_ivp(rhs, (0, 40), ini.x, method='DOP853', t_eval=t, max_step=0.02, **TOL)
    efd = np.array([m.output(m.project(x), ExciterInputs(1.02, vref)) for x in sol.y.T])
    expect = _sexs_closed_form(m, 2.0, du, t)
    assert np.max(np.abs(efd - expect)) < 1e-7
    hit = not m.emin < 2.0 + m.k * du < m.emax
    assert (np.max(efd) >= m.emax - 1e-12 or np.min(efd) <= m.emin + 1e-12) == hit


def test_sexs_te_zero_is_static_gain_and_scipy_lti():
    m = Sexs(0.2, 5.0, 50.0, 0.0, -5.0, 5.0)
    ini = m.initialize(1.5, 1.0)
    du = 0.01
    t = np.linspace(0, 10, 201)
    sol = solve_ivp(lambda tt, x: m.derivatives(x, ExciterInputs(1.0, ini.vref + du)), (0, 10),
                    ini.x, t_eval=t, **TOL)
    efd = np.array([m.output(x, ExciterInputs(1.0, ini.vref + du)) for x in sol.y.T])
    _, y, _ = signal.lsim(([m.k * m.ta, m.k], [m.tb, 1.0]), np.full(t.size, du), t)
    assert np.max(np.abs(efd - 1.5 - y)) < 1e-8


# -- IEEEX1 / EXDC2 --------------------------------------------------------------------------

DC_CONS = dict(tr=0.02, ka=50.0, ta=0.06, tb=0.5, tc=0.2, vrmax=1.6, vrmin=-1.2, ke=-0.05,
               te=0.5, kf=0.04, tf1=1.0, switch=0.0, e1=2.5, se1=0.1, e2=3.5, se2=0.4)
TG = 1.5      # the test's crude "generator": T dEt/dt = g EFD - Et  (field -> terminal voltage)
GAIN = 0.5


def _dc_hybrid(cls, du, t_end=6.0):
    """Integrate exciter + crude generator with the non-windup limit as switching events."""
    p = DC_CONS
    efd0 = 2.0
    et0 = GAIN * efd0
    # saturation from its own two points
    r = math.sqrt(p['se1'] * p['e1'] / (p['se2'] * p['e2']))
    A = (p['e1'] - r * p['e2']) / (1 - r)
    B = p['se2'] * p['e2'] / (p['e2'] - A) ** 2
    sat = lambda e: B * (e - A) ** 2 / e if e > A else 0.0
    vr0 = (p['ke'] + sat(efd0)) * efd0
    vref = et0 + vr0 / p['ka'] + du
    times_vt = cls is Exdc2

    def limits(et):
        k = et if times_vt else 1.0
        return p['vrmin'] * k, p['vrmax'] * k

    def parts(x):
        vm, s_ll, vr, efd, s_f, et = x      # s_ll: lead-lag output minus (TC/TB) u (own coords)
        vf = p['kf'] / p['tf1'] * (efd - s_f)
        u = vref - vm - vf
        y = s_ll + p['tc'] / p['tb'] * u
        return u, y, vf

    def rhs_free(t, x, held=None):
        vm, s_ll, vr, efd, s_f, et = x
        u, y, vf = parts(x)
        # lead-lag in output coordinates: TB y' = u + TC u' - y  ->  s_ll' = (u - y)/TB
        d_sll = (u - y) / p['tb']
        d_vr = 0.0 if held is not None else (p['ka'] * y - vr) / p['ta']
        vr_eff = held if held is not None else vr
        d_efd = (vr_eff - (p['ke'] + sat(efd)) * efd) / p['te']
        return [(et - vm) / p['tr'], d_sll, d_vr, d_efd, (efd - s_f) / p['tf1'],
                (GAIN * efd - et) / TG]

    u0 = vref - du - et0
    x = np.array([et0, vr0 / p['ka'] - p['tc'] / p['tb'] * u0, vr0, efd0, efd0, et0])
    t, mode, ts, side = 0.0, None, [], 1
    while t < t_end:
        if mode is None:
            def hit_hi(tt, xx):
                return xx[2] - limits(xx[5])[1]
            def hit_lo(tt, xx):
                return xx[2] - limits(xx[5])[0]
            hit_hi.terminal = hit_lo.terminal = True
            hit_hi.direction, hit_lo.direction = 1, -1
            sol = solve_ivp(rhs_free, (t, t_end), x, method='DOP853', events=[hit_hi, hit_lo],
                            dense_output=True, **TOL)
            if sol.status == 1:
                mode = 'hi' if sol.t_events[0].size else 'lo'
        else:
            side = 1 if mode == 'hi' else 0

            def rhs_held(tt, xx):
                return rhs_free(tt, xx, held=limits(xx[5])[side])

            def release(tt, xx):
                # free again once the lag's own rate falls behind the (moving) limit's rate:
                # (KA y - VR)/TA - d(limit)/dt changes sign, VR = limit
                lim = limits(xx[5])[side]
                dlim = (lim / xx[5]) * (GAIN * xx[3] - xx[5]) / TG if times_vt else 0.0
                return (p['ka'] * parts(xx)[1] - lim) / p['ta'] - dlim
            release.terminal = True
            release.direction = -1 if mode == 'hi' else 1
            sol = solve_ivp(rhs_held, (t, t_end), x, method='DOP853', events=[release],
                            dense_output=True, **TOL)
            if sol.status == 1:
                mode = None
        ts.append(sol)
        t = sol.t[-1]
        x = sol.y[:, -1].copy()
        if sol.status == 1:
            # entering "held": VR is the limit; leaving it: VR starts from the (moving) limit
            x[2] = limits(x[5])[side if mode is None else (1 if mode == 'hi' else 0)]
        side = 1 if mode == 'hi' else 0
    return ts, vref, efd0, et0


def _eval_hybrid(pieces, t):
    out = np.empty((6, t.size))
    for k, tt in enumerate(t):
        for sol in pieces:
            if sol.t[0] <= tt <= sol.t[-1]:
                out[:, k] = sol.sol(tt)
                break
    return out


def _rk4_projected(rhs, m, z0, t_end, dt, vref):
    n = int(round(t_end / dt))
    z = np.array(z0, dtype=float)
    out = np.empty((z.size, n + 1))
    out[:, 0] = z
    for k in range(n):
        f = lambda zz: np.asarray(rhs(0.0, zz))
        k1 = f(z)
        k2 = f(z + dt / 2 * k1)
        k3 = f(z + dt / 2 * k2)
        k4 = f(z + dt * k3)
        z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        z[:5] = m.project(z[:5], ExciterInputs(z[5], vref, 0.0, z[5]))
        out[:, k + 1] = z
    return out


@pytest.mark.parametrize('cls', [Ieeex1, Exdc2])
@pytest.mark.parametrize('du', [0.002, 0.08, -0.08])
def test_dc_exciter_matches_hybrid_integration(cls, du):
    pieces, vref, efd0, et0 = _dc_hybrid(cls, du)
    m = cls(**DC_CONS)
    ini = m.initialize(efd0, et0)
    assert ini.vref == pytest.approx(vref - du, abs=1e-14)
    assert np.max(np.abs(m.derivatives(ini.x, ExciterInputs(et0, ini.vref, 0.0, et0)))) < 1e-13

    def rhs(t, z):
        x, et = z[:5], z[5]
        dx = m.derivatives(x, ExciterInputs(et, vref, 0.0, et))
        return list(dx) + [(GAIN * m.output(x) - et) / TG]
    t = np.linspace(0, 6, 601)
    z0 = np.array(list(ini.x) + [et0])
    if cls is Ieeex1 or abs(du) < 0.01:
        sol_y = solve_ivp(rhs, (0, 6), z0, method='DOP853', t_eval=t, **TOL).y
        tol = 1e-6
    else:
        # EXDC2's limit moves with ETERM: the gated right-hand side chatters under an adaptive
        # step; integrate as the plants do (fixed step, limits projected after each step)
        sol_y = _rk4_projected(rhs, m, z0, 6.0, 2.5e-4, vref)[:, ::40]
        tol = 5e-5
    ref = _eval_hybrid(pieces, t)
    err_efd = np.max(np.abs(sol_y[3] - ref[3]))
    err_et = np.max(np.abs(sol_y[5] - ref[5]))
    assert err_efd < tol and err_et < tol, (err_efd, err_et)
    sol = type('S', (), {'y': sol_y})
    vr = np.array([m.regulator_output(m.project(z[:5], ExciterInputs(z[5], vref, 0.0, z[5])),
                                      ExciterInputs(z[5], vref, 0.0, z[5])) for z in sol.y.T])
    lo = DC_CONS['vrmin'] * (sol.y[5] if cls is Exdc2 else 1.0)
    hi = DC_CONS['vrmax'] * (sol.y[5] if cls is Exdc2 else 1.0)
    hit = np.any(vr >= hi - 1e-9) or np.any(vr <= lo + 1e-9)
    assert hit == (abs(du) > 0.01)
    assert len(pieces) >= (3 if abs(du) > 0.01 else 1)   # a limit reached and left again


def test_dc_exciter_ke_zero_pss_e_rule():
    m = Ieeex1(**{**DC_CONS, 'ke': 0.0})
    ini = m.initialize(2.0, 1.0)
    se0 = m.saturation(2.0)
    assert ini.model.ke_used == pytest.approx(DC_CONS['vrmax'] / 20.0 - se0)
    assert ini.x[2] == pytest.approx(DC_CONS['vrmax'] / 10.0)
    assert np.max(np.abs(ini.model.derivatives(ini.x, ExciterInputs(1.0, ini.vref)))) < 1e-13


# -- TGOV1 -----------------------------------------------------------------------------------

def _tgov1_closed_form(m: Tgov1, pm0, dw, t):
    """PMECH(t) for a constant speed deviation dw from t = 0 (equilibrium at pm0 before)."""
    p_inf = pm0 - dw / m.r
    hit = p_inf > m.vmax or p_inf < m.vmin
    lim = m.vmax if p_inf > m.vmax else m.vmin
    ts = m.t1 * math.log((pm0 - p_inf) / (lim - p_inf)) if hit else math.inf
    # valve v(t) = p_inf + (pm0 - p_inf) e^{-t/T1} up to ts, then lim.
    # lead-lag state z: T3 z' = v - z; z = p_inf + A e^{-t/T1} + B e^{-t/T3} for t < ts.
    c = pm0 - p_inf
    A = c * m.t1 / (m.t1 - m.t3)
    Bc = pm0 - p_inf - A
    v = np.where(t < ts, p_inf + c * np.exp(-t / m.t1), lim)
    z = p_inf + A * np.exp(-t / m.t1) + Bc * np.exp(-t / m.t3)
    if hit:
        zs = p_inf + A * math.exp(-ts / m.t1) + Bc * math.exp(-ts / m.t3)
        z = np.where(t < ts, z, lim + (zs - lim) * np.exp(-(t - ts) / m.t3))
    y = z + (m.t2 / m.t3) * (v - z)
    return y - m.dt * dw


@pytest.mark.parametrize('dw', [-0.002, -0.02, 0.002, 0.04])
def test_tgov1_closed_form(dw):
    m = Tgov1(0.05, 0.5, 1.0, 0.2, 1.0, 3.0, 0.1)
    pm0 = 0.8
    ini = m.initialize(pm0)
    t = np.linspace(0, 10, 501)
    sol = solve_ivp(lambda tt, x: m.derivatives(x, GovernorInputs(dw, ini.pref)), (0, 10),
                    ini.x, method='DOP853', t_eval=t, **TOL)
    pm = np.array([m.output(m.project(x), GovernorInputs(dw, ini.pref)) for x in sol.y.T])
    expect = _tgov1_closed_form(m, pm0, dw, t)
    assert np.max(np.abs(pm - expect)) < 1e-7
    valve = np.clip(sol.y[0], m.vmin, m.vmax)
    p_inf = pm0 - dw / m.r
    assert (np.max(valve) >= m.vmax - 1e-12 or np.min(valve) <= m.vmin + 1e-12) == (
        not m.vmin < p_inf < m.vmax)


# -- IEEEST ----------------------------------------------------------------------------------

@pytest.mark.parametrize('cons', [
    (1.0, 0.02, 0.5, 0.01, 0.3, 0.005, 0.15, 0.05, 0.3, 0.1, 2.0, 2.0, 5.0, 0.1, -0.1, 0, 0),
    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2, 0.04, 0.0, 0.0, 3.0, 3.0, 2.0, 0.05, -0.05, 0, 0),
    (0.1, 0.0, 0.0, 0.0, 0.05, 0.0, 0.2, 0.04, 0.3, 0.05, 3.0, 3.0, 2.0, 0.05, -0.05, 0, 0),
])
@pytest.mark.parametrize('du', [0.001, 0.05])
def test_ieeest_against_transfer_function(cons, du):
    m = Ieeest(*cons)
    a1, a2, a3, a4, a5, a6, t1, t2, t3, t4, t5, t6, ks = cons[:13]
    num = np.polymul(np.polymul([a6, a5, 1.0], [t1, 1.0]), np.polymul([t3, 1.0], [ks * t5, 0.0]))
    den = np.polymul(np.polymul(np.polymul([a2, a1, 1.0], [a4, a3, 1.0]), [t2, 1.0]),
                     np.polymul([t4, 1.0], [t6, 1.0]))
    u0 = 0.3
    ini = m.initialize(u0)
    assert m.output(ini.x, PssInputs(u0)) == 0.0
    t = np.linspace(0, 5, 1001)
    sol = solve_ivp(lambda tt, x: m.derivatives(x, PssInputs(u0 + du)), (0, 5), ini.x,
                    method='DOP853', t_eval=t, rtol=1e-12, atol=1e-14)
    vss = np.array([m.output(x, PssInputs(u0 + du)) for x in sol.y.T])
    _, y, _ = signal.lsim(signal.lti(np.trim_zeros(num, 'f'), np.trim_zeros(den, 'f')),
                          np.full(t.size, du), t)
    expect = np.clip(y, m.lsmin, m.lsmax)
    assert np.max(np.abs(vss[1:] - expect[1:])) < 1e-6
    assert (np.max(np.abs(vss)) >= m.lsmax - 1e-12) == (du > 0.01) == (np.max(y) > m.lsmax)
    # cut-out
    m2 = Ieeest(*cons[:15], 1.1, 0.9)
    assert m2.output(sol.y[:, 50], PssInputs(u0 + du, vct=1.2)) == 0.0
    assert m2.output(sol.y[:, 50], PssInputs(u0 + du, vct=1.0)) == vss[50]


# -- bad data and set points -----------------------------------------------------------------

KUNDUR_CONS = (8.0, 0.03, 0.4, 0.05, 6.5, 0.0, 1.8, 1.7, 0.3, 0.55, 0.25, 0.2, 0.0392, 0.2227)


def _with(cons, k, value):
    c = list(cons)
    c[k] = value
    return c


@pytest.mark.parametrize('cls, cons, k, value, field', [
    (Genrou, KUNDUR_CONS, 0, 0.0, "T'do"),
    (Genrou, KUNDUR_CONS, 3, -0.1, "T''qo"),
    (Genrou, KUNDUR_CONS, 13, 0.03, 'S(1.2)'),          # S(1.2) < S(1.0)
    (Genrou, KUNDUR_CONS, 12, -0.01, 'S(1.0)'),
    (Genrou, KUNDUR_CONS, 10, 0.35, "X''d"),            # X''d > X'd
    (Genrou, KUNDUR_CONS, 11, 0.3, 'Xl'),               # Xl > X''d
    (Genrou, KUNDUR_CONS, 4, 0.0, 'H'),
    (Genrou, KUNDUR_CONS, 6, float('nan'), 'Xd'),
    (Sexs, (0.1, 10.0, 100.0, 0.1, 0.0, 4.0), 1, 0.0, 'TB'),
    (Sexs, (0.1, 10.0, 100.0, 0.1, 0.0, 4.0), 4, 5.0, 'EMIN'),   # EMIN > EMAX
    (Ieeex1, tuple(DC_CONS.values()), 8, 0.0, 'TE'),
    (Ieeex1, tuple(DC_CONS.values()), 3, 0.0, 'TB'),              # TB = 0, TC != 0
    (Ieeex1, tuple(DC_CONS.values()), 6, 2.0, 'VRMIN'),           # VRMIN > VRMAX
    (Exdc2, tuple(DC_CONS.values()), 15, 0.05, 'SE(E2)'),         # SE(E2) < SE(E1)
    (Exdc2, tuple(DC_CONS.values()), 14, 2.0, 'E2'),              # E2 < E1
    (Exdc2, tuple(DC_CONS.values()), 10, 0.0, 'TF1'),
    (Tgov1, (0.05, 0.5, 1.0, 0.2, 1.0, 3.0, 0.1), 5, 0.0, 'T3'),
    (Tgov1, (0.05, 0.5, 1.0, 0.2, 1.0, 3.0, 0.1), 0, 0.0, 'R'),
    (Tgov1, (0.05, 0.5, 1.0, 0.2, 1.0, 3.0, 0.1), 3, 1.5, 'VMIN'),
    (Ieeest, (0.0,) * 6 + (0.2, 0.04, 0.0, 0.0, 3.0, 3.0, 20.0, 0.05, -0.05, 0, 0), 5, 0.1, 'A6'),
    (Ieeest, (0.0,) * 6 + (0.2, 0.04, 0.0, 0.0, 3.0, 3.0, 20.0, 0.05, -0.05, 0, 0), 11, 0.0, 'T6'),
])
def test_bad_data_names_record_and_field(cls, cons, k, value, field):
    with pytest.raises(ModelDataError) as exc:
        cls.from_cons(_with(cons, k, value), bus=7, id='G', file='plant.dyr', line=12)
    e = exc.value
    assert e.field == field
    assert str(e).startswith(f'plant.dyr:12: field {field}: {cls.MODEL} at bus 7 ID ')
    assert e.record.model == cls.MODEL


def test_wrong_number_of_cons():
    with pytest.raises(ModelDataError, match="field S\\(1.2\\)"):
        Genrou.from_cons(KUNDUR_CONS[:-1], file='a.dyr', line=3)


def test_saturation_off_when_the_first_point_is_zero():
    """SE(E1) = 0 (S(1.0) = 0) means no saturation, whatever the second point: PSS/E's convention
    as OpenIPSL's PSS/E SE function and ANDES's ExcQuadSat read it. ANDES's own Kundur data write
    an unsaturated DC exciter as E1 = 0, SE(E1) = 0, E2 = 1, SE(E2) = 1; read literally that curve
    would be SE(x) = x (VR0 = (KE + EFD0) EFD0, beyond VRMAX)."""
    andes_kundur = (0.02, 20.0, 0.02, 1.0, 1.0, 5.2, -4.16, 1.0, 0.83, 0.0754, 1.246, 0.0,
                    0.0, 0.0, 1.0, 1.0)
    m = Exdc2.from_cons(andes_kundur, bus=1, id='1', file='kundur_full.dyr', line=4)
    assert not m.saturation.active
    assert m.saturation(np.array([0.5, 2.0, 5.0])).tolist() == [0.0, 0.0, 0.0]
    init = m.initialize(2.0, 1.0)
    assert init.x[2] == pytest.approx(m.ke * 2.0)          # VR0 = KE EFD0, no SE term
    g = Genrou.from_cons(KUNDUR_CONS[:12] + (0.0, 0.3))
    assert not g.saturation.active
    # a positive first point still saturates, and a second point below it is still refused
    assert Genrou.from_cons(KUNDUR_CONS).saturation.active
    with pytest.raises(ModelDataError, match='SE\\(E2\\)'):
        Exdc2.from_cons(andes_kundur[:12] + (1.0, 0.2, 2.0, 0.1), file='a.dyr', line=1)


def test_set_point_outside_limits_names_the_limit():
    with pytest.raises(ModelInitError) as exc:
        SEXS.initialize(4.5, 1.0)
    assert exc.value.field == 'EMAX'
    with pytest.raises(ModelInitError) as exc:
        Ieeex1(**DC_CONS).initialize(4.0, 1.0)       # VR0 = (KE + SE) EFD > VRMAX
    assert exc.value.field == 'VRMAX'
    with pytest.raises(ModelInitError) as exc:
        Exdc2(**DC_CONS).initialize(3.5, 0.5, 0.5)    # VRMAX·ETERM too low at 0.5 p.u.
    assert exc.value.field == 'VRMAX'
    with pytest.raises(ModelInitError) as exc:
        Tgov1(0.05, 0.5, 1.0, 0.2, 1.0, 3.0, 0.1).initialize(1.05)
    assert exc.value.field == 'VMAX'
    with pytest.raises(ModelInitError) as exc:
        Tgov1(0.05, 0.5, 1.0, 0.2, 1.0, 3.0, 0.1).initialize(0.1)
    assert exc.value.field == 'VMIN'
    assert 'violates VMIN' in str(exc.value)


def test_controllers_batch_equal_columns():
    rng = np.random.default_rng(5)
    B = 6
    cases = [
        (Sexs(0.1, 10.0, 100.0, 0.1, 0.0, 4.0), lambda k: ExciterInputs(
            ec[k], vr[k], vs[k]), 2),
        (Ieeex1(**DC_CONS), lambda k: ExciterInputs(ec[k], vr[k], vs[k]), 5),
        (Exdc2(**DC_CONS), lambda k: ExciterInputs(ec[k], vr[k], vs[k], ec[k]), 5),
        (Tgov1(0.05, 0.5, 1.0, 0.2, 1.0, 3.0, 0.1), lambda k: GovernorInputs(vs[k], vr[k]), 2),
        (Ieeest(1.0, 0.02, 0.5, 0.01, 0.3, 0.005, 0.15, 0.05, 0.3, 0.1, 2.0, 2.0, 5.0, 0.1,
                -0.1, 0, 0), lambda k: PssInputs(vs[k]), 7),
    ]
    for m, inp, n in cases:
        ec, vr, vs = (rng.normal(1, 0.05, B), rng.normal(1.05, 0.05, B),
                      rng.normal(0, 0.02, B))
        x = rng.normal(1.0, 0.8, size=(n, B))
        x[0] = np.where(np.arange(B) % 2, x[0], 1.6)         # some states at a limit
        whole = inp(slice(None))
        batch = m.derivatives(x, whole)
        for k in range(B):
            np.testing.assert_allclose(batch[:, k], m.derivatives(x[:, k], inp(k)), atol=1e-13,
                                       err_msg=m.MODEL)


def test_errors_pickle_and_are_psse_errors():
    import pickle

    from tcsc_sim.psse.errors import PsseFormatError
    with pytest.raises(ModelDataError) as exc:
        Tgov1.from_cons([0.05, 0.5, 0.2, 1.0, 1.0, 3.0, 0.0], bus=2, id='1', file='g.dyr', line=4)
    e = exc.value
    assert isinstance(e, PsseFormatError) and isinstance(e, ValueError)
    assert (e.file, e.line, e.field) == ('g.dyr', 4, 'VMIN')
    e2 = pickle.loads(pickle.dumps(e))
    assert str(e2) == str(e) and e2.field == 'VMIN'
