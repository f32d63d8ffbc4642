"""End to end: a simulated lab day whose true strip is off the nominal model, measured by ``labstand run``
on the simulated rig, archived, and recovered by the model update (issues 6 and 15).

Truth: 9.4 N (the session asks for 9.6 N and the simulated tensioner sets it by the load cell, which
reads 0.2 N high), patch leading edge 18 mm, both Kelvin-Voigt coefficients doubled, 5 % more actuator.
The day: the Kapton creeps 0.11 N (time constant 5 min), a grip slips 0.25 N for good at the 6th move,
and the vibrometer is driven into over-range at the 3rd. The fit starts from the nominal model
(StripDesign defaults: 16 mm, 1.13e3 / 4.2e4 Pa s, air 1.2 kg/m^3) at the nominal 9.6 N, with no load-cell prior (the prior
is exactly what is wrong here). The truth it is judged against is the simulated world's own, burst by
burst (tests/fit_cases.py), so changes to how the world runs move the numbers, not the verdict.

The world runs at high fidelity (64 elements with every mode, oversample 16: see
bench/bench_fit_acceptance.py for what the default settings add) and the fit uses the same 64
elements; bench/bench_fit_acceptance.py runs six such days at 128 elements.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fit_cases import NOMINAL_PATCH_KV_PA_S, SimCase, run_case
from labstand.archive import SessionArchive
from labstand.fit import fit_archive
from labstand.modal_view import drive_scale
from labstand.model import StripDesign, StripModel

CASE = SimCase("acceptance", seed=94, nominal_N=9.6, loadcell_offset_N=0.2, edge_m=0.018, kv_factor=2.0,
               actuator=1.05, creep_N=0.11, creep_time_constant_s=300.0, jump_N=-0.25, jump_at_move=6,
               faults={"vibrometer": {"overrange_at_move": 3}}, points=10, averages=4,
               oversample=16, n_modes=62, n_elements=64)
N_ELEMENTS = 64


@pytest.fixture(scope="module")
def day(tmp_path_factory):
    return run_case(CASE, tmp_path_factory.mktemp("acceptance"))


@pytest.fixture(scope="module")
def fit(day):
    return fit_archive(day.archive, n_elements=N_ELEMENTS)


def test_fit_recovers_the_simulated_truth(day, fit):
    archive = SessionArchive.open(day.archive)
    readings = [s["tension_before_N"] for s in archive.point_summaries(archive.blocks()[0])]
    assert np.mean(readings[:4]) == pytest.approx(9.6, abs=0.05)  # the load cell says 9.6 N
    assert any(f["kind"] == "tension_jump" for f in day.faults)
    r = fit.result
    truth = {"tension_N": day.block_truth_N([p.x_m for p in r.points]), "patch_position_m": CASE.edge_m,
             "kv_scale": CASE.kv_factor, "actuator_scale": CASE.actuator}
    assert r.parameter("tension_N").value == pytest.approx(truth["tension_N"], rel=1e-3)
    assert r.parameter("patch_position_m").value == pytest.approx(CASE.edge_m, abs=1e-4)
    assert r.parameter("kv_scale").value == pytest.approx(CASE.kv_factor, rel=0.02)
    assert r.parameter("actuator_scale").value == pytest.approx(CASE.actuator, rel=0.005)
    # honest error bars: a 95 % interval misses now and then (bench_fit_acceptance.py counts them over six
    # days: none missed); here at most one of four, and that one by less than its own half-width
    inside = 0
    for name, value in truth.items():
        lo, hi = r.parameter(name).interval_95
        inside += lo <= value <= hi
        assert lo - (hi - lo) / 2 <= value <= hi + (hi - lo) / 2, (name, lo, value, hi)
    assert inside >= 3
    assert r.bootstrap_resampled_bursts
    # each point at its own tension: the slip and the creep, point by point, to a few mN
    own = np.array([day.point_truth_N(p.x_m, CASE.averages) for p in r.points])
    fitted = r.parameter("tension_N").value + np.array([p.tension_offset_N for p in r.points])
    assert np.max(np.abs(fitted - own)) < 0.005
    assert own.max() - own.min() > 0.3  # the day really moved the tension that much
    # the scan flagged the points right after the slip, and the fit reports them (kept, not outliers)
    assert fit.flagged_points and all("departs from the block's running median" in why for _, why in fit.flagged_points)
    assert not r.downweighted_points
    # the identified poles are common to all points, which the slip put at two tensions (mode 2 comes out
    # split in two), so the table's MACs are low; the fit, point by point, does not depend on them
    assert [m.model_mode for m in r.modes] == [1, 2, 3]
    assert not any(p.at_bound for p in r.parameters)


def test_resampling_bursts_too_counts_the_noise_twice(day, fit):
    # points alone: each point's residual carries its own noise, so the replicates see it once, plus the
    # model-form term; resampling the bursts as well adds that noise again (Davison and Hinkley 1997, sec. 3.8):
    # wider intervals (+14 to +33 % here). With ~20 points the narrower ones under-cover
    # (bench_fit_acceptance.py), so the default resamples both
    both = fit_archive(day.archive, n_elements=N_ELEMENTS, bootstrap=400).result
    points = fit_archive(day.archive, n_elements=N_ELEMENTS, resample_bursts=False, bootstrap=400).result
    assert both.bootstrap_resampled_bursts and not points.bootstrap_resampled_bursts
    for name in ("patch_position_m", "kv_scale", "actuator_scale"):
        p, q = points.parameter(name), both.parameter(name)
        width_points, width_both = np.diff(p.interval_95)[0], np.diff(q.interval_95)[0]
        assert width_points >= 0.9 * 2 * 1.96 * p.std_model_form, name
        assert width_both > 1.05 * width_points, name


def test_the_bare_strips_damping_is_reported_as_not_identifiable(day):
    r = fit_archive(day.archive, n_elements=N_ELEMENTS, free="tension,patch_position,kv_patch,kv_strip,actuator",
                    bootstrap=50).result
    strip = r.parameter("kv_strip_Pa_s")
    assert not strip.identifiable and not strip.at_bound and "not identifiable" in strip.note
    patch = r.parameter("kv_patch_Pa_s")
    assert patch.value == pytest.approx(CASE.kv_factor * NOMINAL_PATCH_KV_PA_S, rel=0.02)
    # the held strip term's span is carried into the patch's model-form error bar, but in air it adds little:
    # the air, not the bare strip's Kelvin-Voigt term, damps the low modes (x2 on it moves their damping by
    # < 0.2 %), so the model-form std stays of the order of the white-noise one (0.6x here: the periodic
    # records' residual is nearly white)
    assert np.isfinite(patch.std_model_form) and 0.3 * patch.std < patch.std_model_form < 3 * patch.std


def test_the_patch_stiffness_is_identifiable_and_found_from_a_wrong_start(day):
    # unlike the bare strip's damping, the patch's stiffness moves the modes apart: x2 shifts them by +1.0,
    # +1.8 and +1.5 % (a tension change moves all three alike), against frequencies known to ~1e-5; so the
    # FRFs pin it to ~1e-4 although it correlates with the tension (-0.95 on the dry run), and a fit started
    # 50 % off comes back to the world's value
    start = StripDesign().with_tension(CASE.nominal_N)
    start = replace(start, patch=replace(start.patch, stiffness_scale=1.5))
    r = fit_archive(day.archive, n_elements=N_ELEMENTS, design=start, bootstrap=0,
                    free="tension,patch_position,kv_patch,patch_stiffness,actuator").result
    stiffness = r.parameter("patch_stiffness_scale")
    assert stiffness.identifiable and not stiffness.at_bound
    assert stiffness.value == pytest.approx(1.0, abs=max(5 * stiffness.std_model_form, 2e-3))
    assert stiffness.std < 2e-3


def test_measured_and_model_levels_agree_through_the_drive_reference(day, fit):
    # what the report does: the FRF's reference decides how the model is driven
    archive = SessionArchive.open(day.archive)
    block = archive.blocks()[0]
    point = min(archive.points(block), key=lambda p: abs(p.x_m - 0.084))
    frf = point.frf
    scale = drive_scale(frf.reference, archive.metadata.rig_config)
    model = StripModel(fit.result.design, N_ELEMENTS)
    sel = (frf.f_Hz > 50) & (frf.f_Hz < 320) & (frf.coherence > 0.95)
    H_model = scale.factor * model.frf([point.x_m], frf.f_Hz[sel], drive=scale.drive,
                                       amplifier_gain=scale.amplifier_gain)[0]
    level_dB = 20 * np.log10(np.abs(frf.H1[sel]) / np.abs(H_model))
    assert abs(np.median(level_dB)) < 0.5, np.median(level_dB)
    assert Path(day.archive).is_dir()
