"""The LQG controller at the DAQ rate, designed and checked on the plant that includes the stand's chain.

Design model: the ``n_modes`` modal model of the strip (as :func:`labstand.control.design_lqr`) in
series with the amplifier and the anti-alias filter, sampled exactly with the DAC's hold, plus one state
for the computation delay (:mod:`labstand.control.chain`). On it:

- **Regulator**: discrete LQR with the energy weights sampled, Q h = blockdiag(q1 Omega^2, q2 I) h on
  the strip states (nothing on the filter and delay states) and r h on the PZT volts (r g^2 h on the
  command, g the amplifier gain). As h -> 0 without filter and delay this is the continuous LQR of
  :mod:`labstand.control.lqr` (tested).
- **Estimator**: steady-state discrete Kalman filter in its filtered ("current") form, modal force noise
  of intensity W sampled by Van Loan's integral, velocity noise of intensity V sampled as V/h. The
  filter and delay states carry no noise: the estimator knows the filter and the command it wrote.

The controller, per sample k (y in m/s, u at the amplifier input in V)::

    x_f = x_p + L (y[k] - C x_p)        estimate of the state now
    u[k] = -K x_f                         written for the next clock edge
    x_p = A x_f + B u_applied[k]          prediction for the next sample

(u_applied = u when the loop is closed; the excitation when it is not, so the estimate stays right).
As a state-space system it is A_c = (A - BK)(I - LC), B_c = (A - BK)L, C_c = -K(I - LC), D_c = -KL.

Check: the controller is closed around the **full-order** B-spline model with the same chain (or any
other chain: :meth:`SignalChain.ideal` is the loop today's design assumes) and the modes are tracked
from the open-loop discrete poles e^(lambda h) to the closed-loop eigenvalues by minimum total
distance. :func:`design_for_stand` compares today's design (no filter, no delay) with the chain-aware
one, says when the chain makes a design unstable and picks the best stable alternative.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg as sl
from scipy.optimize import linear_sum_assignment

from labstand.control.chain import (DiscretePlant, SignalChain, continuous_chain, discretise,
                                    process_noise_covariance)
from labstand.control.lqg import DEFAULT_MEASUREMENT_NOISE, DEFAULT_PROCESS_NOISE
from labstand.control.lqr import (DesignError, FullOrderCheck, LqrWeights, ModeChange, check_full_order, design_lqr,
                                  energy_weight_modal, full_order_matrices)
from labstand.errors import ConfigError
from labstand.signals.analog import analog_state_space
from labstand.model.strip import StripModel

log = logging.getLogger(__name__)

#: Design modes of the stand's controller unless asked otherwise: the three the paper validated, all
#: below the 350 Hz anti-alias cutoff (a mode above it is seen through the filter's roll-off only).
DEFAULT_STAND_MODES = 3
#: Spillover modes tracked beyond the design modes (when below the Nyquist frequency).
N_SPILL = 3
#: A closed loop whose spectral radius is within this of 1 is called unstable: |z| = 1 - 1e-6 at 2 kHz
#: is a decay time of 0.5 s per 1e-3 s^-1 ... in practice no margin at all.
STABILITY_MARGIN = 1e-6
#: A design is *robust* when no tracked mode ends below min(1/2 its open-loop damping, this): a stable loop
#: that leaves a spillover mode at 0.02 % damping is one model error away from unstable.
SPILL_FLOOR = 1e-3


@dataclass(frozen=True)
class LqgSpec:
    """What to design: the paper's weights, the design truncation, the sensor and the noise intensities.

    Attributes
    ----------
    weights : LqrWeights (q1 on strain energy, q2 on kinetic energy, r on PZT volts^2)
    n_modes : design modes N
    sensor_x_m : vibrometer point the estimator uses [m]
    process_noise : W, modal force intensity [kg m^2 s^-3]
    measurement_noise : V, velocity noise intensity [(m/s)^2 / Hz]
    """

    weights: LqrWeights = field(default_factory=LqrWeights)
    n_modes: int = DEFAULT_STAND_MODES
    sensor_x_m: float = 0.084
    process_noise: float = DEFAULT_PROCESS_NOISE
    measurement_noise: float = DEFAULT_MEASUREMENT_NOISE

    def __post_init__(self) -> None:
        if isinstance(self.n_modes, bool) or not isinstance(self.n_modes, (int, np.integer)) or self.n_modes < 1:
            raise ConfigError("design modes must be a positive integer", key="design_modes", value=self.n_modes,
                              allowed="an integer >= 1")
        for key, value in (("process_noise", self.process_noise), ("measurement_noise", self.measurement_noise)):
            if not (np.isfinite(value) and value > 0):
                raise ConfigError("noise intensity must be positive", key=key, value=value, allowed="> 0")
        if not np.isfinite(self.sensor_x_m):
            raise ConfigError("sensor position must be finite", key="sensor_x_m", value=self.sensor_x_m)

    def describe(self) -> str:
        w = self.weights
        return (f"{self.n_modes} modes, q1={w.q1:g} q2={w.q2:g} r={w.r:g}, sensor x={1e3 * self.sensor_x_m:.1f} mm, "
                f"W={self.process_noise:g} V={self.measurement_noise:g}")


@dataclass(frozen=True)
class DiscreteLqg:
    """A discrete LQG controller for one chain (see the module docstring for the law).

    Attributes
    ----------
    spec : LqgSpec
    chain : SignalChain it was designed for
    plant : DiscretePlant, the design model with that chain
    K : (1, n) regulator gain [V of command per state unit]
    L : (n, 1) filtered-form Kalman gain
    P, S : (n, n) regulator and a-priori error covariance solutions of the two DAREs
    Q, R : the sampled weights of the regulator's DARE (state, command)
    W, V : the sampled process and measurement noise covariances of the estimator's DARE
    regulator_eigenvalues, estimator_eigenvalues : eigenvalues of A - BK and (I - LC)A (z-plane)
    omega_rad_s : (N,) undamped frequencies of the design modes
    """

    spec: LqgSpec
    chain: SignalChain
    plant: DiscretePlant
    K: np.ndarray
    L: np.ndarray
    P: np.ndarray
    S: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    W: np.ndarray
    V: np.ndarray
    regulator_eigenvalues: np.ndarray
    estimator_eigenvalues: np.ndarray
    omega_rad_s: np.ndarray

    @property
    def n_states(self) -> int:
        return self.plant.n_states

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A_c, B_c, C_c, D_c): x_c[k+1] = A_c x_c + B_c y, u = C_c x_c + D_c y, with y in m/s, u in V."""
        A, B, C = self.plant.A, self.plant.B, self.plant.C
        M = np.eye(A.shape[0]) - self.L @ C
        ABK = A - B @ self.K
        return ABK @ M, ABK @ self.L, -self.K @ M, -self.K @ self.L

    def as_arrays(self) -> dict[str, np.ndarray]:
        """Everything needed to run or re-check the controller, for the archive."""
        return {"A": self.plant.A, "B": self.plant.B, "C": self.plant.C, "K": self.K, "L": self.L,
                "regulator_eigenvalues": self.regulator_eigenvalues,
                "estimator_eigenvalues": self.estimator_eigenvalues, "omega_rad_s": self.omega_rad_s}


