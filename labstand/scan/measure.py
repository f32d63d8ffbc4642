"""One scan point: move, settle, auto-range, bursts, FRF, quality gate, re-measure.

The per-point state machine::

    move -> settle -> [auto-range -> attempt -> gate] x (1 .. K+1) -> PointRecord

An attempt reads the tension, fires ``averages`` bursts (each: arm -> acquire with the source fired by
the DAQ -> wait done), reads the tension again, computes H1/H2/coherence from the *measured* drive (the
amplifier monitor scaled back to amplifier-input volts, never the commanded waveform) -- over the kept
periods of every burst for a periodic excitation -- measures leakage (the response's decay at a burst's
end, or what is left of the transient in the kept periods), plays the stepped sines of a linearity check
if the plan has them, and applies the quality gate. A rejected attempt is measured again (after
re-ranging if it over-ranged) up to ``quality.max_retries`` times; after a coherence failure an adapted
retry raises the drive to the largest scale the voltage budget allows, and once the drive is at that
limit doubles the averages (``quality.adapt_on_retry``). Status: ``ok`` (first attempt passed),
``retried`` (a later one passed; the reason says what was changed and what it reached), ``failed`` (none
passed; the reason is the last rejection, what was changed, and for coherence the signal-to-noise ratio
the gate would need). Instrument errors are not retried: they propagate so the session stops with the
drive at 0 V and can be resumed.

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
from labstand.errors import InstrumentError, SafetyLimitError
from labstand.hal.records import BurstRecord, finite_reading
from labstand.scan.capabilities import SettleClock
from labstand.scan.interrupt import checkpoint
from labstand.scan.plan import ScanPlan
from labstand.signals.analog import LowPassSpec, discretise_low_pass
from labstand.signals.frf import estimate_frf
from labstand.signals.leakage import end_decay, periodicity_error
from labstand.signals.periodic import kept_periods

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


#: Bisection steps when the voltage budget caps an adapted retry's drive scale (resolution 2^-24 of the span).
_SCALE_STEPS = 24


@dataclass(frozen=True)
class Drive:
    """What an attempt plays: the waveform loaded in the source, its scale over the plan's, the averages."""

    command_V: np.ndarray
    scale: float
    averages: int


def fire_burst(rig: Any, plan: ScanPlan, n_samples: int | None = None) -> BurstRecord:
    """One synchronized burst: arm the source, acquire with the source fired once inputs are armed.

    The waveform must already be loaded into ``rig.chirp_source``; ``n_samples`` is its length
    (default the plan's burst: the record, or every period of a periodic excitation).
    """
    checkpoint()  # a Ctrl-C stops here, between bursts, with the drive at 0 V
    acq = plan.acquisition
    n = plan.burst_samples if n_samples is None else int(n_samples)
    timeout_s = n / acq.fs_Hz + acq.timeout_margin_s
    source = rig.chirp_source
    source.arm()
    record = rig.daq.acquire(n, acq.fs_Hz, fire=source.fire, timeout_s=timeout_s)
    source.wait_done(timeout_s)
    if record.n_samples != n:
        raise InstrumentError(f"acquired {record.n_samples} samples, asked {n}", instrument="daq")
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


def acquire_bursts(rig: Any, plan: ScanPlan, command_V: np.ndarray, sensitivity_m_s_per_V: float,
                   averages: int | None = None, *,
                   on_burst: Callable[[BurstRecord], None] | None = None) -> BurstSet:
    """Fire ``averages`` bursts (default the plan's) of the loaded ``command_V`` and convert them
    (velocity volts -> m/s).

    ``on_burst`` sees every raw record as acquired (channel ranges and clipping included)."""
    n_b = plan.acquisition.averages if averages is None else int(averages)
    n = int(np.asarray(command_V).size)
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
        record = fire_burst(rig, plan, n)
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


