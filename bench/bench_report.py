"""Time the dry run's report: workers (the default) against everything in one process, same run.

Run: ``.venv/bin/python bench/bench_report.py [--repeat 3] [--archive DIR]``.

Without ``--archive`` the dry run (sessions/dry_run.toml) is run first (``--no-report``). Then
``labstand report`` is timed as a subprocess, start-up included (what ``labstand run`` adds after the
scan), with the default 2 worker processes and with ``--workers 0``; best of --repeat each. The
figures, the fit and the LQR section are the same work either way; the page is one self-contained
HTML file whose size is printed.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def timed(args: list[str], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "labstand.cli", *args], cwd=ROOT, capture_output=True, text=True)
        best = min(best, time.perf_counter() - t0)
        if done.returncode != 0:
            raise SystemExit(done.stderr)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--archive", type=Path, default=None)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        archive = args.archive
        if archive is None:
            archive = Path(tmp) / "dry"
            subprocess.run([sys.executable, "-m", "labstand.cli", "run", str(ROOT / "sessions" / "dry_run.toml"),
                            "--out", str(archive), "--no-report", "--quiet"], cwd=ROOT, check=True,
                           capture_output=True)
        out = Path(tmp) / "report"
        parallel = timed(["report", str(archive), "--out", str(out)], args.repeat)
        serial = timed(["report", str(archive), "--out", str(out), "--workers", "0"], args.repeat)
        size = (out / "index.html").stat().st_size
    print(f"labstand report of the dry run (subprocess, start-up included), best of {args.repeat}:")
    print(f"  2 worker processes (default): {parallel:.2f} s (target <= 2 s)")
    print(f"  --workers 0 (one process)   : {serial:.2f} s   ratio {serial / parallel:.2f}")
    print(f"  one self-contained page: {size / 1e6:.2f} MB, figures embedded")
    return 0


if __name__ == "__main__":
    sys.exit(main())
