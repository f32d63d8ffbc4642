"""Commissioning a rig step by step: ``labstand jog``, ``labstand tare``, ``labstand burst``.

Each runs preflight first (every instrument identified and read; nothing moves), then opens only the
roles it needs and does only what its command line says: ``jog`` moves the stage, ``tare`` zeroes the
load cell (and with ``--write`` records the zero in the rig file), ``burst`` energizes the bimorph,
after asking. The order of a commissioning is in docs/COMMISSIONING.md.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from labstand.cli.common import add_command, add_visa_library_option, checked_path, emit_json, finite_float, positive_int


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, "jog", help="move the scan stage: home, to a position or by a step (with its limits)",
                    description="Preflight, then one stage move within the stage's limits; nothing else is "
                                "opened or energized.")
    p.add_argument("rig", metavar="RIG", help="rig file (TOML)")
    add_visa_library_option(p)
    move = p.add_mutually_exclusive_group(required=True)
    move.add_argument("--home", action="store_true", help="home the stage (then it reads x_at_zero_m)")
    move.add_argument("--to", type=finite_float, metavar="X_MM", help="move to this strip position [mm]")
    move.add_argument("--by", type=finite_float, metavar="DX_MM", help="move by this step [mm]")
    p.set_defaults(func=_jog)

    p = add_command(subparsers, "tare", help="zero the load cell, show the readings, optionally write the zero",
                    description="Preflight, then N readings, a tare and N readings again; with --write the new "
                                "zero goes into the rig file's [load_cell.calibration] zero_units. Slack the strip "
                                "first: a tare under load hides the tension.")
    p.add_argument("rig", metavar="RIG", help="rig file (TOML)")
    add_visa_library_option(p)
    p.add_argument("--readings", type=positive_int, default=10, metavar="N",
                   help="readings before and after the tare (10)")
    p.add_argument("--write", action="store_true",
                   help="write the new zero into the rig file (comments and layout are kept)")
    p.set_defaults(func=_tare)

    p = add_command(subparsers, "burst", help="one test measurement through the whole chain: traces, FRF, "
                                              "coherence, levels against ranges, a one-point archive",
                    description="Preflight, the voltage budget, then (after asking, unless --yes) the bursts of "
                                "one measurement at one point: a PNG of the time traces, FRF and coherence, a text "
                                "summary of the levels against the input ranges, the monitor check, over-range and "
                                "clipping, and a one-point archive in the normal format.")
    p.add_argument("rig", metavar="RIG", help="rig file (TOML)")
    add_visa_library_option(p)
    p.add_argument("--session", metavar="SESSION",
                   help="take the excitation, acquisition, quality gate and tension from this session file")
    p.add_argument("--x-mm", type=finite_float, metavar="X",
                   help="move the stage to this strip position first [mm] (default: measure where it is)")
    p.add_argument("--amplitude", type=finite_float, metavar="V",
                   help="chirp peak at the amplifier input [V] (default the session's, 0.5 V)")
    p.add_argument("--averages", type=positive_int, metavar="N",
                   help="bursts to fire (default the session's, 10; coherence needs 2 or more)")
    p.add_argument("--auto-range", action="store_true",
                   help="let trial bursts choose the vibrometer range first (default: measure at its range)")
    p.add_argument("--out", metavar="DIR", help="archive directory (default <output_dir>/<name>_burst_<UTC time>)")
    p.add_argument("--yes", action="store_true", help="do not ask before energizing the bimorph")
    p.set_defaults(func=_burst)


def _preflight(args: argparse.Namespace) -> None:
    """Every instrument identified and read before anything moves; InstrumentError naming the failures."""
    from labstand.errors import InstrumentError
    from labstand.rig.preflight import preflight

    entries = preflight(args.rig, allowed_visa_libraries=args.allow_visa_library)
    failed = [e for e in entries if not e.ok]
    if failed:
        raise InstrumentError("preflight failed, nothing was moved or energized: "
                              + "; ".join(f"{e.role} ({e.driver}): {e.error}" for e in failed)
                              + f" (details: labstand preflight {args.rig})")
    if not args.json:
        print(f"preflight: {len(entries)} instruments identified ("
              + ", ".join(f"{e.role} {e.driver}" for e in entries) + ")")


def _jog(args: argparse.Namespace) -> int:
    from labstand.errors import SafetyLimitError
    from labstand.rig import Rig

    checked_path(args.rig, key="RIG", kind="file")
    _preflight(args)
    with Rig.open(args.rig, roles=["scan_stage"], allowed_visa_libraries=args.allow_visa_library) as rig:
        stage = rig.scan_stage
        lo, hi = (float(v) for v in stage.limits_m)
        start = float(stage.position_m())
        target = None if args.home else (args.to * 1e-3 if args.to is not None else start + args.by * 1e-3)
        if target is not None and not lo <= target <= hi:
            raise SafetyLimitError(f"x = {target * 1e3:.3f} mm is outside the stage limits "
                                   f"[{lo * 1e3:.3f}, {hi * 1e3:.3f}] mm; nothing was moved")
        if target is None:
            stage.home()
        else:
            stage.move_to(target)
        end = float(stage.position_m())
    move = "home" if args.home else ("to" if args.to is not None else "by")
    if args.json:
        emit_json(args, {"rig": str(args.rig), "move": move, "start_x_m": start, "target_x_m": target,
                         "x_m": end, "limits_m": [lo, hi]})
        return 0
    print(f"scan stage {'homed' if args.home else 'moved'}: {start * 1e3:.3f} mm -> {end * 1e3:.3f} mm "
          f"(limits {lo * 1e3:.3f} .. {hi * 1e3:.3f} mm)")
    if args.home:
        print("  the homed stage reads [scan_stage] x_at_zero_m; if the laser spot is not there, measure its distance "
              "from the left grip and set x_at_zero_m to it (docs/COMMISSIONING.md)")
    return 0


def _stats(values: list[float]) -> tuple[float, float]:
    import statistics

    return statistics.fmean(values), (statistics.stdev(values) if len(values) > 1 else 0.0)


def _tare(args: argparse.Namespace) -> int:
    from labstand.errors import ConfigError
    from labstand.rig import Rig

    checked_path(args.rig, key="RIG", kind="file")
    _preflight(args)
    with Rig.open(args.rig, roles=["load_cell"], allowed_visa_libraries=args.allow_visa_library) as rig:
        cell = rig.load_cell
        previous_zero = cell.read_state().get("zero_units")
        before = [float(cell.read_tension_N()) for _ in range(args.readings)]
        cell.tare()
        after = [float(cell.read_tension_N()) for _ in range(args.readings)]
        zero = cell.read_state().get("zero_units")
    written = False
    if args.write:
        if zero is None:
            raise ConfigError("this load cell's backend does not report its zero (zero_units), so it cannot be "
                              "written", file=str(args.rig), key="load_cell.calibration.zero_units")
        from labstand.rig.calibration import set_rig_value

        set_rig_value(args.rig, ("load_cell", "calibration"), "zero_units", float(zero))
        written = True
    (b_mean, b_std), (a_mean, a_std) = _stats(before), _stats(after)
    if args.json:
        emit_json(args, {"rig": str(args.rig), "readings": args.readings, "before_mean_N": b_mean,
                         "before_std_N": b_std, "after_mean_N": a_mean, "after_std_N": a_std,
                         "previous_zero_units": previous_zero, "zero_units": zero, "written": written})
        return 0
    print(f"load cell before tare: {b_mean:.4f} N (std {b_std:.4f} N, {args.readings} readings)")
    print(f"load cell after tare:  {a_mean:.4f} N (std {a_std:.4f} N)")
    print(f"zero: {_fmt(zero)} meter units (was {_fmt(previous_zero)})"
          + (f"; written to {args.rig} [load_cell.calibration] zero_units" if written
             else "; not written (--write records it in the rig file)"))
    return 0


def _fmt(value: Any) -> str:
    return "unknown" if value is None else f"{float(value):.6g}"


def _ask(question: str) -> bool:
    """The operator's yes; refused without a terminal to ask on."""
    from labstand.errors import ConfigError

    if not sys.stdin or not sys.stdin.isatty():
        raise ConfigError("cannot ask before energizing: no terminal (stdin is not a tty)", key="--yes",
                          allowed="--yes to energize without asking")
    # the question and the prompt on stderr: stdout carries only the result (one JSON object under --json)
    sys.stderr.write(f"about to energize: {question}\ncontinue? [y/N] ")
    sys.stderr.flush()
    answer = sys.stdin.readline()
    return answer.strip().lower() in ("y", "yes")


