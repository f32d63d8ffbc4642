"""Monte-Carlo design studies (issue 17): sampling, the nominal gain on another mesh, the judged figures.

Checked against things the study did not write: the LQR's guaranteed gain margin (Safonov and Athans: a
full-state LQR loop stays stable for any input gain in [1/2, inf)), the existing single-design evaluation
of labstand.control.study, and the L2 projection of a smooth field onto two different meshes.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from labstand.cli import main
from labstand.control.lqr import LqrWeights, cross_gain, design_lqr, gain_on
from labstand.control.montecarlo import (Nominal, ParameterDistribution, ParameterPrior, evaluate_lqr,
                                         fitted_distribution, parse_distribution, plant_design)
from labstand.control.study import StudyConfig, evaluate_design
from labstand.campaign.study import run_study
from labstand.errors import ConfigError
from labstand.model import StripDesign, StripModel

FAST = StudyConfig(actuator_scale=1e4, n_elements=32, n_modes=6, t_end_s=0.4)


def test_the_nominal_gain_on_its_own_mesh_is_phi_t_m():
    model = StripModel(StripDesign(), 48)
    design = design_lqr(model, LqrWeights(), 6)
    assert gain_on(design, model, StripModel(StripDesign(), 48)) is design.gain_full
    quadrature = cross_gain(design, model, model)
    np.testing.assert_allclose(quadrature, design.gain_full, rtol=0, atol=1e-12 * np.abs(design.gain_full).max())


def test_the_nominal_gain_reads_the_same_modal_state_on_a_moved_patch_mesh():
    nominal_design = StripDesign()
    moved = replace(nominal_design, patch=replace(nominal_design.patch, leading_edge_m=0.0178))
    nominal, plant = StripModel(nominal_design, 64), StripModel(moved, 64)
    design = design_lqr(nominal, LqrWeights(), 8)
    gain = gain_on(design, nominal, plant)
    assert gain.shape == (1, 2 * plant.n_dof)
    L = nominal_design.length_m
    for shape in (lambda x: np.sin(3 * np.pi * x / L), lambda x: np.sin(np.pi * x / L) + 0.2 * np.sin(2 * np.pi * x / L)):
        w_nominal, w_plant = nominal.project_displacement(shape), plant.project_displacement(shape)
        u_nominal = design.gain_full[0, :nominal.n_dof] @ w_nominal
        u_plant = gain[0, :plant.n_dof] @ w_plant
        assert u_plant == pytest.approx(u_nominal, rel=1e-5)


def test_a_plant_at_the_nominal_values_gets_the_single_design_figures():
    nominal = Nominal.build(FAST, {"tension_N": 10.5}, lqr=True, sensors=False)
    row = evaluate_lqr(nominal, {"tension_N": 10.5})
    model = StripModel(nominal.design, FAST.n_elements)
    point, _, _ = evaluate_design(FAST, model, nominal.lqr, FAST.actuator_scale, FAST.weights.r)
    assert row["stable"] is point.stable is True
    assert row["max_real_part_1_s"] == point.max_real_part_1_s
    assert (row["settling_time_s"], row["peak_voltage_V"]) == (point.settling_time_energy_s, point.peak_voltage_V)


def test_lqr_keeps_its_guaranteed_gain_margin_on_every_sampled_actuator():
    prior = ParameterPrior(overrides=(ParameterDistribution("actuator_scale", "uniform", 0.55, 5.0),
                                      ParameterDistribution("tension_N", "normal", 10.5, 0.3)))
    outcome = run_study("lqr", prior, FAST, samples=6, seed=4, workers=1)
    t = outcome.table
    assert (t["status"] == "ok").all() and t["stable"].all() and (t["stability_margin_1_s"] > 0).all()
    assert t["actuator_scale"].between(0.55, 5.0).all() and t["actuator_scale"].std() > 0.3
    # the same gain through a weaker actuator damps least: the weakest sample settles last
    assert t.loc[t["actuator_scale"].idxmin(), "settling_time_s"] == t["settling_time_s"].max()
    again = run_study("lqr", prior, FAST, samples=6, seed=4, workers=1, chunk=2)
    pd.testing.assert_frame_equal(again.table, t)          # seeded, and the chunking changes nothing


def test_a_mixture_over_fits_draws_from_each_and_logs_scales():
    far = ParameterPrior(components=((fitted_distribution("tension", 9.0, 0.01),),
                                     (fitted_distribution("tension", 12.0, 0.01),)))
    values, component = far.draw(400, seed=1)
    t = values["tension_N"]
    assert set(np.unique(component)) == {0, 1} and 0.4 < component.mean() < 0.6
    assert np.allclose(t[component == 0], 9.0, atol=0.06) and np.allclose(t[component == 1], 12.0, atol=0.06)
    assert far.nominal() == {"tension_N": 10.5}
    kv = fitted_distribution("kv_damping", 1.5, 0.15)
    assert (kv.kind, kv.a, kv.b) == ("lognormal", 1.5, pytest.approx(0.1))
    assert fitted_distribution("tension", 10.0, float("nan")).kind == "fixed"


def test_distribution_text_and_its_errors():
    d = parse_distribution("patch_position=uniform:0.014,0.018")
    assert (d.name, d.kind, d.a, d.b) == ("patch_position_m", "uniform", 0.014, 0.018)
    assert parse_distribution(d.text()) == d
    for bad in ("tension", "tension=normal:1", "tension=gauss:1,2", "nothing=normal:1,2", "tension=uniform:2,1",
                "kv=lognormal:-1,0.1", "tension=normal:1,-1", "tension=normal:nan,1"):
        with pytest.raises(ConfigError):
            parse_distribution(bad)
    with pytest.raises(ConfigError, match="physical range"):
        plant_design({"tension_N": -1.0}, tension_N=10.5)


NAMES = st.sampled_from(["tension", "kv_damping", "patch_position_m", "actuator", "nothing", ""])
KINDS = st.sampled_from(["normal", "lognormal", "uniform", "fixed", "gauss", ""])
NUMBER = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=4))
TEXTS = st.one_of(st.text(max_size=30), st.builds(lambda n, k, a, b, sep: f"{n}={k}:{a}{sep}{b}", NAMES, KINDS, NUMBER,
                                                  NUMBER, st.sampled_from([",", "", ",,"])))


@settings(max_examples=100, deadline=None)
@given(TEXTS)
def test_any_distribution_text_is_a_distribution_or_a_config_error(text):
    try:
        d = parse_distribution(text)
    except ConfigError:
        return
    assert isinstance(d, ParameterDistribution) and d.text().startswith(d.name + "=")
    assert d.draw(np.random.default_rng(0), 5).shape == (5,)


def test_study_command_writes_a_table_and_a_figure(tmp_path, capsys):
    out = tmp_path / "s.csv"
    argv = ["study", "sensors", "--samples", "5", "--param", "tension=normal:10.5,0.5",
            "--param", "patch_position=uniform:0.014,0.019", "--elements", "32", "--workers", "1", "--seed", "3",
            "--out", str(out), "--json", "--quiet"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["schema"] == "labstand.study/1" and doc["summary"]["samples"] == 5 and len(doc["rows"]) == 5
    assert all(1 <= r["best_point"] <= 20 and r["nominal_best_score_ratio"] <= 1.0 for r in doc["rows"])
    assert (tmp_path / "s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["rows"] == doc["rows"]
    assert main(["study", "sensors", "--samples", "2", "--redesign", "--param", "tension=fixed:10", "--workers", "1",
                 "--out", str(tmp_path / "t.csv")]) == 1
    assert "--redesign applies to the lqr study" in capsys.readouterr().err
