"""Periodic excitations (labstand.signals.periodic via ChirpSpec): zeros at both ends, exact periodicity,
their lines, the budget, and the real sources (33500B arb upload, NI AO) taking them as they take a chirp."""

import numpy as np
import pytest

from labstand.drivers.nidaq import NiDaqAcquisition, NiDaqChirpSource, NiDaqDevice
from labstand.errors import ConfigError
from labstand.hal.safety import VoltageBudget
from labstand.signals import ChirpSpec
from labstand.signals.periodic import kept_periods
from fakes.fake_nidaqmx import FakeNi
from test_drivers_keysight33500b import gen, load_exchanges

FS = 2048.0
N = 2048          # 1 s periods: 1 Hz lines


@pytest.mark.parametrize("kind", ["periodic_chirp", "multisine"])
def test_periodic_waveform_starts_and_ends_at_0V_and_repeats_exactly(kind):
    spec = ChirpSpec(kind=kind, transient_periods=2, periods=3, amplitude_V=0.5)
    u = spec.waveform(FS, N)
    assert u.size == spec.record_samples(N) == 5 * N + 1
    assert u[0] == 0.0 and abs(u[-1]) < 1e-12
    assert np.max(np.abs(u)) == pytest.approx(0.5)
    periods = kept_periods(u, N, 1, 4)          # after the ramp-in of the first period
    np.testing.assert_allclose(periods, periods[:1].repeat(4, axis=0), atol=1e-12)
    # the budget accepts it as it does the burst chirp: 25 V at the bimorph, 0 V at both ends
    report = VoltageBudget(gain=50.0, amplifier_output_limit_V=750.0, rated_voltage_V=60.0,
                           input_limit_V=15.0, capacitance_F=1e-6, current_limit_A=0.05).check(u, FS)
    assert report.peak_output_V == pytest.approx(25.0)


def test_multisine_has_flat_lines_in_band_only_and_its_seed_decides_the_phases():
    spec = ChirpSpec(kind="multisine", f_start_Hz=20.0, f_stop_Hz=300.0)
    X = np.fft.rfft(kept_periods(spec.waveform(FS, N), N, spec.transient_periods, 1)[0])
    mag = np.abs(X)
    lines = np.arange(20, 301)
    np.testing.assert_allclose(mag[lines], mag[lines].mean(), rtol=1e-9)
    others = np.setdiff1d(np.arange(mag.size), lines)
    assert mag[others].max() < 1e-9 * mag[lines].mean()
    other_seed = ChirpSpec(kind="multisine", f_start_Hz=20.0, f_stop_Hz=300.0, phase_seed=1).waveform(FS, N)
    assert not np.allclose(other_seed, spec.waveform(FS, N))
    np.testing.assert_array_equal(spec.waveform(FS, N), spec.waveform(FS, N))


def test_periodic_chirp_covers_the_band_and_its_phase_closes():
    spec = ChirpSpec(kind="periodic_chirp", f_start_Hz=0.1, f_stop_Hz=325.0)
    u = spec.waveform(FS, N)
    X = np.abs(np.fft.rfft(kept_periods(u, N, spec.transient_periods, 1)[0]))
    assert X[5:320].min() > 0.3 * X[5:320].max()       # Fresnel ripple, no holes in the band
    assert X[400:].max() < 0.05 * X[5:320].max()
    # lines 0 .. 326 (k0 + k1 even): the sweep's phase ends at a multiple of 2 pi, so the slope is continuous
    slope = np.diff(u) * FS
    assert np.max(np.abs(np.diff(slope))) < 2 * np.pi * 330 * np.max(np.abs(slope)) / FS * 1.5


def test_stepped_sines_sit_on_lines_and_share_the_record():
    spec = ChirpSpec(kind="periodic_chirp", stepped_sine_Hz=(72.3, 210.6))
    sines = spec.stepped_sines(FS, N)
    assert [f for f, _ in sines] == [72.0, 211.0]
    for f, w in sines:
        assert w.size == spec.record_samples(N) and w[0] == 0.0 and abs(w[-1]) < 1e-12
        X = np.abs(np.fft.rfft(kept_periods(w, N, spec.transient_periods, 1)[0]))
        assert np.argmax(X) == int(f) and np.sort(X)[-2] < 1e-9 * X.max()


def test_bad_periodic_settings_name_their_key():
    with pytest.raises(ConfigError, match="excitation kind"):
        ChirpSpec(kind="square")
    with pytest.raises(ConfigError, match="'sweep'"):
        ChirpSpec(kind="periodic_chirp", sweep="log")
    for key, value in (("periods", 0), ("transient_periods", 0), ("periods", 2.5), ("phase_seed", -1)):
        with pytest.raises(ConfigError, match=key):
            ChirpSpec(kind="multisine", **{key: value})
    with pytest.raises(ConfigError, match="stepped_sine_Hz"):
        ChirpSpec(stepped_sine_Hz=(400.0,))
    with pytest.raises(ConfigError, match="taper_s"):
        ChirpSpec(kind="multisine", taper_s=2.0).waveform(FS, N)


def test_the_33500b_uploads_a_multisine_with_the_exact_arb_block():
    u = ChirpSpec(kind="multisine", f_start_Hz=50.0, f_stop_Hz=300.0, transient_periods=1, periods=1).waveform(FS, 256)
    g, t = gen(load_exchanges(u, fs=FS))
    g.load(u, FS)
    t.assert_done()


def test_ni_ao_plays_a_periodic_chirp_on_the_ai_clock():
    ni = FakeNi()
    dev = NiDaqDevice("Dev1", task_factory=ni.task_factory, device_info=ni.device_info, clock=lambda: 0.0)
    src, daq = NiDaqChirpSource(dev, max_amplitude_V=1.0), NiDaqAcquisition(dev)
    u = ChirpSpec(kind="periodic_chirp").waveform(FS, 256)
    src.load(u, FS)
    src.arm()
    daq.acquire(u.size, FS, fire=src.fire)
    assert ("labstand_ao", "write", u.size, False) in ni.calls
    assert ni.ao_level["Dev1/ao0"] == 0.0      # and back at 0 V after the burst