def _modal_plant(model: StripModel, spec: LqgSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    n = int(spec.n_modes)
    if not 1 <= n <= model.n_dof - 2:
        raise ConfigError("design truncation order out of range", key="design_modes", value=n,
                          allowed=f"1 .. {model.n_dof - 2} for {model.n_elements} elements")
    L_m = model.design.length_m
    if not 0.0 < spec.sensor_x_m < L_m:
        raise ConfigError("sensor must be inside the strip (the grips do not move)", key="sensor_x_m",
                          value=spec.sensor_x_m, allowed=f"0 < x < {L_m} m")
    ss = model.state_space([spec.sensor_x_m], kind="modal", n_modes=n, response="velocity")
    if not np.any(ss.B):
        raise DesignError("the model has no actuator to control with (no patch or actuator_scale 0)",
                          key="actuator_scale", allowed="a patch with actuator_scale > 0")
    omega, _ = model.undamped_modes(n)
    return ss.A, ss.B, ss.C, omega


def design_discrete_lqg(model: StripModel, chain: SignalChain, spec: LqgSpec | None = None) -> DiscreteLqg:
    """Discrete LQR + Kalman filter on the ``spec.n_modes`` model of ``model`` with ``chain``.

    Raises
    ------
    DesignError
        No actuator, or a Riccati equation without a stabilising solution.
    """
    spec = spec if spec is not None else LqgSpec()
    A, B, C, omega = _modal_plant(model, spec)
    n = omega.size
    plant = discretise(A, B, C, chain)
    h = chain.dt_s
    N = plant.n_states
    Q = np.zeros((N, N))
    Q[:2 * n, :2 * n] = energy_weight_modal(omega, spec.weights.q1, spec.weights.q2) * h
    Q = 0.5 * (Q + Q.T)
    R = np.array([[spec.weights.r * chain.amplifier_gain ** 2 * h]])
    # the process noise enters the modal forces; the filter sees it only through the velocity
    G = np.zeros((2 * n + plant.n_filter, n))
    G[n:2 * n] = np.eye(n)
    A_j, _, _, _ = continuous_chain(A, B, C, chain)
    W = np.zeros((N, N))
    W[:A_j.shape[0], :A_j.shape[0]] = process_noise_covariance(A_j, G, spec.process_noise, h)
    V = np.array([[spec.measurement_noise / h]])
    Ad, Bd, Cd = plant.A, plant.B, plant.C
    try:
        P = sl.solve_discrete_are(Ad, Bd, Q, R)
        S = sl.solve_discrete_are(Ad.T, Cd.T, W, V)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"discrete Riccati equation failed ({spec.describe()}; {chain.describe()}): {exc}",
                          key="design_modes", value=spec.n_modes) from exc
    P, S = 0.5 * (P + P.T), 0.5 * (S + S.T)
    K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    L = S @ Cd.T @ np.linalg.inv(Cd @ S @ Cd.T + V)
    reg = np.linalg.eigvals(Ad - Bd @ K)
    est = np.linalg.eigvals((np.eye(N) - L @ Cd) @ Ad)
    log.info("discrete LQG (%s; %s): |z| regulator %.6f, estimator %.6f", spec.describe(), chain.describe(),
             np.abs(reg).max(), np.abs(est).max())
    return DiscreteLqg(spec=spec, chain=chain, plant=plant, K=K, L=L, P=P, S=S, Q=Q, R=R, W=W, V=V,
                       regulator_eigenvalues=reg,
                       estimator_eigenvalues=est, omega_rad_s=omega)


