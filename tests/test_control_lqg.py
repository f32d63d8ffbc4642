"""Kalman filter from one vibrometer point, closed-loop LQG, and the sensor ranking."""

from dataclasses import replace

import numpy as np
import pytest

from labstand.control.lqg import design_kalman, rank_sensors, scan_points_m, simulate_lqg
from labstand.control.lqr import LqrWeights, design_lqr
from labstand.errors import ConfigError
from labstand.model import StripDesign, StripModel


@pytest.fixture(scope="module")
def setup():
    d = StripDesign()
    m = StripModel(replace(d, patch=replace(d.patch, actuator_scale=1e4)), 48)
    design = design_lqr(m, LqrWeights(), 8)
    return m, design, design_kalman(m, design, 0.084)


def test_estimator_is_stable(setup):
    _, design, kf = setup
    assert kf.gain.shape == (2 * design.n_modes, 1)
    assert kf.estimator_eigenvalues.real.max() < 0
    assert np.linalg.eigvalsh(kf.S).min() > -1e-12 * np.abs(kf.S).max()


def test_lqg_estimate_converges_to_the_true_state(setup):
    m, design, kf = setup
    sim = simulate_lqg(m, design, kf, t_end_s=0.2, fs_Hz=4e3)
    ratio = sim.error_energy_J / sim.modal_energy_J
    assert ratio[0] == pytest.approx(1.0)  # the filter starts knowing nothing
    assert ratio[-1] < 1e-4
    assert sim.convergence_time_s() is not None and sim.convergence_time_s() < 0.1
    # the estimate tracks the true modal coordinates themselves, not only their energy
    late = sim.t_s > 0.1
    err = np.abs(sim.estimate[:, late] - sim.true_modal_state[:, late]).max()
    assert err < 1e-2 * np.abs(sim.true_modal_state[:, late]).max()
    # and the loop closed on the estimate removes energy
    assert sim.energy_J[-1] < 0.5 * sim.energy_J[0]


def test_lqg_with_measurement_noise_still_converges(setup):
    m, design, kf = setup
    sim = simulate_lqg(m, design, kf, t_end_s=0.2, fs_Hz=4e3, rng=np.random.default_rng(7))
    assert (sim.error_energy_J / sim.modal_energy_J)[-1] < 1e-2
    clean = simulate_lqg(m, design, kf, t_end_s=0.2, fs_Hz=4e3)
    assert not np.allclose(sim.measured_velocity_m_s, clean.measured_velocity_m_s)


def test_sensor_must_be_inside_and_noise_positive(setup):
    m, design, _ = setup
    with pytest.raises(ConfigError, match="sensor_x_m"):
        design_kalman(m, design, 0.0)
    with pytest.raises(ConfigError, match="measurement_noise"):
        design_kalman(m, design, 0.1, measurement_noise=0.0)


def test_scan_points_are_the_scan_plans():
    from labstand.scan import ScanPlan

    x = scan_points_m(0.218)
    assert x.size == 20 and x[0] == pytest.approx(0.218 / 21) and np.allclose(np.diff(x), 0.218 / 21)
    np.testing.assert_allclose(x, ScanPlan().x_m)


def test_ranking_puts_points_near_nodes_last(setup):
    m, _, _ = setup
    ranking = rank_sensors(m, n_modes=3)
    x = ranking.x_m
    assert sorted(ranking.order.tolist()) == list(range(20))
    assert np.all(ranking.score >= 0) and np.all(np.diff(ranking.score[ranking.order]) <= 0)
    # nearness to a node of any ranked mode: the smallest normalised |shape| over modes 1-3
    node = np.abs(m.mode_shapes(x, 3)).min(axis=1)
    nearest_nodes = set(np.argsort(node)[:4].tolist())
    assert set(ranking.order[-2:].tolist()) <= nearest_nodes
    assert node[ranking.order[0]] > np.median(node)
    ranked = ranking.ranked()
    assert ranked[0]["rank"] == 1 and ranked[0]["x_m"] == pytest.approx(x[ranking.order[0]])
    best_first = list(ranking)
    assert [r.point_index for r in best_first] == ranking.order.tolist()
    assert best_first[0].score == pytest.approx(ranking.score.max())


def test_ranking_of_a_point_on_a_mode_node_is_zero():
    """Bare strip (a string): x = L/2 is a node of mode 2, so it cannot observe mode 2."""
    m = StripModel(StripDesign().without_patch(), 32)
    L = m.design.length_m
    ranking = rank_sensors(m, np.array([L / 2, L / 3, 0.37 * L]), n_modes=2)
    assert ranking.score[0] < 1e-6 * ranking.score.max()
    assert ranking.order[-1] == 0
