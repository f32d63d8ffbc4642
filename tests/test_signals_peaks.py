"""labstand.signals.peaks against scipy.signal.find_peaks / peak_prominences (the definition it follows)."""

from __future__ import annotations

import numpy as np
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from labstand.signals.peaks import find_peaks, local_maxima, peak_prominences


def _same_as_scipy(x: np.ndarray, prominence: float) -> None:
    expected = scipy.signal.find_peaks(x, prominence=prominence)
    idx, prom = find_peaks(x, prominence=prominence)
    np.testing.assert_array_equal(idx, expected[0])
    np.testing.assert_allclose(prom, expected[1]["prominences"], rtol=0, atol=0)
    all_peaks = scipy.signal.find_peaks(x)[0]
    np.testing.assert_array_equal(local_maxima(x), all_peaks)
    np.testing.assert_array_equal(peak_prominences(x, all_peaks), scipy.signal.peak_prominences(x, all_peaks)[0])


@settings(max_examples=300, deadline=None)
@given(arrays(np.float64, st.integers(0, 60), elements=st.integers(-4, 4).map(float)),
       st.sampled_from([0.5, 1.0, 2.0, 3.5]))
def test_small_integer_curves_with_plateaus_match_scipy(x, prominence):
    _same_as_scipy(x, prominence)


def test_a_noisy_frf_matches_scipy():
    rng = np.random.default_rng(7)
    f = np.linspace(0.0, 400.0, 16385)
    H = sum(1.0 / (fn ** 2 - f ** 2 + 2j * 0.005 * fn * f) for fn in (71.4, 209.7, 268.3))
    level_dB = 20 * np.log10(np.abs(H) * (1 + 0.05 * rng.standard_normal(f.size)) + 1e-12)
    for prominence in (0.1, 3.0, 6.0, 20.0):
        _same_as_scipy(level_dB, prominence)
    idx, _ = find_peaks(level_dB, prominence=20.0)
    assert len(idx) == 3 and np.all(np.abs(f[idx] - np.array([71.4, 209.7, 268.3])) < 1.0)