@dataclass(frozen=True)
class LoopCheck:
    """A controller closed around the full-order model through one chain.

    Attributes
    ----------
    chain : the chain of the loop (not necessarily the one the controller was designed for)
    stable : spectral radius < 1 - STABILITY_MARGIN
    spectral_radius : max |z| of the closed loop
    slowest_decay_1_s : ln(spectral radius) fs, the continuous-time equivalent of the slowest pole [1/s]
        (> 0: unstable, growing at that rate)
    modes : the tracked modes (design modes then spillover ones below the Nyquist frequency)
    eigenvalues : all closed-loop eigenvalues (z-plane)
    n_states : plant + controller states
    """

    chain: SignalChain
    stable: bool
    spectral_radius: float
    slowest_decay_1_s: float
    modes: tuple[ModeChange, ...]
    eigenvalues: np.ndarray
    n_states: int

    def mode(self, number: int) -> ModeChange:
        for m in self.modes:
            if m.mode == number:
                return m
        raise KeyError(number)

    def as_dict(self) -> dict:
        return {"stable": self.stable, "spectral_radius": self.spectral_radius,
                "slowest_decay_1_s": self.slowest_decay_1_s, "n_states": self.n_states,
                "chain": self.chain.describe(), "modes": [m.as_dict() for m in self.modes]}


