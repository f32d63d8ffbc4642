"""Time the dry run's report: on its own (``labstand report``) and as the last phase of ``labstand run``.

Run: ``.venv/bin/python bench/bench_report.py [--repeat 3] [--archive DIR]``.

Prints, best of ``--repeat`` each:

- ``labstand report ARCHIVE`` as a subprocess, start-up, imports and the archive's SHA-256 check
  included, with the default 2 worker processes and with ``--workers 0`` (everything in one process);
- the report phase of ``labstand run sessions/dry_run.toml``: the run's wall time minus that of the same
  run with ``--no-report`` (same seed, so the same scan), interleaved. This is what the dry run's user
  waits for after the scan (imports done, the point files hashed while they were written); and the
  ``report_s`` the run's ``--json`` gives (its clock around the report alone: the difference of two runs
  also carries the scans' own spread);
- what the figures cost: the twelve SVG figures of the page, and the first of them (twenty FRFs)
  drawn by matplotlib on the Agg canvas as PNG, the way the report drew them before;
- peak picking on one dry-run FRF: ``labstand.signals.peaks.find_peaks`` against
  ``scipy.signal.find_peaks`` (same peaks), and what importing scipy.signal costs (a subprocess).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _timing import best_of

ROOT = Path(__file__).resolve().parents[1]
SESSION = ROOT / "sessions" / "dry_run.toml"


def timed(args: list[str], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "labstand.cli", *args], cwd=ROOT, capture_output=True, text=True)
        best = min(best, time.perf_counter() - t0)
        if done.returncode != 0:
            raise SystemExit(done.stderr)
    return best


def report_phase_of_run(tmp: Path, repeat: int) -> tuple[float, float, float]:
    """(best wall of ``labstand run`` with its report, best without, best ``report_s`` the run itself
    measured around its report), interleaved runs."""
    with_report, without, inside = float("inf"), float("inf"), float("inf")
    for k in range(repeat):
        for flag in ([], ["--no-report"]):
            out = tmp / f"run{k}{'n' if flag else 'r'}"
            t0 = time.perf_counter()
            done = subprocess.run([sys.executable, "-m", "labstand.cli", "run", str(SESSION), "--out", str(out),
                                   "--quiet", "--json", *flag], cwd=ROOT, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if done.returncode != 0:
                raise SystemExit(done.stderr)
            if flag:
                without = min(without, wall)
            else:
                with_report = min(with_report, wall)
                inside = min(inside, float(json.loads(done.stdout)["report_s"]))
    return with_report, without, inside


def figure_costs(archive: Path) -> None:
    import numpy as np
    import scipy.signal  # noqa: F401  (imported here, outside the timed part)

    from labstand.archive import SessionArchive
    from labstand.archive.session import stack_frfs
    from labstand.report import plots
    from labstand.report.raster import agg_figure, clip_db, png_bytes
    from labstand.signals.peaks import find_peaks
    from labstand.svgchart import db

    opened = SessionArchive.open(archive)
    m = stack_frfs(opened.point_frfs(opened.blocks()[0]), estimator="H1")
    labels = [f"{1e3 * x:.1f} mm" for x in m.x_m]
    t_svg = best_of(lambda: plots.frf_overlay(m.f_Hz, m.H, m.coherence, labels, "FRFs", f_max_Hz=325.0), 3)

    def matplotlib_png() -> None:
        band = m.f_Hz <= 325.0
        fig = agg_figure(9.0, 8.0)
        axes = fig.subplots(3, 1, sharex=True, height_ratios=[2, 1, 1])
        for i in range(m.H.shape[0]):
            axes[0].plot(m.f_Hz[band], db(m.H[i, band]), lw=0.8, label=labels[i])
            axes[1].plot(m.f_Hz[band], np.degrees(np.angle(m.H[i, band])), lw=0.6)
            axes[2].plot(m.f_Hz[band], m.coherence[i, band], lw=0.6)
        clip_db(axes[0], db(m.H[:, band]))
        axes[0].set_title("FRFs")
        png_bytes(fig)

    t_png = best_of(matplotlib_png, 3)
    print(f"figure of {m.H.shape[0]} FRFs x {int((m.f_Hz <= 325).sum())} lines (magnitude, phase, coherence): SVG "
          f"{1e3 * t_svg:.0f} ms, matplotlib Agg PNG {1e3 * t_png:.0f} ms ({t_png / t_svg:.1f} x)")
    level = db(m.H[0])
    level[~np.isfinite(level)] = np.nanmin(level)
    ours = best_of(lambda: find_peaks(level, prominence=6.0), 5)
    theirs = best_of(lambda: scipy.signal.find_peaks(level, prominence=6.0), 5)
    same = np.array_equal(find_peaks(level, prominence=6.0)[0], scipy.signal.find_peaks(level, prominence=6.0)[0])
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import numpy, scipy.linalg"], check=True)
    base = time.perf_counter() - t0
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import numpy, scipy.linalg, scipy.signal"], check=True)
    with_signal = time.perf_counter() - t0
    print(f"peaks of one FRF ({level.size} lines, prominence 6 dB): labstand.signals.peaks {1e3 * ours:.1f} ms, "
          f"scipy.signal.find_peaks {1e3 * theirs:.1f} ms, same peaks: {same}; importing scipy.signal costs "
          f"{with_signal - base:.2f} s")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--archive", type=Path, default=None)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        archive = args.archive
        if archive is None:
            archive = Path(tmp) / "dry"
            subprocess.run([sys.executable, "-m", "labstand.cli", "run", str(SESSION), "--out", str(archive),
                            "--no-report", "--quiet"], cwd=ROOT, check=True, capture_output=True)
        out = Path(tmp) / "report"
        parallel = serial = float("inf")
        for _ in range(args.repeat):  # interleaved: a machine whose speed drifts favours neither
            parallel = min(parallel, timed(["report", str(archive), "--out", str(out)], 1))
            serial = min(serial, timed(["report", str(archive), "--out", str(out), "--workers", "0"], 1))
        size = (out / "index.html").stat().st_size
        with_report, without, inside = report_phase_of_run(Path(tmp), args.repeat)
        print(f"labstand report of the dry run (subprocess: start-up, imports, SHA-256 check), best of {args.repeat}:")
        print(f"  2 worker processes (default): {parallel:.2f} s")
        print(f"  --workers 0 (one process)   : {serial:.2f} s   ratio {serial / parallel:.2f}")
        print(f"  one self-contained page: {size / 1e6:.2f} MB, figures inline (SVG)")
        print(f"the report phase of labstand run sessions/dry_run.toml: {with_report:.2f} s with the report - "
              f"{without:.2f} s without = {with_report - without:.2f} s (target <= 2 s); the run's own report_s "
              f"{inside:.2f} s (the difference also carries the scans' own spread, +-0.3 s here)")
        figure_costs(archive)
    return 0


if __name__ == "__main__":
    sys.exit(main())
