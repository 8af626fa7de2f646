"""Piecewise-constant network configurations over time, shared by the detailed plants and the
standard-model plant.

A timeline is a list of (t_s, configuration) in increasing time, the first at t = 0: the
configuration (faulted buses, tripped lines) holds from its time until the next entry. A control
interval is integrated in pieces split exactly at the configuration changes inside it.
"""
from __future__ import annotations

from typing import Callable, Sequence, TypeVar

C = TypeVar('C')

_EPS = 1e-12


def config_at(timeline: Sequence[tuple[float, C]], t: float) -> C:
    """The configuration in force at time ``t`` (a change at exactly ``t`` counts)."""
    cfg = timeline[0][1]
    for te, c in timeline:
        if te <= t + _EPS:
            cfg = c
        else:
            break
    return cfg


def breakpoints(timeline: Sequence[tuple[float, C]], t0: float, t1: float) -> list[float]:
    """Configuration changes strictly inside (t0, t1)."""
    return [te for te, _ in timeline if t0 + _EPS < te < t1 - _EPS]


def integrate_interval(timeline: Sequence[tuple[float, C]], t0: float, t1: float,
                       integrate: Callable[[C, float, float], None],
                       faulted: Callable[[C], bool] | None = None) -> tuple[C, bool]:
    """Call ``integrate(cfg, ta, tb)`` on each piece of [t0, t1]; returns the last configuration
    and whether any piece had a fault on (always False without ``faulted``)."""
    cuts = [t0] + breakpoints(timeline, t0, t1) + [t1]
    cfg = config_at(timeline, t0)
    fault_seen = False
    for ta, tb in zip(cuts[:-1], cuts[1:]):
        cfg = config_at(timeline, ta)
        fault_seen = fault_seen or (faulted is not None and faulted(cfg))
        integrate(cfg, ta, tb)
    return cfg, fault_seen
