"""MIN-MAX controller (Sec 5.5.5, (5.41)-(5.45)).

Each machine i has a local one-step criterion (5.42) J_i(u) = 1/2 v_i (y_{k,i} - yref_i)^2 +
rho1/2 u^2; its closed-form minimizer (clipped to the TCSC range) is candidate u^i. Every candidate
is scored by (5.43) C_i = sum_j J_j(u^i) and the one with the smallest score is applied (5.44)-(5.45).
[A] The name suggests scoring by max_j J_j(u^i) instead of the printed sum; ``aggregate='max'``
selects that reading, ``'sum'`` (default) follows the printed (5.43).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from tcsc_control.interface import ControllerConfigError
from tcsc_control.stc.bilinear_model import OneStepTerms
from tcsc_control.stc.one_step import solve_one_step


@dataclass
class MinMaxResult:
    u: float
    chosen: int                 # index of the machine whose local control was applied
    candidates: list[float]
    scores: list[float]


def local_cost(u: float, t: OneStepTerms, yref: float, v: float, rho1: float) -> float:
    """(5.42)."""
    e = t.E + t.b0 * u - yref
    return 0.5 * v * e * e + 0.5 * rho1 * u * u


def solve_minmax(terms: Sequence[OneStepTerms], yref: Sequence[float], rho1: float,
                 v: Sequence[float] | None = None, aggregate: str = 'sum',
                 u_min: float = float('-inf'), u_max: float = float('inf')) -> MinMaxResult:
    if aggregate not in ('sum', 'max'):
        raise ControllerConfigError(f"aggregate must be 'sum' (5.43) or 'max', got {aggregate!r}")
    M = len(terms)
    v = [1.0] * M if v is None else list(v)
    cands = [solve_one_step([terms[i]], [yref[i]], rho1, v=[v[i]], u_min=u_min, u_max=u_max).u
             for i in range(M)]
    agg = sum if aggregate == 'sum' else max
    scores = [agg(local_cost(u, terms[j], yref[j], v[j], rho1) for j in range(M)) for u in cands]
    best = min(range(M), key=lambda i: scores[i])
    return MinMaxResult(u=cands[best], chosen=best, candidates=cands, scores=scores)