def _burst(args: argparse.Namespace) -> int:
    from labstand.scan.burst import commission_burst
    from labstand.scan.session import load_session

    checked_path(args.rig, key="RIG", kind="file")
    if args.session:
        checked_path(args.session, key="--session", kind="file")
    if args.out:
        checked_path(args.out, key="--out", must_exist=False, kind="dir")
    session = load_session(args.session) if args.session else None
    _preflight(args)
    result = commission_burst(args.rig, session=session, x_m=None if args.x_mm is None else args.x_mm * 1e-3,
                              amplitude_V=args.amplitude, averages=args.averages, auto_range_first=args.auto_range,
                              out=args.out, confirm=(lambda text: True) if args.yes else _ask,
                              allowed_visa_libraries=args.allow_visa_library)
    from labstand.report.burst import burst_figure  # matplotlib only once the measurement is safe on disk

    burst_figure(result, result.figure)
    if args.json:
        emit_json(args, {"monitor_ok": result.monitor_ok, "overrange": result.overrange,
                         "clipped": list(result.clipped), "peak_velocity_m_s": result.peak_velocity_m_s,
                         "png": str(result.figure), "archive": str(result.archive), "x_m": result.x_m,
                         "status": result.record.status, "reason": result.record.reason,
                         "peak_drive_V": result.budget.peak_input_V, "peak_bimorph_V": result.budget.peak_output_V,
                         "levels": [{"channel": lv.name, "unit": lv.unit, "peak": lv.peak,
                                     "full_scale": lv.full_scale, "clipped": lv.clipped} for lv in result.levels]})
    else:
        print(result.summary())
        print(f"figure {result.figure}")
    return 0
