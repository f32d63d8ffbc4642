"""``labstand run SESSION`` (measure, archive, resume) and ``labstand reprocess SOURCE`` (offline FRFs)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

from labstand.cli.common import (add_band_option, add_command, add_visa_library_option, check_band, checked_path,
                                 emit_json, error_document, one_line, positive_int)


def register(subparsers: argparse._SubParsersAction) -> None:
    run = add_command(
        subparsers, "run", help="run a session file: scan every point, H1 at each, archive every sample",
        description="Run a session (sessions/*.toml) on the rig it names. Nothing moves before the plan is "
                    "checked against the rig's limits. Ctrl-C, an instrument fault or a kill leave the drive "
                    "at 0 V and the finished points archived; continue with --resume DIR.")
    run.add_argument("session", metavar="SESSION", nargs="?",
                     help="session TOML file (optional with --resume: the archived session is used)")
    run.add_argument("--out", metavar="DIR", help="archive directory (default <output_dir>/<name>_<UTC time>)")
    run.add_argument("--resume", metavar="DIR", help="continue this archive at its first unfinished point")
    run.add_argument("--yes", "--assume-tension", dest="assume_tension", action="store_true",
                     help="do not prompt the operator to set the tension: measure at the tension on the strip "
                          "(it must be within the block's tolerance)")
    run.add_argument("--plan", action="store_true", help="print the plan and exit (nothing is opened)")
    run.add_argument("--no-report", action="store_true",
                     help="do not build the session report (ARCHIVE/report/index.html) afterwards")
    run.add_argument("--live", action="store_true",
                     help="keep ARCHIVE/live/index.html up to date during the scan (open it in a browser: it "
                          "reloads itself); drawn by a worker process, off the measurement path")
    run.add_argument("--live-serve", metavar="PORT", nargs="?", const=0, type=_port,
                     help="also serve the live page on http://127.0.0.1:PORT (loopback only; default any free "
                          "port); implies --live")
    add_visa_library_option(run)
    run.set_defaults(func=run_command)

    rep = add_command(
        subparsers, "reprocess", help="recompute FRFs from an archive's raw bursts or from external time data",
        description="H1/H2/coherence from a session archive (every finished point's selected attempt) or from "
                    "time data: .npy (row 0 time, row 1 drive, then responses), .csv, UFF 58 (.uff/.unv). A file of "
                    "FRFs (UFF 58 type 4, CSV, npz) is read as it is and its peaks listed.")
    rep.add_argument("source", metavar="SOURCE", help="archive directory, .npy/.csv file or directory, .uff file")
    rep.add_argument("--estimator", choices=("H1", "H2"), default="H1")
    rep.add_argument("--window", default=None,
                     help="rectangular (default for bursts and records), hann (default for one continuous record "
                          "cut into Welch segments), exponential:<end>, force:<fraction>, or 'force:0.05,exponential:0.1'")
    rep.add_argument("--averages", type=positive_int, metavar="N", help="use the first N bursts/records (default all)")
    rep.add_argument("--drive-channel", type=int, metavar="I", help="response channel to use as the drive (UFF)")
    rep.add_argument("--nperseg", type=positive_int, metavar="N",
                     help="Welch segment length (default for one continuous record: ~1/8 of it, 50 %% overlap)")
    rep.add_argument("--block", action="append", metavar="NAME", help="archive block(s) to use (default all)")
    add_band_option(rep, "band for the peaks and the coherence summary [Hz] (default: archives the session's gate "
                         "band within the anti-alias low-pass, else the whole axis)")
    rep.add_argument("--prominence-dB", type=float, default=6.0, help="peak prominence (default 6 dB)")
    rep.add_argument("--min-rel-level-dB", type=float, default=-20.0,
                     help="ignore peaks more than this many dB below the highest (default -20)")
    rep.add_argument("--out", metavar="FILE", help="write the FRFs to FILE (.npz or .csv)")
    rep.set_defaults(func=reprocess_command)


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r} (0 .. 65535)") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} out of range (0 .. 65535)")
    return port


class _LiveRun:
    """--live / --live-serve around a run: the port is bound and the page's worker started before the
    rig opens (a busy port stops the run before anything moves; the worker's imports overlap the
    run's); the server serves the archive once it exists; both end with the command."""

    def __init__(self, args: argparse.Namespace) -> None:
        from labstand.live import LivePage, serve_live

        self.server = None if args.live_serve is None else serve_live(None, args.live_serve)
        self.page = LivePage(report_after=not args.no_report)

    def on_start(self, doc: dict[str, Any]) -> None:
        print(f"live view: {self.page.path.resolve().as_uri()}", file=sys.stderr)
        if self.server is not None:
            self.server.serve(doc["archive"])
            print(f"live view served at {self.server.url} (this machine only)", file=sys.stderr)

    def close(self, report: Path | None) -> Path | None:
        from labstand.live import LiveViewError

        try:
            return self.page.close(report=report)
        except LiveViewError as exc:  # the measurement is safe on disk: say it, do not fail the run
            print(f"labstand run: the live page was not finished ({exc})", file=sys.stderr)
            return self.page.path
        finally:
            if self.server is not None:
                self.server.close()


def run_command(args: argparse.Namespace) -> int:
    from labstand.errors import ConfigError, LabstandError
    from labstand.scan.runner import run_session
    from labstand.scan.session import load_session

    if args.session is None and args.resume is None:
        raise ConfigError("give a SESSION file, or --resume DIR", key="SESSION",
                          allowed="labstand run sessions/dry_run.toml | labstand run --resume DIR")
    if args.out and args.resume:
        raise ConfigError("--out and --resume exclude each other (a resumed run writes into DIR)", key="--out",
                          value=args.out)
    if args.session is not None:
        checked_path(args.session, key="SESSION", kind="file")
    if args.resume is not None:
        checked_path(args.resume, key="--resume", kind="dir")
    session = load_session(args.session) if args.session else None
    if args.plan:
        if session is None:
            raise ConfigError("--plan needs a SESSION file", key="--plan")
        return _plan(args, session)
    from labstand.scan.interrupt import ignore_stop_signals

    live = _LiveRun(args) if args.live or args.live_serve is not None else None
    subscribers = [] if live is None else [live.page, live]
    try:
        result = run_session(session, out=args.out, resume=args.resume, assume_tension=args.assume_tension,
                             progress=not args.quiet, subscribers=subscribers,
                             allowed_visa_libraries=args.allow_visa_library)
    except KeyboardInterrupt as exc:
        ignore_stop_signals()  # a further Ctrl-C must not cut the resume hint short
        live_page = None if live is None else live.close(None)
        what = getattr(exc, "signal_name", "SIGINT")
        print(f"labstand run: interrupted{'' if what == 'SIGINT' else f' by {what}'}; the drive is at 0 V and "
              f"the finished points are archived" + _resume_hint(exc), file=sys.stderr)
        _emit_interrupted(args, exc, live_page)
        return 130
    except BaseException as exc:
        live_page = None if live is None else live.close(None)
        hint = _resume_hint(exc)
        if hint and isinstance(exc, LabstandError):
            print(f"labstand run: stopped, the drive is at 0 V{hint}", file=sys.stderr)
            if args.json and _emit_interrupted(args, exc, live_page):
                print(f"labstand run: error: {one_line(exc)}", file=sys.stderr)
                return 1
        raise
    report_started = time.perf_counter()
    try:
        report = None if args.no_report else _build_report(result.archive)
    except KeyboardInterrupt:
        ignore_stop_signals()
        if live is not None:
            live.close(None)
        print(f"labstand run: interrupted while writing the report; the measurement is complete in "
              f"{result.archive}; write the report with: labstand report {result.archive}", file=sys.stderr)
        return 130
    live_page = None if live is None else live.close(report)
    if args.json:
        out = result.as_json()
        out["report"] = None if report is None else str(report)
        out["report_s"] = None if args.no_report else round(time.perf_counter() - report_started, 3)
        out["error"] = None
        out["live"] = None if live_page is None else str(live_page)
        emit_json(args, out)
    else:
        print(result.summary())
        if report is not None:
            print(f"report: {report}")
        if live_page is not None:
            print(f"live page: {live_page}")
    return 0


def _plan(args: argparse.Namespace, session) -> int:
    """``run --plan``: the plan and every check that needs no hardware; exit 1 on the first problem."""
    from labstand.scan.offline import check_offline

    if args.out:
        checked_path(args.out, key="--out", must_exist=False, kind="dir")
    report = check_offline(session, output_dir=args.out, allowed_visa_libraries=args.allow_visa_library)
    # a closed-loop session measures at its sensor point only: its own plan says what it will do
    described = session.plan.describe() if session.control is None else (
        f"{session.control.describe()}\n  estimated rig time: {report.estimated_duration_s / 60:.1f} min "
        f"({len(session.control.tests()) * len(session.plan.tensions_N)} tests if none is repeated)")
    leakage = []
    if session.control is None:  # the record length the nominal model's slowest in-band mode needs
        from labstand.scan.leakage import leakage_summary, slowest_modes

        described = "\n".join([described, *leakage_summary(session.plan)])
        leakage = [dataclasses.asdict(m) for m in slowest_modes(session.plan)]
    if not report.ok:
        if not args.json:
            print(described)
            print(report.describe())
        raise report.error()
    if args.json:
        control = session.control
        emit_json(args, {"session": str(session.path), "rig": str(session.rig_path), "ok": report.ok,
                         "plan": session.plan.as_dict(),
                         "control": None if control is None else
                         {**control.as_table(), "tests": [t.as_dict() for t in control.tests()]},
                         "checks": [c.as_dict() for c in report.checks],
                         "estimated_duration_s": report.estimated_duration_s, "leakage": leakage},
                   command="run.plan")
    else:
        print(described)
        print(report.describe())
    return 0


def _build_report(archive_dir) -> Path | None:
    """The session report after a run. The measurement is already safe on disk, so a failing report
    is said loudly but does not turn a finished run into an error."""
    import logging

    from labstand.report import build_report

    try:
        return build_report(archive_dir)
    except Exception as exc:  # noqa: BLE001 - any report defect must not hide a finished measurement
        logging.getLogger(__name__).exception("report failed")
        print(f"labstand run: the report could not be built ({type(exc).__name__}: {exc}); the archive is "
              f"complete: retry with  labstand report {archive_dir}", file=sys.stderr)
        return None


def _emit_interrupted(args: argparse.Namespace, exc: BaseException, live_page: Path | None) -> bool:
    """Under --json, the summary of a run that stopped (what is archived, and why it stopped), so a
    script learns as much from an interrupted run as from a finished one. False if there is no archive."""
    directory = getattr(exc, "archive_dir", None)
    if not args.json or directory is None:
        return False
    from labstand.scan.runner import stopped_result

    out = stopped_result(directory).as_json()
    out["report"] = None
    out["report_s"] = None
    out["live"] = None if live_page is None else str(live_page)
    out["error"] = error_document(exc, command="run")["error"]
    emit_json(args, out)
    return True


def _resume_hint(exc: BaseException) -> str:
    command = getattr(exc, "resume_command", None)
    return f"; continue with: {command}" if command else ""


def reprocess_command(args: argparse.Namespace) -> int:
    from labstand.scan.reprocess import reprocess_source

    checked_path(args.source, key="SOURCE")
    if args.out:
        checked_path(args.out, key="--out", must_exist=False, kind="file")
    result = reprocess_source(args.source, estimator=args.estimator, window=args.window, averages=args.averages,
                              drive_channel=args.drive_channel, nperseg=args.nperseg,
                              blocks=tuple(args.block) if args.block else None, band_Hz=check_band(args.band),
                              prominence_dB=args.prominence_dB, min_rel_level_dB=args.min_rel_level_dB, out=args.out)
    if args.json:
        emit_json(args, result.as_dict())
        return 0
    band = result.band_Hz
    print(f"{args.source} ({result.kind}): {len(result.rows)} FRF(s), {result.estimator or 'estimator not stated'}"
          + (f", window {result.window}" if result.window else "") + f", {result.df_Hz:g} Hz lines"
          + (f"; peaks in {band[0]:g}-{band[1]:g} Hz" if band else ""))
    for note in result.notes:
        print(f"  {note}")
    for row in result.rows:
        peaks = ", ".join(f"{p['frequency_Hz']:g} Hz" + ("" if p["coherence"] is None else f" (coh {p['coherence']:.3f})")
                          for p in row["peaks"]) or "none"
        where = "" if row["x_mm"] is None else f" x = {row['x_mm']:.1f} mm"
        coh = row["coherence_note"] or ("min coherence —" if row["min_coherence"] is None else
                                        f"min coherence {row['min_coherence']:.4f}")
        averages = "" if row["n_averages"] is None else f"{row['n_averages']} averages, "
        print(f"  {row['label']}{where}: {averages}{coh}; peaks: {peaks}")
    if result.out:
        print(f"wrote {result.out}")
    return 0
