"""``labstand export ARCHIVE --uff FILE | --csv DIR``: FRFs of a session archive as UFF 58 or CSV."""

from __future__ import annotations

import argparse
import sys

from labstand.cli.common import ARCHIVE_WHAT, add_band_option, add_command, check_band, checked_path, emit_json

# The archive and export modules import h5py and pyuff: load them only when `export` runs, so that
# every other `labstand` command starts fast.
CSV_FORMS: tuple[str, ...] = ("reim", "magphase")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = add_command(
        subparsers, "export", help="export a session archive's FRFs to UFF 58 (with 15/82 geometry) or CSV",
        description="Export the FRFs (and coherence) of a session archive. UFF: datasets 164 (SI units), "
                    "15 (scan-point nodes), 82 (centerline trace line), 58 (FRF and coherence, even abscissa). "
                    "CSV: frf_<block>.csv per block and points.csv.")
    parser.add_argument("archive", metavar="ARCHIVE", help="session archive directory")
    target = parser.add_mutually_exclusive_group(required=True)
    target.add_argument("--uff", metavar="FILE", help="write one UFF file")
    target.add_argument("--csv", metavar="DIR", help="write CSV files into this directory")
    parser.add_argument("--estimator", choices=("H1", "H2"), default="H1", help="FRF estimator (default H1)")
    parser.add_argument("--block", action="append", metavar="NAME",
                        help="export only this block (e.g. T10p50N); repeatable; default all with points")
    parser.add_argument("--include-failed", action="store_true", help="also export points whose status is failed")
    add_band_option(parser, "keep only frequency lines in this band [Hz]")
    records = parser.add_mutually_exclusive_group()
    records.add_argument("--binary", dest="binary", action="store_true", default=True,
                         help="UFF: binary 58b records, every double exact (the default)")
    records.add_argument("--ascii", dest="binary", action="store_false",
                         help="UFF: ASCII 58 records (12 significant digits, ~5e-12 relative)")
    parser.add_argument("--no-coherence", action="store_true", help="UFF: do not write coherence functions")
    parser.add_argument("--form", choices=CSV_FORMS, default="reim",
                        help="CSV: real/imaginary (reim, default) or magnitude/phase (magphase)")
    parser.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    from labstand.archive.export import export_csv, export_uff
    from labstand.archive.session import SessionArchive

    checked_path(args.archive, key="ARCHIVE", kind="dir", what=ARCHIVE_WHAT)
    if args.uff:
        checked_path(args.uff, key="--uff", must_exist=False, kind="file")
    else:
        checked_path(args.csv, key="--csv", must_exist=False, kind="dir")
    band = check_band(args.band)
    archive = SessionArchive.open(args.archive)
    if args.uff:
        files = [export_uff(archive, args.uff, estimator=args.estimator, blocks=args.block,
                            include_failed=args.include_failed, band_Hz=band,
                            include_coherence=not args.no_coherence, binary=args.binary)]
    else:
        files = export_csv(archive, args.csv, estimator=args.estimator, form=args.form, blocks=args.block,
                           include_failed=args.include_failed, band_Hz=band)
    skipped = [d.as_dict() for d in archive.damaged_points()]
    if args.json:
        emit_json(args, {"archive": str(archive.directory), "files": [str(f) for f in files],
                         "skipped_points": skipped})
    else:
        for path in files:
            print(path)
    for d in skipped:
        print(f"labstand export: skipped damaged point {d['point']} of {d['block']} ({d['file']}): {d['reason']}",
              file=sys.stderr)
    return 0
