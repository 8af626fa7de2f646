"""Assembling a controller's sample k from separately delivered measurement parts.

The plant's measurements of one sample travel as separate messages (rotor angles, rotor speeds,
TCSC bus phasors, armature currents), each tagged with the sample index k. A controller fed back
by some of them computes once every part it needs of sample k is in, in sample order.

Rules (counted, never fatal):

* a part of a sample older than the last one completed is ignored (``out_of_order``), a part of
  that same sample, or one received twice, too (``duplicates``);
* completing sample k discards the incomplete samples before it (they can never complete in
  order: ``out_of_order``); at most ``buffer_limit`` incomplete samples are kept (oldest dropped);
* sample 0 after a later sample is a new run of the plant: everything restarts (``restarts``);
* a part that failed validation upstream is counted ``rejected`` (:meth:`SampleAssembler.reject`);
* a second copy of a part with *different* values (two publishers disagree about sample k) is a
  ``conflicts`` (and a duplicate); ``on_conflict(part, k)`` is called.

Sample fields of parts not fed back are NaN; the armature currents go into ``Sample.extra`` as
``It_pu_<i>`` (and ``It_pu`` for a single machine), the plants' own keys.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from tcsc_sim.plant import PlantDescription
from tcsc_sim.sample import Sample

PARTS = ('angles', 'speeds', 'phasors', 'currents')


class Part(Protocol):
    """A decoded measurement message (msg_defs.LabelledArray)."""

    t_s: float
    sample: int
    item_ids: tuple[int, ...]
    values: np.ndarray

    @property
    def flat(self) -> np.ndarray: ...


class SampleAssembler:
    """Builds the :class:`~tcsc_sim.sample.Sample` of each completed sample index.

    Parameters
    ----------
    parts : sequence of str
        The parts a sample is assembled from (a subset of :data:`PARTS`).
    plant : PlantDescription
        Item numbers (machines, TCSCs) of the parts and the TCSC count.
    on_restart : callable, optional
        Called with the previous sample index when sample 0 starts a new run.
    buffer_limit : int
        Incomplete samples kept at most.
    """

    def __init__(self, parts: Sequence[str], plant: PlantDescription,
                 on_restart: Callable[[int], None] | None = None, buffer_limit: int = 64,
                 on_conflict: Callable[[str, int], None] | None = None) -> None:
        unknown = [p for p in parts if p not in PARTS]
        if unknown or not parts:
            raise ValueError(f'parts must be a non-empty subset of {PARTS}, got {list(parts)}')
        self.parts = tuple(parts)
        self.plant = plant
        self.expected_ids: dict[str, tuple[int, ...]] = {
            'angles': plant.angle_ids, 'speeds': plant.machine_ids, 'phasors': plant.tcsc_ids,
            'currents': plant.machine_ids}
        self.buffer_limit = int(buffer_limit)
        self._on_restart = on_restart
        self._on_conflict = on_conflict
        self._pending: dict[int, dict[str, Part]] = {}
        self._completed: dict[str, Part] = {}
        self.conflicts = 0
        self.last_k = -1
        self.last_u = np.zeros(plant.n_tcsc)
        self.rejected = 0
        self.out_of_order = 0
        self.duplicates = 0
        self.restarts = 0
        # the NaN fields of the parts not fed back, built once (each sample gets a copy)
        nan = math.nan
        self._nan = {'angles': np.full(len(self.expected_ids['angles']), nan),
                     'speeds': np.full(len(plant.machine_ids), nan),
                     'phasors': np.full((plant.n_tcsc, 4), nan)}

    @property
    def buffered(self) -> int:
        """Incomplete samples waiting for parts."""
        return len(self._pending)

    def reject(self) -> None:
        """Count a part that failed validation."""
        self.rejected += 1

    def add(self, part: str, arr: Part) -> Sample | None:
        """Add one part; returns the Sample once all parts of its index are in, else None."""
        if part not in self.parts:
            return None
        k = arr.sample
        if k == 0 and self.last_k > 0:
            self.restarts += 1
            previous, self.last_k = self.last_k, -1
            self._pending.clear()
            self.last_u = np.zeros(self.plant.n_tcsc)
            if self._on_restart is not None:
                self._on_restart(previous)
        if k <= self.last_k:
            if k == self.last_k:
                self.duplicates += 1
                self._compare(part, self._completed.get(part), arr)
            else:
                self.out_of_order += 1
            return None
        got = self._pending.setdefault(k, {})
        if part in got:
            self.duplicates += 1
            self._compare(part, got[part], arr)
            return None
        got[part] = arr
        if len(got) < len(self.parts):
            if len(self._pending) > self.buffer_limit:
                del self._pending[min(self._pending)]
            return None
        for old in [j for j in self._pending if j <= k]:
            if old != k:
                self.out_of_order += 1
            del self._pending[old]
        self.last_k = k
        self._completed = got
        return self._sample(k, got)

    def _compare(self, part: str, first: Part | None, again: Part) -> None:
        if first is None or first.sample != again.sample:
            return
        if first.item_ids != again.item_ids or not np.array_equal(first.values, again.values) \
                or first.t_s != again.t_s:
            self.conflicts += 1
            if self._on_conflict is not None:
                self._on_conflict(part, again.sample)

    def _sample(self, k: int, got: dict[str, Part]) -> Sample:
        nan = self._nan
        sample = Sample(k=k, t_s=next(iter(got.values())).t_s,
                        rel_angles_rad=(got['angles'].flat if 'angles' in got else nan['angles']).copy(),
                        speeds_pu=(got['speeds'].flat if 'speeds' in got else nan['speeds']).copy(),
                        tcsc_phasors=(got['phasors'].values if 'phasors' in got else nan['phasors']).copy(),
                        u_pu=self.last_u.copy())
        if 'currents' in got:
            it = got['currents'].flat
            sample.extra.update({f'It_pu_{m}': float(v) for m, v in zip(got['currents'].item_ids, it)})
            if it.size == 1:
                sample.extra['It_pu'] = float(it[0])
        return sample

    def counters(self) -> dict[str, Any]:
        return {'last_sample': self.last_k, 'rejected': self.rejected, 'out_of_order': self.out_of_order,
                'duplicates': self.duplicates, 'restarts': self.restarts, 'conflicts': self.conflicts}
