"""The shared analog low-pass: exact at the samples for a piecewise-linear input; the monitor check."""

import numpy as np
import pytest
from scipy import signal

from labstand.errors import ConfigError
from labstand.hal.safety import compare_monitor
from labstand.signals.analog import LowPassSpec, analog_prototype, discretise_low_pass


@pytest.mark.parametrize("kind", ["butterworth", "bessel"])
def test_foh_discretisation_equals_the_analog_filter_at_the_samples(kind):
    spec = LowPassSpec(cutoff_Hz=350.0, order=4, kind=kind)
    fs = 2048.0
    t = np.arange(4096) / fs
    u = np.sin(2 * np.pi * 120 * t) * np.exp(-t) + 0.3 * np.sign(np.sin(2 * np.pi * 7 * t))
    y = discretise_low_pass(spec, fs).apply(u)
    # the analog system driven by the linear interpolant of u, solved by lsim (which interpolates linearly)
    z, p, k = analog_prototype(spec)
    _, y_ref, _ = signal.lsim(signal.ZerosPolesGain(z, p, k), u, t)
    np.testing.assert_allclose(y, y_ref, atol=1e-9 * np.abs(u).max())
    h = discretise_low_pass(spec, fs).frequency_response([0.0, 350.0])
    assert abs(h[0]) == pytest.approx(1.0, rel=1e-12)


def test_low_pass_rejects_bad_specs():
    with pytest.raises(ConfigError, match="kind"):
        LowPassSpec(kind="elliptic")
    with pytest.raises(ConfigError, match="an integer 1 .. 10"):
        LowPassSpec(order=2.5)
    with pytest.raises(ConfigError, match="cutoff"):
        LowPassSpec(cutoff_Hz=float("nan"))
    with pytest.raises(ConfigError, match="Nyquist"):
        discretise_low_pass(LowPassSpec(cutoff_Hz=350.0), 600.0)


def test_monitor_check_needs_the_monitors_filter_to_pass():
    fs = 2048.0
    t = np.arange(8192) / fs
    u = 0.5 * np.sin(2 * np.pi * (0.1 + 40 * t) * t) * (t < 2.0)
    lp = discretise_low_pass(LowPassSpec(), fs)
    monitor = 0.01 * lp.apply(50.0 * u)          # Trek monitor (1 V / 100 V) through the Ithaco
    raw = compare_monitor(u, monitor, gain=50.0, monitor_ratio=0.01, tolerance=0.05)
    filtered = compare_monitor(lp.apply(u), monitor, gain=50.0, monitor_ratio=0.01, tolerance=0.05)
    assert not raw.ok and raw.rel_error > 0.1
    assert filtered.ok and filtered.rel_error < 1e-9
    half_gain = compare_monitor(lp.apply(u), 0.5 * monitor, gain=50.0, monitor_ratio=0.01, tolerance=0.05)
    assert not half_gain.ok and half_gain.gain_estimate == pytest.approx(25.0, rel=1e-6)


def test_short_blocks_filter_exactly_as_sosfilt():
    """The closed loop's few-sample blocks go through one matrix product: the same numbers and the
    same state as scipy's sosfilt, whatever the cut, one channel or two."""
    lp = discretise_low_pass(LowPassSpec(), 8000.0)
    x = np.random.default_rng(2).standard_normal((2, 203))
    whole, _ = signal.sosfilt(lp.sos, x, axis=-1, zi=np.zeros((lp.sos.shape[0], 2, 2)))
    state, pieces, i = None, [], 0
    for n in [1, 4, 16, 3, 17, 4] * 10:     # 17 > the short-block limit: sosfilt itself, same state
        if i >= x.shape[1]:
            break
        y, state = lp.apply_with_state(x[:, i:i + n], state)
        pieces.append(y)
        i += n
    np.testing.assert_allclose(np.hstack(pieces), whole[:, :i], atol=1e-12)
    y1, s1 = lp.apply_with_state(x[0, :4])
    y_ref, s_ref = signal.sosfilt(lp.sos, x[0, :4], zi=np.zeros((lp.sos.shape[0], 2)))
    np.testing.assert_allclose(y1, y_ref, atol=1e-14)
    np.testing.assert_allclose(s1, s_ref, atol=1e-14)
