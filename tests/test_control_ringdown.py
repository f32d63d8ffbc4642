"""Damping from ring-downs: the matrix pencil against closed forms and against the model's complex modes."""

import numpy as np
import pytest

from labstand.control.ringdown import decay_window, envelope_damping, fit_decay, mode_pole
from labstand.control.simulate import paper_disturbance
from labstand.errors import ConfigError
from labstand.model import StripModel

FS = 2000.0


def decay(t, modes):
    y = np.zeros_like(t)
    for f, zeta, a, phase in modes:
        wn = 2 * np.pi * f
        y += a * np.exp(-zeta * wn * t) * np.cos(wn * np.sqrt(1 - zeta ** 2) * t + phase)
    return y


def test_pencil_recovers_closed_form_decays_in_noise():
    t = np.arange(1600) / FS
    truth = [(72.7, 0.074, 1.0, 0.3), (221.3, 0.074, 0.4, -1.0), (287.5, 0.014, 0.7, 2.0)]
    y = decay(t, truth) + 1e-4 * np.random.default_rng(3).standard_normal(t.size)
    window = decay_window(y, 0)
    poles = fit_decay(y[window], FS)
    for f, zeta, a, _ in truth:
        p = mode_pole(poles, f)
        assert p.frequency_Hz == pytest.approx(f, rel=1e-4)
        assert p.damping_ratio == pytest.approx(zeta, rel=1e-2)
        assert p.amplitude == pytest.approx(a, rel=2e-2)
    # the log-envelope slope agrees for the separated, lightly damped mode 3
    assert envelope_damping(y, FS, 287.5, window) == pytest.approx(0.014, rel=0.1)
    assert mode_pole(poles, 150.0) is None


def test_window_ends_at_the_noise():
    t = np.arange(8000) / FS
    y = decay(t, [(100.0, 0.05, 1.0, 0.0)]) + 1e-5 * np.random.default_rng(1).standard_normal(t.size)
    w = decay_window(y, 100, max_samples=10_000)
    # e^(-zeta w t) reaches 10 x 1e-5 after ln(1e4)/(0.05 * 2 pi 100) = 0.29 s
    assert w.start == 100 and 0.2 < (w.stop - w.start) / FS < 0.35
    with pytest.raises(ConfigError, match="at least 8"):
        fit_decay(y[:5], FS)


def test_pencil_finds_the_models_complex_modes_in_its_free_decay():
    """The strip's free decay from the paper's w(0) at x = 114 mm: the damping of modes 1 and 3 (the ones
    sin(3 pi x/L) excites) equals the complex eigenvalues', found by two unrelated computations."""
    model = StripModel(n_elements=32)
    t = np.arange(2048) / FS
    _, v = model.free_response(paper_disturbance(model), np.zeros(model.n_dof), t)
    y = (model.basis([0.1142]) @ v)[0]
    poles = fit_decay(y, FS, order=40)
    modes = model.modes(3)
    for k in (0, 2):
        p = mode_pole(poles, modes.frequencies_Hz[k])
        assert p.frequency_Hz == pytest.approx(modes.frequencies_Hz[k], rel=1e-5)  # 30-mode model vs the full
        assert p.damping_ratio == pytest.approx(modes.damping_ratios[k], rel=1e-3)
