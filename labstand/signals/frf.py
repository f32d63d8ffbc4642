"""H1, H2 and ordinary coherence from drive and response records.

Spectra are averaged over records (bursts) and, optionally, over overlapping segments within each
record (Welch style, for continuous records). With ``F`` the drive spectrum and ``X`` a response
spectrum of one windowed segment, summed over all segments of all records:

    S_ff = sum |F|^2,   S_xx = sum |X|^2,   S_fx = sum conj(F) X
    H1 = S_fx / S_ff,   H2 = S_xx / conj(S_fx),   coherence = |S_fx|^2 / (S_ff S_xx)

H1 and H2 are ratios of raw sums, so they are in response units per drive unit whatever the
window's scale; the window corrections matter for the reported auto-spectral densities, which
are one-sided and in unit^2/Hz (energy corrected, as ``scipy.signal.welch(scaling='density')``).

Lines where the estimate has no information are marked: H1/H2 are NaN and the coherence is 0
there (0, not NaN, so that a quality gate that takes the minimum coherence in a band fails
safely). That is the 0 Hz line when the mean is removed from an unwindowed record, and any line
where the drive (or, for H2, the cross spectrum) is exactly zero.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from labstand.errors import ConfigError, LabstandError
from labstand.signals.windows import WindowSpec, amplitude_correction, energy_correction

logger = logging.getLogger(__name__)

Detrend = Literal["constant", "none"]
Estimator = Literal["H1", "H2"]


class SignalShapeError(LabstandError, ValueError):
    """Drive and response arrays do not have shapes that fit together."""


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class FRFEstimate:
    """Averaged FRF estimate of every response channel against one drive.

    Attributes
    ----------
    f_Hz : numpy.ndarray, shape (n_freq,)
        Frequency lines [Hz], 0 .. fs/2 in steps of fs / n_fft.
    H1, H2 : numpy.ndarray, complex, shape (n_channels, n_freq)
        FRF estimates [response unit / drive unit]; NaN on lines without information.
    coherence : numpy.ndarray, shape (n_channels, n_freq)
        Ordinary coherence in [0, 1]; 0 on lines without information.
    G_ff : numpy.ndarray, shape (n_freq,)
        One-sided auto-spectral density of the windowed drive [drive unit^2 / Hz].
    G_xx : numpy.ndarray, shape (n_channels, n_freq)
        One-sided auto-spectral density of each windowed response [response unit^2 / Hz].
    n_averages : int
        Number of spectra averaged (records x segments per record).
    n_records : int
        Number of records (bursts) used.
    window : WindowSpec
        The window applied to each segment.
    fs_Hz : float
        Sample rate [Hz].
    n_fft, nperseg, noverlap : int
        FFT length, segment length and overlap [samples].
    detrend : str
        ``'constant'`` (segment mean removed before windowing) or ``'none'``.
    added_decay_rate_1_per_s : float
        Decay rate sigma the exponential window adds to every pole [1/s] (0 if none).
    amplitude_correction, energy_correction : float
        N/sum(w) and sqrt(N/sum(w^2)) of the response window.
    estimator : str
        The estimator returned by :attr:`H` (``'H1'`` or ``'H2'``).
    drive_unit : str
        Unit of the drive (e.g. ``'V'``, ``'N'``); '' if unknown.
    response_units : tuple of str
        Unit of each response channel; empty if unknown.
    channel_names : tuple of str
        Name of each response channel; empty if unknown.
    """

    f_Hz: np.ndarray
    H1: np.ndarray
    H2: np.ndarray
    coherence: np.ndarray
    G_ff: np.ndarray
    G_xx: np.ndarray
    n_averages: int
    n_records: int
    window: WindowSpec
    fs_Hz: float
    n_fft: int
    nperseg: int
    noverlap: int
    detrend: str
    added_decay_rate_1_per_s: float = 0.0
    amplitude_correction: float = 1.0
    energy_correction: float = 1.0
    estimator: str = "H1"
    drive_unit: str = ""
    response_units: tuple[str, ...] = field(default_factory=tuple)
    channel_names: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for name in ("f_Hz", "H1", "H2", "coherence", "G_ff", "G_xx"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))
        if self.estimator not in ("H1", "H2"):
            raise ConfigError("unknown estimator", key="estimator", value=self.estimator,
                              allowed="'H1' or 'H2'")

    @property
    def H(self) -> np.ndarray:
        """The estimate named by :attr:`estimator`, shape (n_channels, n_freq)."""
        return self.H1 if self.estimator == "H1" else self.H2

    @property
    def n_channels(self) -> int:
        """Number of response channels."""
        return int(self.H1.shape[0])

    @property
    def df_Hz(self) -> float:
        """Frequency resolution [Hz]."""
        return self.fs_Hz / self.n_fft

    def band(self, f_min_Hz: float, f_max_Hz: float) -> np.ndarray:
        """Boolean mask (n_freq,) of the lines with f_min_Hz <= f <= f_max_Hz."""
        return (self.f_Hz >= f_min_Hz) & (self.f_Hz <= f_max_Hz)

    def min_coherence(self, f_min_Hz: float, f_max_Hz: float) -> np.ndarray:
        """Lowest coherence of each channel in a band, shape (n_channels,).

        Raises
        ------
        ConfigError
            If the band holds no frequency line.
        """
        mask = self.band(f_min_Hz, f_max_Hz)
        if not mask.any():
            raise ConfigError("the band holds no frequency line", key="band",
                              value=(f_min_Hz, f_max_Hz),
                              allowed=f"within 0 .. {self.f_Hz[-1]:g} Hz, wider than {self.df_Hz:g} Hz")
        return self.coherence[:, mask].min(axis=1)

    def added_damping_ratio(self, f_n_Hz: float | np.ndarray) -> float | np.ndarray:
        """Damping ratio the exponential window adds to a mode of natural frequency ``f_n_Hz``.

        The window shifts each pole by -sigma, so zeta_added = sigma / (2 pi f_n).
        """
        return self.added_decay_rate_1_per_s / (2.0 * np.pi * np.asarray(f_n_Hz, dtype=float))

    def remove_window_damping(self, f_n_Hz: float | np.ndarray,
                              zeta_identified: float | np.ndarray) -> float | np.ndarray:
        """Damping ratio of the structure from one identified on these (windowed) FRFs."""
        return np.asarray(zeta_identified, dtype=float) - self.added_damping_ratio(f_n_Hz)


def _as_records(drive: np.ndarray, response: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    f = np.asarray(drive, dtype=float)
    x = np.asarray(response, dtype=float)
    if f.ndim == 1:
        f = f[np.newaxis, :]
    if f.ndim != 2:
        raise SignalShapeError(f"drive must be (n_records, n_samples) or (n_samples,); got shape {f.shape}")
    if x.ndim == 1:
        x = x[np.newaxis, np.newaxis, :]
    elif x.ndim == 2:
        x = x[:, np.newaxis, :]
    if x.ndim != 3:
        raise SignalShapeError("response must be (n_records, n_channels, n_samples) or "
                               f"(n_records, n_samples); got shape {x.shape}")
    if x.shape[0] != f.shape[0] or x.shape[2] != f.shape[1]:
        raise SignalShapeError(f"drive {f.shape} and response {x.shape} do not match: expected the same "
                               "number of records and samples")
    if f.shape[1] < 2:
        raise SignalShapeError(f"records need at least 2 samples; got {f.shape[1]}")
    return f, x


def _segments(a: np.ndarray, nperseg: int, step: int) -> np.ndarray:
    # (..., n_samples) -> (..., n_segments, nperseg); a view, no copy
    if nperseg == a.shape[-1]:
        return a[..., np.newaxis, :]
    return np.lib.stride_tricks.sliding_window_view(a, nperseg, axis=-1)[..., ::step, :]


def _spectra(a: np.ndarray, w: np.ndarray, nperseg: int, step: int, n_fft: int,
             detrend: str, *, light: bool = False) -> np.ndarray:
    seg = _segments(a, nperseg, step)
    if detrend == "constant":
        seg = seg - seg.mean(axis=-1, keepdims=True)
        seg *= w
    else:
        seg = seg * w
    if light:  # numpy's FFT: no import of scipy.fft (~0.2 s) for a caller that needs a few transforms
        return np.fft.rfft(seg, n=n_fft, axis=-1)
    import scipy.fft  # here, not at import: the measurement needs it, a model fit does not

    return scipy.fft.rfft(seg, n=n_fft, axis=-1, workers=-1)


def _onesided_density_scale(w: np.ndarray, fs_Hz: float, n_fft: int, n_freq: int) -> np.ndarray:
    scale = np.full(n_freq, 2.0 / (fs_Hz * float(np.sum(w * w))))
    scale[0] /= 2.0
    if n_fft % 2 == 0:
        scale[-1] /= 2.0
    return scale


@dataclass(frozen=True)
class RecordSpectra:
    """Raw spectral sums of each record (summed over its segments), before averaging over records.

    ``S_ff`` (n_records, n_freq), ``S_xx`` and ``S_fx`` (n_records, n_channels, n_freq): the sums of
    :func:`estimate_frf` kept per record, so that estimates over any selection (or resampling) of
    records are ``H1 = sum S_fx / sum S_ff`` and ``H2 = sum S_xx / conj(sum S_fx)``.
    """

    f_Hz: np.ndarray
    S_ff: np.ndarray
    S_xx: np.ndarray
    S_fx: np.ndarray


def record_spectra(drive: np.ndarray, response: np.ndarray, fs_Hz: float, *,
                   window: WindowSpec | str = "rectangular", detrend: Detrend = "constant",
                   band_Hz: tuple[float, float] | None = None) -> RecordSpectra:
    """Per-record spectral sums with one segment per record, as :func:`estimate_frf` forms them.

    Parameters are those of :func:`estimate_frf` (no Welch segmenting: bursts are records);
    ``band_Hz`` (lo, hi) keeps only the lines with lo <= f <= hi (``f_Hz`` says which).
    """
    if not (math.isfinite(fs_Hz) and fs_Hz > 0.0):
        raise ConfigError("sample rate must be positive", key="fs_Hz", value=fs_Hz, allowed="> 0 Hz")
    spec = WindowSpec.parse(window)
    f, x = _as_records(drive, response)
    n = f.shape[1]
    w_drive, w_resp = spec.arrays(n)
    F = _spectra(f, w_drive, n, n, n, detrend, light=True)[:, 0]            # (R, K)
    X = _spectra(x, w_resp, n, n, n, detrend, light=True)[:, :, 0]          # (R, C, K)
    f_Hz = np.fft.rfftfreq(n, 1.0 / fs_Hz)
    if band_Hz is not None:
        keep = slice(int(np.searchsorted(f_Hz, band_Hz[0], "left")), int(np.searchsorted(f_Hz, band_Hz[1], "right")))
        f_Hz, F, X = f_Hz[keep], F[:, keep], X[..., keep]
    return RecordSpectra(f_Hz=f_Hz, S_ff=F.real ** 2 + F.imag ** 2,
                         S_xx=X.real ** 2 + X.imag ** 2, S_fx=F.conj()[:, None, :] * X)


def estimate_frf(drive: np.ndarray, response: np.ndarray, fs_Hz: float, *,
                 window: WindowSpec | str = "rectangular",
                 detrend: Detrend = "constant",
                 nperseg: int | None = None,
                 noverlap: int | None = None,
                 n_fft: int | None = None,
                 estimator: Estimator = "H1",
                 drive_unit: str = "",
                 response_units: tuple[str, ...] = (),
                 channel_names: tuple[str, ...] = ()) -> FRFEstimate:
    """Estimate H1, H2 and the ordinary coherence, averaged over records and segments.

    Parameters
    ----------
    drive
        Measured drive, shape (n_records, n_samples) or (n_samples,) [drive unit].
    response
        Responses, shape (n_records, n_channels, n_samples) or (n_records, n_samples)
        [response unit].
    fs_Hz
        Sample rate [Hz].
    window
        A :class:`WindowSpec` or its text form (``'rectangular'``, ``'hann'``,
        ``'exponential:0.01'``, ``'force:0.1'`` ...). Default rectangular, right for bursts that
        decay inside the record.
    detrend
        ``'constant'`` removes each segment's mean before windowing (as scipy.signal.csd and
        pyFRF do); ``'none'`` keeps it.
    nperseg, noverlap
        Segment length and overlap [samples] for Welch-style averaging of continuous records.
        Default: one segment per record (no overlap); with ``nperseg`` given, ``noverlap``
        defaults to ``nperseg // 2``.
    n_fft
        FFT length (>= nperseg; zero-padding above). Default ``nperseg``.
    estimator
        Which estimate :attr:`FRFEstimate.H` returns.
    drive_unit, response_units, channel_names
        Carried into the result for labelling.

    Returns
    -------
    FRFEstimate
    """
    if not (math.isfinite(fs_Hz) and fs_Hz > 0.0):
        raise ConfigError("sample rate must be positive", key="fs_Hz", value=fs_Hz, allowed="> 0 Hz")
    if detrend not in ("constant", "none"):
        raise ConfigError("unknown detrend", key="detrend", value=detrend, allowed="'constant' or 'none'")
    if estimator not in ("H1", "H2"):
        raise ConfigError("unknown estimator", key="estimator", value=estimator, allowed="'H1' or 'H2'")
    spec = WindowSpec.parse(window)
    f, x = _as_records(drive, response)
    n_records, n_channels, n_samples = x.shape

    seg_len = n_samples if nperseg is None else int(nperseg)
    if not (2 <= seg_len <= n_samples):
        raise ConfigError("segment length out of range", key="nperseg", value=nperseg,
                          allowed=f"2 .. n_samples = {n_samples}")
    overlap = (0 if nperseg is None else seg_len // 2) if noverlap is None else int(noverlap)
    if not (0 <= overlap < seg_len):
        raise ConfigError("segment overlap out of range", key="noverlap", value=noverlap,
                          allowed=f"0 .. nperseg - 1 = {seg_len - 1}")
    fft_len = seg_len if n_fft is None else int(n_fft)
    if fft_len < seg_len:
        raise ConfigError("FFT shorter than a segment", key="n_fft", value=n_fft,
                          allowed=f">= nperseg = {seg_len}")
    step = seg_len - overlap

    w_drive, w_resp = spec.arrays(seg_len)
    F = _spectra(f, w_drive, seg_len, step, fft_len, detrend)      # (R, S, K)
    X = _spectra(x, w_resp, seg_len, step, fft_len, detrend)       # (R, C, S, K)
    n_segments = F.shape[1]
    n_avg = n_records * n_segments

    S_ff = np.sum(F.real ** 2 + F.imag ** 2, axis=(0, 1))
    S_xx = np.sum(X.real ** 2 + X.imag ** 2, axis=(0, 2))
    S_fx = np.einsum("rsk,rcsk->ck", F.conj(), X)

    undefined = S_ff <= 0.0
    if detrend == "constant" and np.all(w_drive == w_drive[0]) and fft_len == seg_len:
        # the mean was removed from an unwindowed segment: the DC line is zero up to round-off
        undefined = undefined.copy()
        undefined[0] = True
    with np.errstate(divide="ignore", invalid="ignore"):
        H1 = S_fx / S_ff
        H2 = S_xx / S_fx.conj()
        coherence = (S_fx.real ** 2 + S_fx.imag ** 2) / (S_ff * S_xx)
    bad = undefined[np.newaxis, :] | (S_xx <= 0.0)
    H1[:, undefined] = np.nan
    H2[bad | (S_fx == 0)] = np.nan
    coherence[bad] = 0.0
    # round-off can push |S_fx|^2 a hair above S_ff S_xx for a noise-free linear system
    np.clip(coherence, 0.0, 1.0, out=coherence)

    n_freq = S_ff.shape[0]
    G_ff = S_ff * _onesided_density_scale(w_drive, fs_Hz, fft_len, n_freq) / n_avg
    G_xx = S_xx * _onesided_density_scale(w_resp, fs_Hz, fft_len, n_freq) / n_avg

    if response_units and len(response_units) != n_channels:
        raise ConfigError("one unit per response channel expected", key="response_units",
                          value=response_units, allowed=f"{n_channels} entries")
    if channel_names and len(channel_names) != n_channels:
        raise ConfigError("one name per response channel expected", key="channel_names",
                          value=channel_names, allowed=f"{n_channels} entries")
    logger.debug("FRF: %d records x %d segments, %d channels, nperseg %d, window %s",
                 n_records, n_segments, n_channels, seg_len, spec.text)
    return FRFEstimate(
        f_Hz=np.fft.rfftfreq(fft_len, 1.0 / fs_Hz), H1=H1, H2=H2, coherence=coherence,
        G_ff=G_ff, G_xx=G_xx, n_averages=n_avg, n_records=n_records, window=spec, fs_Hz=float(fs_Hz),
        n_fft=fft_len, nperseg=seg_len, noverlap=overlap, detrend=detrend,
        added_decay_rate_1_per_s=spec.decay_rate_1_per_s(seg_len, fs_Hz),
        amplitude_correction=amplitude_correction(w_resp), energy_correction=energy_correction(w_resp),
        estimator=estimator, drive_unit=drive_unit, response_units=tuple(response_units),
        channel_names=tuple(channel_names))
