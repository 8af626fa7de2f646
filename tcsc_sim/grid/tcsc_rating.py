"""TCSC ratings: compensation of the line's series reactance <-> bounds of the incremental susceptance u.

In the multimachine cases the TCSC acts through (2.62): the series admittance of its line becomes
y(u) = y0 + j u, where y0 = 1/(r + j X0) is the line as operated at nominal compensation
(X0 = x_pu - nominal_compensation_pu). Its net series reactance is

    X_net(u) = Im(1/(y0 + j u)) = -(B0 + u) / (G0^2 + (B0 + u)^2),      y0 = G0 + j B0, B0 < 0,

so u < 0 adds capacitive compensation (|B| grows, X_net falls) and u > 0 inductive (vernier) action.
At u = -B0 the net susceptance vanishes — the net reactance passes through zero on a lossy line,
through infinity on a lossless one — and beyond it the line is capacitive: resonance, which a TCSC
never reaches. The compensation degree of u is k(u) = 1 - X_net(u)/X0
(k > 0 capacitive, k < 0 inductive).

A planner states a rating as a compensation range ``[-inductive_max, capacitive_max]`` of X0; the
susceptance a series reactance X0(1 - k) gives is ``Im(1/(r + j X0 (1 - k))) - B0``. (The additive
model of (2.62) changes only the susceptance: the small change of the line's conductance that the
same reactance change would bring is neglected; on the very lossy lines of the four-machine case
this is the model's, not the rating's, approximation.)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: compensation degrees at or beyond which the line's net reactance is not inductive
K_RESONANCE = 1.0


class RatingError(ValueError):
    """A TCSC rating that is not physical (message names the TCSC, the bound and what is allowed)."""


def line_admittance(r_pu: float, x0_pu: float) -> complex:
    return 1.0 / complex(r_pu, x0_pu)


def net_reactance(r_pu: float, x0_pu: float, u: float) -> float:
    """X_net(u) of the line with the incremental susceptance u added (p.u.); inf for y = 0."""
    y = line_admittance(r_pu, x0_pu) + 1j * u
    if y == 0:
        return math.inf
    return (1.0 / y).imag


def compensation_degree(r_pu: float, x0_pu: float, u: float) -> float:
    """k(u) = 1 - X_net(u) / X0 (> 0 capacitive)."""
    return 1.0 - net_reactance(r_pu, x0_pu, u) / x0_pu


def susceptance_of_compensation(r_pu: float, x0_pu: float, k: float) -> float:
    """The u that gives the line's susceptance when its series reactance is X0 (1 - k)."""
    if not k < K_RESONANCE:
        raise RatingError(f'compensation degree {k} must be < 1 (net series reactance > 0)')
    return (1.0 / complex(r_pu, x0_pu * (1.0 - k))).imag - line_admittance(r_pu, x0_pu).imag


@dataclass(frozen=True)
class Rating:
    """A TCSC's u range with what it means for its line."""

    u_min: float
    u_max: float
    r_pu: float
    x0_pu: float
    source: str                      # 'compensation' or 'susceptance'
    allow_overcompensation: str = ''  # the case's reason, if it allows it

    @property
    def resonance_u(self) -> float:
        """u at which the net series reactance reaches zero (= -B0 > 0)."""
        return -line_admittance(self.r_pu, self.x0_pu).imag

    @property
    def overcompensating(self) -> bool:
        return not self.u_max < self.resonance_u

    def summary(self) -> dict[str, float | str | bool]:
        xs = [net_reactance(self.r_pu, self.x0_pu, u) for u in (self.u_min, self.u_max)]
        ks = [1.0 - x / self.x0_pu for x in xs]
        return {'r_pu': self.r_pu, 'x_pu': self.x0_pu, 'u_min': self.u_min, 'u_max': self.u_max,
                'x_net_at_u_min_pu': xs[0], 'x_net_at_u_max_pu': xs[1],
                'compensation_at_u_min': ks[0], 'compensation_at_u_max': ks[1],
                'resonance_u': self.resonance_u, 'overcompensating': self.overcompensating,
                'allow_overcompensation': self.allow_overcompensation, 'rated_by': self.source}


def from_compensation(r_pu: float, x0_pu: float, capacitive_max: float, inductive_max: float,
                      *, where: str = 'tcsc') -> tuple[float, float]:
    """(u_min, u_max) of a rating "capacitive up to ``capacitive_max`` of X0, inductive down to
    ``-inductive_max``". On a lossy line the susceptance peaks at X0 (1 - k) = r, so the bounds are
    the extremes over the whole range, not only its ends."""
    if not (math.isfinite(capacitive_max) and 0.0 <= capacitive_max < K_RESONANCE):
        raise RatingError(f'{where}.compensation.capacitive_max must be in [0, 1) (a fraction of the '
                          f'line reactance; 1 would be series resonance), got {capacitive_max!r}')
    if not (math.isfinite(inductive_max) and inductive_max >= 0.0):
        raise RatingError(f'{where}.compensation.inductive_max must be a finite fraction >= 0, '
                          f'got {inductive_max!r}')
    ks = [-inductive_max, capacitive_max]
    k_peak = 1.0 - r_pu / x0_pu       # |B| is largest where X0 (1 - k) = r
    if ks[0] < k_peak < ks[1]:
        ks.append(k_peak)
    us = [susceptance_of_compensation(r_pu, x0_pu, k) for k in ks]
    resonance = -line_admittance(r_pu, x0_pu).imag
    if not max(us) < resonance:     # an inductive range so wide that u rounds onto resonance
        raise RatingError(f'{where}.compensation.inductive_max = {inductive_max!r} makes the '
                          f'line reactance {1 + inductive_max:g} times its own: u reaches the '
                          f'resonance value {resonance:.6g}; give a finite, physical inductive range')
    return min(us), max(us)


def check(rating: Rating, *, where: str) -> None:
    """Refuse bounds under which the line's net series reactance reaches zero or turns negative."""
    if rating.overcompensating and not rating.allow_overcompensation:
        raise RatingError(
            f'{where}: u_max = {rating.u_max:g} over-compensates the line (r = {rating.r_pu:g}, '
            f'x = {rating.x0_pu:g} p.u.): its net series reactance reaches zero at u = '
            f'{rating.resonance_u:.6g} and is capacitive beyond it; allowed: u_max < '
            f'{rating.resonance_u:.6g} (or a compensation rating with capacitive_max < 1), or '
            'allow_overcompensation: true with an overcompensation_reason in the case')
