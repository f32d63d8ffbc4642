"""``labstand campaign`` (one analysis over many sources, on Dask) and ``labstand study`` (Monte-Carlo design
studies on fitted parameters). Nothing of numpy, pandas or Dask is imported until a command runs."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from labstand.cli.common import (add_band_option, add_command, check_band, checked_path, emit_json, finite_float,
                                 positive_int)
from labstand.cli.fit import add_frf_fit_options
from labstand.errors import ConfigError

TASK_NAMES = ("identify", "fit", "reprocess")
#: Which task each task-specific option belongs to (the common ones: --band, --estimator).
TASK_OPTIONS: dict[str, tuple[str, ...]] = {
    "free": ("fit",), "tension_prior": ("fit",), "elements": ("fit",), "method": ("fit",), "bootstrap": ("fit",),
    "tension_N": ("fit",), "exclude_points": ("fit",), "tension_model": ("fit",), "loss": ("fit",),
    "loss_scale": ("fit",), "no_identifiability": ("fit",), "jacobian": ("fit",), "no_chain_response": ("fit",),
    "bootstrap_points_only": ("fit",),
    "x_mm": ("fit", "identify"), "order": ("identify",), "modes": ("identify",),
    "window": ("identify", "reprocess"), "averages": ("identify", "reprocess"),
    "drive_channel": ("identify", "reprocess"), "nperseg": ("identify", "reprocess"), "frf_dir": ("reprocess",),
}
MAX_ROWS_SHOWN = 40


def _engine_options(p: argparse.ArgumentParser) -> None:
    group = p.add_argument_group("engine (default: a LocalCluster with one worker process per core)")
    exclusive = group.add_mutually_exclusive_group()
    exclusive.add_argument("--workers", type=positive_int, metavar="N",
                           help="N worker processes on this machine (1 thread each); 1 = serially, without Dask")
    exclusive.add_argument("--scheduler", metavar="ADDR",
                           help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (its workers must see the "
                                "sources at the same paths: shared storage)")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers, "campaign", help="one analysis over many archives or data files, in parallel (Dask), one table",
        description="Run identify, fit or reprocess on every source: archives, FRF/time-data files, folders "
                    "holding them or glob patterns. Each source is one task; the table (one row per source x "
                    "block) is written as results arrive, and re-running with the same --out does only the "
                    "sources not in it yet. A failing source is a row with its error.")
    p.add_argument("sources", nargs="+", metavar="SOURCES", help="archives, files, folders or glob patterns")
    p.add_argument("--do", dest="task", choices=TASK_NAMES, required=True, help="the analysis of each source")
    p.add_argument("--out", metavar="TABLE",
                   help="result table, .parquet (needs pyarrow) or .csv (default campaign_<task>.parquet, .csv "
                        "without pyarrow, in the current folder)")
    p.add_argument("--retry-failed", action="store_true", help="run again the sources whose rows in --out failed")
    _engine_options(p)
    opts = p.add_argument_group("analysis options (as in labstand fit / identify / reprocess)")
    add_band_option(opts, "band [Hz] (default as the command: fit 5 325; identify and reprocess the gate band)")
    opts.add_argument("--estimator", choices=("H1", "H2"), default="H1")
    opts.add_argument("--free", default=None, help="fit: comma-separated parameters (labstand fit --help)")
    opts.add_argument("--tension-prior", default=None, metavar="loadcell|MEAN,STD", help="fit: prior on tension [N]")
    opts.add_argument("--tension", type=finite_float, default=None, dest="tension_N", metavar="N",
                      help="fit: nominal tension to start from [N] (default: each source's own)")
    opts.add_argument("--elements", type=positive_int, default=None, help="fit: model elements (128)")
    opts.add_argument("--method", choices=("direct",), default=None, help="fit: model FRF method (direct, the only one)")
    opts.add_argument("--x-mm", metavar="X1,X2,…", dest="x_mm", default=None,
                      help="fit/identify: response positions [mm] of sources without geometry (the same for all)")
    opts.add_argument("--order", type=positive_int, default=None, help="identify: highest LSCF model order")
    opts.add_argument("--modes", type=positive_int, default=None, help="identify: keep the K strongest modes")
    opts.add_argument("--window", default=None, help="identify/reprocess of time data: window")
    opts.add_argument("--averages", type=positive_int, default=None, help="identify/reprocess: first N bursts")
    opts.add_argument("--drive-channel", type=int, default=None, help="identify/reprocess: drive channel of UFF data")
    opts.add_argument("--nperseg", type=positive_int, default=None, help="identify/reprocess: Welch segment length")
    opts.add_argument("--frf-dir", metavar="DIR", default=None,
                      help="reprocess: write each source's FRFs there as .npz (a folder every worker can write)")
    add_frf_fit_options(p.add_argument_group("fit: the FRF fit of every block (as labstand fit; the same for all "
                                             "sources)"), defaults=False)
    p.set_defaults(func=cmd_campaign)

    s = add_command(
        subparsers, "study", help="Monte-Carlo robustness of the LQR design or the sensor choice to fitted parameters",
        description="Draw N strips from what fits say (their intervals; a campaign table mixes its fits) or from "
                    "given distributions, design once on the nominal model and judge that design on every "
                    "sampled plant: closed-loop stability and margin, settling time, peak voltage, spillover "
                    "(lqr), or where the nominal best sensor point ranks (sensors). Seeded; a table and a figure.")
    s.add_argument("study", choices=("lqr", "sensors"), metavar="STUDY", help="lqr or sensors")
    s.add_argument("--samples", type=positive_int, required=True, metavar="N", help="sampled plants")
    s.add_argument("--from-fit", metavar="TABLE|ARCHIVE|FIT.json",
                   help="a campaign fit table, an archive (fitted first) or a `labstand fit --json` file")
    s.add_argument("--param", action="append", default=[], metavar="NAME=KIND:A[,B]",
                   help="a distribution (normal:MEAN,STD, lognormal:MEDIAN,SIGMA, uniform:LO,HI, fixed:V), "
                        "replacing the fit's for NAME; repeatable")
    s.add_argument("--seed", type=int, default=0, help="seed of the draws (0)")
    s.add_argument("--redesign", action="store_true", help="lqr: also design on every sampled plant and judge that")
    design = s.add_argument_group("design (defaults as labstand lqr)")
    design.add_argument("--q1", type=finite_float, default=None, help="strain-energy weight (100)")
    design.add_argument("--q2", type=finite_float, default=None, help="kinetic-energy weight (1)")
    design.add_argument("--r", type=finite_float, default=None, help="voltage weight [1/V^2] (0.01)")
    design.add_argument("--modes", type=positive_int, default=None, help="modes in the design model (10)")
    design.add_argument("--actuator-scale", type=finite_float, default=None,
                        help="factor on the (fitted) actuator, e.g. 1e4 for a controller with authority (1)")
    design.add_argument("--tension", type=finite_float, default=None,
                        help="base tension [N] when tension is not sampled (default: the fits' nominal, 10.5)")
    design.add_argument("--elements", type=positive_int, default=None, help="elements of the full model (64)")
    design.add_argument("--record", type=finite_float, default=None, help="simulated record [s] (6)")
    design.add_argument("--rank-modes", type=positive_int, default=None, help="sensors: modes ranked (3)")
    s.add_argument("--chunk", type=positive_int, default=None, help="samples per task (default: spread 4 per worker)")
    s.add_argument("--out", metavar="TABLE", help="samples table, .parquet or .csv (default study_<STUDY>.parquet)")
    s.add_argument("--figure", metavar="PNG", help="report figure (default: the table's name with .png)")
    s.add_argument("--no-figure", action="store_true", help="do not draw the figure")
    _engine_options(s)
    s.set_defaults(func=cmd_study)


# ------------------------------------------------------------------------------------------------ campaign

def _task(args: argparse.Namespace):
    from labstand.campaign.tasks import task_named

    for option, tasks in TASK_OPTIONS.items():
        if getattr(args, option) is not None and args.task not in tasks:
            flag = {"tension_N": "--tension"}.get(option, "--" + option.replace("_", "-"))
            raise ConfigError(f"{flag} does not apply to --do {args.task}", key=flag,
                              allowed=f"--do {' or '.join(tasks)}")
    band = check_band(args.band)
    from labstand.cli.identify import parse_x_mm

    x_m = parse_x_mm(args.x_mm)
    if args.task == "fit":
        from labstand.cli.fit import _prior
        prior = _prior(args.tension_prior)
        if prior is not None and prior != "loadcell":
            prior = (prior.mean_N, prior.std_N)
        fit = {"exclude_points": args.exclude_points, "tension_model": args.tension_model, "loss": args.loss,
               "loss_scale": args.loss_scale, "jacobian": args.jacobian,
               **{key: None if getattr(args, flag) is None else not getattr(args, flag)
                  for key, flag in (("identifiability", "no_identifiability"), ("chain_response", "no_chain_response"),
                                    ("resample_bursts", "bootstrap_points_only"))}}
        return task_named("fit", free=args.free, band_Hz=band, estimator=args.estimator, tension_prior=prior,
                          n_elements=args.elements, method=args.method or "direct", bootstrap=args.bootstrap,
                          x_m=x_m, tension_N=args.tension_N, **{k: v for k, v in fit.items() if v is not None})
    time = {k: getattr(args, k) for k in ("window", "averages", "drive_channel", "nperseg")}
    if args.task == "identify":
        return task_named("identify", band_Hz=band, order=args.order, n_modes=args.modes, estimator=args.estimator,
                          x_m=x_m, **time)
    if args.frf_dir is not None:
        checked_path(args.frf_dir, key="--frf-dir", kind="dir")
    return task_named("reprocess", band_Hz=band, estimator=args.estimator, frf_dir=args.frf_dir, **time)


def _cell(value: Any, fmt: str = ".6g") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return format(value, fmt) if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)


def _row_text(task, row: dict[str, Any]) -> str:
    """The few numbers of a row worth a glance."""
    if row.get("status") != "ok":
        return row.get("error", "")
    if task.name == "fit":
        return "  ".join(f"{n} {_cell(row.get(n))} ± {_cell(row.get(n + '_std'), '.2g')}" for n in task.free)
    if task.name == "identify":
        k = int(row.get("n_modes") or 0)
        return "modes " + ", ".join(f"{_cell(row.get(f'mode{i}_frequency_Hz'), '.2f')} Hz" for i in range(1, k + 1))
    return (f"{_cell(row.get('n_frfs'))} FRFs, {_cell(row.get('df_Hz'))} Hz lines, lowest coherence "
            f"{_cell(row.get('coherence_min'), '.3f')}, peaks {row.get('peaks_Hz')} Hz")


def cmd_campaign(args: argparse.Namespace) -> int:
    from labstand.campaign.runner import execute
    from labstand.campaign.table import clean_records, default_table, table_format

    task = _task(args)
    out = Path(args.out) if args.out else default_table(task.name)
    checked_path(str(out), key="--out", must_exist=False, kind="file")
    table_format(out)

    def announce(text: str) -> None:
        if not args.quiet:
            print(f"labstand campaign {text}", file=sys.stderr)

    outcome = execute(args.sources, task, workers=args.workers, scheduler=args.scheduler, out=out,
                      retry_failed=args.retry_failed, progress=not args.quiet, announce=announce)
    mine = set(outcome.sources)
    table = outcome.table[outcome.table["source"].isin(mine)]
    records = clean_records(table)
    failed_rows = [r for r in records if r.get("status") != "ok"]
    if args.json:
        emit_json(args, {"task": task.name, "options": task.options(), "out": str(out),
                         "format": table_format(out), "engine": outcome.engine, "sources": len(outcome.sources),
                         "ran": len(outcome.ran), "skipped": len(outcome.skipped),
                         "ok_rows": len(records) - len(failed_rows), "failed_rows": len(failed_rows),
                         "elapsed_s": outcome.elapsed_s, "rows": records})
        return 0
    ran = f"{len(outcome.ran)} run on {outcome.engine}" if outcome.ran else "nothing left to run"
    print(f"{task.name} of {len(outcome.sources)} source(s) in {outcome.elapsed_s:.1f} s: {ran}, "
          f"{len(outcome.skipped)} finished before; {len(records) - len(failed_rows)} row(s) ok, "
          f"{len(failed_rows)} failed")
    width = max((len(Path(r["source"]).name) for r in records), default=6)
    for r in records[:MAX_ROWS_SHOWN]:
        print(f"  {Path(r['source']).name:<{width}} {r.get('block') or '-':<9} {r.get('status'):<6} {_row_text(task, r)}")
    if len(records) > MAX_ROWS_SHOWN:
        print(f"  ... {len(records) - MAX_ROWS_SHOWN} more row(s) in the table")
    for r in failed_rows:
        print(f"failed: {r['source']}{' block ' + r['block'] if r.get('block') else ''}: {r.get('error_type')}: "
              f"{r.get('error')}")
    print(f"table: {out} ({len(outcome.table)} rows)")
    return 0


# --------------------------------------------------------------------------------------------------- study

def _config(args: argparse.Namespace, tension_N: float):
    from dataclasses import replace

    from labstand.control.lqr import LqrWeights
    from labstand.control.study import StudyConfig

    base = StudyConfig()
    w = base.weights
    weights = LqrWeights(q1=w.q1 if args.q1 is None else args.q1, q2=w.q2 if args.q2 is None else args.q2,
                         r=w.r if args.r is None else args.r)
    given = {"n_modes": args.modes, "actuator_scale": args.actuator_scale, "n_elements": args.elements,
             "t_end_s": args.record, "rank_modes": args.rank_modes}
    return replace(base, weights=weights, tension_N=tension_N, **{k: v for k, v in given.items() if v is not None})


def _pct(block: dict[str, Any] | None, unit: str, fmt: str = ".4g") -> str:
    if not block or block.get("p50") is None:
        return "-"
    return f"{block['p50']:{fmt}} {unit} (5-95 %: {block['p5']:{fmt}} .. {block['p95']:{fmt}})"


def _print_study(outcome, table_path: Path, figure: Path | None) -> None:
    s = outcome.summary
    nominal = ", ".join(f"{k} {v:.6g}" for k, v in outcome.nominal.values.items())
    print(f"{outcome.study} study: {s['samples']} sampled plants ({s['failed']} failed) in {outcome.elapsed_s:.1f} s "
          f"on {outcome.engine}: {outcome.evaluations_per_s:.3g} evaluations/s")
    print(f"nominal: {nominal or 'StripDesign defaults'} at {outcome.nominal.config.tension_N:g} N base tension, "
          f"actuator x{outcome.nominal.config.actuator_scale:g}")
    if outcome.study == "lqr":
        frac = s["stable_fraction"]
        print(f"closed loop stable on {'-' if frac is None else f'{100 * frac:.1f} %'} of the plants")
        print(f"  stability margin  {_pct(s['stability_margin_1_s'], '1/s')}")
        print(f"  settling time     {_pct(s['settling_time_s'], 's')}")
        print(f"  peak voltage      {_pct(s['peak_voltage_V'], 'V')}")
        print(f"  spillover: least damping change of the unmodelled modes {_pct(s['spillover_damping_change_min'], '')}")
        if "redesign" in s:
            r = s["redesign"]
            print(f"re-designed per plant: stable {100 * r['stable_fraction']:.1f} %, settling "
                  f"{_pct(r['settling_time_s'], 's')}, peak {_pct(r['peak_voltage_V'], 'V')}")
    else:
        frac = s["nominal_best_still_best_fraction"]
        print(f"nominal best sensor point {s['nominal_best_point']}: still the best on "
              f"{'-' if frac is None else f'{100 * frac:.1f} %'} of the plants; its rank {_pct(s['nominal_best_rank'], '', 'g')}; "
              f"its score / the best {_pct(s['nominal_best_score_ratio'], '')}")
        print("best point on the sampled plants (point: count): "
              + ", ".join(f"{p}: {n}" for p, n in s["best_point_counts"].items()))
    print(f"table: {table_path}" + (f"; figure: {figure}" if figure else ""))


def cmd_study(args: argparse.Namespace) -> int:
    from labstand.campaign.study import nominal_tension, prior_from_fit, run_study, write_outputs
    from labstand.campaign.table import clean_records, default_table, table_format
    from labstand.control.montecarlo import ParameterPrior, parse_distribution

    if args.redesign and args.study != "lqr":
        raise ConfigError("--redesign applies to the lqr study", key="--redesign", allowed="labstand study lqr")
    out = Path(args.out) if args.out else default_table(args.study, prefix="study")
    checked_path(str(out), key="--out", must_exist=False, kind="file")
    table_format(out)
    figure = None if args.no_figure else Path(args.figure) if args.figure else out.with_suffix(".png")
    if figure is not None:
        checked_path(str(figure), key="--figure", must_exist=False, kind="file")
    fit = None
    if args.from_fit:
        checked_path(args.from_fit, key="--from-fit")
        fit = prior_from_fit(args.from_fit)
    prior = ParameterPrior(components=fit.components if fit else (),
                           overrides=tuple(parse_distribution(t) for t in args.param))
    config = _config(args, nominal_tension(fit, args.tension))
    outcome = run_study(args.study, prior, config, samples=args.samples, seed=args.seed, redesign=args.redesign,
                        chunk=args.chunk, workers=args.workers, scheduler=args.scheduler, progress=not args.quiet)
    write_outputs(outcome, out, figure)
    if args.json:
        emit_json(args, {"study": args.study, "samples": args.samples, "seed": args.seed,
                         "from_fit": args.from_fit, "fits": len(fit.components) if fit else 0,
                         "distributions": [d.text() for d in prior.overrides],
                         "nominal": outcome.nominal.values, "tension_N": config.tension_N,
                         "actuator_scale": config.actuator_scale, "engine": outcome.engine,
                         "elapsed_s": outcome.elapsed_s, "evaluations_per_s": outcome.evaluations_per_s,
                         "summary": outcome.summary, "out": str(out), "figure": None if figure is None else str(figure),
                         "rows": clean_records(outcome.table)})
        return 0
    _print_study(outcome, out, figure)
    return 0
