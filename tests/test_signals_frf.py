"""H1/H2/coherence estimator: exactness, agreement with pyFRF and scipy.signal, windows."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from labstand.errors import ConfigError
from labstand.signals.frf import SignalShapeError, estimate_frf
from labstand.signals.windows import WindowSpec

pyFRF = pytest.importorskip("pyFRF", reason="pyFRF (dev dependency) is the reference estimator")

FS = 1024.0


def _records(n_rec=6, n_ch=2, n=2048, noise=0.05, seed=1):
    rng = np.random.default_rng(seed)
    f = rng.standard_normal((n_rec, n))
    x1 = scipy.signal.lfilter([0.2, 0.1], [1.0, -1.6, 0.9], f)
    x2 = scipy.signal.lfilter([0.5], [1.0, -0.3], f)
    x = np.stack([x1, x2][:n_ch], axis=1) + noise * rng.standard_normal((n_rec, n_ch, n))
    return f, x


def _rel(a, b):
    return np.max(np.abs(a - b) / np.abs(b))


def _pyfrf(f, x, window):
    # resp_type 'd' with frf_form 'receptance' gives pyFRF's raw ratio (no 1/(j w)^k conversion)
    p = pyFRF.FRF(int(FS), exc=f, resp=x, exc_type="f", resp_type="d", window=window)
    return (p.get_FRF(frf_estimator="H1", frf_form="receptance")[:, 0, :],
            p.get_FRF(frf_estimator="H2", frf_form="receptance")[:, 0, :], p.get_coherence())


@pytest.mark.parametrize("ours,theirs", [("rectangular", "none"),
                                         (WindowSpec("hann", symmetric=True), "hann")])
def test_agrees_with_pyfrf(ours, theirs):
    f, x = _records()
    est = estimate_frf(f, x, FS, window=ours)
    H1, H2, coh = _pyfrf(f, x, theirs)
    # pyFRF's 0 Hz line is round-off over round-off after mean removal: compare from line 1
    assert _rel(est.H1[:, 1:], H1[:, 1:]) < 1e-10
    assert _rel(est.H2[:, 1:], H2[:, 1:]) < 1e-10
    assert _rel(est.coherence[:, 1:], coh[:, 1:]) < 1e-10
    assert np.allclose(est.f_Hz, np.fft.rfftfreq(f.shape[1], 1 / FS))


def test_exponential_window_agrees_with_pyfrf_on_both_channels():
    # pyFRF windows the raw records and then removes the mean; we remove it first. Records whose
    # mean and windowed mean are both zero make the two orders identical.
    f, x = _records(n_rec=3, n_ch=1)
    spec = WindowSpec("exponential", exp_end_value=0.05)
    w, _ = spec.arrays(f.shape[1])

    def zero_means(a):
        # a - alpha - beta / w has zero mean and zero windowed mean for the solved alpha, beta
        basis = np.stack([np.ones_like(w), 1.0 / w])
        m = np.array([[basis[0].sum(), basis[1].sum()], [(basis[0] * w).sum(), (basis[1] * w).sum()]])
        rhs = np.stack([a.sum(-1), (a * w).sum(-1)], axis=-1)
        coef = np.linalg.solve(m, rhs[..., None])[..., 0]
        return a - coef[..., :1] * basis[0] - coef[..., 1:] * basis[1]

    f0, x0 = zero_means(f), zero_means(x)
    est = estimate_frf(f0, x0, FS, window=spec)
    H1, _, coh = _pyfrf(f0, x0, ("exponential:0.05", "exponential:0.05"))
    assert _rel(est.H1[:, 1:], H1[:, 1:]) < 1e-10
    assert _rel(est.coherence[:, 1:], coh[:, 1:]) < 1e-10


def test_force_window_agrees_with_pyfrf():
    # Same order-of-operations caveat as above: a drive whose kept part and tail both have zero
    # mean, and a zero-mean response, make "window then detrend" and "detrend then window" equal.
    f, x = _records(n_rec=3, n_ch=2)
    spec = WindowSpec.parse("force:0.3")
    w_drive, w_resp = spec.arrays(f.shape[1])
    kept = int(0.3 * f.shape[1])
    assert np.all(w_drive[:kept] == 1.0) and np.all(w_drive[kept:] == 0.0) and np.all(w_resp == 1.0)
    f0 = f.copy()
    f0[:, :kept] -= f0[:, :kept].mean(-1, keepdims=True)
    f0[:, kept:] -= f0[:, kept:].mean(-1, keepdims=True)
    x0 = x - x.mean(-1, keepdims=True)
    est = estimate_frf(f0, x0, FS, window=spec)
    H1, H2, coh = _pyfrf(f0, x0, ("force:0.3", "none"))
    assert _rel(est.H1[:, 1:], H1[:, 1:]) < 1e-10
    assert _rel(est.H2[:, 1:], H2[:, 1:]) < 1e-10
    assert _rel(est.coherence[:, 1:], coh[:, 1:]) < 1e-10


def test_segment_mode_agrees_with_scipy_welch_and_csd():
    f, x = _records(n_rec=2, n_ch=2, n=4096)
    est = estimate_frf(f, x, FS, window="hann", nperseg=512, noverlap=256)
    _, Pff = scipy.signal.welch(f, FS, window="hann", nperseg=512, noverlap=256)
    _, Pxx = scipy.signal.welch(x, FS, window="hann", nperseg=512, noverlap=256)
    _, Pfx = scipy.signal.csd(f[:, None, :], x, FS, window="hann", nperseg=512, noverlap=256)
    Pff, Pxx, Pfx = Pff.mean(0), Pxx.mean(0), Pfx.mean(0)
    assert est.n_averages == 2 * 15
    assert _rel(est.G_ff, Pff) < 1e-10
    assert _rel(est.G_xx, Pxx) < 1e-10
    assert _rel(est.H1, Pfx / Pff) < 1e-10
    assert _rel(est.H2, Pxx / np.conj(Pfx)) < 1e-10
    assert _rel(est.coherence, np.abs(Pfx) ** 2 / (Pff * Pxx)) < 1e-10
    assert est.amplitude_correction == pytest.approx(2.0, rel=1e-2)
    assert est.energy_correction == pytest.approx(np.sqrt(8 / 3), rel=1e-2)


def test_exact_for_a_noise_free_periodic_system():
    rng = np.random.default_rng(3)
    n = 1024
    f = rng.standard_normal((4, n))
    h = np.exp(-np.arange(n) / 20.0) * np.sin(0.3 * np.arange(n))
    H_true = np.fft.rfft(h)
    x = np.fft.irfft(np.fft.rfft(f) * H_true, n)      # circular: no leakage at all
    est = estimate_frf(f, x, FS)
    assert est.H1.shape == (1, n // 2 + 1)
    assert np.allclose(est.H1[0, 1:], H_true[1:], rtol=1e-9, atol=1e-12)
    assert np.allclose(est.H2[0, 1:], H_true[1:], rtol=1e-9, atol=1e-12)
    assert np.all(est.coherence[0, 1:] > 1 - 1e-9)
    # mean removed from unwindowed records: the 0 Hz line carries nothing and is marked so
    assert np.isnan(est.H1[0, 0]) and est.coherence[0, 0] == 0.0


def test_response_noise_biases_h2_up_and_coherence_links_them():
    f, x = _records(noise=0.5)
    est = estimate_frf(f, x, FS)
    k = slice(1, None)
    assert np.all(np.abs(est.H2[:, k]) >= np.abs(est.H1[:, k]) * (1 - 1e-12))
    assert np.allclose(est.coherence[:, k], np.abs(est.H1[:, k] / est.H2[:, k]), rtol=1e-9)
    assert est.coherence[:, k].min() < 0.9


def test_exponential_window_adds_known_damping_that_can_be_removed():
    n, fs = 4096, 1000.0
    r, theta = 0.999, 2 * np.pi * 50.0 / fs            # 50 Hz mode, lightly damped
    h = r ** np.arange(n) * np.sin(theta * np.arange(n))
    f = np.zeros((1, n)); f[0, 0] = 1.0
    spec = WindowSpec("exponential", exp_end_value=0.01)
    est = estimate_frf(f, h[None, :], fs, window=spec, detrend="none")
    sigma = est.added_decay_rate_1_per_s
    assert sigma == pytest.approx(-np.log(0.01) * fs / (n - 1))
    # the windowed FRF is exactly that of the pole moved left by sigma
    r_w = r * np.exp(-sigma / fs)
    z = np.exp(1j * 2 * np.pi * est.f_Hz / fs)
    H_w = r_w * np.sin(theta) / z / (1 - 2 * r_w * np.cos(theta) / z + r_w ** 2 / z ** 2)
    # up to the truncation of the (windowed) tail at the end of the record, ~1e-4 of the peak
    assert np.max(np.abs(est.H1[0] - H_w)) < 1e-3 * np.max(np.abs(H_w))
    s_true = fs * (np.log(r) + 1j * theta)
    s_win = fs * (np.log(r_w) + 1j * theta)
    zeta_true, zeta_win = -s_true.real / abs(s_true), -s_win.real / abs(s_win)
    f_n = abs(s_true) / (2 * np.pi)
    assert zeta_win > 2 * zeta_true
    assert est.remove_window_damping(f_n, zeta_win) == pytest.approx(zeta_true, rel=1e-3)


def test_force_window_rejects_drive_noise_after_the_pulse():
    rng = np.random.default_rng(5)
    n, fs = 2048, 1000.0
    h = 0.995 ** np.arange(n) * np.sin(2 * np.pi * 80 / fs * np.arange(n))
    pulse = np.zeros(n); pulse[2:7] = np.hanning(5)
    f_clean = np.tile(pulse, (8, 1))
    x = np.stack([np.convolve(p, h)[:n] for p in f_clean])
    f_noisy = f_clean + 0.02 * rng.standard_normal(f_clean.shape)
    H_true = np.fft.rfft(h)
    band = slice(20, 400)
    err = {}
    for w in ("rectangular", "force:0.05"):
        est = estimate_frf(f_noisy, x, fs, window=w, detrend="none")
        err[w] = np.median(np.abs(est.H1[0, band] / H_true[band] - 1))
    assert err["force:0.05"] < 0.2 * err["rectangular"]


def test_window_text_forms_round_trip():
    for text in ("rectangular", "hann", "hann:symmetric", "exponential:0.05", "force:0.1",
                 "force:0.2,exponential:0.01"):
        assert WindowSpec.parse(text).text == text
    assert WindowSpec.parse("none").kind == "rectangular"
    with pytest.raises(ConfigError) as info:
        WindowSpec.parse("kaiser:3")
    assert info.value.key == "window"
    with pytest.raises(ConfigError):
        WindowSpec("exponential", exp_end_value=1.5)


def test_shape_and_setting_errors():
    f, x = _records(n_rec=2, n_ch=1)
    with pytest.raises(SignalShapeError, match="do not match"):
        estimate_frf(f[:1], x, FS)
    with pytest.raises(ConfigError) as info:
        estimate_frf(f, x, FS, nperseg=10 ** 6)
    assert info.value.key == "nperseg"
    with pytest.raises(ConfigError):
        estimate_frf(f, x, FS, nperseg=256, noverlap=256)
    with pytest.raises(ConfigError):
        estimate_frf(f, x, -1.0)


def test_single_channel_2d_input_and_readonly_result():
    f, x = _records(n_rec=3, n_ch=1)
    est = estimate_frf(f, x[:, 0, :], FS, estimator="H2")
    assert est.H1.shape == (1, f.shape[1] // 2 + 1) and est.n_averages == 3
    assert est.H is est.H2
    with pytest.raises(ValueError):
        est.H1[0, 0] = 0.0
    assert est.min_coherence(10.0, 400.0).shape == (1,)


def test_burst_chirp_with_rectangular_window_is_leakage_free():
    # the paper's measurement: a burst chirp whose response decays inside the record
    from labstand.signals.chirp import ChirpSpec, burst_chirp
    fs, n = 2048.0, 8192
    u = burst_chirp(ChirpSpec(burst_fraction=0.4), fs, n)
    f_n, zeta = 73.0, 0.02                          # one mode like the strip's first
    w_n = 2 * np.pi * f_n
    b, a = scipy.signal.bilinear([w_n ** 2], [1.0, 2 * zeta * w_n, w_n ** 2], fs)
    y = scipy.signal.lfilter(b, a, u)
    assert np.max(np.abs(y[-200:])) < 1e-9 * np.max(np.abs(y))   # decayed inside the record
    est = estimate_frf(np.tile(u, (3, 1)), np.tile(y, (3, 1)), fs, detrend="none")
    band = est.band(1.0, 300.0)
    _, H_true = scipy.signal.freqz(b, a, worN=est.f_Hz[band], fs=fs)
    assert np.max(np.abs(est.H1[0, band] / H_true - 1)) < 1e-6
    assert est.min_coherence(1.0, 300.0)[0] > 1 - 1e-9
