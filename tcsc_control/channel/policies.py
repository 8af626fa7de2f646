"""Explicit handling of late and missing measurement frames, as a Controller wrapper.

The Chapter 4 controllers keep δ_{k-1} from the previous call (``MeasurementBuffer``), i.e. they
assume consecutive frames. Over a lossy link the previous frame may be δ_{k-3}: the difference
δ_k - δ_{k-1} (the speed information of X = [Y_k; Y_{k-1}], (4.10)) is then three times too big.
``GapPolicy`` looks at the sample index each frame carries and, before the frame is used:

* ``naive``: passes it on (what a controller that ignores the header does) — gaps only counted;
* ``fill``: feeds the wrapped controller the missing indices first, as frames interpolated
  linearly between the last frame and this one (their commands are discarded), so that its
  δ_{k-1} is the angle one sample before — counted as ``filled``;
* ``reset``: resets the wrapped controller on a gap (it restarts with δ_{k-1} := δ_k, at rest).

A frame older than (or equal to) the last one used is refused (ControllerInputError, counted as
``stale``). The age of a frame (plant sample − frame sample) cannot be known from the frame alone:
``observe_plant_sample(k)`` tells the wrapper the plant's current index (the relay node or the
offline loop knows it) and late frames are counted with their age.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from tcsc_control.interface import ControllerConfigError, ControllerInputError
from tcsc_sim.sample import Sample

GAP_POLICIES = ('naive', 'fill', 'reset')
MAX_FILL = 60   # never synthesize more than one second of frames at 60 Hz


def _lerp(a: np.ndarray, b: np.ndarray, f: float) -> np.ndarray:
    return np.asarray(a, float) + f * (np.asarray(b, float) - np.asarray(a, float))


class GapPolicy:
    """Wraps a Controller; see the module docstring."""

    def __init__(self, inner, policy: str = 'fill') -> None:
        if policy not in GAP_POLICIES:
            raise ControllerConfigError(f'gap policy must be one of {GAP_POLICIES}, got {policy!r}')
        self.inner = inner
        self.policy = policy
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self._last: Sample | None = None
        self._plant_k: int | None = None
        self.gaps = 0
        self.missing = 0
        self.filled = 0
        self.stale = 0
        self.late = 0
        self.max_age = 0
        self.resets = 0

    def observe_plant_sample(self, k: int) -> None:
        self._plant_k = int(k)

    def compute(self, sample: Sample) -> np.ndarray:
        k = int(sample.k)
        if self._plant_k is not None and k < self._plant_k:
            self.late += 1
            self.max_age = max(self.max_age, self._plant_k - k)
        last = self._last
        if last is not None and k <= last.k:
            self.stale += 1
            raise ControllerInputError(f'frame {k} is not newer than the last frame used ({last.k})')
        if last is not None and k > last.k + 1:
            gap = k - last.k - 1
            self.gaps += 1
            self.missing += gap
            if self.policy == 'fill' and gap <= MAX_FILL:
                for j in range(last.k + 1, k):
                    f = (j - last.k) / (k - last.k)
                    self.inner.compute(replace(
                        sample, k=j, t_s=float(_lerp(last.t_s, sample.t_s, f)),
                        rel_angles_rad=_lerp(last.rel_angles_rad, sample.rel_angles_rad, f),
                        speeds_pu=_lerp(last.speeds_pu, sample.speeds_pu, f),
                        tcsc_phasors=_lerp(last.tcsc_phasors, sample.tcsc_phasors, f)))
                    self.filled += 1
            elif self.policy == 'reset' or self.policy == 'fill':
                self.inner.reset()
                self.resets += 1
        self._last = sample
        return self.inner.compute(sample)

    def diagnostics(self) -> dict[str, Any]:
        out = {f'inner_{k}': v for k, v in dict(self.inner.diagnostics()).items()}
        out.update({'gap_policy': self.policy, 'gaps': self.gaps, 'missing_frames': self.missing,
                    'filled_frames': self.filled, 'stale_frames': self.stale, 'late_frames': self.late,
                    'max_frame_age_samples': self.max_age, 'gap_resets': self.resets})
        return out
