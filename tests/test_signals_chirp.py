"""Burst chirp generator: shape, frequency content, validation, slew-rate helpers."""

from __future__ import annotations

import numpy as np
import pytest

from labstand.errors import ConfigError
from labstand.signals.chirp import (ChirpSpec, burst_chirp, instantaneous_frequency_Hz,
                                    peak_slew_rate_V_per_s)

FS = 2048.0
N = 4096


def test_defaults_are_the_papers():
    spec = ChirpSpec()
    assert (spec.f_start_Hz, spec.f_stop_Hz, spec.amplitude_V) == (0.1, 325.0, 0.5)


@pytest.mark.parametrize("sweep", ["linear", "log"])
def test_burst_starts_and_ends_at_zero_and_is_silent_after(sweep):
    spec = ChirpSpec(sweep=sweep, burst_fraction=0.6, taper_s=0.02)
    u = burst_chirp(spec, FS, N)
    n_burst = spec.burst_samples(N)
    assert u.shape == (N,)
    assert u[0] == 0.0 and u[n_burst - 1] == 0.0 and u[-1] == 0.0
    assert np.all(u[n_burst:] == 0.0)
    assert np.max(np.abs(u)) <= spec.amplitude_V
    assert np.max(np.abs(u)) > 0.99 * spec.amplitude_V


