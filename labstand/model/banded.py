"""Band matrices of the strip model: LAPACK band storage, products, LU solves with partial pivoting.

Storage is LAPACK's general-band layout ``ab[u + i - j, j] = A[i, j]`` with ``u`` the half bandwidth
(cubic B-splines overlap three neighbours, so u = 3), shape ``(2u + 1, n)``. The FE matrices are
symmetric; complex ones (``K + s C + s^2 M``) are complex symmetric, never Hermitian, so nothing here
conjugates.

The LU routines call LAPACK's ``?gbtrf`` / ``?gbtrs`` directly: ``scipy.linalg.solve_banded`` spends
~0.2 ms per call checking its inputs, which for a 129-unknown band is most of the work.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.linalg import get_lapack_funcs

_LAPACK: dict[str, tuple] = {}


def _routines(dtype: np.dtype) -> tuple:
    key = np.dtype(dtype).char
    if key not in _LAPACK:
        _LAPACK[key] = get_lapack_funcs(("gbtrf", "gbtrs"), dtype=np.dtype(dtype))
    return _LAPACK[key]


class ElementScatter:
    """Sums per-element 4x4 blocks into band storage; the index map is built once per mesh.

    Parameters
    ----------
    first : (n_elements,) global index of each block's first row/column; rows and columns outside
        0 .. n-1 are dropped (that is how the pinned ends go)
    n : size of the assembled matrix
    u : half bandwidth of the result
    """

    def __init__(self, first: np.ndarray, n: int, u: int) -> None:
        idx = np.asarray(first)[:, None] + np.arange(4)[None, :]
        rows = np.broadcast_to(idx[:, :, None], idx.shape + (4,)).ravel()
        cols = np.broadcast_to(idx[:, None, :], idx.shape[:1] + (4, 4)).ravel()
        self.keep = (rows >= 0) & (rows < n) & (cols >= 0) & (cols < n)
        rows, cols = rows[self.keep], cols[self.keep]
        if np.any(np.abs(rows - cols) > u):
            raise ValueError(f"element blocks reach beyond half bandwidth {u}")
        self.flat = (u + rows - cols) * n + cols
        self.shape = (2 * u + 1, n)

    def band(self, blocks: np.ndarray) -> np.ndarray:
        """Band storage (2u+1, n) of the sum of ``blocks`` (n_elements, 4, 4)."""
        return np.bincount(self.flat, weights=blocks.reshape(-1)[self.keep],
                           minlength=self.shape[0] * self.shape[1]).reshape(self.shape)


def to_sparse(ab: np.ndarray) -> sp.csr_matrix:
    """CSR matrix of a band-stored square matrix."""
    u = (ab.shape[0] - 1) // 2
    n = ab.shape[1]
    # dia_matrix stores diagonal k at data[k_index, j] = A[j - k, j], the band layout's rows
    offsets = np.arange(u, -u - 1, -1)
    return sp.dia_matrix((ab, offsets), shape=(n, n)).tocsr()


def matvec(ab: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A @ x for band storage ``ab`` (2u+1, n) and x of shape (n,) or (n, k)."""
    u = (ab.shape[0] - 1) // 2
    n = ab.shape[1]
    x = np.asarray(x)
    # A[i, j] = ab[u + i - j, j]: band row r sends column j to row j + r - u
    cols = ab.reshape(ab.shape + (1,) * (x.ndim - 1)) * x[None]
    out = np.zeros((n + 2 * u,) + x.shape[1:], dtype=cols.dtype)
    for r in range(2 * u + 1):
        out[r:r + n] += cols[r]
    return out[u:u + n]


def quadratic_form(x: np.ndarray, ab: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x^T A y without conjugation, for vectors (n,) or column sets (n, k) -> (k,)."""
    return np.sum(np.asarray(x) * matvec(ab, y), axis=0)


class BandLU:
    """LU factors (partial pivoting) of one band matrix, for repeated solves.

    Parameters
    ----------
    ab : (2u+1, n) band storage, real or complex
    """

    def __init__(self, ab: np.ndarray) -> None:
        self.u = (ab.shape[0] - 1) // 2
        self.dtype = ab.dtype
        gbtrf, self._gbtrs = _routines(ab.dtype)
        work = np.zeros((3 * self.u + 1, ab.shape[1]), dtype=ab.dtype, order="F")
        work[self.u:] = ab
        self.lu, self.piv, info = gbtrf(work, self.u, self.u, overwrite_ab=True)
        if info > 0:
            raise np.linalg.LinAlgError(f"band matrix is exactly singular (zero pivot at row {info})")
        if info < 0:
            raise ValueError(f"gbtrf: argument {-info} invalid")

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """A^-1 rhs for rhs (n,) or (n, k)."""
        b = np.asarray(rhs, dtype=np.result_type(self.dtype, rhs))
        if b.dtype != self.dtype:
            raise TypeError(f"right-hand side of type {b.dtype} for a {self.dtype} factorization")
        x, info = self._gbtrs(self.lu, self.u, self.u, b, self.piv)
        if info != 0:
            raise ValueError(f"gbtrs: argument {-info} invalid")
        return x
