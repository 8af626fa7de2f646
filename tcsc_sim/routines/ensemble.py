"""Round-off ensembles: claims that survive the last bit.

Iteration-capped predictive control and marginal stability amplify round-off: a different numpy
kernel path (AVX-512, AVX2, baseline SSE) or a perturbation far below any physical meaning can move
a closed-loop integral by tens of percent or flip a verdict. A claim about such a run is made over
a small ensemble of perturbations that should not matter physically, and reported as its spread:

* ``ROUND_OFF``: the nominal run; initial rotor angles offset by ±1e-9 rad (alternating sign over
  the machines, so that relative angles move too); every fault lasting 0.1 ms longer / shorter.
* The numpy kernel path is the third axis. It is fixed when numpy is imported
  (``NPY_DISABLE_CPU_FEATURES``), so it is covered by running the same claims in separate processes
  (``.ci/run`` does this; ``kernel_path()`` names the path of the running process).

``verdict`` says whether a boolean claim holds in every member (True), in none (False) or only in
some (``'fragile'``); ``spread`` gives min / median / max of a number; ``separated`` tells whether
one spread lies entirely below another with a relative margin — the only form in which an ordering
is asserted true; ``ordering`` is the three-way verdict of such a claim.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from tcsc_sim.events import Fault, Scenario

FRAGILE = 'fragile'


@dataclass(frozen=True)
class Member:
    """One perturbation of a run: an initial-angle offset and a fault-duration offset."""

    name: str
    angle_offset_rad: float = 0.0
    fault_offset_s: float = 0.0

    def scenario(self, scenario: Scenario) -> Scenario:
        """``scenario`` with every fault ``fault_offset_s`` longer (never below zero)."""
        if self.fault_offset_s == 0.0:
            return scenario
        events = tuple(dataclasses.replace(e, duration_s=max(0.0, e.duration_s + self.fault_offset_s))
                       if isinstance(e, Fault) else e for e in scenario.events)
        return dataclasses.replace(scenario, events=events)

    def offsets(self, n_machines: int) -> np.ndarray:
        """Per-machine initial-angle offsets: +a, -a, +a, ... (rad). Relative to machine 1, the
        even-numbered machines move by 2a and the odd-numbered ones not at all."""
        signs = np.where(np.arange(n_machines) % 2 == 0, 1.0, -1.0)
        return self.angle_offset_rad * signs

    def apply(self, sim: Any) -> Any:
        """Set the plant's initial-angle offsets (read by its ``reset()``); returns ``sim``."""
        if self.angle_offset_rad != 0.0:
            n = np.asarray(sim.angle_offset_rad).size
            sim.angle_offset_rad = self.offsets(n)
        return sim


NOMINAL = Member('nominal')
ROUND_OFF: tuple[Member, ...] = (
    NOMINAL,
    Member('angles+1e-9', angle_offset_rad=1e-9),
    Member('angles-1e-9', angle_offset_rad=-1e-9),
    Member('fault+0.1ms', fault_offset_s=1e-4),
    Member('fault-0.1ms', fault_offset_s=-1e-4),
)


def run_ensemble(run: Callable[[Member], Any], members: Sequence[Member] = ROUND_OFF) -> list[Any]:
    """``[run(m) for m in members]`` (one place to change how an ensemble is executed)."""
    return [run(m) for m in members]


def verdict(values: Iterable[bool]) -> bool | str:
    """True if every member says so, False if none does, ``'fragile'`` otherwise."""
    vals = [bool(v) for v in values]
    if not vals:
        raise ValueError('verdict of an empty ensemble')
    if all(vals):
        return True
    if not any(vals):
        return False
    return FRAGILE


def share(values: Iterable[bool]) -> float:
    """Fraction of members for which a claim holds."""
    vals = [bool(v) for v in values]
    return sum(vals) / len(vals) if vals else float('nan')


def spread(values: Iterable[float | None]) -> dict[str, float | None]:
    """``{'min', 'median', 'max', 'n'}`` of the finite values (None entries are skipped)."""
    arr = np.array([v for v in values if v is not None], dtype=float)
    arr = arr[np.isfinite(arr)]
    if arr.size == 0:
        return {'min': None, 'median': None, 'max': None, 'n': 0}
    return {'min': float(arr.min()), 'median': float(np.median(arr)), 'max': float(arr.max()),
            'n': int(arr.size)}


