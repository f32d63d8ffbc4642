"""The instrument roles as runtime-checkable protocols.

Every role is an :class:`Instrument`: it identifies itself, reports its state without moving or
energizing anything (for preflight), goes to a safe state, closes, and works as a context manager
whose exit enters the safe state. Units are SI; names carry them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import TracebackType
from typing import Any, Protocol, runtime_checkable

import numpy as np

from labstand.hal.records import BurstRecord, MonitorCheck
from labstand.hal.safety import BudgetReport


@runtime_checkable
class Instrument(Protocol):
    """What every role shares."""

    def identify(self) -> str:
        """Identity string (maker, model, serial or port), queried from the device when it can tell."""
        ...

    def read_state(self) -> dict[str, Any]:
        """JSON-serializable state for preflight; must not move or energize anything."""
        ...

    def safe_state(self) -> None:
        """Put the instrument where it cannot hurt the specimen (drive at 0 V, motion stopped). Idempotent."""
        ...

    def close(self) -> None:
        """Release the connection. Idempotent."""
        ...

    def __enter__(self) -> Any: ...

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> Any: ...


@runtime_checkable
class ChirpSource(Instrument, Protocol):
    """A source that plays one burst of a loaded drive waveform at the amplifier input."""

    @property
    def max_amplitude_V(self) -> float:
        """The source's own peak limit, V (the amplifier's voltage budget is checked separately)."""
        ...

    def load(self, samples_V: np.ndarray, fs_Hz: float) -> None:
        """Load the waveform, shape (n,), volts at the amplifier input, sampled at ``fs_Hz``.

        Raises SafetyLimitError if the waveform does not start and end at 0 V or exceeds the source's
        own amplitude limit; nothing is output.
        """
        ...

    def arm(self) -> None:
        """Make the loaded waveform ready to fire on :meth:`fire` (output enabled, idle at 0 V)."""
        ...

    def fire(self) -> None:
        """Start one burst."""
        ...

    def wait_done(self, timeout_s: float) -> None:
        """Block until the burst has finished; InstrumentTimeout after ``timeout_s``."""
        ...


@runtime_checkable
class Amplifier(Instrument, Protocol):
    """A voltage amplifier between the source and the actuator (often configuration-only)."""

    @property
    def gain(self) -> float:
        """Voltage gain, V/V."""
        ...

    @property
    def monitor_ratio(self) -> float:
        """Monitor output volts per output volt, V/V."""
        ...

    def check_waveform(self, samples_V: np.ndarray, fs_Hz: float) -> BudgetReport:
        """Raise SafetyLimitError if the input waveform (shape (n,), V) would exceed any limit; else report use."""
        ...

    def check_monitor(self, input_V: np.ndarray, monitor_V: np.ndarray) -> MonitorCheck:
        """Compare the monitor read-back with gain × input (both shape (n,))."""
        ...


@runtime_checkable
class VibrometerChannel(Instrument, Protocol):
    """One velocity output of a laser vibrometer controller."""

    def available_ranges(self) -> tuple[float, ...]:
        """Sensitivities this controller offers, m/s per V, ascending."""
        ...

    def get_range(self) -> float:
        """Current sensitivity read from the controller, m/s per V."""
        ...

    def set_range(self, sensitivity_m_s_per_V: float) -> float:
        """Set the sensitivity, read it back and return it; InstrumentError if the controller ignored it."""
        ...

    def overrange(self) -> bool | None:
        """True if the controller reports over-range; None if it cannot tell."""
        ...

    def signal_level(self) -> float | None:
        """Optical signal level in the controller's own units, or None if not available."""
        ...


@runtime_checkable
class LoadCell(Instrument, Protocol):
    """A load cell and its meter, calibrated to newtons."""

    def read_tension_N(self) -> float:
        """Current tension, N (meter reading through the calibration, minus the tare)."""
        ...

    def tare(self) -> None:
        """Take the current reading as zero."""
        ...


@runtime_checkable
class ScanStage(Instrument, Protocol):
    """A linear stage carrying the laser spot along the strip. Positions are strip coordinates, m."""

    @property
    def limits_m(self) -> tuple[float, float]:
        """(x_min, x_max) allowed strip coordinates, m."""
        ...

    def home(self) -> None:
        """Home the stage and wait until it is idle."""
        ...

    def move_to(self, x_m: float) -> None:
        """Move to strip coordinate ``x_m`` and wait until idle; SafetyLimitError outside the limits."""
        ...

    def position_m(self) -> float:
        """Current strip coordinate, m."""
        ...

    def is_busy(self) -> bool:
        """True while moving."""
        ...

    def stop(self) -> None:
        """Stop any motion now."""
        ...


@runtime_checkable
class Acquisition(Instrument, Protocol):
    """The DAQ: one synchronized burst with every channel on one sample clock."""

    def channel_names(self) -> tuple[str, ...]:
        """Names of the channels :meth:`acquire` returns."""
        ...

    def acquire(self, n_samples: int, fs_Hz: float, *,
                fire: Callable[[], None] | None = None, timeout_s: float = 10.0) -> BurstRecord:
        """Acquire ``n_samples`` at ``fs_Hz`` on every channel.

        If a drive waveform was loaded into this DAQ's own output (its ChirpSource), the output runs on
        the same clock, armed before the inputs start. ``fire`` is called once the inputs are armed, so an
        external source (whose trigger output starts the DAQ) can be fired. The drive output is at 0 V
        when this returns or raises.
        """
        ...


ROLE_PROTOCOLS: Mapping[str, type] = {
    "chirp_source": ChirpSource,
    "amplifier": Amplifier,
    "vibrometer": VibrometerChannel,
    "load_cell": LoadCell,
    "scan_stage": ScanStage,
    "daq": Acquisition,
}
