"""The FE model against closed forms, convergence, matrix properties and energy balance."""

from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg as sl

from labstand.errors import ConfigError
from labstand.model import PatchDesign, StripDesign, StripModel, string_frequencies_Hz
from labstand.model.assembly import assemble


@pytest.fixture(scope="module")
def model256():
    return StripModel(StripDesign(), 256)


@pytest.mark.parametrize("modulus_scale", [1.0, 1e4])
def test_uniform_pinned_beam_under_tension_matches_closed_form(modulus_scale):
    # 1e4 x modulus makes bending carry a real share of the stiffness, so both terms are tested
    bare = replace(StripDesign(), modulus_Pa=230e6 * modulus_scale).without_patch().in_vacuum()
    f = StripModel(bare, 64).undamped_modes(5)[0] / (2 * np.pi)
    exact = string_frequencies_Hz(bare, 5)
    np.testing.assert_allclose(f, exact, rtol=1e-4)
    if modulus_scale > 1:
        string_only = np.arange(1, 6) / (2 * bare.length_m) * np.sqrt(bare.tension_N / bare.mass_per_length_kg_m)
        assert np.all(exact / string_only - 1 > 1e-3), "bending must matter in this case"


def test_string_limit_as_bending_stiffness_vanishes():
    bare = replace(StripDesign(), modulus_Pa=1e-3).without_patch().in_vacuum()
    f = StripModel(bare, 64).undamped_modes(5)[0] / (2 * np.pi)
    n = np.arange(1, 6)
    string = n / (2 * bare.length_m) * np.sqrt(bare.tension_N / bare.mass_per_length_kg_m)
    np.testing.assert_allclose(f, string, rtol=1e-5)


def test_convergence_is_monotone_and_within_0p2_percent():
    design = StripDesign()
    freqs = [StripModel(design, n).undamped_modes(3)[0] for n in (32, 64, 128, 256, 512, 1024)]
    freqs = np.array(freqs)
    # nested spaces: Rayleigh-Ritz values can only fall (allow round-off of the eigensolver)
    assert np.all(np.diff(freqs, axis=0) <= 1e-9 * freqs[1:]), freqs
    change = np.abs(freqs[3] - freqs[5]) / freqs[5]
    assert np.all(change < 2e-3), change


def test_frequencies_move_smoothly_as_the_patch_slides_within_an_element():
    # the patch edges are break points, so sliding the patch by fractions of an element changes
    # the frequencies smoothly; snapping elements to the patch would give steps and flat runs (in a
    # vacuum: in air mode 3 sits near a turning point in the patch position, real curvature)
    base = StripDesign().in_vacuum()
    h = base.length_m / 256
    edges = base.patch.leading_edge_m + h * np.linspace(0.0, 1.0, 11)
    f = np.array([StripModel(replace(base, patch=replace(base.patch, leading_edge_m=e)), 256)
                  .undamped_modes(3)[0] for e in edges])
    first = np.diff(f, axis=0)
    second = np.diff(f, n=2, axis=0)
    assert np.all(np.abs(first) > 0)
    assert np.all(np.sign(first) == np.sign(first[0]))
    assert np.all(np.abs(second) < 0.05 * np.abs(first).max(axis=0))


def test_matrices_symmetric_positive_definite():
    m = assemble(StripDesign(), 64)
    for name in ("mass", "stiffness", "air_mass"):
        A = getattr(m, name).toarray()
        np.testing.assert_allclose(A, A.T, rtol=0, atol=1e-12 * np.abs(A).max())
        sl.cholesky(A)  # raises unless positive definite
    C = m.damping.toarray()
    np.testing.assert_allclose(C, C.T, atol=1e-12 * np.abs(C).max())
    assert np.linalg.eigvalsh(C).min() > -1e-12 * np.abs(C).max()


def test_mass_matrix_integrates_the_total_mass():
    design = StripDesign()
    m = assemble(design, 64)
    # sum of the full partition-of-unity basis integrates rhoA: include the dropped end functions
    ones = np.ones(m.n_dof)
    total = design.mass_per_length_kg_m * design.length_m + design.patch.mass_per_length_kg_m * design.patch.length_m
    # the pinned basis misses only the two end functions, whose mass is tiny on a fine end element
    assert ones @ (m.mass @ ones) == pytest.approx(total, rel=0.05)


