"""Compiled explicit RK integration of the classical swing equations (2.56) over one control
interval: the backend of larger systems (``integrators.CompiledClassicalRK``), where the per-call
cost of numpy on ten-element vectors dominated.

Compiled by numba without fast-math (``tcsc_sim.compiled``: IEEE operations in source order, so a
result does not depend on the CPU's vector extensions).
"""
from __future__ import annotations

import math

import numpy as np
from tcsc_sim.compiled import compiled


@compiled
def advance(d, s, nsteps, h, a, b, c, Gp, Bp, p, iM, D, wb, pm_table):
    """(δ, s) advanced in place by nsteps RK steps of h with the tableau (a, b, c):
        dδ_i/dt = ω_b s_i,
        ds_i/dt = p_i - (D_i s_i + Σ_{j≠i} G'_ij cos δ_ij + B'_ij sin δ_ij) / M_i,
    with G' + jB' = E_i E_j Yred_ij and p_i = (Pm_i - E_i² G_ii)/M_i. ``pm_table`` (nsteps, S, n),
    when not empty, replaces p at every stage (a mechanical power varying inside the interval).
    """
    n = d.size
    S = b.size
    kd = np.empty((S, n))
    ks = np.empty((S, n))
    x = np.empty(n)
    y = np.empty(n)
    cs = np.empty(n)
    sn = np.empty(n)
    e = np.empty(n)
    varying = pm_table.shape[0] > 0
    for k in range(nsteps):
        for st in range(S):
            for i in range(n):
                xi = d[i]
                yi = s[i]
                for j in range(st):
                    aj = a[st, j]
                    if aj != 0.0:
                        xi += (aj * h) * kd[j, i]
                        yi += (aj * h) * ks[j, i]
                x[i] = xi
                y[i] = yi
                cs[i] = math.cos(xi)
                sn[i] = math.sin(xi)
            for i in range(n):
                acc = D[i] * y[i]
                ci, si = cs[i], sn[i]
                for j in range(n):
                    if j != i:
                        acc += Gp[i, j] * (ci * cs[j] + si * sn[j]) + Bp[i, j] * (si * cs[j] - ci * sn[j])
                pi = pm_table[k, st, i] if varying else p[i]
                e[i] = pi - iM[i] * acc
            for i in range(n):
                kd[st, i] = wb * y[i]
                ks[st, i] = e[i]
        for i in range(n):
            dd = 0.0
            ds = 0.0
            for st in range(S):
                if b[st] != 0.0:
                    dd += (b[st] * h) * kd[st, i]
                    ds += (b[st] * h) * ks[st, i]
            d[i] += dd
            s[i] += ds
