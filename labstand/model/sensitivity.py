"""Derivatives of the strip model: complex modes and their sensitivities, FRFs and theirs.

The damped strip is the quadratic eigenproblem ``T(lam) psi = 0`` with ``T(lam) = lam^2 M + lam C + K``
(symmetric M, C, K; complex symmetric T, so left and right eigenvectors coincide and nothing is
conjugated). Every mode is normalised by ``psi^T (2 lam M + C) psi = 1``; then the displacement per
PZT volt is the modal sum (over every mode and its conjugate)

    G(x, s) = phi(x)^T (s^2 M + s C + K)^-1 b = sum_j (phi(x)^T psi_j)(psi_j^T b) / (s - lam_j).

For a design variable p with derivatives ``M_p, C_p, K_p`` (and ``b_p``, ``phi_p`` of the actuator and
of the basis at the measurement points):

- eigenvalue:  ``lam_p = -psi^T T_p(lam) psi`` with ``T_p = lam^2 M_p + lam C_p + K_p``;
- eigenvector (Nelson's method, R. B. Nelson, AIAA J. 14 (1976) 1201, in the form for the quadratic
  problem): ``T(lam) v = -(T_p + lam_p (2 lam M + C)) psi`` is singular but consistent; fixing the
  component ``q`` where ``|psi|`` is largest at ``v_q = 0`` and deleting row and column ``q`` leaves
  a regular band system. Then ``psi_p = v + c psi`` with
  ``c = -v^T (2 lam M + C) psi - 1/2 psi^T (2 lam_p M + 2 lam M_p + C_p) psi`` from the normalisation;
- FRF (direct differentiation): ``G_p = phi_p^T u + phi^T Z^-1 (b_p - Z_p u)``, ``u = Z^-1 b``, one
  factorization of ``Z(s)`` per frequency serving every p.

Eigenpairs are followed from one design to the next by Newton's method on the bordered system (the
previous eigenpair as start), so no eigen-decomposition of the full matrices is needed once a fit
runs: :func:`refine_modes`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from labstand.model import banded


@dataclass(frozen=True)
class ModelDerivative:
    """The derivative of the model with respect to one variable (None where it is zero).

    Attributes
    ----------
    mass, damping, stiffness : (2u+1, n) band storage of dM, dC, dK
    actuator : (n,) db
    basis : (n_points, n) derivative of the basis at the measurement points (only when the mesh
        moves with the variable, as it does with the patch position)
    """

    mass: np.ndarray | None = None
    damping: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    actuator: np.ndarray | None = None
    basis: np.ndarray | None = None

    @property
    def moves_modes(self) -> bool:
        return self.mass is not None or self.damping is not None or self.stiffness is not None


@dataclass(frozen=True)
class BandModel:
    """M, C, K in band storage and the actuator vector: what the solvers here need."""

    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    actuator: np.ndarray

    @property
    def n_dof(self) -> int:
        return self.actuator.size

    def quadratic(self, lam: complex) -> np.ndarray:
        """Band storage of T(lam) = lam^2 M + lam C + K."""
        return (lam * lam) * self.mass + lam * self.damping + self.stiffness

    def slope(self, lam: complex) -> np.ndarray:
        """Band storage of dT/dlam = 2 lam M + C."""
        return (2.0 * lam) * self.mass + self.damping


def _combine(der: ModelDerivative, lam: complex, n: int, u: int) -> np.ndarray:
    """Band storage of T_p(lam) = lam^2 M_p + lam C_p + K_p."""
    out = np.zeros((2 * u + 1, n), dtype=complex)
    if der.mass is not None:
        out += (lam * lam) * der.mass
    if der.damping is not None:
        out += lam * der.damping
    if der.stiffness is not None:
        out += der.stiffness
    return out


def normalise(model: BandModel, lam: np.ndarray, psi: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """Scale each column of ``psi`` (n, k) to psi^T (2 lam M + C) psi = 1.

    The square root leaves a sign free; it is chosen so that each vector points the way of its
    ``reference`` column (the previous iterate), so residues and derivatives vary smoothly.
    """
    out = np.empty_like(psi, dtype=complex)
    for k, (l, v) in enumerate(zip(lam, psi.T)):
        scale = np.sqrt(banded.quadratic_form(v, model.slope(l), v))
        w = v / scale
        if reference is not None and np.real(np.vdot(reference[:, k], w)) < 0:
            w = -w
        out[:, k] = w
    return out


def refine_modes(model: BandModel, lam0: np.ndarray, psi0: np.ndarray, *, tol: float = 1e-11,
                 max_iterations: int = 12) -> tuple[np.ndarray, np.ndarray, bool]:
    """Newton's method on T(lam) psi = 0, c^T psi = 1, from the approximate eigenpairs (lam0, psi0).

    Eliminating the bordered Newton system leaves one solve with T(lam) per step
    (y = T^-1 T'(lam) psi; lam <- lam - 1/(c^T y); psi <- y/(c^T y)): inverse iteration with the
    Newton eigenvalue update, quadratically convergent. LU with partial pivoting is safe although
    T(lam) becomes singular: the growth lands in y, which is what is wanted.

    Returns
    -------
    lam : (k,) complex eigenvalues [1/s]
    psi : (n, k) eigenvectors normalised as in :func:`normalise`
    converged : whether every mode met ``tol`` (relative change of lam; the rounding floor of the
        133-unknown strip is ~3e-13)
    """
    lam = np.array(lam0, dtype=complex)
    psi = np.array(psi0, dtype=complex)
    ok = True
    for k in range(lam.size):
        v = psi[:, k]
        c = v.conj() / np.vdot(v, v)
        l = lam[k]
        done = False
        for _ in range(max_iterations):
            try:
                y = banded.BandLU(model.quadratic(l)).solve(banded.matvec(model.slope(l), v))
            except np.linalg.LinAlgError:
                done = True  # an exact eigenvalue: v is its vector
                break
            cy = c @ y
            step = 1.0 / cy
            l = l - step
            v = y / cy
            if abs(step) <= tol * abs(l):
                done = True
                break
        ok = ok and done
        lam[k], psi[:, k] = l, v
    return lam, normalise(model, lam, psi, reference=np.asarray(psi0)), ok


def mode_sensitivities(model: BandModel, lam: np.ndarray, psi: np.ndarray,
                       derivatives: Sequence[ModelDerivative]) -> tuple[np.ndarray, np.ndarray]:
    """First derivatives of normalised complex eigenpairs (Nelson's method; see the module docstring).

    Parameters
    ----------
    model : the band matrices
    lam, psi : (k,) eigenvalues and (n, k) eigenvectors from :func:`refine_modes`
    derivatives : one :class:`ModelDerivative` per variable

    Returns
    -------
    dlam : (k, n_var) complex
    dpsi : (n, k, n_var) complex
    """
    n, u = model.n_dof, (model.mass.shape[0] - 1) // 2
    n_var = len(derivatives)
    dlam = np.zeros((lam.size, n_var), complex)
    dpsi = np.zeros((n, lam.size, n_var), complex)
    moving = [i for i, d in enumerate(derivatives) if d.moves_modes]
    if not moving:
        return dlam, dpsi
    for k, (l, v) in enumerate(zip(lam, psi.T)):
        D = model.slope(l)
        Dv = banded.matvec(D, v)
        rhs = np.zeros((n, len(moving)), complex)
        for col, i in enumerate(moving):
            der = derivatives[i]
            Tp_v = banded.matvec(_combine(der, l, n, u), v)
            dlam[k, i] = -(v @ Tp_v)
            rhs[:, col] = -(Tp_v + dlam[k, i] * Dv)
        q = int(np.argmax(np.abs(v)))
        T = model.quadratic(l).copy()
        # delete row and column q (keep the band): A[q, j] = T[u + q - j, j], A[i, q] = T[u + i - q, q]
        j = np.arange(max(0, q - u), min(n, q + u + 1))
        T[u + q - j, j] = 0.0
        T[:, q] = 0.0
        T[u, q] = 1.0
        rhs[q] = 0.0
        w = banded.BandLU(T).solve(rhs)
        for col, i in enumerate(moving):
            der = derivatives[i]
            Dp = 2.0 * dlam[k, i] * model.mass
            if der.mass is not None:
                Dp = Dp + (2.0 * l) * der.mass
            if der.damping is not None:
                Dp = Dp + der.damping
            c = -(w[:, col] @ Dv) - 0.5 * banded.quadratic_form(v, Dp, v)
            dpsi[:, k, i] = w[:, col] + c * v
    return dlam, dpsi


def direct_frf(model: BandModel, basis: np.ndarray, s: np.ndarray,
               derivatives: Sequence[ModelDerivative] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Displacement per PZT volt at the points and its derivatives, by direct solves.

    Parameters
    ----------
    model : band matrices and actuator
    basis : (n_points, n) the basis at the measurement points
    s : (n_s,) complex frequencies [1/s]
    derivatives : variables to differentiate with respect to

    Returns
    -------
    G : (n_points, n_s) complex [m/V]
    dG : (n_points, n_s, n_var) complex
    """
    n_var = len(derivatives)
    b = model.actuator.astype(complex)
    factors = [banded.BandLU(model.quadratic(sj)) for sj in s]
    X = np.stack([lu.solve(b) for lu in factors], axis=1)              # (n, n_s) displacements
    G = basis @ X
    dG = np.zeros((basis.shape[0], s.size, n_var), complex)
    if not n_var:
        return G, dG
    # right-hand sides b_p - Z_p(s) x for every variable and frequency, by band products on all x at once
    rhs = np.zeros((b.size, s.size, n_var), complex)
    for i, der in enumerate(derivatives):
        if der.actuator is not None:
            rhs[:, :, i] += der.actuator[:, None]
        if der.stiffness is not None:
            rhs[:, :, i] -= banded.matvec(der.stiffness, X)
        if der.damping is not None:
            rhs[:, :, i] -= banded.matvec(der.damping, X) * s[None, :]
        if der.mass is not None:
            rhs[:, :, i] -= banded.matvec(der.mass, X) * (s * s)[None, :]
    for j, lu in enumerate(factors):
        dG[:, j, :] = basis @ lu.solve(rhs[:, j, :])
    for i, der in enumerate(derivatives):
        if der.basis is not None:
            dG[:, :, i] += der.basis @ X
    return G, dG
