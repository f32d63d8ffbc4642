"""Results crossing the hardware boundary: acquired bursts and monitor checks."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from labstand.errors import InstrumentError

#: Channel names every Acquisition uses, so the orchestrator can find the drive and the response.
STANDARD_CHANNELS: tuple[str, ...] = ("drive_out", "drive_monitor", "velocity")


def finite_reading(value: Any, *, role: str, quantity: str, positive: bool = False) -> float:
    """A number an instrument returned, as a float; InstrumentError if it is not a finite number (or not
    > 0 with ``positive``). NaN from any backend must stop the scan, not flow into the archive and JSON."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InstrumentError(f"{quantity} is not a number", instrument=role, reply=value) from None
    if not math.isfinite(number) or (positive and not number > 0):
        raise InstrumentError(f"{quantity} is {'not a positive finite number' if positive else 'not finite'}",
                              instrument=role, reply=value)
    return number


@dataclass(frozen=True)
class Channel:
    """One acquired channel.

    Attributes
    ----------
    name : str
        ``"drive_out"`` (commanded/loop-back source signal), ``"drive_monitor"`` (amplifier monitor) or
        ``"velocity"`` (vibrometer output), or a backend-specific name.
    unit : str
        Unit of ``samples`` (``"V"`` for raw DAQ inputs; the vibrometer sensitivity converts later).
    range : tuple of float
        (low, high) input range of the channel in ``unit``.
    samples : numpy.ndarray
        Shape (n_samples,), read-only, finite (a NaN or inf sample is an InstrumentError).
    clipped : bool
        True if any sample reached the channel range (the data are then not trustworthy).
    """

    name: str
    unit: str
    range: tuple[float, float]
    samples: np.ndarray
    clipped: bool

    def __post_init__(self) -> None:
        arr = np.array(self.samples, dtype=float, copy=True)
        if arr.ndim != 1:
            raise ValueError(f"channel {self.name!r}: samples must be 1-D, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InstrumentError(f"channel {self.name!r}: {int(np.count_nonzero(~np.isfinite(arr)))} of "
                                  f"{arr.size} samples are NaN or inf", instrument="daq")
        arr.setflags(write=False)
        object.__setattr__(self, "samples", arr)
        object.__setattr__(self, "range", (float(self.range[0]), float(self.range[1])))


@dataclass(frozen=True)
class BurstRecord:
    """One synchronized burst: every channel sampled on the same clock.

    Attributes
    ----------
    fs_Hz : float
        Sample rate shared by all channels.
    channels : tuple of Channel
        Equal-length channels.
    t_start_s : float
        Wall-clock (or virtual-clock) time of the first sample, seconds since the epoch.
    """

    fs_Hz: float
    channels: tuple[Channel, ...]
    t_start_s: float
    _by_name: dict[str, Channel] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.fs_Hz > 0:
            raise ValueError(f"fs_Hz must be > 0, got {self.fs_Hz!r}")
        lengths = {c.samples.shape[0] for c in self.channels}
        if len(lengths) > 1:
            raise ValueError(f"channels differ in length: {sorted(lengths)}")
        names = [c.name for c in self.channels]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate channel names: {names}")
        object.__setattr__(self, "channels", tuple(self.channels))
        object.__setattr__(self, "_by_name", {c.name: c for c in self.channels})

    def __getitem__(self, name: str) -> Channel:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no channel {name!r}; channels are {self.names}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.channels)

    @property
    def n_samples(self) -> int:
        return int(self.channels[0].samples.shape[0]) if self.channels else 0

    @property
    def any_clipped(self) -> bool:
        return any(c.clipped for c in self.channels)


@dataclass(frozen=True)
class MonitorCheck:
    """Comparison of the amplifier's monitor read-back with gain × input after a burst.

    Attributes
    ----------
    ok : bool
        True when ``rel_error <= tolerance``.
    rel_error : float
        RMS(measured − expected) / RMS(expected), dimensionless.
    gain_estimate : float
        Least-squares output/input gain from the monitor, V/V.
    tolerance : float
        The tolerance that was applied.
    """

    ok: bool
    rel_error: float
    gain_estimate: float
    tolerance: float
