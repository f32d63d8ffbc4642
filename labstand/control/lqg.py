"""Output feedback from one vibrometer point: Kalman filter (LQG) and sensor placement.

A rig measures the velocity at one laser spot, not the B-spline state. The estimator runs on the
same N-mode design model as the LQR:

    z' = A z + B u + G d,   y = C z + n,   G = [0; I]   (d: modal force noise),

with E[d d'] = W I delta and E[n n] = V delta (continuous-time intensities, see
:class:`KalmanDesign`). The filter gain is L = S C'/V with S the stabilising solution of the dual
CARE A S + S A' - S C' V^-1 C S + G W G' = 0, and the loop closes on the estimate, u = -K z_hat.

Sensor placement (the paper's "insight into optimal placement of sensors" made computable):
candidate points are ranked by the observability Gramian of the modes that matter, expressed in
energy coordinates zeta = [Omega q; q'] (|zeta|^2 = 2 x energy). The score
2 lambda_min(W_zeta) is the output energy int y^2 dt [m^2/s] that the worst-observed unit of initial
energy [J] produces at that point: it is zero when the point sits on a node of any ranked mode.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sl

from labstand.control.lqr import DesignError, LqrDesign, full_order_matrices
from labstand.control.simulate import paper_disturbance
from labstand.errors import ConfigError
from labstand.model.strip import StripModel

log = logging.getLogger(__name__)

#: Velocity noise of the vibrometer, (1 um/s)^2/Hz: the order of an OFV-3001 decoder's resolution.
DEFAULT_MEASUREMENT_NOISE = 1e-12
#: Modal force noise intensity [kg m^2 / s^3]. With V above, W/V = 1e4 already puts the estimator
#: poles near their high-SNR limit (estimate within 1 % of the modal energy in ~20 ms); larger W
#: only amplifies the measurement noise into the estimate.
DEFAULT_PROCESS_NOISE = 1e-8
#: Number of scan points on the rig (DESIGN.md section 2).
N_SCAN_POINTS = 20
#: Modes ranked for sensor placement: the three the paper validated (below 325 Hz).
DEFAULT_RANK_MODES = 3


@dataclass(frozen=True)
class KalmanDesign:
    """Steady-state Kalman filter on the design model for one velocity sensor.

    Attributes
    ----------
    sensor_x_m : sensor position [m]
    process_noise : W, intensity of each modal force [kg m^2 s^-3]
    measurement_noise : V, intensity of the velocity noise [(m/s)^2 / Hz]
    C : (1, 2N) velocity output of the design model at the sensor
    gain : (2N, 1) filter gain L
    S : (2N, 2N) steady-state error covariance
    estimator_eigenvalues : eigenvalues of A - L C [1/s]
    """

    sensor_x_m: float
    process_noise: float
    measurement_noise: float
    C: np.ndarray
    gain: np.ndarray
    S: np.ndarray
    estimator_eigenvalues: np.ndarray


def design_kalman(model: StripModel, design: LqrDesign, sensor_x_m: float, *,
                  process_noise: float = DEFAULT_PROCESS_NOISE,
                  measurement_noise: float = DEFAULT_MEASUREMENT_NOISE) -> KalmanDesign:
    """Kalman filter for the velocity at ``sensor_x_m`` on the design's N-mode model."""
    L_m = model.design.length_m
    if not (np.isfinite(sensor_x_m) and 0.0 < sensor_x_m < L_m):
        raise ConfigError("sensor must be inside the strip (the grips do not move)",
                          key="sensor_x_m", value=sensor_x_m, allowed=f"0 < x < {L_m} m")
    for key, value in (("process_noise", process_noise), ("measurement_noise", measurement_noise)):
        if not (np.isfinite(value) and value > 0):
            raise ConfigError("noise intensity must be positive", key=key, value=value, allowed="> 0")
    n = design.n_modes
    C = model.state_space([sensor_x_m], kind="modal", n_modes=n, response="velocity").C
    G = np.vstack([np.zeros((n, n)), np.eye(n)])
    try:
        S = sl.solve_continuous_are(design.A.T, C.T, process_noise * (G @ G.T),
                                    np.array([[measurement_noise]]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"Kalman CARE failed for the sensor at {sensor_x_m} m: {exc}",
                          key="sensor_x_m", value=sensor_x_m) from exc
    S = 0.5 * (S + S.T)
    gain = S @ C.T / measurement_noise
    eig = np.linalg.eigvals(design.A - gain @ C)
    return KalmanDesign(sensor_x_m=float(sensor_x_m), process_noise=float(process_noise),
                        measurement_noise=float(measurement_noise), C=C, gain=gain, S=S,
                        estimator_eigenvalues=eig)


@dataclass(frozen=True)
class LqgSimulation:
    """Closed-loop LQG response of the full-order model from the paper's disturbance.

    Attributes
    ----------
    t_s : (n_t,) [s]
    true_modal_state : (2N, n_t) [q; q'] of the plant projected by Phi'M
    estimate : (2N, n_t) the filter's estimate (starts at zero: the disturbance is unknown)
    voltage_V : (n_t,) PZT voltage [V]
    measured_velocity_m_s : (n_t,) sensor output including noise [m/s]
    energy_J : (n_t,) total energy of the plant [J]
    error_energy_J : (n_t,) energy of the estimation error in the design modes [J]
    modal_energy_J : (n_t,) energy of the plant in the design modes [J]
    """

    t_s: np.ndarray
    true_modal_state: np.ndarray
    estimate: np.ndarray
    voltage_V: np.ndarray
    measured_velocity_m_s: np.ndarray
    energy_J: np.ndarray
    error_energy_J: np.ndarray
    modal_energy_J: np.ndarray

    def convergence_time_s(self, fraction: float = 0.01) -> float | None:
        """First time after which the error energy stays below ``fraction`` of the modal energy."""
        ratio = self.error_energy_J / np.maximum(self.modal_energy_J, np.finfo(float).tiny)
        above = np.flatnonzero(ratio >= fraction)
        if above.size == 0:
            return float(self.t_s[0])
        if above[-1] == ratio.size - 1:
            return None
        return float(self.t_s[above[-1] + 1])


def _modal_energy(design: LqrDesign, z: np.ndarray) -> np.ndarray:
    n = design.n_modes
    om = design.omega_rad_s[:, None]
    return 0.5 * np.sum((om * z[:n]) ** 2 + z[n:] ** 2, axis=0)


def simulate_lqg(model: StripModel, design: LqrDesign, kalman: KalmanDesign, *,
                 t_end_s: float = 0.5, fs_Hz: float = 10e3,
                 rng: np.random.Generator | None = None) -> LqgSimulation:
    """LQG loop around the full-order model, from w(0) = sin(3 pi x/L)/256 and a zero estimate.

    Plant [w; v] (full order), estimator z_hat (N modes):

        z'     = A_f z - B_f K z_hat
        z_hat' = (A - B K - L C) z_hat + L (C_f z + n)

    sampled exactly by the matrix exponential of the augmented system. Measurement noise n is
    drawn from ``rng`` (none if rng is None) and held over each sample interval, with variance
    V fs so that its intensity is V; the hold is then part of the exact discretisation.
    """
    A_f, B_f = full_order_matrices(model)
    n_f = model.n_dof
    C_f = model.state_space([kalman.sensor_x_m], kind="full", response="velocity").C
    K, L, C = design.gain_modal, kalman.gain, kalman.C
    F = np.block([[A_f, -B_f @ K], [L @ C_f, design.A - design.B @ K - L @ C]])
    E = np.vstack([np.zeros((2 * n_f, 1)), L])
    dt = 1.0 / fs_Hz
    size = F.shape[0]
    aug = np.zeros((size + 1, size + 1))
    aug[:size, :size], aug[:size, size:] = F * dt, E * dt
    Ed = sl.expm(aug)
    Ad, Bd = Ed[:size, :size], Ed[:size, size]
    n_samples = int(np.floor(t_end_s * fs_Hz)) + 1
    noise = np.zeros(n_samples)
    if rng is not None:
        noise = rng.normal(0.0, np.sqrt(kalman.measurement_noise * fs_Hz), n_samples)
    x = np.concatenate([paper_disturbance(model), np.zeros(n_f), np.zeros(2 * design.n_modes)])
    X = np.empty((size, n_samples))
    for k in range(n_samples):
        X[:, k] = x
        x = Ad @ x + Bd * noise[k]
    w, v, est = X[:n_f], X[n_f:2 * n_f], X[2 * n_f:]
    truth = design.modal_state(model, w, v)
    t = np.arange(n_samples) * dt
    return LqgSimulation(t_s=t, true_modal_state=truth, estimate=est,
                         voltage_V=-(K @ est)[0], measured_velocity_m_s=(C_f @ X[:2 * n_f])[0] + noise,
                         energy_J=model.energy_J(w, v),
                         error_energy_J=_modal_energy(design, est - truth),
                         modal_energy_J=_modal_energy(design, truth))


def scan_points_m(length_m: float, n_points: int = N_SCAN_POINTS) -> np.ndarray:
    """The scan plan's default points (labstand.scan.plan.equally_spaced_points): x_i = L (i + 1)/(n + 1) [m]."""
    from labstand.scan.plan import equally_spaced_points

    return np.asarray(equally_spaced_points(n_points, length_m))


@dataclass(frozen=True)
class RankedSensor:
    """One candidate in ranked order: ``score`` and ``trace`` as in :class:`SensorRanking`."""

    rank: int
    point_index: int
    x_m: float
    score: float
    trace: float


@dataclass(frozen=True)
class SensorRanking:
    """Candidate sensor points ranked by observability of the first ``n_modes`` modes.

    Attributes
    ----------
    x_m : (n,) candidate positions, in the order given [m]
    score : (n,) 2 lambda_min of the energy-coordinate observability Gramian [m^2 s^-1 J^-1]
    trace : (n,) 2 trace of the same Gramian (sum over directions, not worst-case) [m^2 s^-1 J^-1]
    order : (n,) indices into x_m, best sensor first
    n_modes : modes ranked
    """

    x_m: np.ndarray
    score: np.ndarray
    trace: np.ndarray
    order: np.ndarray
    n_modes: int

    def __iter__(self):
        """The candidates as :class:`RankedSensor`, best first."""
        for k, i in enumerate(self.order):
            yield RankedSensor(rank=k + 1, point_index=int(i), x_m=float(self.x_m[i]),
                               score=float(self.score[i]), trace=float(self.trace[i]))

    def ranked(self) -> list[dict]:
        """JSON form: ``point`` is 1-based, as every command shows a point."""
        return [{"rank": k + 1, "point": int(i) + 1, "x_m": float(self.x_m[i]),
                 "score_m2_per_s_J": float(self.score[i]), "trace_m2_per_s_J": float(self.trace[i])}
                for k, i in enumerate(self.order)]


def rank_sensors(model: StripModel, x_m: np.ndarray | None = None,
                 n_modes: int = DEFAULT_RANK_MODES) -> SensorRanking:
    """Rank velocity-sensor positions by the observability Gramian of the ``n_modes`` lowest modes.

    Parameters
    ----------
    x_m : (n,) candidates [m]; default the 20 scan points of :func:`scan_points_m`
    n_modes : modes that matter (default 3, the band the paper's model was validated in)
    """
    x = scan_points_m(model.design.length_m) if x_m is None else np.asarray(x_m, dtype=float)
    ss = model.state_space(x, kind="modal", n_modes=int(n_modes), response="velocity")
    omega, _ = model.undamped_modes(int(n_modes))
    t_inv = np.concatenate([1.0 / omega, np.ones_like(omega)])
    score, trace = np.empty(x.size), np.empty(x.size)
    for i in range(x.size):
        c = ss.C[i:i + 1]
        W = sl.solve_continuous_lyapunov(ss.A.T, -c.T @ c)
        W = t_inv[:, None] * (0.5 * (W + W.T)) * t_inv[None, :]
        eig = np.linalg.eigvalsh(W)
        score[i], trace[i] = 2.0 * max(eig[0], 0.0), 2.0 * eig.sum()
    order = np.lexsort((-trace, -score))
    return SensorRanking(x_m=x, score=score, trace=trace, order=order, n_modes=int(n_modes))
