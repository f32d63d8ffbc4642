"""A campaign: one task over many sources, each source one task on the engine, the rows gathered in one table."""

from __future__ import annotations

import contextlib
import datetime as _dt
import functools
import math
import os
import socket
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from labstand import __version__
from labstand import progress as labstand_progress
from labstand.campaign.engine import open_engine
from labstand.campaign.sources import expand_sources
from labstand.campaign.table import CHECKPOINT_S, ResultStore, frame, options_text
from labstand.campaign.tasks import Task, failure, task_named
from labstand.errors import DataFormatError


def run_source(task: Task, source: str) -> list[dict[str, Any]]:
    """``task(source)``'s rows with the columns every row has (source, task, status, timing, worker).

    Never raises for a bad source: its failure is one row with the error. This is what a worker runs."""
    start = time.perf_counter()
    try:
        with labstand_progress.enabled(False):   # a worker's own bars (fit, reprocess) would garble the campaign's
            rows = list(task(source))
        if not rows:
            raise DataFormatError(f"{source}: {task.name} found nothing to do")
    except Exception as exc:  # noqa: BLE001 - a failing source is a row with its error
        rows = [failure(exc)]
    common = {"source": source, "task": task.name, "task_options": options_text(task.options()),
              "elapsed_s": time.perf_counter() - start, "worker": f"{socket.gethostname()}:{os.getpid()}",
              "finished_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
              "labstand_version": __version__}
    return [{"block": "", "status": "ok", "error": "", "error_type": "", "tension_nominal_N": math.nan,
             **row, **common} for row in rows]


def lost_source(task: Task, source: str, exc: BaseException) -> list[dict[str, Any]]:
    """The row of a source whose task never came back (its worker died, the cluster went away)."""
    return [{"source": source, "block": "", "task": task.name, "tension_nominal_N": math.nan, **failure(exc),
             "error": f"the task did not come back from its worker: {failure(exc)['error']}",
             "task_options": options_text(task.options()), "labstand_version": __version__}]


@contextlib.contextmanager
def campaign_progress(total: int, *, unit: str = "source", enabled: bool = True) -> Iterator[Callable[[str, bool], None]]:
    """The project's progress bar (:mod:`labstand.progress`) over the tasks: done / failed, rate and ETA.

    Yields ``done(label, ok)``, called once per finished task. ``enabled`` False (the CLI's --quiet, the
    API's default) draws nothing."""
    with labstand_progress.enabled(enabled), labstand_progress.bar(total=int(total), desc="campaign",
                                                                   unit=unit) as meter:
        failed = 0

        def done(label: str, ok: bool) -> None:
            nonlocal failed
            failed += not ok
            meter.set_postfix_str(f"{failed} failed, last: {label}{'' if ok else ' FAILED'}", refresh=False)
            meter.update(1)

        yield done


@dataclass(frozen=True)
class CampaignOutcome:
    """What :func:`execute` did.

    Attributes
    ----------
    table : DataFrame of every row (this run's and, with ``out``, the earlier runs' of the same table)
    sources : the sources of this run (absolute paths)
    ran, skipped : sources computed now / found finished in ``out``
    failed : sources of this run with at least one failed row
    engine : what ran the tasks
    out : the table file, or None
    elapsed_s : wall time [s]
    """

    table: Any
    sources: tuple[str, ...]
    ran: tuple[str, ...]
    skipped: tuple[str, ...]
    failed: tuple[str, ...]
    engine: str
    out: Path | None
    elapsed_s: float


def execute(sources: Iterable[str | os.PathLike[str]], task: Task | str, client: Any = None, *,
            workers: int | None = None, scheduler: str | None = None, out: str | os.PathLike[str] | None = None,
            retry_failed: bool = False, progress: bool = False, checkpoint_s: float = CHECKPOINT_S,
            announce=None) -> CampaignOutcome:
    """Run ``task`` over ``sources`` (see :func:`run`) and say what was done.

    ``announce(text)`` is called once before the tasks start with what will run where."""
    t0 = time.perf_counter()
    task = task_named(task) if isinstance(task, str) else task
    paths = [str(p) for p in expand_sources(sources)]
    store = ResultStore(out, task=task.name, options=options_text(task.options()), checkpoint_s=checkpoint_s) \
        if out is not None else None
    rows: dict[str, list[dict[str, Any]]] = {}
    engine_text = "nothing to run"
    try:
        finished = store.finished(retry_failed=retry_failed) if store else set()
        todo = [p for p in paths if p not in finished]
        if todo:
            with open_engine(client=client, workers=workers, scheduler=scheduler) as engine:
                engine_text = engine.description
                if announce:
                    announce(f"{task.name}: {len(todo)} source(s) to run on {engine_text}"
                             + (f", {len(paths) - len(todo)} finished before" if len(todo) < len(paths) else ""))
                with campaign_progress(len(todo), enabled=progress) as done:
                    for index, outcome in engine.map_unordered(functools.partial(run_source, task), todo):
                        source = todo[index]
                        result = lost_source(task, source, outcome) if isinstance(outcome, BaseException) else outcome
                        rows[source] = result
                        if store:
                            store.add(source, result)
                        done(Path(source).name, all(r.get("status") == "ok" for r in result))
        table = store.frame() if store else frame(r for rs in rows.values() for r in rs)
    finally:
        if store:
            store.close()
    failed = tuple(s for s, rs in rows.items() if any(r.get("status") != "ok" for r in rs))
    return CampaignOutcome(table=table, sources=tuple(paths), ran=tuple(s for s in paths if s in rows),
                           skipped=tuple(s for s in paths if s not in rows), failed=failed, engine=engine_text,
                           out=None if out is None else Path(out), elapsed_s=time.perf_counter() - t0)


def run(sources: Iterable[str | os.PathLike[str]], task: Task | str, client: Any = None, *,
        workers: int | None = None, scheduler: str | None = None, out: str | os.PathLike[str] | None = None,
        retry_failed: bool = False, progress: bool = False):
    """Run ``task`` on every source; one row per source x block, as a pandas DataFrame.

    Parameters
    ----------
    sources : archives, FRF/time-data files, folders holding them, glob patterns
        (:func:`labstand.campaign.sources.expand_sources`)
    task : ``'fit'``, ``'identify'``, ``'reprocess'`` (default options) or a task object
        (:class:`~labstand.campaign.FitTask` ..., or any picklable ``task(source) -> list[dict]`` with
        ``name`` and ``options()``)
    client : a ``dask.distributed.Client`` to run on (a notebook's own); default: see ``workers``
    workers : 1 = serially in this process, no Dask; N = a LocalCluster of N processes; default one per core
    scheduler : address of an existing Dask scheduler (instead of ``client``/``workers``)
    out : the table file (.parquet or .csv): written as results arrive; sources already in it are skipped
    retry_failed : with ``out``, run again the sources whose rows failed
    progress : a progress line with ETA on stderr

    Returns
    -------
    pandas.DataFrame
        Key columns (source, block, task, status, error, error_type, tension_nominal_N), the task's
        columns, then how each row was computed (elapsed_s, worker, finished_utc, labstand_version,
        task_options). Sorted by source and block.
    """
    return execute(sources, task, client, workers=workers, scheduler=scheduler, out=out, retry_failed=retry_failed,
                   progress=progress).table
