"""LoadCell conformance."""

import math

import pytest
from conformance_support import check_common

ROLE = "load_cell"


def test_common_contract(instrument):
    check_common(ROLE, instrument)


def test_tension_in_newtons_and_tare(instrument):
    before = instrument.read_tension_N()
    assert isinstance(before, float) and math.isfinite(before)
    instrument.tare()
    assert instrument.read_tension_N() == pytest.approx(0.0, abs=0.02 * abs(before) + 0.05)
