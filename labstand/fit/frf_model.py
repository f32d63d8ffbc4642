"""The model FRFs a fit compares with the measurement, with their exact Jacobian, at low cost.

For the free parameters of a :class:`~labstand.fit.parameters.ParameterVector` at a search vector
``theta``, :meth:`FrfModel.evaluate` returns the model FRF at every measurement point and fit line,
and its derivatives with respect to ``theta``. Each point may have its own tension (the block's
tension plus an offset from the point's load-cell readings).

How, for displacement per PZT volt ``G_i(s)`` at point i (the FRF is ``gain * s^power * G``):

    G_i(s) = sum_{k kept} m_ik(s) + R_i(s),   m_ik(s) = r_ik / (s - lam_k) + conj(r_ik) / (s - conj(lam_k))

- **kept modes**: the complex modes below twice the top fit frequency, followed from one ``theta``
  to the next by Newton's method (no eigen-decomposition of the full matrices in the loop), with
  residues ``r_ik = (phi_i^T psi_k)(psi_k^T b)`` and their derivatives by Nelson's method
  (:mod:`labstand.model.sensitivity`);
- **remainder** ``R_i`` of all other modes: their poles lie far outside the band, so ``R_i`` is
  smooth there; it is computed exactly (direct solve minus the kept modes) at ``n_nodes`` Chebyshev
  frequencies and interpolated (barycentric), which converges geometrically: with the first left-out
  mode at twice the band's top the error is ~1e-9 with 16 nodes. Its derivatives come the same way,
  one band factorization per node serving every parameter.
- **a point's own tension** ``T + delta_i``: the kept modes move with their second-order Taylor
  series in tension (``lam_TT = -2 psi_T^T K_T psi``, exact for the normalised modes), the residues
  and the remainder with their first-order one. For |delta| = 2 % of T the FRF error is ~1e-4 of a
  resonance peak, far below the noise; the cost does not grow with the number of tensions.

- **air** (the design's ``air_density_kg_m3``, 1.2 by default, as in the model and the simulated
  truth): the same operator as :class:`~labstand.model.StripModel` (:func:`labstand.model.assembly.air_operator`,
  added mass and damping per sine wavenumber from :mod:`labstand.model.air`), a rank-24 update of the
  band matrices that every band LU here solves through the Woodbury identity
  (:class:`~labstand.model.sensitivity.QuadraticLU`). It depends on no fitted parameter but the
  tension (its Reynolds numbers are the bare strip's wave frequencies'): its first tension derivative
  enters ``tension_N``'s Jacobian, its second the eigenvalues' series in a point's own tension, and the
  extreme offsets get the air at their own tension. The patch position's numerical derivative moves
  the air's projection with the mesh. In a vacuum (density 0) none of this is there.

Derivatives use, at a point's own tension, the block tension's eigenvalue and residue derivatives
(only ``lam_T`` is carried to second order), so the Jacobian of an offset point is right to
O(delta/T); without offsets it is exact.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass, replace

import numpy as np

from labstand.fit.parameters import ParameterVector, tension_derivative as model_tension_derivative
from labstand.model.assembly import StripParts, air_operator, assemble_parts, basis_values
from labstand.model.design import StripDesign
from labstand.model.sensitivity import (BandModel, ModelDerivative, direct_frf, mode_sensitivities,
                                        refine_modes)
from labstand.model.strip import StripModel

log = logging.getLogger(__name__)

_RESPONSE_POWER = {"displacement": 0, "velocity": 1, "acceleration": 2}
#: Chebyshev nodes of the remainder (see the module docstring).
DEFAULT_NODES = 16
#: Modes up to this multiple of the top fit frequency are kept as modes.
KEPT_MODES_FACTOR = 2.0
#: Step of the numerical derivative of the assembly for a parameter that moves the mesh [m].
MESH_STEP_M = 1e-7
#: Offsets beyond this fraction of the tension get modes solved exactly at the extremes: below it
#: the Taylor series' error, ~(delta/T)^2 of a peak, is under 3e-5.
EXACT_OFFSET_FRACTION = 0.005
#: A followed mode must keep this MAC with its previous shape, else the modes are solved afresh.
MIN_TRACKING_MAC = 0.9
#: Assembled designs an FrfModel keeps (an evaluation and its finite-difference sides are three).
ASSEMBLIES_KEPT = 9


def _band_model(parts: StripParts) -> BandModel:
    return BandModel.from_parts(parts)


def chebyshev_interpolation(nodes: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(n_x, n_nodes) matrix taking values at first-kind Chebyshev ``nodes`` to ``x`` (barycentric)."""
    n = nodes.size
    j = np.arange(n)
    weights = (-1.0) ** j * np.sin((2 * j + 1) * np.pi / (2 * n))
    diff = x[:, None] - nodes[None, :]
    exact = diff == 0
    diff[exact] = 1.0
    terms = weights[None, :] / diff
    P = terms / terms.sum(axis=1, keepdims=True)
    rows = exact.any(axis=1)
    P[rows] = exact[rows].astype(float)
    return P


