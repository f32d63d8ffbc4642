"""``labstand identify SOURCE``: modal parameters of any FRF source (archive, UFF/CSV/npz FRFs, time data)."""

from __future__ import annotations

import argparse

from labstand.cli.common import add_band_option, add_command, check_band, checked_path, emit_json, positive_int
from labstand.filedigest import hash_archive_ahead

SOURCE_HELP = ("a labstand session archive (a folder with session.json), a .uff/.unv file of FRFs (58 type 4) or time histories, a .csv of FRFs or of "
               "time records, a .npz from `labstand reprocess --out`, or .npy time records")


def add_source_options(parser: argparse.ArgumentParser) -> None:
    """The options every command that reads an FRF source takes (identify, report, fit, reprocess)."""
    parser.add_argument("--block", action="append", metavar="NAME", help="archive block(s) (default all with points)")
    parser.add_argument("--geometry", metavar="FILE.uff", help="UFF file with the nodes (15/2411) of a UFF FRF file")
    parser.add_argument("--drive-channel", type=int, metavar="I",
                        help="time data without a drive: the channel that holds the excitation")
    parser.add_argument("--window", default=None,
                        help="time data: rectangular (default for records), hann (default for one continuous "
                             "record cut into Welch segments), exponential:END, force:FRACTION")
    parser.add_argument("--nperseg", type=positive_int, metavar="N",
                        help="time data: Welch segment length (default for one record: ~1/8 of it, 50 %% overlap)")


def time_options(args: argparse.Namespace):
    from labstand.io.frf_source import TimeOptions

    return TimeOptions(estimator=getattr(args, "estimator", "H1"), window=args.window,
                       averages=getattr(args, "averages", None), drive_channel=args.drive_channel,
                       nperseg=args.nperseg)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = add_command(
        subparsers, "identify", help="modal parameters (LSCF + LSFD) of an archive, UFF/CSV/npz FRFs or time data",
        description="Identify natural frequencies, damping ratios, complexity and mode shapes: LSCF poles over "
                    "model orders 2..N with a stabilization chart, poles stable in frequency and participation "
                    "and backed by a resonance peak, LSFD residues. A damping ratio whose half-power bandwidth is "
                    "narrower than the line spacing is reported as not resolved, with the bound the data allow.")
    parser.add_argument("source", metavar="SOURCE", help=SOURCE_HELP)
    add_band_option(parser, "band to fit [Hz] (default: archives the gate band within the anti-alias low-pass; "
                            "time data the band the drive excites; files the lines with coherence)")
    parser.add_argument("--order", type=positive_int, metavar="N",
                        help="highest LSCF model order (default from the peaks in the band, at least 40)")
    parser.add_argument("--modes", type=positive_int, metavar="K",
                        help="keep the K modes that stand highest in the mode indicator")
    parser.add_argument("--estimator", choices=("H1", "H2"), default="H1")
    parser.add_argument("--x-mm", metavar="X1,X2,…", dest="x_mm",
                        help="response positions [mm] when the source has no geometry")
    add_source_options(parser)
    parser.set_defaults(func=cmd_identify)


def parse_x_mm(text: str | None) -> list[float] | None:
    from labstand.errors import ConfigError

    if text is None:
        return None
    try:
        values = [1e-3 * float(v) for v in text.replace(";", ",").split(",") if v.strip()]
    except ValueError:
        raise ConfigError("positions must be comma-separated numbers in mm", key="--x-mm", value=text) from None
    if not values:
        raise ConfigError("no position given", key="--x-mm", value=text, allowed="e.g. --x-mm 10.4,20.8,31.1")
    return values


def cmd_identify(args: argparse.Namespace) -> int:
    hash_archive_ahead(args.source)  # beside the imports below, on the other core
    from labstand.fit.identify import identify_source

    checked_path(args.source, key="SOURCE", what=SOURCE_HELP)
    if args.geometry:
        checked_path(args.geometry, key="--geometry", kind="file")
    result = identify_source(args.source, band_Hz=check_band(args.band), order=args.order, n_modes=args.modes,
                             blocks=args.block, estimator=args.estimator, geometry=args.geometry,
                             time=time_options(args), x_m=parse_x_mm(args.x_mm))
    if args.json:
        emit_json(args, result.as_dict())
        return 0
    print(f"{args.source} ({result.source.kind})")
    for note in result.source.notes:
        print(f"  {note}")
    for ident in result.sets:
        s = ident.frf_set
        print(f"{s.name}: {s.n_responses} response(s), {s.quantity} [{s.unit_text}], {s.df_Hz:.4g} Hz lines; "
              f"band {ident.band_Hz[0]:g}-{ident.band_Hz[1]:g} Hz, LSCF orders 2..{ident.order}: "
              f"{len(ident.modes)} mode(s)")
        print(f"  {'mode':>4} {'f [Hz]':>10} {'zeta [%]':>26} {'complexity':>10}")
        for k, m in enumerate(ident.modes, start=1):
            print(f"  {k:>4} {m.frequency_Hz:>10.3f} {m.damping_text():>26} {m.complexity:>10.3f}")
        if any(not m.damping_resolved for m in ident.modes):
            print(f"  (not resolved: the half-power bandwidth 2 zeta f is narrower than the {s.df_Hz:.4g} Hz line "
                  "spacing; the bound is df / 2f)")
    return 0
