"""Fixed-step explicit Runge-Kutta integration of the classical plants (Sec. 2.4, Sec. 2.5).

* ``Tableau``: explicit Butcher tableaus (classical RK4, Butcher's 7-stage RK6).
* ``integrate_fixed``: generic numpy integration of dx/dt = f(t, x) with n equal steps.
* ``classical_advance``: a code-generated, loop-unrolled plain-Python integrator of the classical
  swing equations with a fixed reduced admittance (u held constant over a control interval, fixed
  topology). For 4-machine-sized systems plain floats beat numpy calls by a large factor; the
  generated function is cached per (number of machines, tableau).
* ``CompiledClassicalRK``: the same integration by a compiled kernel (``swing_kernel``), for larger systems.

Swing equations integrated (every machine, the reference included; s = omega - 1):
    d delta_i/dt = omega_b s_i
    d s_i/dt     = (Pm_i - Pe_i - D_i s_i) / M_i,
    Pe_i = sum_j E_i E_j [G_ij cos(delta_i - delta_j) + B_ij sin(delta_i - delta_j)]  (2.56)
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction as Fr
from functools import lru_cache
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class Tableau:
    name: str
    a: tuple[tuple[float, ...], ...]   # strictly lower triangular rows (row s has s entries)
    b: tuple[float, ...]
    c: tuple[float, ...]
    order: int

    @property
    def stages(self) -> int:
        return len(self.b)


def _f(*xs) -> tuple[float, ...]:
    return tuple(float(Fr(x)) for x in xs)


RK4 = Tableau('rk4', ((), _f(Fr(1, 2)), _f(0, Fr(1, 2)), _f(0, 0, 1)),
              _f(Fr(1, 6), Fr(1, 3), Fr(1, 3), Fr(1, 6)), _f(0, Fr(1, 2), Fr(1, 2), 1), 4)

# Butcher (1964) seven-stage sixth-order method (Butcher, Numerical Methods for ODEs, §324).
RK6 = Tableau('rk6',
              ((),
               _f(Fr(1, 3)),
               _f(0, Fr(2, 3)),
               _f(Fr(1, 12), Fr(1, 3), Fr(-1, 12)),
               _f(Fr(-1, 16), Fr(9, 8), Fr(-3, 16), Fr(-3, 8)),
               _f(0, Fr(9, 8), Fr(-3, 8), Fr(-3, 4), Fr(1, 2)),
               _f(Fr(9, 44), Fr(-9, 11), Fr(63, 44), Fr(18, 11), 0, Fr(-16, 11))),
              _f(Fr(11, 120), 0, Fr(27, 40), Fr(27, 40), Fr(-4, 15), Fr(-4, 15), Fr(11, 120)),
              _f(0, Fr(1, 3), Fr(2, 3), Fr(1, 3), Fr(1, 2), Fr(1, 2), 1), 6)

TABLEAUS = {'rk4': RK4, 'rk6': RK6}


def get_tableau(name: str) -> Tableau:
    try:
        return TABLEAUS[name]
    except KeyError:
        raise ValueError(f'unknown integration method {name!r}; allowed: {sorted(TABLEAUS)}') from None


def integrate_fixed(f: Callable[[float, np.ndarray], np.ndarray], t0: float, x0: np.ndarray,
                    t1: float, n: int, tableau: Tableau = RK4) -> np.ndarray:
    """x(t1) from x(t0) with n equal explicit RK steps."""
    x = np.array(x0, dtype=float)
    if n <= 0 or t1 <= t0:
        return x
    h = (t1 - t0) / n
    A, b, c = tableau.a, tableau.b, tableau.c
    for step in range(n):
        t = t0 + step * h
        ks: list[np.ndarray] = []
        for s in range(tableau.stages):
            xs = x
            for j, a in enumerate(A[s]):
                if a:
                    xs = xs + (h * a) * ks[j]
            ks.append(f(t + c[s] * h, xs))
        for s, bs in enumerate(b):
            if bs:
                x = x + (h * bs) * ks[s]
    return x


def _fmt(x: float) -> str:
    return repr(float(x))


@lru_cache(maxsize=32)
def classical_advance(n_gen: int, tableau_name: str = 'rk4') -> Callable:
    """Generated ``advance(d, s, n, h, P)`` -> (d, s) for ``n_gen`` machines.

    d, s: sequences of absolute angles and speed deviations. P: flat tuple
    (pm_0..pm_{n-1}, D_0.., invM_0.., wb, G'_01, B'_01, G'_02, B'_02, ...) with pm_i = Pm_i - E_i^2 G_ii
    and G'_ij = E_i E_j G_ij, B'_ij = E_i E_j B_ij for i < j (symmetric network).
    """
    tab = get_tableau(tableau_name)
    n = n_gen
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    L: list[str] = []
    L.append('def advance(d, s, nsteps, h, P):')
    L.append('    cos = _cos; sin = _sin')
    names = ([f'pm{i}' for i in range(n)] + [f'D{i}' for i in range(n)] + [f'iM{i}' for i in range(n)]
             + ['wb'] + [x for (i, j) in pairs for x in (f'G{i}_{j}', f'B{i}_{j}')])
    L.append(f'    ({", ".join(names)},) = P')
    L.append(f'    ({", ".join(f"d{i}" for i in range(n))},) = d')
    L.append(f'    ({", ".join(f"s{i}" for i in range(n))},) = s')
    coef = {}
    for st in range(tab.stages):
        for j, a in enumerate(tab.a[st]):
            if a:
                coef[(st, j)] = f'a{st}_{j}'
                L.append(f'    a{st}_{j} = {_fmt(a)}*h')
    for st, b in enumerate(tab.b):
        if b:
            L.append(f'    b{st} = {_fmt(b)}*h')
    L.append('    for _ in range(nsteps):')
    ind = '        '
    S = tab.stages
    for st in range(S):
        # stage state
        for i in range(n):
            dexpr, sexpr = f'd{i}', f's{i}'
            for j, a in enumerate(tab.a[st]):
                if a:
                    dexpr += f' + {coef[(st, j)]}*kd{j}_{i}'
                    sexpr += f' + {coef[(st, j)]}*ks{j}_{i}'
            L.append(f'{ind}x{i} = {dexpr}; y{i} = {sexpr}')
        for i in range(n):
            L.append(f'{ind}c{i} = cos(x{i}); n{i} = sin(x{i})')
        for i in range(n):
            L.append(f'{ind}e{i} = pm{i} - D{i}*y{i}')
        for (i, j) in pairs:
            L.append(f'{ind}p = c{i}*c{j} + n{i}*n{j}; q = n{i}*c{j} - c{i}*n{j}')
            L.append(f'{ind}gp = G{i}_{j}*p; bq = B{i}_{j}*q')
            L.append(f'{ind}e{i} -= gp + bq; e{j} -= gp - bq')
        for i in range(n):
            L.append(f'{ind}kd{st}_{i} = wb*y{i}; ks{st}_{i} = e{i}*iM{i}')
    for i in range(n):
        dsum = ' + '.join(f'b{st}*kd{st}_{i}' for st, b in enumerate(tab.b) if b)
        ssum = ' + '.join(f'b{st}*ks{st}_{i}' for st, b in enumerate(tab.b) if b)
        L.append(f'{ind}d{i} += {dsum}; s{i} += {ssum}')
    L.append(f'    return [{", ".join(f"d{i}" for i in range(n))}], '
             f'[{", ".join(f"s{i}" for i in range(n))}]')
    src = '\n'.join(L)
    import math
    ns: dict = {'_cos': math.cos, '_sin': math.sin}
    exec(compile(src, f'<classical_advance n={n} {tableau_name}>', 'exec'), ns)
    return ns['advance']


class CompiledClassicalRK:
    """Explicit RK integration of the swing equations by the compiled kernel
    (``swing_kernel.advance``): the backend of larger systems, where numpy's per-call cost on
    short vectors and the generated Python's O(n²) statements both dominate. Pe is (2.56),
    sum_j E_iE_j [G_ij cos d_ij + B_ij sin d_ij], with cos d_ij, sin d_ij from n sines and
    cosines per stage.
    """

    def __init__(self, tableau: Tableau, omega_b: float, E: np.ndarray, Pm: np.ndarray,
                 D: np.ndarray, M: np.ndarray) -> None:
        from tcsc_sim.plants import swing_kernel     # numba: imported only by the systems that use it
        self._kernel = swing_kernel.advance
        n = len(M)
        self.n = n
        self.tableau = tableau
        S = tableau.stages
        self._a = np.zeros((S, S))
        for st, row in enumerate(tableau.a):
            self._a[st, :len(row)] = row
        self._b = np.asarray(tableau.b, float)
        self._c = np.asarray(tableau.c, float)
        self.omega_b = float(omega_b)
        self.iM = 1.0 / np.asarray(M, float)
        self.D = np.asarray(D, float).copy()
        E = np.asarray(E, float)
        self._EE = np.outer(E, E)
        self._E2iM = E * E * self.iM
        self._PmiM = np.asarray(Pm, float) * self.iM
        self._no_table = np.empty((0, S, n))
        zn, znn = np.zeros(n), np.zeros((n, n))      # compile (or load) now, not at the first step
        self._kernel(zn.copy(), zn.copy(), 0, 0.0, self._a, self._b, self._c, znn, znn, zn,
                     self.iM, self.D, self.omega_b, self._no_table)

    def network(self, Yred: np.ndarray) -> tuple:
        """The per-network data (G', B', p, E_i^2 G_ii / M_i) of a reduced admittance."""
        K = self._EE * Yred
        gd = Yred.diagonal().real * self._E2iM
        return np.ascontiguousarray(K.real), np.ascontiguousarray(K.imag), self._PmiM - gd, gd

    def advance(self, d, s, nsteps: int, h: float, net: tuple,
                pm_of_t: Callable[[float], np.ndarray] | None = None,
                t0: float = 0.0) -> tuple[list[float], list[float]]:
        """(delta, s) after nsteps steps of h from (d, s) on the network ``net`` (``network``);
        ``pm_of_t``: time-varying mechanical power (evaluated at every stage's time)."""
        Gp, Bp, p, gd = net
        table = self._no_table
        if pm_of_t is not None:
            c = self._c
            table = np.array([[pm_of_t(t0 + k * h + c[st] * h) * self.iM - gd
                               for st in range(len(c))] for k in range(nsteps)])
        dv = np.array(d, float)
        sv = np.array(s, float)
        self._kernel(dv, sv, nsteps, h, self._a, self._b, self._c, Gp, Bp, p, self.iM, self.D,
                     self.omega_b, table)
        return dv.tolist(), sv.tolist()