def leakage_metrics(plan: ScanPlan, bursts: BurstSet) -> dict[str, float]:
    """The records' leakage measures, per channel (NaN where a channel is all noise).

    Burst chirp: ``end_decay_<channel>`` (:func:`labstand.signals.leakage.end_decay`); periodic kinds:
    ``transient_<channel>`` (:func:`labstand.signals.leakage.periodicity_error`: the first kept period
    against the last; NaN when it cannot be measured).
    """
    ex = plan.excitation
    channels = {"velocity": bursts.velocity_m_s, "drive_monitor": bursts.drive_monitor_V}
    if ex.is_periodic:
        N = plan.acquisition.n_samples
        return {f"transient_{name}": periodicity_error(x, N, ex.transient_periods, ex.periods)
                for name, x in channels.items()}
    return {f"end_decay_{name}": end_decay(x) for name, x in channels.items()}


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
    coherence_ok = not reasons
    leakage = leakage_metrics(plan, bursts)
    limit = q.max_transient if plan.excitation.is_periodic else q.max_end_decay
    for key, value in leakage.items():
        channel = key.split("_", 2)[-1] if plan.excitation.is_periodic else key.removeprefix("end_decay_")
        if math.isfinite(value) and value > limit:
            if plan.excitation.is_periodic:
                reasons.append(f"transient not settled: {channel}'s first kept period differs from its last by "
                               f"{value:.2%} of their RMS (limit {limit:.2%}); add excitation.transient_periods")
            else:
                reasons.append(f"leakage: {channel} still at {value:.2%} of its peak RMS in the record's last 5 % "
                               f"(limit {limit:.2%}); lengthen acquisition.record_s or use a periodic excitation")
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
        "coherence_ok": coherence_ok, "band_lo_Hz": q.band_Hz[0], "band_hi_Hz": q.band_Hz[1],
        "overrange_bursts": n_over, "clipped": bool(bursts.clipped_channels),
        "clipped_channels": ",".join(bursts.clipped_channels), "tension_drift_N": drift,
        "monitor_ok": bursts.monitor_ok, "monitor_error_rel_max": max(bursts.monitor_errors),
        "monitor_gain_estimate": bursts.monitor_gain_estimate, **leakage,
        "block_median_tension_N": median if math.isfinite(median) else None, "tension_departure_N": departure,
        "tension_consistent": consistent, "only_consistency_failed": (not consistent) and len(reasons) == 1,
    }
    return not reasons, "; ".join(reasons), min_coh, metrics


def frf_records(plan: ScanPlan, records: np.ndarray) -> np.ndarray:
    """The FRF's averaging records from bursts (n_bursts, n): the bursts themselves for a burst chirp,
    every kept period of every burst (n_bursts x periods, period) for a periodic excitation."""
    ex = plan.excitation
    if not ex.is_periodic:
        return records
    N = plan.acquisition.n_samples
    return kept_periods(records, N, ex.transient_periods, ex.periods).reshape(-1, N)


def linearity_check(rig: Any, plan: ScanPlan, frf: FrfData, sensitivity_m_s_per_V: float,
                    scale_input: float) -> tuple[BurstData, dict[str, Any]]:
    """Play each stepped sine once, H at its line over the kept periods, against the broadband H1.

    Returns the raw records (one row per line) and the metrics ``linearity_lines_Hz`` (text),
    ``linearity_deviation_pct`` (text, |H_sine / H_broadband - 1| per line) and
    ``linearity_deviation_max`` (the largest, a fraction).
    """
    fs = plan.acquisition.fs_Hz
    N = plan.acquisition.n_samples
    transient, kept = plan.excitation.stepped_sine_periods()
    lines = plan.stepped_sines()
    cmd, mon, vel, over = [], [], [], []
    deviations = []
    for f_line, waveform in lines:
        rig.chirp_source.load(waveform, fs)
        record = fire_burst(rig, plan, waveform.size)
        over.append(bool(rig.vibrometer.overrange()))
        cmd.append(record["drive_out"].samples if "drive_out" in record else waveform)
        mon.append(record["drive_monitor"].samples)
        vel.append(record["velocity"].samples * sensitivity_m_s_per_V)
        k = int(round(f_line * N / fs))
        U = np.fft.rfft(kept_periods(mon[-1] * scale_input, N, transient, kept), axis=-1)[:, k]
        V = np.fft.rfft(kept_periods(vel[-1], N, transient, kept), axis=-1)[:, k]
        H_sine = np.sum(np.conj(U) * V) / np.sum(np.abs(U) ** 2)
        H_broad = np.interp(f_line, frf.f_Hz, frf.H1.real) + 1j * np.interp(f_line, frf.f_Hz, frf.H1.imag)
        deviations.append(float(abs(H_sine / H_broad - 1.0)))
    bursts = BurstData(fs_Hz=fs, drive_command_V=np.array(cmd), drive_monitor_V=np.array(mon),
                       velocity_m_s=np.array(vel), overrange=tuple(over))
    metrics = {"linearity_lines_Hz": ",".join(f"{f:g}" for f, _ in lines),
               "linearity_deviation_pct": ",".join(f"{100 * d:.3g}" for d in deviations),
               "linearity_deviation_max": max(deviations)}
    return bursts, metrics


