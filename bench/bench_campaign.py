"""Campaigns: 20 fits serially (no Dask) against 2 Dask workers, the Dask overhead per source, study throughput.

Run: ``.venv/bin/python bench/bench_campaign.py [--archives DIR] [--count 20] [--samples 40]``.

The archives are 20 dry-run-like simulated sessions, each with its own truth and seed
(``sessions/simulated_campaign.py``: 20 points, 10 bursts); they are built once into ``--archives`` and
reused. Measured in this one run, on this machine:

- wall time (best of ``--repeat`` rounds, the variants alternating within a round) of
  ``labstand.campaign.run(archives, 'fit')`` with ``workers=1`` (a plain loop, no Dask) and
  with ``workers=2`` (a LocalCluster started by the call: what ``labstand campaign --workers 2`` pays), and on
  an already running, warmed 2-worker cluster (what a notebook with its own Client pays); the speed-ups; and
  whether both give the same rows;
- where a worker's time goes: the mean wall time of one source inside its worker (the rows' ``elapsed_s``)
  against the serial loop's, and the CPU time per source of the worker processes against the serial
  process's (psutil), also on a warm cluster with Dask's own worker defaults (``--no-dask-defaults`` skips
  it), which is what :data:`labstand.campaign.engine.LOCAL_CLUSTER_CONFIG` changes;
- the Dask path's overhead per source: a task that does nothing, over 200 sources, on the warm cluster
  (with and without the result table's journal);
- the study's throughput: closed-loop evaluations per second of ``labstand study lqr``, serially and on the
  2 workers.

The machine's load average is printed before and after: on a shared machine the figures are only as good
as the cores were free.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sessions"))


class NoopTask:
    """A task that reads nothing and returns one row: what is left is the engine's own cost."""

    name = "noop"

    def options(self) -> dict:
        return {}

    def __call__(self, source: str) -> list[dict]:
        return [{"status": "ok"}]


def _cpu_s(process) -> float:
    times = process.cpu_times()
    return times.user + times.system


