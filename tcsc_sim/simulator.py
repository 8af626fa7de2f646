"""The Simulator step API shared by offline studies and the ROS simulator node.

Every plant (classical multimachine, classical SMIB, detailed models) implements ``Simulator``:
``reset()`` returns sample 0 at t = 0 (events at t = 0 take effect right after it), ``step(u)``
clamps u to [u_min, u_max] (counting clamps), holds it over [t_k, t_k + h] (zero-order hold; events
inside the interval handled exactly with sub-steps) and returns sample k+1.
``run_closed_loop`` is the one loop: u_k = controller.compute(sample_k), sample_{k+1} = sim.step(u_k).
Every offline study runs it (Chapters 3-5, the scenario runner, the CLI ``simulate``); an open-loop
command sequence goes through it as ``OpenLoop``. The impaired wide-area loop
(``tcsc_control.channel.loop``) puts links between the two calls of the same loop.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from tcsc_sim.events import Scenario
from tcsc_sim.sample import Sample


@runtime_checkable
class Simulator(Protocol):
    case: Any
    scenario: Scenario
    h_s: float
    n_tcsc: int
    u_min: np.ndarray
    u_max: np.ndarray
    machine_ids: tuple[int, ...]
    k: int
    t_s: float
    clamped_commands: int

    def reset(self) -> Sample: ...

    def step(self, u) -> Sample: ...


def make_simulator(case: str | object, scenario: Scenario | None = None, h_s: float | None = None,
                   **options) -> Simulator:
    """A simulator for ``case`` (a built-in name, a YAML path or a loaded case object).

    ``h_s`` None: the case's own control sample (1 cycle for the multimachine and detailed
    cases, 0.01 s for the Chapter 3 SMIB).
    """
    from tcsc_sim.case import load_case

    case_obj = load_case(case) if isinstance(case, str) else case
    if h_s is not None:
        options['h_s'] = h_s
    return case_obj.make_simulator(scenario if scenario is not None else Scenario(), **options)


@dataclass
class Trajectory:
    """Sampled closed-loop run: row k is sample k (t = k h).

    Attributes
    ----------
    t_s : ndarray, shape (K,)
        Sample times.
    rel_angles_rad, speeds_pu, tcsc_phasors, electrical_power_pu : ndarray
        The Sample fields per row (``tcsc_phasors`` shape (K, n_tcsc, 4)).
    u_pu : ndarray, shape (K, n_tcsc)
        Row k: the (clamped) command held over [t_k, t_{k+1}]; the last row repeats the one before.
    stable : bool
        False once the plant reported loss of synchronism.
    lost_synchronism_at_s : float or None
        Time of the first sample that reported it.
    extra : dict of str to ndarray
        Every ``Sample.extra`` key, one value per row (NaN where a sample lacks it).
    diagnostics : list of dict
        ``controller.diagnostics()`` after each compute (empty without a controller or method).
    wall_time_s : float
        Wall time of the loop.
    clamped_commands : int
        Commands the simulator had to clamp.
    u_min, u_max : ndarray or None
        The command range of the run (the simulator's).
    """

    t_s: np.ndarray
    rel_angles_rad: np.ndarray
    speeds_pu: np.ndarray
    u_pu: np.ndarray
    tcsc_phasors: np.ndarray
    electrical_power_pu: np.ndarray
    stable: bool
    lost_synchronism_at_s: float | None
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    diagnostics: list[dict] = field(default_factory=list)
    wall_time_s: float = 0.0
    clamped_commands: int = 0
    u_min: np.ndarray | None = None
    u_max: np.ndarray | None = None

    @property
    def samples(self) -> int:
        return int(self.t_s.shape[0])


def _stack(rows: list, width_shape: tuple) -> np.ndarray:
    if not rows:
        return np.zeros((0,) + width_shape)
    return np.asarray(rows, dtype=float).reshape((len(rows),) + width_shape)


class OpenLoop:
    """An open-loop command sequence as a controller: u_k = ``fn(k, sample_k)`` on every TCSC.

    Parameters
    ----------
    fn : callable
        ``fn(k, sample) -> float``, the command of sample k (k counts from 0 after ``reset``).
    n_tcsc : int
        Number of TCSCs of the plant (the command is repeated on each).
    """

    def __init__(self, fn, n_tcsc: int = 1) -> None:
        self.fn = fn
        self.n_tcsc = int(n_tcsc)
        self.k = 0

    def reset(self) -> None:
        self.k = 0

    def compute(self, sample: Sample) -> np.ndarray:
        u = np.full(self.n_tcsc, float(self.fn(self.k, sample)))
        self.k += 1
        return u


def run_closed_loop(sim: Simulator, controller=None, duration_s: float | None = None,
                    stop_on_loss: bool = False) -> Trajectory:
    """Run the loop for ``duration_s`` and return the trajectory.

    Parameters
    ----------
    sim : Simulator
        The plant; ``reset()`` is called first.
    controller : object, optional
        ``compute(sample) -> u`` (n_tcsc values); ``reset()`` and ``diagnostics()`` are called
        when it has them. None: zeros (nominal compensation). An open-loop sequence: ``OpenLoop``.
    duration_s : float, optional
        Simulated time (default: the scenario's).
    stop_on_loss : bool
        Stop at the first sample that reports loss of synchronism (it is the last row).

    Returns
    -------
    Trajectory
        Row k is sample k; ``u_pu[k]`` is the command held over [t_k, t_{k+1}] (the last row
        repeats the previous command); ``stable`` is False once the plant reports loss of
        synchronism.
    """
    if duration_s is None:
        duration_s = sim.scenario.duration_s
    n_steps = int(round(duration_s / sim.h_s))
    if controller is not None and hasattr(controller, 'reset'):
        controller.reset()
    t0 = time.perf_counter()
    sample = sim.reset()
    samples = [sample]
    commands: list[np.ndarray] = []
    diags: list[dict] = []
    zero = np.zeros(sim.n_tcsc)
    lost_at = sample.t_s if sample.lost_synchronism else None
    for _ in range(n_steps):
        if lost_at is not None and stop_on_loss:
            break
        if controller is None:
            u = zero
        else:
            u = np.asarray(controller.compute(sample), dtype=float).reshape(sim.n_tcsc)
            if hasattr(controller, 'diagnostics'):
                diags.append(dict(controller.diagnostics()))
        commands.append(np.clip(u, sim.u_min, sim.u_max))
        sample = sim.step(u)
        samples.append(sample)
        if lost_at is None and sample.lost_synchronism:
            lost_at = sample.t_s
    wall = time.perf_counter() - t0
    commands.append(commands[-1] if commands else zero)
    n_gen = int(np.asarray(samples[0].speeds_pu).size)
    n_rel = int(np.asarray(samples[0].rel_angles_rad).size)   # nG - 1, or nG for an infinite bus
    extra_keys = sorted(set().union(*(s.extra.keys() for s in samples)))
    extra = {k: np.array([s.extra.get(k, np.nan) for s in samples], dtype=float) for k in extra_keys}
    return Trajectory(
        t_s=np.array([s.t_s for s in samples]),
        rel_angles_rad=_stack([s.rel_angles_rad for s in samples], (n_rel,)),
        speeds_pu=_stack([s.speeds_pu for s in samples], (n_gen,)),
        u_pu=_stack(commands, (sim.n_tcsc,)),
        tcsc_phasors=_stack([s.tcsc_phasors for s in samples], (sim.n_tcsc, 4)),
        electrical_power_pu=_stack([s.electrical_power_pu if s.electrical_power_pu is not None
                                    else np.full(n_gen, np.nan) for s in samples], (n_gen,)),
        stable=lost_at is None, lost_synchronism_at_s=lost_at, extra=extra, diagnostics=diags,
        wall_time_s=wall, clamped_commands=sim.clamped_commands,
        u_min=np.array(sim.u_min, dtype=float), u_max=np.array(sim.u_max, dtype=float))
