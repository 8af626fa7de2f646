"""What a controller is designed from: the plant's case, scenario, sample time, limits and signals.

A :class:`PlantDescription` carries the attributes the controller factories of
``tcsc_control.registry`` read (``case``, ``scenario``, ``h_s``, ``n_tcsc``, ``u_min``,
``u_max``, ``machine_ids``), so a controller can be built for a plant that runs elsewhere (a ROS
controller node) without holding a simulator of it. A simulator describes itself with
:meth:`PlantDescription.from_simulator`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tcsc_sim.events import Scenario
from tcsc_sim.sample import Sample


@dataclass(frozen=True)
class PlantDescription:
    """Sizes, limits and measured signals of a plant (no state).

    Attributes
    ----------
    case : object
        The loaded case (design data of the controllers).
    scenario : Scenario
        Faults and switchings; the post-fault topology is ``scenario.lines_out_at_end()``.
    h_s : float
        Control sample time (s).
    u_min, u_max : numpy.ndarray
        TCSC susceptance command limits (p.u.), one per TCSC.
    machine_ids : tuple of int
        Machine numbers in case order.
    angle_ids : tuple of int
        Machines whose relative rotor angle is measured: all but the reference machine, or (SMIB,
        whose reference is the infinite bus) the machine itself.
    armature_current_keys : tuple of str
        ``Sample.extra`` keys of the armature currents in machine order (plants with a stator
        model, eq. (2.11)); empty for the classical models.
    """

    case: Any
    scenario: Scenario
    h_s: float
    u_min: np.ndarray
    u_max: np.ndarray
    machine_ids: tuple[int, ...]
    angle_ids: tuple[int, ...]
    armature_current_keys: tuple[str, ...] = ()

    @property
    def n_tcsc(self) -> int:
        return int(self.u_min.size)

    @property
    def tcsc_ids(self) -> tuple[int, ...]:
        """TCSC numbers on the wire (1-based)."""
        return tuple(range(1, self.n_tcsc + 1))

    @classmethod
    def from_simulator(cls, sim: Any, first: Sample | None = None) -> 'PlantDescription':
        """The description of ``sim`` (a tcsc_sim.simulator.Simulator).

        Parameters
        ----------
        sim : Simulator
            The plant.
        first : Sample, optional
            A sample of the plant (sizes and extra keys are read from it); default ``sim.reset()``.
        """
        s = sim.reset() if first is None else first
        machine_ids = tuple(int(m) for m in sim.machine_ids)
        n_angles = int(np.asarray(s.rel_angles_rad).size)
        return cls(sim.case, sim.scenario, float(sim.h_s),
                   np.asarray(sim.u_min, dtype=float).reshape(-1).copy(),
                   np.asarray(sim.u_max, dtype=float).reshape(-1).copy(),
                   machine_ids, machine_ids[len(machine_ids) - n_angles:],
                   tuple(armature_current_keys(machine_ids, s.extra)))

    def probe_sample(self) -> Sample:
        """A finite sample of the plant's shape (zeros, unit speeds): which signals exist."""
        n = len(self.machine_ids)
        return Sample(k=0, t_s=0.0, rel_angles_rad=np.zeros(len(self.angle_ids)), speeds_pu=np.ones(n),
                      tcsc_phasors=np.zeros((self.n_tcsc, 4)), u_pu=np.zeros(self.n_tcsc),
                      electrical_power_pu=np.zeros(n),
                      extra={key: 0.0 for key in self.armature_current_keys})


def armature_current_keys(machine_ids: tuple[int, ...], extra: dict[str, float]) -> list[str]:
    """``Sample.extra`` keys of the armature currents (stator models), in machine order, or []."""
    if len(machine_ids) == 1 and 'It_pu' in extra:
        return ['It_pu']
    keys = [f'It_pu_{m}' for m in machine_ids]
    return keys if all(k in extra for k in keys) else []
