"""ScanStage conformance."""

import pytest
from conformance_support import check_common

from labstand.errors import SafetyLimitError

ROLE = "scan_stage"


def test_common_contract(instrument):
    check_common(ROLE, instrument)


def test_home_then_moves_land_where_asked(instrument):
    lo, hi = instrument.limits_m
    assert lo < hi
    instrument.home()
    assert not instrument.is_busy()
    for x in (lo, 0.5 * (lo + hi), hi):
        instrument.move_to(x)
        assert not instrument.is_busy()
        assert instrument.position_m() == pytest.approx(x, abs=1e-5)


def test_move_outside_limits_refused_without_moving(instrument):
    lo, hi = instrument.limits_m
    instrument.home()
    instrument.move_to(lo)
    with pytest.raises(SafetyLimitError):
        instrument.move_to(hi + 0.01)
    assert instrument.position_m() == pytest.approx(lo, abs=1e-5)


def test_stop_when_idle(instrument):
    instrument.stop()
    assert not instrument.is_busy()
