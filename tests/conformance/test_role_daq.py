"""Acquisition conformance."""

import numpy as np
import pytest
from conformance_support import check_common

from labstand.hal import BurstRecord

ROLE = "daq"


def test_common_contract(instrument):
    check_common(ROLE, instrument)
    assert {"drive_monitor", "velocity"} <= set(instrument.channel_names())


def test_one_burst(subject, instrument):
    fired = []
    rec = instrument.acquire(256, 2000.0, fire=lambda: fired.append(1), timeout_s=5.0)
    assert fired == [1]
    assert isinstance(rec, BurstRecord) and rec.fs_Hz == 2000.0 and rec.n_samples == 256
    assert rec.names == instrument.channel_names()
    for ch in rec.channels:
        assert ch.unit and ch.range[0] < ch.range[1] and np.all(np.isfinite(ch.samples))
        assert ch.clipped == bool(np.any(np.abs(ch.samples) >= 0.999 * max(abs(ch.range[0]), abs(ch.range[1]))))
    if subject.drive_level_V is not None:
        assert subject.drive_level_V() == pytest.approx(0.0, abs=1e-9)
