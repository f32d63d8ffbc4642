"""``labstand fit``: update the FE model on an archive's FRFs, or on a table of natural frequencies."""

from __future__ import annotations

import argparse
import math
import sys

from labstand.cli.common import (add_band_option, add_command, check_band, checked_path, emit_json, finite_float,
                                 nonnegative_int, positive_int)
from labstand.errors import ConfigError
from labstand.filedigest import hash_archive_ahead

FREQUENCY_TABLE_PAPER = "paper"

FREE_HELP = (
    "comma-separated parameters to fit: tension, patch_position, patch_mass, patch_stiffness, kv_strip, "
    "kv_patch, kv_damping (both Kelvin-Voigt coefficients by one factor), air_damping, actuator, lead_wire "
    "(the bimorph's lead wires: a spring at the patch's centre, N/m). Default "
    "tension,patch_position,kv_damping,actuator; table fits: patch_position,patch_mass,lead_wire, and "
    "also tension_scale, tension_offset. What FRFs "
    "can tell apart: the actuator only as the product of the bimorph's moment per volt x the amplifier gain "
    "x the vibrometer's scale factor (an error in either calibration lands in 'actuator'); the tension "
    "together with the patch mass (their effects are nearly collinear, so free both only with a load-cell "
    "prior); the damping as Kelvin-Voigt of the patch (the bare strip's coefficient moves modal damping by "
    "well under 1 %% for a factor 2). A parameter the data cannot pin down to half its plausible span is "
    "reported as not identifiable and held at its start value, with that uncertainty carried into the "
    "others' error bars.")


def _float_list(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers, "fit", help="fit the FE model to an archive's FRFs or to a natural-frequency table",
        description="Identify the modes of an archive block (LSCF/LSFD) and update the FE model's free "
                    "parameters on its FRFs; or, with --frequencies, fit natural frequencies at several "
                    "tensions (CSV columns tension_N,mode,frequency_Hz; 'paper' = the paper's Table 2).")
    p.add_argument("archive", nargs="?", metavar="SOURCE",
                   help="session archive, or FRFs of this strip: a UFF/CSV/npz file (positions from its geometry or "
                        "--x-mm), or time data")
    p.add_argument("--frequencies", metavar="FILE.csv",
                   help=f"fit a frequency table instead of FRFs ('{FREQUENCY_TABLE_PAPER}' for Table 2)")
    p.add_argument("--free", default=None, help=FREE_HELP)
    add_band_option(p, "FRF fit band [Hz] (default 5 325)")
    p.add_argument("--block", default=None, help="archive block or UFF load case (default: the first)")
    p.add_argument("--x-mm", metavar="X1,X2,…", dest="x_mm", help="response positions [mm] when the source has none")
    p.add_argument("--tension", type=float, metavar="N", dest="tension_N",
                   help="nominal tension the fit starts from [N] (default: the archive's or the file's, else 10.5)")
    p.add_argument("--geometry", metavar="FILE.uff", help="UFF file with the nodes of a UFF FRF file")
    p.add_argument("--estimator", choices=("H1", "H2"), default="H1")
    p.add_argument("--tension-prior", default=None, metavar="loadcell|MEAN,STD",
                   help="Gaussian prior on tension [N]: the block's load-cell readings, or MEAN,STD")
    p.add_argument("--calibrate-on", type=_float_list, default=None, metavar="T[,T…]",
                   help="table fit: tensions [N] whose rows are fitted; the others are predicted")
    p.add_argument("--elements", type=positive_int, default=None,
                   help="model elements while fitting (FRF fit 128, frequency table 64)")
    p.add_argument("--method", choices=("direct",), default="direct",
                   help="model FRFs: exact direct FE FRFs (the only method; kept for old scripts)")
    add_frf_fit_options(p)
    p.add_argument("--air-density", type=_non_negative, default=None, metavar="KG_M3",
                   help="table fit: air around the model strip [kg/m^3] (default 1.2; 0: the strip in a vacuum)")
    p.set_defaults(func=cmd_fit)


#: Defaults of the FRF fit's options below (labstand.fit's own; literal here: building a parser imports no numpy).
FRF_FIT_DEFAULTS: dict[str, object] = {"exclude_points": (), "tension_model": "loadcell", "loss": "huber",
                                       "loss_scale": 3.0, "bootstrap": 200, "bootstrap_points_only": False,
                                       "no_identifiability": False, "no_chain_response": False,
                                       "jacobian": "analytic"}


