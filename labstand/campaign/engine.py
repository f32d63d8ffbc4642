"""What runs a campaign's tasks: in this process with no Dask at all, on a LocalCluster, or on any Dask cluster.

The same function runs either way; only the executor changes:

- ``workers=1``: a plain loop in this process (no Dask imported). It is the reference the tests and the
  speed-ups compare against.
- ``workers=N`` (default: one per core): a :class:`distributed.LocalCluster` of N worker *processes* with one
  thread each, started here and always closed (Ctrl-C, errors included). The workers' BLAS libraries get one
  thread each (set in their environment before they start, and again around every task with threadpoolctl),
  so N workers use N cores, not N x cores.
- ``scheduler='tcp://host:8786'`` (or a ``client``): an existing cluster; nothing else changes. Workers get
  *paths*, so every worker must see the sources at the same paths: on a cluster, keep the archives on shared
  storage (NFS, a parallel file system) mounted alike everywhere. Such a cluster runs with its own settings:
  :data:`LOCAL_CLUSTER_CONFIG` says which of Dask's defaults cost a campaign's tasks time and why.

A task that raises on a worker, or whose worker dies (a crash, the memory limit: Dask retries it on another
worker and then gives up), comes back as an exception for that item only; the campaign goes on.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from labstand.blas import BLAS_THREAD_VARIABLES, available_cores, one_core_per_task
from labstand.errors import ConfigError

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")

#: Dask settings of the LocalCluster a campaign starts (its scheduler, nannies and workers), so that a task
#: costs a worker what it costs the serial loop.
#: Dask's defaults made a fit take 1.48x its serial CPU time on the task's thread and 1.83x in the whole worker
#: process (2.29 s serial -> 3.40 s / 4.20 s; bench/bench_campaign.py prints the figures of a run):
#:
#: - ``MALLOC_TRIM_THRESHOLD_=65536``, which Dask sets in every worker so freed memory goes back to the OS
#:   soon. Setting it at all also freezes glibc's mmap threshold at 128 KiB: every array above that is a fresh
#:   mmap, zeroed page by page, and a fit made 185 000 page faults instead of the serial loop's 5 000. None
#:   unsets it (the worker inherits it only from this process's own environment), so glibc's adaptive rule
#:   holds as in the serial process; the memory monitor still restarts a worker that outgrows its limit.
#: - the statistical profiler (for the dashboard), which samples the task thread's stack every 10 ms under
#:   the GIL: 0.5 s of CPU per fit, and a worker using 4.6 % of a core while idle instead of 2.5 %.
#: - the event-loop watch (20 ms ticks, only to log "event loop was unresponsive") and the system monitor
#:   (500 ms, the dashboard's CPU/memory history): with them an idle 2-worker cluster took 115 ms of CPU per
#:   second (this process's scheduler, nannies and client 65, each worker 25), 6 % of two cores a campaign
#:   wants for its tasks; at 1 s and 5 s, 35 ms/s. The memory monitor that pauses or restarts a worker near
#:   its memory limit keeps Dask's 100 ms.
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    **{f"distributed.nanny.pre-spawn-environ.{name}": "1" for name in BLAS_THREAD_VARIABLES},
}
#: How long to wait for an existing scheduler to answer [s].
CONNECT_TIMEOUT_S = 30.0
DASK_MISSING = ("campaigns on Dask need dask.distributed: pip install 'labstand[campaign]' "
                "(or run serially with --workers 1)")


_BLAS: dict[str, Any] = {"controller": None, "modules": -1}


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Limit BLAS/OpenMP to one thread within the block (threadpoolctl, where it is installed).

    The model's matrices are small: on a busy machine BLAS threads only contend (tests/conftest.py). Finding
    the loaded BLAS libraries costs ~10 ms, so it is done again only when modules were imported since."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:
        yield
        return
    if _BLAS["controller"] is None or _BLAS["modules"] != len(sys.modules):
        _BLAS["controller"], _BLAS["modules"] = ThreadpoolController(), len(sys.modules)
    with _BLAS["controller"].limit(limits=1):
        yield


def call_pinned(func: Callable[[T], R], item: T) -> R:
    """``func(item)`` with one BLAS thread and no helper threads: how every engine runs a task (one task per
    core; the serial engine is the one-core reference the workers are measured against)."""
    with one_blas_thread(), one_core_per_task():
        return func(item)


class SerialEngine:
    """Runs every item in this process, one after the other."""

    description = "serially in this process (no Dask)"
    n_workers = 1

    def map_unordered(self, func: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R | BaseException]]:
        for index, item in enumerate(items):
            try:
                yield index, call_pinned(func, item)
            except Exception as exc:  # noqa: BLE001 - one failed item never ends the run
                yield index, exc


class DaskEngine:
    """Runs items as Dask tasks on ``client``'s cluster, yielding each result as it arrives."""

    def __init__(self, client: Any, description: str) -> None:
        self.client = client
        self.description = description

    @property
    def n_workers(self) -> int:
        return len(self.client.nthreads()) or 1

    def map_unordered(self, func: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[int, R | BaseException]]:
        from distributed import as_completed

        futures = self.client.map(functools.partial(call_pinned, func), list(items), pure=False)
        index = {future.key: i for i, future in enumerate(futures)}
        try:
            for future in as_completed(futures):
                try:
                    outcome: Any = future.result()
                except Exception as exc:  # noqa: BLE001 - the item's own failure (or its worker's death)
                    outcome = exc
                yield index[future.key], outcome
                future.release()
        finally:
            # Ctrl-C or a consumer that stops early: nothing may keep running on the cluster for us
            self.client.cancel([f for f in futures if not f.done()])


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise ConfigError(DASK_MISSING, key="--workers") from None
    return distributed


