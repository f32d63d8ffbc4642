"""Galerkin assembly of the strip's matrices in the paper's weak form (Eqs. 10, 17, 21), plus the air.

    M1 = [int phi_i phi_j]           (the paper's viscous term acts on it: gamma M1)
    M2 = [int rhoA phi_i phi_j]      (the strip's and the patch's own mass)
    K  = [int EI phi_i'' phi_j''] + [int T phi_i' phi_j']   (the paper's A22 - A11 with P = -T)
    K1 = [int betaI phi_i'' phi_j''] (Kelvin-Voigt)
    b  = kappa (phi_j'(x_b) - phi_j'(x_a))  (Eq. 21 for b(x) = kappa on the patch, per PZT volt)
    M_air, C_air                     (the air's added mass and damping, labstand.model.air)

    mass = M2 + M_air,  damping = gamma M1 + K1 + C_air

The patch edges are element break points (double knots, see bspline.py), so every integral of the
piecewise-constant coefficients is exact with 4 Gauss points (the mass integrand has degree 6). The air
operator is diagonal in the sine functions sin(k_n x): ``m_inf M1`` (banded) plus a rank-AIR_SINE_TERMS
part, kept factored (:class:`AirOperator`) so that solvers can treat it as a low-rank update.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from labstand.model.air import AIR_SINE_TERMS, AirLoad, air_load
from labstand.model import banded
from labstand.model.bspline import Mesh, basis_derivatives, build_mesh
from labstand.model.design import StripDesign

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(4)
#: Gauss points per element for the sine projections (sin(k_64 x) turns ~0.8 rad over an element).
_SINE_GAUSS = 8


@dataclass(frozen=True, eq=False)
class AirOperator:
    """The air's added mass and damping on the FE basis, factored.

    ``M_air = mass_local_kg_m M1 + G^T diag(mass_weights) G`` (and the same for the damping), with
    ``G[n, j] = int phi_j sin(k_n x) dx`` and weights (2/L)(m_n - m_inf): exact for the first sine
    terms, m_inf = m at the last of them for every shorter wave (far above the band).

    Attributes
    ----------
    load : AirLoad
        m_n, c_n [kg/m, N s/m^2] at the wavenumbers k_n = n pi / L, and the frequencies they were taken at.
    sine_projection : (n_s, n_dof) G [m]
    mass_local_kg_m, damping_local_Ns_m2 : m_inf, c_inf
    """

    load: AirLoad
    sine_projection: np.ndarray
    mass_local_kg_m: float
    damping_local_Ns_m2: float
    length_m: float

    @property
    def mass_weights(self) -> np.ndarray:
        return (2.0 / self.length_m) * (self.load.added_mass_kg_m - self.mass_local_kg_m)

    @property
    def damping_weights(self) -> np.ndarray:
        return (2.0 / self.length_m) * (self.load.damping_Ns_m2 - self.damping_local_Ns_m2)

    def _matrix(self, local: float, weights: np.ndarray, M1: sp.spmatrix) -> np.ndarray:
        G = self.sine_projection
        return local * M1.toarray() + (G.T * weights) @ G

    def mass_matrix(self, M1: sp.spmatrix) -> np.ndarray:
        """M_air [kg] (dense)."""
        return self._matrix(self.mass_local_kg_m, self.mass_weights, M1)

    def damping_matrix(self, M1: sp.spmatrix) -> np.ndarray:
        """C_air [N s/m] (dense)."""
        return self._matrix(self.damping_local_Ns_m2, self.damping_weights, M1)


_SINE_CACHE: OrderedDict[bytes, np.ndarray] = OrderedDict()
_SINE_CACHE_SIZE = 16


def sine_projection(mesh: Mesh, n_terms: int) -> np.ndarray:
    """G[n, j] = int_0^L phi_j sin(n pi x / L) dx, (n_terms, n_dof), by Gauss quadrature per element.

    It depends on the mesh only (a fit moving the tension or the damping keeps it): kept per mesh.
    """
    key = mesh.breakpoints_m.tobytes() + mesh.knots.tobytes() + n_terms.to_bytes(4, "little")
    G = _SINE_CACHE.get(key)
    if G is None:
        gx, gw = np.polynomial.legendre.leggauss(_SINE_GAUSS)
        a, b = mesh.breakpoints_m[:-1], mesh.breakpoints_m[1:]
        half = 0.5 * (b - a)
        x = ((0.5 * (a + b))[:, None] + half[:, None] * gx[None, :]).ravel()
        w = (half[:, None] * gw[None, :]).ravel()
        k = np.arange(1, n_terms + 1) * np.pi / mesh.length_m
        # dense: the sparse product costs 2.2 ms a mesh against 0.9 ms, and a fit moving the patch meets a new
        # mesh at every finite-difference side
        G = (np.sin(np.outer(x, k)) * w[:, None]).T @ basis_values(mesh, x)
        G.flags.writeable = False
        _SINE_CACHE[key] = G
        while len(_SINE_CACHE) > _SINE_CACHE_SIZE:
            _SINE_CACHE.popitem(last=False)
    else:
        _SINE_CACHE.move_to_end(key)
    return G


def air_operator(design: StripDesign, mesh: Mesh, n_terms: int = AIR_SINE_TERMS) -> AirOperator | None:
    """The air on this mesh, or None in a vacuum (``design.air_density_kg_m3 == 0``)."""
    if design.air_density_kg_m3 == 0.0:
        return None
    L = design.length_m
    k = np.arange(1, n_terms + 1) * np.pi / L
    G = sine_projection(mesh, n_terms)
    load = air_load(density_kg_m3=design.air_density_kg_m3, viscosity_Pa_s=design.air_viscosity_Pa_s,
                    width_m=design.width_m, mass_per_length_kg_m=design.mass_per_length_kg_m,
                    tension_N=design.tension_N, bending_stiffness_Nm2=design.bending_stiffness_Nm2,
                    wavenumbers_1_m=k)
    return AirOperator(load=load, sine_projection=G, mass_local_kg_m=float(load.added_mass_kg_m[-1]),
                       damping_local_Ns_m2=float(load.damping_Ns_m2[-1]), length_m=L)


#: Relative tension step of the air's tension derivatives (central differences of :func:`air_operator`).
_AIR_TENSION_STEP = 1e-3


def air_tension_derivative(design: StripDesign, mesh: Mesh, order: int = 1
                           ) -> tuple[float, float, np.ndarray, np.ndarray] | None:
    """d/dT (``order`` 1) or d^2/dT^2 (2) of the air's (m_inf, c_inf, mass weights, damping weights) [per N, N^2].

    None in a vacuum. The air's Reynolds numbers are taken at the bare strip's wave frequencies, which
    move with the tension (weakly: the viscous part is ~6 % of the load, c ~ T^1/4). Central differences
    of the 24-term load at 0.1 % of the tension: truncation ~1e-6 relative, rounding below it.
    """
    if design.air_density_kg_m3 == 0.0:
        return None
    h = _AIR_TENSION_STEP * design.tension_N
    up = air_operator(design.with_tension(design.tension_N + h), mesh)
    down = air_operator(design.with_tension(design.tension_N - h), mesh)
    values = [(a.mass_local_kg_m, a.damping_local_Ns_m2, a.mass_weights, a.damping_weights) for a in (up, down)]
    if order == 1:
        return tuple((u - d) / (2 * h) for u, d in zip(*values))
    mid = air_operator(design, mesh)
    centre = (mid.mass_local_kg_m, mid.damping_local_Ns_m2, mid.mass_weights, mid.damping_weights)
    return tuple((u - 2 * c + d) / (h * h) for u, c, d in zip(values[0], centre, values[1]))


@dataclass(frozen=True)
class StripMatrices:
    """Assembled matrices on the pinned-pinned basis (n_dof = n_elements + 1).

    ``mass`` is M2 + M_air [kg], ``stiffness`` K [N/m], ``air_mass`` M1 [m] (the unit-weight mass the
    paper's gamma acts on), ``kelvin_voigt`` K1 [N s/m], ``damping`` = gamma M1 + K1 + C_air [N s/m],
    ``actuator`` b [N/V] (per volt at the PZT). ``structural_mass`` is M2 alone and ``air`` the air's
    factored operator (None in a vacuum); with air, ``mass`` and ``damping`` are dense (kept as CSR).
    """

    mesh: Mesh
    mass: sp.csr_matrix
    stiffness: sp.csr_matrix
    air_mass: sp.csr_matrix
    kelvin_voigt: sp.csr_matrix
    damping: sp.csr_matrix
    actuator: np.ndarray
    structural_mass: sp.csr_matrix | None = None
    air: AirOperator | None = None
    viscous_gamma_Ns_m2: float = 0.0

    def banded_parts(self) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """Mass and damping without the air's low-rank part (banded), for solvers that add it back."""
        if self.air is None:
            return self.mass, self.damping
        M2 = self.structural_mass if self.structural_mass is not None else self.mass
        M = (M2 + self.air.mass_local_kg_m * self.air_mass).tocsr()
        C = ((self.viscous_gamma_Ns_m2 + self.air.damping_local_Ns_m2) * self.air_mass + self.kelvin_voigt).tocsr()
        return M, C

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
    ``actuator`` b [N/V]; ``lead_wire_unit`` phi_i(x_w) phi_j(x_w) at the lead wires' point x_w [-]
    (zero without a patch); ``tension_N``, ``air_damping_Ns_m2`` and ``lead_wire_stiffness_N_m`` the
    factors of ``tension_unit``, ``air`` and ``lead_wire_unit``. ``air_operator`` is the surrounding
    air's added mass and damping (factored, see :class:`AirOperator`; None in a vacuum): ``mass`` and
    ``damping`` leave it out, and it depends on the design through the tension only (the bare strip's wave frequencies set its Reynolds numbers).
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
    air_operator: AirOperator | None = None
    lead_wire_unit: np.ndarray | None = None
    lead_wire_stiffness_N_m: float = 0.0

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
        K = self.bending_strip + self.bending_patch + self.tension_N * self.tension_unit
        if self.lead_wire_stiffness_N_m and self.lead_wire_unit is not None:
            K = K + self.lead_wire_stiffness_N_m * self.lead_wire_unit
        return K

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
    band_shape = (2 * HALF_BANDWIDTH + 1, n)
    lead_wire_unit, lead_wire_N_m = np.zeros(band_shape), 0.0
    if design.patch is not None:
        lead_wire_unit = point_spring_band(mesh, design.patch.lead_wire_x_m, band_shape)
        lead_wire_N_m = float(design.patch.lead_wire_stiffness_N_m)
    ones = np.ones(a.size)
    air, mass_strip, mass_patch = parts(N0, ones, bare["rhoA"], total["rhoA"] - bare["rhoA"])
    (tension_unit,) = parts(N1, ones)
    bending_strip, bending_patch, kv_strip, kv_patch = parts(
        N2, bare["EI"], total["EI"] - bare["EI"], bare["betaI"], total["betaI"] - bare["betaI"])
    return StripParts(
        mesh=mesh, air=air, mass_strip=mass_strip, mass_patch=mass_patch, bending_strip=bending_strip,
        bending_patch=bending_patch, tension_unit=tension_unit, kv_strip=kv_strip, kv_patch=kv_patch,
        actuator=actuator, tension_N=float(design.tension_N), air_damping_Ns_m2=float(design.air_damping_Ns_m2),
        air_operator=air_operator(design, mesh), lead_wire_unit=lead_wire_unit,
        lead_wire_stiffness_N_m=lead_wire_N_m)


def point_spring_band(mesh: Mesh, x_m: float, shape: tuple[int, int]) -> np.ndarray:
    """phi_i(x) phi_j(x) in band storage of ``shape``: a unit transverse spring at ``x_m`` [-]."""
    row = basis_values(mesh, np.array([float(x_m)]))[0]
    nz = np.flatnonzero(row)
    u = (shape[0] - 1) // 2
    band = np.zeros(shape)
    for i in nz:
        for j in nz:
            band[u + i - j, j] += row[i] * row[j]
    return band


def assemble(design: StripDesign, n_elements: int) -> StripMatrices:
    """Assemble M2, K, M1, K1 and b for ``n_elements`` cubic B-spline elements (sparse)."""
    parts = assemble_parts(design, n_elements)
    M1 = banded.to_sparse(parts.air)
    K1 = banded.to_sparse(parts.kelvin_voigt)
    M2 = banded.to_sparse(parts.mass)
    viscous = (parts.air_damping_Ns_m2 * M1 + K1).tocsr()
    air = parts.air_operator
    if air is None:
        mass, damping = M2, viscous
    else:
        mass = sp.csr_matrix(M2.toarray() + air.mass_matrix(M1))
        damping = sp.csr_matrix(viscous.toarray() + air.damping_matrix(M1))
    return StripMatrices(
        mesh=parts.mesh, mass=mass, stiffness=banded.to_sparse(parts.stiffness), air_mass=M1, kelvin_voigt=K1,
        damping=damping, actuator=parts.actuator, structural_mass=M2, air=air,
        viscous_gamma_Ns_m2=parts.air_damping_Ns_m2,
    )
