"""Modal identification (LSCF + LSFD) on FRFs synthesized from known modes, and on real impact data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from labstand.errors import ConfigError
from labstand.fit.mac import mac_matrix, pair_modes
from labstand.fit.modal_id import (half_power_damping, identify_modes, identify_with_poles, peak_pick,
                                   plot_stabilization, real_mode_shapes, select_poles, stabilization_chart)

IMPACT = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "impact_hammer"
needs_impact = pytest.mark.skipif(not IMPACT.is_dir(), reason=f"real data not present at {IMPACT}")

L_M = 0.218
X_M = np.linspace(0.01, 0.208, 20)
F_HZ = np.arange(0.0, 400.0001, 0.25)
# known modes: string-like shapes, velocity FRF per volt; damping as the strip's (0.2 .. 1 %)
TRUE_F_HZ = np.array([72.7, 221.3, 287.5, 365.0])
TRUE_ZETA = np.array([0.0019, 0.0065, 0.0062, 0.008])
TRUE_SHAPES = np.stack([np.sin((k + 1) * np.pi * X_M / L_M) + 0.3 * np.sin((k + 2) * np.pi * X_M / L_M)
                        for k in range(4)], axis=1)


def synthesize(noise_rel: float, seed: int = 0) -> np.ndarray:
    """Velocity FRFs of known modes (pairs of complex poles with real shapes) plus complex noise."""
    s = 2j * np.pi * F_HZ[1:]
    wn = 2 * np.pi * TRUE_F_HZ
    lam = -TRUE_ZETA * wn + 1j * wn * np.sqrt(1 - TRUE_ZETA ** 2)
    modal_force = np.array([1.0, -0.6, 0.8, 0.5]) * 1e-3
    H = np.zeros((X_M.size, s.size), complex)
    for k in range(lam.size):
        R = TRUE_SHAPES[:, k] * modal_force[k] / (2j * lam[k].imag)
        H += s * (R[:, None] / (s - lam[k]) + R.conj()[:, None] / (s - lam[k].conj()))
    rng = np.random.default_rng(seed)
    scale = noise_rel * np.sqrt(np.mean(np.abs(H) ** 2))
    H = H + scale * (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)) / np.sqrt(2)
    return np.hstack([np.full((X_M.size, 1), np.nan + 0j), H])  # 0 Hz line without information, as H1


@pytest.fixture(scope="module")
def noisy() -> np.ndarray:
    return synthesize(0.02)


@pytest.fixture(scope="module")
def identified(noisy):
    return identify_modes(F_HZ, noisy, x_m=X_M, band_Hz=(5.0, 325.0), max_order=40)


def test_known_modes_are_recovered(identified):
    # only the three modes inside 5..325 Hz; the 365 Hz mode is outside and must not appear
    assert identified.n_modes == 3
    assert identified.frequencies_Hz == pytest.approx(TRUE_F_HZ[:3], rel=1e-3)
    assert identified.damping_ratios == pytest.approx(TRUE_ZETA[:3], rel=0.10)
    mac = mac_matrix(identified.shapes, TRUE_SHAPES[:, :3])
    assert np.all(np.diag(mac) > 0.99), mac
    assert np.all(mac[~np.eye(3, dtype=bool)] < 0.9)
    assert np.all(identified.complexity < 0.05)


def test_shapes_are_normalised_for_plotting(identified):
    shapes = identified.shapes
    assert np.abs(shapes).max(axis=0) == pytest.approx(1.0)
    assert np.all(shapes[np.argmax(np.abs(shapes), axis=0), np.arange(3)] == pytest.approx(1.0))
    assert shapes.dtype.kind == "f"
    # the LSFD model reproduces the measured FRFs to the noise level
    band = (F_HZ >= 5) & (F_HZ <= 325)
    err = np.abs(identified.synthesized - synthesize(0.0)[:, band])
    assert np.sqrt(np.mean(err ** 2)) < 0.2 * np.sqrt(np.mean(np.abs(synthesize(0.0)[:, band]) ** 2))


def test_stabilization_chart_is_plottable_data(noisy):
    chart = stabilization_chart(F_HZ, noisy, band_Hz=(5.0, 325.0), max_order=30)
    n = chart.order.size
    assert n > 0 and all(a.shape == (n,) for a in (chart.frequency_Hz, chart.damping_ratio, chart.stable_frequency,
                                                   chart.stable_damping, chart.stable_mpf))
    assert set(chart.orders.tolist()) <= set(range(2, 31, 2)) and chart.orders.max() == 30
    # every true mode has fully stable poles at many orders; stability needs frequency stability
    for f0 in TRUE_F_HZ[:3]:
        near = np.abs(chart.frequency_Hz - f0) < 1e-3 * f0
        assert np.unique(chart.order[near & chart.stable]).size >= 5
    assert not np.any(chart.stable_damping & ~chart.stable_frequency)
    fig = plot_stabilization(chart, identified_Hz=TRUE_F_HZ[:3])
    assert len(fig.axes) == 2 and fig.axes[0].get_xlabel() == "frequency [Hz]"


def test_pole_selection_near_given_frequencies(noisy):
    chart = stabilization_chart(F_HZ, noisy, band_Hz=(5.0, 325.0), max_order=30)
    poles = select_poles(chart, near_Hz=[72.0, 222.0, 150.0], window_rel=0.02)
    assert np.abs(poles[:2]) / (2 * np.pi) == pytest.approx(TRUE_F_HZ[:2], rel=1e-3)
    assert np.isnan(poles[2])  # nothing stable near 150 Hz
    result = identify_with_poles(F_HZ, noisy, poles[:2], band_Hz=(5.0, 325.0))
    assert result.residues.shape == (X_M.size, 2) and result.chart is None


def test_peak_picking_quick_look(noisy):
    peaks = peak_pick(F_HZ, noisy, band_Hz=(5.0, 325.0))
    assert [p.f_Hz for p in peaks] == pytest.approx(TRUE_F_HZ[:3], abs=0.25)
    clean = synthesize(0.0)
    zeta = half_power_damping(F_HZ, clean, peak_pick(F_HZ, clean, band_Hz=(5.0, 325.0))[1])
    assert zeta == pytest.approx(TRUE_ZETA[1], rel=0.15)


def test_real_shapes_from_rotated_residues():
    shape = np.array([0.2, -1.0, 0.5])
    shapes, complexity = real_mode_shapes((shape * 3.0 * np.exp(1j * 2.0))[:, None])
    assert shapes[:, 0] == pytest.approx(-shape)  # largest entry made positive
    assert complexity[0] == pytest.approx(0.0, abs=1e-12)
    _, travelling = real_mode_shapes(np.array([[1.0], [1j]]))
    assert travelling[0] == pytest.approx(1.0)


def test_mac_pairs_modes_by_shape():
    mac = mac_matrix(TRUE_SHAPES[:, [2, 0, 1]], TRUE_SHAPES[:, :3])
    assert pair_modes(mac) == [(0, 2), (1, 0), (2, 1)]
    assert mac_matrix(TRUE_SHAPES[:, :1], -2.0 * TRUE_SHAPES[:, :1])[0, 0] == pytest.approx(1.0)


def test_bad_input_names_the_key():
    with pytest.raises(ConfigError, match="band_Hz"):
        identify_modes(F_HZ, synthesize(0.0), band_Hz=(300.0, 100.0))
    with pytest.raises(ConfigError, match="'H'"):
        identify_modes(F_HZ, np.ones((2, 5)))


# The close pair 4128/4164 Hz (0.9 % apart) comes out as two stable clusters from order ~60 on; at 60 itself
# only by the luck of rounding: the same normal equations formed from their Toeplitz lags (other rounding, same
# maths) lose the 4128 Hz pole at orders 58-60, and so does numpy <= 2.2's LAPACK, so the chart goes to 70,
# where either resolves it. Python 3.10 has no numpy >= 2.3: with its LAPACK the pair merged at order 60 (not
# checked at 70), hence the non-strict xfail. A fragility of the clustering of close pairs
# (labstand.fit.modal_id.select_poles), not of the data.
@needs_impact
@pytest.mark.xfail(np.lib.NumpyVersion(np.__version__) < "2.3.0", strict=False,
                   reason="close pair 4128/4164 Hz merges with numpy <= 2.2's LAPACK (see the comment)")
def test_real_impact_data_isolated_modes():
    from labstand.io import read_npy_records
    from labstand.signals import reprocess_time_data

    est = reprocess_time_data(read_npy_records(IMPACT, drive_unit="N", response_units=("m/s^2",)))
    result = identify_modes(est.f_Hz, est.H, band_Hz=(600.0, 4800.0), max_order=70, coherence=est.coherence)
    for expected in (900.0, 2640.0, 4392.0):  # the isolated peaks
        nearest = result.frequencies_Hz[np.argmin(np.abs(result.frequencies_Hz - expected))]
        assert nearest == pytest.approx(expected, rel=0.005)
    for expected in (3669.0, 4128.0, 4164.0):  # members of the close pairs, resolved by LSCF too
        assert np.min(np.abs(result.frequencies_Hz - expected)) < 0.005 * expected
    assert np.all((result.damping_ratios > 0) & (result.damping_ratios < 0.02))
    # the peak picker sees the documented peaks on the same data
    picked = [p.f_Hz for p in peak_pick(est.f_Hz, est.H, band_Hz=(600.0, 4800.0), min_rel_level_dB=-20.0)]
    assert picked == [900.0, 2640.0, 3669.0, 3690.0, 4128.0, 4164.0, 4392.0]
