"""Periodic excitations: periodic chirp, random-phase multisine and stepped sine, leakage-free by design.

Each is one period of N samples (T = N / fs, lines at k / T) repeated for ``transient_periods`` (kept in
the raw data, left out of the FRF: the strip's transient decays in them) plus ``periods`` measured periods,
and closed by one more sample: the first sample of the next period, which is 0 V. Every period starts at
an exact zero of the waveform, so the drive starts and ends at 0 V as the amplifier's rules demand, and a
rectangular window over whole periods sees an exactly periodic input: no leakage, whatever the damping.

- **periodic chirp**: a linear sweep over one period from k0 / T to k1 / T (the session's band rounded
  outward to lines, k0 + k1 even so the sweep's phase closes at a multiple of 2 pi and the repeated
  waveform is smooth);
- **random-phase multisine**: equal-amplitude cosines on every line k0 .. k1 with phases drawn from
  ``phase_seed``, shifted in time to start at a zero crossing (so they stay a random-phase multisine);
- **stepped sine**: one line at a time, sin(2 pi k n / N), for a linearity check against the broadband FRF.

A raised-cosine ramp of ``taper_s`` at the very start (inside the first, discarded period) softens the
switch-on; the peak of the samples is the requested amplitude.
"""

from __future__ import annotations

import math

import numpy as np

from labstand.errors import ConfigError


def excited_lines(f_start_Hz: float, f_stop_Hz: float, fs_Hz: float, n_period: int, even_sum: bool = False) -> tuple[int, int]:
    """First and last line (k0, k1) covering ``f_start_Hz .. f_stop_Hz`` on the grid k fs / n_period.

    ``even_sum`` makes k0 + k1 even (by moving k1 up one line) for a periodic chirp.
    """
    T = n_period / fs_Hz
    k0 = int(math.floor(f_start_Hz * T + 1e-9))
    k1 = int(math.ceil(f_stop_Hz * T - 1e-9))
    if even_sum and (k0 + k1) % 2:
        k1 += 1
    if not k1 < n_period / 2:
        raise ConfigError("the excitation's top line must be below the Nyquist frequency", key="f_stop_Hz",
                          value=f_stop_Hz, allowed=f"< {fs_Hz / 2:g} Hz less one line ({fs_Hz / n_period:g} Hz)")
    return k0, k1


def periodic_chirp_period(f_start_Hz: float, f_stop_Hz: float, fs_Hz: float, n_period: int) -> np.ndarray:
    """One period of a linear chirp from line k0 to k1 (unit peak), starting and ending at 0."""
    k0, k1 = excited_lines(f_start_Hz, f_stop_Hz, fs_Hz, n_period, even_sum=True)
    T = n_period / fs_Hz
    t = np.arange(n_period) / fs_Hz
    phase = 2.0 * np.pi * (k0 / T * t + (k1 - k0) / T * t ** 2 / (2.0 * T))
    return np.sin(phase)


def multisine_period(f_start_Hz: float, f_stop_Hz: float, fs_Hz: float, n_period: int, seed: int) -> np.ndarray:
    """One period of a random-phase multisine on every line k0 .. k1 (unit peak), starting at a zero.

    Phases are uniform on [0, 2 pi) from ``numpy.random.default_rng(seed)``; the waveform is then delayed
    to a rising zero crossing, found on the continuous sum (so the first sample is 0 to round-off).
    """
    k0, k1 = excited_lines(f_start_Hz, f_stop_Hz, fs_Hz, n_period)
    k0 = max(k0, 1)  # no DC line: a multisine has zero mean
    lines = np.arange(k0, k1 + 1)
    phases = np.random.default_rng(seed).uniform(0.0, 2.0 * np.pi, lines.size)

    def value(u: float) -> float:  # u = t / T in [0, 1)
        return float(np.sum(np.cos(2.0 * np.pi * lines * u + phases)))

    fine = 8 * n_period
    spectrum = np.zeros(fine // 2 + 1, dtype=complex)
    spectrum[lines] = np.exp(1j * phases)
    x = np.fft.irfft(spectrum, fine) * fine / 2.0
    rising = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    if rising.size == 0:  # pragma: no cover - a zero-mean periodic signal always crosses upward
        raise ConfigError("the multisine has no zero crossing", key="phase_seed", value=seed)
    i = int(rising[0])
    from scipy.optimize import brentq  # scipy.optimize costs ~0.3 s to import; kept_periods (a fit) needs none of it

    u0 = brentq(value, i / fine, (i + 1) / fine, xtol=1e-15)
    shifted = phases + 2.0 * np.pi * lines * u0
    spectrum = np.zeros(n_period // 2 + 1, dtype=complex)
    spectrum[lines] = np.exp(1j * shifted)
    period = np.fft.irfft(spectrum, n_period)
    period[0] = 0.0  # it is 0 to round-off; make it exactly so
    return period / np.max(np.abs(period))


def stepped_sine_period(frequency_Hz: float, fs_Hz: float, n_period: int) -> tuple[np.ndarray, int]:
    """One period of sin(2 pi k n / N) at the line k nearest ``frequency_Hz``, and that line."""
    k = int(round(frequency_Hz * n_period / fs_Hz))
    if not 0 < k < n_period / 2:
        raise ConfigError("stepped-sine line outside 0 .. Nyquist", key="stepped_sine_Hz", value=frequency_Hz,
                          allowed=f"between {fs_Hz / n_period:g} and {fs_Hz / 2:g} Hz")
    return np.sin(2.0 * np.pi * k * np.arange(n_period) / n_period), k


def repeat_period(period: np.ndarray, n_periods: int, amplitude_V: float, taper_samples: int) -> np.ndarray:
    """``n_periods`` copies of ``period`` plus the closing sample, ramped in over ``taper_samples``, scaled
    to ``amplitude_V`` peak. The result starts and ends at 0 V (the period starts at an exact zero)."""
    x = np.concatenate([np.tile(period, n_periods), period[:1]])
    if taper_samples >= 2:
        ramp = 0.5 * (1.0 - np.cos(np.pi * np.arange(taper_samples) / (taper_samples - 1)))
        x[:taper_samples] *= ramp
    peak = float(np.max(np.abs(x)))
    return x * (amplitude_V / peak)


def kept_periods(records: np.ndarray, period_samples: int, first: int, count: int) -> np.ndarray:
    """The kept periods of records (..., n_samples) as segments (..., count, period_samples)."""
    x = np.asarray(records)
    start, stop = first * period_samples, (first + count) * period_samples
    if x.shape[-1] < stop:
        raise ValueError(f"records of {x.shape[-1]} samples hold no {first} + {count} periods of {period_samples}")
    return x[..., start:stop].reshape(x.shape[:-1] + (count, period_samples))
