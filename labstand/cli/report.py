"""``labstand report``: write the HTML session report of an archive."""

from __future__ import annotations

import argparse
import logging
import math
import re
from pathlib import Path

from labstand.cli.common import add_band_option, add_command, check_band, checked_path, emit_json
from labstand.cli.identify import add_source_options
from labstand.errors import ConfigError
from labstand.filedigest import hash_archive_ahead

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = add_command(
        subparsers, "report", help="write the HTML report of an archive, external FRFs or time data",
        description="Write one self-contained index.html (figures embedded). For a session archive: FRFs of all "
                    "points, measurement against the FE model, mode shapes with MAC, the modal-parameter table, the "
                    "tension sweep, tension readings, point status with the gate's metric, and the LQR figures. For "
                    "any other source (UFF/CSV/npz FRFs, time data): FRFs with coherence, stabilization chart, "
                    "modal-parameter table, AutoMAC and mode shapes.")
    parser.add_argument("archive", metavar="SOURCE", help="session archive directory, or a UFF/CSV/npz file of FRFs "
                                                          "or time data")
    parser.add_argument("--out", metavar="DIR", help="output directory (default ARCHIVE/report)")
    parser.add_argument("--point-x", type=float, metavar="X_M", dest="point_x_m",
                        help="also compare the point nearest this x [m] with the model (besides 0.084 m)")
    parser.add_argument("--estimator", choices=("H1", "H2"), default="H1", help="FRF estimator (default H1)")
    parser.add_argument("--f-max", type=float, metavar="HZ", dest="f_max_Hz",
                        help="upper end of the plotted band [Hz] (default 1.3 x the FE third mode)")
    parser.add_argument("--elements", type=int, default=128, metavar="N", dest="n_elements",
                        help="FE elements for the model curves (default 128)")
    parser.add_argument("--no-fit", action="store_true",
                        help="skip FE model updating (labstand.fit); show the nominal model only")
    add_band_option(parser, "external sources: band to identify [Hz]")
    parser.add_argument("--x-mm", metavar="X1,X2,…", dest="x_mm", help="external sources: response positions [mm]")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="worker processes for the fit, the LQR section and the figures (default 2; 0 = none)")
    add_source_options(parser)
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    hash_archive_ahead(args.archive)  # beside the imports below, on the other core
    from labstand.cli.identify import SOURCE_HELP, parse_x_mm, time_options
    from labstand.io.frf_source import source_kind
    from labstand.report import build_report, build_source_report  # numpy, h5py, scipy only when the command runs

    checked_path(args.archive, key="SOURCE", what=SOURCE_HELP)
    if args.out:
        checked_path(args.out, key="--out", must_exist=False, kind="dir")
    if args.point_x_m is not None and not math.isfinite(args.point_x_m):
        raise ConfigError("point position must be finite", key="--point-x", value=args.point_x_m,
                          allowed="a position along the strip in metres, e.g. 0.12")
    if args.f_max_Hz is not None and not (math.isfinite(args.f_max_Hz) and args.f_max_Hz > 0):
        raise ConfigError("band end must be positive", key="--f-max", value=args.f_max_Hz, allowed="> 0 Hz")
    if args.n_elements < 8:
        raise ConfigError("too few elements", key="--elements", value=args.n_elements, allowed=">= 8")
    if args.workers is not None and args.workers < 0:
        raise ConfigError("worker count must be 0 or more", key="--workers", value=args.workers)
    if source_kind(args.archive) == "archive":
        path = build_report(args.archive, args.out, point_x_m=args.point_x_m, estimator=args.estimator,
                            n_elements=args.n_elements, f_max_Hz=args.f_max_Hz, fit_model=not args.no_fit,
                            workers=args.workers)
    else:
        src = Path(args.archive)
        out = Path(args.out) if args.out else src.with_name(f"{src.stem}_report")
        path = build_source_report(src, out, band_Hz=check_band(args.band), geometry=args.geometry,
                                   time=time_options(args), x_m=parse_x_mm(args.x_mm), workers=args.workers)
    figures = re.findall(r'data-name="([^"]+)"', Path(path).read_text(encoding="utf-8"))
    if args.json:
        emit_json(args, {"report": str(path), "figures": figures})
    else:
        print(f"report: {path} ({len(figures)} figures, one self-contained file)")
    return 0