@dataclass(frozen=True)
class FullPlant:
    """The full-order model's state space for one sensor (built once, checked against many loops).

    ``eigenvalues`` are those of A [1/s]; ``mode_eigenvalues`` the exact complex modes 1, 2, ... of
    the strip (:meth:`StripModel.modes`), the ones that are tracked.
    """

    model: StripModel
    sensor_x_m: float
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    eigenvalues: np.ndarray
    mode_eigenvalues: np.ndarray

    @classmethod
    def of(cls, model: StripModel, sensor_x_m: float, n_modes: int = 16) -> "FullPlant":
        A, B = full_order_matrices(model)
        C = model.state_space([sensor_x_m], kind="full", response="velocity").C
        n = min(int(n_modes), model.n_dof - 2)
        return cls(model=model, sensor_x_m=float(sensor_x_m), A=A, B=B, C=C, eigenvalues=np.linalg.eigvals(A),
                   mode_eigenvalues=model.modes(n).eigenvalues)

    def open_loop_poles(self, chain: SignalChain) -> np.ndarray:
        """Eigenvalues of the sampled plant with ``chain`` (z-plane): e^(lambda h) of strip and filter, and
        the delay's 0. The joined system is block-triangular, so no eigenvalue problem is solved again."""
        parts = [np.exp(self.eigenvalues * chain.dt_s)]
        if chain.low_pass is not None:
            parts.append(np.exp(np.linalg.eigvals(analog_state_space(chain.low_pass)[0]) * chain.dt_s))
        parts.append(np.zeros(chain.delay_samples))
        return np.concatenate(parts)


def _closed_loop_matrix(plant: DiscretePlant, controller: DiscreteLqg) -> np.ndarray:
    Ac, Bc, Cc, Dc = controller.state_space()
    Ap, Bp, Cp = plant.A, plant.B, plant.C
    return np.block([[Ap + Bp @ Dc @ Cp, Bp @ Cc], [Bc @ Cp, Ac]])


def discrete_mode_changes(mode_eigenvalues: np.ndarray, open_z: np.ndarray, closed_z: np.ndarray, dt_s: float,
                          n_design: int) -> tuple[ModeChange, ...]:
    """Follow the poles of modes 1 .. n_track from the open loop to the closed loop (z-plane).

    ``open_z`` are the eigenvalues of the loop with the feedback cut (plant and controller side by
    side), ``closed_z`` those of the closed loop, the same number. All of them are paired by minimum
    total distance, so a mode above the Nyquist frequency (whose pole aliases next to a tracked one)
    keeps its own partner; a tracked mode's pole e^(lambda h) is found among the open-loop ones.
    """
    lam = np.asarray(mode_eigenvalues)
    rows, cols = linear_sum_assignment(np.abs(open_z[:, None] - closed_z[None, :]))
    partner = dict(zip(rows, cols))
    out = []
    for i, lo in enumerate(lam):
        k = int(np.argmin(np.abs(open_z - np.exp(lo * dt_s))))
        s = np.log(complex(closed_z[partner[k]])) / dt_s
        out.append(ModeChange(mode=i + 1, modelled=bool(i < n_design),
                              open_frequency_Hz=float(abs(lo) / (2 * np.pi)),
                              open_damping_ratio=float(-lo.real / abs(lo)),
                              closed_frequency_Hz=float(abs(s) / (2 * np.pi)),
                              closed_damping_ratio=float(-s.real / abs(s))))
    return tuple(out)


def _tracked(full: FullPlant, n_design: int, fs_Hz: float) -> np.ndarray:
    """The design modes and up to N_SPILL more, those below the Nyquist frequency."""
    lam = full.mode_eigenvalues[:n_design + N_SPILL]
    below = np.abs(lam) / (2 * np.pi) < 0.5 * fs_Hz
    return lam[:max(1, int(np.count_nonzero(below)))] if below[0] else lam[:1]


def check_loop(full: FullPlant, controller: DiscreteLqg, chain: SignalChain | None = None) -> LoopCheck:
    """Close ``controller`` around the full-order model through ``chain`` (default: its design chain)."""
    chain = controller.chain if chain is None else chain
    if abs(chain.fs_Hz - controller.chain.fs_Hz) > 1e-9 * chain.fs_Hz:
        raise ConfigError("the loop must run at the rate the controller was designed for", key="fs_Hz",
                          value=chain.fs_Hz, allowed=f"{controller.chain.fs_Hz:g} Hz")
    plant = discretise(full.A, full.B, full.C, chain)
    F = _closed_loop_matrix(plant, controller)
    z = np.linalg.eigvals(F)
    radius = float(np.abs(z).max())
    n_design = controller.spec.n_modes
    open_z = np.concatenate([full.open_loop_poles(chain), np.linalg.eigvals(controller.state_space()[0])])
    modes = discrete_mode_changes(_tracked(full, n_design, chain.fs_Hz), open_z, z, chain.dt_s, n_design)
    return LoopCheck(chain=chain, stable=bool(radius < 1.0 - STABILITY_MARGIN), spectral_radius=radius,
                     slowest_decay_1_s=float(np.log(radius) * chain.fs_Hz), modes=modes, eigenvalues=z,
                     n_states=int(F.shape[0]))


