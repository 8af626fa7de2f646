"""The state estimator behind ``grid/pmu_frames`` (the ``tcsc_state_estimator`` node's logic, ROS-free).

Per control sample k the session produces at most one estimate (a ``tcsc_sim.sample.Sample`` of the
controllers, from ``RotorAngleEstimator.sample``), which the node publishes on the rotor-angle and
rotor-speed layouts:

* ``frames(k, t_s, blocks)``: the PMU blocks of one ``grid/pmu_frames`` message (bus, [V, angle, f,
  ROCOF, STAT], currents), at a reporting instant: the estimator updates, the estimate of k goes out.
* ``tick(k, t_s)``: the control-sample clock (the simulator's ``/clock``). Between reporting instants
  (``rate_fps`` below the control rate) the estimate of k is the last one carried forward with the
  estimated speeds; at a reporting instant the session waits for the frames (a reporting instant
  whose frames never came is counted ``missed_instants``; the next sample goes on without them).
* ``command(k, u)``: the TCSC command of sample k (in force over the next interval) — the estimator's
  network path uses the command in force at the measurement instant (the last one heard before it).
* ``truth(k, rel_angles)``: the simulator's rotor angles when they are on the bus: the estimation
  error of sample k (``error_summary``).

Bad input, never fatal: a frames message for a sample not newer than the last estimate is counted
(``out_of_order``; the very same sample again is a ``duplicate`` and its estimate is repeated, so a
re-emitted sample 0 is answered), frames at a sample that is not a reporting instant ``off_schedule``
(still used), bad frames inside a message in the estimator's ``est_*`` counters (invalid, non-finite,
unknown PMU, missing PMU). A new run (sample 0 after a later one) resets the estimator. An estimate
with a NaN (a machine the PMU set no longer determines) is not published (``no_estimate``): the
controllers then have no measurement for that sample and fall back as they do for a lost one.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from tcsc_control.estimation.rotor_angles import RotorAngleEstimator
from tcsc_sim.measurement.pmu import PmuPlacement, default_placement
from tcsc_sim.measurement.stream import frame_from_fields, reporting_decimation
from tcsc_sim.sample import Sample

_COUNTERS = ('messages', 'estimates', 'published', 'no_estimate', 'duplicates', 'out_of_order',
             'off_schedule', 'missed_instants', 'ticks', 'restarts', 'rejected', 'commands', 'truth_samples')
_MEMORY = 256


def _ignore(*_: Any) -> None:
    return None


class EstimatorSession:
    """Frames, ticks, commands and truth in; estimates out (module doc).

    ``plant``: a ``PlantDescription`` (case, scenario, h_s: the topology in force comes from the
    scenario's switching timeline); ``estimator_options`` go to ``RotorAngleEstimator``.
    ``log(level, text, throttled)`` gets the warnings.
    """

    def __init__(self, plant, placement: PmuPlacement | None = None, *, rate_fps: float | None = None,
                 estimator_options: dict[str, Any] | None = None,
                 log: Callable[[str, str, bool], None] | None = None) -> None:
        self.plant = plant
        self.placement = default_placement(plant.case) if placement is None else placement
        self.estimator = RotorAngleEstimator(plant, self.placement, **(estimator_options or {}))
        self.h_s = float(plant.h_s)
        self.decimation = reporting_decimation(self.h_s, rate_fps)
        self.rate_fps = 1.0 / (self.h_s * self.decimation)
        self._name = {p.bus: p.name for p in self.placement.pmus}
        self.n_tcsc = len(plant.case.tcscs)
        self._log = log or _ignore
        self.counters: dict[str, int] = {}
        self.reset()

    def reset(self) -> None:
        """A new run: estimator state, schedule and errors start over; the counters go on (they
        count since the node started)."""
        self.estimator.reset()
        for k in _COUNTERS:
            self.counters.setdefault(k, 0)
        self.last_k = -1
        self._pending: int | None = None
        self._commands: dict[int, np.ndarray] = {}
        self._out: dict[int, Sample] = {}
        self._truth: dict[int, np.ndarray] = {}
        self.errors_rad: dict[int, np.ndarray] = {}
        self.last: Sample | None = None

    # ------------------------------------------------------------------ inputs
    def _new_run(self, k: int) -> None:
        if k == 0 and self.last_k > 0:
            self.counters['restarts'] += 1
            self.reset()
            self._log('info', 'sample 0 after a later sample: new run, estimator reset', False)

    def is_reporting(self, k: int) -> bool:
        return k % self.decimation == 0

    def u_in_force(self, k: int) -> np.ndarray:
        """The last command heard for a sample before k (zero before any)."""
        ks = [j for j in self._commands if j < k]
        return self._commands[max(ks)].copy() if ks else np.zeros(self.n_tcsc)

    def command(self, k: int, u: Sequence[float]) -> None:
        self.counters['commands'] += 1
        self._commands[int(k)] = np.asarray(u, float).reshape(-1)
        if len(self._commands) > 8:
            del self._commands[min(self._commands)]

    def reject(self, reason: str) -> None:
        """A message the node could not decode (counted, logged throttled)."""
        self.counters['rejected'] += 1
        self._log('warning', f'rejected message ({self.counters["rejected"]} so far): {reason}', True)

    def frames(self, k: int, t_s: float, blocks: Sequence[tuple]) -> list[Sample]:
        """The estimate of sample k from the PMU blocks of its message (module doc)."""
        c = self.counters
        c['messages'] += 1
        k = int(k)
        self._new_run(k)
        if k <= self.last_k:
            if k == self.last_k and k in self._out:
                c['duplicates'] += 1
                return [self._out[k]]
            c['out_of_order'] += 1
            self._log('warning', f'PMU frames of sample {k} after sample {self.last_k}: ignored '
                                 f'({c["out_of_order"]} out of order so far)', True)
            return []
        if not self.is_reporting(k):
            c['off_schedule'] += 1
        self._close_pending(k)
        seq = k // self.decimation
        frames = [frame_from_fields(self._name.get(int(bus), f'bus{int(bus)}'), int(bus), t_s, seq, head, cur)
                  for bus, head, cur in blocks]
        before = dict(self.estimator.counters)
        u = self.u_in_force(k)
        self.estimator.update(frames, t_s, u=u)
        bad = {n: self.estimator.counters[n] - before[n] for n in ('invalid', 'non_finite', 'unknown', 'missing',
                                                                  'out_of_order', 'future')
               if self.estimator.counters[n] > before[n]}
        if bad:
            self._log('warning', f'sample {k}: PMU frames skipped {bad} (totals: ' + ', '.join(
                f'{n} {self.estimator.counters[n]}' for n in bad) + ')', True)
        return self._emit(k, t_s, u)

    def tick(self, k: int, t_s: float) -> list[Sample]:
        """The control-sample clock: the estimate of a sample between reporting instants."""
        c = self.counters
        c['ticks'] += 1
        k = int(k)
        self._new_run(k)
        if k <= self.last_k:
            return []
        if self.is_reporting(k):
            self._close_pending(k)
            self._pending = k
            return []
        self._close_pending(k)
        return self._emit(k, t_s, self.u_in_force(k))

    def _close_pending(self, k: int) -> None:
        if self._pending is not None and self._pending < k:
            self.counters['missed_instants'] += 1
            self._log('warning', f'no PMU frames for reporting instant {self._pending} '
                                 f'({self.counters["missed_instants"]} so far)', True)
        if self._pending is not None and self._pending <= k:
            self._pending = None

    def truth(self, k: int, rel_angles: Sequence[float]) -> None:
        self.counters['truth_samples'] += 1
        k = int(k)
        self._truth[k] = np.asarray(rel_angles, float).reshape(-1)
        self._match(k)
        if len(self._truth) > _MEMORY:
            del self._truth[min(self._truth)]

    # ------------------------------------------------------------------ outputs
    def _emit(self, k: int, t_s: float, u: np.ndarray) -> list[Sample]:
        s = self.estimator.sample(k, t_s, u)
        self.counters['estimates'] += 1
        self.last_k = k
        self.last = s
        ok = bool(np.all(np.isfinite(s.rel_angles_rad)))
        if not ok:
            self.counters['no_estimate'] += 1
            self._log('warning', f'sample {k}: no estimate for every machine ({self.method_text()}); '
                                 f'nothing published ({self.counters["no_estimate"]} so far)', True)
            return []
        self.counters['published'] += 1
        self._out[k] = s
        if len(self._out) > _MEMORY:
            del self._out[min(self._out)]
        self._match(k)
        return [s]

    def _match(self, k: int) -> None:
        s, tr = self._out.get(k), self._truth.get(k)
        if s is not None and tr is not None and tr.size == s.rel_angles_rad.size and k not in self.errors_rad:
            self.errors_rad[k] = s.rel_angles_rad - tr

    def method_text(self) -> str:
        est = self.estimator.last
        return ','.join(est.method) if est is not None else 'none'

    def error_summary(self) -> dict[str, Any]:
        """The estimation error of the rel. angles against the truth heard (deg)."""
        if not self.errors_rad:
            return {'est_error_samples': 0, 'est_error_rms_deg': math.nan, 'est_error_max_deg': math.nan}
        E = np.degrees(np.array([self.errors_rad[k] for k in sorted(self.errors_rad)]))
        return {'est_error_samples': int(E.shape[0]),
                'est_error_rms_deg': float(np.sqrt(np.mean(E ** 2))),
                'est_error_max_deg': float(np.max(np.abs(E))),
                'est_error_last_deg': float(np.max(np.abs(E[-1])))}

    def diagnostics(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.counters)
        out['last_sample'] = self.last_k
        out['rate_fps'] = self.rate_fps
        out.update(self.estimator.diagnostics())
        out.update(self.error_summary())
        return out