def test_actuator_moment_per_volt_from_table1():
    p = PatchDesign()
    assert p.moment_per_volt_Nm_per_V == pytest.approx(0.25 * 2.86e9 * 0.019 * 4.2e-12 * 533.4e-6, rel=1e-12)
    assert p.moment_per_volt_Nm_per_V == pytest.approx(3.043e-8, rel=1e-3)
    assert replace(p, actuator_scale=2.0).moment_per_volt_Nm_per_V == pytest.approx(2 * p.moment_per_volt_Nm_per_V)


def test_complex_modes_equal_dense_full_order_eigenvalues():
    m = StripModel(StripDesign(), 32)
    M, K, C = (a.toarray() for a in (m.matrices.mass, m.matrices.stiffness, m.matrices.damping))
    n = M.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-sl.solve(M, K), -sl.solve(M, C)]])
    lam = sl.eigvals(A)
    lam = lam[lam.imag > 0]
    lam = lam[np.argsort(np.abs(lam))][:4]
    r = m.modes(4)
    np.testing.assert_allclose(r.frequencies_Hz, np.abs(lam) / (2 * np.pi), rtol=1e-9)
    np.testing.assert_allclose(r.damping_ratios, -lam.real / np.abs(lam), rtol=1e-7)


def test_damping_is_not_proportional_and_in_the_lab_range(model256):
    r = model256.modes(3)
    assert np.all((r.damping_ratios > 1e-3) & (r.damping_ratios < 0.02))
    omega, Phi = model256.undamped_modes(6)
    Cm = Phi.T @ (model256.matrices.damping @ Phi)
    off = np.abs(Cm - np.diag(np.diag(Cm))).max()
    assert off > 1e-3 * np.abs(np.diag(Cm)).max(), "damping should couple the modes"


def test_undamped_free_response_conserves_energy():
    design = replace(StripDesign(air_damping_Ns_m2=0.0, kv_damping_Pa_s=0.0),
                     patch=replace(PatchDesign(), kv_damping_Pa_s=0.0)).in_vacuum()
    m = StripModel(design, 128)
    L = design.length_m
    w0 = m.project_displacement(lambda x: np.sin(3 * np.pi * x / L) / 256)
    t = np.linspace(0, 0.2, 401)
    w, v = m.free_response(w0, np.zeros_like(w0), t)
    E = m.energy_J(w, v)
    assert E[0] > 0
    np.testing.assert_allclose(E, E[0], rtol=1e-9)


def test_damped_free_response_loses_energy_at_the_rate_the_damping_predicts():
    m = StripModel(StripDesign(), 128)
    L = m.design.length_m
    w0 = m.project_displacement(lambda x: np.sin(3 * np.pi * x / L) / 256)
    t = np.linspace(0, 0.1, 20001)
    w, v = m.free_response(w0, np.zeros_like(w0), t)
    E = m.energy_J(w, v)
    power = np.sum(v * (m.matrices.damping @ v), axis=0)  # dE/dt = -v'Cv
    from scipy.integrate import cumulative_simpson

    dissipated = cumulative_simpson(power, x=t, initial=0.0)
    assert E[-1] < 0.9 * E[0]
    np.testing.assert_allclose(E[0] - E, dissipated, atol=1e-6 * E[0])


