"""The analog anti-alias low-pass (the paper's Ithaco 350 Hz), discretised exactly for a linear hold.

The analog Butterworth or Bessel prototype is turned into a discrete filter by the first-order-hold
(triangle) discretisation: for an input that is piecewise linear between samples the discrete output
equals the analog output at the sample instants. The world runs it at its fine internal rate, where
the drive is exactly piecewise linear and the velocity nearly so.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import signal

from labstand.errors import ConfigError
from sim_backends.config import FilterConfig

log = logging.getLogger(__name__)

FILTER_KINDS: tuple[str, ...] = ("butterworth", "bessel")


@dataclass(frozen=True)
class DiscreteLowPass:
    """A low-pass as second-order sections at one sample rate.

    Attributes
    ----------
    sos : numpy.ndarray
        Shape (n_sections, 6), for :func:`scipy.signal.sosfilt`.
    fs_Hz : float
        The rate it was discretised for, Hz.
    config : FilterConfig
        The analog prototype.
    """

    sos: np.ndarray
    fs_Hz: float
    config: FilterConfig

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Filter along the last axis from rest (zero initial state)."""
        return signal.sosfilt(self.sos, x, axis=-1)

    def frequency_response(self, f_Hz: np.ndarray) -> np.ndarray:
        """Discrete response at ``f_Hz`` (complex), for checks against the analog prototype."""
        _, h = signal.sosfreqz(self.sos, worN=np.asarray(f_Hz, dtype=float), fs=self.fs_Hz)
        return h


def analog_prototype(config: FilterConfig) -> tuple[np.ndarray, np.ndarray, float]:
    """Zeros, poles (rad/s) and gain of the analog low-pass, -3 dB at ``cutoff_Hz``."""
    if config.kind not in FILTER_KINDS:
        raise ConfigError("unknown filter kind", key="daq.filter.kind", value=config.kind,
                          allowed=", ".join(FILTER_KINDS))
    wc = 2.0 * np.pi * config.cutoff_Hz
    if config.kind == "butterworth":
        return signal.butter(config.order, wc, analog=True, output="zpk")
    return signal.bessel(config.order, wc, analog=True, output="zpk", norm="mag")


@lru_cache(maxsize=32)
def discretise(config: FilterConfig, fs_Hz: float) -> DiscreteLowPass:
    """First-order-hold discretisation of the analog low-pass at ``fs_Hz``.

    The discrete poles are exp(p·dt) exactly; the zeros come from the FOH state-space model and the gain
    is set so that the DC gain is the analog one (1).
    """
    if not config.cutoff_Hz < fs_Hz / 2.0:
        raise ConfigError("the low-pass cutoff must be below the Nyquist frequency of the internal rate",
                          key="daq.filter.cutoff_Hz", value=config.cutoff_Hz, allowed=f"< {fs_Hz / 2:g} Hz")
    z, p, k = analog_prototype(config)
    A, B, C, D = signal.zpk2ss(z, p, k)
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), 1.0 / fs_Hz, method="foh")
    zd, _pd, _kd = signal.ss2zpk(Ad, Bd, Cd, Dd)
    pd = np.exp(p / fs_Hz)
    zd = zd[np.isfinite(zd)]
    dc = float(np.real(np.prod(1.0 - zd) / np.prod(1.0 - pd))) if zd.size else float(np.real(1.0 / np.prod(1.0 - pd)))
    sos = signal.zpk2sos(zd, pd, 1.0 / dc)
    log.debug("low-pass %s discretised at %g Hz: %d sections", config, fs_Hz, sos.shape[0])
    return DiscreteLowPass(sos=sos, fs_Hz=float(fs_Hz), config=config)
