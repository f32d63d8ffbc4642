"""The fit's model carries the air, as the simulated truth does: an in-air strip is recovered by a fit in
air, and a vacuum fit of the same FRFs is biased (the air's added mass goes into tension and patch).

The 'measured' FRFs are ``StripModel``'s (256 elements, its dense air operator and scipy's banded
solve), not the fit's fast model (band LU + Woodbury, 64 elements).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from labstand.fit.frf_model import FrfModel
from labstand.fit.parameters import ParameterVector
from labstand.fit.update import fit_frfs
from labstand.model import StripDesign, StripModel

from test_fit_update import with_noise

X_M = np.linspace(0.02, 0.2, 10)
F_HZ = np.arange(0.0, 340.0001, 0.25)
IN_AIR = StripDesign()                                  # 1.2 kg/m^3: the lab's, and the sim's default
VACUUM = replace(IN_AIR, air_density_kg_m3=0.0)
TRUE = replace(IN_AIR, tension_N=10.2, patch=replace(IN_AIR.patch, leading_edge_m=0.0172))
FREE = ("tension", "patch_position", "kv_damping", "actuator")


@pytest.fixture(scope="module")
def measured():
    H = StripModel(TRUE, 256).frf(X_M, F_HZ[1:], drive="amplifier", amplifier_gain=50.0)
    return with_noise(H, 0.01, np.random.default_rng(14))


def fit(measured, start: StripDesign):
    H, coh = measured
    return fit_frfs(F_HZ, X_M, H, coherence=coh, n_averages=5, design=start, free=FREE, band_Hz=(50.0, 320.0),
                    bootstrap=0, identifiability=False)


@pytest.fixture(scope="module")
def in_air(measured):
    return fit(measured, IN_AIR)


def test_the_fast_model_has_the_air_of_the_model():
    vec = ParameterVector(IN_AIR, ("tension_N",))
    f = np.linspace(50.0, 320.0, 200)
    H = FrfModel(vec, X_M, f, n_elements=64, input_scale=50.0).evaluate(vec.to_vector(vec.initial)).H
    assert np.max(np.abs(H / StripModel(IN_AIR, 64).frf(X_M, f, amplifier_gain=50.0) - 1)) < 1e-7
    vacuum = StripModel(VACUUM, 64).frf(X_M, f, amplifier_gain=50.0)
    assert np.max(np.abs(H / vacuum - 1)) > 0.5                 # the air moves every peak


def test_a_fit_in_air_recovers_the_in_air_strip(in_air):
    assert in_air.design.air_density_kg_m3 == 1.2 and 0.5 < in_air.sigma < 3.0
    p = {q.name: q for q in in_air.parameters}
    assert p["tension_N"].value == pytest.approx(TRUE.tension_N, rel=1e-3)
    assert p["patch_position_m"].value == pytest.approx(TRUE.patch.leading_edge_m, abs=1e-4)
    assert p["kv_scale"].value == pytest.approx(1.0, rel=0.1)
    assert p["actuator_scale"].value == pytest.approx(1.0, rel=0.01)


def test_a_vacuum_fit_of_the_same_strip_is_biased(measured, in_air):
    r = fit(measured, VACUUM)
    p = {q.name: q for q in r.parameters}
    # without the air's ~10-20 % of moving mass the model lowers its frequencies the only ways it can: the
    # tension comes out 13 % low (8.87 N for 10.2 N), the patch 3.6 mm off (it trades mass for position),
    # damping and actuator absorb the rest, and the misfit is ~80 noise units against ~1
    assert p["tension_N"].value - TRUE.tension_N < -1.0
    assert abs(p["tension_N"].value - TRUE.tension_N) > 10 * p["tension_N"].std
    assert abs(p["patch_position_m"].value - TRUE.patch.leading_edge_m) > 2e-3
    assert r.sigma > 20 * in_air.sigma