@pytest.mark.parametrize("f0_Hz", [60.0, 221.0, 300.0])
def test_steady_state_sine_response_equals_frf(model256, f0_Hz):
    fs, n = 8000.0, 64000
    t = np.arange(n) / fs
    x = [0.084, 0.15]
    y = model256.time_response(np.sin(2 * np.pi * f0_Hz * t), fs, x, drive="amplifier")
    tail = slice(n // 2, n)
    # the light damping leaves free decay of the low modes in the record: fit it alongside
    lam = model256.modes(4).eigenvalues
    decay = np.exp(np.outer(t[tail] - t[tail][0], lam))
    basis = np.c_[np.sin(2 * np.pi * f0_Hz * t[tail]), np.cos(2 * np.pi * f0_Hz * t[tail]),
                  decay.real, decay.imag]
    peak = np.abs(model256.frf(x, np.linspace(50, 320, 1000), method="modal")).max()
    for i in range(len(x)):
        s, c = np.linalg.lstsq(basis, y[i, tail], rcond=None)[0][:2]
        measured = complex(s, c)  # s sin + c cos = A sin(wt + phi) with A exp(i phi) = s + i c
        H = model256.frf([x[i]], [f0_Hz], method="modal")[0, 0]
        # a first-order hold passes a sampled sine with gain sinc^2(f/fs) and no phase
        expected = abs(H) * np.sinc(f0_Hz / fs) ** 2 * np.exp(1j * np.angle(H))
        # near an anti-resonance the static residual dominates, and its velocity follows du/dt by
        # central differences (error (w h)^2/6 of that small term): bound the error by the local
        # FRF and, in absolute terms, by a few millionths of its peak
        assert abs(measured - expected) <= 2e-5 * abs(H) + 3e-6 * peak
        H_direct = model256.frf([x[i]], [f0_Hz])[0, 0]
        assert abs(H - H_direct) <= 5e-3 * peak


def test_modal_frf_agrees_with_direct_solve(model256):
    f = np.linspace(2, 400, 600)
    x = np.linspace(0.01, 0.2, 5)
    Hd = model256.frf(x, f)
    Hm = model256.frf(x, f, method="modal")
    assert np.abs(Hm - Hd).max() < 5e-3 * np.abs(Hd).max()


def test_frf_input_scaling_and_response_kinds(model256):
    f = np.array([50.0, 150.0])
    pzt = model256.frf([0.1], f, drive="pzt", response="displacement")
    amp = model256.frf([0.1], f, drive="amplifier", amplifier_gain=50.0, response="velocity")
    np.testing.assert_allclose(amp, 50.0 * pzt * 2j * np.pi * f, rtol=1e-12)
    with pytest.raises(ValueError, match="drive must be"):
        model256.frf([0.1], f, drive="bnc")
    with pytest.raises(ValueError, match="on the strip"):
        model256.frf([0.3], f)


def test_state_space_full_and_modal_agree_with_frf():
    m = StripModel(StripDesign(), 64)
    f = np.array([40.0, 72.7, 150.0, 287.0])
    s = 2j * np.pi * f
    H = m.frf([0.084], f, drive="pzt")[0]
    for kind in ("full", "modal"):
        ss = m.state_space([0.084], kind=kind, n_modes=40)
        G = np.array([(ss.C @ np.linalg.solve(si * np.eye(ss.n_states) - ss.A, ss.B))[0, 0] for si in s])
        tol = 1e-8 if kind == "full" else 2e-2
        np.testing.assert_allclose(G, H, rtol=tol)


def test_mode_shapes_vanish_at_the_grips_and_are_normalised(model256):
    shapes = model256.mode_shapes([0.0, 0.05, 0.218], 3)
    np.testing.assert_allclose(shapes[[0, 2]], 0.0, atol=1e-12)
    fine = model256.mode_shapes(np.linspace(0, 0.218, 500), 3)
    np.testing.assert_allclose(np.abs(fine).max(axis=0), 1.0, rtol=1e-3)


def test_design_rejects_a_patch_off_the_strip():
    with pytest.raises(ConfigError, match="patch.leading_edge_m") as err:
        StripDesign(patch=PatchDesign(leading_edge_m=0.2))
    assert "0.2" in str(err.value) and "allowed" in str(err.value)
    with pytest.raises(ConfigError, match="tension_N"):
        StripDesign(tension_N=float("nan"))


def _with_wires(design: StripDesign, k_N_m: float) -> StripDesign:
    return replace(design, patch=replace(design.patch, lead_wire_stiffness_N_m=k_N_m))


def test_lead_wire_spring_raises_each_omega_squared_by_k_phi_squared_to_first_order():
    # Rayleigh: a point spring k at x_w adds k phi_n(x_w)^2 to omega_n^2 (phi_n mass-normalised), to O(k^2)
    design = StripDesign().in_vacuum()
    bare = StripModel(design, 64)
    omega0, phi = bare.undamped_modes(3)
    at_wires = (bare.basis([design.patch.lead_wire_x_m]) @ phi)[0]
    for k in (0.1, 1.0):
        omega, _ = StripModel(_with_wires(design, k), 64).undamped_modes(3)
        np.testing.assert_allclose((omega ** 2 - omega0 ** 2) / (k * at_wires ** 2), 1.0, rtol=3e-3 * k)
    # a very stiff spring pins the patch's centre: mode 1 approaches the model with a node there
    pinned, shapes = StripModel(_with_wires(design, 1e7), 64).undamped_modes(1)
    assert abs((bare.basis([design.patch.lead_wire_x_m]) @ shapes)[0, 0]) < 1e-3 * np.abs(shapes).max()


def test_design_rejects_a_negative_or_nan_lead_wire_stiffness():
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="patch.lead_wire_stiffness_N_m"):
            _with_wires(StripDesign(), bad)
