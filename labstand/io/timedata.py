"""The one in-memory form of external time data that every reader returns."""

from __future__ import annotations

import logging
import math
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labstand.errors import DataFormatError

logger = logging.getLogger(__name__)

#: Largest sample magnitude accepted. H1 and coherence multiply fourth powers of the spectra, which
#: overflow float64 (turning every line into NaN without a word) long before 1e308: 1e30 is far beyond
#: any physical record in any unit and leaves room for 2^22 samples and many averages.
MAX_SAMPLE_MAGNITUDE = 1e30


def _check_samples(a: np.ndarray, where: str, what: str) -> None:
    if a.size and not np.all(np.isfinite(a)):
        raise DataFormatError(f"{where}: expected finite {what} samples, found NaN or inf")
    if a.size and float(np.max(np.abs(a))) > MAX_SAMPLE_MAGNITUDE:
        raise DataFormatError(f"{where}: expected {what} samples of magnitude <= {MAX_SAMPLE_MAGNITUDE:g}, found "
                              f"{float(np.max(np.abs(a))):.3g} (the spectra would overflow)")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class TimeData:
    """Sampled drive and response records, as read from a file (or several).

    Attributes
    ----------
    fs_Hz : float
        Sample rate [Hz].
    drive : numpy.ndarray or None, shape (n_records, n_samples)
        Drive (excitation) records in ``drive_unit``; None for output-only data.
    responses : numpy.ndarray, shape (n_records, n_channels, n_samples)
        Response records, channel ``i`` in ``response_units[i]``.
    drive_unit : str
        Unit of the drive ('' if unknown or no drive).
    response_units : tuple of str, length n_channels
    drive_name : str
        Name of the drive channel ('' if no drive).
    channel_names : tuple of str, length n_channels
    source : tuple of pathlib.Path
        The file(s) the data came from, record order.
    metadata : Mapping
        Read-only format-specific facts (headers, repairs made while reading ...).
    """

    fs_Hz: float
    drive: np.ndarray | None
    responses: np.ndarray
    drive_unit: str = ""
    response_units: tuple[str, ...] = ()
    drive_name: str = ""
    channel_names: tuple[str, ...] = ()
    source: tuple[Path, ...] = ()
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        where = ", ".join(str(p) for p in self.source) or "<memory>"
        if not (isinstance(self.fs_Hz, (int, float)) and math.isfinite(self.fs_Hz) and self.fs_Hz > 0):
            raise DataFormatError(f"{where}: sample rate must be a positive number, found {self.fs_Hz!r}")
        resp = np.asarray(self.responses)
        if resp.ndim != 3:
            raise DataFormatError(f"{where}: responses must be (n_records, n_channels, n_samples), "
                                  f"found shape {resp.shape}")
        object.__setattr__(self, "responses", _readonly(resp))
        _check_samples(self.responses, where, "response")
        if self.drive is not None:
            drv = np.asarray(self.drive)
            if drv.shape != (resp.shape[0], resp.shape[2]):
                raise DataFormatError(f"{where}: drive must be (n_records, n_samples) = "
                                      f"{(resp.shape[0], resp.shape[2])}, found shape {drv.shape}")
            object.__setattr__(self, "drive", _readonly(drv))
            _check_samples(self.drive, where, "drive")
        n_ch = resp.shape[1]
        names = tuple(self.channel_names) or tuple(f"response{i + 1}" for i in range(n_ch))
        units = tuple(self.response_units) or ("",) * n_ch
        if len(names) != n_ch or len(units) != n_ch:
            raise DataFormatError(f"{where}: {n_ch} response channels but {len(names)} names and "
                                  f"{len(units)} units")
        object.__setattr__(self, "channel_names", names)
        object.__setattr__(self, "response_units", units)
        object.__setattr__(self, "source", tuple(Path(p) for p in self.source))
        object.__setattr__(self, "metadata", types.MappingProxyType(dict(self.metadata)))

    @property
    def n_records(self) -> int:
        return int(self.responses.shape[0])

    @property
    def n_channels(self) -> int:
        return int(self.responses.shape[1])

    @property
    def n_samples(self) -> int:
        return int(self.responses.shape[2])

    @property
    def duration_s(self) -> float:
        """Length of one record [s]."""
        return self.n_samples / self.fs_Hz

    def t_s(self) -> np.ndarray:
        """Time of each sample from the start of a record [s], shape (n_samples,)."""
        return np.arange(self.n_samples) / self.fs_Hz

    def with_drive_channel(self, index: int) -> "TimeData":
        """Use response channel ``index`` as the drive (e.g. a force stored as a UFF channel).

        Raises
        ------
        DataFormatError
            If the data already has a drive or ``index`` is not a channel.
        """
        where = ", ".join(str(p) for p in self.source) or "<memory>"
        if self.drive is not None:
            raise DataFormatError(f"{where}: already has a drive ('{self.drive_name}'); "
                                  "--drive-channel applies to data whose excitation is one of its channels")
        if self.n_channels < 2:
            raise DataFormatError(f"{where}: --drive-channel {index}: the data has a single channel "
                                  f"('{self.channel_names[0]}'), so none would be left as the response")
        if not -self.n_channels <= index < self.n_channels:
            raise DataFormatError(f"{where}: --drive-channel {index} not available: the channels are "
                                  + ", ".join(f"{i} = {n}" for i, n in enumerate(self.channel_names)))
        index %= self.n_channels
        keep = [i for i in range(self.n_channels) if i != index]
        return TimeData(fs_Hz=self.fs_Hz, drive=self.responses[:, index, :],
                        responses=self.responses[:, keep, :], drive_unit=self.response_units[index],
                        response_units=tuple(self.response_units[i] for i in keep),
                        drive_name=self.channel_names[index],
                        channel_names=tuple(self.channel_names[i] for i in keep),
                        source=self.source, metadata=dict(self.metadata))

    def first_records(self, n: int | None) -> "TimeData":
        """The same data restricted to the first ``n`` records (all of them if ``n`` is None)."""
        if n is None:
            return self
        if not 1 <= n <= self.n_records:
            where = ", ".join(str(p) for p in self.source) or "<memory>"
            raise DataFormatError(f"{where}: asked for the first {n} records; expected 1..{self.n_records}")
        return TimeData(fs_Hz=self.fs_Hz, drive=None if self.drive is None else self.drive[:n],
                        responses=self.responses[:n], drive_unit=self.drive_unit,
                        response_units=self.response_units, drive_name=self.drive_name,
                        channel_names=self.channel_names, source=self.source,
                        metadata=dict(self.metadata))


