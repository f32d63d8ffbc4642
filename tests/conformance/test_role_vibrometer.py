"""VibrometerChannel conformance."""

import pytest
from conformance_support import check_common

from labstand.errors import InstrumentError

ROLE = "vibrometer"


def test_common_contract(instrument):
    check_common(ROLE, instrument)


def test_every_offered_range_sets_and_reads_back(instrument):
    ranges = instrument.available_ranges()
    assert ranges and list(ranges) == sorted(ranges) and all(r > 0 for r in ranges)
    for r in ranges:
        assert instrument.set_range(r) == pytest.approx(r)
        assert instrument.get_range() == pytest.approx(r)


def test_range_not_offered_is_an_error(instrument):
    before = instrument.get_range()
    with pytest.raises(InstrumentError):
        instrument.set_range(0.0123)
    assert instrument.get_range() == pytest.approx(before)


def test_overrange_and_signal_level_types(instrument):
    assert instrument.overrange() in (True, False, None)
    level = instrument.signal_level()
    assert level is None or isinstance(level, float)