def add_frf_fit_options(p, *, defaults: bool = True) -> None:
    """The FRF fit's options (points, tension model, robust loss, bootstrap, identifiability, Jacobian), the
    same grammar for ``labstand fit`` and ``labstand campaign --do fit``. ``defaults`` False leaves every one
    None unless given (the campaign tells what was given; its task fills in the fit's defaults)."""
    d = FRF_FIT_DEFAULTS if defaults else dict.fromkeys(FRF_FIT_DEFAULTS)
    p.add_argument("--exclude-points", type=_point_numbers, default=d["exclude_points"], metavar="N[,N…]",
                   help="leave these points out (1-based, as labstand run numbers them), e.g. 12,17")
    p.add_argument("--tension-model", choices=("loadcell", "readings", "drift", "block"), default=d["tension_model"],
                   help="tension of each point: fitted with its load-cell reading as prior (loadcell, default), "
                        "the readings as they are, one tension plus a fitted drift, or one tension for all")
    p.add_argument("--loss", choices=("huber", "soft_l1", "linear"), default=d["loss"],
                   help="robust loss on each point's RMS residual (default huber)")
    p.add_argument("--loss-scale", type=finite_float, default=d["loss_scale"], metavar="C",
                   help="a point beyond C x the median point's RMS residual is down-weighted (default 3)")
    p.add_argument("--bootstrap", type=nonnegative_int, default=d["bootstrap"], metavar="N",
                   help="bootstrap replicates over points and bursts for the 95 %% intervals (0: none; "
                        "default 200: ~0.1 s, reading the bursts ~0.4 s on the dry run)")
    p.add_argument("--bootstrap-points-only", action="store_true", default=d["bootstrap_points_only"],
                   help="archive: the bootstrap resamples points only and reads no raw burst (faster; with "
                        "~20 points its intervals are too narrow: see README, error bars)")
    p.add_argument("--no-identifiability", action="store_true", default=d["no_identifiability"],
                   help="fit every free parameter even when the data cannot pin it down")
    p.add_argument("--no-chain-response", action="store_true", default=d["no_chain_response"],
                   help="take the measurement chain as flat: fit no log-gain ~ f^2 and no delay common to every "
                        "point (by default both are fitted; a flat gain error is in 'actuator' either way)")
    p.add_argument("--jacobian", choices=("analytic", "fd"), default=d["jacobian"],
                   help="model sensitivities: analytic (default) or finite differences (slower; for comparison)")


def _point_numbers(text: str) -> tuple[int, ...]:
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        if not item.isdigit() or int(item) < 1:
            raise argparse.ArgumentTypeError(f"expected 1-based point numbers like 12,17, got {text!r}")
        out.append(int(item))
    return tuple(out)


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


def _nominal_design(args):
    """The design the fit starts from: StripDesign() with the command line's air (None: the default)."""
    if args.air_density is None:
        return None
    from labstand.model.design import StripDesign

    return StripDesign(air_density_kg_m3=args.air_density)


def _prior(text: str | None):
    from labstand.fit.update import TensionPrior

    if text is None or text.lower() == "none":
        return None
    if text == "loadcell":
        return "loadcell"
    values = _float_list(text)
    if len(values) != 2:
        raise ConfigError("tension prior must be 'loadcell' or MEAN,STD in newtons", key="--tension-prior",
                          value=text)
    return TensionPrior(values[0], values[1])


def _fmt_std(value: float, std: float) -> str:
    return f"{value:.6g} ± {std:.2g}" if math.isfinite(std) else f"{value:.6g} (exact fit, no std)"