def measure_attempt(rig: Any, plan: ScanPlan, tension_nominal_N: float, command_V: np.ndarray,
                    sensitivity_m_s_per_V: float, ranging_bursts: int, averages: int | None = None,
                    drive_scale: float = 1.0, *, block_tensions_N: Sequence[float] = (),
                    on_burst: Callable[[BurstRecord], None] | None = None) -> Attempt:
    """One attempt at the current position: tension, bursts, tension, FRF, leakage, linearity, gate.

    ``command_V`` is the loaded drive (the plan's times ``drive_scale``); ``averages`` its bursts
    (default the plan's); ``block_tensions_N``: see :func:`gate`. The source holds ``command_V`` again when this returns. ``on_burst``: see
    :func:`acquire_bursts`.
    """
    started = utc_now()
    n_avg = plan.acquisition.averages if averages is None else int(averages)
    tension_before = _tension(rig)
    bursts = acquire_bursts(rig, plan, command_V, sensitivity_m_s_per_V, n_avg, on_burst=on_burst)
    tension_after = _tension(rig)
    scale = monitor_to_input_scale(rig)
    est = estimate_frf(frf_records(plan, bursts.drive_monitor_V * scale), frf_records(plan, bursts.velocity_m_s),
                       plan.acquisition.fs_Hz, window=plan.acquisition.window, drive_unit="V",
                       response_units=("m/s",))
    frf = FrfData(f_Hz=est.f_Hz, H1=est.H1[0], H2=est.H2[0], coherence=est.coherence[0],
                  reference="amplifier_input_V")
    linearity = None
    extra: dict[str, Any] = {}
    if plan.excitation.stepped_sine_Hz:
        linearity, extra = linearity_check(rig, plan, frf, sensitivity_m_s_per_V, scale)
        rig.chirp_source.load(command_V, plan.acquisition.fs_Hz)
    finished = utc_now()
    passed, reason, min_coh, metrics = gate(plan, tension_nominal_N, bursts, frf, tension_before, tension_after,
                                            block_tensions_N)
    ex = plan.excitation
    metrics.update({"drive_input_V_per_monitor_V": scale, "ranging_bursts": ranging_bursts,
                    "window": plan.acquisition.window, "averages": n_avg, "drive_scale": float(drive_scale),
                    "drive_amplitude_V": float(ex.amplitude_V * drive_scale), "excitation_kind": ex.kind,
                    **extra})
    if ex.is_periodic:
        metrics.update({"period_samples": plan.acquisition.n_samples, "transient_periods": ex.transient_periods,
                        "periods": ex.periods})
    return Attempt(
        bursts=BurstData(fs_Hz=plan.acquisition.fs_Hz, drive_command_V=bursts.drive_command_V,
                         drive_monitor_V=bursts.drive_monitor_V, velocity_m_s=bursts.velocity_m_s,
                         overrange=bursts.overrange),
        frf=frf, passed=passed, reason=reason, min_coherence=min_coh, tension_before_N=tension_before,
        tension_after_N=tension_after, vibrometer_range_m_s_per_V=sensitivity_m_s_per_V,
        started_utc=started, finished_utc=finished, quality=metrics, linearity=linearity)


def budget_scale(rig: Any, plan: ScanPlan, command_V: np.ndarray, wanted: float) -> tuple[float, str]:
    """The largest drive scale <= ``wanted`` that the chirp source's limit and the rig's voltage budget
    accept for ``command_V`` (the plan's drive), and what stops it there ('' if ``wanted`` passed).

    Every limit of the budget is proportional to the scale, so the accepted scales are an interval
    from 0; the edge is found by bisection on the rig's own check (never computed around it).
    """
    fs = plan.acquisition.fs_Hz
    peak = float(np.max(np.abs(command_V)))

    def check(g: float) -> str:
        if peak * g > float(rig.chirp_source.max_amplitude_V):
            return (f"the chirp source's limit {float(rig.chirp_source.max_amplitude_V):g} V "
                    "([chirp_source] max_amplitude_V)")
        try:
            rig.check_drive(command_V * g, fs)
        except SafetyLimitError as exc:
            return str(exc).split(";")[0]
        return ""

    why = check(wanted)
    if not why:
        return float(wanted), ""
    lo, hi = 1.0, float(wanted)
    if check(lo):
        return 1.0, check(lo)
    for _ in range(_SCALE_STEPS):
        mid = 0.5 * (lo + hi)
        if check(mid):
            hi = mid
        else:
            lo = mid
    return lo, why


def snr_needed_text(plan: ScanPlan, attempt: Attempt) -> str:
    """What signal-to-noise ratio the coherence gate would need at its gating line, against what it got.

    For H1 with noise on the response, coherence gamma^2 = S / (1 + S) at a line of signal-to-noise S:
    the gate's ``min_coherence`` c needs S = c / (1 - c).
    """
    q = plan.quality
    got = float(attempt.quality.get("coherence_gate_value", math.nan))
    if not math.isfinite(got):
        return ""
    need = q.min_coherence / (1.0 - q.min_coherence) if q.min_coherence < 1 else math.inf
    has = got / (1.0 - got) if got < 1 else math.inf
    where = f"{q.coherence_quantile:g}-quantile line" if q.coherence_quantile else "worst line"
    more = 10 * math.log10(need / has) if has > 0 else math.inf
    return (f"the gate needs a signal-to-noise ratio of {need:.2f} ({10 * math.log10(need):.1f} dB) at its "
            f"{where}; it had {has:.2f} ({10 * math.log10(has) if has > 0 else -math.inf:.1f} dB) at "
            f"{float(attempt.quality.get('drive_amplitude_V', plan.excitation.amplitude_V)):g} V: "
            f"{more:.1f} dB more signal or less noise")


