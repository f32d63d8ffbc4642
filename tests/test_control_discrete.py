"""The stand's discrete controller: sampling, Riccati gains and closed-loop poles side by side with
python-control, the continuous limit, the separation principle, and the verdict on today's design."""

from dataclasses import replace

import control
import numpy as np
import pytest
from scipy import signal

from labstand.control.chain import SignalChain, continuous_chain, discretise
from labstand.control.discrete import (FullPlant, LqgSpec, check_loop, design_discrete_lqg, design_for_stand)
from labstand.control.lqr import LqrWeights, design_lqr
from labstand.errors import ConfigError
from labstand.model import StripDesign, StripModel
from labstand.signals.analog import LowPassSpec, analog_prototype, analog_state_space

#: The PZT-5H bimorph's moment per volt over Table 1's (labstand/control/README.md).
PZT5H_SCALE = 1383.0
SENSOR_X_M = 0.1142
CHAIN = SignalChain(fs_Hz=2000.0)
SPEC = LqgSpec(weights=LqrWeights(r=1e-5), n_modes=3, sensor_x_m=SENSOR_X_M)


@pytest.fixture(scope="module")
def model():
    d = StripDesign(tension_N=10.5)
    return StripModel(replace(d, patch=replace(d.patch, actuator_scale=PZT5H_SCALE)), 32)


@pytest.fixture(scope="module")
def full(model):
    return FullPlant.of(model, SENSOR_X_M)


@pytest.fixture(scope="module")
def lqg(model):
    return design_discrete_lqg(model, CHAIN, SPEC)


@pytest.mark.parametrize("kind", ["butterworth", "bessel"])
def test_filter_realisation_is_the_analog_low_pass(kind):
    spec = LowPassSpec(cutoff_Hz=350.0, order=4, kind=kind)
    A, B, C, D = analog_state_space(spec)
    w = 2 * np.pi * np.array([10.0, 200.0, 350.0, 900.0])
    H = np.array([(C @ np.linalg.solve(1j * wi * np.eye(A.shape[0]) - A, B))[0, 0] + D[0, 0] for wi in w])
    _, H_ref = signal.freqs_zpk(*analog_prototype(spec), worN=w)
    np.testing.assert_allclose(H, H_ref, rtol=1e-12)
    assert np.abs(A).max() < 20 * 2 * np.pi * 350.0   # scaled realisation, not the companion form's wc^4


@pytest.mark.parametrize("kind", ["modal", "full"])
def test_sampling_equals_python_control_c2d(model, kind):
    ss = model.state_space([SENSOR_X_M], kind=kind, n_modes=3, response="velocity")
    A, B, C, nf = continuous_chain(ss.A, ss.B, ss.C, CHAIN)
    plant = discretise(ss.A, ss.B, ss.C, CHAIN)
    ref = control.c2d(control.ss(A, B, C, 0), CHAIN.dt_s, method="zoh")
    n = A.shape[0]
    assert nf == 4 and plant.n_delay == 1 and plant.n_states == n + 1
    scale = np.abs(ref.B).max()
    np.testing.assert_allclose(plant.A[:n, :n], ref.A, atol=1e-10)
    np.testing.assert_allclose(plant.A[:n, n:], ref.B, atol=1e-10 * scale)   # the delayed command drives the strip
    np.testing.assert_allclose(plant.B[:n], 0.0)
    assert plant.B[n, 0] == 1.0 and not plant.A[n].any()                     # d[k+1] = u[k]
    np.testing.assert_allclose(plant.C[:, :n], ref.C)


def test_riccati_gains_equal_python_control(lqg):
    p = lqg.plant
    K, S_reg, _ = control.dlqr(p.A, p.B, lqg.Q, lqg.R)
    np.testing.assert_allclose(lqg.K, K, rtol=1e-7, atol=1e-9 * np.abs(K).max())
    np.testing.assert_allclose(lqg.P, S_reg, rtol=1e-6, atol=1e-9 * np.abs(S_reg).max())
    L_pred, S_est, E = control.dlqe(p.A, np.eye(p.n_states), p.C, lqg.W, lqg.V)
    # python-control's gain is the predictor's, A times the filtered-form gain used here
    np.testing.assert_allclose(p.A @ lqg.L, L_pred, rtol=1e-6, atol=1e-9 * np.abs(L_pred).max())
    np.testing.assert_allclose(np.sort_complex(E), np.sort_complex(lqg.estimator_eigenvalues), atol=1e-9)


