"""Amplifier conformance."""

import numpy as np
import pytest
from conformance_support import check_common

from labstand.errors import SafetyLimitError

ROLE = "amplifier"
FS = 4000.0
T = np.arange(400) / FS
CHIRP = 0.1 * np.sin(np.pi * T / T[-1]) ** 2 * np.sin(2 * np.pi * 60 * T)


def test_common_contract(instrument):
    check_common(ROLE, instrument)
    assert instrument.gain > 0 and instrument.monitor_ratio > 0


def test_budget_report(instrument):
    report = instrument.check_waveform(CHIRP, FS)
    assert report.peak_output_V == pytest.approx(instrument.gain * np.max(np.abs(CHIRP)))


@pytest.mark.parametrize("bad", [1e4 * CHIRP, CHIRP + 0.01])
def test_budget_refusals(instrument, bad):
    with pytest.raises(SafetyLimitError):
        instrument.check_waveform(bad, FS)


def test_monitor_check(instrument):
    perfect = instrument.gain * instrument.monitor_ratio * CHIRP
    assert instrument.check_monitor(CHIRP, perfect).ok
    off = instrument.check_monitor(CHIRP, 0.5 * perfect)
    assert not off.ok and off.gain_estimate == pytest.approx(0.5 * instrument.gain, rel=1e-6)
