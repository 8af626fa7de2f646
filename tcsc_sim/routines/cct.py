"""Critical clearing time: the largest fault duration after which a run stays stable.

One bisection (``bisect_clearing_time``) on a stability test of the clearing time, used by every
plant: ``critical_clearing_time`` runs any case through ``tcsc_sim.simulator`` (stable = the run
stays in the case's region Omega_x, with or without a controller), and
``detailed_smib.critical_clearing_time`` applies it to the Chapter 5 contingency (Sec. 5.9).
Stability is assumed monotone in the clearing time over the bracket.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from tcsc_sim.events import Fault, Scenario

__all__ = ['CctResult', 'bisect_clearing_time', 'critical_clearing_time', 'is_stable_after_fault']


@dataclass
class CctResult:
    """Outcome of a bisection on the clearing time.

    Attributes
    ----------
    cct_s : float or None
        Largest stable clearing time found (None: unstable already at the lower end).
    tolerance_s : float
        Width of the final bracket.
    stable_at_s, unstable_at_s : float or None
        The final bracket (None where the bracket end was not reached).
    evaluations : int
        Stability tests run.
    bracket_hit : str
        'upper' if still stable at t_max, 'lower' if unstable at t_min, else ''.
    f_hz : float
        System frequency of the case (for ``cct_cycles``).
    """

    cct_s: float | None
    tolerance_s: float
    stable_at_s: float | None
    unstable_at_s: float | None
    evaluations: int
    bracket_hit: str = ''
    f_hz: float = 60.0

    @property
    def cct_cycles(self) -> float | None:
        return None if self.cct_s is None else self.cct_s * self.f_hz


def bisect_clearing_time(stable: Callable[[float], bool], t_min_s: float, t_max_s: float,
                         tolerance_s: float, *, check_lower: bool = True) -> CctResult:
    """Bisection on ``stable(clearing_s)`` over [t_min_s, t_max_s] to a bracket of ``tolerance_s``.

    Parameters
    ----------
    stable : callable
        True if the run with that clearing time is stable.
    t_min_s, t_max_s : float
        The bracket; ``t_max_s`` is tested first unless ``check_lower`` (then ``t_min_s`` first).
    tolerance_s : float
        Final bracket width (> 0).
    check_lower : bool
        Test the lower end too (a plant unstable without any fault gives ``cct_s = None``).
    """
    if not tolerance_s > 0:
        raise ValueError(f'tolerance_s must be > 0, got {tolerance_s}')
    n = 0
    lo, hi = t_min_s, t_max_s
    if check_lower:
        n += 1
        if not stable(lo):
            return CctResult(None, tolerance_s, None, lo, n, 'lower')
    n += 1
    if stable(hi):
        return CctResult(hi, tolerance_s, hi, None, n, 'upper')
    while hi - lo > tolerance_s:
        mid = 0.5 * (lo + hi)
        n += 1
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return CctResult(lo, tolerance_s, lo, hi, n)


def is_stable_after_fault(case, fault_bus: int, clearing_s: float, *, controller_factory=None,
                          trip_line=None, duration_s: float = 5.0, h_s: float | None = None,
                          member=None, **sim_options) -> bool:
    """True if the run with a fault at t = 0 cleared after ``clearing_s`` stays inside Omega_x.

    ``member``: a ``tcsc_sim.routines.ensemble.Member`` whose initial-angle offsets the plant starts from.
    """
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    scen = Scenario(events=(Fault(bus=fault_bus, t_s=0.0, duration_s=clearing_s,
                                  trip_line=trip_line),), duration_s=duration_s,
                    name=f'cct bus {fault_bus} {clearing_s:.4f}s')
    sim = make_simulator(case, scen, h_s=h_s, **sim_options)
    if member is not None:
        member.apply(sim)
    ctrl = controller_factory(sim) if controller_factory is not None else None
    return run_closed_loop(sim, ctrl, stop_on_loss=True).stable


def critical_clearing_time(case, fault_bus: int, *, controller_factory: Callable | None = None,
                           trip_line=None, t_min_s: float = 0.0, t_max_s: float = 1.0,
                           tolerance_s: float = 1e-3, duration_s: float = 5.0,
                           h_s: float | None = None, **sim_options) -> CctResult:
    """CCT of a bolted fault at ``fault_bus`` (applied at t = 0) by bisection to ``tolerance_s``.

    A run is stable if it stays in the case's Omega_x for ``duration_s``.
    ``controller_factory(sim)`` builds the controller for each run (None: no control). Clearing
    times need not be multiples of h: the simulator splits the control interval at the clearing
    instant.
    """
    if not tolerance_s > 0:
        raise ValueError(f'tolerance_s must be > 0, got {tolerance_s}')
    if isinstance(case, str):
        from tcsc_sim.case import load_case
        case = load_case(case)

    def stable(t: float) -> bool:
        return is_stable_after_fault(case, fault_bus, t, controller_factory=controller_factory,
                                     trip_line=trip_line, duration_s=duration_s, h_s=h_s,
                                     **sim_options)

    result = bisect_clearing_time(stable, t_min_s, t_max_s, tolerance_s)
    result.f_hz = float(getattr(case, 'f_hz', 60.0))
    return result