def sample_rate_from_time(t_s: np.ndarray, where: str, max_grid_error: float = 0.1) -> float:
    """Sample rate [Hz] from a time column, checking that the sampling is uniform.

    The time of every sample must lie within ``max_grid_error`` sample steps of the uniform grid
    through the first and last sample: that tolerates a time column rounded when it was written
    as text, yet catches a missing or repeated sample.

    Raises
    ------
    DataFormatError
        Naming ``where`` if the time axis is too short, not increasing or not uniform.
    """
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise DataFormatError(f"{where}: expected a time axis with at least 2 samples, found {t.size}")
    dt = np.diff(t)
    if not np.all(np.isfinite(t)) or np.any(dt <= 0):
        bad = int(np.argmax(~(dt > 0))) if np.any(~(dt > 0)) else 0
        raise DataFormatError(f"{where}: expected a strictly increasing, finite time axis, found a "
                              f"step of {dt[bad]!r} s after sample {bad}")
    dt_mean = (t[-1] - t[0]) / (t.size - 1)
    grid = t[0] + dt_mean * np.arange(t.size)
    worst = float(np.max(np.abs(t - grid)) / dt_mean)
    if worst > max_grid_error:
        raise DataFormatError(f"{where}: expected uniform sampling, found samples up to {worst:.3g} "
                              f"steps off the uniform grid of step {dt_mean:g} s (allowed {max_grid_error})")
    rate = 1.0 / dt_mean
    # a time column built by summing steps carries ~1e-14 relative round-off; snap it so that
    # frequency lines come out as 900.0 Hz rather than 900.0000000000072 Hz
    snapped = float(f"{rate:.10g}")
    return snapped if abs(snapped - rate) <= 1e-9 * rate else float(rate)
