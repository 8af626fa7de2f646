"""Test support for the Chapter 4 tests (no tests here): the Appendix B four-machine network.

Built independently of ``tcsc_sim`` from the printed Appendix B data so the design model can be
checked against a second construction of the partial structure-preserving partition (Sec 2.5).
"""
from __future__ import annotations

import numpy as np

LINES = [(1, 5, 0.0, 0.25), (2, 6, 0.9, 3.65), (3, 7, 0.0, 0.5), (4, 8, 0.0, 0.1),
         (5, 6, 1.0, 2.4), (6, 7, 2.5, 20.0), (7, 8, 1.12, 4.368), (6, 8, 1.0, 1.0)]
V_MAG = [1.0, 0.9999809, 1.0, 1.0, 0.9627064, 0.9772128, 0.9334257, 0.9905243]
V_DEG = [0.0, -52.7222, -50.3162, -71.6452, -16.2619, -59.1333, -72.2792, -72.4146]
S_GEN = [1.07831 + 0.3032307j, 0.03 + 5.11403e-4j, 0.698 + 0.2686248j, 0.1319998 + 0.0956319j]
S_LOAD = {5: 0.816 + 0.0j, 6: 0.089 - 0.089j, 7: 0.711 + 0.0j, 8: 0.222 - 0.05j}
M = np.array([290.0, 2.95, 5.0, 3.95])
D = np.array([10.0, 0.5, 2.0, 1.0])
XD = np.array([0.3236, 0.3236, 0.3236, 0.346])


def appendix_b_network(tcsc_line=(6, 7)):
    """(Y1, Y2, Y3, Y4_0, F, E_mag, delta_abs, Pm): the PSP partition with TCSC buses ``tcsc_line``."""
    V = np.array(V_MAG) * np.exp(1j * np.radians(V_DEG))
    nb, ng = 8, 4
    Y = np.zeros((nb + ng, nb + ng), complex)

    def add(a, b, y):
        Y[a, a] += y
        Y[b, b] += y
        Y[a, b] -= y
        Y[b, a] -= y

    for f, t, r, x in LINES:
        add(ng + f - 1, ng + t - 1, 1.0 / complex(r, x))
    for bus, s in S_LOAD.items():
        Y[ng + bus - 1, ng + bus - 1] += np.conj(s) / abs(V[bus - 1]) ** 2
    Eph = np.empty(ng, complex)
    for i in range(ng):
        Eph[i] = V[i] + 1j * XD[i] * np.conj(S_GEN[i] / V[i])
        add(i, ng + i, 1.0 / (1j * XD[i]))
    keep = list(range(ng)) + [ng + tcsc_line[0] - 1, ng + tcsc_line[1] - 1]
    elim = [k for k in range(nb + ng) if k not in keep]
    Yk = Y[np.ix_(keep, keep)] - Y[np.ix_(keep, elim)] @ np.linalg.solve(
        Y[np.ix_(elim, elim)], Y[np.ix_(elim, keep)])
    Y1, Y2, Y3, Y4 = Yk[:ng, :ng], Yk[:ng, ng:], Yk[ng:, :ng], Yk[ng:, ng:]
    F = np.array([[[1.0, -1.0], [-1.0, 1.0]]])
    I = Y @ np.concatenate([Eph, V])
    Pm = np.real(Eph * np.conj(I[:ng]))
    return Y1, Y2, Y3, Y4, F, np.abs(Eph), np.angle(Eph), Pm
