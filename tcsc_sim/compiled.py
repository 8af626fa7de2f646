"""The package's compiled kernels: numba's ``njit`` with its on-disk cache (next to the module, or
``NUMBA_CACHE_DIR``), or uncached where no cache location is writable (then every process
compiles once, about a second per kernel). Never fast-math: IEEE operations in source order."""
from __future__ import annotations

from typing import Callable

from numba import njit


def compiled(fn: Callable) -> Callable:
    """``fn`` compiled by numba in nopython mode, cached when numba can cache it."""
    try:
        return njit(cache=True)(fn)
    except RuntimeError:        # numba: "cannot cache function ...: no locator available"
        return njit(fn)
