"""SMIB check of the standard models: GENROU (+ SEXS or IEEEX1, + TGOV1) on an infinite bus.

The Kundur G1 GENROU record (kundur_two_area.dyr) at its Example 12.6 power flow (700 MW,
185 Mvar at 1.03 p.u. on 900 MVA) behind its 0.15 p.u. step-up transformer plus a 0.35 p.u.
line (machine base) to an infinite bus. Initialized at equilibrium, integrated with
scipy.integrate.solve_ivp: it stays at rest for 10 s, and a +0.01 p.u. step in the exciter
reference raises the terminal voltage to a new equilibrium with a decaying electromechanical
swing. ``python test/test_standard_models_smib.py`` prints the numbers.
"""
from __future__ import annotations

import cmath
import math
import os

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tcsc_sim.plants.standard import (ExciterInputs, Genrou, GenrouInputs, GovernorInputs,
                                      Ieeex1, Sexs, Tgov1)
from tcsc_sim.psse.dyr import read_dyr

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
XE = 0.5          # 0.15 transformer + 0.35 line, p.u. on 900 MVA
SEXS = Sexs.from_cons([0.1, 10.0, 100.0, 0.05, 0.0, 5.0], bus=1, id='1')
IEEEX1 = Ieeex1.from_cons([0.02, 400.0, 0.02, 0.0, 0.0, 7.3, -7.3, 1.0, 0.8, 0.03, 1.0, 0.0,
                           2.47, 0.035, 4.5, 0.47], bus=1, id='1')
TGOV1 = Tgov1.from_cons([0.05, 0.5, 1.0, 0.0, 2.1, 7.0, 0.0], bus=1, id='1')


def build(exciter, governor=None):
    g = Genrou.from_record(read_dyr(os.path.join(HERE, 'tcsc_sim', 'cases', 'psse',
                                                 'kundur_two_area.dyr')).records[0], ra=0.0025)
    v0 = cmath.rect(1.03, math.radians(20.2))
    gi = g.initialize(v0, 700 / 900, 185 / 900)
    vinf = v0 - 1j * XE * gi.i
    ei = exciter.initialize(gi.efd, abs(v0))
    exc = ei.model
    x0 = [gi.x, ei.x]
    pref = None
    if governor is not None:
        go = governor.initialize(gi.pm)
        x0.append(go.x)
        pref = go.pref
    x0 = np.concatenate(x0)
    n_g, n_e = 6, exc.n_states
    zt = g.source_impedance + 1j * XE

    def terminal(x):
        i = (g.subtransient_voltage(x[:n_g]) - vinf) / zt
        return vinf + 1j * XE * i

    def rhs_factory(dvref):
        def rhs(t, x):
            xg, xe = x[:n_g], x[n_g:n_g + n_e]
            v = terminal(x)
            inp = ExciterInputs(abs(v), ei.vref + (dvref if t >= 0.5 else 0.0))
            efd = exc.output(xe, inp)
            if governor is None:
                pm = gi.pm
                tail = []
            else:
                ginp = GovernorInputs(xg[4], pref)
                xgov = x[n_g + n_e:]
                pm = governor.output(xgov, ginp)
                tail = [governor.derivatives(xgov, ginp)]
            return np.concatenate([g.derivatives(xg, GenrouInputs(v, efd, pm)),
                                   exc.derivatives(xe, inp)] + tail)
        return rhs
    return g, exc, x0, rhs_factory, terminal, gi, vinf


def run(exciter, governor=None, dvref=0.0, t_end=10.0):
    g, exc, x0, rhs_factory, terminal, gi, vinf = build(exciter, governor)
    t = np.linspace(0, t_end, int(t_end * 100) + 1)
    sol = solve_ivp(rhs_factory(dvref), (0, t_end), x0, method='LSODA', t_eval=t, rtol=1e-10,
                    atol=1e-12)
    assert sol.success
    vt = np.array([abs(terminal(x)) for x in sol.y.T])
    return sol, vt, x0, gi


CASES = [('SEXS', SEXS, None), ('IEEEX1', IEEEX1, None), ('SEXS+TGOV1', SEXS, TGOV1)]


@pytest.mark.parametrize('name, exc, gov', CASES)
def test_smib_at_rest_for_10_s(name, exc, gov):
    sol, vt, x0, gi = run(exc, gov)
    drift = np.max(np.abs(sol.y - x0[:, None]))
    assert drift < 1e-8, drift
    assert np.max(np.abs(vt - 1.03)) < 1e-8


@pytest.mark.parametrize('name, exc, gov', CASES)
def test_smib_reference_step_responds_sensibly(name, exc, gov):
    sol, vt, x0, gi = run(exc, gov, dvref=0.01, t_end=10.0)
    delta = sol.y[5]
    before = sol.t < 0.5
    assert np.max(np.abs(vt[before] - 1.03)) < 1e-8
    # the terminal voltage rises by a fraction of the step (finite loop gain), monotonically at
    # first, without overshooting the reference change by more than 60 %
    dv = vt[-1] - 1.03
    assert 0.004 < dv < 0.0105, dv
    assert np.max(vt) - 1.03 < 0.016
    # more excitation: the rotor angle falls (stronger synchronizing coupling), the swing decays
    assert delta[-1] < x0[5]
    assert np.max(np.abs(sol.y[4][sol.t > 8.0])) < 0.5 * np.max(np.abs(sol.y[4]))


if __name__ == '__main__':
    for name, exc, gov in CASES:
        sol, vt, x0, gi = run(exc, gov)
        drift = np.max(np.abs(sol.y - x0[:, None]))
        sol2, vt2, _, _ = run(exc, gov, dvref=0.01)
        sp = sol2.y[4]
        print(f'{name:11s} rest drift {drift:.2e}; Vref +0.01: Vt {vt2[-1]:.5f} (peak '
              f'{vt2.max():.5f}), delta {math.degrees(x0[5]):.3f} -> '
              f'{math.degrees(sol2.y[5][-1]):.3f} deg, |speed| max {np.max(np.abs(sp)):.2e} '
              f'(t > 8 s: {np.max(np.abs(sp[sol2.t > 8])):.2e}), EFD0 {gi.efd:.4f}')
