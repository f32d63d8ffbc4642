"""Offline reprocessing of recorded time data, and peak picking, on real impact-hammer data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from labstand.errors import ConfigError, DataFormatError
from labstand.io import TimeData, read_npy_records
from labstand.signals.frf import estimate_frf
from labstand.signals.reprocess import find_frf_peaks, reprocess_time_data

IMPACT = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "impact_hammer"
needs_impact = pytest.mark.skipif(not IMPACT.is_dir(), reason=f"real data not present at {IMPACT}")

# PROVENANCE.md of the real data: H1 over the 5 hits, no window, 1 Hz lines
EXPECTED_PEAKS_HZ = (900.0, 2640.0, 3669.0, 3690.0, 4128.0, 4164.0, 4392.0)


@pytest.fixture(scope="module")
def impact() -> TimeData:
    return read_npy_records(IMPACT, drive_unit="N", response_units=("m/s^2",))


@needs_impact
def test_h1_of_the_impact_hits_has_the_documented_peaks(impact):
    est = reprocess_time_data(impact, estimator="H1", window="rectangular")
    assert est.n_averages == 5 and est.df_Hz == pytest.approx(1.0)
    assert est.drive_unit == "N" and est.response_units == ("m/s^2",)
    peaks = find_frf_peaks(est.f_Hz, est.H[0], prominence_dB=6.0, min_rel_level_dB=-20.0,
                           f_max_Hz=5000.0, coherence=est.coherence[0])
    assert tuple(p.f_Hz for p in peaks) == EXPECTED_PEAKS_HZ
    for p in peaks:
        assert p.coherence >= 0.99, p
    # the 3669/3690 and 4128/4164 pairs are the strongest part of the response
    strongest = max(peaks, key=lambda p: p.magnitude)
    assert strongest.f_Hz == 3669.0


@needs_impact
def test_averages_and_estimators(impact):
    all5 = reprocess_time_data(impact)
    first2 = reprocess_time_data(impact, averages=2)
    assert first2.n_averages == 2
    direct = estimate_frf(impact.drive[:2], impact.responses[:2], impact.fs_Hz)
    assert np.array_equal(first2.H1[:, 1:], direct.H1[:, 1:])
    assert not np.allclose(first2.H1[:, 1:], all5.H1[:, 1:])
    h2 = reprocess_time_data(impact, estimator="H2", window="force:0.05,exponential:0.1")
    assert h2.H is h2.H2 and h2.added_decay_rate_1_per_s > 0
    with pytest.raises(DataFormatError, match="first 6 records"):
        reprocess_time_data(impact, averages=6)
    with pytest.raises(ConfigError) as info:
        reprocess_time_data(impact, estimator="H3")  # type: ignore[arg-type]
    assert info.value.key == "--estimator"


def test_output_only_data_needs_a_drive_channel():
    rng = np.random.default_rng(2)
    f = rng.standard_normal((3, 512))
    x = 2.0 * f
    data = TimeData(fs_Hz=100.0, drive=None, responses=np.stack([f, x], axis=1),
                    response_units=("N", "m/s"), channel_names=("force", "vel"))
    with pytest.raises(DataFormatError, match="no drive channel"):
        reprocess_time_data(data)
    est = reprocess_time_data(data, drive_channel=0)
    assert est.channel_names == ("vel",) and est.drive_unit == "N"
    assert np.allclose(est.H1[0, 1:], 2.0) and np.allclose(est.coherence[0, 1:], 1.0)


def test_peak_picking_on_a_synthetic_frf():
    f = np.linspace(0, 500, 5001)
    H = sum(1.0 / (fn ** 2 - f ** 2 + 2j * 0.01 * fn * f) for fn in (73.0, 214.4, 282.0))
    peaks = find_frf_peaks(f, H, prominence_dB=6.0)
    assert [p.f_Hz for p in peaks] == pytest.approx([73.0, 214.4, 282.0], abs=0.5)  # neighbours shift a peak a little
    only_first = find_frf_peaks(f, H, f_max_Hz=100.0)
    assert [p.f_Hz for p in only_first] == pytest.approx([73.0], abs=0.11)
    with pytest.raises(ConfigError):
        find_frf_peaks(f, H[:-1])