def chebyshev_nodes(lo: float, hi: float, n: int) -> np.ndarray:
    j = np.arange(n)
    return 0.5 * (lo + hi) + 0.5 * (hi - lo) * np.cos((2 * j + 1) * np.pi / (2 * n))


@dataclass(frozen=True)
class ModelFrf:
    """One evaluation of :class:`FrfModel`.

    Attributes
    ----------
    H : (n_points, n_lines) complex model FRF
    jacobian : (n_points, n_lines, n_free) dH/dtheta, or None
    tension_derivative : (n_points, n_lines) dH/dT_i of each point's own tension [per N], or None
    eigenvalues : (n_kept,) complex eigenvalues at the block tension [1/s]
    eigenvalue_jacobian : (n_kept, n_free) d lam / d theta
    """

    H: np.ndarray
    jacobian: np.ndarray | None
    tension_derivative: np.ndarray | None
    eigenvalues: np.ndarray
    eigenvalue_jacobian: np.ndarray


class FrfModel:
    """Model FRFs and their Jacobian for one fit (see the module docstring).

    Parameters
    ----------
    vec : the free parameters and the design they act on
    x_m : (n_points,) measurement positions [m]
    f_Hz : (n_lines,) fit lines [Hz], > 0
    n_elements : elements of the FE model
    input_scale : PZT volts per volt of the FRF's reference (the amplifier gain for amplifier volts)
    response : 'displacement', 'velocity' or 'acceleration'
    n_kept : modes treated as modes (default: all below twice the top line, and at least 3)
    n_nodes : Chebyshev nodes of the remainder
    """

    def __init__(self, vec: ParameterVector, x_m, f_Hz, *, n_elements: int, input_scale: float = 1.0,
                 response: str = "velocity", n_kept: int | None = None, n_nodes: int = DEFAULT_NODES) -> None:
        if response not in _RESPONSE_POWER:
            raise ValueError(f"response must be one of {sorted(_RESPONSE_POWER)}, got {response!r}")
        self.vec = vec
        self.x = np.asarray(x_m, dtype=float)
        self.f = np.asarray(f_Hz, dtype=float)
        self.n_elements = int(n_elements)
        self.power = _RESPONSE_POWER[response]
        self.input_scale = float(input_scale)
        lo, hi = float(self.f.min()), float(self.f.max())
        margin = 1e-6 * (hi - lo) + 1e-9
        self.nodes_Hz = chebyshev_nodes(lo - margin, hi + margin, int(n_nodes))
        self._P = chebyshev_interpolation(self.nodes_Hz, self.f)
        self.s = 2j * np.pi * self.f
        self._s_nodes = 2j * np.pi * self.nodes_Hz
        self._out = self.input_scale * self.s ** self.power
        self._requested_kept = n_kept
        self.n_kept: int | None = None
        self._modes: tuple[np.ndarray, np.ndarray] | None = None  # followed (lam, psi)
        self._last_theta: np.ndarray | None = None
        self._assemblies: OrderedDict[StripDesign, tuple[StripParts, BandModel, np.ndarray]] = OrderedDict()
        self._last_dlam: np.ndarray | None = None
        self._last_dpsi: np.ndarray | None = None
        self.n_evaluations = 0
        self.n_mode_restarts = 0

    def _assembled(self, design: StripDesign) -> tuple[StripParts, BandModel, np.ndarray]:
        """(parts, band model, basis at the points) of a design; the last few are kept (a fit asks for the
        same design again: modes then FRFs at one point of the search, the finite-difference sides)."""
        hit = self._assemblies.get(design)
        if hit is None:
            parts = assemble_parts(design, self.n_elements)
            hit = (parts, _band_model(parts), basis_values(parts.mesh, self.x))
            self._assemblies[design] = hit
            while len(self._assemblies) > ASSEMBLIES_KEPT:
                self._assemblies.popitem(last=False)
        else:
            self._assemblies.move_to_end(design)
        return hit

    # -- modes --------------------------------------------------------------------------------
    def _fresh_modes(self, design, model: BandModel) -> tuple[np.ndarray, np.ndarray]:
        """Complex modes from scratch (a reduced eigen-solve, then Newton on the full matrices)."""
        strip = StripModel(design, self.n_elements)
        n_red = min(max(30, (self.n_kept or 0) + 8), strip.n_dof - 2)
        lam, vecs = strip._reduced_complex_modes(n_red)
        if self.n_kept is None:
            top = 2 * np.pi * KEPT_MODES_FACTOR * self.f.max()
            count = int(np.sum(np.abs(lam) < top))
            self.n_kept = int(self._requested_kept or min(max(count, 3), lam.size))
        lam, psi, ok = refine_modes(model, lam[:self.n_kept], vecs[:, :self.n_kept])
        if not ok:
            log.warning("complex modes did not converge to 1e-13 from the reduced model")
        return lam, psi

    def _follow_modes(self, design, model: BandModel, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._modes is None:
            return self._fresh_modes(design, model)
        lam0, psi0 = self._modes
        if self._last_theta is not None and self._last_dlam is not None and self._last_dlam.shape[1] >= theta.size:
            step = theta - self._last_theta
            lam0 = lam0 + self._last_dlam[:, :theta.size] @ step
            psi0 = psi0 + self._last_dpsi[:, :, :theta.size] @ step
        lam, psi, ok = refine_modes(model, lam0, psi0)
        prev = self._modes[1]
        mac = np.abs(np.sum(prev.conj() * psi, axis=0)) ** 2 / (
            np.sum(np.abs(prev) ** 2, axis=0) * np.sum(np.abs(psi) ** 2, axis=0))
        order_ok = np.all(np.diff(np.abs(lam)) > 0) and np.all(lam.imag > 0)
        if not (ok and order_ok and np.all(mac >= MIN_TRACKING_MAC)):
            self.n_mode_restarts += 1
            log.debug("mode following lost its modes (MAC %s); solving afresh", np.round(mac, 3))
            lam, psi = self._fresh_modes(design, model)
        return lam, psi

    # -- derivatives of the matrices -------------------------------------------------------------
    def _derivatives(self, design, parts: StripParts, theta: np.ndarray) -> list[ModelDerivative]:
        out = []
        for k, p in enumerate(self.vec.params):
            if p.derivative is not None:
                out.append(p.derivative(design, parts))
                continue
            out.append(self._numeric_derivative(theta, k))
        return out

    def _numeric_derivative(self, theta: np.ndarray, k: int) -> ModelDerivative:
        """Central difference of the whole assembly (one-sided at a bound) for a mesh-moving parameter."""
        p = self.vec.params[k]
        h = (MESH_STEP_M / p.scale) if not p.log else 1e-7
        lo, hi = self.vec.bounds_vector()
        up, down = min(theta[k] + h, hi[k]), max(theta[k] - h, lo[k])
        sides = []
        for value in (up, down):
            th = theta.copy()
            th[k] = value
            _, model, basis = self._assembled(self.vec.design(th))
            sides.append((model, basis))
        (pu, bu), (pd, bd) = sides
        width = up - down
        air = {}
        if pu.air_projection is not None:
            # the air's projection on the basis moves with the mesh; its weights with the design
            air = dict(air_projection=(pu.air_projection - pd.air_projection) / width,
                       air_mass_weights=(pu.air_mass_weights - pd.air_mass_weights) / width,
                       air_damping_weights=(pu.air_damping_weights - pd.air_damping_weights) / width)
        return ModelDerivative(mass=(pu.mass - pd.mass) / width, damping=(pu.damping - pd.damping) / width,
                               stiffness=(pu.stiffness - pd.stiffness) / width,
                               actuator=(pu.actuator - pd.actuator) / width, basis=(bu - bd) / width, **air)

    # -- evaluation ---------------------------------------------------------------------------
    def evaluate(self, theta, tension_offsets_N=None, *, jacobian: bool = True,
                 tension_derivative: bool = False) -> ModelFrf:
        """Model FRFs (and derivatives) at ``theta``.

        Parameters
        ----------
        theta : (n_free,) search vector
        tension_offsets_N : (n_points,) each point's tension minus the block's [N], or None (all 0)
        jacobian : also return dH/dtheta
        tension_derivative : also return dH/dT_i of each point's own tension (for a fitted drift)
        """
        theta = np.asarray(theta, dtype=float)
        design = self.vec.design(theta)
        parts, model, basis = self._assembled(design)
        delta = np.zeros(self.x.size) if tension_offsets_N is None else np.asarray(tension_offsets_N, float)
        per_point = bool(np.any(delta != 0.0))
        want_T = per_point or tension_derivative
        n_free = theta.size
        derivs = self._derivatives(design, parts, theta) if jacobian else []
        if want_T:
            per_N = model_tension_derivative(design, parts)
            derivs = derivs + [per_N]
        lam, psi = self._follow_modes(design, model, theta)
        dlam, dpsi = mode_sensitivities(model, lam, psi, derivs)
        self._modes, self._last_theta = (lam, psi), theta.copy()
        self._last_dlam, self._last_dpsi = dlam, dpsi
        self.n_evaluations += 1

        # residues and their derivatives at the points
        b = model.actuator
        a = basis @ psi                                    # (n_x, K)
        cb = psi.T @ b                                     # (K,)
        r = a * cb
        n_dir = len(derivs)
        dr = np.empty(r.shape + (n_dir,), complex)
        for i, der in enumerate(derivs):
            da = basis @ dpsi[:, :, i]
            if der.basis is not None:
                da = da + der.basis @ psi
            dcb = dpsi[:, :, i].T @ b
            if der.actuator is not None:
                dcb = dcb + psi.T @ der.actuator
            dr[:, :, i] = da * cb + a * dcb

        # the remainder at the nodes: direct solves minus the kept modes
        G_nodes, dG_nodes = direct_frf(model, basis, self._s_nodes, derivs)
        pole = 1.0 / (self._s_nodes[:, None] - lam[None, :])            # (N, K)
        pole_c = 1.0 / (self._s_nodes[:, None] - lam.conj()[None, :])
        R = G_nodes - r @ pole.T - r.conj() @ pole_c.T
        drt = np.moveaxis(dr, 2, 1)                                       # (n_x, n_dir, K)
        rdl = r[:, None, :] * dlam.T[None, :, :]                          # (n_x, n_dir, K)
        dR = (np.moveaxis(dG_nodes, 2, 1) - drt @ pole.T - drt.conj() @ pole_c.T
              - rdl @ (pole ** 2).T - rdl.conj() @ (pole_c ** 2).T)       # (n_x, n_dir, N)
        R_lines = R @ self._P.T                                           # (n_x, n_f)
        dR_lines = dR @ self._P.T                                         # (n_x, n_dir, n_f)

        # each point at its own tension
        if want_T:
            iT = n_dir - 1
            dlam_T, dr_T = dlam[:, iT], dr[:, :, iT]
            # lam_TT = -2 psi_T^T T_T psi - lam_T psi^T T_T' psi - psi^T T_TT psi (T_T = lam^2 M_T + lam C_T
            # + K_T; T_TT is the air's alone, K being linear in T)
            second = model_tension_derivative(design, parts, order=2)
            lam_TT = np.array([
                -2.0 * (dpsi[:, k, iT] @ model.derivative_matvec(per_N, l * l, l, 1.0, psi[:, k]))
                - dlam_T[k] * (psi[:, k] @ model.derivative_matvec(per_N, 2.0 * l, 1.0, 0.0, psi[:, k]))
                - (psi[:, k] @ model.derivative_matvec(second, l * l, l, 0.0, psi[:, k])) for k, l in enumerate(lam)])

            def lam_series(d: float) -> np.ndarray:
                return lam + dlam_T * d + 0.5 * lam_TT * d * d

            lam_i, r_i, R_i = self._exact_at_extremes(design, model, parts, basis, psi, dpsi[:, :, iT], lam_series, r,
                                                      dr_T, R, dR[:, iT, :], delta)
            R_lines = R_i @ self._P.T
        else:
            lam_i = np.broadcast_to(lam[None, :], r.shape)
            r_i = r
        # each mode with its conjugate: 2K poles per point
        lam2 = np.concatenate([lam_i, lam_i.conj()], axis=1)              # (n_x, 2K)
        r2 = np.concatenate([r_i, r_i.conj()], axis=1)
        q = 1.0 / (self.s[None, None, :] - lam2[:, :, None])              # (n_x, 2K, n_f)
        G = (r2[:, None, :] @ q)[:, 0] + R_lines
        H = self._out[None, :] * G

        J = None
        dT = None
        if jacobian or (want_T and tension_derivative):
            # d/dp sum [r/(s - lam)] = dr/(s - lam) + r dlam/(s - lam)^2 over the modes and conjugates
            dl = np.broadcast_to(dlam.T[None, :, :], (r.shape[0], n_dir, r.shape[1])).copy()
            if want_T:
                # lam_T itself moves with the point's offset: carry it to the point's tension
                for p, name in enumerate(self.vec.free if jacobian else ()):
                    if name == "tension_N":
                        dl[:, p, :] += self.vec.params[p].scale * lam_TT[None, :] * delta[:, None]
                dl[:, iT, :] += lam_TT[None, :] * delta[:, None]
            dr2 = np.concatenate([drt, drt.conj()], axis=2)                  # (n_x, n_dir, 2K)
            rdl2 = r2[:, None, :] * np.concatenate([dl, dl.conj()], axis=2)
            dG = dr2 @ q + rdl2 @ (q * q) + dR_lines
            dG *= self._out[None, None, :]                                # (n_x, n_dir, n_f)
            if jacobian:
                J = np.moveaxis(dG[:, :n_free, :], 1, 2)
            if want_T and tension_derivative:
                dT = dG[:, iT, :]
        return ModelFrf(H=H, jacobian=J, tension_derivative=dT, eigenvalues=lam,
                        eigenvalue_jacobian=dlam[:, :n_free] if jacobian else np.zeros((lam.size, 0), complex))

    def _exact_at_extremes(self, design, model: BandModel, parts: StripParts, basis: np.ndarray, psi: np.ndarray,
                           dpsi_T: np.ndarray, lam_series, r: np.ndarray, dr_T: np.ndarray,
                           R: np.ndarray, dR_T: np.ndarray,
                           delta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Eigenvalues and residues at each point's tension: Taylor series made exact at the extremes.

        ``lam_series(d)`` is the second-order series of the eigenvalues at offset d, ``r + dr_T d`` the
        first-order one of the residues. The modes are solved (Newton from the series) at the lowest
        and the highest offset, and terms of the next orders are added so that eigenvalues,
        residues and the remainder (``R``, ``dR_T`` at the nodes: exact there by a direct solve)
        match there; between them the error is of the order after.

        Returns
        -------
        lam_i : (n_points, K) eigenvalues at each point's tension
        r_i : (n_points, K) residues at each point's tension
        R_i : (n_points, n_nodes) remainder at each point's tension
        """
        lam_i = np.array([lam_series(d) for d in delta])
        r_i = r + dr_T * delta[:, None]
        R_i = R + dR_T * delta[:, None]
        tension = float(parts.tension_N)
        levels = np.array(sorted({float(d) for d in (delta.min(), delta.max())
                                  if abs(d) > EXACT_OFFSET_FRACTION * tension}))
        if not levels.size:
            return lam_i, r_i, R_i
        lam_miss, r_miss, R_miss = [], [], []
        for d in levels:
            # the air's tension dependence is not linear (c ~ T^1/4: 5e-5 off at 2.4 % by the first-order shift)
            design_d = design.with_tension(parts.tension_N + d)
            shifted = _band_model(replace(parts, tension_N=design_d.tension_N,
                                          air_operator=air_operator(design_d, parts.mesh)))
            lam_d, psi_d, _ = refine_modes(shifted, lam_series(d), psi + d * dpsi_T)
            r_d = (basis @ psi_d) * (psi_d.T @ model.actuator)
            lam_miss.append(lam_d - lam_series(d))
            r_miss.append(r_d - (r + dr_T * d))
            G_d, _ = direct_frf(shifted, basis, self._s_nodes)
            pole = 1.0 / (self._s_nodes[:, None] - lam_d[None, :])
            pole_c = 1.0 / (self._s_nodes[:, None] - lam_d.conj()[None, :])
            R_miss.append(G_d - r_d @ pole.T - r_d.conj() @ pole_c.T - (R + dR_T * d))
        n = levels.size
        # eigenvalues: orders 3 .. 2 + n; residues: orders 2 .. 1 + n, matching at the levels
        c_lam = np.linalg.solve(levels[:, None] ** (3 + np.arange(n))[None, :], np.array(lam_miss))
        lam_i = lam_i + (delta[:, None] ** (3 + np.arange(n))[None, :]) @ c_lam
        miss = np.array(r_miss)                                                   # (n, n_x, K)
        c_r = np.linalg.solve(levels[:, None] ** (2 + np.arange(n))[None, :], miss.reshape(n, -1)).reshape(miss.shape)
        powers = delta[:, None] ** (2 + np.arange(n))[None, :]
        r_i = r_i + np.einsum("im,mik->ik", powers, c_r)
        miss = np.array(R_miss)                                                   # (n, n_x, N)
        c_R = np.linalg.solve(levels[:, None] ** (2 + np.arange(n))[None, :], miss.reshape(n, -1)).reshape(miss.shape)
        R_i = R_i + np.einsum("im,min->in", powers, c_R)
        return lam_i, r_i, R_i

    def modes(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """Kept complex eigenvalues at the block tension and their Jacobian (for fits to modal data).

        Cheaper than :meth:`evaluate`: no FRF, no remainder.
        """
        theta = np.asarray(theta, dtype=float)
        design = self.vec.design(theta)
        parts, model, _ = self._assembled(design)
        derivs = self._derivatives(design, parts, theta)
        lam, psi = self._follow_modes(design, model, theta)
        dlam, dpsi = mode_sensitivities(model, lam, psi, derivs)
        self._modes, self._last_theta = (lam, psi), theta.copy()
        self._last_dlam, self._last_dpsi = dlam, dpsi
        return lam, dlam

    def mode_shapes(self) -> np.ndarray:
        """(n_points, n_kept) complex shapes phi_i^T psi_k of the last evaluation's modes."""
        if self._modes is None:
            raise RuntimeError("evaluate the model first")
        _, _, basis = self._assembled(self.vec.design(self._last_theta))
        return basis @ self._modes[1]
