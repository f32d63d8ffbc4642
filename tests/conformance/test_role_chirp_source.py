"""ChirpSource conformance (written against labstand.hal only)."""

import numpy as np
import pytest
from conformance_support import check_common

from labstand.errors import LabstandError, SafetyLimitError

ROLE = "chirp_source"
FS = 4000.0
T = np.arange(400) / FS
CHIRP = 0.5 * np.sin(np.pi * T / T[-1]) ** 2 * np.sin(2 * np.pi * 60 * T)


def at_zero(subject):
    if subject.drive_level_V is not None:
        assert subject.drive_level_V() == pytest.approx(0.0, abs=1e-9)


def test_common_contract(instrument):
    check_common(ROLE, instrument)


def test_load_arm_fire_wait_then_safe(subject, instrument):
    instrument.load(CHIRP, FS)
    instrument.arm()
    instrument.fire()
    instrument.wait_done(timeout_s=5.0)
    instrument.safe_state()
    at_zero(subject)


def test_waveform_not_ending_at_zero_is_refused(subject, instrument):
    u = CHIRP.copy()
    u[-1] = 0.2
    with pytest.raises(SafetyLimitError):
        instrument.load(u, FS)
    at_zero(subject)


def test_absurd_amplitude_is_refused(subject, instrument):
    with pytest.raises(SafetyLimitError):
        instrument.load(1000.0 * CHIRP, FS)
    at_zero(subject)


def test_fire_without_load_is_an_error(instrument):
    with pytest.raises(LabstandError):
        instrument.fire()


def test_max_amplitude_is_reported_and_enforced_on_load(subject, instrument):
    limit = float(instrument.max_amplitude_V)
    assert 0.0 < limit < 1e3
    over = CHIRP / np.max(np.abs(CHIRP)) * limit * 1.01
    with pytest.raises(SafetyLimitError):
        instrument.load(over, FS)
    at_zero(subject)
