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
- the Dask path's overhead per source: a task that does nothing, over 200 sources, on the warm cluster
  (with and without the result table's journal);
- the study's throughput: closed-loop evaluations per second of ``labstand study lqr``, serially and on the
  2 workers.

The machine's load average is printed before and after: on a shared machine the figures are only as good
as the cores were free.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sessions"))


class NoopTask:
    """A task that reads nothing and returns one row: what is left is the engine's own cost."""

    name = "noop"

    def options(self) -> dict:
        return {}

    def __call__(self, source: str) -> list[dict]:
        return [{"status": "ok"}]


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
    print(f"before: {_load()}")

    def timed(fn):
        start = time.perf_counter()
        out = fn()
        return time.perf_counter() - start, out

    # the variants alternate within each round and the best round counts (bench/_timing.py's rule), so a
    # load that comes and goes on a shared machine hits them alike
    best = {"serial": math.inf, "cold": math.inf, "warm": math.inf}
    tables = {}
    for _ in range(args.repeat):
        for variant in ("serial", "cold"):
            seconds, tables[variant] = timed(lambda: run(archives, "fit", workers=1 if variant == "serial" else 2))
            best[variant] = min(best[variant], seconds)
        with local_cluster(2) as client:
            client.run(lambda: bool(__import__("labstand.fit.archive_fit")))   # the workers' imports, untimed
            seconds, tables["warm"] = timed(lambda: run(archives, "fit", client=client))
            best["warm"] = min(best["warm"], seconds)
    t_serial, t_cold, t_warm = best["serial"], best["cold"], best["warm"]
    serial, cold, warm = tables["serial"], tables["cold"], tables["warm"]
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

    same = result(serial).equals(result(cold)) and result(serial).equals(result(warm))
    ok = int((serial["status"] == "ok").sum())
    n = len(archives)
    print(f"\n{n} fits (labstand fit defaults; {ok}/{len(serial)} rows ok; rows identical on every engine: {same})")
    print(f"  1 worker, no Dask          {t_serial:8.2f} s   {t_serial / n:6.2f} s/archive")
    print(f"  2 workers, cluster started {t_cold:8.2f} s   speed-up {t_serial / t_cold:5.2f}x  (labstand campaign --workers 2)")
    print(f"  2 workers, warm cluster    {t_warm:8.2f} s   speed-up {t_serial / t_warm:5.2f}x  (a notebook's Client)")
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
