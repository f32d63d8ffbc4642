"""The strip as a state that advances in time: complex modal states, exactly discretised.

A :class:`ComplexModalSystem` is the reduced strip model in complex modal coordinates (from
:meth:`labstand.model.StripModel.complex_modal_system`)::

    q_k' = lam_k q_k + gin_k u                      (u: PZT volts)
    w(x) = Re sum_k w_k phi_k(x) q_k + r(x) u       (w_k = 2 for a mode standing for its pair, 1 if real)
    v(x) = Re sum_k w_k phi_k(x) (lam_k q_k + gin_k u) + r(x) du/dt

with ``r`` the static residual of the truncated modes. A :class:`ModalPlant` holds the state ``q`` (one
complex number per mode) and the last input sample, and advances them **exactly** for an input held
piecewise linear (first-order hold) or constant (zero-order hold) between samples:

    q[n] = a q[n-1] + gin (c0 u[n-1] + c1 u[n]),    a = exp(lam dt)

so the response to any sequence of blocks equals the response to the blocks joined, and a pause with
the drive at 0 V is the exact free decay ``q <- exp(lam t) q`` for any duration. Three ways to advance:

- :meth:`ModalPlant.advance` for a block of any length: the block's response from rest (the input
  convolved with the impulse response, by FFT) plus the free decay of the state it started from
  (superposition); both are sums over powers a_k^i, done in chunks as small matrix products;
- :meth:`ModalPlant.step` for one sample (a closed loop: controller output in, response out);
- :meth:`ModalPlant.advance_free` for a pause of any duration with the input held.

States and outputs are exact for any split of the input into blocks or samples. The static residual's
velocity follows du/dt, which a held input has only between samples: the output at a sample is the left
limit (the slope of the step ending there). A filter downstream sees the residual's velocity exactly as
its derivative filter applied to u (:meth:`PlantBlock.residual_at`), which is how the simulated rig
takes it through its analog low-pass.
:meth:`ModalPlant.transfer_to` carries the physical state (displacement and velocity fields) into
another model of the same mesh (the tension moved), by projection on its modes.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

import scipy.fft as sfft

from labstand.model.timeresponse import hold_coefficients

#: Blocks shorter than this are advanced sample by sample; longer ones by one FFT convolution.
_BLOCK_MIN_SAMPLES = 64
#: Chunk length of the power sums (a^i for i < _CHUNK is the table kept in cache).
_CHUNK = 256
#: Long inputs whose forced response is kept (bursts replay one waveform).
_FORCED_CACHE_SIZE = 4
#: A free-decay term is dropped once it is below this fraction of the largest one at the block's start
#: (eight orders below the quietest simulated noise floor).
FREE_TOLERANCE = 1e-12


@dataclass(frozen=True, eq=False)
class ComplexModalSystem:
    """The reduced strip model as complex modes (see the module docstring).

    Attributes
    ----------
    eigenvalues : (n,) complex
        lam_k [1/s]; complex ones lie in the upper half plane and stand for their conjugate too.
    input_gains : (n,) complex
        gin_k: modal input per PZT volt.
    shapes : (n_dof, n) complex
        Displacement shape of each complex mode on the FE basis (coefficients).
    real_mode : (n,) bool
        Over-damped (real) modes, which stand for themselves.
    residual : (n_dof,) float
        Static residual flexibility of the truncated modes, m per PZT volt (coefficients).
    projection : (n, 2 n_red) complex
        Rows of V^-1 for the kept modes: q = projection @ [Phi^T M w; Phi^T M v].
    modal_basis_t_mass : (n_red, n_dof) float
        Phi^T M of the mass-normalised undamped modes the complex ones were built on.
    """

    eigenvalues: np.ndarray
    input_gains: np.ndarray
    shapes: np.ndarray
    real_mode: np.ndarray
    residual: np.ndarray
    projection: np.ndarray
    modal_basis_t_mass: np.ndarray

    @property
    def n_modes(self) -> int:
        return int(self.eigenvalues.size)

    @property
    def weights(self) -> np.ndarray:
        """w_k: 2 for a complex mode (it stands for its pair), 1 for a real one."""
        return np.where(self.real_mode, 1.0, 2.0)

    def state_of_field(self, w: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Modal state q of a displacement and velocity field given as FE coefficients (n_dof,) each."""
        PtM = self.modal_basis_t_mass
        return self.projection @ np.concatenate([PtM @ w, PtM @ v]).astype(complex)


@dataclass(frozen=True)
class PlantState:
    """A snapshot of a :class:`ModalPlant`: modal states and the last input sample [PZT V]."""

    q: np.ndarray
    u_prev_V: float