@dataclass(frozen=True)
class Candidate:
    """One design tried for the stand: what was changed, the controller and its loop on the full model."""

    label: str
    controller: DiscreteLqg
    check: LoopCheck
    needs_hardware_change: bool = False

    @property
    def weakest(self) -> ModeChange:
        """The tracked mode closest to losing its damping (relative to the floor it must keep)."""
        return min(self.check.modes,
                   key=lambda m: m.closed_damping_ratio / min(0.5 * m.open_damping_ratio, SPILL_FLOOR))

    @property
    def robust(self) -> bool:
        """Stable, and every tracked mode keeps at least min(1/2 its open-loop damping, SPILL_FLOOR)."""
        m = self.weakest
        return self.check.stable and m.closed_damping_ratio >= min(0.5 * m.open_damping_ratio, SPILL_FLOOR)

    def score(self, modes: tuple[int, ...]) -> float:
        """Mean log of the damping gain zeta_closed/zeta_open over ``modes`` (the design modes asked for);
        -inf when unstable. Robust candidates are preferred before this is compared."""
        if not self.check.stable:
            return -np.inf
        gains = [self.check.mode(k).closed_damping_ratio / self.check.mode(k).open_damping_ratio for k in modes]
        return float(np.mean(np.log(np.maximum(gains, 1e-12))))

    def as_dict(self) -> dict:
        return {"label": self.label, "design": self.controller.spec.describe(),
                "chain": self.check.chain.describe(), "needs_hardware_change": self.needs_hardware_change,
                "stable": self.check.stable, "robust": self.robust, "spectral_radius": self.check.spectral_radius,
                "modes": [m.as_dict() for m in self.check.modes]}


@dataclass(frozen=True)
class StandDesign:
    """The controller for the stand and the evidence behind it.

    Attributes
    ----------
    chain : the stand's chain
    requested : LqgSpec asked for
    today : today's prediction for these weights (``labstand lqr``): the continuous LQR with the full
        state, no sampling, no filter, no delay, on the full-order model
    ideal : today's output-feedback design at the loop rate (the same LQG without filter and delay) ...
    ideal_predicted : ... closed through the ideal chain (the loop it assumes) ...
    ideal_actual : ... and through the stand's chain (what it would do on the stand)
    chosen : the controller to run (chain-aware), with ``chosen.check`` through the real chain
    chosen_without_chain : the same controller evaluated as today would, on the full model without the
        filter and the delay (how far off that prediction is, the measurement says)
    candidates : every chain-aware design tried, the requested one first
    verdict : one paragraph for people
    """

    chain: SignalChain
    requested: LqgSpec
    today: FullOrderCheck
    ideal: DiscreteLqg
    ideal_predicted: LoopCheck
    ideal_actual: LoopCheck
    chosen: Candidate
    chosen_without_chain: LoopCheck
    candidates: tuple[Candidate, ...]
    verdict: str

    @property
    def controlled_modes(self) -> tuple[int, ...]:
        """The modes the request aims at (1 .. its design modes): the ones a session measures."""
        return tuple(range(1, self.requested.n_modes + 1))

    def today_damping_ratio(self, mode: int) -> float:
        """Today's predicted closed-loop damping ratio of ``mode`` (continuous LQR, full state)."""
        return next(m.closed_damping_ratio for m in self.today.modes if m.mode == mode)

    def as_dict(self) -> dict:
        return {"chain": self.chain.describe(), "requested": self.requested.describe(),
                "controlled_modes": list(self.controlled_modes),
                "chosen": self.chosen.as_dict(), "verdict": self.verdict,
                "today": {"what": "continuous LQR, full state, no sampling, filter or delay (labstand lqr)",
                          "stable": self.today.stable, "max_real_part_1_s": self.today.max_real_part_1_s,
                          "modes": [m.as_dict() for m in self.today.modes if m.modelled]},
                "ideal": {"design": self.ideal.spec.describe(), "predicted": self.ideal_predicted.as_dict(),
                          "actual": self.ideal_actual.as_dict()},
                "chosen_without_chain": self.chosen_without_chain.as_dict(),
                "candidates": [c.as_dict() for c in self.candidates]}


