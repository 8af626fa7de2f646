"""Wall-time statistics of repeated steps (median / p99 / max), kept in a bounded window."""
from __future__ import annotations

from collections import deque

from tcsc_sim.routines.latency import latency_summary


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
