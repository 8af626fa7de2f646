"""Latency statistics of a set of wall-time samples (controller steps, loop periods, deliveries).

One definition everywhere: the median and the 99th percentile are numpy's linear-interpolation
percentiles; an empty set gives zeros and ``count`` 0.
"""
from __future__ import annotations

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
