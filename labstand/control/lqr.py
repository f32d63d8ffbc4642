"""LQR design of the bimorph controller from the energy of the strip (paper Eqs. 22-29).

The cost is J = int z'Qz + r u^2 dt with z = [w; v] and, following Gibson and Adamian,

    Q = blockdiag(q1 K, q2 M),

so z'Qz is twice the total (strain + kinetic) energy when q1 = q2 = 1. The paper's Eq. 24 writes
Q1 = q1 int (A11 - A22): with its sign convention (axial load P positive in compression, P = -T)
that is minus the stiffness, negative definite for a tensioned strip, and would make the cost reward
strain energy. The energy weight meant, and used here, is Q1 = q1 K (DESIGN.md section 5).

scipy's CARE solver fails on the full B-spline model (its stiff bending-layer modes reach
|lambda| ~ 1e6 1/s), so the Riccati equation is solved on the model reduced to its ``n_modes``
lowest mass-normalised undamped modes Phi. There w = Phi q and Phi'M Phi = I, Phi'K Phi = Omega^2,
so the weights become exactly Q1 -> q1 Omega^2, Q2 -> q2 I. The modal gain is mapped back to the
full state by M-orthogonality, q = Phi'M w, q' = Phi'M v:

    K_full = [K_q Phi'M, K_qdot Phi'M],

which is the same controller (it sees only the modelled modes) and is checked on the full-order
model: stability and the spillover into the unmodelled modes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sl
from scipy.optimize import linear_sum_assignment

from labstand.errors import ConfigError
from labstand.model.assembly import sine_projection
from labstand.model.strip import StripModel

log = logging.getLogger(__name__)

#: The paper's weights, Eq. 29.
PAPER_Q1 = 100.0
PAPER_Q2 = 1.0
PAPER_R = 0.01
#: Modes kept in the design model unless asked otherwise: ten modes reach ~1.6 kHz at 10.5 N,
#: well above the 325 Hz band the paper's model was validated in (DESIGN.md section 5).
DEFAULT_DESIGN_MODES = 10


class DesignError(ConfigError):
    """The LQR problem cannot be solved for the given weights or model."""


@dataclass(frozen=True)
class LqrWeights:
    """Energy weights of the cost: q1 on strain energy, q2 on kinetic energy, r on volts^2.

    With q1 = q2 = 1 the state term is twice the total energy [J]; r is in J s / (V^2 s) so that
    r u^2 is comparable with it (the paper's units are not stated; these are SI).
    """

    q1: float = PAPER_Q1
    q2: float = PAPER_Q2
    r: float = PAPER_R

    def __post_init__(self) -> None:
        for name, low in (("q1", 0.0), ("q2", 0.0)):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= low):
                raise ConfigError("LQR state weight must be finite and non-negative", key=name,
                                  value=value, allowed=">= 0")
        if not (np.isfinite(self.r) and self.r > 0):
            raise ConfigError("LQR control weight must be finite and positive", key="r",
                              value=self.r, allowed="> 0")


@dataclass(frozen=True)
class LqrDesign:
    """An LQR design on the modal-reduced model and its gain on the full state.

    Attributes
    ----------
    weights : the weights used
    n_modes : number of modes N in the design model
    omega_rad_s : (N,) undamped natural frequencies of the design modes [rad/s]
    modes : (n_dof, N) mass-normalised mode coefficients Phi
    A, B : design model, (2N, 2N) and (2N, 1), state [q; q'], input PZT volts
    Q : (2N, 2N) state weight in modal coordinates
    P : (2N, 2N) stabilising Riccati solution
    gain_modal : (1, 2N) K with u = -K [q; q'] [V per modal unit]
    gain_full : (1, 2 n_dof) the same law on the B-spline state [w; v] [V/m, V s/m]
    riccati_residual_rel : ||A'P + PA - PBR^-1B'P + Q||_F / ||Q||_F
    closed_loop_eigenvalues : (2N,) eigenvalues of A - BK on the design model [1/s]
    """

    weights: LqrWeights
    n_modes: int
    omega_rad_s: np.ndarray
    modes: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    P: np.ndarray
    gain_modal: np.ndarray
    gain_full: np.ndarray
    riccati_residual_rel: float
    closed_loop_eigenvalues: np.ndarray

    def modal_state(self, model: StripModel, w: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Modal state [q; q'] (2N,) or (2N, n_t) of B-spline coefficients w, v by Phi'M."""
        PtM = self.modes.T @ model.matrices.mass
        return np.concatenate([PtM @ w, PtM @ v], axis=0)


def energy_weight_modal(omega_rad_s: np.ndarray, q1: float, q2: float) -> np.ndarray:
    """Q = blockdiag(q1 Omega^2, q2 I): the energy weight in mass-normalised modal coordinates."""
    omega = np.asarray(omega_rad_s, dtype=float)
    return sl.block_diag(q1 * np.diag(omega ** 2), q2 * np.eye(omega.size))


def energy_weight_full(model: StripModel, q1: float, q2: float) -> np.ndarray:
    """Q = blockdiag(q1 K, q2 M) on the B-spline state [w; v] (dense, 2 n_dof square)."""
    m = model.matrices
    return sl.block_diag(q1 * m.stiffness.toarray(), q2 * m.mass.toarray())


def riccati_residual(A: np.ndarray, B: np.ndarray, Q: np.ndarray, r: float, P: np.ndarray) -> float:
    """Relative Frobenius residual of the CARE A'P + PA - PB r^-1 B'P + Q = 0."""
    res = A.T @ P + P @ A - (P @ B) @ (B.T @ P) / r + Q
    return float(np.linalg.norm(res) / np.linalg.norm(Q))


def design_lqr(model: StripModel, weights: LqrWeights | None = None,
               n_modes: int = DEFAULT_DESIGN_MODES) -> LqrDesign:
    """Solve the LQR problem on the ``n_modes`` modal model of ``model`` and map the gain back.

    Parameters
    ----------
    model : the strip model (its damping is projected, non-proportional coupling kept)
    weights : q1, q2, r (the paper's 100, 1, 0.01 by default)
    n_modes : truncation order N of the design model

    Returns
    -------
    LqrDesign

    Raises
    ------
    DesignError
        if the model has no actuator (no patch, or ``actuator_scale`` = 0: the CARE would return
        the trivial gain K = 0), or the CARE has no stabilising solution.
    """
    weights = weights if weights is not None else LqrWeights()
    n_modes = int(n_modes)
    if not 1 <= n_modes <= model.n_dof - 2:
        raise ConfigError("design truncation order out of range", key="n_modes", value=n_modes,
                          allowed=f"1 .. {model.n_dof - 2} for {model.n_elements} elements")
    ss = model.state_space([0.0], kind="modal", n_modes=n_modes)
    omega, Phi = model.undamped_modes(n_modes)
    if not np.any(ss.B):
        raise DesignError("the model has no actuator to control with (no patch or actuator_scale 0)",
                          key="patch.actuator_scale",
                          value=None if model.design.patch is None else model.design.patch.actuator_scale,
                          allowed="a patch with actuator_scale > 0")
    Q = energy_weight_modal(omega, weights.q1, weights.q2)
    R = np.array([[weights.r]])
    try:
        P = sl.solve_continuous_are(ss.A, ss.B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"CARE failed on the {n_modes}-mode model: {exc}", key="n_modes",
                          value=n_modes) from exc
    P = 0.5 * (P + P.T)
    K = (ss.B.T @ P) / weights.r
    residual = riccati_residual(ss.A, ss.B, Q, weights.r, P)
    PtM = Phi.T @ model.matrices.mass
    K_full = np.hstack([K[:, :n_modes] @ PtM, K[:, n_modes:] @ PtM])
    eig = np.linalg.eigvals(ss.A - ss.B @ K)
    log.info("LQR on %d modes: residual %.2e, max Re(closed loop) %.4g 1/s", n_modes, residual,
             eig.real.max())
    return LqrDesign(weights=weights, n_modes=n_modes, omega_rad_s=omega, modes=Phi, A=ss.A,
                     B=ss.B, Q=Q, P=P, gain_modal=K, gain_full=K_full,
                     riccati_residual_rel=residual, closed_loop_eigenvalues=eig)


def gain_on(design: LqrDesign, nominal: StripModel, plant: StripModel) -> np.ndarray:
    """The controller designed on ``nominal`` as a gain on ``plant``'s B-spline state [w; v] (1, 2 n_dof).

    The controller reads the modal coordinates of the nominal model, q_i = int rhoA_nom phi_i w dx (and
    the same of v); on the nominal's own basis that is Phi'M w (``design.gain_full``). A plant with
    another patch position has other knots (the mesh is graded toward the patch edges), so the same
    integrals are taken exactly on its basis: Gauss quadrature on the union of both meshes' break points,
    where every integrand is a polynomial of degree 6 (rhoA_nom is constant between the nominal's break
    points), and the air's added mass the same way (its local part as rhoA, its sine part through each
    basis's sine projections). On an identical mesh this is ``design.gain_full`` itself.
    """
    mesh_n, mesh_p = nominal.matrices.mesh, plant.matrices.mesh
    if np.array_equal(mesh_n.knots, mesh_p.knots) and nominal.n_dof == plant.n_dof:
        return design.gain_full
    return cross_gain(design, nominal, plant)


def cross_gain(design: LqrDesign, nominal: StripModel, plant: StripModel) -> np.ndarray:
    """:func:`gain_on` by quadrature, whatever the meshes (on identical ones it reproduces Phi'M)."""
    mesh_n, mesh_p = nominal.matrices.mesh, plant.matrices.mesh
    breaks = np.union1d(mesh_n.breakpoints_m, mesh_p.breakpoints_m)
    a, b = breaks[:-1], breaks[1:]
    keep = b - a > 1e-12 * nominal.design.length_m
    a, b = a[keep], b[keep]
    gx, gw = np.polynomial.legendre.leggauss(5)
    half = 0.5 * (b - a)
    x = ((0.5 * (a + b))[:, None] + half[:, None] * gx).ravel()
    dx = (half[:, None] * gw).ravel()
    weight = dx * np.repeat(nominal.design.coefficients(0.5 * (a + b))["rhoA"], gx.size)
    Phi_n, Phi_p = nominal.basis(x), plant.basis(x)
    cross = (Phi_n.T @ Phi_p.multiply(weight[:, None])).toarray()  # (n_dof_nom, n_dof_plant)
    air = nominal.matrices.air
    if air is not None:
        # the nominal's mass includes the air it carries (m_inf M1 + G' W G): the same integrals with the
        # plant's basis on the right, the sine projections of each basis on either side
        unit = (Phi_n.T @ Phi_p.multiply(dx[:, None])).toarray()
        G_plant = sine_projection(plant.matrices.mesh, air.sine_projection.shape[0])
        cross = cross + air.mass_local_kg_m * unit + (air.sine_projection.T * air.mass_weights) @ G_plant
    modal = design.modes.T @ cross                                                      # q = modal @ w_plant
    n = design.n_modes
    return np.hstack([design.gain_modal[:, :n] @ modal, design.gain_modal[:, n:] @ modal])


@dataclass(frozen=True)
class ModeChange:
    """One mode's pole before and after closing the loop on the full-order model."""

    mode: int
    modelled: bool
    open_frequency_Hz: float
    open_damping_ratio: float
    closed_frequency_Hz: float
    closed_damping_ratio: float

    def as_dict(self) -> dict:
        return {"mode": self.mode, "modelled": self.modelled,
                "open_frequency_Hz": self.open_frequency_Hz,
                "open_damping_ratio": self.open_damping_ratio,
                "closed_frequency_Hz": self.closed_frequency_Hz,
                "closed_damping_ratio": self.closed_damping_ratio}


@dataclass(frozen=True)
class FullOrderCheck:
    """The modal gain closed around the full B-spline model.

    Attributes
    ----------
    n_states : states of the full model (2 n_dof)
    max_real_part_1_s : largest real part of the closed-loop eigenvalues [1/s] (< 0: stable)
    open_max_real_part_1_s : the same for the open loop
    stable : max_real_part_1_s < 0
    modes : per-mode poles, open and closed loop, the design modes then ``n_spill`` unmodelled ones
    closed_loop_eigenvalues : all full-order closed-loop eigenvalues [1/s]
    """

    n_states: int
    max_real_part_1_s: float
    open_max_real_part_1_s: float
    stable: bool
    modes: tuple[ModeChange, ...]
    closed_loop_eigenvalues: np.ndarray

    @property
    def spillover(self) -> tuple[ModeChange, ...]:
        return tuple(m for m in self.modes if not m.modelled)


def full_order_matrices(model: StripModel) -> tuple[np.ndarray, np.ndarray]:
    """Dense full-order A (2 n_dof square) and B (2 n_dof, 1), state [w; v], input PZT volts."""
    ss = model.state_space([0.0], kind="full")
    return ss.A, ss.B


def check_full_order(model: StripModel, design: LqrDesign, n_spill: int = 3,
                     include_open_loop: bool = True) -> FullOrderCheck:
    """Close the mapped gain around the full-order model and follow each mode's pole.

    The open-loop poles of modes 1 .. N + n_spill are the exact complex modes of the model; each is
    paired with a distinct closed-loop eigenvalue by minimum total distance (assignment problem),
    which is unambiguous for the lightly-coupled unmodelled modes that spillover concerns.
    ``include_open_loop=False`` skips the open loop's full eigenvalue solve (reported as NaN); the
    actuator does not change the open loop, so a sweep needs it once.
    """
    A, B = full_order_matrices(model)
    lam_cl = np.linalg.eigvals(A - B @ design.gain_full)
    open_max = float(np.linalg.eigvals(A).real.max()) if include_open_loop else float("nan")
    n_track = min(design.n_modes + int(n_spill), model.n_dof - 2)
    lam_ol = model.modes(n_track).eigenvalues
    upper = lam_cl[lam_cl.imag > 0]
    cost = np.abs(lam_ol[:, None] - upper[None, :])
    rows, cols = linear_sum_assignment(cost)
    changes = []
    for i, j in zip(rows, cols):
        lo, lc = lam_ol[i], upper[j]
        changes.append(ModeChange(mode=int(i) + 1, modelled=bool(i < design.n_modes),
                                  open_frequency_Hz=float(abs(lo) / (2 * np.pi)),
                                  open_damping_ratio=float(-lo.real / abs(lo)),
                                  closed_frequency_Hz=float(abs(lc) / (2 * np.pi)),
                                  closed_damping_ratio=float(-lc.real / abs(lc))))
    changes.sort(key=lambda c: c.mode)
    max_re = float(lam_cl.real.max())
    return FullOrderCheck(n_states=int(A.shape[0]), max_real_part_1_s=max_re,
                          open_max_real_part_1_s=open_max, stable=bool(max_re < 0),
                          modes=tuple(changes), closed_loop_eigenvalues=lam_cl)


def damping_ratios(eigenvalues: np.ndarray) -> np.ndarray:
    """Damping ratios -Re/|.| of the oscillatory eigenvalues (upper half plane), lowest |lambda| first."""
    lam = np.asarray(eigenvalues)
    lam = lam[lam.imag > 0]
    lam = lam[np.argsort(np.abs(lam))]
    return -lam.real / np.abs(lam)
