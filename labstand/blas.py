"""How many threads BLAS gets: one per process unless the environment says otherwise.

Every matrix labstand factors is small (the strip's model has a few hundred unknowns, the LSCF blocks
40 x 40): a second BLAS thread buys nothing there and, on a shared 2-core machine, threads waiting for
each other's cores cost 10x (the simulated rig's dense eigensolve of a 131-unknown model took 0.46 s
with OpenBLAS's two threads and 15 ms with one). Campaign workers and the live page's worker get one
thread each for the same reason, so N processes never oversubscribe N cores.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Iterator

#: The BLAS/OpenMP thread counts labstand sets when the environment does not.
BLAS_THREAD_VARIABLES: tuple[str, ...] = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_thread_by_default() -> None:
    """Set one BLAS thread for this process unless the environment chose a number (it must run before
    numpy is imported; once numpy is loaded it is too late, and this does nothing)."""
    if "numpy" in sys.modules:
        return
    for name in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(name, "1")


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS tells it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


_task = threading.local()


def helper_threads() -> int:
    """Threads a computation may run at once (a fit's bootstrap chunks, its burst reading, hashing):
    the cores this process may use, or 1 inside :func:`one_core_per_task`."""
    return getattr(_task, "threads", None) or available_cores()


@contextlib.contextmanager
def one_core_per_task() -> Iterator[None]:
    """Within the block (this thread), computations use no helper threads: a campaign runs one task per
    core, so a task's own threads would only contend with the other workers' tasks."""
    previous = getattr(_task, "threads", None)
    _task.threads = 1
    try:
        yield
    finally:
        _task.threads = previous
