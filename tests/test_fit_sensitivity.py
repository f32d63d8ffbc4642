"""The fit's analytic sensitivities against finite differences, and its fast FRFs against the direct solve.

Checked against things the fast path does not use: ``StripModel.frf`` (a banded solve of the full model
at every line, through scipy), dense ``scipy.linalg`` solves, central differences of whole re-assembled
models, and ``scipy.optimize.least_squares`` on the same problem.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg as sl

from labstand.fit.frf_model import FrfModel, chebyshev_interpolation, chebyshev_nodes
from labstand.fit.lsq import least_squares_bounded
from labstand.fit.parameters import PARAMETERS, TENSION_STEP_N, ParameterVector
from labstand.model import StripDesign, StripModel, banded
from labstand.model.assembly import assemble, assemble_parts
from labstand.model.sensitivity import BandModel, ModelDerivative, mode_sensitivities, refine_modes

DESIGN = StripDesign()
X_M = np.linspace(0.01, 0.208, 12)
F_HZ = np.linspace(5.0, 325.0, 160)
N_EL = 64
FREE = ("tension_N", "patch_position_m", "kv_scale", "actuator_scale")


def band_model(design: StripDesign) -> BandModel:
    p = assemble_parts(design, N_EL)
    return BandModel.from_parts(p)  # with the air of the design (StripDesign: 1.2 kg/m^3)


@pytest.fixture(scope="module")
def modes():
    model = band_model(DESIGN)
    lam0, vec0 = StripModel(DESIGN, N_EL)._reduced_complex_modes(30)
    lam, psi, ok = refine_modes(model, lam0[:4], vec0[:, :4])
    assert ok
    return model, lam, psi


def test_band_storage_and_lu_match_dense_algebra():
    parts = assemble_parts(DESIGN, 16)
    K = banded.to_sparse(parts.stiffness).toarray()
    assert np.allclose(K, assemble(DESIGN, 16).stiffness.toarray(), rtol=0, atol=1e-12 * np.abs(K).max())
    rng = np.random.default_rng(0)
    x = rng.standard_normal((K.shape[0], 3)) + 1j * rng.standard_normal((K.shape[0], 3))
    Z = parts.stiffness + (2j * np.pi * 100) * parts.damping + (2j * np.pi * 100) ** 2 * parts.mass
    Zd = banded.to_sparse(Z).toarray()
    assert np.allclose(banded.matvec(Z, x), Zd @ x, rtol=1e-13)
    assert np.allclose(banded.BandLU(Z).solve(x), sl.solve(Zd, x), rtol=1e-9)


def test_refined_modes_are_the_full_models_eigenpairs(modes):
    model, lam, psi = modes
    ref = StripModel(DESIGN, N_EL).modes(4).eigenvalues  # Newton on sparse matrices, from its own reduced model
    assert lam == pytest.approx(ref, rel=1e-10)
    for l, v in zip(lam, psi.T):
        assert np.linalg.norm(model.quadratic_matvec(l, v)) <= 1e-9 * np.linalg.norm(
            banded.matvec(model.stiffness, v))
        assert v @ model.slope_matvec(l, v) == pytest.approx(1.0, abs=1e-10)


def test_nelson_sensitivities_match_central_differences(modes):
    model, lam, psi = modes
    parts = assemble_parts(DESIGN, N_EL)
    # the tension's derivative includes the air's (its Reynolds numbers move with the tension), per 0.1 N
    derivs = [PARAMETERS["tension_N"].derivative(DESIGN, parts), ModelDerivative(damping=parts.kelvin_voigt),
              ModelDerivative(mass=parts.mass_patch)]
    assert derivs[0].air_mass_weights is not None
    dlam, dpsi = mode_sensitivities(model, lam, psi, derivs)
    # refine_modes stops at its rounding floor, ~3e-13 |lam| (its docstring), with its own rounding at
    # each of +-h: the difference quotient carries up to 2 x 3e-13 |lam| / (2 h) of it, which is what the
    # last term allows (at h = 1e-5 that noise, 3e-8 |lam|, exceeded 1e-5 of mode 1's tension sensitivity
    # on one CPU and not on another); truncation at h = 1e-4 is below 1e-8 of every sensitivity here
    h = 1e-4
    floor = 3e-13 * np.abs(lam) / h
    variants = [lambda e: replace(DESIGN, tension_N=DESIGN.tension_N + TENSION_STEP_N * e),
                lambda e: replace(DESIGN, kv_damping_Pa_s=DESIGN.kv_damping_Pa_s * np.exp(e),
                                  patch=replace(DESIGN.patch, kv_damping_Pa_s=DESIGN.patch.kv_damping_Pa_s * np.exp(e))),
                lambda e: replace(DESIGN, patch=replace(DESIGN.patch, mass_scale=np.exp(e)))]
    for i, make in enumerate(variants):
        lp, pp, _ = refine_modes(band_model(make(h)), lam, psi)
        lm, pm, _ = refine_modes(band_model(make(-h)), lam, psi)
        assert np.all(np.abs((lp - lm) / (2 * h) - dlam[:, i]) <= 1e-5 * np.abs(dlam[:, i]) + floor)
        fd = (pp - pm) / (2 * h)
        assert np.all(np.linalg.norm(fd - dpsi[:, :, i], axis=0) <= 1e-4 * np.linalg.norm(dpsi[:, :, i], axis=0))


@pytest.fixture(scope="module")
def frf_model():
    vec = ParameterVector(DESIGN, FREE)
    return vec, FrfModel(vec, X_M, F_HZ, n_elements=N_EL, input_scale=50.0)


def test_fast_frfs_are_the_direct_solve_also_at_each_points_own_tension(frf_model):
    vec, model = frf_model
    theta = vec.to_vector(vec.initial)
    H = model.evaluate(theta, jacobian=False).H
    ref = StripModel(DESIGN, N_EL).frf(X_M, F_HZ, amplifier_gain=50.0)
    assert np.max(np.abs(H / ref - 1)) < 1e-7
    # points 2 % off the block tension, either way: exact at the extremes, a few 1e-6 between them
    offsets = np.linspace(-0.2, 0.25, X_M.size)
    H = model.evaluate(theta, offsets, jacobian=False).H
    for i in (0, 3, 7, X_M.size - 1):
        own = StripModel(DESIGN.with_tension(DESIGN.tension_N + offsets[i]), N_EL).frf([X_M[i]], F_HZ,
                                                                                      amplifier_gain=50.0)[0]
        level = np.sqrt(np.mean(np.abs(own) ** 2))
        assert np.max(np.abs(H[i] - own)) < 1e-4 * level


def test_analytic_jacobian_matches_finite_differences(frf_model):
    vec, model = frf_model
    theta = vec.to_vector(vec.initial) + np.array([0.3, 0.2, 0.1, 0.05])
    offsets = np.linspace(-0.05, 0.05, X_M.size)
    for delta, tol in ((None, 1e-4), (offsets, 2e-2)):  # at a point's own tension the Jacobian is O(delta/T)
        J = model.evaluate(theta, delta).jacobian
        for p in range(theta.size):
            h = 1e-5
            up, down = theta.copy(), theta.copy()
            up[p] += h
            down[p] -= h
            fd = (model.evaluate(up, delta, jacobian=False).H - model.evaluate(down, delta, jacobian=False).H) / (2 * h)
            assert np.max(np.abs(fd - J[..., p])) <= tol * np.max(np.abs(J[..., p])), (vec.free[p], delta is None)
    # and the derivative with respect to each point's own tension (the fitted offsets and drift use it)
    out = model.evaluate(theta, offsets, tension_derivative=True)
    h = 1e-5
    fd = (model.evaluate(theta, offsets + h, jacobian=False).H - model.evaluate(theta, offsets - h, jacobian=False).H)
    assert np.max(np.abs(fd / (2 * h) - out.tension_derivative)) <= 1e-3 * np.max(np.abs(out.tension_derivative))


def test_chebyshev_interpolation_is_exact_for_polynomials():
    nodes = chebyshev_nodes(5.0, 325.0, 9)
    x = np.linspace(5.0, 325.0, 50)
    P = chebyshev_interpolation(nodes, np.concatenate([x, nodes[:2]]))
    poly = np.polynomial.Polynomial([1.0, -2.0, 0.5, 3e-3, -1e-5])
    assert P @ poly(nodes) == pytest.approx(poly(np.concatenate([x, nodes[:2]])), rel=1e-10)


def test_bounded_levenberg_marquardt_matches_scipy():
    from scipy.optimize import least_squares

    t = np.linspace(0, 4, 60)
    y = 2.5 * np.exp(-1.3 * t) + 0.4 * np.sin(3 * t) + 0.01 * np.random.default_rng(2).standard_normal(t.size)

    def r_and_j(p):
        e = p[0] * np.exp(-p[1] * t) + p[2] * np.sin(3 * t) - y
        J = np.column_stack([np.exp(-p[1] * t), -p[0] * t * np.exp(-p[1] * t), np.sin(3 * t)])
        return e, J

    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([10.0, 10.0, 0.3])  # the third is held by its bound
    ours = least_squares_bounded([1.0, 0.5, 0.1], lo, hi, fun_and_jac=r_and_j, ftol=1e-14, xtol=1e-14)
    ref = least_squares(lambda p: r_and_j(p)[0], [1.0, 0.5, 0.1], jac=lambda p: r_and_j(p)[1], bounds=(lo, hi),
                        ftol=1e-14, xtol=1e-14, gtol=1e-14)
    assert ours.x == pytest.approx(ref.x, rel=1e-7)
    assert ours.x[2] == 0.3 and ours.cost == pytest.approx(ref.cost, rel=1e-12)
    fd = least_squares_bounded([1.0, 0.5, 0.1], lo, hi, fun=lambda p: r_and_j(p)[0], ftol=1e-14, xtol=1e-14)
    assert fd.x == pytest.approx(ref.x, rel=1e-5)


def test_lead_wire_jacobian_matches_finite_differences():
    design = replace(DESIGN, patch=replace(DESIGN.patch, lead_wire_stiffness_N_m=60.0))
    vec = ParameterVector(design, ("lead_wire_stiffness_N_m", "patch_mass_scale"))
    model = FrfModel(vec, X_M[::3], F_HZ[::4], n_elements=N_EL, input_scale=50.0)
    theta = vec.to_vector(vec.initial)
    J = model.evaluate(theta).jacobian
    h = 1e-5
    for p in range(theta.size):
        up, down = theta.copy(), theta.copy()
        up[p] += h
        down[p] -= h
        fd = (model.evaluate(up, jacobian=False).H - model.evaluate(down, jacobian=False).H) / (2 * h)
        assert np.max(np.abs(fd - J[..., p])) <= 1e-4 * np.max(np.abs(J[..., p])), vec.free[p]
    # and the fast model is the direct solve with the spring in it
    ref = StripModel(design, N_EL).frf(X_M[::3], F_HZ[::4], amplifier_gain=50.0)
    assert np.max(np.abs(model.evaluate(theta, jacobian=False).H / ref - 1)) < 1e-7