def test_no_taper_still_ends_at_zero():
    u = burst_chirp(ChirpSpec(taper_s=0.0, burst_fraction=0.5), FS, N)
    assert u[0] == 0.0 and u[N // 2 - 1] == 0.0


def test_linear_sweep_spectrum_covers_the_band():
    spec = ChirpSpec(f_start_Hz=10.0, f_stop_Hz=300.0, burst_fraction=0.5)
    u = burst_chirp(spec, FS, N)
    U = np.abs(np.fft.rfft(u))
    f = np.fft.rfftfreq(N, 1 / FS)
    in_band = U[(f > 30) & (f < 280)]
    out_band = U[f > 450]
    # a linear sweep has a flat magnitude in band and nearly nothing above the stop frequency
    assert in_band.min() > 0.5 * in_band.max()
    assert out_band.max() < 0.02 * in_band.max()


def test_instantaneous_frequency_runs_start_to_stop():
    for sweep in ("linear", "log"):
        spec = ChirpSpec(f_start_Hz=1.0, f_stop_Hz=100.0, sweep=sweep)
        fi = instantaneous_frequency_Hz(spec, FS, N)
        n_burst = spec.burst_samples(N)
        assert fi[0] == pytest.approx(1.0) and fi[n_burst - 1] == pytest.approx(100.0)
    # the log sweep reaches the geometric mean half way through
    spec = ChirpSpec(f_start_Hz=1.0, f_stop_Hz=100.0, sweep="log")
    fi = instantaneous_frequency_Hz(spec, FS, N)
    assert fi[(spec.burst_samples(N) - 1) // 2] == pytest.approx(10.0, rel=0.01)


def test_zero_crossings_match_phase_law():
    # count zero crossings: phase advances by 2 pi (f0 + f1)/2 T over a linear sweep
    spec = ChirpSpec(f_start_Hz=5.0, f_stop_Hz=105.0, taper_s=0.0, burst_fraction=1.0)
    u = burst_chirp(spec, 8192.0, 8192)
    crossings = np.count_nonzero(np.diff(np.signbit(u[1:-1])))
    expected = 2 * (5.0 + 105.0) / 2 * (8191 / 8192.0)
    assert abs(crossings - expected) <= 2


@pytest.mark.parametrize("sweep", ["linear", "log"])
def test_waveform_sweeps_at_the_stated_instantaneous_frequency(sweep):
    # half-periods between successive zero crossings of the sampled waveform give its local
    # frequency; it must follow instantaneous_frequency_Hz (and so the phase law) from f0 to f1
    fs, n = 16384.0, 32768
    spec = ChirpSpec(f_start_Hz=5.0, f_stop_Hz=500.0, sweep=sweep, taper_s=0.0, burst_fraction=1.0)
    u = burst_chirp(spec, fs, n)[1:-1]
    i = np.flatnonzero(np.signbit(u[:-1]) != np.signbit(u[1:]))
    t_cross = (i + u[i] / (u[i] - u[i + 1]) + 1) / fs          # linear interpolation, +1 for the slice
    f_local = 0.5 / np.diff(t_cross)
    t_mid = 0.5 * (t_cross[1:] + t_cross[:-1])
    f_stated = np.interp(t_mid, np.arange(n) / fs, instantaneous_frequency_Hz(spec, fs, n))
    assert np.max(np.abs(f_local / f_stated - 1)) < 0.01
    # ... over the whole sweep: from its first half-periods to its last
    duration_s = (n - 1) / fs
    assert t_mid[0] < 0.1 * duration_s and t_mid[-1] > 0.999 * duration_s and f_local[-1] > 495.0
    # the two laws differ: the log sweep is at the geometric mean (50 Hz) half way, linear at 252.5 Hz
    half = f_local[np.argmin(np.abs(t_mid - (n - 1) / fs / 2))]
    assert half == pytest.approx(50.0 if sweep == "log" else 252.5, rel=0.01)


@pytest.mark.parametrize("kwargs,key", [
    ({"f_stop_Hz": 0.05}, "f_stop_Hz"),
    ({"amplitude_V": 0.0}, "amplitude_V"),
    ({"amplitude_V": -1.0}, "amplitude_V"),
    ({"sweep": "cubic"}, "sweep"),
    ({"sweep": "log", "f_start_Hz": 0.0}, "f_start_Hz"),
    ({"burst_fraction": 1.5}, "burst_fraction"),
    ({"taper_s": -0.1}, "taper_s"),
])
def test_invalid_specs_name_the_key(kwargs, key):
    with pytest.raises(ConfigError) as info:
        ChirpSpec(**kwargs)
    assert info.value.key == key and info.value.allowed


def test_stop_above_nyquist_rejected():
    with pytest.raises(ConfigError) as info:
        burst_chirp(ChirpSpec(f_stop_Hz=325.0), 600.0, 1024)
    assert info.value.key == "f_stop_Hz" and "300" in str(info.value)


def test_taper_longer_than_half_burst_rejected():
    with pytest.raises(ConfigError) as info:
        burst_chirp(ChirpSpec(taper_s=1.0, burst_fraction=0.5), FS, N)
    assert info.value.key == "taper_s"


def test_peak_slew_rate_of_a_sine_and_the_bound():
    fs, f0, a = 100_000.0, 50.0, 2.0
    u = a * np.sin(2 * np.pi * f0 * np.arange(2000) / fs)
    assert peak_slew_rate_V_per_s(u, fs) == pytest.approx(a * 2 * np.pi * f0, rel=1e-3)
    # a step left at the end counts: the output falls back to 0 V
    assert peak_slew_rate_V_per_s(np.array([0.0, 1.0]), 10.0) == pytest.approx(10.0)
    spec = ChirpSpec(taper_s=0.01)
    chirp = burst_chirp(spec, 20_000.0, 40_000)
    measured = peak_slew_rate_V_per_s(chirp, 20_000.0)
    assert measured <= spec.max_slew_rate_bound_V_per_s()
    assert measured > 0.8 * spec.amplitude_V * 2 * np.pi * spec.f_stop_Hz
    # untapered, the forced 0 V end sample is a step no rate-independent bound covers
    untapered = ChirpSpec(taper_s=0.0, f_start_Hz=10.0, f_stop_Hz=12.5, burst_fraction=0.5)  # 11.25 cycles: ends at a crest
    step = peak_slew_rate_V_per_s(burst_chirp(untapered, 20_000.0, 40_001), 20_000.0)
    assert step > 10 * untapered.amplitude_V * 2 * np.pi * untapered.f_stop_Hz
    assert untapered.max_slew_rate_bound_V_per_s() == np.inf
