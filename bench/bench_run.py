"""End-to-end bench of ``labstand run sessions/dry_run.toml``, and H1 on its records against pyFRF.

Run: ``.venv/bin/python bench/bench_run.py [--session sessions/dry_run.toml] [--repeat 5]``.

Prints, from one run on this machine:

- wall time of the whole ``labstand run`` subprocess (start-up, rig, every point of the session, archive),
  and of the report built afterwards (what ``labstand run`` does without ``--no-report``);
- the time the same scan takes on the real rig: every burst actually fired (ranging bursts and re-measures
  included) times the record length, plus settle, stage moves and the tension settle; and the ratio;
- H1 (with H2 and coherence) by ``labstand.signals.estimate_frf`` vs ``pyFRF`` on every archived point's
  bursts (drive = measured monitor), best of ``--repeat``, after checking both give the same H1.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from labstand.archive import SessionArchive
from labstand.scan import load_session
from labstand.scan.reprocess import archive_point_time_data
from labstand.signals import estimate_frf

from _timing import best_of

ROOT = Path(__file__).resolve().parents[1]
MOVE_S = 2.0  # a 10 mm stage move with start/stop on the Zaber, s (the plan's estimate)


def rig_time_s(archive: SessionArchive, plan) -> tuple[float, int]:
    """Real-rig duration of what the archive holds: every burst fired, settles, moves, tension settles."""
    acq = plan.acquisition
    bursts, burst_time_s = 0, 0.0
    for block in archive.blocks():
        for rec in archive.points(block):
            for attempt in rec.attempts:
                n = attempt.bursts.n_bursts + int(attempt.quality.get("ranging_bursts", 0))
                bursts += n
                burst_time_s += n * plan.burst_s       # a record, or every period of a periodic burst
                if attempt.linearity is not None:      # the stepped sines
                    bursts += attempt.linearity.n_bursts
                    burst_time_s += attempt.linearity.n_bursts * attempt.linearity.n_samples / acq.fs_Hz
    n_points = sum(len(archive.completed_points(b)) for b in archive.blocks())
    return (burst_time_s + n_points * (acq.settle_s + MOVE_S) + len(plan.tensions_N) * plan.tension_settle_s,
            bursts)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--session", default=str(ROOT / "sessions" / "dry_run.toml"))
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    session = load_session(args.session)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "archive"
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "labstand.cli", "run", args.session, "--out", str(out),
                               "--quiet", "--json", "--no-report"], cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            return proc.returncode
        t0 = time.perf_counter()
        report = subprocess.run([sys.executable, "-m", "labstand.cli", "report", str(out)], cwd=ROOT,
                                capture_output=True, text=True)
        report_s = time.perf_counter() - t0
        if report.returncode != 0:
            print(report.stderr, file=sys.stderr)
            return report.returncode
        archive = SessionArchive.open(out)
        rig_s, bursts = rig_time_s(archive, session.plan)
        nominal_s = session.plan.estimated_duration_s(MOVE_S)
        counts = {}
        for block in archive.blocks():
            for s in archive.point_summaries(block):
                counts[s["status"]] = counts.get(s["status"], 0) + 1
        print(f"labstand run {Path(args.session).name} --no-report: {wall:.2f} s wall (subprocess, start-up "
              f"included); the report afterwards (labstand report, fit + LQR figures): {report_s:.2f} s; "
              f"together {wall + report_s:.2f} s (target < 10 s)")
        print(f"  points {counts}, bursts fired {bursts} (plan minimum {session.plan.burst_count()})")
        print(f"  real rig: {rig_s:.0f} s for the same bursts ({nominal_s:.0f} s if every point passed first "
              f"time); simulated/real = {wall / rig_s:.4f} ({rig_s / wall:.0f}x faster than the rig)")

        records = []
        for block in archive.blocks():
            for index in sorted(archive.completed_points(block)):
                data, _ = archive_point_time_data(archive, block, index)
                records.append((data.drive, data.responses[:, 0, :], data.fs_Hz))
    import pyFRF

    def ours() -> None:
        for f, x, fs in records:
            estimate_frf(f, x, fs)

    def theirs() -> None:
        for f, x, fs in records:
            p = pyFRF.FRF(int(round(fs)), exc=f, resp=x, exc_type="v", resp_type="v", window="none")
            p.get_FRF(frf_estimator="H1", frf_form="mobility")

    def theirs_all() -> None:
        for f, x, fs in records:
            p = pyFRF.FRF(int(round(fs)), exc=f, resp=x, exc_type="v", resp_type="v", window="none")
            p.get_FRF(frf_estimator="H1", frf_form="mobility")
            p.get_FRF(frf_estimator="H2", frf_form="mobility")
            p.get_coherence()

    f, x, fs = records[len(records) // 2]
    ref = pyFRF.FRF(int(round(fs)), exc=f, resp=x, exc_type="v", resp_type="v", window="none")
    h_py = np.asarray(ref.get_FRF(frf_estimator="H1", frf_form="mobility")).ravel()
    h_us = estimate_frf(f, x, fs).H1[0]
    n = min(h_py.size, h_us.size)
    ok = np.isfinite(h_us[:n]) & np.isfinite(h_py[:n]) & (np.abs(h_us[:n]) > 0)
    rel = float(np.max(np.abs(h_py[:n][ok] - h_us[:n][ok]) / np.abs(h_us[:n][ok]))) if ok.any() else float("nan")
    t_ours = best_of(ours, args.repeat)
    t_py = best_of(theirs, args.repeat)
    t_py_all = best_of(theirs_all, args.repeat)
    shape = f.shape
    print(f"H1 on the run's records ({len(records)} points x {shape[0]} bursts x {shape[1]} samples; "
          f"max rel. H1 difference to pyFRF {rel:.1e}):")
    print(f"  labstand estimate_frf (H1+H2+coherence): {t_ours * 1e3:8.1f} ms")
    print(f"  pyFRF H1 only                          : {t_py * 1e3:8.1f} ms   ours/pyFRF(H1)  = {t_ours / t_py:.2f}")
    print(f"  pyFRF H1+H2+coherence                  : {t_py_all * 1e3:8.1f} ms   ours/pyFRF(all) = "
          f"{t_ours / t_py_all:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
