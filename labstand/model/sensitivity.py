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

**Air.** The surrounding air adds ``G^T diag(w_m) G`` to M and ``G^T diag(w_c) G`` to C
(:class:`labstand.model.assembly.AirOperator`: G projects on the strip's first sine functions, rank
~24), which fills the band. Every solve with ``T(lam)`` (or with Nelson's reduced matrix) is then the
band LU plus the Woodbury identity, ``(A + G^T E G)^-1 r = y - Y (I + E G Y)^-1 E G y`` with
``y = A^-1 r``, ``Y = A^-1 G^T`` (:class:`QuadraticLU`), and every product with M, C, T adds the low-rank
part; a variable may move the weights (the air's tension dependence) or G itself (a moving mesh), which
:class:`ModelDerivative` carries as ``air_mass_weights``, ``air_damping_weights``, ``air_projection``.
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
    air_mass_weights, air_damping_weights : (r,) derivatives of the air's weights w_m, w_c
    air_projection : (r, n) derivative of the air's projection G (a moving mesh)
    """

    mass: np.ndarray | None = None
    damping: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    actuator: np.ndarray | None = None
    basis: np.ndarray | None = None
    air_mass_weights: np.ndarray | None = None
    air_damping_weights: np.ndarray | None = None
    air_projection: np.ndarray | None = None

    @property
    def moves_air(self) -> bool:
        return (self.air_mass_weights is not None or self.air_damping_weights is not None
                or self.air_projection is not None)

    @property
    def moves_modes(self) -> bool:
        return self.mass is not None or self.damping is not None or self.stiffness is not None or self.moves_air


class QuadraticLU:
    """Solves with ``A + G^T diag(e) G`` (A in band storage; no G: A alone), by the Woodbury identity."""

    def __init__(self, band: np.ndarray, projection: np.ndarray | None = None,
                 weights: np.ndarray | None = None) -> None:
        self._lu = banded.BandLU(band)
        self._G = projection
        if projection is not None:
            self._e = np.asarray(weights)
            self._Y = self._lu.solve(projection.T.astype(complex))                  # A^-1 G^T, (n, r)
            self._capacitance = np.eye(projection.shape[0]) + self._e[:, None] * (projection @ self._Y)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        y = self._lu.solve(rhs)
        if self._G is None:
            return y
        z = np.linalg.solve(self._capacitance, self._e.reshape((-1,) + (1,) * (y.ndim - 1)) * (self._G @ y))
        return y - self._Y @ z


@dataclass(frozen=True)
class BandModel:
    """M, C, K in band storage and the actuator vector: what the solvers here need.

    With air (``air_projection`` G, (r, n), and weights ``air_mass_weights``, ``air_damping_weights``),
    M and C are the band matrices plus ``G^T diag(w) G`` (see the module docstring).
    """

    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    actuator: np.ndarray
    air_projection: np.ndarray | None = None
    air_mass_weights: np.ndarray | None = None
    air_damping_weights: np.ndarray | None = None

    @classmethod
    def from_parts(cls, parts) -> "BandModel":
        """The model of :class:`~labstand.model.assembly.StripParts`, with its air if it has any."""
        air = parts.air_operator
        if air is None:
            return cls(mass=parts.mass, damping=parts.damping, stiffness=parts.stiffness, actuator=parts.actuator)
        return cls(mass=parts.mass + air.mass_local_kg_m * parts.air,
                   damping=parts.damping + air.damping_local_Ns_m2 * parts.air, stiffness=parts.stiffness,
                   actuator=parts.actuator, air_projection=air.sine_projection,
                   air_mass_weights=air.mass_weights, air_damping_weights=air.damping_weights)

    @property
    def n_dof(self) -> int:
        return self.actuator.size

    def quadratic(self, lam: complex) -> np.ndarray:
        """Band storage of the band part of T(lam) = lam^2 M + lam C + K."""
        return (lam * lam) * self.mass + lam * self.damping + self.stiffness

    def slope(self, lam: complex) -> np.ndarray:
        """Band storage of the band part of dT/dlam = 2 lam M + C."""
        return (2.0 * lam) * self.mass + self.damping

    def _air_weights(self, a_mass, a_damping):
        return a_mass * self.air_mass_weights + a_damping * self.air_damping_weights

    def _air_apply(self, a_mass, a_damping, x: np.ndarray) -> np.ndarray:
        G = self.air_projection
        return G.T @ (self._air_weights(a_mass, a_damping).reshape((-1,) + (1,) * (x.ndim - 1)) * (G @ x))

    def quadratic_matvec(self, lam: complex, x: np.ndarray) -> np.ndarray:
        """T(lam) x, air included."""
        out = banded.matvec(self.quadratic(lam), x)
        return out if self.air_projection is None else out + self._air_apply(lam * lam, lam, x)

    def slope_matvec(self, lam: complex, x: np.ndarray) -> np.ndarray:
        """T'(lam) x = (2 lam M + C) x, air included."""
        out = banded.matvec(self.slope(lam), x)
        return out if self.air_projection is None else out + self._air_apply(2.0 * lam, 1.0, x)

    def mass_matvec(self, x: np.ndarray) -> np.ndarray:
        """M x, air included."""
        out = banded.matvec(self.mass, x)
        return out if self.air_projection is None else out + self._air_apply(1.0, 0.0, x)

    def factor(self, lam: complex, delete: int | None = None) -> QuadraticLU:
        """The LU of T(lam); ``delete``: with row and column ``delete`` replaced by the unit's (Nelson)."""
        T = self.quadratic(lam)
        G = self.air_projection
        if delete is not None:
            n, u = self.n_dof, (T.shape[0] - 1) // 2
            q = int(delete)
            T = T.copy()
            # A[q, j] = T[u + q - j, j], A[i, q] = T[u + i - q, q]
            j = np.arange(max(0, q - u), min(n, q + u + 1))
            T[u + q - j, j] = 0.0
            T[:, q] = 0.0
            T[u, q] = 1.0
            if G is not None:
                G = G.copy()
                G[:, q] = 0.0
        if G is None:
            return QuadraticLU(T)
        return QuadraticLU(T, G, self._air_weights(lam * lam, lam))

    def derivative_matvec(self, der: "ModelDerivative", a_mass, a_damping, a_stiffness, x: np.ndarray) -> np.ndarray:
        """(a_mass M_p + a_damping C_p + a_stiffness K_p) x for a variable's derivative, air included."""
        n, u = self.n_dof, (self.mass.shape[0] - 1) // 2
        band = np.zeros((2 * u + 1, n), dtype=complex)
        if der.mass is not None:
            band += a_mass * der.mass
        if der.damping is not None:
            band += a_damping * der.damping
        if der.stiffness is not None and a_stiffness != 0:
            band += a_stiffness * der.stiffness
        out = banded.matvec(band, x)
        if self.air_projection is None or not der.moves_air:
            return out
        shape = (-1,) + (1,) * (x.ndim - 1)
        G = self.air_projection
        Gx = G @ x
        if der.air_mass_weights is not None or der.air_damping_weights is not None:
            dw = np.zeros(G.shape[0], complex)
            if der.air_mass_weights is not None:
                dw = dw + a_mass * der.air_mass_weights
            if der.air_damping_weights is not None:
                dw = dw + a_damping * der.air_damping_weights
            out = out + G.T @ (dw.reshape(shape) * Gx)
        if der.air_projection is not None:
            w = self._air_weights(a_mass, a_damping).reshape(shape)
            dG = der.air_projection
            out = out + dG.T @ (w * Gx) + G.T @ (w * (dG @ x))
        return out


def normalise(model: BandModel, lam: np.ndarray, psi: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """Scale each column of ``psi`` (n, k) to psi^T (2 lam M + C) psi = 1.

    The square root leaves a sign free; it is chosen so that each vector points the way of its
    ``reference`` column (the previous iterate), so residues and derivatives vary smoothly.
    """
    out = np.empty_like(psi, dtype=complex)
    for k, (l, v) in enumerate(zip(lam, psi.T)):
        scale = np.sqrt(v @ model.slope_matvec(l, v))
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
                y = model.factor(l).solve(model.slope_matvec(l, v))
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
    n = model.n_dof
    n_var = len(derivatives)
    dlam = np.zeros((lam.size, n_var), complex)
    dpsi = np.zeros((n, lam.size, n_var), complex)
    moving = [i for i, d in enumerate(derivatives) if d.moves_modes]
    if not moving:
        return dlam, dpsi
    for k, (l, v) in enumerate(zip(lam, psi.T)):
        Dv = model.slope_matvec(l, v)
        rhs = np.zeros((n, len(moving)), complex)
        for col, i in enumerate(moving):
            Tp_v = model.derivative_matvec(derivatives[i], l * l, l, 1.0, v)
            dlam[k, i] = -(v @ Tp_v)
            rhs[:, col] = -(Tp_v + dlam[k, i] * Dv)
        q = int(np.argmax(np.abs(v)))
        rhs[q] = 0.0
        w = model.factor(l, delete=q).solve(rhs)
        Mv = model.mass_matvec(v)
        for col, i in enumerate(moving):
            # v^T D_p v, D_p = 2 lam_p M + 2 lam M_p + C_p
            vDpv = 2.0 * dlam[k, i] * (v @ Mv) + v @ model.derivative_matvec(derivatives[i], 2.0 * l, 1.0, 0.0, v)
            c = -(w[:, col] @ Dv) - 0.5 * vDpv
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
    factors = [model.factor(sj) for sj in s]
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
        if der.moves_air and model.air_projection is not None:
            for j, sj in enumerate(s):
                rhs[:, j, i] -= model.derivative_matvec(
                    ModelDerivative(air_mass_weights=der.air_mass_weights, air_damping_weights=der.air_damping_weights,
                                    air_projection=der.air_projection), sj * sj, sj, 0.0, X[:, j])
    for j, lu in enumerate(factors):
        dG[:, j, :] = basis @ lu.solve(rhs[:, j, :])
    for i, der in enumerate(derivatives):
        if der.basis is not None:
            dG[:, :, i] += der.basis @ X
    return G, dG
