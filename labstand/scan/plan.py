"""The scan plan: where to measure, at which tensions, with what excitation, and when a point is good.

A plan is plain data (frozen dataclasses). It can be printed (:meth:`ScanPlan.describe`) and checked
against an opened rig (:meth:`ScanPlan.check`) before anything moves or is energized. Session files
(:mod:`labstand.scan.session`) build exactly these objects; Python scripts may build them directly.

Default scan points: ``n`` points equally spaced strictly between the grips of a strip of length
``L``, ``x_i = L (i + 1) / (n + 1)`` for ``i = 0 .. n-1`` (20 points on the 0.218 m strip: 10.4 mm to
207.6 mm in 10.4 mm steps), so no point lies on a grip where the strip cannot move.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from labstand.errors import ConfigError, SafetyLimitError
from labstand.hal.safety import BudgetReport
from labstand.signals.chirp import ChirpSpec, burst_chirp
from labstand.signals.windows import WindowSpec

log = logging.getLogger(__name__)

#: The paper's strip length between the grips, m (21.8 cm).
STRIP_LENGTH_M: float = 0.218
#: The paper's tension sweep, N.
PAPER_TENSIONS_N: tuple[float, ...] = (6.9, 8.8, 10.5, 12.0)

# Bounds on a plan, checked before anything is allocated: a session file (or a fuzzer) asking for 1e8 points
# or a 600 s record at 1 MHz must be a ConfigError, not a MemoryError minutes later.
#: Most scan points in one plan (10 000 points of 80 s each are nine days on the rig).
MAX_POINTS = 10_000
#: Most tension blocks in one plan.
MAX_TENSION_BLOCKS = 100
#: Most samples in one burst record (2048 s at 2048 Hz, 4.2 s at 1 MHz).
MAX_RECORD_SAMPLES = 2 ** 22
#: Largest memory one point may need while it is measured: every burst of every attempt is held until the
#: point is written (see :meth:`ScanPlan.memory_estimate_bytes`).
MAX_POINT_MEMORY_BYTES = 2 * 2 ** 30


def config_message(exc: ConfigError) -> str:
    """The bare message of a ConfigError (its text minus the where/got/allowed parts errors.py adds)."""
    text = str(exc)
    if exc.allowed:
        text = text.removesuffix(f"; allowed: {exc.allowed}")
    if exc.value is not None:
        text = text.removesuffix(f" (got {exc.value!r})")
    where = ": ".join(p for p in (str(exc.file) if exc.file else "", f"key '{exc.key}'" if exc.key else "") if p)
    return text.removeprefix(f"{where}: ") if where else text


def equally_spaced_points(n: int = 20, length_m: float = STRIP_LENGTH_M) -> tuple[float, ...]:
    """``n`` points strictly between the grips: ``x_i = L (i + 1) / (n + 1)`` [m].

    Parameters
    ----------
    n : int
        Number of points, >= 1.
    length_m : float
        Strip length between the grips, m.
    """
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_POINTS:
        raise ConfigError("number of points must be a positive integer", key="points.count", value=n,
                          allowed=f"an integer 1 .. {MAX_POINTS}")
    if not (math.isfinite(length_m) and length_m > 0):
        raise ConfigError("strip length must be positive", key="points.length_m", value=length_m,
                          allowed="> 0 m")
    return tuple(length_m * (i + 1) / (n + 1) for i in range(n))


@dataclass(frozen=True)
class AcquisitionSettings:
    """How each burst is acquired and averaged.

    Parameters
    ----------
    fs_Hz : float
        Sample rate of drive and response, Hz (default 2048 Hz: Nyquist 1024 Hz, well above the 350 Hz
        anti-alias low-pass of the vibrometer output).
    record_s : float
        Length of one burst record, s (default 4 s: 0.25 Hz lines; the chirp fills the first half).
    averages : int
        Bursts averaged per point (default 10).
    settle_s : float
        Wait after each stage move before the first burst, s (lets the laser spot and the strip settle).
    window : str
        FRF window in :class:`labstand.signals.WindowSpec` text form; rectangular is right for bursts
        that decay inside the record.
    timeout_margin_s : float
        Extra time allowed beyond ``record_s`` for one burst before it is an instrument timeout, s.
    """

    fs_Hz: float = 2048.0
    record_s: float = 4.0
    averages: int = 10
    settle_s: float = 0.5
    window: str = "rectangular"
    timeout_margin_s: float = 5.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fs_Hz) and 0 < self.fs_Hz <= 1e6):
            raise ConfigError("sample rate out of range", key="acquisition.fs_Hz", value=self.fs_Hz,
                              allowed="0 < fs_Hz <= 1e6 Hz")
        if not (math.isfinite(self.record_s) and 0 < self.record_s <= 600):
            raise ConfigError("record length out of range", key="acquisition.record_s", value=self.record_s,
                              allowed="0 < record_s <= 600 s")
        if self.n_samples > MAX_RECORD_SAMPLES:
            raise ConfigError(f"record of {self.n_samples} samples is too long", key="acquisition.record_s",
                              value=self.record_s, allowed=f"at most {MAX_RECORD_SAMPLES} samples: record_s <= "
                                                           f"{MAX_RECORD_SAMPLES / self.fs_Hz:.4g} s at {self.fs_Hz:g} Hz")
        if isinstance(self.averages, bool) or not isinstance(self.averages, int) or not 1 <= self.averages <= 10000:
            raise ConfigError("averages must be an integer", key="acquisition.averages", value=self.averages,
                              allowed="1 .. 10000")
        if not (math.isfinite(self.settle_s) and 0 <= self.settle_s <= 600):
            raise ConfigError("settle time out of range", key="acquisition.settle_s", value=self.settle_s,
                              allowed="0 .. 600 s")
        if not (math.isfinite(self.timeout_margin_s) and 0 < self.timeout_margin_s <= 600):
            raise ConfigError("timeout margin out of range", key="acquisition.timeout_margin_s",
                              value=self.timeout_margin_s, allowed="0 < margin <= 600 s")
        try:
            WindowSpec.parse(self.window)
        except ConfigError as exc:
            raise ConfigError(f"unknown window: {exc}", key="acquisition.window", value=self.window,
                              allowed="rectangular, hann, exponential:<end level>, force:<fraction> …") from exc
        if self.n_samples < 16:
            raise ConfigError("record too short: fewer than 16 samples", key="acquisition.record_s",
                              value=self.record_s, allowed=f">= {16 / self.fs_Hz:g} s at {self.fs_Hz:g} Hz")

    @property
    def n_samples(self) -> int:
        """Samples per burst record."""
        return int(round(self.fs_Hz * self.record_s))

    @property
    def df_Hz(self) -> float:
        """Frequency line spacing of the FRF, Hz."""
        return self.fs_Hz / self.n_samples


@dataclass(frozen=True)
class QualityGate:
    """When an attempt at a point is accepted.

    Parameters
    ----------
    band_Hz : (float, float)
        Band over which coherence is judged, Hz. Default 50-320 Hz: modes 1-3 at every tension of the
        paper (mode 1 is 62 Hz at 6.9 N); below mode 1 the strip barely moves for 0.5 V of drive.
    min_coherence : float
        Lowest acceptable ordinary coherence (default 0.7; 10 averages of a clean line give > 0.99).
    tension_tolerance_N : float
        Accepted |reading - nominal| before and after the bursts, N.
    max_tension_drift_N : float
        Accepted |after - before| within one attempt, N.
    max_tension_departure_N : float
        Block consistency: accepted |point tension - running median of the block's last
        ``RUNNING_MEDIAN_POINTS`` points|, N (a point tension is the mean of its two readings). A
        point beyond it (a grip that slipped, a snag) is re-measured like any rejected attempt; if it
        still departs and nothing else is wrong, it is kept and flagged with the reason: its data are
        good, at its own tension, which the fit models point by point.
    check_monitor : bool
        Require the amplifier's monitor read-back to agree with gain x input (the amplifier's tolerance).
    max_retries : int
        Re-measurements K after a rejected attempt (so at most K + 1 attempts per point).
    coherence_quantile : float
        Which coherence over the band is held to ``min_coherence``: 0 the minimum (every line must pass);
        q > 0 the q-quantile, i.e. a fraction 1 - q of the lines must reach it. Default 0.2: the lines at
        antiresonances and near nodes, where no estimator has signal, must not fail a good point, while a
        laser dropout or a noisy burst (which lowers coherence everywhere) still does.
    """

    band_Hz: tuple[float, float] = (50.0, 320.0)
    min_coherence: float = 0.7
    tension_tolerance_N: float = 0.3
    max_tension_drift_N: float = 0.2
    max_tension_departure_N: float = 0.1
    check_monitor: bool = True
    max_retries: int = 2
    coherence_quantile: float = 0.2

    def __post_init__(self) -> None:
        if not (0.0 <= self.coherence_quantile < 1.0):
            raise ConfigError("coherence quantile out of range", key="quality.coherence_quantile",
                              value=self.coherence_quantile, allowed="0 <= q < 1 (0 = the minimum over the band)")
        band = tuple(float(b) for b in self.band_Hz)
        if len(band) != 2 or not (0 <= band[0] < band[1]) or not all(math.isfinite(b) for b in band):
            raise ConfigError("band must be [low, high] with 0 <= low < high", key="quality.band_Hz",
                              value=list(self.band_Hz), allowed="two finite frequencies in Hz, low < high")
        object.__setattr__(self, "band_Hz", band)
        if not (0.0 <= self.min_coherence <= 1.0):
            raise ConfigError("coherence threshold out of range", key="quality.min_coherence",
                              value=self.min_coherence, allowed="0 .. 1")
        for name in ("tension_tolerance_N", "max_tension_drift_N", "max_tension_departure_N"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError("must be positive", key=f"quality.{name}", value=value, allowed="> 0 N")
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int) or not 0 <= self.max_retries <= 20:
            raise ConfigError("max_retries must be an integer", key="quality.max_retries", value=self.max_retries,
                              allowed="0 .. 20")


@dataclass(frozen=True)
class PlanCheck:
    """What :meth:`ScanPlan.check` found: all limits passed.

    Attributes
    ----------
    budget : BudgetReport
        Use of the amplifier/bimorph voltage budget by the drive waveform.
    stage_limits_m : (float, float)
        The stage's allowed range, m.
    vibrometer_ranges_m_s_per_V : tuple of float
        Ranges the vibrometer offers (auto-ranging picks among them).
    n_samples : int
        Samples per burst.
    """

    budget: BudgetReport
    stage_limits_m: tuple[float, float]
    vibrometer_ranges_m_s_per_V: tuple[float, ...]
    n_samples: int


@dataclass(frozen=True)
class ScanPlan:
    """Everything a scan does, as data.

    Parameters
    ----------
    x_m : tuple of float
        Scan points from the left grip, m, in measuring order (default :func:`equally_spaced_points`).
    tensions_N : tuple of float
        Nominal tension of each block, N, in measuring order (one block per tension).
    excitation : ChirpSpec
        The burst chirp at the amplifier input.
    acquisition : AcquisitionSettings
    quality : QualityGate
    tension_settle_s : float
        Wait after a tension change before the block's first point, s.
    home_stage : bool
        Home the scan stage once before the first move.
    """

    x_m: tuple[float, ...] = field(default_factory=equally_spaced_points)
    tensions_N: tuple[float, ...] = (10.5,)
    excitation: ChirpSpec = field(default_factory=ChirpSpec)
    acquisition: AcquisitionSettings = field(default_factory=AcquisitionSettings)
    quality: QualityGate = field(default_factory=QualityGate)
    tension_settle_s: float = 10.0
    home_stage: bool = True

    def __post_init__(self) -> None:
        for name, key, most in (("x_m", "points.x_m", MAX_POINTS), ("tensions_N", "tension.nominal_N",
                                                                    MAX_TENSION_BLOCKS)):
            count = len(getattr(self, name))
            if count > most:
                raise ConfigError(f"{count} values are too many", key=key, value=count, allowed=f"at most {most}")
        xs = tuple(float(x) for x in self.x_m)
        if not xs or not all(math.isfinite(x) for x in xs):
            raise ConfigError("scan points must be a non-empty list of finite positions", key="points.x_m",
                              value=list(self.x_m), allowed="positions in m from the left grip")
        if len(set(xs)) != len(xs):
            raise ConfigError("scan points must be distinct", key="points.x_m", value=list(xs),
                              allowed="distinct positions in m")
        object.__setattr__(self, "x_m", xs)
        ts = tuple(float(t) for t in self.tensions_N)
        if not ts or not all(math.isfinite(t) and 0 < t <= 100 for t in ts):
            raise ConfigError("tensions must be positive", key="tension.nominal_N", value=list(self.tensions_N),
                              allowed="one or more values 0 < T <= 100 N")
        if len({round(t, 2) for t in ts}) != len(ts):
            raise ConfigError("tensions must differ by at least 0.01 N (one archive block each)",
                              key="tension.nominal_N", value=list(ts), allowed="distinct tensions")
        object.__setattr__(self, "tensions_N", ts)
        memory = self.memory_estimate_bytes()
        if memory > MAX_POINT_MEMORY_BYTES:
            acq = self.acquisition
            raise ConfigError(f"one point would need about {memory / 2 ** 30:.1f} GiB of memory "
                              f"({self.quality.max_retries + 1} attempts x {acq.averages} bursts x {acq.n_samples} "
                              f"samples x 3 records)", key="acquisition.averages", value=acq.averages,
                              allowed=f"a plan needing at most {MAX_POINT_MEMORY_BYTES / 2 ** 30:g} GiB per point: "
                                      f"fewer averages, a shorter record or fewer retries")
        if not (math.isfinite(self.tension_settle_s) and 0 <= self.tension_settle_s <= 3600):
            raise ConfigError("tension settle time out of range", key="tension.settle_s",
                              value=self.tension_settle_s, allowed="0 .. 3600 s")
        # the chirp must be playable at this rate and length: fail here, not at the first burst
        try:
            self.excitation.validate_for(self.acquisition.fs_Hz, self.acquisition.n_samples)
        except ConfigError as exc:
            table = "acquisition" if exc.key in ("fs_Hz", "n_samples") else "excitation"
            key = {"n_samples": "record_s"}.get(exc.key or "", exc.key)
            raise ConfigError(f"the chirp cannot be played with this acquisition: {config_message(exc)}", key=f"{table}.{key}",
                              value=exc.value, allowed=exc.allowed) from exc
        lo, hi = self.quality.band_Hz
        if hi >= self.acquisition.fs_Hz / 2:
            raise ConfigError("quality band reaches the Nyquist frequency", key="quality.band_Hz",
                              value=list(self.quality.band_Hz), allowed=f"high < fs_Hz/2 = {self.acquisition.fs_Hz / 2:g} Hz")
        if lo < self.excitation.f_start_Hz or hi > self.excitation.f_stop_Hz:
            raise ConfigError("quality band must lie inside the chirp's sweep (no excitation outside it)",
                              key="quality.band_Hz", value=list(self.quality.band_Hz),
                              allowed=f"within {self.excitation.f_start_Hz:g} .. {self.excitation.f_stop_Hz:g} Hz")
        if hi - lo < 2 * self.acquisition.df_Hz:
            raise ConfigError("quality band narrower than two frequency lines", key="quality.band_Hz",
                              value=list(self.quality.band_Hz), allowed=f"wider than {2 * self.acquisition.df_Hz:g} Hz")

    # ------------------------------------------------------------------ derived
    @property
    def n_points(self) -> int:
        return len(self.x_m)

    def drive_waveform(self) -> np.ndarray:
        """The commanded burst at the amplifier input, V, shape (n_samples,)."""
        return burst_chirp(self.excitation, self.acquisition.fs_Hz, self.acquisition.n_samples)

    def memory_estimate_bytes(self) -> int:
        """Memory one point needs while it is measured, bytes: every attempt keeps its bursts' three float64
        records (command, monitor, velocity) until the point is written, plus one burst's working arrays
        (channels, spectra) and the drive."""
        acq = self.acquisition
        held = (self.quality.max_retries + 1) * acq.averages * acq.n_samples * 3 * 8
        return int(held + 32 * acq.n_samples * 8)

    def burst_count(self) -> int:
        """Bursts of the whole session when every point passes first time (no ranging bursts)."""
        return self.n_points * len(self.tensions_N) * self.acquisition.averages

    def estimated_duration_s(self, move_s: float = 2.0) -> float:
        """Wall time of the session on a real rig if every point passes first time, s.

        Counts the bursts (record length each), one ranging burst, one settle and ``move_s`` for each point,
        and the tension settle of every block; further ranging bursts and retries come on top.
        """
        acq = self.acquisition
        per_point = acq.averages * acq.record_s + acq.settle_s + move_s + acq.record_s
        return len(self.tensions_N) * (self.n_points * per_point + self.tension_settle_s)

    def as_dict(self) -> dict[str, Any]:
        """JSON-able form (for the archive's plan details and session.json)."""
        return {
            "x_m": list(self.x_m), "tensions_N": list(self.tensions_N),
            "excitation": asdict(self.excitation), "acquisition": asdict(self.acquisition),
            "quality": {**asdict(self.quality), "band_Hz": list(self.quality.band_Hz)},
            "tension_settle_s": self.tension_settle_s, "home_stage": self.home_stage,
            "n_samples": self.acquisition.n_samples, "df_Hz": self.acquisition.df_Hz,
        }

    def describe(self) -> str:
        """A human-readable summary of the plan (what will happen, in the units an operator uses)."""
        acq, ex, q = self.acquisition, self.excitation, self.quality
        xs_mm = ", ".join(f"{x * 1e3:.1f}" for x in self.x_m)
        lines = [
            f"scan plan: {self.n_points} points x {len(self.tensions_N)} tension block(s), "
            f"{acq.averages} bursts per point",
            f"  points [mm from left grip]: {xs_mm}",
            "  tensions [N]: " + ", ".join(f"{t:g}" for t in self.tensions_N)
            + f" (tolerance +/-{q.tension_tolerance_N:g} N, drift <= {q.max_tension_drift_N:g} N, "
              f"<= {q.max_tension_departure_N:g} N from the block's running median, settle {self.tension_settle_s:g} s)",
            f"  excitation: {ex.sweep} burst chirp {ex.f_start_Hz:g}-{ex.f_stop_Hz:g} Hz, {ex.amplitude_V:g} V peak, "
            f"{ex.burst_fraction:.0%} of the record, tapers {ex.taper_s * 1e3:g} ms",
            f"  acquisition: fs {acq.fs_Hz:g} Hz, record {acq.record_s:g} s ({acq.n_samples} samples, "
            f"{acq.df_Hz:g} Hz lines), settle {acq.settle_s:g} s, window {acq.window}",
            f"  quality gate: coherence >= {q.min_coherence:g} over "
            + (f"{1 - q.coherence_quantile:.0%} of " if q.coherence_quantile else "")
            + f"{q.band_Hz[0]:g}-{q.band_Hz[1]:g} Hz, "
            f"no overrange, no clipping, monitor check {'on' if q.check_monitor else 'off'}, "
            f"up to {q.max_retries} re-measure(s)",
            f"  estimated rig time: {self.estimated_duration_s() / 60:.1f} min "
            f"({self.burst_count()} bursts if every point passes first time)",
        ]
        return "\n".join(lines)

    # ------------------------------------------------------------------ limits
    def check_travel(self, limits_m: tuple[float, float]) -> tuple[float, float]:
        """Every point within the stage's ``(x_min, x_max)`` [m]; SafetyLimitError naming those outside."""
        lo, hi = (float(v) for v in limits_m)
        outside = [x for x in self.x_m if not lo <= x <= hi]
        if outside:
            raise SafetyLimitError(
                "scan points outside the stage limits "
                f"[{lo * 1e3:.2f}, {hi * 1e3:.2f}] mm: " + ", ".join(f"{x * 1e3:.2f} mm" for x in outside)
                + "; move the points (points.x_m) or fix the stage limits in the rig file")
        return lo, hi

    def check_source_limit(self, drive_V: np.ndarray, limit_V: float) -> None:
        """The drive waveform within the chirp source's own peak limit [V]; SafetyLimitError if not."""
        if float(np.max(np.abs(drive_V))) > float(limit_V):
            raise SafetyLimitError(
                f"chirp amplitude {self.excitation.amplitude_V:g} V exceeds the chirp source's limit "
                f"{float(limit_V):g} V (rig file [chirp_source] max_amplitude_V); lower excitation.amplitude_V")

    def check(self, rig: Any) -> PlanCheck:
        """Check the plan against an opened rig before anything moves or is energized.

        ``rig`` is a :class:`labstand.rig.Rig` (or anything with the same role attributes).
        Checks: every point within the stage limits; the drive waveform against the chirp source's own
        peak limit and the amplifier's voltage budget (input, output/bimorph rating, capacitive
        current); the vibrometer offering at least one range. (The chirp below Nyquist is checked
        when the plan is built.)

        Raises
        ------
        SafetyLimitError
            A point outside the stage limits, or a drive beyond the source's limit or the budget.
        ConfigError
            A setting the rig cannot do.
        """
        lo, hi = self.check_travel(rig.scan_stage.limits_m)
        drive = self.drive_waveform()
        self.check_source_limit(drive, rig.chirp_source.max_amplitude_V)
        budget = rig.check_drive(drive, self.acquisition.fs_Hz)
        ranges = tuple(float(r) for r in rig.vibrometer.available_ranges())
        if not ranges:
            raise ConfigError("the vibrometer reports no velocity range", key="vibrometer",
                              allowed="a controller with at least one range")
        log.info("plan checked: %d points within [%g, %g] m, drive peak %.3g V in / %.3g V out",
                 self.n_points, lo, hi, budget.peak_input_V, budget.peak_output_V)
        return PlanCheck(budget=budget, stage_limits_m=(lo, hi), vibrometer_ranges_m_s_per_V=ranges,
                         n_samples=self.acquisition.n_samples)
