"""Offline FRF estimation from recorded time data, and peak picking on the result.

:func:`reprocess_time_data` is the single entry point the ``labstand reprocess`` command and the
fit code build on: whatever reader produced the :class:`~labstand.io.TimeData` (archive, .npy,
CSV, UFF 58), the FRFs are estimated the same way as during a measurement.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from labstand.errors import ConfigError, DataFormatError
from labstand.io.timedata import TimeData
from labstand.signals.frf import Detrend, Estimator, FRFEstimate, estimate_frf
from labstand.signals.peaks import find_peaks
from labstand.signals.windows import WindowSpec

logger = logging.getLogger(__name__)


#: A single continuous record is cut into Welch segments of about this fraction of its length (a power of 2).
WELCH_SEGMENT_FRACTION = 1 / 8
#: ... but never shorter than this many samples.
MIN_WELCH_SEGMENT = 256
ONE_AVERAGE_NOTE = "1 average: coherence is 1 by construction and says nothing about the data"


def welch_segments(n_samples: int) -> tuple[int, int]:
    """(nperseg, noverlap) for Welch averaging of one continuous record of ``n_samples`` samples: the
    largest power of 2 not above an eighth of the record (at least 256 samples), with 50 % overlap,
    which gives about 15 averages."""
    target = max(int(n_samples * WELCH_SEGMENT_FRACTION), MIN_WELCH_SEGMENT)
    nperseg = min(1 << (target.bit_length() - 1), n_samples)
    return nperseg, nperseg // 2


def averaging_text(est: FRFEstimate) -> str:
    """One line saying how the estimate was averaged (for the command line and the report)."""
    seg_s = est.nperseg / est.fs_Hz
    if est.n_records == 1 and est.n_averages > 1:
        text = (f"1 continuous record: Welch averaging over {est.n_averages} segments of {est.nperseg} samples "
                f"({seg_s:.3g} s, {est.df_Hz:.4g} Hz lines), {100 * est.noverlap / est.nperseg:.0f} % overlap, "
                f"window {est.window.text}")
    else:
        text = (f"{est.n_records} record(s) x {est.n_averages // max(est.n_records, 1)} segment(s) = "
                f"{est.n_averages} averages of {est.nperseg} samples ({est.df_Hz:.4g} Hz lines), window "
                f"{est.window.text}")
    return text + ("; " + ONE_AVERAGE_NOTE if est.n_averages == 1 else "")


def reprocess_time_data(data: TimeData, estimator: Estimator = "H1",
                        window: WindowSpec | str | None = None,
                        averages: int | None = None, *,
                        drive_channel: int | None = None,
                        detrend: Detrend = "constant",
                        nperseg: int | None = None,
                        noverlap: int | None = None,
                        n_fft: int | None = None) -> FRFEstimate:
    """Estimate FRFs of every response channel of ``data`` against its drive.

    Parameters
    ----------
    data
        Recorded records (from any reader in :mod:`labstand.io` or the archive).
    estimator
        ``'H1'`` (default; noise on the response) or ``'H2'`` (noise on the drive); both are
        computed, this picks :attr:`FRFEstimate.H`.
    window
        :class:`WindowSpec` or text form; see :mod:`labstand.signals.windows`. Default rectangular
        (bursts and impacts that decay inside each record), but Hann when one continuous record is
        cut into Welch segments.
    averages
        Use the first ``averages`` records; None uses all.
    drive_channel
        For data without a drive (e.g. UFF files with the force as one more channel): the index of
        the response channel to use as the drive.
    detrend, nperseg, noverlap, n_fft
        As in :func:`labstand.signals.frf.estimate_frf`. A single record with no ``nperseg`` is cut
        into Welch segments (:func:`welch_segments`: ~15 averages, 50 % overlap), since one average
        gives a coherence of 1 by construction; :func:`averaging_text` says what was chosen.

    Returns
    -------
    FRFEstimate

    Raises
    ------
    DataFormatError
        If the data has no drive and none was chosen, or ``averages`` exceeds the records.
    ConfigError
        For an unknown estimator, window or segment setting.
    """
    if estimator not in ("H1", "H2"):
        raise ConfigError("unknown estimator", key="--estimator", value=estimator, allowed="'H1' or 'H2'")
    if averages is not None and (int(averages) != averages or averages < 1):
        raise ConfigError("number of averages must be a positive integer", key="--averages",
                          value=averages, allowed=f"1 .. {data.n_records}, or none for all")
    if drive_channel is not None:
        data = data.with_drive_channel(drive_channel)
    if data.drive is None:
        where = ", ".join(str(p) for p in data.source) or "<memory>"
        names = ", ".join(f"{i} = {n}" for i, n in enumerate(data.channel_names))
        hint = (f"choose the channel that holds the excitation with --drive-channel ({names})" if data.n_channels >= 2
                else "this data has a single channel, so it cannot give an FRF (output-only data)")
        raise DataFormatError(f"{where}: no drive channel, so no FRF can be formed; {hint}")
    data = data.first_records(None if averages is None else int(averages))
    if nperseg is None and data.n_records == 1 and noverlap is None and n_fft is None:
        nperseg, noverlap = welch_segments(data.n_samples)
        if window is None:
            window = "hann"
    window = "rectangular" if window is None else window
    logger.info("reprocessing %d records of %s with %s, window %s", data.n_records,
                [str(p) for p in data.source], estimator, WindowSpec.parse(window).text)
    return estimate_frf(data.drive, data.responses, data.fs_Hz, window=window, detrend=detrend,
                        nperseg=nperseg, noverlap=noverlap, n_fft=n_fft, estimator=estimator,
                        drive_unit=data.drive_unit, response_units=data.response_units,
                        channel_names=data.channel_names)


@dataclass(frozen=True)
class FRFPeak:
    """One resonance peak of |H|.

    Attributes
    ----------
    f_Hz : float
        Frequency of the line with the local maximum [Hz].
    index : int
        Index of that line in ``f_Hz``.
    magnitude : float
        |H| there [response unit / drive unit].
    prominence_dB : float
        Height above the higher of the two surrounding minima [dB].
    coherence : float or None
        Coherence at the line, if given.
    """

    f_Hz: float
    index: int
    magnitude: float
    prominence_dB: float
    coherence: float | None = None


def find_frf_peaks(f_Hz: np.ndarray, H: np.ndarray, *, prominence_dB: float = 6.0,
                   min_rel_level_dB: float | None = None,
                   f_min_Hz: float | None = None, f_max_Hz: float | None = None,
                   coherence: np.ndarray | None = None) -> tuple[FRFPeak, ...]:
    """Local maxima of |H| that stand out by at least ``prominence_dB``.

    Parameters
    ----------
    f_Hz
        Frequency lines [Hz], shape (n_freq,).
    H
        One FRF, shape (n_freq,) (complex or magnitude). NaN lines are ignored.
    prominence_dB
        Minimum prominence of a peak in dB of |H|.
    min_rel_level_dB
        If given, also require |H| within this many dB of the largest |H| in the band
        (e.g. -20 keeps peaks no more than 20 dB below the highest).
    f_min_Hz, f_max_Hz
        Band to search (inclusive); default the whole axis.
    coherence
        Coherence per line, shape (n_freq,), reported with each peak.

    Returns
    -------
    tuple of FRFPeak, in increasing frequency
    """
    f = np.asarray(f_Hz, dtype=float)
    mag = np.abs(np.asarray(H))
    if mag.shape != f.shape:
        raise ConfigError("H must have one value per frequency line", key="H", value=mag.shape,
                          allowed=f"shape {f.shape}")
    if prominence_dB <= 0:
        raise ConfigError("prominence must be positive", key="prominence_dB", value=prominence_dB,
                          allowed="> 0 dB")
    band = np.isfinite(mag) & (mag > 0)
    if f_min_Hz is not None:
        band &= f >= f_min_Hz
    if f_max_Hz is not None:
        band &= f <= f_max_Hz
    if band.sum() < 3:
        return ()
    # lines outside the band (or NaN) sit just below the band's lowest level: finite, so find_peaks
    # can measure prominences across them, and never a peak themselves
    level_dB = np.empty(f.shape)
    level_dB[band] = 20.0 * np.log10(mag[band])
    level_dB[~band] = level_dB[band].min() - 1.0
    idx, prominences = find_peaks(level_dB, prominence=prominence_dB)
    top = level_dB[band].max()
    peaks = []
    for i, prom in zip(idx, prominences):
        # a maximum at the band's first or last line is the flank of something outside it, not a resonance
        if not band[i] or i == 0 or i == f.size - 1 or not (band[i - 1] and band[i + 1]):
            continue
        if min_rel_level_dB is not None and level_dB[i] < top + min_rel_level_dB:
            continue
        coh = None if coherence is None else float(np.asarray(coherence)[i])
        peaks.append(FRFPeak(f_Hz=float(f[i]), index=int(i), magnitude=float(mag[i]),
                             prominence_dB=float(prom), coherence=coh))
    return tuple(peaks)
