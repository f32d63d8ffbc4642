"""The benches' one timing rule: the best of ``repeat`` runs (least disturbed by the other core)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def best_of_with_result(fn: Callable[[], T], repeat: int = 5) -> tuple[float, T]:
    """Shortest wall time of ``repeat`` calls [s], and the last call's result."""
    best, out = float("inf"), None
    for _ in range(max(1, int(repeat))):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out  # type: ignore[return-value]


def best_of(fn: Callable[[], object], repeat: int = 5) -> float:
    """Shortest wall time of ``repeat`` calls [s]."""
    return best_of_with_result(fn, repeat)[0]
