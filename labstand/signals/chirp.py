"""Burst chirp excitation: a tapered swept sine followed by silence.

The sweep occupies the first ``burst_fraction`` of the record; the rest is zeros so that the
structure's response decays inside the record and a rectangular window gives a leakage-free FRF.
Raised-cosine ramps of ``taper_s`` seconds at both ends of the sweep make the waveform start and
end at exactly 0 V, which the amplifier safety rules demand (an AO channel holds its last value).

Phase laws (t in s, burst duration T in s, f0/f1 start/stop frequency in Hz):

- linear:       phi(t) = 2 pi (f0 t + (f1 - f0) t^2 / (2 T))
- logarithmic:  phi(t) = 2 pi f0 T / ln(k) (k^(t/T) - 1),  k = f1 / f0

so that the instantaneous frequency d(phi)/dt / (2 pi) runs from f0 to f1 over the burst.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from labstand.errors import ConfigError

logger = logging.getLogger(__name__)

SweepKind = Literal["linear", "log"]
_SWEEPS: tuple[str, ...] = ("linear", "log")


@dataclass(frozen=True)
class ChirpSpec:
    """What burst chirp to play. Defaults are the paper's: 0.1-325 Hz, 0.5 V peak.

    Parameters
    ----------
    f_start_Hz, f_stop_Hz
        Instantaneous frequency at the start and the end of the sweep [Hz]. ``f_stop_Hz`` must be
        above ``f_start_Hz`` and below the Nyquist frequency of the sample rate it is played at.
    amplitude_V
        Peak amplitude at the amplifier input [V] (the tapers only ever reduce it).
    sweep
        ``'linear'`` (constant sweep rate) or ``'log'`` (constant time per octave; needs f_start > 0).
    burst_fraction
        Part of the record occupied by the sweep, in (0, 1]; the rest is 0 V so the response decays.
    taper_s
        Length of each raised-cosine ramp at the start and the end of the sweep [s]. 0 disables
        the ramps (the waveform still starts at 0 V because the sine starts at phase 0).
    """

    f_start_Hz: float = 0.1
    f_stop_Hz: float = 325.0
    amplitude_V: float = 0.5
    sweep: SweepKind = "linear"
    burst_fraction: float = 0.5
    taper_s: float = 0.01

    def __post_init__(self) -> None:
        if self.sweep not in _SWEEPS:
            raise ConfigError("unknown sweep law", key="sweep", value=self.sweep,
                              allowed=" or ".join(repr(s) for s in _SWEEPS))
        if not (math.isfinite(self.f_start_Hz) and self.f_start_Hz >= 0.0):
            raise ConfigError("start frequency must be finite and >= 0 Hz", key="f_start_Hz",
                              value=self.f_start_Hz, allowed=">= 0 Hz")
        if self.sweep == "log" and self.f_start_Hz <= 0.0:
            raise ConfigError("a logarithmic sweep cannot start at 0 Hz", key="f_start_Hz",
                              value=self.f_start_Hz, allowed="> 0 Hz for sweep='log'")
        if not (math.isfinite(self.f_stop_Hz) and self.f_stop_Hz > self.f_start_Hz):
            raise ConfigError("stop frequency must be above the start frequency", key="f_stop_Hz",
                              value=self.f_stop_Hz, allowed=f"> f_start_Hz = {self.f_start_Hz} Hz")
        if not (math.isfinite(self.amplitude_V) and self.amplitude_V > 0.0):
            raise ConfigError("amplitude must be positive", key="amplitude_V",
                              value=self.amplitude_V, allowed="> 0 V")
        if not (0.0 < self.burst_fraction <= 1.0):
            raise ConfigError("burst fraction out of range", key="burst_fraction",
                              value=self.burst_fraction, allowed="0 < burst_fraction <= 1")
        if not (math.isfinite(self.taper_s) and self.taper_s >= 0.0):
            raise ConfigError("taper length must be >= 0 s", key="taper_s", value=self.taper_s,
                              allowed=">= 0 s")

    def burst_samples(self, n_samples: int) -> int:
        """Number of samples of the sweep in a record of ``n_samples``."""
        return max(2, int(round(self.burst_fraction * n_samples)))

    def validate_for(self, fs_Hz: float, n_samples: int) -> None:
        """Check that the chirp can be played at ``fs_Hz`` in a record of ``n_samples``.

        Raises
        ------
        ConfigError
            If ``f_stop_Hz`` is not below Nyquist, the record is too short, or the two tapers do
            not fit in the sweep.
        """
        if not (math.isfinite(fs_Hz) and fs_Hz > 0.0):
            raise ConfigError("sample rate must be positive", key="fs_Hz", value=fs_Hz,
                              allowed="> 0 Hz")
        if int(n_samples) != n_samples or n_samples < 4:
            raise ConfigError("record too short", key="n_samples", value=n_samples,
                              allowed="an integer >= 4")
        nyquist = fs_Hz / 2.0
        if self.f_stop_Hz >= nyquist:
            raise ConfigError("stop frequency must be below the Nyquist frequency", key="f_stop_Hz",
                              value=self.f_stop_Hz, allowed=f"< fs_Hz/2 = {nyquist:g} Hz")
        burst_s = self.burst_samples(int(n_samples)) / fs_Hz
        if 2.0 * self.taper_s > burst_s:
            raise ConfigError("the start and end tapers do not fit in the sweep", key="taper_s",
                              value=self.taper_s,
                              allowed=f"<= half the sweep duration = {burst_s / 2.0:g} s")

    def max_slew_rate_bound_V_per_s(self) -> float:
        """Upper bound of |du/dt| of the waveform [V/s], independent of the sample rate.

        For u = A w(t) sin(phi(t)) with a raised-cosine ramp w, |du/dt| <= A (max|w'| + 2 pi f_max)
        with max|w'| = pi / (2 taper_s). Safety checks can use this before any waveform exists.
        Without tapers (``taper_s == 0``) there is no such bound: the last sweep sample is forced
        to 0 V from wherever the sine is, a step of up to the amplitude in one sample, so the
        result is ``inf``.
        """
        if self.taper_s == 0.0:
            return math.inf
        return self.amplitude_V * (math.pi / (2.0 * self.taper_s) + 2.0 * math.pi * self.f_stop_Hz)


def _sweep_phase(spec: ChirpSpec, t_s: np.ndarray, duration_s: float) -> np.ndarray:
    f0, f1 = spec.f_start_Hz, spec.f_stop_Hz
    if spec.sweep == "linear":
        return 2.0 * np.pi * (f0 * t_s + (f1 - f0) * t_s ** 2 / (2.0 * duration_s))
    log_k = math.log(f1 / f0)
    # expm1 keeps the phase accurate at the start where k^(t/T) - 1 is tiny
    return 2.0 * np.pi * f0 * duration_s / log_k * np.expm1(log_k * t_s / duration_s)


def taper_envelope(n_burst: int, n_taper: int) -> np.ndarray:
    """Raised-cosine ramps up over ``n_taper`` samples, flat 1, ramp down to exactly 0.

    Parameters
    ----------
    n_burst
        Length of the envelope [samples].
    n_taper
        Length of each ramp [samples], including its zero end point; 0 or 1 gives a flat envelope.

    Returns
    -------
    numpy.ndarray, shape (n_burst,)
        The envelope, with ``env[0] == env[-1] == 0`` whenever ``n_taper >= 2``.
    """
    env = np.ones(n_burst)
    if n_taper >= 2:
        n_taper = min(n_taper, n_burst // 2)
        ramp = 0.5 * (1.0 - np.cos(np.pi * np.arange(n_taper) / (n_taper - 1)))
        env[:n_taper] = ramp
        env[n_burst - n_taper:] = ramp[::-1]
    return env


def burst_chirp(spec: ChirpSpec, fs_Hz: float, n_samples: int) -> np.ndarray:
    """Sample the burst chirp described by ``spec``.

    Parameters
    ----------
    spec
        The chirp.
    fs_Hz
        Sample rate [Hz].
    n_samples
        Record length [samples]; the sweep takes ``spec.burst_samples(n_samples)`` of them.

    Returns
    -------
    numpy.ndarray, shape (n_samples,), float64
        Waveform [V]. The first sample, the last sweep sample and everything after it are exactly
        0 V; ``max|u| <= spec.amplitude_V``.

    Raises
    ------
    ConfigError
        If the chirp cannot be played at this rate and length (see :meth:`ChirpSpec.validate_for`).
    """
    spec.validate_for(fs_Hz, n_samples)
    n_samples = int(n_samples)
    n_burst = spec.burst_samples(n_samples)
    # the sweep spans sample 0 .. n_burst-1, so the end frequency is reached at the last sample
    duration_s = (n_burst - 1) / fs_Hz
    t_s = np.arange(n_burst) / fs_Hz
    envelope = taper_envelope(n_burst, int(round(spec.taper_s * fs_Hz)) + 1 if spec.taper_s > 0 else 0)
    burst = spec.amplitude_V * envelope * np.sin(_sweep_phase(spec, t_s, duration_s))
    # without tapers the end of the sine is not at a zero crossing: force it so the AO ends at 0 V
    burst[0] = 0.0
    burst[-1] = 0.0
    out = np.zeros(n_samples)
    out[:n_burst] = burst
    logger.debug("burst chirp %s: %d of %d samples at %g Hz", spec, n_burst, n_samples, fs_Hz)
    return out


def instantaneous_frequency_Hz(spec: ChirpSpec, fs_Hz: float, n_samples: int) -> np.ndarray:
    """Instantaneous sweep frequency at each sample of the burst [Hz]; 0 after the burst.

    Returns
    -------
    numpy.ndarray, shape (n_samples,)
    """
    spec.validate_for(fs_Hz, n_samples)
    n_burst = spec.burst_samples(int(n_samples))
    duration_s = (n_burst - 1) / fs_Hz
    t_s = np.arange(n_burst) / fs_Hz
    if spec.sweep == "linear":
        f = spec.f_start_Hz + (spec.f_stop_Hz - spec.f_start_Hz) * t_s / duration_s
    else:
        f = spec.f_start_Hz * (spec.f_stop_Hz / spec.f_start_Hz) ** (t_s / duration_s)
    out = np.zeros(int(n_samples))
    out[:n_burst] = f
    return out


def peak_slew_rate_V_per_s(waveform_V: np.ndarray, fs_Hz: float) -> float:
    """Largest |du/dt| of a sampled waveform [V/s], from first differences.

    The DAC holds each sample and the amplifier follows the steps, so the sample-to-sample step
    times ``fs_Hz`` is the slew the amplifier sees. The implicit step from 0 V before the first
    sample and back to 0 V after the last one is included, because that is what the output does.

    Parameters
    ----------
    waveform_V
        Samples [V], shape (n_samples,) or (..., n_samples) (the maximum over all is returned).
    fs_Hz
        Sample rate [Hz].
    """
    u = np.asarray(waveform_V, dtype=float)
    if u.size == 0:
        return 0.0
    if not (math.isfinite(fs_Hz) and fs_Hz > 0.0):
        raise ConfigError("sample rate must be positive", key="fs_Hz", value=fs_Hz, allowed="> 0 Hz")
    padded = np.concatenate([np.zeros(u.shape[:-1] + (1,)), u, np.zeros(u.shape[:-1] + (1,))], axis=-1)
    return float(np.max(np.abs(np.diff(padded, axis=-1))) * fs_Hz)
