"""Closed-loop acquisition: a controller in the DAQ's sample-by-sample loop, and the watchdog around it.

A DAQ that can close a loop runs ``step(k, inputs) -> command`` once per sample clock: it samples every
input at clock k, hands them to ``step`` (volts, by channel name) and writes the returned command to
the drive output for clock k + 1 (one sample of computation delay, as an NI hardware-timed
single-point loop). The :class:`Watchdog` decides, every sample, whether the loop may go on:

- an **over-limit command** (|u| above the largest command the one voltage budget allows, or a step
  |u[k] - u[k-1]| above what the amplifier's current limit allows into the bimorph's capacitance at
  this rate) is never written;
- a **missed deadline** (the DAQ reports the sample clock late: the program did not keep up) ends the
  loop as soon as more than ``max_late_samples`` clocks were late.

Either way the drive is written to 0 V at once and the loop stops with a :class:`LoopStop` saying
which sample, what and why; the samples acquired so far are returned (data are kept).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from labstand.errors import SafetyLimitError
from labstand.hal.records import BurstRecord
from labstand.hal.safety import VoltageBudget

log = logging.getLogger(__name__)

#: ``step(k, inputs) -> command``: sample k's inputs [V] by channel name, the command [V] for clock k + 1.
LoopStep = Callable[[int, Mapping[str, float]], float]

#: Why the watchdog stopped a loop early (any other failure raises, after 0 V).
STOP_KINDS: tuple[str, ...] = ("deadline", "limit")


@dataclass(frozen=True)
class LoopLimits:
    """What the watchdog enforces, derived from the voltage budget (never weaker than it).

    Attributes
    ----------
    fs_Hz : float
        The loop's sample clock [Hz].
    max_command_V : float
        Largest |command| at the amplifier input [V].
    max_step_V : float or None
        Largest |u[k] - u[k-1]| [V]: the current limit C gain |du/dt| <= I at this rate; None when the
        budget knows no capacitance or current limit (then, as for a burst, no current check applies).
    max_late_samples : int
        Late sample clocks tolerated before the watchdog stops the loop (0: the first one stops it).
    """

    fs_Hz: float
    max_command_V: float
    max_step_V: float | None = None
    max_late_samples: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fs_Hz) and self.fs_Hz > 0):
            raise SafetyLimitError(f"loop sample rate must be a positive number of Hz, got {self.fs_Hz!r}")
        if not (isinstance(self.max_command_V, (int, float)) and math.isfinite(self.max_command_V)
                and self.max_command_V > 0):
            raise SafetyLimitError(f"the loop's command limit must be a positive number of volts, got "
                                   f"{self.max_command_V!r}; a missing or zero limit never means 'unlimited'")
        if self.max_step_V is not None and not (math.isfinite(self.max_step_V) and self.max_step_V > 0):
            raise SafetyLimitError(f"the loop's step limit must be a positive number of volts, got {self.max_step_V!r}")
        if isinstance(self.max_late_samples, bool) or not isinstance(self.max_late_samples, int) \
                or self.max_late_samples < 0:
            raise SafetyLimitError(f"max_late_samples must be an integer >= 0, got {self.max_late_samples!r}")

    @classmethod
    def from_budget(cls, budget: VoltageBudget, fs_Hz: float, max_command_V: float | None = None, *,
                    max_late_samples: int = 0) -> "LoopLimits":
        """The loop limits the budget allows, optionally tightened to ``max_command_V``.

        Raises
        ------
        SafetyLimitError
            If ``max_command_V`` is not a positive finite number, or exceeds what the budget allows.
        """
        allowed = budget.output_limit_V / budget.gain
        if budget.input_limit_V is not None:
            allowed = min(allowed, budget.input_limit_V)
        if max_command_V is None:
            command = allowed
        else:
            if not (isinstance(max_command_V, (int, float)) and math.isfinite(max_command_V) and max_command_V > 0):
                raise SafetyLimitError(f"the loop's command limit must be a positive number of volts, got "
                                       f"{max_command_V!r}")
            if max_command_V > allowed * (1 + 1e-12):
                raise SafetyLimitError(
                    f"command limit {max_command_V:g} V x gain {budget.gain:g} exceeds the voltage budget: at most "
                    f"{allowed:.4g} V at the amplifier input ({budget.output_limit_V:g} V at the bimorph)")
            command = float(max_command_V)
        step = None
        if budget.capacitance_F is not None and budget.current_limit_A is not None:
            step = budget.current_limit_A / (budget.capacitance_F * budget.gain * fs_Hz)
        return cls(fs_Hz=float(fs_Hz), max_command_V=command, max_step_V=step, max_late_samples=max_late_samples)

    def describe(self) -> str:
        step = "no step limit" if self.max_step_V is None else f"|du| <= {self.max_step_V:.4g} V per sample"
        return (f"|u| <= {self.max_command_V:.4g} V, {step}, "
                f"{self.max_late_samples} late clock(s) tolerated at {self.fs_Hz:g} Hz")


@dataclass(frozen=True)
class LoopStop:
    """Why and where a loop ended before its last sample.

    kind : 'deadline' (sample clocks missed) or 'limit' (a command over the limits, not written)
    sample : the sample at which it stopped (0-based)
    reason : one line for the journal
    """

    kind: str
    sample: int
    reason: str

    def __post_init__(self) -> None:
        if self.kind not in STOP_KINDS:
            raise ValueError(f"stop kind must be one of {STOP_KINDS}, got {self.kind!r}")

    def as_dict(self) -> dict:
        return {"kind": self.kind, "sample": self.sample, "reason": self.reason}


class Watchdog:
    """Checks every command and every sample clock of one loop against :class:`LoopLimits`."""

    def __init__(self, limits: LoopLimits) -> None:
        self.limits = limits
        self.late_samples = 0

    def command(self, k: int, u: float, u_prev: float) -> LoopStop | None:
        """None when ``u`` may be written at clock k + 1, else the stop (the command is not written)."""
        lim = self.limits
        if not math.isfinite(u):
            return LoopStop("limit", k, f"command at sample {k} is {u!r}, not a number")
        if abs(u) > lim.max_command_V:
            return LoopStop("limit", k, f"command {u:.4g} V at sample {k} exceeds the limit "
                                        f"{lim.max_command_V:.4g} V")
        if lim.max_step_V is not None and abs(u - u_prev) > lim.max_step_V:
            return LoopStop("limit", k, f"command step {u - u_prev:+.4g} V at sample {k} exceeds "
                                        f"{lim.max_step_V:.4g} V (the amplifier's current limit into the bimorph)")
        return None

    def clock(self, k: int, late: bool) -> LoopStop | None:
        """Count a late sample clock; the stop once more than ``max_late_samples`` were late."""
        if not late:
            return None
        self.late_samples += 1
        if self.late_samples > self.limits.max_late_samples:
            return LoopStop("deadline", k, f"sample clock {k} was late ({self.late_samples} late in this loop, "
                                           f"{self.limits.max_late_samples} tolerated): the loop did not keep "
                                           f"up with {self.limits.fs_Hz:g} Hz")
        return None


@dataclass(frozen=True)
class LoopRecord:
    """What a closed loop acquired.

    Attributes
    ----------
    inputs : BurstRecord
        The input channels in DAQ volts (``velocity``, ``drive_monitor``, ...), one sample per clock done.
    command_V : ndarray, shape (n_done,)
        The command computed at each sample (written for the next clock) [V at the amplifier input].
    n_requested : int
    stop : LoopStop or None
        None when every requested sample was done.
    late_samples : int
        Sample clocks reported late.
    compute_s_max, compute_s_mean : float
        Wall time of one ``step`` call, worst and mean [s] (0 on a simulated rig's virtual time).
    """

    inputs: BurstRecord
    command_V: np.ndarray
    n_requested: int
    stop: LoopStop | None
    late_samples: int = 0
    compute_s_max: float = 0.0
    compute_s_mean: float = 0.0

    @property
    def n_done(self) -> int:
        return int(self.command_V.size)

    @property
    def completed(self) -> bool:
        return self.stop is None


@runtime_checkable
class ClosedLoopAcquisition(Protocol):
    """A DAQ that can run a controller sample by sample (NI hardware-timed single point, the sim)."""

    def loop_channel_names(self) -> tuple[str, ...]:
        """Names of the inputs handed to ``step`` and recorded."""
        ...

    def run_loop(self, step: LoopStep, n_samples: int, fs_Hz: float, *, limits: LoopLimits,
                 timeout_s: float = 10.0, planned: np.ndarray | None = None) -> LoopRecord:
        """Run ``step`` for ``n_samples`` clocks at ``fs_Hz`` under the watchdog; the drive ends at 0 V.

        ``planned`` may give, per sample, the command ``step`` returns regardless of what it reads (an
        excitation with the loop open; NaN elsewhere). A simulated DAQ may then advance such stretches in
        one block; hardware runs every sample anyway. ``step`` is called for every sample, in order.
        """
        ...
