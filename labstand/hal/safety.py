"""The one voltage budget every drive waveform must pass before anything is energized."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from labstand.errors import ConfigError, SafetyLimitError
from labstand.hal.records import MonitorCheck

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BudgetReport:
    """What a waveform uses of the budget (all at the actuator unless noted).

    Attributes
    ----------
    peak_input_V : float
        max|u| at the amplifier input, V.
    peak_output_V : float
        gain·max|u|, V.
    peak_current_A : float
        C·gain·max|du/dt|, A (0 if the capacitance is unknown).
    """

    peak_input_V: float
    peak_output_V: float
    peak_current_A: float


#: The limits a budget holds; every one must be a positive finite number.
LIMITS: tuple[str, ...] = ("gain", "amplifier_output_limit_V", "rated_voltage_V", "input_limit_V", "capacitance_F",
                           "current_limit_A")
#: The ones a fully simulated rig may leave out with ``allow_missing_limits``.
WAIVABLE_LIMITS: tuple[str, ...] = LIMITS[2:]


@dataclass(frozen=True)
class VoltageBudget:
    """Limits of the chain source → amplifier → bimorph.

    Parameters
    ----------
    gain : float
        Amplifier gain, V/V.
    amplifier_output_limit_V : float
        The amplifier's own output limit, V (750 V for the Trek 50/750).
    rated_voltage_V : float or None
        The bimorph's rated voltage, V. The effective output limit is the smaller of the two.
    input_limit_V : float or None
        Largest allowed amplifier input, V.
    capacitance_F : float or None
        Actuator capacitance, F; with ``current_limit_A`` bounds the capacitive current.
    current_limit_A : float or None
        Amplifier output current limit, A.
    zero_tolerance_V : float
        How close to 0 V (at the input) the first and last samples must be, V.
    allow_missing_limits : bool
        Let ``rated_voltage_V``, ``input_limit_V``, ``capacitance_F`` and ``current_limit_A`` be None
        (that check is then skipped). Only a fully simulated rig that says ``allow_missing_limits = true``
        passes it; otherwise a missing limit is an error, never "unlimited".

    Raises
    ------
    ConfigError
        A limit that is missing (without ``allow_missing_limits``), zero, negative, NaN or infinite.
    """

    gain: float
    amplifier_output_limit_V: float
    rated_voltage_V: float | None = None
    input_limit_V: float | None = None
    capacitance_F: float | None = None
    current_limit_A: float | None = None
    zero_tolerance_V: float = 1e-3
    allow_missing_limits: bool = False

    def __post_init__(self) -> None:
        for name in LIMITS:
            value = getattr(self, name)
            if value is None and self.allow_missing_limits and name in WAIVABLE_LIMITS:
                continue
            if value is None:
                raise ConfigError("a voltage-budget limit is missing: a missing limit is an error, never "
                                  "'unlimited'", key=name, allowed="a positive number")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value)
                                                                                     and value > 0):
                raise ConfigError("a voltage-budget limit must be a positive finite number", key=name,
                                  value=value, allowed="> 0")
        if not (math.isfinite(self.zero_tolerance_V) and self.zero_tolerance_V >= 0):
            raise ConfigError("must be a finite number >= 0", key="zero_tolerance_V", value=self.zero_tolerance_V,
                              allowed=">= 0 V")

    @property
    def output_limit_V(self) -> float:
        """The real output limit: the smaller of the amplifier's limit and the bimorph's rating, V."""
        if self.rated_voltage_V is None:
            return self.amplifier_output_limit_V
        return min(self.amplifier_output_limit_V, self.rated_voltage_V)

    def check(self, samples_V: np.ndarray, fs_Hz: float) -> BudgetReport:
        """Check an amplifier-input waveform; raise SafetyLimitError naming the limit it breaks.

        Parameters
        ----------
        samples_V : numpy.ndarray
            Shape (n,), volts at the amplifier input.
        fs_Hz : float
            Sample rate, Hz (for du/dt).
        """
        u = np.asarray(samples_V, dtype=float)
        if u.ndim != 1 or u.size < 2:
            raise SafetyLimitError(f"drive waveform must be 1-D with at least 2 samples, got shape {u.shape}")
        if not np.all(np.isfinite(u)):
            raise SafetyLimitError("drive waveform contains NaN or inf samples")
        if not fs_Hz > 0:
            raise SafetyLimitError(f"sample rate must be > 0 Hz, got {fs_Hz!r}")
        if abs(u[0]) > self.zero_tolerance_V or abs(u[-1]) > self.zero_tolerance_V:
            raise SafetyLimitError(
                f"drive waveform must start and end at 0 V (±{self.zero_tolerance_V} V): first "
                f"{u[0]:.4g} V, last {u[-1]:.4g} V; an output holds its last value, so taper the chirp")
        peak_in = float(np.max(np.abs(u)))
        if self.input_limit_V is not None and peak_in > self.input_limit_V:
            raise SafetyLimitError(
                f"drive peak {peak_in:.4g} V exceeds the amplifier input limit {self.input_limit_V:.4g} V")
        peak_out = peak_in * self.gain
        if peak_out > self.output_limit_V:
            which = ("bimorph rated voltage" if self.rated_voltage_V is not None
                     and self.rated_voltage_V <= self.amplifier_output_limit_V else "amplifier output limit")
            raise SafetyLimitError(
                f"drive peak {peak_in:.4g} V × gain {self.gain:g} = {peak_out:.4g} V exceeds the {which} "
                f"{self.output_limit_V:.4g} V; lower the chirp amplitude to ≤ {self.output_limit_V / self.gain:.4g} V")
        current = 0.0
        if self.capacitance_F is not None:
            slope = float(np.max(np.abs(np.diff(u)))) * fs_Hz
            current = self.capacitance_F * self.gain * slope
            if self.current_limit_A is not None and current > self.current_limit_A:
                raise SafetyLimitError(
                    f"capacitive current C·gain·max|du/dt| = {self.capacitance_F:.3g} F × {self.gain:g} × "
                    f"{slope:.4g} V/s = {current:.4g} A exceeds the current limit {self.current_limit_A:.4g} A")
        log.debug("budget ok: in %.4g V, out %.4g V, current %.4g A", peak_in, peak_out, current)
        return BudgetReport(peak_input_V=peak_in, peak_output_V=peak_out, peak_current_A=current)


def check_source_waveform(samples_V: np.ndarray, fs_Hz: float, *, max_amplitude_V: float, source: str,
                          zero_tolerance_V: float = 1e-3) -> np.ndarray:
    """A source's own checks on a drive waveform before it is loaded; nothing is output.

    Parameters
    ----------
    samples_V : numpy.ndarray
        Shape (n,), volts at the source output.
    fs_Hz : float
        Sample rate, Hz.
    max_amplitude_V : float
        The source's peak limit, V.
    source : str
        Named in the error messages (``"AO"``, ``"source"``).
    zero_tolerance_V : float
        How close to 0 V the first and last samples must be, V: an output holds its last value.

    Returns
    -------
    numpy.ndarray
        A read-only float copy of the waveform, shape (n,).
    """
    u = np.array(samples_V, dtype=float)
    if u.ndim != 1 or u.size < 2 or not np.all(np.isfinite(u)):
        raise SafetyLimitError(f"drive must be finite and 1-D with >= 2 samples, got shape {u.shape}")
    if not fs_Hz > 0:
        raise SafetyLimitError(f"sample rate must be > 0 Hz, got {fs_Hz!r}")
    peak = float(np.max(np.abs(u)))
    if peak > max_amplitude_V:
        raise SafetyLimitError(f"drive peak {peak:.4g} V exceeds the {source} limit {max_amplitude_V:.4g} V")
    if abs(u[0]) > zero_tolerance_V or abs(u[-1]) > zero_tolerance_V:
        raise SafetyLimitError(f"drive must start and end at 0 V (first {u[0]:.4g}, last {u[-1]:.4g} V): "
                               "an output holds its last value")
    u.setflags(write=False)
    return u


def compare_monitor(input_V: np.ndarray, monitor_V: np.ndarray, *, gain: float, monitor_ratio: float,
                    tolerance: float) -> MonitorCheck:
    """The amplifier's monitor read-back after a burst against gain x input.

    Parameters
    ----------
    input_V, monitor_V : (n,) amplifier input and monitor output, V
    gain : amplifier gain, V/V
    monitor_ratio : monitor volts per output volt (e.g. 0.01 for 1 V per 100 V)
    tolerance : largest allowed RMS(measured - expected) / RMS(expected)

    Returns
    -------
    MonitorCheck with the relative RMS error and the least-squares gain the monitor implies.
    """
    u = np.asarray(input_V, dtype=float)
    m = np.asarray(monitor_V, dtype=float)
    if u.shape != m.shape or u.ndim != 1:
        raise ValueError(f"input and monitor must be 1-D of equal length, got {u.shape} and {m.shape}")
    expected = gain * u
    measured = m / monitor_ratio
    scale = float(np.sqrt(np.mean(expected ** 2)))
    if scale == 0:
        rel, gain_est = float(np.sqrt(np.mean(measured ** 2))), 0.0
    else:
        rel = float(np.sqrt(np.mean((measured - expected) ** 2))) / scale
        gain_est = float(np.dot(u, measured) / np.dot(u, u))
    ok = rel <= tolerance
    if not ok:
        log.warning("monitor disagrees with gain x input: rel. error %.3g > %.3g (gain estimate %.4g)",
                    rel, tolerance, gain_est)
    return MonitorCheck(ok=ok, rel_error=rel, gain_estimate=gain_est, tolerance=tolerance)