def relative_spread(values: Iterable[float]) -> float:
    """(max - min) / |median| of the values (0 for a single value)."""
    s = spread(values)
    if s['n'] == 0 or s['median'] == 0:
        return float('nan')
    return (s['max'] - s['min']) / abs(s['median'])


def separated(lower: Iterable[float], upper: Iterable[float], margin: float = 0.0) -> bool:
    """True if every value of ``lower`` is below ``(1 - margin)`` times every value of ``upper``.

    For positive quantities (integrals, energies, CCTs): the two spreads do not overlap, with a
    relative gap of at least ``margin``.
    """
    lo, up = list(lower), list(upper)
    if not lo or not up or any(v is None for v in lo + up):
        return False
    return max(lo) < (1.0 - margin) * min(up)


def ordering(lower: Iterable[float], upper: Iterable[float], margin: float = 0.0) -> bool | str:
    """Is ``lower`` below ``upper`` by ``margin``, over members aligned pairwise?

    True: the spreads are separated (``separated``); False: in no member is ``lower`` below
    ``(1 - margin)`` times ``upper``; ``'fragile'`` otherwise (the members disagree, or they all
    agree but the spreads overlap). A member with a None on either side does not satisfy it.
    """
    lo, up = list(lower), list(upper)
    if len(lo) != len(up) or not lo:
        raise ValueError('ordering needs two aligned lists (one value per member)')
    if separated(lo, up, margin):
        return True
    if not any(a is not None and b is not None and a < (1.0 - margin) * b for a, b in zip(lo, up)):
        return False
    return FRAGILE


def kernel_path() -> dict[str, Any]:
    """The numpy SIMD path of this process: the highest enabled x86 level and what was disabled."""
    import os

    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats
    except ImportError:     # pragma: no cover - older numpy layout
        from numpy.core._multiarray_umath import __cpu_features__ as feats
    levels = [lvl for lvl in ('X86_V2', 'X86_V3', 'X86_V4') if feats.get(lvl)]
    avx512 = sorted(k for k, v in feats.items() if v and k.startswith('AVX512'))
    return {'numpy': np.__version__, 'level': levels[-1] if levels else 'baseline',
            'avx512': avx512, 'disabled': os.environ.get('NPY_DISABLE_CPU_FEATURES', '')}


def transpose(records: Sequence[Any]) -> Any:
    """Per-member nested dicts -> one nested dict whose leaves are lists aligned with the members.

    ``[{a: {b: v0}}, {a: {b: v1}}] -> {a: {b: [v0, v1]}}``: the ``runs`` layout of a raw ensemble
    (what ``merge_runs`` concatenates). Every record must have the keys of the first.
    """
    if isinstance(records[0], dict):
        return {k: transpose([r[k] for r in records]) for k in records[0]}
    return list(records)


def merge_runs(parts: Sequence[dict]) -> dict:
    """Concatenate ensemble results of several processes (one per numpy kernel path).

    Each part is ``{'members': [names], 'kernel_path': {...}, 'runs': nested dicts whose leaves are
    lists aligned with 'members'}``; the result has the member names (and any other ``*_members``
    list) prefixed by their kernel level, every leaf list concatenated in the same order, and the
    other top-level keys of the first part.
    """
    if not parts:
        raise ValueError('nothing to merge')

    def cat(nodes: list) -> Any:
        if isinstance(nodes[0], dict):
            keys = list(nodes[0])
            for n in nodes[1:]:
                if list(n) != keys:
                    raise ValueError(f'ensemble parts differ in their keys: {keys} vs {list(n)}')
            return {k: cat([n[k] for n in nodes]) for k in keys}
        return [v for n in nodes for v in n]

    def prefixed(key: str) -> list[str]:
        return [f"{p.get('kernel_path', {}).get('level', '?')}:{m}" for p in parts for m in p[key]]

    out = {k: v for k, v in parts[0].items() if k not in ('runs', 'kernel_path')}
    for key in parts[0]:
        if key == 'members' or key.endswith('_members'):
            out[key] = prefixed(key)
    out['kernel_paths'] = [p.get('kernel_path') for p in parts]
    out['runs'] = cat([p['runs'] for p in parts])
    return out