def cmd_fit(args: argparse.Namespace) -> int:
    if args.frequencies:
        return _fit_table(args)
    if not args.archive:
        raise ConfigError("give a SOURCE (archive or FRF file) or --frequencies FILE.csv", key="SOURCE")
    if args.air_density is not None:
        raise ConfigError("--air-density applies to a frequency-table fit; an FRF fit starts from the "
                          "nominal design (air 1.2 kg/m^3)", key="--air-density", value=args.air_density,
                          allowed="--frequencies FILE.csv|paper")
    hash_archive_ahead(args.archive)  # beside the imports below, on the other core
    from labstand.fit.archive_fit import fit_archive
    from labstand.fit.update import DEFAULT_BAND_HZ, DEFAULT_ELEMENTS, DEFAULT_FREE

    from labstand.cli.identify import SOURCE_HELP, parse_x_mm
    from labstand.fit.archive_fit import fit_frf_set
    from labstand.io.frf_source import read_frf_source, source_kind

    checked_path(args.archive, key="SOURCE", what=SOURCE_HELP)
    band = check_band(args.band)
    if not args.loss_scale > 0:
        raise ConfigError("robust loss scale must be positive", key="--loss-scale", value=args.loss_scale,
                          allowed="> 0 (median point RMS residuals)")
    options = dict(free=args.free or DEFAULT_FREE, band_Hz=band or DEFAULT_BAND_HZ,
                   tension_prior=_prior(args.tension_prior), n_elements=args.elements or DEFAULT_ELEMENTS,
                   exclude_points=args.exclude_points, tension_model=args.tension_model, loss=args.loss,
                   loss_scale=args.loss_scale, bootstrap=args.bootstrap,
                   identifiability=not args.no_identifiability, jacobian=args.jacobian,
                   chain_response=not args.no_chain_response)
    x_m = parse_x_mm(args.x_mm)
    if source_kind(args.archive) == "archive" and x_m is None and args.tension_N is None:
        fit = fit_archive(args.archive, block=args.block, estimator=args.estimator,
                          resample_bursts=not args.bootstrap_points_only, **options)
    else:
        sets = read_frf_source(args.archive, blocks=[args.block] if args.block and source_kind(args.archive) ==
                               "archive" else None, estimator=args.estimator, geometry=args.geometry).sets
        chosen = [s for s in sets if args.block in (None, s.name)]
        if not chosen:
            raise ConfigError("no such block or load case", key="--block", value=args.block,
                              allowed=", ".join(s.name for s in sets))
        frf_set = chosen[0].with_positions(x_m) if x_m is not None else chosen[0]
        fit = fit_frf_set(frf_set, tension_N=args.tension_N, **options)
    if args.json:
        emit_json(args, fit.as_dict())
        return 0
    _print_archive_fit(fit)
    return 0


def _print_archive_fit(fit) -> None:
    r = fit.result
    for d in getattr(fit, "skipped_points", ()):
        print(f"labstand fit: skipped damaged point {d['point']} ({d['file']}): {d['reason']}", file=sys.stderr)
    print(f"fit of {fit.directory} {fit.block} (nominal {fit.tension_nominal_N:g} N; FRFs from "
          f"{fit.reference}, {fit.input_scale:g} PZT volts per FRF volt; {r.point_rms.size} points) "
          f"in {fit.elapsed_s:.2f} s")
    print(f"{'parameter':<24} {'value ± std':>26} {'model-form std':>14} {'95 % interval':>28} {'unit':<6} "
          f"{'start':>10}")
    for p in list(r.parameters) + ([r.drift] if r.drift is not None else []) + list(r.chain):
        if not p.identifiable:
            print(f"{p.name:<24} {p.value:>26.6g} {'':>14} {'':>28} {p.unit:<6} {p.initial:>10.4g}  {p.note}")
            continue
        lo, hi = p.interval_95
        interval = f"{lo:.6g} .. {hi:.6g}" if math.isfinite(lo) else "(no bootstrap)"
        flag = "  at bound" if p.at_bound else ""
        mf = f"{p.std_model_form:.2g}" if math.isfinite(p.std_model_form) else "-"
        print(f"{p.name:<24} {_fmt_std(p.value, p.std):>26} {mf:>14} {interval:>28} {p.unit:<6} "
              f"{p.initial:>10.4g}{flag}")
    tension = fit.tension_summary()
    if tension["loadcell_offset_N"] is not None:
        print(f"tension model {tension['model']}: block tension {tension['block_tension_N']:.5g} N, load cell reads "
              f"{tension['loadcell_offset_N']:+.4f} N against it; point offsets "
              f"{min(p.tension_offset_N for p in r.points):+.4f} .. {max(p.tension_offset_N for p in r.points):+.4f} N")
    if len(r.fitted_names) > 1:
        pairs = [(a, b, r.correlation[i, j]) for i, a in enumerate(r.fitted_names)
                 for j, b in enumerate(r.fitted_names) if j > i and abs(r.correlation[i, j]) >= 0.9]
        print(f"Fisher condition number {r.fisher_condition_number:.3g}"
              + "".join(f"; {a} and {b} correlated {c:+.2f}" for a, b, c in pairs))
    for number, why in fit.flagged_points:
        print(f"point {number} flagged by the scan: {why}")
    down = [p for p in r.points if p.downweighted]
    if down:
        print(f"down-weighted by the {r.loss} loss (RMS residual > {r.loss_scale:g} x the median point's): "
              + ", ".join(f"point {p.number} (RMS {p.rms:.3g}, weight {p.weight:.2f})" for p in down))
    if r.excluded_points:
        print("excluded: points " + ", ".join(str(n) for n in r.excluded_points))
    print(f"{'mode':>4} {'f meas [Hz]':>11} {'zeta meas [%]':>13} {'f model [Hz]':>12} {'zeta model [%]':>14} "
          f"{'error [%]':>9} {'MAC':>6}")
    for m in r.modes:
        print(f"{m.mode:>4} {m.frequency_Hz:>11.3f} {100 * m.damping_ratio:>13.3f} {m.model_frequency_Hz:>12.3f} "
              f"{100 * m.model_damping_ratio:>14.3f} {m.frequency_error_pct:>9.3f} {m.mac:>6.4f}")
    print(f"residual rms {r.residual_rms_initial:.3g} -> {r.residual_rms:.3g} (sigma {r.sigma:.3g}; "
          f"{r.n_lines} lines x {r.point_rms.size} points)"
          + ("; measured FRFs were sign-flipped" if r.polarity_flipped else ""))