def _adapt(rig: Any, plan: ScanPlan, base_command: np.ndarray, drive: Drive) -> tuple[Drive, str]:
    """The next attempt's drive after a coherence failure: the budget's largest drive first, then twice
    the averages (up to ``quality.max_retry_averages``). Returns it and what changed ('' if nothing can)."""
    q = plan.quality
    amplitude = plan.excitation.amplitude_V
    ceiling = float(rig.chirp_source.max_amplitude_V) / float(np.max(np.abs(base_command)))
    limit_scale, why = budget_scale(rig, plan, base_command, ceiling)
    if limit_scale > drive.scale * (1 + 1e-6):
        what = (f"drive {amplitude * drive.scale:g} -> {amplitude * limit_scale:.4g} V peak (x{limit_scale:.3g} the "
                f"plan's; the limit: {why or 'the chirp source limit'})")
        return Drive(base_command * limit_scale, limit_scale, drive.averages), what
    averages = min(2 * drive.averages, q.max_retry_averages)
    if averages > drive.averages:
        return (Drive(drive.command_V, drive.scale, averages),
                f"averages {drive.averages} -> {averages} (the drive is at the budget's limit)")
    return drive, ""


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
    command_V : ndarray, shape (burst_samples,), optional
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
    base = plan.drive_waveform() if command_V is None else np.asarray(command_V, dtype=float)
    rig.scan_stage.move_to(x_m)
    clock.sleep(plan.acquisition.settle_s)
    drive = Drive(base, 1.0, plan.acquisition.averages)
    rig.chirp_source.load(drive.command_V, plan.acquisition.fs_Hz)
    attempts: list[Attempt] = []
    changes: list[str] = []
    for k in range(plan.quality.max_retries + 1):
        sensitivity, ranging = auto_range(rig, plan)
        attempt = measure_attempt(rig, plan, tension_nominal_N, drive.command_V, sensitivity, ranging,
                                  averages=drive.averages, drive_scale=drive.scale,
                                  block_tensions_N=block_tensions_N)
        attempts.append(attempt)
        if on_attempt is not None:
            on_attempt(k, attempt)
        if attempt.passed:
            break
        log.info("point %d (x = %.4f m) attempt %d rejected: %s", point_index, x_m, k + 1, attempt.reason)
        if k < plan.quality.max_retries and plan.quality.adapt_on_retry and not attempt.quality.get("coherence_ok", True):
            drive, change = _adapt(rig, plan, base, drive)
            if change:
                changes.append(f"attempt {k + 2}: {change}")
                rig.chirp_source.load(drive.command_V, plan.acquisition.fs_Hz)
                log.info("point %d: %s", point_index, change)
    last = attempts[-1]
    first_gate = attempts[0].quality.get("coherence_gate_value")
    reached = (f"; coherence gate value {first_gate:.3f} -> {last.quality.get('coherence_gate_value'):.3f}"
               if changes and isinstance(first_gate, float) and math.isfinite(first_gate) else "")
    changed = ("; changed: " + "; ".join(changes) + reached) if changes else ""
    if last.passed:
        status = "ok" if len(attempts) == 1 else "retried"
        reason = "" if status == "ok" else (f"passed at attempt {len(attempts)}{changed}; first rejection: "
                                            f"{attempts[0].reason}")
        selected = len(attempts) - 1
    elif last.quality.get("only_consistency_failed"):
        # good data at a tension the block did not have: kept, and said so
        status = "ok" if len(attempts) == 1 else "retried"
        reason = FLAGGED + last.reason + (f" (after {len(attempts)} attempts)" if len(attempts) > 1 else "")
        selected = len(attempts) - 1
        log.warning("point %d (x = %.4f m) %s", point_index, x_m, reason)
    else:
        status = "failed"
        reason = f"{len(attempts)} attempt(s) rejected; last: {last.reason}{changed}"
        if not last.quality.get("coherence_ok", True):
            needed = snr_needed_text(plan, last)
            if needed:
                reason += f"; {needed}"
        # keep the best FRF we have as the point's FRF, so a failed point is still inspectable
        scores = [a.min_coherence if math.isfinite(a.min_coherence) else -1.0 for a in attempts]
        selected = int(np.argmax(scores))
    return PointRecord(block=block, tension_nominal_N=tension_nominal_N, point_index=point_index, x_m=x_m,
                       status=status, reason=reason, attempts=attempts, selected_attempt=selected)
