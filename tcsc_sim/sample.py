"""The per-sample measurement record shared by simulators, controllers and ROS nodes."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Sample:
    """Plant outputs at control sample k (time t_s), after the command of sample k-1 was held.

    Angles in rad, speeds in p.u. Machine order is the case order; ``rel_angles_rad`` has one entry
    per non-reference machine (rotor angle minus the reference machine's), ``speeds_pu`` one per
    machine. ``tcsc_phasors`` has shape (n_tcsc, 4): V_from (p.u.), theta_from (rad), V_to, theta_to,
    angles relative to the reference machine. ``u_pu`` is the command held over the interval that
    ended at this sample. ``extra`` carries model-specific signals (e.g. armature current).
    """

    k: int
    t_s: float
    rel_angles_rad: np.ndarray
    speeds_pu: np.ndarray
    tcsc_phasors: np.ndarray
    u_pu: np.ndarray
    electrical_power_pu: np.ndarray | None = None
    lost_synchronism: bool = False
    fault_on: bool = False
    extra: dict[str, float] = field(default_factory=dict)
