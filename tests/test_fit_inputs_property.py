"""Property tests of the new inputs a user types: no value switches a check off or escapes as a crash."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from labstand.errors import ConfigError
from labstand.fit.update import _point_selection
from labstand.scan.plan import QualityGate

FLOATS = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, -0.0, 1e-300, -1.0])


@settings(max_examples=150, deadline=None)
@given(FLOATS)
def test_the_block_consistency_limit_is_a_positive_number_or_an_error(value):
    try:
        gate = QualityGate(max_tension_departure_N=value)
    except ConfigError as exc:
        assert exc.key == "quality.max_tension_departure_N" and not (math.isfinite(value) and value > 0)
        return
    assert math.isfinite(gate.max_tension_departure_N) and gate.max_tension_departure_N > 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.integers(-5, 30), st.floats(-5, 30), st.just(float("nan")), st.booleans()), max_size=25),
       st.integers(3, 20))
def test_excluded_points_are_existing_numbers_or_an_error(excluded, n_points):
    try:
        keep, numbers, out = _point_selection(n_points, excluded, None)
    except ConfigError as exc:
        assert exc.key == "exclude_points"
        return
    assert keep.sum() >= 3 and set(out) <= set(numbers.tolist())
    assert np.array_equal(keep, ~np.isin(numbers, out))
    assert all(isinstance(n, int) and 1 <= n <= n_points for n in out)


def test_a_nan_in_the_exclusions_is_named():
    with pytest.raises(ConfigError, match="whole numbers"):
        _point_selection(5, [float("nan")], None)
