"""Fit to natural-frequency tables: the paper's Table 2, calibrated on 10.5 N or on all tensions."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from labstand.errors import ConfigError, DataFormatError
from labstand.fit.frequencies import (FrequencyEntry, fit_frequency_table, paper_table, read_frequency_csv)
from labstand.model import StripDesign, StripModel
from labstand.model.paper import PAPER_WORST_ERROR_PCT, table2


#: The fit's free parameters before the lead wires: the patch's position, mass and bending stiffness.
NO_WIRES = "patch_position,patch_mass,patch_stiffness"


@pytest.fixture(scope="module")
def on_10p5():
    return fit_frequency_table(paper_table(), calibrate_on=[10.5])


@pytest.fixture(scope="module")
def on_10p5_no_wires():
    return fit_frequency_table(paper_table(), calibrate_on=[10.5], free=NO_WIRES)


@pytest.fixture(scope="module")
def on_10p5_vacuum_no_wires():
    return fit_frequency_table(paper_table(), calibrate_on=[10.5], design=StripDesign().in_vacuum(), free=NO_WIRES)


def test_in_a_vacuum_three_patch_parameters_meet_the_three_10p5_peaks_exactly(on_10p5_vacuum_no_wires):
    # three parameters, three frequencies: met exactly; no scatter left to give a std
    fit = on_10p5_vacuum_no_wires
    assert fit.worst_error_pct("calibration") < 0.01
    assert fit.worst_error_pct("prediction") == pytest.approx(4.42, abs=0.01)
    # ... but only with a bimorph bending ~9x more easily than Table 1's solid PZT body
    assert fit.parameters["patch_stiffness_scale"][0] < 0.15


def test_without_lead_wires_calibrated_on_10p5_in_air_predicts_as_well_as_the_paper(on_10p5_no_wires):
    fit = on_10p5_no_wires
    assert fit.calibrate_on_N == (10.5,) and fit.design.air_density_kg_m3 == 1.2
    cal = [r for r in fit.rows if r.calibration]
    assert {r.tension_N for r in cal} == {10.5} and len(cal) == 3
    # the air lowers the strip's own modes 2 and 3 by 5-6 %, more than the patch can give back: the
    # 10.5 N peaks are no longer met exactly (0.83 %), and the patch comes out near Table 1's stiffness
    assert 0.5 < fit.worst_error_pct("calibration") < 1.0
    assert 4.0 < fit.worst_error_pct("prediction") <= 4.4
    assert fit.worst_error_pct("prediction") <= PAPER_WORST_ERROR_PCT
    assert fit.parameters["patch_stiffness_scale"][0] > 0.3
    assert len([r for r in fit.rows if not r.calibration]) == 9
    d = fit.as_dict()
    assert {m["used_for"] for m in d["modes"]} == {"calibration", "prediction"}
    assert all("tension_N" in m and "model_frequency_Hz" in m for m in d["modes"])


def test_with_the_lead_wires_calibrated_on_10p5_in_air_predicts_within_4_pct(on_10p5):
    # patch position, mass and the lead wires' spring (the default): the three peaks exactly, the
    # other nine rows predicted within 2.35 % (worst: mode 3 at 6.9 N), with Table 1's bending stiffness
    assert on_10p5.worst_error_pct("calibration") < 0.01
    assert on_10p5.worst_error_pct("prediction") <= 4.0
    spring = on_10p5.parameters["lead_wire_stiffness_N_m"]
    assert 20.0 < spring[0] < 200.0 and spring[2] == "N/m"      # ~1 cm of free 30 AWG wire: ~80 N/m
    assert 0.7 < on_10p5.parameters["patch_mass_scale"][0] < 1.1


def test_calibrated_on_all_tensions():
    result = fit_frequency_table(paper_table())
    assert result.calibrate_on_N == (6.9, 8.8, 10.5, 12.0)
    assert all(r.calibration for r in result.rows)
    assert result.worst_error_pct("all") <= 3.0       # 1.73 % in air with the lead wires
    # better than the nominal design (patch at 16 mm, Table 1 bimorph), which is 5.4 % off in air
    nominal = max(abs(r.error_pct) for r in _nominal_rows())
    assert result.worst_error_pct("all") < nominal
    assert all(s > 0 for _, s, _ in result.parameters.values())
    # without the wires mode 1 keeps it above 3 % (6.9 N 3.1 % low, 12 N 2.2 % high): see the next test
    no_wires = fit_frequency_table(paper_table(), free=NO_WIRES)
    assert 3.0 < no_wires.worst_error_pct("all") <= 3.2
    worst = max(no_wires.rows, key=lambda r: abs(r.error_pct))
    assert (worst.tension_N, worst.mode) == (6.9, 1) and worst.error_pct > 0
    # the vacuum matches as well (1.66 %), with another patch (14.5 mm, mass x1.16 against 26.5 mm, x0.88)
    vacuum = fit_frequency_table(paper_table(), design=StripDesign().in_vacuum())
    assert abs(vacuum.worst_error_pct("all") - result.worst_error_pct("all")) < 0.2
    assert vacuum.parameters["patch_position_m"][0] < result.parameters["patch_position_m"][0] - 5e-3


def test_table2s_mode_1_needs_a_stiffness_the_tension_does_not_give():
    # Model-free: if mode 1's stiffness were proportional to the tension (string, air and any patch
    # mass, however placed), f1 / sqrt(T) would be one constant. Table 2's spreads by +-3.00 %, so no such
    # model meets mode 1 within 3 % at all four tensions, whatever else it fits.
    mode1 = sorted((e.tension_N, e.frequency_Hz) for e in paper_table() if e.mode == 1)
    ratio = np.array([f / np.sqrt(t) for t, f in mode1])
    best_worst_pct = 100 * (ratio.max() - ratio.min()) / (ratio.max() + ratio.min())
    assert best_worst_pct == pytest.approx(3.00, abs=0.01)
    # instead f1^2 is linear in T with an intercept: 409 (T + 2.5 N) Hz^2 to 0.3 %
    t, f = np.array(mode1).T
    slope, intercept = np.polyfit(t, f ** 2, 1)
    assert slope == pytest.approx(409, rel=0.02) and intercept / slope == pytest.approx(2.5, abs=0.15)
    assert np.max(np.abs(np.sqrt(slope * t + intercept) / f - 1)) < 0.003


def _nominal_rows():
    return table2(n_elements=64)


def test_known_design_is_recovered_from_its_own_frequencies():
    truth = replace(StripDesign(), patch=replace(StripDesign().patch, leading_edge_m=0.021, mass_scale=1.2))
    entries = []
    for t in (7.0, 11.0):
        f = StripModel(truth.with_tension(t), 64).undamped_modes(3)[0] / (2 * 3.141592653589793)
        entries += [FrequencyEntry(t, k + 1, float(f[k])) for k in range(3)]
    result = fit_frequency_table(entries, free="patch_position,patch_mass")
    assert result.parameters["patch_position_m"][0] == pytest.approx(0.021, abs=1e-5)
    assert result.parameters["patch_mass_scale"][0] == pytest.approx(1.2, rel=1e-4)
    assert result.worst_error_pct() < 1e-4


def test_csv_reading_and_errors(tmp_path):
    good = tmp_path / "f.csv"
    good.write_text("# measured\ntension_N,mode,frequency_Hz\n10.5,1,73.0\n10.5,2,214.4\n")
    assert read_frequency_csv(good) == (FrequencyEntry(10.5, 1, 73.0), FrequencyEntry(10.5, 2, 214.4))
    bad = tmp_path / "b.csv"
    bad.write_text("T,mode,f\n10.5,1,73\n")
    with pytest.raises(DataFormatError, match="expected columns tension_N,mode,frequency_Hz"):
        read_frequency_csv(bad)
    bad.write_text("tension_N,mode,frequency_Hz\n10.5,one,73\n")
    with pytest.raises(DataFormatError, match="line 2"):
        read_frequency_csv(bad)
    with pytest.raises(ConfigError, match="calibrate_on"):
        fit_frequency_table(read_frequency_csv(good), calibrate_on=[8.8])
    with pytest.raises(ConfigError, match="tension_scale"):
        fit_frequency_table(read_frequency_csv(good), free="tension")


def test_no_free_parameter_evaluates_the_design():
    result = fit_frequency_table(paper_table(), free=())
    nominal = {(r.tension_N, r.mode): r.model_Hz for r in _nominal_rows()}
    assert all(r.model_Hz == pytest.approx(nominal[(r.tension_N, r.mode)], rel=1e-3) for r in result.rows)
    assert result.parameters == {}