@contextlib.contextmanager
def _warm_cluster(*, dask_defaults: bool = False):
    """A 2-worker cluster whose workers imported the fit (untimed); with ``dask_defaults`` one started with
    Dask's own worker settings instead of :data:`LOCAL_CLUSTER_CONFIG` (the nannies write Dask's
    MALLOC_TRIM_THRESHOLD_ into this process's environment, where the next cluster would inherit it: it is
    put back)."""
    from labstand.campaign.engine import local_cluster

    if not dask_defaults:
        with local_cluster(2) as client:
            client.run(lambda: bool(__import__("labstand.fit.archive_fit")))
            yield client
        return
    import distributed

    environ = dict(os.environ)
    try:
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      dashboard_address=":0", silence_logs=logging.ERROR) as cluster, \
                distributed.Client(cluster) as client:
            client.run(lambda: bool(__import__("labstand.fit.archive_fit")))
            yield client
    finally:
        os.environ.clear()
        os.environ.update(environ)


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} cores"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--archives", default=str(Path(tempfile.gettempdir()) / "labstand_bench_campaign"),
                        help="folder of the simulated archives (built on first use)")
    parser.add_argument("--count", type=int, default=20, help="archives to fit (20)")
    parser.add_argument("--samples", type=int, default=40, help="plants of the study (40)")
    parser.add_argument("--noop-sources", type=int, default=200, help="sources of the overhead run (200)")
    parser.add_argument("--repeat", type=int, default=2, help="rounds of the fit timings; the best counts (2)")
    parser.add_argument("--no-dask-defaults", action="store_true",
                        help="skip the warm cluster with Dask's own worker settings")
    args = parser.parse_args()

    from labstand.campaign import RUN_COLUMNS, run
    from labstand.campaign.engine import local_cluster
    from labstand.campaign.runner import execute
    from labstand.campaign.study import run_study
    from labstand.control.montecarlo import ParameterDistribution, ParameterPrior
    from labstand.control.study import StudyConfig
    from simulated_campaign import simulated_archives

    t0 = time.perf_counter()
    archives = simulated_archives(args.archives, args.count, seed=17)
    print(f"{len(archives)} archives in {args.archives} ({time.perf_counter() - t0:.1f} s to build or find)")
    import labstand.fit.archive_fit  # noqa: F401 - the serial loop's imports, untimed like the warm workers'
    print(f"before: {_load()}")

    def timed(fn):
        start = time.perf_counter()
        out = fn()
        return time.perf_counter() - start, out

    variants = ["serial", "cold", "warm"] + ([] if args.no_dask_defaults else ["dask defaults"])
    # the variants alternate within each round and the best round counts (bench/_timing.py's rule), so a
    # load that comes and goes on a shared machine hits them alike
    best = {v: math.inf for v in variants}
    cpu = {}       # CPU time [s] of the best round: (this process, the workers)
    tables = {}
    for _ in range(args.repeat):
        for variant in variants:
            if variant in ("serial", "cold"):
                before = _cpu_s(psutil.Process())
                seconds, table = timed(lambda: run(archives, "fit", workers=1 if variant == "serial" else 2))
                used = (_cpu_s(psutil.Process()) - before, math.nan)
            else:
                with _warm_cluster(dask_defaults=variant == "dask defaults") as client:
                    workers = [psutil.Process(pid) for pid in client.run(os.getpid).values()]
                    before = (_cpu_s(psutil.Process()), sum(map(_cpu_s, workers)))
                    seconds, table = timed(lambda: run(archives, "fit", client=client))
                    used = (_cpu_s(psutil.Process()) - before[0], sum(map(_cpu_s, workers)) - before[1])
            if seconds < best[variant]:
                best[variant], tables[variant], cpu[variant] = seconds, table, used
    with local_cluster(2) as client:
        client.run(lambda: bool(__import__("labstand.fit.archive_fit")))
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(args.noop_sources):
                (Path(tmp) / f"s{i:04d}.npz").touch()
            t_noop, _ = timed(lambda: execute([tmp], NoopTask(), client=client))
            t_noop_table, _ = timed(lambda: execute([tmp], NoopTask(), client=client, out=Path(tmp) / "t.csv"))
            t_noop_serial, _ = timed(lambda: execute([tmp], NoopTask(), workers=1))
        prior = ParameterPrior(overrides=(ParameterDistribution("tension_N", "normal", 10.5, 0.2),
                                          ParameterDistribution("patch_position_m", "normal", 0.016, 2e-4),
                                          ParameterDistribution("kv_scale", "lognormal", 1.2, 0.1),
                                          ParameterDistribution("actuator_scale", "lognormal", 1.1, 0.05)))
        config = StudyConfig(actuator_scale=1e4)
        study_serial = run_study("lqr", prior, config, samples=args.samples, seed=1, workers=1)
        study_cluster = run_study("lqr", prior, config, samples=args.samples, seed=1, client=client)
    print(f"after:  {_load()}")

    def result(df):
        return df[[c for c in df.columns if c not in RUN_COLUMNS]]

    serial = tables["serial"]
    same = all(result(serial).equals(result(tables[v])) for v in variants)
    ok = int((serial["status"] == "ok").sum())
    n = len(archives)
    t_serial = best["serial"]
    print(f"\n{n} fits (labstand fit defaults; {ok}/{len(serial)} rows ok; rows identical on every engine: {same})")
    print(f"  1 worker, no Dask          {t_serial:8.2f} s   {t_serial / n:6.2f} s/archive")
    labels = {"cold": "2 workers, cluster started", "warm": "2 workers, warm cluster",
              "dask defaults": "  the same, Dask's defaults"}
    notes = {"cold": "labstand campaign --workers 2", "warm": "a notebook's Client",
             "dask defaults": "Dask's own scheduler and worker settings"}
    for v in variants[1:]:
        print(f"  {labels[v]:26s} {best[v]:8.2f} s   speed-up {t_serial / best[v]:5.2f}x  ({notes[v]})")
    print("\none source inside its engine (the rows' elapsed_s), and CPU time per source:")
    per_source = serial["elapsed_s"].mean()
    print(f"  {'serial':26s} {per_source:6.2f} s wall/source, CPU {cpu['serial'][0] / n:5.2f} s/source")
    for v in variants[1:]:
        wall = tables[v]["elapsed_s"].mean()
        main_cpu, worker_cpu = cpu[v]
        spread = tables[v].groupby("worker")["elapsed_s"].sum()
        text = (f"  {labels[v].strip():26s} {wall:6.2f} s wall/source ({wall / per_source:4.2f}x serial; "
                f"busiest worker {spread.max():5.1f} s, idlest {spread.min():5.1f} s)")
        if not math.isnan(worker_cpu):
            text += (f", CPU {worker_cpu / n:5.2f} s/source in the workers ({worker_cpu / cpu['serial'][0]:4.2f}x)"
                     f" + {main_cpu / n:4.2f} s in this process (scheduler, nannies, client)")
        print(text)
    per = 1e3 / args.noop_sources
    print(f"\nDask overhead per source (no-op task, {args.noop_sources} sources, warm 2-worker cluster):")
    print(f"  without a table {t_noop * per:6.2f} ms, with the journal and table {t_noop_table * per:6.2f} ms, "
          f"serial loop {t_noop_serial * per:6.3f} ms")
    print(f"\nstudy lqr, {args.samples} plants (4 parameters sampled, actuator x1e4, 64 elements, 6 s record):")
    print(f"  serial     {study_serial.evaluations_per_s:6.2f} closed-loop evaluations/s ({study_serial.elapsed_s:.1f} s)")
    print(f"  2 workers  {study_cluster.evaluations_per_s:6.2f} closed-loop evaluations/s ({study_cluster.elapsed_s:.1f} s), "
          f"speed-up {study_cluster.evaluations_per_s / study_serial.evaluations_per_s:.2f}x; "
          f"same samples and figures: {study_serial.table.equals(study_cluster.table)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
