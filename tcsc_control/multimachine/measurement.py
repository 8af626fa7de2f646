"""Measurement handling shared by the predictive controllers: validation and the δ_{k-1} store.

The state X_k = [Y_k; Y_{k-1}] of (4.10)-(4.11) (and the SMIB GPC's (3.25)) needs only the current
rotor angles: the previous ones are kept here. The difference δ_k - δ_{k-1} is the controllers'
speed information, so δ_{k-1} must be the angle *one sample* before δ_k. The sample index
``sample.k`` decides:

* first sample after reset: δ_{k-1} := δ_k (at rest);
* k = previous k + 1: δ_{k-1} = the stored angle;
* k > previous k + 1 (frames lost): **re-seed** δ_{k-1} := δ_k — the speed estimate is set to zero
  for this sample instead of being inflated by the gap (with the Chapter 4 LQR gains of ~50-70 p.u.
  per rad on δ_k - δ_{k-1}, a 2-sample gap would shift the LQR part by 3-4 p.u., 7× the TCSC
  range). Counted in ``gaps`` and in the controllers' diagnostics as ``measurement_gaps``. The
  alternative — predicting the missing samples forward — needs the commands applied meanwhile,
  which a controller behind a lossy link does not know; ``tcsc_control.channel.GapPolicy('fill')``
  interpolates them in front of the controller instead;
* k ≤ previous k (duplicate or older frame): ``ControllerInputError``, counted in ``rejected``;
  the stored state is unchanged, so the caller (the ROS node) can count the refusal and hold its
  last command.
"""
from __future__ import annotations

import numbers

import numpy as np

from tcsc_control.interface import ControllerInputError


class SampleSequence:
    """Checks the sample index: ``check(sample)`` returns (k, gap) or raises ControllerInputError
    for a missing/non-integer, duplicate or older index; ``accept(k, gap)`` records it."""

    def __init__(self) -> None:
        self.gaps = 0
        self.rejected = 0
        self.last_k: int | None = None

    def reset(self) -> None:
        self.last_k = None

    def check(self, sample) -> tuple[int, bool]:
        k = getattr(sample, 'k', None)
        if isinstance(k, bool) or not isinstance(k, numbers.Integral):
            self.rejected += 1
            raise ControllerInputError(f'sample index k must be an integer, got {k!r}')
        k = int(k)
        if self.last_k is not None and k <= self.last_k:
            self.rejected += 1
            what = 'duplicate' if k == self.last_k else 'older'
            raise ControllerInputError(f'{what} sample: k = {k} after k = {self.last_k} '
                                       '(samples must arrive with increasing k)')
        return k, self.last_k is not None and k > self.last_k + 1

    def accept(self, k: int, gap: bool) -> None:
        self.last_k = k
        if gap:
            self.gaps += 1


class MeasurementBuffer:
    """Validates ``sample.rel_angles_rad`` and ``sample.k``; returns (δ_k, δ_{k-1}) (module doc)."""

    def __init__(self, n: int) -> None:
        self.n = int(n)
        self._prev: np.ndarray | None = None
        self.sequence = SampleSequence()
        self.last_gap = False

    @property
    def rejected(self) -> int:
        return self.sequence.rejected

    @property
    def gaps(self) -> int:
        return self.sequence.gaps

    def reset(self) -> None:
        self._prev = None
        self.sequence.reset()
        self.last_gap = False

    def push(self, sample) -> tuple[np.ndarray, np.ndarray]:
        try:
            d = np.asarray(sample.rel_angles_rad, dtype=float).reshape(-1)
        except (AttributeError, TypeError, ValueError) as exc:
            self.sequence.rejected += 1
            raise ControllerInputError(f'sample has no usable rel_angles_rad: {exc}') from exc
        if d.size != self.n:
            self.sequence.rejected += 1
            raise ControllerInputError(f'rel_angles_rad has {d.size} entries, expected {self.n} '
                                       '(one per non-reference machine)')
        if not np.all(np.isfinite(d)):
            self.sequence.rejected += 1
            raise ControllerInputError(f'rel_angles_rad must be finite, got {d.tolist()}')
        k, gap = self.sequence.check(sample)
        self.sequence.accept(k, gap)
        self.last_gap = gap
        prev = d if (self._prev is None or gap) else self._prev
        self._prev = d.copy()
        return d, prev
