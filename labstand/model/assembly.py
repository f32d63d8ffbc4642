"""Galerkin assembly of the strip's matrices in the paper's weak form (Eqs. 10, 17, 21).

    M1 = [int phi_i phi_j]           (air damping acts on it: C_air = gamma M1)
    M2 = [int rhoA phi_i phi_j]      (mass)
    K  = [int EI phi_i'' phi_j''] + [int T phi_i' phi_j']   (the paper's A22 - A11 with P = -T)
    K1 = [int betaI phi_i'' phi_j''] (Kelvin-Voigt)
    b  = kappa (phi_j'(x_b) - phi_j'(x_a))  (Eq. 21 for b(x) = kappa on the patch, per PZT volt)

The patch edges are element break points (double knots, see bspline.py), so every integral of the
piecewise-constant coefficients is exact with 4 Gauss points (the mass integrand has degree 6).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from labstand.model.bspline import Mesh, basis_derivatives, build_mesh
from labstand.model.design import StripDesign

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(4)


@dataclass(frozen=True)
class StripMatrices:
    """Assembled sparse matrices on the pinned-pinned basis (n_dof = n_elements + 1).

    ``mass`` is M2 [kg], ``stiffness`` K [N/m], ``air_mass`` M1 [m], ``kelvin_voigt`` K1 [N s/m],
    ``damping`` = gamma M1 + K1 [N s/m], ``actuator`` b [N/V] (per volt at the PZT).
    """

    mesh: Mesh
    mass: sp.csr_matrix
    stiffness: sp.csr_matrix
    air_mass: sp.csr_matrix
    kelvin_voigt: sp.csr_matrix
    damping: sp.csr_matrix
    actuator: np.ndarray

    @property
    def n_elements(self) -> int:
        return self.mesh.n_elements

    @property
    def n_dof(self) -> int:
        return self.actuator.size


def _scatter(values: np.ndarray, first: np.ndarray, n_full: int) -> sp.csr_matrix:
    """Sum per-element 4x4 blocks (first basis index ``first``) into the full matrix."""
    idx = first[:, None] + np.arange(4)[None, :]
    rows = np.broadcast_to(idx[:, :, None], values.shape).ravel()
    cols = np.broadcast_to(idx[:, None, :], values.shape).ravel()
    return sp.coo_matrix((values.ravel(), (rows, cols)), shape=(n_full, n_full)).tocsr()


def basis_at(mesh: Mesh, x_m, derivative: int = 0) -> sp.csr_matrix:
    """Pinned basis functions (or a derivative) at points: (n_points, n_dof) sparse matrix.

    At a double knot the first derivative is continuous but the second is not; it is taken from
    the element to the right of the point.
    """
    x = np.atleast_1d(np.asarray(x_m, dtype=float))
    if np.any((x < 0) | (x > mesh.length_m)) or not np.all(np.isfinite(x)):
        raise ValueError(f"x must lie on the strip 0 .. {mesh.length_m} m, got {x}")
    span = mesh.span_of_element(mesh.element_of(x))
    d = basis_derivatives(x, span, mesh.knots, derivative)[derivative]
    rows = np.repeat(np.arange(x.size), 4)
    cols = ((span - 3)[:, None] + np.arange(4)).ravel()
    full = sp.coo_matrix((d.ravel(), (rows, cols)), shape=(x.size, mesh.n_basis)).tocsr()
    return full[:, 1:-1]


def assemble(design: StripDesign, n_elements: int) -> StripMatrices:
    """Assemble M2, K, M1, K1 and b for ``n_elements`` uniform cubic B-spline elements."""
    if int(n_elements) != n_elements or n_elements < 4:
        raise ValueError(f"n_elements must be an integer >= 4, got {n_elements!r}")
    n_elements = int(n_elements)
    L = design.length_m
    mesh = build_mesh(L, n_elements, design.section_breaks_m())
    a, b = mesh.breakpoints_m[:-1], mesh.breakpoints_m[1:]
    elems = np.arange(mesh.n_elements)
    span = mesh.span_of_element(elems)
    half = 0.5 * (b - a)
    xq = (0.5 * (a + b))[:, None] + half[:, None] * _GAUSS_X[None, :]
    wq = half[:, None] * _GAUSS_W[None, :]
    # coefficients from each element's midpoint: the side of a jump is never ambiguous
    coef = design.coefficients(0.5 * (a + b))
    sq = np.repeat(span, _GAUSS_X.size)
    ders = basis_derivatives(xq.ravel(), sq, mesh.knots, 2).reshape(3, a.size, _GAUSS_X.size, 4)
    N0, N1, N2 = ders[0], ders[1], ders[2]
    first = span - 3

    def block(f, g, weight):
        return np.einsum("sq,sqi,sqj->sij", wq * weight[:, None], f, g)

    ones = np.ones(a.size)
    n_full = mesh.n_basis
    M1 = _scatter(block(N0, N0, ones), first, n_full)
    M2 = _scatter(block(N0, N0, coef["rhoA"]), first, n_full)
    K_bend = _scatter(block(N2, N2, coef["EI"]), first, n_full)
    K_tens = _scatter(block(N1, N1, np.full(a.size, design.tension_N)), first, n_full)
    K1 = _scatter(block(N2, N2, coef["betaI"]), first, n_full)
    inner = slice(1, n_full - 1)

    def reduce(m):
        return m[inner, inner].tocsr()

    actuator = np.zeros(n_full - 2)
    if design.patch is not None and design.patch.actuator_scale != 0.0:
        p = design.patch
        edges = np.array([p.leading_edge_m, p.trailing_edge_m])
        slope = basis_at(mesh, edges, derivative=1).toarray()
        actuator = p.moment_per_volt_Nm_per_V * (slope[1] - slope[0])
    M1r, K1r = reduce(M1), reduce(K1)
    return StripMatrices(
        mesh=mesh, mass=reduce(M2), stiffness=reduce(K_bend + K_tens),
        air_mass=M1r, kelvin_voigt=K1r, damping=(design.air_damping_Ns_m2 * M1r + K1r).tocsr(),
        actuator=actuator,
    )
