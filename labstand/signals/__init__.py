"""Signals: burst chirp excitation, windows, H1/H2/coherence estimation and offline reprocessing."""

from labstand.signals.chirp import ChirpSpec, burst_chirp, instantaneous_frequency_Hz, peak_slew_rate_V_per_s
from labstand.signals.frf import FRFEstimate, SignalShapeError, estimate_frf
from labstand.signals.windows import WindowSpec

#: Loaded on first use: reprocessing needs scipy.signal and the external-data readers (pandas), which
#: take longer to import than a whole model fit runs.
_LAZY = {"FRFPeak", "find_frf_peaks", "reprocess_time_data"}


def __getattr__(name: str):
    if name in _LAZY:
        from labstand.signals import reprocess

        return getattr(reprocess, name)
    raise AttributeError(f"module 'labstand.signals' has no attribute {name!r}")


__all__ = ["ChirpSpec", "burst_chirp", "instantaneous_frequency_Hz", "peak_slew_rate_V_per_s",
           "FRFEstimate", "SignalShapeError", "estimate_frf", "WindowSpec",
           "FRFPeak", "find_frf_peaks", "reprocess_time_data"]
