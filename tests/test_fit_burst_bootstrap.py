"""The bootstrap's second stage: FRFs recomputed from resampled bursts, against a direct computation."""

from __future__ import annotations

import numpy as np
import pytest

from labstand.fit.update import BurstSpectra
from labstand.signals.frf import record_spectra


def _spectra(rng: np.random.Generator, complex_denominator: bool) -> BurstSpectra:
    n_points, n_bursts, n_f = 4, 6, 9
    S_fx = rng.standard_normal((n_points, n_bursts, n_f)) + 1j * rng.standard_normal((n_points, n_bursts, n_f))
    S_ff = rng.random((n_points, n_bursts, n_f)) + 0.5
    if complex_denominator:  # H2: S_xx / conj(S_fx), a complex denominator
        S_ff = S_ff + 1j * rng.standard_normal(S_ff.shape)
    n_b = np.array([6, 4, 6, 3])       # points with fewer bursts have zeros after their last
    for i, nb in enumerate(n_b):
        S_fx[i, nb:], S_ff[i, nb:] = 0, 0
    return BurstSpectra(S_fx=S_fx, S_ff=S_ff, n_bursts=n_b)


def _direct(spectra: BurstSpectra, counts: np.ndarray, log_model: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(n, point, line, 2) by the definition: log(H_model / H_resampled), its phase wrapped to (-pi, pi]."""
    num = np.einsum("pnb,pbf->npf", counts, spectra.S_fx)
    den = np.einsum("pnb,pbf->npf", counts, spectra.S_ff)
    ratio = log_model[None] - np.log(num / den)
    phase = np.angle(np.exp(1j * ratio.imag))
    return np.stack([weights * ratio.real, weights * phase], axis=-1)


@pytest.mark.parametrize("complex_denominator", [False, True])
@pytest.mark.parametrize("chunk", [1, 7, 500])
@pytest.mark.parametrize("threads", [1, 2])
def test_resampled_log_ratios_are_the_direct_ones_in_any_chunking(complex_denominator, chunk, threads):
    rng = np.random.default_rng(4)
    spectra = _spectra(rng, complex_denominator)
    n = 23
    counts = spectra.resample_counts(np.random.default_rng(0), n)
    assert counts.shape == (4, n, 6)
    assert np.all(counts.sum(axis=2) == spectra.n_bursts[:, None])        # nb draws from nb bursts
    assert np.all(counts[1, :, 4:] == 0) and np.all(counts[3, :, 3:] == 0)  # never a burst a point lacks
    # the model's phase near +-pi: the wrap must not add 2 pi to a small difference
    log_model = rng.standard_normal((4, 9)) + 1j * rng.uniform(-np.pi, np.pi, (4, 9))
    log_model[0, :3] = np.log(np.abs(spectra.S_fx[0].sum(0) / spectra.S_ff[0].sum(0)))[:3] + 1j * (np.pi - 1e-3)
    weights = rng.random((4, 9)) + 0.1
    chunks = list(spectra.log_ratios(counts, log_model, weights, chunk=chunk, threads=threads))
    assert len(chunks) == -(-n // chunk)
    got = np.concatenate(chunks, axis=0)
    assert got.shape == (n, 4, 9, 2)
    np.testing.assert_allclose(got, _direct(spectra, counts, log_model, weights), rtol=1e-12, atol=1e-12)
    assert np.all(np.abs(got[..., 1]) <= weights * np.pi + 1e-12)


def test_a_resample_without_value_gives_zero_not_nan():
    spectra = BurstSpectra(S_fx=np.zeros((1, 2, 3), complex), S_ff=np.ones((1, 2, 3)), n_bursts=np.array([2]))
    counts = spectra.resample_counts(np.random.default_rng(0), 5)
    (out,) = spectra.log_ratios(counts, np.zeros((1, 3), complex), np.ones((1, 3)))
    assert np.all(out == 0.0)


def test_spectra_kept_at_some_lines_are_found_by_their_line_numbers():
    rng = np.random.default_rng(1)
    full = _spectra(rng, False)
    band = BurstSpectra(S_fx=full.S_fx[:, :, 2:8], S_ff=full.S_ff[:, :, 2:8], n_bursts=full.n_bursts,
                        line_index=np.arange(2, 8))
    lines = np.array([3, 5, 7])
    picked = band.at_lines(lines)
    np.testing.assert_array_equal(picked.S_fx, full.S_fx[:, :, lines])
    np.testing.assert_array_equal(picked.line_index, lines)
    np.testing.assert_array_equal(full.at_lines(lines).S_ff, full.S_ff[:, :, lines])
    with pytest.raises(ValueError, match="every line"):
        band.at_lines(np.array([1, 3]))      # below the kept band
    with pytest.raises(ValueError, match="every line"):
        band.at_lines(np.array([3, 8]))      # above it


def test_record_spectra_in_a_band_are_the_full_spectra_there():
    rng = np.random.default_rng(2)
    drive, response = rng.standard_normal((3, 256)), rng.standard_normal((3, 2, 256))
    full = record_spectra(drive, response, 100.0)
    band = record_spectra(drive, response, 100.0, band_Hz=(5.0, 20.0))
    keep = (full.f_Hz >= 5.0) & (full.f_Hz <= 20.0)
    assert band.f_Hz[0] == 5.078125 and band.f_Hz[-1] == 19.921875
    np.testing.assert_array_equal(band.f_Hz, full.f_Hz[keep])
    for name in ("S_ff", "S_xx", "S_fx"):
        np.testing.assert_allclose(getattr(band, name), getattr(full, name)[..., keep], rtol=1e-14)


def test_inside_a_campaign_task_the_chunks_run_on_this_thread(monkeypatch):
    import labstand.fit.update as update
    from labstand.blas import one_core_per_task

    def no_pool(*args, **kwargs):
        raise AssertionError("a campaign task started a thread pool")

    spectra = _spectra(np.random.default_rng(5), False)
    counts = spectra.resample_counts(np.random.default_rng(0), 60)
    log_model, weights = np.zeros((4, 9), complex), np.ones((4, 9))
    expected = np.concatenate(list(spectra.log_ratios(counts, log_model, weights, threads=1)))
    monkeypatch.setattr(update, "ThreadPoolExecutor", no_pool)
    with one_core_per_task():
        got = np.concatenate(list(spectra.log_ratios(counts, log_model, weights)))
    np.testing.assert_array_equal(got, expected)
