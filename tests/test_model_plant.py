"""The strip as a state that advances (labstand.model.plant): exactness against scipy's own
discretisation, block and sample stepping, free decay, and carrying the state into another model."""

from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from labstand.model import StripDesign, StripModel
from labstand.model.plant import ModalPlant

FS_HZ = 8192.0


@pytest.fixture(scope="module")
def model():
    return StripModel(StripDesign(), 64)


@pytest.fixture(scope="module")
def drive():
    rng = np.random.default_rng(5)
    # a smooth random drive (the strip's band), ending at 0 V like every burst
    u = signal.lfilter(*signal.butter(4, 400.0, fs=FS_HZ), rng.standard_normal(6000)) * 20.0
    u[-200:] = 0.0
    return u


def test_displacement_equals_scipy_foh_discretisation_of_the_modal_state_space(model, drive):
    # the peer: scipy.signal.cont2discrete(method='foh') of the real modal state space, stepped by dlsim
    n_modes = 20
    x = [0.06, 0.15]
    ss = model.state_space(x, response="displacement", n_modes=n_modes)
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((ss.A, ss.B, ss.C, ss.D), 1.0 / FS_HZ, method="foh")
    _, y_ref, _ = signal.dlsim((Ad, Bd, Cd, Dd, 1.0 / FS_HZ), drive)
    system = model.complex_modal_system(n_modes)
    plant = ModalPlant(system, FS_HZ)
    # the plant adds the static residual of the truncated modes; the state space has none
    y = plant.advance(drive).at(model.basis(x), "displacement") - np.outer(model.basis(x) @ system.residual, drive)
    np.testing.assert_allclose(y, y_ref.T, rtol=0, atol=1e-9 * np.abs(y_ref).max())


@pytest.mark.parametrize("response", ["displacement", "velocity"])
def test_any_split_into_blocks_or_samples_gives_the_same_state_and_samples(model, drive, response):
    system = model.complex_modal_system()
    basis = model.basis([0.1])
    whole = ModalPlant(system, FS_HZ)
    y_whole = whole.advance(drive).at(basis, response)[0]
    parts = ModalPlant(system, FS_HZ)
    cuts = [0, 1, 2, 70, 1000, 1001, 4000, drive.size]
    y_parts = np.concatenate([parts.advance(drive[a:b]).at(basis, response)[0]
                              for a, b in zip(cuts[:-1], cuts[1:])])
    np.testing.assert_allclose(y_parts, y_whole, atol=1e-10 * np.abs(y_whole).max())
    np.testing.assert_allclose(parts.q, whole.q, atol=1e-10 * np.abs(whole.q).max())
    stepped = ModalPlant(system, FS_HZ)
    for u in drive:
        stepped.step(u)
    np.testing.assert_allclose(stepped.q, whole.q, atol=1e-10 * np.abs(whole.q).max())


def test_velocity_matches_the_time_response_from_rest(model, drive):
    x = [0.03, 0.1]
    block = ModalPlant(model.complex_modal_system(), FS_HZ).advance(drive)
    v_ref = model.time_response(drive, FS_HZ, x, drive="pzt")
    # the same modes; time_response takes the residual's du/dt centrally (np.gradient), the plant the
    # left limit (the slope of the step ending at the sample), which a downstream filter integrates
    modes = block.at(model.basis(x), residual=False)
    central = modes + np.outer(block.residual_at(model.basis(x)), np.gradient(drive, 1.0 / FS_HZ))
    np.testing.assert_allclose(central, v_ref, atol=1e-9 * np.abs(v_ref).max())
    left = block.at(model.basis(x))
    np.testing.assert_allclose(left - modes, np.outer(block.residual_at(model.basis(x)),
                                                      np.diff(drive, prepend=0.0) * FS_HZ), atol=1e-20)


def test_a_pause_is_the_exact_free_decay_and_matches_the_models_free_response(model, drive):
    system = model.complex_modal_system()
    a = ModalPlant(system, FS_HZ)
    a.advance(drive)
    b = ModalPlant(system, FS_HZ)
    b.advance(drive)
    w0, v0 = a.field()
    a.advance(np.zeros(4096))              # stepping through 0.5 s at 0 V ...
    b.advance_free(4096 / FS_HZ)           # ... or jumping over it
    np.testing.assert_allclose(b.q, a.q, atol=1e-11 * np.abs(a.q).max())
    # an independent path: StripModel.free_response (eigen-decomposition of the modal state matrix)
    w_ref, v_ref = model.free_response(w0, v0, np.array([4096 / FS_HZ]))
    w, v = b.field()
    np.testing.assert_allclose(w, w_ref[:, 0], atol=1e-8 * np.abs(w0).max())
    np.testing.assert_allclose(v, v_ref[:, 0], atol=1e-8 * np.abs(v0).max())


def test_the_state_survives_a_change_of_model(model, drive):
    plant = ModalPlant(model.complex_modal_system(), FS_HZ)
    plant.advance(drive)
    same = plant.transfer_to(model.complex_modal_system())
    np.testing.assert_allclose(same.q, plant.q, atol=1e-11 * np.abs(plant.q).max())
    # 10 mN more tension: the same displacement and velocity fields, in the new model's modes
    other = StripModel(replace(model.design, tension_N=model.design.tension_N + 0.01), 64)
    moved = plant.transfer_to(other.complex_modal_system())
    w, v = plant.field()
    w2, v2 = moved.field()
    assert np.linalg.norm(w2 - w) < 1e-3 * np.linalg.norm(w)
    assert np.linalg.norm(v2 - v) < 1e-3 * np.linalg.norm(v)
    assert moved.fs_Hz == plant.fs_Hz


def test_plant_rejects_bad_input(model):
    with pytest.raises(ValueError, match="fs_Hz"):
        ModalPlant(model.complex_modal_system(), 0.0)
    plant = ModalPlant(model.complex_modal_system(), FS_HZ)
    with pytest.raises(ValueError, match="one-dimensional"):
        plant.advance(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="duration"):
        plant.advance_free(-1.0)
