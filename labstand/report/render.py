"""Figures and heavy report work in worker processes, so a report costs the longest job, not the sum.

A :class:`Renderer` takes plot functions of :mod:`labstand.report.plots` (data in, SVG text out) and
returns futures of their figures; :meth:`Renderer.submit` runs any other picklable job (the model
fit of a block, the LQR section). Workers are forked (POSIX) so they start with everything the
report process has imported; with ``workers=0`` (or where fork does not exist) every job runs at
once in this process, which is what the tests compare the parallel report against.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any

log = logging.getLogger(__name__)

#: Environment override of the worker count (0: everything in this process).
WORKERS_ENV = "LABSTAND_REPORT_WORKERS"


def _in_worker(job: Callable[..., Any], args: tuple, kwargs: dict) -> Any:
    """A job in a worker process: it draws no progress bar (the terminal's bar is the report's own)."""
    from labstand import progress

    with progress.enabled(False):
        return job(*args, **kwargs)


def default_workers() -> int:
    text = os.environ.get(WORKERS_ENV)
    if text is not None:
        try:
            return max(0, int(text))
        except ValueError:
            log.warning("%s=%r is not an integer; using the default", WORKERS_ENV, text)
    return min(2, os.cpu_count() or 1)


class Renderer:
    """Runs report jobs: in ``workers`` forked processes, or inline when 0 (see the module docstring)."""

    def __init__(self, workers: int | None = None) -> None:
        n = default_workers() if workers is None else max(0, int(workers))
        self._pool: Executor | None = None
        if n > 0 and "fork" in multiprocessing.get_all_start_methods():
            self._pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("fork"))
        self.workers = n if self._pool is not None else 0

    def submit(self, job: Callable[..., Any], *args: Any, **kwargs: Any) -> Future:
        """``job(*args, **kwargs)`` in a worker (or now, inline); its result or exception in the future."""
        if self._pool is not None:
            return self._pool.submit(_in_worker, job, args, kwargs)
        future: Future = Future()
        try:
            future.set_result(job(*args, **kwargs))
        except Exception as exc:  # noqa: BLE001 - handed to whoever reads the future, as a pool would
            future.set_exception(exc)
        return future

    def figure(self, plot: Callable[..., str], *args: Any, **kwargs: Any) -> Future:
        """The SVG text ``plot(*args, **kwargs)`` returns (a function of :mod:`labstand.report.plots`)."""
        return self.submit(plot, *args, **kwargs)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
