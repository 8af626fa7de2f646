"""Side by side on the same SMIB fault: the dissertation's 11-state machine + IEEE Type I AVR
(the Chapter 5 plant, ``smib_detailed``) and GENROU + IEEEX1 with the mapped parameters.

Mapping (docs/standard-models.md): Xd, Xq, Xl = 0.10 (the text's xd - xad = 0.15 exceeds its
X''d, which GENROU cannot hold), X'd = xd - xad²/xF, X''d (the d-axis
subtransient reactance; GENROU forces X''q = X''d, the text's X''q is 0.185), X'q = Xq (one q-axis
damper), T'do = xF/(ωb rF), T''do = (xkD - xad²/xF)/(ωb rkD), T''qo = xkQ/(ωb rkQ), H = M/2,
Ra = ra, ωb = 377; IEEEX1 = the Appendix A regulator with TB = TC = 0 and no saturation. Network:
the smib_detailed lines (two 0.04 + j0.6 in parallel), operating point 0.8 + j0.1 at 1.0 p.u.;
a 4-cycle bolted fault at the terminal at t = 0.5 s cleared by opening one line.
``python test/test_standard_models_side_by_side.py`` prints the two trajectories' measures.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from tcsc_sim.case import load_case
from tcsc_sim.events import Fault, Scenario
from tcsc_sim.plants.machine_detailed import APPENDIX_A_AVR, APPENDIX_A_MACHINE
from tcsc_sim.plants.standard import ExciterInputs, Genrou, GenrouInputs, Ieeex1

T_FAULT, CYCLES, T_END = 0.5, 4, 5.0


def mapped_models():
    p, a = APPENDIX_A_MACHINE, APPENDIX_A_AVR
    wb = p.omega_b
    # Appendix A has xkD = 1.526 < xad = 1.55 (a negative kD leakage), so its X''d = 0.118 lies
    # below the stator leakage xd - xad = 0.15, which GENROU's structure (Xl <= X''d) refuses:
    # the mapping takes Xl = 0.10 (below X''d) instead
    xl = 0.10
    g = Genrou(tdo_p=p.xF / (wb * p.rF), tdo_pp=(p.xkD - p.xad ** 2 / p.xF) / (wb * p.rkD),
               tqo_p=1.0, tqo_pp=p.xkQ / (wb * p.rkQ), h=p.M / 2, d=p.D, xd=p.xd, xq=p.xq,
               xd_p=p.xd_transient, xq_p=p.xq, xd_pp=p.xd_subtransient, xl=xl, s10=0.0,
               s12=0.0, ra=p.ra, omega_b=wb)
    e = Ieeex1(tr=a.TR, ka=a.KA, ta=a.TA, tb=0.0, tc=0.0, vrmax=a.VRmax, vrmin=a.VRmin, ke=a.KE,
               te=a.TE, kf=a.KF, tf1=a.TF, switch=0.0, e1=0.0, se1=0.0, e2=0.0, se2=0.0)
    return g, e


def detailed_run():
    case = load_case('smib_detailed')
    sim = case.make_simulator(Scenario(events=(Fault.cycles(1, CYCLES, t_s=T_FAULT,
                                                            trip_line=(1, 2)),)), h_s=1 / 60)
    s = sim.reset()
    rows = [(s.rel_angles_rad[0], s.extra['Vt_pu'], s.extra['EF_pu'])]
    for _ in range(int(round(T_END * 60))):
        s = sim.step(0.0)
        rows.append((s.rel_angles_rad[0], s.extra['Vt_pu'], s.extra['EF_pu']))
    return np.array(rows).T


def standard_run():
    g, e = mapped_models()
    z_pre = complex(0.04, 0.6) / 2
    z_post = complex(0.04, 0.6)
    s = complex(0.8, 0.1)
    theta = -np.angle(1 - z_pre * s.conjugate())        # terminal angle with V∞ at 0
    vt = np.exp(1j * theta)
    gi = g.initialize(vt, s.real, s.imag)
    vinf = vt - z_pre * gi.i
    ei = e.initialize(gi.efd, 1.0)
    exc = ei.model

    def rhs_factory(z):
        def rhs(t, x):
            xg, xe = x[:6], x[6:]
            if z is None:                                 # bolted fault at the terminal
                v = 0.0j
            else:
                i = (g.subtransient_voltage(xg) - vinf) / (g.source_impedance + z)
                v = vinf + z * i
            inp = ExciterInputs(abs(v), ei.vref)
            return np.concatenate([g.derivatives(xg, GenrouInputs(v, exc.output(xe), gi.pm)),
                                   exc.derivatives(xe, inp)])
        return rhs

    t_clear = T_FAULT + CYCLES / 60
    segments = [(0.0, T_FAULT, z_pre), (T_FAULT, t_clear, None), (t_clear, T_END, z_post)]
    x = np.concatenate([gi.x, ei.x])
    t_all = np.arange(int(round(T_END * 60)) + 1) / 60
    delta = np.empty(t_all.size)
    vmag = np.empty(t_all.size)
    efd = np.empty(t_all.size)
    for t0, t1, z in segments:
        sol = solve_ivp(rhs_factory(z), (t0, t1), x, method='DOP853', rtol=1e-9, atol=1e-11,
                        dense_output=True)
        x = sol.y[:, -1].copy()
        x[6:] = exc.project(x[6:])
        mask = (t_all >= t0 - 1e-12) & (t_all <= t1 + 1e-12)
        for k in np.nonzero(mask)[0]:
            if (z is None and t_all[k] in (t0,)) or (z is not None and t_all[k] == t0 and t0 > 0):
                continue                                 # sample k: interval ending at t_k
            xk = sol.sol(t_all[k])
            delta[k] = xk[5]
            if z is None:
                vmag[k] = 0.0
            else:
                i = (g.subtransient_voltage(xk[:6]) - vinf) / (g.source_impedance + z)
                vmag[k] = abs(vinf + z * i)
            efd[k] = xk[9]
    return np.vstack([delta, vmag, efd]), gi


def measures(traj):
    d = np.degrees(traj[0])
    t = np.arange(d.size) / 60
    after = t > T_FAULT + CYCLES / 60
    return dict(delta0=d[0], peak=d.max(), t_peak=t[np.argmax(d)], trough=d[after].min(),
                final=d[-1], stable=bool(np.all(np.abs(traj[0]) < math.pi)))


def test_side_by_side_same_smib_fault():
    det = detailed_run()
    std, gi = standard_run()
    md, ms = measures(det), measures(std)
    assert md['stable'] and ms['stable']
    assert abs(md['delta0'] - ms['delta0']) < 1e-6          # same steady state (no saturation)
    assert abs(det[2][0] - std[2][0]) < 1e-6                # same field voltage EF0 = EFD0
    assert abs(md['peak'] - ms['peak']) < 10.0               # first swing within 10 degrees
    # GENROU drops the stator transients (no DC-offset braking torque in the fault): its first
    # swing peaks earlier (0.77 s vs 1.00 s); the small-signal modes agree (next test)


def genrou_smib_jacobian():
    g, e = mapped_models()
    z = complex(0.04, 0.6) / 2
    s = complex(0.8, 0.1)
    vt = np.exp(-1j * np.angle(1 - z * s.conjugate()))
    gi = g.initialize(vt, s.real, s.imag)
    vinf = vt - z * gi.i
    ei = e.initialize(gi.efd, 1.0)
    exc = ei.model

    def f(x):
        xg, xe = x[:6], x[6:]
        v = vinf + z * (g.subtransient_voltage(xg) - vinf) / (g.source_impedance + z)
        inp = ExciterInputs(abs(v), ei.vref)
        return np.concatenate([g.derivatives(xg, GenrouInputs(v, exc.output(xe), gi.pm)),
                               exc.derivatives(xe, inp)])
    x0 = np.concatenate([gi.x, ei.x])
    jac = np.empty((x0.size, x0.size))
    for k in range(x0.size):
        d = np.zeros(x0.size)
        d[k] = 1e-7
        jac[:, k] = (f(x0 + d) - f(x0 - d)) / 2e-7
    return jac


def oscillatory(a):
    ev = np.linalg.eigvals(a)
    return sorted((v for v in ev if v.imag > 1.0), key=lambda v: v.imag)


def test_side_by_side_small_signal_modes():
    from tcsc_sim.plants.detailed_smib import linearize
    det = oscillatory(linearize(load_case('smib_detailed')))
    std = oscillatory(genrou_smib_jacobian())
    # exciter-field mode (~1.0 rad/s), electromechanical (~13.2 rad/s), regulator (~28 rad/s)
    for a, b in zip(det[:3], std[:3]):
        assert abs(a.imag - b.imag) < 0.01 * a.imag, (a, b)
        assert abs(a.real - b.real) < 0.25 * abs(a.real) + 0.05, (a, b)


if __name__ == '__main__':
    det = detailed_run()
    std, gi = standard_run()
    md, ms = measures(det), measures(std)
    for name, m in (('11-state + Type I', md), ('GENROU + IEEEX1', ms)):
        print(f"{name:18s} delta0 {m['delta0']:.4f} deg, first-swing peak {m['peak']:.2f} deg at "
              f"{m['t_peak']:.3f} s, trough {m['trough']:.2f}, final (5 s) {m['final']:.2f}, "
              f"stable {m['stable']}")
    from tcsc_sim.plants.detailed_smib import linearize
    for name, modes in (('11-state + Type I', oscillatory(linearize(load_case('smib_detailed')))),
                        ('GENROU + IEEEX1', oscillatory(genrou_smib_jacobian()))):
        print(f'{name:18s} modes ' + ', '.join(f'{v.real:.3f}{v.imag:+.3f}j' for v in modes[:3]))
    dd = np.degrees(np.abs(det[0] - std[0]))
    print(f'max |delta difference| {dd.max():.2f} deg, at 1 s {dd[60]:.2f}, over the last 1 s '
          f'{dd[-60:].max():.2f}; EF0 {det[2][0]:.5f} vs EFD0 {std[2][0]:.5f}')
