"""Instrument roles: what the orchestrator may ask of each instrument, vendor-free.

Import from here only: ``from labstand.hal import ScanStage, BurstRecord, VoltageBudget``.
A driver implements a role; the orchestrator talks to roles and never to drivers.
"""

from labstand.hal.base import InstrumentBase
from labstand.hal.loop import ClosedLoopAcquisition, LoopLimits, LoopRecord, LoopStep, LoopStop, Watchdog
from labstand.hal.records import BurstRecord, Channel, MonitorCheck, STANDARD_CHANNELS
from labstand.hal.roles import (
    Acquisition,
    Amplifier,
    ChirpSource,
    Instrument,
    LoadCell,
    ROLE_PROTOCOLS,
    ScanStage,
    VibrometerChannel,
)
from labstand.hal.safety import BudgetReport, VoltageBudget, check_source_waveform, compare_monitor

__all__ = [
    "Acquisition", "Amplifier", "BudgetReport", "BurstRecord", "Channel", "ChirpSource", "ClosedLoopAcquisition",
    "Instrument", "InstrumentBase", "LoadCell", "LoopLimits", "LoopRecord", "LoopStep", "LoopStop", "MonitorCheck", "ROLE_PROTOCOLS", "STANDARD_CHANNELS", "ScanStage",
    "VibrometerChannel", "VoltageBudget", "Watchdog", "check_source_waveform", "compare_monitor",
]
