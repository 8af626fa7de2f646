"""A rate-limited log for the C37.118.2 server and client: a peer that floods malformed input
must not flood the log as well."""
from __future__ import annotations

import time
from typing import Callable, MutableMapping, Optional

LogFn = Callable[[str, str], None]          # (level 'info' | 'warning' | 'error', text)


class ThrottledLog:
    """Logs a message at most once per ``period_s`` per key; the suppressed ones are counted in
    ``counters['log_suppressed']``."""

    def __init__(self, log: Optional[LogFn], period_s: float, counters: MutableMapping[str, int]) -> None:
        self._log = log
        self.period_s = period_s
        self._counters = counters
        self._last: dict[str, float] = {}

    def __call__(self, level: str, key: str, text: str) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -1e18) < self.period_s:
            self._counters['log_suppressed'] += 1
            return
        self._last[key] = now
        if self._log is not None:
            self._log(level, text)
