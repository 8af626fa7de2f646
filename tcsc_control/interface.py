"""The one interface every controller implements (used identically by studies and ROS nodes)."""
from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from tcsc_sim.sample import Sample


class ControllerConfigError(ValueError):
    """A controller parameter is out of range or inconsistent (message says what is allowed)."""


class ControllerInputError(ValueError):
    """A measurement given to a controller is malformed (wrong size, non-finite)."""


@runtime_checkable
class Controller(Protocol):
    """reset() before a run; compute(sample) -> command (one susceptance per TCSC, p.u.);
    diagnostics() -> flat dict of numbers/strings/bools about the last step (iterations, active
    constraints, solve time in ms, fallback used, ...)."""

    def reset(self) -> None: ...

    def compute(self, sample: Sample) -> np.ndarray: ...

    def diagnostics(self) -> dict[str, Any]: ...
