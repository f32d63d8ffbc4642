"""What ``--live`` costs: ``labstand run sessions/dry_run.toml --live --no-report`` against the same without.

Run: ``.venv/bin/python bench/bench_live.py [--session sessions/dry_run.toml] [--repeat 3]``.

Prints, from runs on this machine (best of ``--repeat`` for each, the two interleaved):

- wall time of the whole ``labstand run`` subprocess without and with ``--live`` (start-up, rig, scan,
  archive, and with --live the worker's start, its pages and the final page), and their ratio
  (target <= 1.10);
- what one page costs the worker (the last attempt's chart, and a whole page of 20 points), and the
  same last-attempt figure drawn by matplotlib (Agg, PNG), the reason the live page's and the
  report's charts are SVG text;
- that the measurement side pays only a queue put per document (time of ``LivePage.on_attempt``).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _timing import best_of

ROOT = Path(__file__).resolve().parents[1]


def run_wall_s(session: str, live: bool) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "labstand.cli", "run", session, "--out", str(Path(tmp) / "archive"), "--quiet",
               "--no-report"] + (["--live"] if live else [])
        t0 = time.perf_counter()
        done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr}")
        if live and not (Path(tmp) / "archive" / "live" / "index.html").is_file():
            raise SystemExit("--live wrote no live/index.html")
        return wall


def page_costs(session: str) -> None:
    import numpy as np

    from labstand.archive import SessionArchive
    from labstand.live.page import LiveFigures, render_page
    from labstand.live.state import LiveState
    from labstand.report.raster import agg_figure, png_bytes
    from labstand.scan import load_session, run_session
    from labstand.svgchart import db

    with tempfile.TemporaryDirectory() as tmp:
        docs: list[dict] = []
        out = Path(tmp) / "archive"
        run_session(load_session(session), out=out, progress=False, on_start=docs.append, on_block=docs.append,
                    on_attempt=docs.append, on_point=docs.append, on_end=docs.append)
        state = LiveState()
        for doc in docs:
            state.apply(doc)
        figures = LiveFigures()
        render_page(state, figures)  # models and caches warm
        t_page = best_of(lambda: render_page(state, LiveFigures()), 3)
        a = state.last_attempt

        def last_attempt_svg() -> None:
            state.n_attempts += 1
            render_page(state, figures)

        t_svg = best_of(last_attempt_svg, 5)

        def last_attempt_png() -> None:
            label, H_model = state.model_frf(a["block"], a["x_m"], a["f_Hz"], a["reference"])
            band = a["f_Hz"] <= 325.0
            f = a["f_Hz"][band]
            fig = agg_figure(9.0, 7.0)
            axes = fig.subplots(3, 1, sharex=True, height_ratios=[2, 1, 1])
            for H, style in ((a["H1"], "-"), (H_model, "--")):
                axes[0].plot(f, db(H[band]), style, lw=1.0)
                axes[1].plot(f, np.degrees(np.angle(H[band])), style, lw=0.8)
            axes[2].plot(f, a["coherence"][band], lw=0.8)
            axes[0].set_title("last attempt")
            png_bytes(fig)

        t_png = best_of(last_attempt_png, 3)
        size_kB = len(render_page(state, figures).encode()) / 1e3
        n_points = sum(len(SessionArchive.open(out).completed_points(b)) for b in state.blocks)
    print(f"worker, one page: a new attempt (SVG last-attempt chart, the rest cached) {1e3 * t_svg:.0f} ms; a whole "
          f"page of {n_points} points from nothing {1e3 * t_page:.0f} ms ({size_kB:.0f} kB)")
    print(f"  the same last-attempt figure by matplotlib (Agg, 3 panels, PNG at 90 dpi): "
          f"{1e3 * t_png:.0f} ms = {t_png / t_svg:.0f} x the SVG page")

    from labstand.live import LivePage

    with LivePage() as live:
        live.on_start(docs[0])
        attempt = next(d for d in docs if d["kind"] == "attempt")
        t_put = best_of(lambda: live.on_attempt(attempt), 50)
        live.sync(timeout_s=300)
    print(f"measurement side: LivePage.on_attempt (queue put of one attempt document, FRF included) "
          f"{1e6 * t_put:.0f} us")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--session", default=str(ROOT / "sessions" / "dry_run.toml"))
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    plain, live = [], []
    for _ in range(max(1, args.repeat)):  # interleaved, so a busy spell of the machine hits both alike
        plain.append(run_wall_s(args.session, live=False))
        live.append(run_wall_s(args.session, live=True))
    t_plain, t_live = min(plain), min(live)
    print(f"labstand run {Path(args.session).name} --no-report:        {t_plain:.2f} s wall (best of {len(plain)})")
    print(f"labstand run {Path(args.session).name} --live --no-report: {t_live:.2f} s wall (best of {len(live)})")
    print(f"  ratio live/plain = {t_live / t_plain:.3f} (target <= 1.10)")
    page_costs(args.session)
    return 0


if __name__ == "__main__":
    sys.exit(main())
