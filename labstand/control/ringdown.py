"""Damping from a ring-down: the poles of a free decay, fitted by the matrix pencil, and decay envelopes.

After the excitation stops, the sampled velocity of a linear loop (open or closed) is a sum of damped
exponentials, y[n] = sum_i a_i z_i^n + noise. The matrix pencil method (Hua and Sarkar 1990) finds the
z_i from the signal alone: the Hankel matrix of y has rank 2M for M modes; its dominant right singular
vectors V give the poles as the eigenvalues of pinv(V[:-1]) V[1:]. The poles, s_i = ln(z_i) fs, give
natural frequencies |s|/2 pi and damping ratios -Re(s)/|s| -- the same definitions as the model's
complex modes and the controller's closed-loop check, so prediction and measurement compare directly.

A mode's damping is that of the strongest fitted pole within a band around its frequency (a closed
loop also has poles of the estimator, the filter and other modes; the ring-down of mode k is carried by
its largest one). :func:`envelope_damping` is the classical second opinion: the slope of the log
Hilbert envelope of the band-passed signal, -zeta omega_n.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sl

from labstand.errors import ConfigError

# scipy.signal is imported inside the functions that filter: importing it costs ~1.5 s on a small
# machine, and the report, the fit and the live view load this module without filtering anything.

log = logging.getLogger(__name__)

#: Poles fitted unless asked otherwise: room for the three modes of the band, spillover, the
#: filter's and the estimator's poles (complex pairs count twice).
DEFAULT_ORDER = 24
#: Longest window the pencil is given [samples]: its cost is an SVD of a (2N/3 x N/3) Hankel matrix.
MAX_WINDOW = 2048
#: A mode's pole is searched within this relative distance of its expected frequency.
DEFAULT_BAND = 0.12


@dataclass(frozen=True)
class DecayPole:
    """One fitted pole of a free decay.

    frequency_Hz : natural frequency |s| / 2 pi [Hz]
    damping_ratio : -Re(s) / |s| [1]
    amplitude : |a| at the window's first sample, in the signal's unit (a complex pair counts both)
    """

    frequency_Hz: float
    damping_ratio: float
    amplitude: float

    def as_dict(self) -> dict:
        return {"frequency_Hz": self.frequency_Hz, "damping_ratio": self.damping_ratio, "amplitude": self.amplitude}


def matrix_pencil(y: np.ndarray, fs_Hz: float, order: int = DEFAULT_ORDER) -> tuple[np.ndarray, np.ndarray]:
    """Poles s [1/s] and complex amplitudes a of y[n] = sum a_i exp(s_i n / fs), by the matrix pencil.

    Parameters
    ----------
    y : (n,) real samples of a free decay
    fs_Hz : sample rate [Hz]
    order : number of exponentials (a real damped sinusoid is two); capped at the Hankel rank
    """
    y = np.asarray(y, dtype=float)
    n = y.size
    if n < 8:
        raise ConfigError("a ring-down window needs at least 8 samples", key="window", value=n, allowed=">= 8")
    pencil = max(2, n // 3)
    rows = n - pencil
    H = np.lib.stride_tricks.sliding_window_view(y, pencil + 1)[:rows]
    _, sv, Vh = sl.svd(H, full_matrices=False, lapack_driver="gesdd")
    m = int(min(order, np.count_nonzero(sv > sv[0] * 1e-13), pencil))
    V = Vh[:m].T
    z = np.linalg.eigvals(np.linalg.pinv(V[:-1]) @ V[1:])
    z = z[np.abs(z) > 1e-12]
    vander = z[None, :] ** np.arange(n)[:, None]
    amplitudes, *_ = np.linalg.lstsq(vander, y.astype(complex), rcond=None)
    return np.log(z) * fs_Hz, amplitudes


def fit_decay(y: np.ndarray, fs_Hz: float, order: int = DEFAULT_ORDER) -> tuple[DecayPole, ...]:
    """The oscillating poles of a free decay (upper half plane), lowest frequency first."""
    s, a = matrix_pencil(y, fs_Hz, order)
    keep = s.imag > 0
    poles = [DecayPole(frequency_Hz=float(abs(si) / (2 * np.pi)), damping_ratio=float(-si.real / abs(si)),
                       amplitude=float(2 * abs(ai))) for si, ai in zip(s[keep], a[keep])]
    return tuple(sorted(poles, key=lambda p: p.frequency_Hz))


def mode_pole(poles: tuple[DecayPole, ...], near_Hz: float, band: float = DEFAULT_BAND,
              min_amplitude: float = 1e-3) -> DecayPole | None:
    """The strongest pole within ``band`` (relative) of ``near_Hz``; None when there is none, or when it is
    weaker than ``min_amplitude`` times the strongest pole of the decay (the pencil's noise poles)."""
    inside = [p for p in poles if abs(p.frequency_Hz - near_Hz) <= band * near_Hz]
    if not inside:
        return None
    best = max(inside, key=lambda p: p.amplitude)
    return best if best.amplitude >= min_amplitude * max(p.amplitude for p in poles) else None


def _hilbert_envelope(x: np.ndarray) -> np.ndarray:
    from scipy import signal

    # zero-padded to twice the length: the FFT's wrap-around would join the record's loud start to its end
    return np.abs(signal.hilbert(x, N=2 * x.size)[:x.size])


def decay_window(y: np.ndarray, start: int, *, floor_fraction: float = 1e-3, tail_fraction: float = 0.1,
                 max_samples: int = MAX_WINDOW) -> slice:
    """The part of a record a pencil should see: from ``start`` until the decay reaches the noise.

    The window ends where the Hilbert envelope of y falls for good below max(10 x the RMS of the
    record's last ``tail_fraction``, ``floor_fraction`` x its value at ``start``), at most
    ``max_samples`` long.
    """
    y = np.asarray(y, dtype=float)
    start = int(max(0, min(start, y.size - 8)))
    env = _hilbert_envelope(y[start:])
    tail = y[-max(8, int(tail_fraction * y.size)):]
    level = max(10.0 * float(np.sqrt(np.mean(tail ** 2))), floor_fraction * float(env[:8].max()))
    above = np.flatnonzero(env > level)
    stop = start + (int(above[-1]) + 1 if above.size else env.size)
    stop = min(stop, start + int(max_samples), y.size)
    return slice(start, max(stop, start + 8))


def envelope(y: np.ndarray, fs_Hz: float, f_Hz: float, band: float = DEFAULT_BAND) -> np.ndarray:
    """Hilbert envelope of y band-passed (zero phase) around ``f_Hz`` (+-``band`` relative) [y's unit]."""
    from scipy import signal

    lo, hi = f_Hz * (1 - band), min(f_Hz * (1 + band), 0.45 * fs_Hz)
    sos = signal.butter(4, [lo, hi], btype="bandpass", fs=fs_Hz, output="sos")
    return _hilbert_envelope(signal.sosfiltfilt(sos, np.asarray(y, dtype=float)))


def envelope_damping(y: np.ndarray, fs_Hz: float, f_Hz: float, window: slice, band: float = DEFAULT_BAND,
                     depth: float = 1e-2) -> float:
    """Damping ratio from the slope of the log envelope: ln env = c - zeta omega t.

    The fit runs over ``window`` while the mode's envelope stays above ``depth`` times its start (below,
    the other modes' leakage and the noise flatten it); the band-pass and the Hilbert transform disturb
    the ends, so the first and last tenth of that stretch are left out.
    """
    env = envelope(y, fs_Hz, f_Hz, band)[window]
    below = np.flatnonzero(env < depth * env[: max(1, env.size // 20)].max())
    env = env[: below[0]] if below.size and below[0] > 16 else env
    n = env.size
    cut = slice(n // 10, n - n // 10)
    t = np.arange(n)[cut] / fs_Hz
    slope = np.polyfit(t, np.log(np.maximum(env[cut], np.finfo(float).tiny)), 1)[0]
    return float(-slope / (2 * np.pi * f_Hz))