class PlantBlock:
    """The response of one advanced block, evaluated at any point afterwards.

    Built by :meth:`ModalPlant.advance`; ``at(basis)`` returns the displacement or velocity at the
    points whose basis rows are given ((n_points, n_dof), e.g. ``StripModel.basis(x_m)``).
    """

    def __init__(self, plant: ModalPlant, u: np.ndarray, q_start: np.ndarray, u_prev: float,
                 key: bytes | None, trajectory: np.ndarray | None = None) -> None:
        self._plant = plant
        self.u = u
        self._q_start = q_start      # a q[-1] + gin c0 u_prev: the block's free part starts from it
        self._u_prev = u_prev
        self._key = key              # digest of u for the plant's cache of forced responses (long blocks)
        self._trajectory = trajectory  # (n_modes, n) states of a short block, as its recursion made them

    @property
    def n_samples(self) -> int:
        return int(self.u.size)

    def at(self, basis, response: str = "velocity", *, residual: bool = True) -> np.ndarray:
        """(n_points, n_samples) displacement [m] or velocity [m/s] of this block at the basis rows.

        The velocity is the left limit at each sample: the static residual's term follows the held
        input's slope over the step that ends there. ``residual=False`` leaves that term out, for a
        consumer that filters it exactly on its own (see :meth:`residual_at`).
        """
        p, sys_ = self._plant, self._plant.system
        rows = np.atleast_2d(basis.toarray() if hasattr(basis, "toarray") else np.asarray(basis, dtype=float))
        shape_x = rows @ sys_.shapes                                 # (n_points, n_modes)
        resid_x = rows @ sys_.residual
        if response == "displacement":
            G = shape_x
        elif response == "velocity":
            G = shape_x * sys_.eigenvalues
        else:
            raise ValueError(f"response must be 'displacement' or 'velocity', got {response!r}")
        wG = G * sys_.weights
        if self._key is None:
            y = self._by_recursion(wG)
        else:
            y = p._free_at(wG, self._q_start, self.u.size)
            if np.any(self.u):
                y += p._forced_at(self._key, self.u, rows, response, wG)
        # (the modes' direct term Re sum_k w_k phi_k gin_k u is zero: the complete eigenbasis of the
        # reduced model carries no input into the displacement)
        if residual and np.any(resid_x):
            y += np.outer(resid_x, self.u if response == "displacement" else self.input_slope())
        return y

    def input_slope(self) -> np.ndarray:
        """du/dt over the step ending at each sample [V/s] (the held input's slope just before it)."""
        return np.diff(self.u, prepend=self._u_prev) / self._plant.dt_s

    def residual_at(self, basis) -> np.ndarray:
        """Static residual flexibility at the basis rows (n_points,), m per PZT volt.

        Its displacement is this times u, its velocity this times du/dt; a filter sees that velocity
        exactly as the derivative-filtered input (the analog low-pass times s, applied to u).
        """
        rows = basis.toarray() if hasattr(basis, "toarray") else np.asarray(basis, dtype=float)
        return np.atleast_2d(rows) @ self._plant.system.residual

    def _by_recursion(self, wG: np.ndarray) -> np.ndarray:
        """A short block sample by sample (the recursion itself, from the block's start state)."""
        if self._trajectory is not None:
            return (wG @ self._trajectory).real
        p, sys_ = self._plant, self._plant.system
        q = self._q_start.copy()
        out = np.empty((wG.shape[0], self.u.size))
        prev = 0.0  # the previous sample's hold weight is in q_start already
        for i, ui in enumerate(self.u):
            if i:
                q = p.a * q
            q = q + sys_.input_gains * (p.c0 * prev + p.c1 * ui)
            out[:, i] = (wG @ q).real
            prev = ui
        return out