def dask_log_level() -> int:
    """Dask's own chatter (scheduler started, worker registered; a cancelled task on Ctrl-C, a worker that
    takes more than 4 s to stop on a busy machine) only with -vv; its errors always."""
    return logging.DEBUG if logging.getLogger().isEnabledFor(logging.DEBUG) else logging.ERROR


@contextlib.contextmanager
def quiet_dask_logs() -> Iterator[None]:
    """The ``distributed`` loggers of this process at :func:`dask_log_level` within the block."""
    logger = logging.getLogger("distributed")
    previous = logger.level
    logger.setLevel(dask_log_level())
    try:
        yield
    finally:
        logger.setLevel(previous)


@contextlib.contextmanager
def local_cluster(n_workers: int) -> Iterator[Any]:
    """A Client on a new LocalCluster of ``n_workers`` processes x 1 thread, BLAS pinned to one thread, the
    workers configured by :data:`LOCAL_CLUSTER_CONFIG`.

    The cluster listens on 127.0.0.1 only (its HTTP server on a free port); it is closed on leaving the
    block, whatever happens inside."""
    distributed = _import_distributed()
    import dask

    with quiet_dask_logs(), dask.config.set(LOCAL_CLUSTER_CONFIG):
        with distributed.LocalCluster(n_workers=int(n_workers), threads_per_worker=1, processes=True,
                                      host="127.0.0.1", dashboard_address=":0",
                                      silence_logs=dask_log_level()) as cluster:
            with distributed.Client(cluster) as client:
                yield client


@contextlib.contextmanager
def open_engine(*, client: Any = None, workers: int | None = None,
                scheduler: str | None = None) -> Iterator[SerialEngine | DaskEngine]:
    """The executor for a run: ``client`` if given, else a connection to ``scheduler``, else serial for
    ``workers == 1``, else a LocalCluster of ``workers`` (default: one per core)."""
    if workers is not None and int(workers) < 1:
        raise ConfigError("the number of workers must be positive", key="--workers", value=workers, allowed=">= 1")
    if client is not None:
        yield DaskEngine(client, f"the Dask cluster of the given client ({client.scheduler.address})")
        return
    if scheduler:
        distributed = _import_distributed()
        try:
            connected = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"cannot connect to the Dask scheduler ({type(exc).__name__}: {exc})",
                              key="--scheduler", value=scheduler,
                              allowed="the address of a running scheduler, e.g. tcp://10.0.0.5:8786") from None
        with quiet_dask_logs(), connected:
            engine = DaskEngine(connected, f"the Dask cluster at {scheduler}")
            engine.description += f" ({engine.n_workers} workers)"
            yield engine
        return
    n = available_cores() if workers is None else int(workers)
    if n == 1:
        yield SerialEngine()
        return
    with local_cluster(n) as local:
        yield DaskEngine(local, f"a LocalCluster of {n} worker processes (1 thread each)")
