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

from labstand.model import banded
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


def basis_values(mesh: Mesh, x_m, derivative: int = 0) -> np.ndarray:
    """Pinned basis functions (or a derivative) at points: dense (n_points, n_dof) array.

    At a double knot the first derivative is continuous but the second is not; it is taken from
    the element to the right of the point.
    """
    x = np.atleast_1d(np.asarray(x_m, dtype=float))
    if np.any((x < 0) | (x > mesh.length_m)) or not np.all(np.isfinite(x)):
        raise ValueError(f"x must lie on the strip 0 .. {mesh.length_m} m, got {x}")
    span = mesh.span_of_element(mesh.element_of(x))
    d = basis_derivatives(x, span, mesh.knots, derivative)[derivative]
    full = np.zeros((x.size, mesh.n_basis))
    cols = (span - 3)[:, None] + np.arange(4)
    full[np.repeat(np.arange(x.size), 4), cols.ravel()] = d.ravel()
    return full[:, 1:-1]


def basis_at(mesh: Mesh, x_m, derivative: int = 0) -> sp.csr_matrix:
    """:func:`basis_values` as a sparse (n_points, n_dof) matrix."""
    return sp.csr_matrix(basis_values(mesh, x_m, derivative))


@dataclass(frozen=True)
class StripParts:
    """The assembled matrices split by what scales them, in band storage over the pinned basis.

    Every matrix is ``(2u + 1, n_dof)`` LAPACK band storage (:mod:`labstand.model.banded`). What
    multiplies each part is a design value, so the derivative of the model with respect to a
    design value is a part (model updating uses that: :mod:`labstand.fit.parameters`).

    ``air`` M1 [m]; ``mass_strip``, ``mass_patch`` the bare strip's and the patch's share of M2 [kg];
    ``bending_strip``, ``bending_patch`` of the bending stiffness [N/m]; ``tension_unit`` the
    tension stiffness per newton, int phi_i' phi_j' [1/m]; ``kv_strip``, ``kv_patch`` of K1 [N s/m];
    ``actuator`` b [N/V]; ``tension_N`` and ``air_damping_Ns_m2`` the factors of ``tension_unit`` and
    ``air``.
    """

    mesh: Mesh
    air: np.ndarray
    mass_strip: np.ndarray
    mass_patch: np.ndarray
    bending_strip: np.ndarray
    bending_patch: np.ndarray
    tension_unit: np.ndarray
    kv_strip: np.ndarray
    kv_patch: np.ndarray
    actuator: np.ndarray
    tension_N: float
    air_damping_Ns_m2: float

    @property
    def n_dof(self) -> int:
        return self.actuator.size

    @property
    def half_bandwidth(self) -> int:
        return (self.air.shape[0] - 1) // 2

    @property
    def mass(self) -> np.ndarray:
        return self.mass_strip + self.mass_patch

    @property
    def stiffness(self) -> np.ndarray:
        return self.bending_strip + self.bending_patch + self.tension_N * self.tension_unit

    @property
    def kelvin_voigt(self) -> np.ndarray:
        return self.kv_strip + self.kv_patch

    @property
    def damping(self) -> np.ndarray:
        return self.air_damping_Ns_m2 * self.air + self.kelvin_voigt


#: Half bandwidth of the assembled matrices: a cubic B-spline overlaps its three neighbours (a
#: double knot shortens supports, never lengthens them).
HALF_BANDWIDTH = 3


def assemble_parts(design: StripDesign, n_elements: int) -> StripParts:
    """Assemble the parts of M2, K, M1, K1 and b for ``n_elements`` cubic B-spline elements."""
    if int(n_elements) != n_elements or n_elements < 4:
        raise ValueError(f"n_elements must be an integer >= 4, got {n_elements!r}")
    n_elements = int(n_elements)
    mesh = build_mesh(design.length_m, n_elements, design.section_breaks_m())
    a, b = mesh.breakpoints_m[:-1], mesh.breakpoints_m[1:]
    span = mesh.span_of_element(np.arange(mesh.n_elements))
    half = 0.5 * (b - a)
    xq = (0.5 * (a + b))[:, None] + half[:, None] * _GAUSS_X[None, :]
    wq = half[:, None] * _GAUSS_W[None, :]
    # coefficients from each element's midpoint: the side of a jump is never ambiguous; the patch's
    # share is what the patch adds to the bare strip there
    mid = 0.5 * (a + b)
    total = design.coefficients(mid)
    bare = design.without_patch().coefficients(mid)
    sq = np.repeat(span, _GAUSS_X.size)
    ders = basis_derivatives(xq.ravel(), sq, mesh.knots, 2).reshape(3, a.size, _GAUSS_X.size, 4)
    N0, N1, N2 = ders[0], ders[1], ders[2]
    n = mesh.n_basis - 2
    first = span - 3 - 1  # first reduced index: the pinned basis drops the first full function
    scatter = banded.ElementScatter(first, n, HALF_BANDWIDTH)

    def parts(f, *weights):
        """Band matrices of int w phi_i^(d) phi_j^(d) for each weight w, with f the d-th derivatives."""
        products = (f[:, :, :, None] * f[:, :, None, :]).reshape(a.size, _GAUSS_X.size, 16)
        w = np.stack([wq * weight[:, None] for weight in weights], axis=1)  # (element, weight, gauss)
        blocks = np.matmul(w, products).reshape(a.size, len(weights), 4, 4)
        return [scatter.band(blocks[:, k]) for k in range(len(weights))]

    actuator = np.zeros(n)
    if design.patch is not None and design.patch.actuator_scale != 0.0:
        p = design.patch
        slope = basis_values(mesh, np.array([p.leading_edge_m, p.trailing_edge_m]), derivative=1)
        actuator = p.moment_per_volt_Nm_per_V * (slope[1] - slope[0])
    ones = np.ones(a.size)
    air, mass_strip, mass_patch = parts(N0, ones, bare["rhoA"], total["rhoA"] - bare["rhoA"])
    (tension_unit,) = parts(N1, ones)
    bending_strip, bending_patch, kv_strip, kv_patch = parts(
        N2, bare["EI"], total["EI"] - bare["EI"], bare["betaI"], total["betaI"] - bare["betaI"])
    return StripParts(
        mesh=mesh, air=air, mass_strip=mass_strip, mass_patch=mass_patch, bending_strip=bending_strip,
        bending_patch=bending_patch, tension_unit=tension_unit, kv_strip=kv_strip, kv_patch=kv_patch,
        actuator=actuator, tension_N=float(design.tension_N), air_damping_Ns_m2=float(design.air_damping_Ns_m2))


def assemble(design: StripDesign, n_elements: int) -> StripMatrices:
    """Assemble M2, K, M1, K1 and b for ``n_elements`` cubic B-spline elements (sparse)."""
    parts = assemble_parts(design, n_elements)
    kelvin_voigt = banded.to_sparse(parts.kelvin_voigt)
    air = banded.to_sparse(parts.air)
    return StripMatrices(
        mesh=parts.mesh, mass=banded.to_sparse(parts.mass), stiffness=banded.to_sparse(parts.stiffness),
        air_mass=air, kelvin_voigt=kelvin_voigt, damping=(parts.air_damping_Ns_m2 * air + kelvin_voigt).tocsr(),
        actuator=parts.actuator,
    )