class ModalPlant:
    """The exactly discretised strip at one sample rate, with its state (see the module docstring).

    Parameters
    ----------
    system : ComplexModalSystem
    fs_Hz : float
        Sample rate of the input and of the responses, Hz.
    hold : {'foh', 'zoh'}
        How the input varies between samples: piecewise linear (a DAC with a smoothing filter, the
        simulated drive chain) or staircase.
    """

    def __init__(self, system: ComplexModalSystem, fs_Hz: float, hold: str = "foh") -> None:
        if not (np.isfinite(fs_Hz) and fs_Hz > 0):
            raise ValueError(f"fs_Hz must be positive, got {fs_Hz!r}")
        self.system = system
        self.fs_Hz = float(fs_Hz)
        self.dt_s = 1.0 / self.fs_Hz
        self.hold = hold
        self.a, self.c0, self.c1 = hold_coefficients(system.eigenvalues, self.dt_s, hold)
        self.q = np.zeros(system.n_modes, dtype=complex)
        self.u_prev_V = 0.0
        self._inner: dict[int, np.ndarray] = {}
        # forced responses (from rest) of recent long inputs: final state and outputs per point
        self._forced: OrderedDict[bytes, tuple[np.ndarray, dict[tuple[bytes, str], np.ndarray]]] = OrderedDict()

    # -- state ---------------------------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        return PlantState(q=self.q.copy(), u_prev_V=self.u_prev_V)

    def set_state(self, state: PlantState) -> None:
        self.q = np.asarray(state.q, dtype=complex).copy()
        self.u_prev_V = float(state.u_prev_V)

    def reset(self) -> None:
        """At rest with the input at 0 V."""
        self.q = np.zeros(self.system.n_modes, dtype=complex)
        self.u_prev_V = 0.0

    def field(self) -> tuple[np.ndarray, np.ndarray]:
        """Displacement [m] and velocity [m/s] fields now, as FE coefficients (n_dof,) each.

        The static residual's displacement (residual x the held input) is included; the velocity is
        that of the modes (the held input has no slope).
        """
        s = self.system
        wq = s.weights * self.q
        w = (s.shapes @ wq).real + s.residual * self.u_prev_V
        v = (s.shapes @ (wq * s.eigenvalues + s.weights * s.input_gains * self.u_prev_V)).real
        return w, v

    def transfer_to(self, system: ComplexModalSystem, fs_Hz: float | None = None) -> ModalPlant:
        """A plant of ``system`` (same mesh) in the physical state this one is in now.

        The displacement and velocity fields are projected on the new model's modes; what lies
        outside the span of its reduced modes (far above the band) is dropped.
        """
        other = ModalPlant(system, self.fs_Hz if fs_Hz is None else fs_Hz, self.hold)
        w, v = self.field()
        w = w - system.residual * self.u_prev_V
        other.q = system.state_of_field(w, v)
        other.u_prev_V = self.u_prev_V
        return other

    # -- advancing -----------------------------------------------------------------------------
    def advance_free(self, duration_s: float) -> None:
        """Let ``duration_s`` pass with the input held at its last value (exact for any duration)."""
        if not duration_s >= 0:
            raise ValueError(f"duration_s must be >= 0, got {duration_s!r}")
        if duration_s == 0:
            return
        lam = self.system.eigenvalues
        self.q = np.exp(lam * duration_s) * self.q
        if self.u_prev_V != 0.0:
            self.q = self.q + self.system.input_gains * self.u_prev_V * np.expm1(lam * duration_s) / lam

    def step(self, u_V: float) -> np.ndarray:
        """Advance by one sample with input ``u_V`` [PZT V]; returns the new modal state (a copy)."""
        u = float(u_V)
        self.q = self.a * self.q + self.system.input_gains * (self.c0 * self.u_prev_V + self.c1 * u)
        self.u_prev_V = u
        return self.q.copy()

    def advance(self, u_V: np.ndarray) -> PlantBlock:
        """Advance by a block of input samples [PZT V]; returns the block's response (see PlantBlock)."""
        u = np.ascontiguousarray(u_V, dtype=float)
        if u.ndim != 1:
            raise ValueError(f"u_V must be one-dimensional, got shape {u.shape}")
        sys_ = self.system
        # the free part of the block: q_free[i] = a^i (a q + gin c0 u_prev), where the state goes from
        # here with the previous sample's hold weight and no new input
        q_start = self.a * self.q + sys_.input_gains * self.c0 * self.u_prev_V
        block_u_prev = self.u_prev_V
        n = u.size
        key = None
        trajectory = None
        if n >= _BLOCK_MIN_SAMPLES:
            key = hashlib.blake2b(u.tobytes(), digest_size=16).digest() + n.to_bytes(8, "little")
            self.q = self._forced_final(key, u) + self.a ** (n - 1) * q_start
        elif n:
            # the recursion itself, its states kept for the block's outputs (a closed loop's few samples)
            trajectory = np.empty((sys_.n_modes, n), dtype=complex)
            q = q_start
            prev = 0.0
            for i, ui in enumerate(u):
                if i:
                    q = self.a * q
                q = q + sys_.input_gains * (self.c0 * prev + self.c1 * ui)
                trajectory[:, i] = q
                prev = ui
            self.q = q
        if n:
            self.u_prev_V = float(u[-1])
        return PlantBlock(self, u, q_start, float(block_u_prev), key, trajectory)

    # -- long blocks: forced part by FFT convolution, free part from the power table -----------
    def _forced_entry(self, key: bytes, u: np.ndarray) -> tuple[np.ndarray, dict]:
        entry = self._forced.get(key)
        if entry is None:
            # forced state at the end: sum_m a^(n-1-m) gin (c1 u[m] + c0 u[m-1]), u[-1] = 0
            rev = u[::-1]
            whole = self._power_dot(rev)                 # sum_i a^i u[n-1-i]
            shifted = self._power_dot(rev[1:])           # sum_i a^i u[n-2-i]
            final = self.system.input_gains * (self.c1 * whole + self.c0 * shifted)
            entry = (final, {})
            self._forced[key] = entry
            while len(self._forced) > _FORCED_CACHE_SIZE:
                self._forced.popitem(last=False)
        else:
            self._forced.move_to_end(key)
        return entry

    def _forced_final(self, key: bytes, u: np.ndarray) -> np.ndarray:
        return self._forced_entry(key, u)[0]

    def _forced_at(self, key: bytes, u: np.ndarray, rows: np.ndarray, response: str, wG: np.ndarray) -> np.ndarray:
        """The block's response from rest at the points, u convolved with the impulse response (FFT).

        h[i] = Re sum_k wG_k gin_k (c1_k a_k^i + c0_k a_k^(i-1)): two power sums. Cached per input and
        point, since bursts replay one waveform.
        """
        outputs = self._forced_entry(key, u)[1]
        point_key = (rows.tobytes(), response)
        y = outputs.get(point_key)
        if y is None:
            n = u.size
            n_points = wG.shape[0]
            gin = self.system.input_gains
            R = self._power_sum(np.vstack([wG * (gin * self.c1), wG * (gin * self.c0)]), n)
            h = R[:n_points].copy()
            h[:, 1:] += R[n_points:, :-1]
            nfft = sfft.next_fast_len(2 * n - 1, real=True)
            y = sfft.irfft(sfft.rfft(h, nfft, axis=1) * sfft.rfft(u, nfft), nfft, axis=1)[:, :n]
            outputs[point_key] = y
        return y

    def _free_at(self, wG: np.ndarray, q_start: np.ndarray, n: int) -> np.ndarray:
        """Re sum_k wG_k q_start_k a_k^i, i < n: the decay of the state the block started from.

        Terms below FREE_TOLERANCE of the largest one at the block's start are left out.
        """
        out = np.zeros((wG.shape[0], n))
        coeff = wG * q_start
        amp = np.abs(coeff).max(axis=0) if coeff.size else np.zeros(0)
        if not np.any(amp > 0):
            return out
        keep = amp > FREE_TOLERANCE * amp.max()
        return self._power_sum(np.where(keep, coeff, 0.0), n)

    def _chunk(self, n: int) -> tuple[int, int, np.ndarray, np.ndarray]:
        """Chunk length B, chunk count C and the tables a^i (i < B) and (a^B)^j (j < C).

        a^(jB + i) = (a^B)^j a^i: sums over powers become products of small matrices that stay in
        cache, with one complex multiply per mode and sample (and a rounding error that grows with j
        only). The inner table is kept per B.
        """
        B = min(_CHUNK, max(1, n))
        C = -(-n // B)
        inner = self._inner.get(B)
        if inner is None:
            inner = self.a[:, None] ** np.arange(B)[None, :]
            self._inner[B] = inner
        outer = (self.a ** B)[:, None] ** np.arange(C)[None, :]
        return B, C, inner, outer

    def _power_sum(self, coeff: np.ndarray, n: int) -> np.ndarray:
        """Re sum_k coeff[p, k] a_k^i for i < n: (n_points, n) from coeff (n_points, n_modes)."""
        B, C, inner, outer = self._chunk(n)
        W = coeff[:, :, None] * outer[None, :, :]                      # (p, modes, C)
        return (np.swapaxes(W, 1, 2) @ inner).real.reshape(coeff.shape[0], C * B)[:, :n]

    def _power_dot(self, v: np.ndarray) -> np.ndarray:
        """sum_i a_k^i v[i] for every mode (n_modes,) complex, v real (n,)."""
        n = v.size
        if n == 0:
            return np.zeros(self.a.size, dtype=complex)
        B, C, inner, outer = self._chunk(n)
        V = np.zeros(C * B)
        V[:n] = v
        return np.einsum("kj,kj->k", outer, inner @ V.reshape(C, B).T)
