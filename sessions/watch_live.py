# %% [markdown]
# # Watching a scan live, and reacting to it
#
# A notebook-style script (``# %%`` cells: open it in Jupyter with jupytext, in VS Code or Spyder as cells,
# or run it whole: ``python sessions/watch_live.py --points 6 --averages 3``). It runs the dry run on the
# simulated rig with:
#
# - ``labstand.live.notebook_view()``: a matplotlib figure updated in place (last FRF against the model,
#   all FRFs so far, points with their status, tension, mode shapes so far); with ipywidgets it has
#   Pause / Resume / Re-tension / Stop buttons;
# - ``labstand.live.LivePage``: the same run as a self-reloading page in ``ARCHIVE/live/index.html``;
# - plain callbacks (``on_point``, ``on_attempt``, ``on_end``) that *react*: re-tension when the load cell
#   drifts (a slipping grip), stop after two failed points in a row (a peeling reflector), and log.
#
# Callbacks get plain documents (dicts; see ``labstand.scan.hooks``), run between attempts with the drive
# at 0 V, and steer through a ``RunControl``. A callback that raises is logged and detached; the scan and
# the archive go on.

# %%
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from labstand.live import LivePage, notebook_view
from labstand.scan import RunControl, load_session, make_session, run_session

HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path("sessions").resolve()


def reacting_callbacks(control: RunControl, tolerance_N: float, *, max_failed_in_a_row: int = 2,
                       out=sys.stdout) -> dict:
    """The script's own reactions, as the three hooks of ``run_session``."""
    failed_in_a_row = 0

    def on_attempt(doc: dict) -> None:
        verdict = "passed" if doc["passed"] else f"rejected ({doc['reason']})"
        print(f"  point {doc['point_number']:2d} attempt {doc['attempt_number']}: {verdict}", file=out)

    def on_point(doc: dict) -> None:
        nonlocal failed_in_a_row
        print(f"point {doc['point_number']:2d} of {doc['block']} at x = {1e3 * doc['x_m']:.1f} mm: {doc['status']}"
              f", min coherence {doc['min_coherence']:.3f}; {doc['points_done']}/{doc['points_total']} done, "
              f"ETA {doc['eta_s'] or 0:.0f} s", file=out)
        drift = doc["tension_after_N"] - doc["tension_nominal_N"]
        if abs(drift) > 0.5 * tolerance_N:
            print(f"  tension {doc['tension_after_N']:.3f} N is {drift:+.3f} N off: re-tension before the next point",
                  file=out)
            control.retension()
        failed_in_a_row = failed_in_a_row + 1 if doc["status"] == "failed" else 0
        if failed_in_a_row >= max_failed_in_a_row:
            control.stop(f"{failed_in_a_row} failed points in a row: check the reflector and the range")

    def on_end(doc: dict) -> None:
        print(f"scan {doc['status']}: {doc['measured']} points measured in {doc['wall_s']:.1f} s"
              + (f" ({doc['message']})" if doc["message"] else ""), file=out)

    return {"on_attempt": on_attempt, "on_point": on_point, "on_end": on_end}


# %%
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="the dry run, watched live and steered by callbacks")
    parser.add_argument("--session", default=str(HERE / "dry_run.toml"))
    parser.add_argument("--points", type=int, help="measure only the first N points (a quick look)")
    parser.add_argument("--averages", type=int, help="bursts per point (default the session's)")
    parser.add_argument("--out", help="archive directory (default runs/dry_run_<UTC time>)")
    parser.add_argument("--no-page", action="store_true", help="no live/index.html, only the figure")
    args = parser.parse_args(argv)

    session = load_session(args.session)
    if args.points or args.averages:  # a smaller plan, recorded as such in the archive
        plan = session.plan
        plan = replace(plan, x_m=plan.x_m[:args.points] if args.points else plan.x_m,
                       acquisition=replace(plan.acquisition, averages=args.averages or plan.acquisition.averages))
        session = make_session(plan, session.rig_path, name=session.name, seed=session.seed,
                               output_dir=session.output_dir, description=session.description)

    view = notebook_view()                 # in Jupyter the figure (and buttons) appear here
    hooks = reacting_callbacks(view.control, session.plan.quality.tension_tolerance_N)
    page = None if args.no_page else LivePage()
    subscribers = [view] + ([page] if page is not None else [])
    try:
        result = run_session(session, out=args.out, subscribers=subscribers, control=view.control,
                             progress=False, **hooks)
    finally:
        if page is not None:
            page.close()
    print(result.summary())
    if page is not None:
        print(f"live page: {page.path}")
    figure = Path(result.archive) / "live" / "notebook_view.png"
    figure.parent.mkdir(exist_ok=True)
    figure.write_bytes(view.png())
    print(f"the notebook view's last picture: {figure}")
    return 0


# %% [markdown]
# In a notebook, run the scan in a thread so the buttons work while it measures:
#
# ```python
# view = notebook_view()
# run = view.start(load_session("sessions/dry_run.toml"), **reacting_callbacks(view.control, 0.3))
# run.result()        # the RunResult, when the scan is over
# ```

# %%
if __name__ == "__main__":
    sys.exit(main())
