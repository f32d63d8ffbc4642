"""Trek 50/750 high-voltage amplifier: configuration only (it has no remote interface).

The driver holds the amplifier's facts and checks every waveform against the one
:class:`labstand.hal.VoltageBudget` (peak × gain ≤ the smaller of 750 V and the bimorph's rating,
capacitive current, start/end at 0 V), and compares the monitor read-back with gain × input after a burst.

CHECK: the voltage-monitor ratio (1 V per 100 V = 0.01 V/V) and the current-monitor ratio are taken from
the data sheet's usual values and are configurable; confirm them on the unit's rear-panel label.
Software cannot switch the HV off: the safe state is 0 V at the input, which the source provides.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from labstand.hal.base import InstrumentBase
from labstand.hal.records import MonitorCheck
from labstand.hal.safety import BudgetReport, VoltageBudget, compare_monitor

log = logging.getLogger(__name__)


class Trek50750(InstrumentBase):
    """Amplifier role for the Trek 50/750.

    Parameters
    ----------
    gain : float
        V/V (50 for the 50/750).
    output_limit_V : float
        Amplifier output limit, V (750).
    rated_voltage_V : float or None
        Bimorph rating, V; the effective limit is the smaller.
    input_limit_V : float or None
        Largest input, V.
    current_limit_A : float or None
        Output current limit, A (50/750: 50 mA peak, CHECK).
    capacitance_F : float or None
        Bimorph capacitance, F.
    monitor_ratio : float
        Voltage-monitor V per output V (CHECK, default 0.01).
    monitor_tolerance : float
        Largest relative RMS error of the monitor read-back.
    """

    def __init__(self, *, gain: float = 50.0, output_limit_V: float = 750.0, rated_voltage_V: float | None = None,
                 input_limit_V: float | None = 15.0, current_limit_A: float | None = 0.05,
                 capacitance_F: float | None = None, monitor_ratio: float = 0.01,
                 monitor_tolerance: float = 0.05, zero_tolerance_V: float = 1e-3) -> None:
        self.budget = VoltageBudget(gain=gain, amplifier_output_limit_V=output_limit_V,
                                    rated_voltage_V=rated_voltage_V, input_limit_V=input_limit_V,
                                    capacitance_F=capacitance_F, current_limit_A=current_limit_A,
                                    zero_tolerance_V=zero_tolerance_V)
        self._monitor_ratio = monitor_ratio
        self.monitor_tolerance = monitor_tolerance

    @property
    def gain(self) -> float:
        return self.budget.gain

    @property
    def monitor_ratio(self) -> float:
        return self._monitor_ratio

    def identify(self) -> str:
        return f"Trek 50/750 (configuration only, gain {self.gain:g} V/V, limit {self.budget.output_limit_V:g} V)"

    def read_state(self) -> dict[str, Any]:
        b = self.budget
        return {"gain": b.gain, "output_limit_V": b.output_limit_V, "input_limit_V": b.input_limit_V,
                "current_limit_A": b.current_limit_A, "capacitance_F": b.capacitance_F,
                "monitor_ratio": self._monitor_ratio, "remote_interface": False}

    def check_waveform(self, samples_V: np.ndarray, fs_Hz: float) -> BudgetReport:
        return self.budget.check(samples_V, fs_Hz)

    def check_monitor(self, input_V: np.ndarray, monitor_V: np.ndarray) -> MonitorCheck:
        return compare_monitor(input_V, monitor_V, gain=self.gain, monitor_ratio=self._monitor_ratio,
                               tolerance=self.monitor_tolerance)

    def safe_state(self) -> None:
        """Nothing to command: the amplifier follows its input, which the source holds at 0 V."""

    def close(self) -> None:
        """No connection to release."""
