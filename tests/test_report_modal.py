"""The report's modal helpers: MAC, peak-picked shapes, drive scaling, the design from the configuration."""

from __future__ import annotations

import numpy as np
import pytest

from labstand.fit.archive_fit import input_scale_for
from labstand.model import StripDesign, StripModel
from labstand.report import mac, quadrature_shapes
from labstand.modal_view import align_shapes, design_for, drive_scale, pick_resonances


@pytest.fixture(scope="module")
def model() -> StripModel:
    return StripModel(StripDesign().with_tension(10.5), 48)


def test_mac_is_one_for_scaled_copies_and_zero_for_orthogonal_shapes():
    a = np.array([[1.0, 0.0], [2.0, 1.0], [3.0, -2.0]])
    b = np.column_stack([-4.0 * a[:, 0], np.array([1.0, -2.0, 1.0])])  # second column orthogonal to a[:, 0]
    M = mac(a, b)
    assert M.shape == (2, 2)
    assert M[0, 0] == pytest.approx(1.0)
    assert M[0, 1] == pytest.approx(0.0, abs=1e-15)
    assert 0.0 <= M[1, 0] <= 1.0
    assert mac(a, np.zeros((3, 1)))[0, 0] == 0.0
    with pytest.raises(ValueError, match="same points"):
        mac(a, np.ones((4, 2)))


def test_peak_picked_shapes_match_the_model_even_with_a_common_phase_lag(model):
    x = np.linspace(0.01, 0.208, 15)
    f = np.arange(0.0, 350.0, 0.25)
    delay = np.exp(-2j * np.pi * f * 1e-3)  # a 1 ms filter/decoder delay common to every point
    H = model.frf(x, f, drive="pzt") * delay
    peaks = pick_resonances(f, H, 3)
    assert np.allclose(peaks, model.modes(3).frequencies_Hz, atol=0.3)
    fe = model.mode_shapes(x, 3)
    picked = quadrature_shapes(f, H, x, peaks)
    assert np.all(np.diag(mac(picked.shapes, fe)) > 0.999)
    # why the dominant-phase component and not the plain imaginary part: the delay rotates mode 3 by ~100 deg
    lines = [int(np.argmin(np.abs(f - p))) for p in peaks]
    imaginary = np.column_stack([(H[:, i] / (2j * np.pi * f[i])).imag for i in lines])
    assert mac(imaginary, fe)[2, 2] < 0.995
    aligned = align_shapes(picked.shapes, fe)
    for k in range(3):
        assert np.max(np.abs(aligned[:, k])) == pytest.approx(1.0)
        assert np.dot(aligned[:, k], fe[:, k]) > 0


def test_drive_scale_follows_the_reference_record():
    rig = {"amplifier": {"gain": 40.0, "monitor_ratio": 0.02}}
    monitor = drive_scale("drive_monitor_V", rig)
    assert (monitor.drive, monitor.factor) == ("pzt", pytest.approx(50.0))
    command = drive_scale("drive_command_V", rig)
    assert (command.drive, command.factor) == ("pzt", pytest.approx(40.0))
    measured_input = drive_scale("amplifier_input_V", rig)  # what labstand run writes
    assert (measured_input.drive, measured_input.factor) == ("pzt", pytest.approx(40.0))
    assert "monitor" in measured_input.explanation and "ASSUMED" not in measured_input.explanation


@pytest.mark.parametrize("rig", [{"amplifier": {"gain": 40.0, "monitor_ratio": 0.02}}, {"amplifier": {}}, {},
                                 {"vibrometer": {"gain": 7.0}}])
@pytest.mark.parametrize("reference", ["amplifier_input_V", "drive_monitor_V", "drive_command_V"])
def test_report_scales_the_model_exactly_as_the_fit_does(rig, reference, model):
    """The nominal (report) and the updated (fit) model of one figure must use one conversion: a
    missing monitor_ratio once drew the nominal model 40 dB off the updated one, and a 'gain' of
    another instrument was taken for the amplifier's."""
    scale = drive_scale(reference, rig)
    assert scale.factor == pytest.approx(input_scale_for(reference, rig))
    f = np.array([50.0, 100.0])
    model_frf = scale.factor * model.frf([0.084], f, drive=scale.drive, amplifier_gain=scale.amplifier_gain)[0]
    fit_frf = input_scale_for(reference, rig) * model.frf([0.084], f, drive="pzt")[0]
    np.testing.assert_allclose(model_frf, fit_frf, rtol=1e-12)
    if "monitor_ratio" not in rig.get("amplifier", {}) and reference == "drive_monitor_V":
        assert "ASSUMED" in scale.explanation
    if "gain" not in rig.get("amplifier", {}) and reference != "drive_monitor_V":
        assert "ASSUMED" in scale.explanation and scale.factor == pytest.approx(50.0)


def test_design_takes_numeric_strip_overrides_only():
    design = design_for(9.0, {"strip": {"thickness_m": 60e-6, "tension_N": 3.0, "name": "x", "flag": True}})
    assert design.tension_N == 9.0
    assert design.thickness_m == 60e-6
    assert design_for(9.0, {}).thickness_m == StripDesign().thickness_m