def test_closed_loop_poles_equal_python_control_feedback(full, lqg):
    check = check_loop(full, lqg)
    plant = discretise(full.A, full.B, full.C, CHAIN)
    P = control.ss(plant.A, plant.B, plant.C, 0, CHAIN.dt_s)
    Cs = control.ss(*lqg.state_space(), CHAIN.dt_s)   # u = C_c x_c + D_c y already carries the minus sign
    poles = control.feedback(P, Cs, sign=+1).poles()
    assert poles.size == check.eigenvalues.size == check.n_states
    # every pole found by one is found by the other
    gap = np.abs(poles[:, None] - check.eigenvalues[None, :]).min(axis=1)
    assert gap.max() < 1e-7
    assert check.stable and check.spectral_radius < 1.0


def test_separation_principle_on_the_design_model(model, lqg):
    """Closed around its own design model the loop's poles are the regulator's and the estimator's."""
    ss = model.state_space([SENSOR_X_M], kind="modal", n_modes=SPEC.n_modes, response="velocity")

    class Own:  # the design model as the 'full' plant: no unmodelled dynamics
        A, B, C = ss.A, ss.B, ss.C
        eigenvalues = np.linalg.eigvals(ss.A)
        mode_eigenvalues = model.modes(SPEC.n_modes).eigenvalues

        @staticmethod
        def open_loop_poles(chain):
            return FullPlant.open_loop_poles(Own, chain)

    own = Own()
    own.model = model
    check = check_loop(own, lqg)
    expected = np.concatenate([lqg.regulator_eigenvalues, lqg.estimator_eigenvalues])
    gap = np.abs(check.eigenvalues[:, None] - expected[None, :]).min(axis=1)
    assert gap.max() < 1e-6


def test_discrete_lqr_tends_to_the_continuous_one(model):
    """Without filter and delay, Q h and r h sampled: g K_d -> K_c as h -> 0 (error O(h))."""
    spec = LqgSpec(weights=LqrWeights(r=1e-5), n_modes=3, sensor_x_m=SENSOR_X_M)
    K_c = design_lqr(model, spec.weights, 3).gain_modal
    errors = []
    for fs in (2e4, 2e5, 2e6):
        chain = SignalChain(fs_Hz=fs).ideal
        K_d = chain.amplifier_gain * design_discrete_lqg(model, chain, spec).K
        errors.append(np.linalg.norm(K_d - K_c) / np.linalg.norm(K_c))
    assert errors[2] < 0.2 * errors[1] < 0.2 * 0.2 * errors[0]
    assert errors[2] < 5e-3


def test_stand_design_says_what_the_chain_does(model):
    design = design_for_stand(model, CHAIN, SPEC)
    chosen = design.chosen.check
    assert chosen.stable and design.chosen.robust
    assert (design.chosen is design.candidates[0]) == design.candidates[0].robust
    # the design modes gain damping, on the full model with the chain
    for k in design.controlled_modes:
        m = chosen.mode(k)
        assert m.modelled and m.closed_damping_ratio > m.open_damping_ratio
    # today's prediction is the continuous LQR's (labstand lqr), reported beside what the chain does
    assert design.today.stable and design.today_damping_ratio(1) > design.today.modes[0].open_damping_ratio
    assert design.ideal_actual.chain == CHAIN and design.ideal_predicted.chain == CHAIN.ideal
    for check in (design.ideal_predicted, design.ideal_actual):
        said = f"{'stable' if check.stable else 'UNSTABLE'}"
        assert said in design.verdict
    # the chain moves today's output-feedback design's mode 2 by more than a percent of damping
    shift = design.ideal_predicted.mode(2).closed_damping_ratio - design.ideal_actual.mode(2).closed_damping_ratio
    assert abs(shift) > 0.01


def test_unstable_request_finds_the_best_stable_alternative(model):
    greedy = replace(SPEC, weights=LqrWeights(r=1e-8))
    design = design_for_stand(model, CHAIN, greedy)
    assert not design.candidates[0].check.stable
    assert design.chosen.check.stable and design.chosen is not design.candidates[0]
    assert "best stable alternative" in design.verdict and design.chosen.label in design.verdict
    assert not design.chosen.needs_hardware_change
    # robust candidates first, then the best mean damping gain over the requested modes
    software = [c for c in design.candidates if not c.needs_hardware_change]
    key = [(c.robust, c.score(tuple(k for k in design.controlled_modes if k <= c.controller.spec.n_modes)))
           for c in software]
    assert key[software.index(design.chosen)] == max(key)


def test_chain_and_spec_refuse_bad_values():
    for kw in ({"fs_Hz": 0.0}, {"fs_Hz": float("nan")}, {"fs_Hz": 600.0}, {"fs_Hz": 2e3, "delay_samples": 2},
               {"fs_Hz": 2e3, "amplifier_gain": -50.0}):
        with pytest.raises(ConfigError):
            SignalChain(**kw)
    for kw in ({"n_modes": 0}, {"process_noise": 0.0}, {"measurement_noise": float("nan")}):
        with pytest.raises(ConfigError):
            LqgSpec(**kw)
