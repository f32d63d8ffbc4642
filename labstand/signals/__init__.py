"""Signals: burst chirp excitation, windows, H1/H2/coherence estimation and offline reprocessing."""

from labstand.signals.chirp import ChirpSpec, burst_chirp, instantaneous_frequency_Hz, peak_slew_rate_V_per_s
from labstand.signals.frf import FRFEstimate, SignalShapeError, estimate_frf
from labstand.signals.reprocess import FRFPeak, find_frf_peaks, reprocess_time_data
from labstand.signals.windows import WindowSpec

__all__ = ["ChirpSpec", "burst_chirp", "instantaneous_frequency_Hz", "peak_slew_rate_V_per_s",
           "FRFEstimate", "SignalShapeError", "estimate_frf", "WindowSpec",
           "FRFPeak", "find_frf_peaks", "reprocess_time_data"]
