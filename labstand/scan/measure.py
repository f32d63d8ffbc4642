"""One scan point: move, settle, auto-range, bursts, FRF, quality gate, re-measure.

The per-point state machine::

    move -> settle -> [auto-range -> attempt -> gate] x (1 .. K+1) -> PointRecord

An attempt reads the tension, fires ``averages`` bursts (each: arm -> acquire with the source fired by
the DAQ -> wait done), reads the tension again, computes H1/H2/coherence from the *measured* drive (the
amplifier monitor scaled back to amplifier-input volts, never the commanded waveform) and applies the
quality gate. A rejected attempt is measured again (after re-ranging if it over-ranged) up to
``quality.max_retries`` times. Status: ``ok`` (first attempt passed), ``retried`` (a later one passed),
``failed`` (none passed; the reason is the last rejection). Instrument errors are not retried: they
propagate so the session stops with the drive at 0 V and can be resumed.

Block consistency: a point whose tension (the mean of its two readings) departs from the running
median of the block's last :data:`RUNNING_MEDIAN_POINTS` points by more than
``quality.max_tension_departure_N`` is rejected and re-measured. If it still departs and passes
everything else, it is kept (its FRF is good, at its own tension) with the reason ``flagged: ...``
and the quality metric ``tension_consistent = False``, which ``labstand fit`` reports.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from labstand.archive.records import Attempt, BurstData, FrfData, PointRecord, utc_now
from labstand.errors import InstrumentError
from labstand.hal.records import BurstRecord, finite_reading
from labstand.scan.capabilities import SettleClock
from labstand.scan.interrupt import checkpoint
from labstand.scan.plan import ScanPlan
from labstand.signals.analog import LowPassSpec, discretise_low_pass
from labstand.signals.frf import estimate_frf

log = logging.getLogger(__name__)

#: Down-range only when the larger signal would still use at most this fraction of the input range.
_DOWNRANGE_HEADROOM = 0.5
#: Consider down-ranging when the velocity uses less than this fraction of the input range.
_DOWNRANGE_BELOW = 0.1
#: The block-consistency check compares a point with the median of this many previous points (fewer
#: at the start of a block; none before the second point): a slip stands out, slow creep does not.
RUNNING_MEDIAN_POINTS = 5
#: Prefix of the reason of a point kept although it failed only the block-consistency check.
FLAGGED = "flagged: "


@dataclass(frozen=True)
class BurstSet:
    """The bursts of one attempt, converted: drive command, monitor, velocity, flags."""

    drive_command_V: np.ndarray
    drive_monitor_V: np.ndarray
    velocity_m_s: np.ndarray
    overrange: tuple[bool, ...]
    clipped_channels: tuple[str, ...]
    monitor_errors: tuple[float, ...]
    monitor_ok: bool
    monitor_gain_estimate: float


def fire_burst(rig: Any, plan: ScanPlan) -> BurstRecord:
    """One synchronized burst: arm the source, acquire with the source fired once inputs are armed.

    The waveform must already be loaded into ``rig.chirp_source``.
    """
    checkpoint()  # a Ctrl-C stops here, between bursts, with the drive at 0 V
    acq = plan.acquisition
    timeout_s = acq.record_s + acq.timeout_margin_s
    source = rig.chirp_source
    source.arm()
    record = rig.daq.acquire(acq.n_samples, acq.fs_Hz, fire=source.fire, timeout_s=timeout_s)
    source.wait_done(timeout_s)
    if record.n_samples != acq.n_samples:
        raise InstrumentError(f"acquired {record.n_samples} samples, asked {acq.n_samples}", instrument="daq")
    return record


def _velocity_usage(record: BurstRecord) -> float:
    channel = record["velocity"]
    full = max(abs(channel.range[0]), abs(channel.range[1]))
    return float(np.max(np.abs(channel.samples))) / full if full > 0 else 0.0


def _range(value: Any) -> float:
    return finite_reading(value, role="vibrometer", quantity="velocity range", positive=True)


def _tension(rig: Any) -> float:
    return finite_reading(rig.load_cell.read_tension_N(), role="load_cell", quantity="tension reading")


def auto_range(rig: Any, plan: ScanPlan) -> tuple[float, int]:
    """Pick the vibrometer range for this point from trial bursts.

    Goes to the next coarser range while the controller reports over-range or the velocity input
    clips; goes finer (once, never back and forth) when the signal uses under 10 % of the input and the
    finer range would keep it under 50 %. Returns (sensitivity m/s per V in use, trial bursts fired).
    """
    vib = rig.vibrometer
    ranges = sorted(finite_reading(r, role="vibrometer", quantity="available range", positive=True)
                    for r in vib.available_ranges())
    current = _range(vib.get_range())
    went_coarser = False
    bursts = 0
    for _ in range(2 * len(ranges) + 1):
        record = fire_burst(rig, plan)
        bursts += 1
        over = bool(vib.overrange()) or record["velocity"].clipped
        if over:
            coarser = [r for r in ranges if r > current * (1 + 1e-9)]
            if not coarser:
                log.warning("vibrometer over-range at its coarsest range %g m/s/V", current)
                return current, bursts
            current = _range(vib.set_range(coarser[0]))
            went_coarser = True
            log.info("over-range: vibrometer to %g m/s/V", current)
            continue
        usage = _velocity_usage(record)
        if not went_coarser and usage < _DOWNRANGE_BELOW:
            finer = [r for r in ranges if r < current * (1 - 1e-9) and usage * current / r <= _DOWNRANGE_HEADROOM]
            if finer:
                current = _range(vib.set_range(min(finer)))
                log.info("signal uses %.1f%% of the input: vibrometer to %g m/s/V", 100 * usage, current)
                went_coarser = True  # one step down at most, then only up: no hunting
                continue
        return current, bursts
    return current, bursts


def acquire_bursts(rig: Any, plan: ScanPlan, command_V: np.ndarray, sensitivity_m_s_per_V: float, *,
                   on_burst: Callable[[BurstRecord], None] | None = None) -> BurstSet:
    """Fire ``plan.acquisition.averages`` bursts and convert them (velocity volts -> m/s).

    ``on_burst`` sees every raw record as acquired (channel ranges and clipping included)."""
    n_b = plan.acquisition.averages
    n = plan.acquisition.n_samples
    cmd = np.empty((n_b, n))
    mon = np.empty((n_b, n))
    vel = np.empty((n_b, n))
    over: list[bool] = []
    clipped: set[str] = set()
    errors: list[float] = []
    gains: list[float] = []
    monitor_ok = True
    conditioned_like_monitor = monitor_conditioning(rig, plan.acquisition.fs_Hz)
    for b in range(n_b):
        record = fire_burst(rig, plan)
        if on_burst is not None:
            on_burst(record)
        over.append(bool(rig.vibrometer.overrange()))
        clipped.update(c.name for c in record.channels if c.clipped)
        # the acquired loop-back of the source output, when the DAQ has one, is the truer command
        cmd[b] = record["drive_out"].samples if "drive_out" in record else command_V
        mon[b] = record["drive_monitor"].samples
        vel[b] = record["velocity"].samples * sensitivity_m_s_per_V
        check = rig.amplifier.check_monitor(conditioned_like_monitor(cmd[b]), mon[b])
        errors.append(float(check.rel_error))
        gains.append(float(check.gain_estimate))
        monitor_ok = monitor_ok and bool(check.ok)
    return BurstSet(drive_command_V=cmd, drive_monitor_V=mon, velocity_m_s=vel, overrange=tuple(over),
                    clipped_channels=tuple(sorted(clipped)), monitor_errors=tuple(errors), monitor_ok=monitor_ok,
                    monitor_gain_estimate=float(np.median(gains)))


def conditioning_low_pass(rig: Any, channel: str) -> LowPassSpec | None:
    """The analog low-pass the rig file's ``[conditioning]`` puts on ``channel``, or None (``rig``: an
    opened Rig, or the RigConfig a rig file loads to)."""
    config = getattr(rig, "config", rig)
    conditioning = getattr(config, "conditioning", None)
    if not conditioning or channel not in conditioning["channels"]:
        return None
    return LowPassSpec(cutoff_Hz=float(conditioning["low_pass_cutoff_Hz"]),
                       order=int(conditioning["low_pass_order"]), kind=str(conditioning["low_pass_kind"]))


def monitor_conditioning(rig: Any, fs_Hz: float) -> Callable[[np.ndarray], np.ndarray]:
    """What the monitor's analog path does to gain x input before the DAQ samples it.

    The monitor is the drive reference of H1, so it passes the same low-pass as the velocity (the
    rig file's ``[conditioning]``). The read-back check must compare it with gain x input through that
    filter, or the filter's phase alone fails every burst. Identity when the monitor is unfiltered.
    """
    spec = conditioning_low_pass(rig, "drive_monitor")
    if spec is None:
        return lambda u: u
    return discretise_low_pass(spec, float(fs_Hz)).apply


def monitor_to_input_scale(rig: Any) -> float:
    """Amplifier-input volts per monitor volt: 1 / (monitor_ratio x gain)."""
    return 1.0 / (float(rig.amplifier.monitor_ratio) * float(rig.amplifier.gain))


def min_coherence_in_band(f_Hz: np.ndarray, coherence: np.ndarray, band_Hz: tuple[float, float]) -> float:
    """Minimum coherence over the lines inside ``band_Hz`` (inclusive); NaN if the band has no line."""
    sel = (f_Hz >= band_Hz[0]) & (f_Hz <= band_Hz[1])
    return float(np.min(coherence[sel])) if np.any(sel) else math.nan


def block_median_tension_N(block_tensions_N: Sequence[float]) -> float:
    """Running median of the block's last points' tensions [N]; NaN before the second point."""
    recent = [float(t) for t in block_tensions_N if math.isfinite(t)][-RUNNING_MEDIAN_POINTS:]
    return float(np.median(recent)) if len(recent) >= 2 else math.nan


def gate(plan: ScanPlan, tension_nominal_N: float, bursts: BurstSet, frf: FrfData,
         tension_before_N: float, tension_after_N: float,
         block_tensions_N: Sequence[float] = ()) -> tuple[bool, str, float, dict[str, Any]]:
    """Apply the quality gate. Returns (passed, reason, min coherence in band, metrics).

    ``block_tensions_N`` are the tensions of the block's points measured before this one (for the
    block-consistency check); metrics ``tension_consistent`` and ``only_consistency_failed`` say how it
    went.
    """
    q = plan.quality
    min_coh = min_coherence_in_band(frf.f_Hz, frf.coherence, q.band_Hz)
    sel = (frf.f_Hz >= q.band_Hz[0]) & (frf.f_Hz <= q.band_Hz[1])
    band_text = f"{q.band_Hz[0]:g}-{q.band_Hz[1]:g} Hz"
    reasons: list[str] = []
    if q.coherence_quantile:
        gated = float(np.quantile(frf.coherence[sel], q.coherence_quantile)) if np.any(sel) else math.nan
        if not gated >= q.min_coherence:
            reasons.append(f"coherence below {q.min_coherence:g} on more than {q.coherence_quantile:.0%} of "
                           f"{band_text} ({q.coherence_quantile:g}-quantile {gated:.3f})")
    else:
        gated = min_coh
        if not min_coh >= q.min_coherence:
            where = f" at {frf.f_Hz[sel][int(np.argmin(frf.coherence[sel]))]:g} Hz" if np.any(sel) else ""
            reasons.append(f"min coherence {min_coh:.3f} < {q.min_coherence:g} in {band_text}{where}")
    n_over = sum(bursts.overrange)
    if n_over:
        reasons.append(f"vibrometer over-range in {n_over} of {len(bursts.overrange)} bursts")
    if bursts.clipped_channels:
        reasons.append("ADC clipping on " + ", ".join(bursts.clipped_channels))
    for label, value in (("before", tension_before_N), ("after", tension_after_N)):
        if not abs(value - tension_nominal_N) <= q.tension_tolerance_N:
            reasons.append(f"tension {label} {value:.3f} N outside {tension_nominal_N:g} +/- {q.tension_tolerance_N:g} N")
    drift = tension_after_N - tension_before_N
    if not abs(drift) <= q.max_tension_drift_N:
        reasons.append(f"tension drift {drift:+.3f} N exceeds {q.max_tension_drift_N:g} N")
    if q.check_monitor and not bursts.monitor_ok:
        reasons.append(f"amplifier monitor disagrees with gain x input (rel. error up to "
                       f"{max(bursts.monitor_errors):.3g})")
    median = block_median_tension_N(block_tensions_N)
    point_tension = 0.5 * (tension_before_N + tension_after_N)
    departure = point_tension - median if math.isfinite(median) else 0.0
    consistent = abs(departure) <= q.max_tension_departure_N
    if not consistent:
        n_recent = min(len(block_tensions_N), RUNNING_MEDIAN_POINTS)
        reasons.append(f"tension {point_tension:.3f} N departs from the block's running median {median:.3f} N "
                       f"(last {n_recent} points) by {departure:+.3f} N, more than {q.max_tension_departure_N:g} N")
    metrics: dict[str, Any] = {
        "min_coherence": min_coh, "coherence_gate_value": gated, "coherence_quantile": q.coherence_quantile,
        "band_lo_Hz": q.band_Hz[0], "band_hi_Hz": q.band_Hz[1],
        "overrange_bursts": n_over, "clipped": bool(bursts.clipped_channels),
        "clipped_channels": ",".join(bursts.clipped_channels), "tension_drift_N": drift,
        "monitor_ok": bursts.monitor_ok, "monitor_error_rel_max": max(bursts.monitor_errors),
        "monitor_gain_estimate": bursts.monitor_gain_estimate,
        "block_median_tension_N": median if math.isfinite(median) else None, "tension_departure_N": departure,
        "tension_consistent": consistent, "only_consistency_failed": (not consistent) and len(reasons) == 1,
    }
    return not reasons, "; ".join(reasons), min_coh, metrics


def measure_attempt(rig: Any, plan: ScanPlan, tension_nominal_N: float, command_V: np.ndarray,
                    sensitivity_m_s_per_V: float, ranging_bursts: int, *, block_tensions_N: Sequence[float] = (),
                    on_burst: Callable[[BurstRecord], None] | None = None) -> Attempt:
    """One attempt at the current position: tension, bursts, tension, FRF, gate (``block_tensions_N``: see
    :func:`gate`; ``on_burst``: see :func:`acquire_bursts`)."""
    started = utc_now()
    tension_before = _tension(rig)
    bursts = acquire_bursts(rig, plan, command_V, sensitivity_m_s_per_V, on_burst=on_burst)
    tension_after = _tension(rig)
    finished = utc_now()
    scale = monitor_to_input_scale(rig)
    est = estimate_frf(bursts.drive_monitor_V * scale, bursts.velocity_m_s, plan.acquisition.fs_Hz,
                       window=plan.acquisition.window, drive_unit="V", response_units=("m/s",))
    frf = FrfData(f_Hz=est.f_Hz, H1=est.H1[0], H2=est.H2[0], coherence=est.coherence[0],
                  reference="amplifier_input_V")
    passed, reason, min_coh, metrics = gate(plan, tension_nominal_N, bursts, frf, tension_before, tension_after,
                                            block_tensions_N)
    metrics.update({"drive_input_V_per_monitor_V": scale, "ranging_bursts": ranging_bursts,
                    "window": plan.acquisition.window})
    return Attempt(
        bursts=BurstData(fs_Hz=plan.acquisition.fs_Hz, drive_command_V=bursts.drive_command_V,
                         drive_monitor_V=bursts.drive_monitor_V, velocity_m_s=bursts.velocity_m_s,
                         overrange=bursts.overrange),
        frf=frf, passed=passed, reason=reason, min_coherence=min_coh, tension_before_N=tension_before,
        tension_after_N=tension_after, vibrometer_range_m_s_per_V=sensitivity_m_s_per_V,
        started_utc=started, finished_utc=finished, quality=metrics)


def measure_point(rig: Any, plan: ScanPlan, *, block: str, tension_nominal_N: float, point_index: int,
                  clock: SettleClock, command_V: np.ndarray | None = None,
                  on_attempt: Callable[[int, Attempt], None] | None = None,
                  block_tensions_N: Sequence[float] = ()) -> PointRecord:
    """Measure one scan point through the whole state machine (see the module docstring).

    Parameters
    ----------
    rig : Rig
        Opened rig (roles ``chirp_source``, ``amplifier``, ``vibrometer``, ``load_cell``, ``scan_stage``,
        ``daq``).
    plan : ScanPlan
    block : str
        Archive block name of the tension.
    tension_nominal_N : float
    point_index : int
        Index into ``plan.x_m``.
    clock : SettleClock
        What the settle time is waited on.
    command_V : ndarray, shape (n_samples,), optional
        The drive waveform (default ``plan.drive_waveform()``); it is loaded into the source here.
    on_attempt : callable, optional
        Called with (attempt number, Attempt) after each attempt (progress display).
    block_tensions_N : sequence of float, optional
        Tensions of the points of this block measured before, in order [N] (block consistency).

    Returns
    -------
    PointRecord
        Ready for :meth:`SessionArchive.write_point`.
    """
    x_m = plan.x_m[point_index]
    command = plan.drive_waveform() if command_V is None else np.asarray(command_V, dtype=float)
    rig.scan_stage.move_to(x_m)
    clock.sleep(plan.acquisition.settle_s)
    rig.chirp_source.load(command, plan.acquisition.fs_Hz)
    attempts: list[Attempt] = []
    for k in range(plan.quality.max_retries + 1):
        sensitivity, ranging = auto_range(rig, plan)
        attempt = measure_attempt(rig, plan, tension_nominal_N, command, sensitivity, ranging,
                                  block_tensions_N=block_tensions_N)
        attempts.append(attempt)
        if on_attempt is not None:
            on_attempt(k, attempt)
        if attempt.passed:
            break
        log.info("point %d (x = %.4f m) attempt %d rejected: %s", point_index, x_m, k + 1, attempt.reason)
    last = attempts[-1]
    if last.passed:
        status = "ok" if len(attempts) == 1 else "retried"
        reason = "" if status == "ok" else f"passed at attempt {len(attempts)}; first rejection: {attempts[0].reason}"
        selected = len(attempts) - 1
    elif last.quality.get("only_consistency_failed"):
        # good data at a tension the block did not have: kept, and said so
        status = "ok" if len(attempts) == 1 else "retried"
        reason = FLAGGED + last.reason + (f" (after {len(attempts)} attempts)" if len(attempts) > 1 else "")
        selected = len(attempts) - 1
        log.warning("point %d (x = %.4f m) %s", point_index, x_m, reason)
    else:
        status = "failed"
        reason = f"{len(attempts)} attempt(s) rejected; last: {last.reason}"
        # keep the best FRF we have as the point's FRF, so a failed point is still inspectable
        scores = [a.min_coherence if math.isfinite(a.min_coherence) else -1.0 for a in attempts]
        selected = int(np.argmax(scores))
    return PointRecord(block=block, tension_nominal_N=tension_nominal_N, point_index=point_index, x_m=x_m,
                       status=status, reason=reason, attempts=attempts, selected_attempt=selected)
