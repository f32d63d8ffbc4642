"""The strip model: modes, damping, FRFs, state space and time response.

Equation of motion (Eq. 19 with M1 w' = M1 v cancelled):

    M w'' + C w' + K w = b u,   C = gamma M1 + K1,

with u the PZT voltage [V] and b the actuator vector [N/V]. The damping is not proportional, so
damping ratios come from the complex eigenvalues, and FRFs from a direct solve (or from complex
modes of a reduced model), never from undamped modes with modal damping added on.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sl
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from labstand.model.assembly import StripMatrices, assemble, basis_at
from labstand.model.design import StripDesign
from labstand.model.plant import ComplexModalSystem
from labstand.model.timeresponse import modal_response

log = logging.getLogger(__name__)

#: Trek 50/750 gain [V/V] from the amplifier's input to the PZT.
DEFAULT_AMPLIFIER_GAIN = 50.0
#: Modes kept in reduced models unless asked otherwise: well above the 325 Hz band and above any
#: sample rate the rig uses, so truncation is invisible in the velocity below 350 Hz.
DEFAULT_REDUCED_MODES = 30

_RESPONSE_POWER = {"displacement": 0, "velocity": 1, "acceleration": 2}


@dataclass(frozen=True)
class ModalResult:
    """Modes of the damped strip, lowest first.

    frequencies_Hz : undamped natural frequency |lambda|/(2 pi) of each complex mode [Hz]
    damping_ratios : -Re(lambda)/|lambda| [-]
    undamped_frequencies_Hz : eigenvalues of (K, M) [Hz]
    eigenvalues : complex eigenvalues lambda [1/s] (upper half plane)
    """

    frequencies_Hz: np.ndarray
    damping_ratios: np.ndarray
    undamped_frequencies_Hz: np.ndarray
    eigenvalues: np.ndarray


@dataclass(frozen=True)
class StateSpace:
    """x' = A x + B u, y = C x + D u. ``kind`` is 'full' (x = [w; v] B-spline coefficients) or
    'modal' (x = [q; q'] of mass-normalised undamped modes ``modes``). Input u is PZT volts
    unless ``input_gain`` says otherwise; outputs at ``output_x_m`` in m, m/s or m/s^2."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    kind: str
    output_x_m: np.ndarray
    response: str
    modes: np.ndarray | None = None

    @property
    def n_states(self) -> int:
        return self.A.shape[0]


def _check_x(x_m, length_m: float) -> np.ndarray:
    x = np.atleast_1d(np.asarray(x_m, dtype=float))
    bad = ~np.isfinite(x) | (x < 0) | (x > length_m)
    if bad.any():
        raise ValueError(f"x_m must lie on the strip, 0 .. {length_m} m; got {x[bad]}")
    return x


class StripModel:
    """B-spline Galerkin model of the strip for one design and mesh.

    Parameters
    ----------
    design : StripDesign
    n_elements : number of cubic B-spline elements (the paper converged at 256)
    """

    def __init__(self, design: StripDesign | None = None, n_elements: int = 256) -> None:
        self.design = design if design is not None else StripDesign()
        self.matrices: StripMatrices = assemble(self.design, n_elements)
        self._undamped: tuple[np.ndarray, np.ndarray] | None = None

    # -- basis -------------------------------------------------------------------------------
    @property
    def n_elements(self) -> int:
        return self.matrices.n_elements

    @property
    def n_dof(self) -> int:
        return self.matrices.n_dof

    def basis(self, x_m, derivative: int = 0) -> sp.csr_matrix:
        """(n_points, n_dof) values (or a derivative) of the basis at x_m."""
        return basis_at(self.matrices.mesh, _check_x(x_m, self.design.length_m), derivative)

    def project_displacement(self, w_of_x) -> np.ndarray:
        """Coefficients of the L2 projection of a displacement field w(x) [m] onto the basis."""
        mesh = self.matrices.mesh
        gx, gw = np.polynomial.legendre.leggauss(6)
        a, b = mesh.breakpoints_m[:-1], mesh.breakpoints_m[1:]
        x = (0.5 * (a + b))[:, None] + 0.5 * (b - a)[:, None] * gx
        w = 0.5 * (b - a)[:, None] * gw
        Phi = self.basis(x.ravel())
        rhs = Phi.T @ (w.ravel() * np.asarray(w_of_x(x.ravel()), dtype=float))
        return sla.spsolve(self.matrices.air_mass.tocsc(), rhs)

    def energy_J(self, w: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Total energy 1/2 v'Mv + 1/2 w'Kw [J] for coefficient vectors (n_dof,) or (n_dof, n_t)."""
        M, K = self.matrices.mass, self.matrices.stiffness
        return 0.5 * np.sum(v * (M @ v), axis=0) + 0.5 * np.sum(w * (K @ w), axis=0)

    # -- modes -------------------------------------------------------------------------------
    def undamped_modes(self, n_modes: int) -> tuple[np.ndarray, np.ndarray]:
        """Natural angular frequencies [rad/s] and mass-normalised mode coefficients (n_dof, n).

        Shift-invert Lanczos on the Jacobi-scaled pencil: the graded mesh's tiny elements make K
        stiff far above the modes of interest, which a dense solver would smear into the low ones.
        """
        n_modes = int(n_modes)
        if not 1 <= n_modes <= self.n_dof - 2:
            raise ValueError(f"n_modes must be 1 .. {self.n_dof - 2}, got {n_modes}")
        if self._undamped is None or self._undamped[0].size < n_modes:
            K, M = self.matrices.stiffness, self.matrices.mass
            scale = sp.diags(1.0 / np.sqrt(K.diagonal()))
            Ks, Ms = (scale @ K @ scale).tocsc(), (scale @ M @ scale).tocsc()
            k = min(max(n_modes, 12), self.n_dof - 2)
            if self.n_dof <= 200:
                lam, vec = sl.eigh(Ks.toarray(), Ms.toarray(), subset_by_index=[0, k - 1])
            else:
                lam, vec = sla.eigsh(Ks, k=k, M=Ms, sigma=0.0, which="LM")
            order = np.argsort(lam)
            lam, vec = lam[order], scale @ vec[:, order]
            vec /= np.sqrt(np.einsum("ij,ij->j", vec, M @ vec))
            # sign: positive slope at the left grip, so shapes are comparable between meshes
            slope = self.basis([0.0], derivative=1) @ vec
            vec *= np.where(slope.ravel() < 0, -1.0, 1.0)
            self._undamped = (np.sqrt(lam), vec)
        omega, vec = self._undamped
        return omega[:n_modes], vec[:, :n_modes]

    def modes(self, n_modes: int = 3, n_reduced: int | None = None) -> ModalResult:
        """Complex modes: natural frequencies and (non-proportional) damping ratios.

        The quadratic eigenproblem is solved on the ``n_reduced`` lowest undamped modes, with the
        full damping matrix projected (coupling kept), then each eigenvalue is refined by Newton's
        method on the full-order problem (lam^2 M + lam C + K) v = 0, so the result is exact to
        round-off whatever the truncation.
        """
        n_red = max(int(n_reduced or DEFAULT_REDUCED_MODES), n_modes + 4)
        n_red = min(n_red, self.n_dof - 2)
        lam, vecs = self._reduced_complex_modes(n_red)
        lam, vecs = lam[:n_modes], vecs[:, :n_modes]
        refined = np.array([self._refine_eigenvalue(l, v) for l, v in zip(lam, vecs.T)])
        omega, _ = self.undamped_modes(n_modes)
        wn = np.abs(refined)
        return ModalResult(frequencies_Hz=wn / (2 * np.pi), damping_ratios=-refined.real / wn,
                           undamped_frequencies_Hz=omega / (2 * np.pi), eigenvalues=refined)

    def _modal_state_matrix(self, n_red: int) -> tuple[np.ndarray, np.ndarray]:
        """Mass-normalised modes Phi and A = [[0, I], [-Omega^2, -Phi' C Phi]] of the reduced model
        (the full damping projected, so its non-proportional coupling is kept)."""
        omega, Phi = self.undamped_modes(n_red)
        Cm = Phi.T @ (self.matrices.damping @ Phi)
        A = np.block([[np.zeros((n_red, n_red)), np.eye(n_red)], [-np.diag(omega ** 2), -Cm]])
        return Phi, A

    def _reduced_complex_modes(self, n_red: int) -> tuple[np.ndarray, np.ndarray]:
        Phi, A = self._modal_state_matrix(n_red)
        lam, V = sl.eig(A)
        keep = lam.imag > 0
        lam, V = lam[keep], V[:, keep]
        order = np.argsort(np.abs(lam))
        return lam[order], Phi @ V[:n_red, order]

    def _refine_eigenvalue(self, lam: complex, v: np.ndarray, iterations: int = 8) -> complex:
        M, C, K = self.matrices.mass, self.matrices.damping, self.matrices.stiffness
        c = v.conj() / np.vdot(v, v)
        for _ in range(iterations):
            T = (lam ** 2) * M + lam * C + K
            dT = (2 * lam) * (M @ v) + C @ v
            J = sp.bmat([[T, sp.csc_matrix(dT[:, None])], [sp.csr_matrix(c[None, :]), None]],
                        format="csc")
            rhs = -np.concatenate([T @ v, [c @ v - 1.0]])
            step = sla.spsolve(J, rhs)
            v, lam = v + step[:-1], lam + step[-1]
            if abs(step[-1]) <= 1e-13 * abs(lam):
                break
        return complex(lam)

    def mode_shapes(self, x_m, n_modes: int = 3, normalize: bool = True) -> np.ndarray:
        """Undamped mode shapes at x_m, (n_points, n_modes); scaled to max |.| = 1 if normalize."""
        _, Phi = self.undamped_modes(n_modes)
        shapes = self.basis(x_m) @ Phi
        if normalize:
            fine = self.basis(np.linspace(0, self.design.length_m, 2001)) @ Phi
            shapes = shapes / np.abs(fine).max(axis=0)
        return shapes

    # -- frequency response ------------------------------------------------------------------
    def _input_scale(self, drive: str, amplifier_gain: float) -> float:
        if drive == "pzt":
            return 1.0
        if drive == "amplifier":
            return float(amplifier_gain)
        raise ValueError(f"drive must be 'amplifier' or 'pzt', got {drive!r}")

    def frf(self, x_m, f_Hz, *, drive: str = "amplifier", response: str = "velocity",
            amplifier_gain: float = DEFAULT_AMPLIFIER_GAIN, method: str = "direct",
            n_modes: int | None = None) -> np.ndarray:
        """Frequency response from drive volts to the response at x_m.

        Parameters
        ----------
        x_m : (n_points,) positions [m]
        f_Hz : (n_f,) frequencies [Hz]
        drive : 'amplifier' (volts at the Trek's input) or 'pzt' (volts at the bimorph)
        response : 'displacement' [m/V], 'velocity' [m/s/V] or 'acceleration' [m/s^2/V]
        method : 'direct' (banded solve of the full model at each frequency) or 'modal'
            (complex modes of the ``n_modes`` reduced model, the one the time response uses)

        Returns
        -------
        (n_points, n_f) complex FRF.
        """
        x = _check_x(x_m, self.design.length_m)
        f = np.atleast_1d(np.asarray(f_Hz, dtype=float))
        power = _RESPONSE_POWER.get(response)
        if power is None:
            raise ValueError(f"response must be one of {sorted(_RESPONSE_POWER)}, got {response!r}")
        scale = self._input_scale(drive, amplifier_gain)
        s = 2j * np.pi * f
        Phi_x = self.basis(x).toarray()
        if method == "modal":
            lam, gin, cout, real_mode, residual = self._complex_modal_system(n_modes)
            out = (Phi_x @ cout) * gin
            pair = np.where(real_mode, 0.0, 1.0)
            disp = (out @ (1.0 / (s[None, :] - lam[:, None]))
                    + (out.conj() * pair) @ (1.0 / (s[None, :] - lam.conj()[:, None]))
                    + (Phi_x @ residual)[:, None])
        elif method == "direct":
            disp = self._direct_displacement(Phi_x, s)
        else:
            raise ValueError(f"method must be 'direct' or 'modal', got {method!r}")
        return scale * disp * s[None, :] ** power

    @staticmethod
    def _banded(matrix: sp.spmatrix, u: int) -> np.ndarray:
        coo = matrix.tocoo()
        ab = np.zeros((2 * u + 1, matrix.shape[0]), dtype=matrix.dtype)
        ab[u + coo.row - coo.col, coo.col] = coo.data
        return ab

    def _direct_displacement(self, Phi_x: np.ndarray, s: np.ndarray) -> np.ndarray:
        # cubic splines overlap only with their three neighbours (a double knot shortens supports,
        # it never lengthens them), but take the band from the matrices rather than assume it
        # (row/col, not coo.coords: scipy < 1.13 has no coords on coo_matrix)
        u = max(int(np.abs(c.row - c.col).max()) for c in
                (m.tocoo() for m in (self.matrices.stiffness, self.matrices.mass, self.matrices.damping)))
        Kb = self._banded(self.matrices.stiffness, u)
        Mb = self._banded(self.matrices.mass, u)
        Cb = self._banded(self.matrices.damping, u)
        b = self.matrices.actuator.astype(complex)
        out = np.empty((Phi_x.shape[0], s.size), dtype=complex)
        for i, si in enumerate(s):
            ab = Kb + si * Cb + (si * si) * Mb
            out[:, i] = Phi_x @ sl.solve_banded((u, u), ab, b, check_finite=False)
        return out

    def complex_modal_system(self, n_modes: int | None = None) -> ComplexModalSystem:
        """The reduced model as complex modes plus the static residual of the truncated ones.

        For PZT volts u: w(t) = Re sum_k w_k shapes_k q_k + residual u, q_k' = lam_k q_k + gin_k u,
        w_k = 1 for over-damped (real) modes and 2 for a complex mode standing for its pair.

        The bimorph is a moment pair at the patch edges, so modal participations grow like
        phi_k' and the modal series of the response converges only like 1/k. ``residual`` is the
        exact static flexibility K^-1 b minus the kept modes' static part (mode-acceleration
        method), which restores convergence to the fast dynamic remainder. Cached per ``n_modes``.
        """
        n_red = min(int(n_modes or DEFAULT_REDUCED_MODES), self.n_dof - 2)
        cache = self.__dict__.setdefault("_cm_cache", {})
        if n_red not in cache:
            Phi, A = self._modal_state_matrix(n_red)
            Bm = Phi.T @ self.matrices.actuator
            lam, V = sl.eig(A)
            V_inv = sl.inv(V)
            gin_all = V_inv @ np.concatenate([np.zeros(n_red), Bm]).astype(complex)
            real = np.abs(lam.imag) <= 1e-12 * np.abs(lam)
            keep = np.flatnonzero(real | (lam.imag > 0))
            keep = keep[np.argsort(np.abs(lam[keep]))]
            real_mode = real[keep]
            lam_k = np.where(real_mode, lam[keep].real + 0j, lam[keep])
            gin = gin_all[keep]
            cout = Phi @ V[:n_red][:, keep]
            weight = np.where(real_mode, 1.0, 2.0)
            static_kept = (cout * (weight * -gin / lam_k)).sum(axis=1).real
            static_full = sla.spsolve(self.matrices.stiffness.tocsc(), self.matrices.actuator)
            cache[n_red] = ComplexModalSystem(
                eigenvalues=lam_k, input_gains=gin, shapes=cout, real_mode=real_mode,
                residual=static_full - static_kept, projection=V_inv[keep],
                modal_basis_t_mass=np.asarray((self.matrices.mass.T @ Phi).T))
        return cache[n_red]

    def _complex_modal_system(self, n_modes: int | None):
        """(lam, gin, cout, real_mode, residual) of :meth:`complex_modal_system`."""
        c = self.complex_modal_system(n_modes)
        return c.eigenvalues, c.input_gains, c.shapes, c.real_mode, c.residual

    # -- state space and time response ------------------------------------------------------
    def state_space(self, x_m, *, response: str = "velocity", n_modes: int | None = None,
                    kind: str = "modal") -> StateSpace:
        """State-space form with PZT volts in and the response at x_m out.

        kind='full' uses x = [w; v] (2 n_dof states); kind='modal' the ``n_modes`` lowest undamped
        modes with the full damping projected (non-proportional coupling kept).
        """
        x = _check_x(x_m, self.design.length_m)
        Phi_x = self.basis(x).toarray()
        m = self.matrices
        if kind == "full":
            M = m.mass.toarray()
            Minv_K = sl.solve(M, m.stiffness.toarray(), assume_a="pos")
            Minv_C = sl.solve(M, m.damping.toarray(), assume_a="pos")
            n = self.n_dof
            A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv_K, -Minv_C]])
            B = np.concatenate([np.zeros(n), sl.solve(M, m.actuator, assume_a="pos")])[:, None]
            disp_out, modes, n_q = Phi_x, None, n
        elif kind == "modal":
            n_red = min(int(n_modes or DEFAULT_REDUCED_MODES), self.n_dof - 2)
            Phi, A = self._modal_state_matrix(n_red)
            B = np.concatenate([np.zeros(n_red), Phi.T @ m.actuator])[:, None]
            disp_out, modes, n_q = Phi_x @ Phi, Phi, n_red
        else:
            raise ValueError(f"kind must be 'full' or 'modal', got {kind!r}")
        zeros = np.zeros_like(disp_out)
        if response == "displacement":
            C, D = np.hstack([disp_out, zeros]), np.zeros((x.size, 1))
        elif response == "velocity":
            C, D = np.hstack([zeros, disp_out]), np.zeros((x.size, 1))
        elif response == "acceleration":
            C = disp_out @ A[n_q:, :]
            D = disp_out @ B[n_q:, :]
        else:
            raise ValueError(f"response must be one of {sorted(_RESPONSE_POWER)}, got {response!r}")
        return StateSpace(A=A, B=B, C=C, D=D, kind=kind, output_x_m=x, response=response, modes=modes)

    def time_response(self, drive_V, fs_Hz: float, x_m, *, drive: str = "pzt",
                      response: str = "velocity", amplifier_gain: float = DEFAULT_AMPLIFIER_GAIN,
                      hold: str = "foh", n_modes: int | None = None) -> np.ndarray:
        """Response at x_m to a sampled drive, from rest, by exact discretisation.

        Parameters
        ----------
        drive_V : (n_samples,) drive voltage at ``drive`` ('pzt' or 'amplifier' input) [V]
        fs_Hz : sample rate [Hz]
        x_m : (n_points,) positions [m]
        hold : 'foh' (piecewise-linear drive between samples) or 'zoh' (staircase)

        Returns
        -------
        (n_points, n_samples) displacement [m] or velocity [m/s] at the sample instants.
        """
        x = _check_x(x_m, self.design.length_m)
        u = np.asarray(drive_V, dtype=float) * self._input_scale(drive, amplifier_gain)
        if u.ndim != 1:
            raise ValueError(f"drive_V must be one-dimensional, got shape {u.shape}")
        if not (np.isfinite(fs_Hz) and fs_Hz > 0):
            raise ValueError(f"fs_Hz must be positive, got {fs_Hz!r}")
        lam, gin, cout, real_mode, residual = self._complex_modal_system(n_modes)
        Phi_x = self.basis(x)
        gains = (Phi_x @ cout) * gin  # (n_points, n_modes)
        dt = 1.0 / fs_Hz
        if response == "displacement":
            y = modal_response(u, lam, real_mode, gains, dt, hold)
            return y + np.outer(Phi_x @ residual, u)
        if response != "velocity":
            raise ValueError(f"response must be 'displacement' or 'velocity', got {response!r}")
        # q' = lam q + gin u exactly, so the modal velocity needs no numerical derivative; only
        # the small static residual follows du/dt, taken from the held drive
        y = modal_response(u, lam, real_mode, gains * lam, dt, hold)
        w = np.where(real_mode, 1.0, 2.0)
        feedthrough = (gains * w).sum(axis=1).real
        dudt = np.gradient(u, dt) if u.size > 1 else np.zeros_like(u)
        return y + np.outer(feedthrough, u) + np.outer(Phi_x @ residual, dudt)

    def free_response(self, w0: np.ndarray, v0: np.ndarray, t_s: np.ndarray,
                      n_modes: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Coefficients w(t), v(t) (n_dof, n_t) from initial coefficients on the reduced model."""
        n_red = min(int(n_modes or DEFAULT_REDUCED_MODES), self.n_dof - 2)
        ss = self.state_space([0.0], n_modes=n_red)
        Phi = ss.modes
        M = self.matrices.mass
        z0 = np.concatenate([Phi.T @ (M @ w0), Phi.T @ (M @ v0)])
        lam, V = sl.eig(ss.A)
        c = sl.solve(V, z0.astype(complex))
        Z = (V * c) @ np.exp(np.outer(lam, np.asarray(t_s)))
        Z = Z.real
        return Phi @ Z[:n_red], Phi @ Z[n_red:]
