"""Measurement handling shared by the Chapter 4 controllers: validation and the δ_{k-1} store.

The state X_k = [Y_k; Y_{k-1}] of (4.10)-(4.11) needs only the current relative rotor angles: the
previous ones are kept here (on the first sample after reset, δ_{k-1} := δ_k, i.e. at rest).
"""
from __future__ import annotations

import numpy as np

from tcsc_control.interface import ControllerInputError


class MeasurementBuffer:
    """Validates ``sample.rel_angles_rad`` and returns (δ_k, δ_{k-1})."""

    def __init__(self, n: int) -> None:
        self.n = int(n)
        self._prev: np.ndarray | None = None
        self.rejected = 0

    def reset(self) -> None:
        self._prev = None

    def push(self, sample) -> tuple[np.ndarray, np.ndarray]:
        try:
            d = np.asarray(sample.rel_angles_rad, dtype=float).reshape(-1)
        except (AttributeError, TypeError, ValueError) as exc:
            self.rejected += 1
            raise ControllerInputError(f'sample has no usable rel_angles_rad: {exc}') from exc
        if d.size != self.n:
            self.rejected += 1
            raise ControllerInputError(f'rel_angles_rad has {d.size} entries, expected {self.n} '
                                       '(one per non-reference machine)')
        if not np.all(np.isfinite(d)):
            self.rejected += 1
            raise ControllerInputError(f'rel_angles_rad must be finite, got {d.tolist()}')
        prev = d if self._prev is None else self._prev
        self._prev = d.copy()
        return d, prev
