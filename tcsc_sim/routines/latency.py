"""Latency statistics of wall-time samples (controller steps, loop periods, deliveries) and a
bounded-window step timer.

One definition everywhere: the median and the 99th percentile are numpy's linear-interpolation
percentiles; an empty set gives zeros and ``count`` 0.
"""
from __future__ import annotations

from collections import deque
from typing import Iterable

import numpy as np


def latency_summary(values_ms: Iterable[float]) -> dict[str, float]:
    """``{'median', 'p99', 'max', 'count'}`` of ``values_ms`` (non-finite values skipped)."""
    v = np.asarray(list(values_ms), dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {'median': 0.0, 'p99': 0.0, 'max': 0.0, 'count': 0}
    return {'median': float(np.median(v)), 'p99': float(np.percentile(v, 99)),
            'max': float(v.max()), 'count': int(v.size)}


class StepTimer:
    """Keeps the last ``keep`` step times (ms) for median / p99 / max reporting.

    Parameters
    ----------
    keep : int
        Size of the window of kept times; ``count`` still counts every step.
    """

    def __init__(self, keep: int = 10000) -> None:
        self._times: deque[float] = deque(maxlen=keep)
        self.count = 0

    def add(self, ms: float) -> None:
        self._times.append(ms)
        self.count += 1

    def values(self) -> list[float]:
        return list(self._times)

    def stats(self) -> dict[str, float]:
        """``{last_ms, median_ms, p99_ms, max_ms, count}`` (count: all steps, not just the kept ones)."""
        st = latency_summary(self._times)
        return {'last_ms': self._times[-1] if self._times else 0.0, 'median_ms': st['median'],
                'p99_ms': st['p99'], 'max_ms': st['max'], 'count': self.count}
