"""The simulated DAQ's analog low-pass: the shared implementation in labstand.signals.analog.

The world runs it at its fine internal rate, where the drive is exactly piecewise linear and the
velocity nearly so, so the first-order-hold discretisation is the analog filter at the samples.
"""

from __future__ import annotations

from labstand.signals.analog import LOW_PASS_KINDS, DiscreteLowPass, LowPassSpec, discretise_low_pass
from labstand.sim.config import FilterConfig

FILTER_KINDS = LOW_PASS_KINDS

__all__ = ["FILTER_KINDS", "DiscreteLowPass", "discretise"]


def discretise(config: FilterConfig, fs_Hz: float, derivative: bool = False) -> DiscreteLowPass:
    """The configured low-pass (the [daq.filter] keys, checked by the sim schema) at ``fs_Hz``
    (``derivative``: s times it, which the strip's static residual velocity passes through)."""
    spec = LowPassSpec(cutoff_Hz=config.cutoff_Hz, order=config.order, kind=config.kind)
    return discretise_low_pass(spec, float(fs_Hz), derivative)