def _print_table(result, title: str) -> None:
    print(title)
    for name, (value, std, unit) in result.parameters.items():
        print(f"  {name:<24} {_fmt_std(value, std):>28} {unit}")
    print(f"{'T [N]':>6} {'mode':>4} {'meas [Hz]':>9} {'model [Hz]':>10} {'error [%]':>9}  used for")
    for row in result.rows:
        print(f"{row.tension_N:>6g} {row.mode:>4} {row.frequency_Hz:>9.1f} {row.model_Hz:>10.2f} "
              f"{row.error_pct:>9.2f}  {'calibration' if row.calibration else 'prediction'}")
    pred = result.worst_error_pct("prediction")
    print(f"worst error: calibration {result.worst_error_pct('calibration'):.2f} %"
          + (f", prediction {pred:.2f} %" if math.isfinite(pred) else ""))


def _fit_table(args) -> int:
    from labstand.fit.frequencies import DEFAULT_FREE, fit_frequency_table, paper_table, read_frequency_csv
    from labstand.model.paper import PAPER_WORST_ERROR_PCT

    if args.frequencies != FREQUENCY_TABLE_PAPER:
        checked_path(args.frequencies, key="--frequencies", kind="file")
    entries = paper_table() if args.frequencies == FREQUENCY_TABLE_PAPER else read_frequency_csv(args.frequencies)
    free = args.free.split(",") if args.free else DEFAULT_FREE
    n_elements = args.elements or 64
    design = _nominal_design(args)
    result = fit_frequency_table(entries, free=free, calibrate_on=args.calibrate_on, n_elements=n_elements,
                                 design=design)
    if args.json:
        emit_json(args, result.as_dict(), command="fit.frequencies")
        return 0
    cal = ", ".join(f"{t:g}" for t in result.calibrate_on_N)
    air = result.design.air_density_kg_m3
    _print_table(result, f"frequency fit calibrated on {cal} N ({'vacuum' if air == 0 else f'air {air:g} kg/m^3'})")
    if args.calibrate_on is not None:
        # the second table: the same parameters calibrated on every tension, for comparison
        print()
        _print_table(fit_frequency_table(entries, free=free, n_elements=n_elements, design=design),
                     "frequency fit calibrated on all tensions")
    print(f"(the paper's own model: worst error {PAPER_WORST_ERROR_PCT:g} %)")
    return 0