def _alternatives(model: StripModel, spec: LqgSpec, chain: SignalChain) -> list[tuple[str, LqgSpec, SignalChain, bool]]:
    out: list[tuple[str, LqgSpec, SignalChain, bool]] = []
    more = spec.n_modes + 2
    if more <= model.n_dof - 2 and model.modes(more).frequencies_Hz[-1] < 0.5 * chain.fs_Hz:
        out.append((f"the first {more} modes in the design model (the ones that spill)", replace(spec, n_modes=more),
                    chain, False))
    if chain.low_pass is not None:
        in_band = int(np.count_nonzero(model.modes(spec.n_modes).frequencies_Hz < chain.low_pass.cutoff_Hz))
        if 1 <= in_band < spec.n_modes:
            out.append((f"design for the {in_band} mode(s) below the {chain.low_pass.cutoff_Hz:g} Hz cutoff only",
                        replace(spec, n_modes=in_band), chain, False))
    for factor in (1e-2, 1e-4):
        out.append((f"slower estimator (process noise x{factor:g})",
                    replace(spec, process_noise=spec.process_noise * factor), chain, False))
    for factor in (10.0, 100.0):
        out.append((f"less control effort (r x{factor:g})",
                    replace(spec, weights=replace(spec.weights, r=spec.weights.r * factor)), chain, False))
    if chain.low_pass is not None:
        raised = min(2.0 * chain.low_pass.cutoff_Hz, 0.4 * chain.fs_Hz)
        if raised > chain.low_pass.cutoff_Hz * 1.2:
            out.append((f"anti-alias cutoff raised to {raised:g} Hz (a change on the filter)", spec,
                        replace(chain, low_pass=replace(chain.low_pass, cutoff_Hz=raised)), True))
    return out


def _try(model: StripModel, full: FullPlant, label: str, spec: LqgSpec, chain: SignalChain,
         hardware: bool) -> Candidate | None:
    try:
        controller = design_discrete_lqg(model, chain, spec)
    except DesignError as exc:
        log.warning("candidate '%s' could not be designed: %s", label, exc)
        return None
    return Candidate(label=label, controller=controller, check=check_loop(full, controller),
                     needs_hardware_change=hardware)


def _fmt_modes(modes: tuple[ModeChange, ...], numbers: tuple[int, ...]) -> str:
    return ", ".join(f"mode {m.mode} {100 * m.closed_damping_ratio:.2f} %" for m in modes if m.mode in numbers)


def _loop_text(check: LoopCheck) -> str:
    """'stable (...)' or 'UNSTABLE (which mode, or how fast)' for a verdict."""
    if check.stable:
        return "stable"
    worst = min(check.modes, key=lambda m: m.closed_damping_ratio)
    if worst.closed_damping_ratio < 0:
        where = (f"mode {worst.mode} at {worst.closed_frequency_Hz:.0f} Hz goes to "
                 f"{100 * worst.closed_damping_ratio:.2f} % damping"
                 + ("" if worst.modelled else ", a mode outside the design model: spillover"))
    else:
        where = f"a pole above the tracked modes grows at {check.slowest_decay_1_s:.3g} 1/s"
    return f"UNSTABLE ({where}; spectral radius {check.spectral_radius:.6f})"


def _margin_text(candidate: Candidate) -> str:
    m = candidate.weakest
    return (f"little margin: mode {m.mode} ({m.open_frequency_Hz:.0f} Hz) keeps {100 * m.closed_damping_ratio:.3f} % "
            f"of its {100 * m.open_damping_ratio:.2f} % damping")


def design_for_stand(model: StripModel, chain: SignalChain, spec: LqgSpec | None = None, *,
                     search: bool = True) -> StandDesign:
    """Design the requested LQG for the stand, compare it with today's design, pick what to run.

    Parameters
    ----------
    model : the design model's strip (its full-order model is the check)
    chain : the stand's chain (rate, amplifier, filter, delay)
    spec : what to design (default :class:`LqgSpec`)
    search : when the requested chain-aware design is not robust on the full model (unstable, or a mode left
        below min(1/2 its open-loop damping, SPILL_FLOOR)), try the alternatives of :func:`_alternatives`
        and choose, among the robust ones (else the stable ones), the best mean damping gain over the
        requested design's modes; False: run the requested one if it is stable

    Raises
    ------
    DesignError
        When neither the requested design nor any software-only alternative is stable on the full model
        (nothing safe to run; the verdict is in the message).
    """
    spec = spec if spec is not None else LqgSpec()
    full = FullPlant.of(model, spec.sensor_x_m)
    today = check_full_order(model, design_lqr(model, spec.weights, spec.n_modes), include_open_loop=False)
    ideal = design_discrete_lqg(model, chain.ideal, spec)
    ideal_predicted = check_loop(full, ideal, chain.ideal)
    ideal_actual = check_loop(full, ideal, chain)
    requested = _try(model, full, "as requested, chain included", spec, chain, False)
    if requested is None:
        raise DesignError(f"the requested design cannot be solved with the chain ({spec.describe()})",
                          key="design_modes", value=spec.n_modes)
    candidates = [requested]
    if search and not requested.robust:
        for label, s, c, hw in _alternatives(model, spec, chain):
            cand = _try(model, full, label, s, c, hw)
            if cand is not None:
                candidates.append(cand)
    judged = tuple(range(1, spec.n_modes + 1))
    software = [c for c in candidates if not c.needs_hardware_change]
    best = max(software, key=lambda c: (c.robust, c.score(tuple(k for k in judged
                                                               if k <= c.controller.spec.n_modes))))
    today_text = (f"Today's design (continuous LQR with the full state, no filter, no delay) predicts "
                  f"{_fmt_modes(today.modes, judged)}. Its LQG from the vibrometer, run at {chain.fs_Hz:g} Hz, is "
                  f"{_loop_text(ideal_predicted)} without filter and delay and {_loop_text(ideal_actual)} through "
                  f"the stand's chain ({chain.describe()}).")
    if requested.robust or (requested.check.stable and not best.robust):
        best = requested
        chosen_text = (f"The chain-aware design is stable ({_fmt_modes(requested.check.modes, judged)}) and is the "
                       f"one to run." + ("" if requested.robust else " " + _margin_text(requested)))
    elif best.check.stable:
        why = _loop_text(requested.check) if not requested.check.stable else f"stable, but {_margin_text(requested)}"
        chosen_text = (f"The chain-aware design as requested is {why} on the full model; the best stable "
                       f"alternative is: {best.label} "
                       f"({_fmt_modes(best.check.modes, tuple(range(1, best.controller.spec.n_modes + 1)))})."
                       + ("" if best.robust else " " + _margin_text(best)))
    else:
        hardware = [c for c in candidates if c.needs_hardware_change and c.check.stable]
        hint = f" A hardware change would help: {hardware[0].label}." if hardware else ""
        raise DesignError(f"{today_text} The chain-aware design and every software alternative tried are unstable "
                          f"on the full model; nothing safe to run.{hint}", key="control", value=spec.describe())
    without = check_loop(full, best.controller, chain.ideal)
    chosen_modes = tuple(range(1, best.controller.spec.n_modes + 1))
    shown = f" ({_fmt_modes(without.modes, chosen_modes)})" if without.stable else ""
    without_text = (f"Evaluated without filter and delay (today's assumption) the same controller would be predicted "
                    f"{_loop_text(without)}{shown}.")
    verdict = f"{today_text} {chosen_text} {without_text}"
    log.info("stand design: %s", verdict)
    return StandDesign(chain=chain, requested=spec, today=today, ideal=ideal, ideal_predicted=ideal_predicted,
                       ideal_actual=ideal_actual, chosen=best, chosen_without_chain=without,
                       candidates=tuple(candidates), verdict=verdict)
