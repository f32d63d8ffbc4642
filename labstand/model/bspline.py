"""Cubic B-splines (Prenter 1975) on the strip's mesh, and their derivatives.

Mesh. The exact solution is C1 but not C2 at a patch edge: EI w'' is continuous while EI jumps by
~1e4, so w'' jumps. A double knot on each patch edge lets the spline do the same. On the bare strip
beside a patch the bending boundary layer is only sqrt(EI/T) ~ 70 um long, so the knots are graded
toward the patch edges. The map from a uniform parameter to x is fixed, so doubling
the element count nests the spline spaces and the Rayleigh-Ritz frequencies fall monotonically.
Without a patch the mesh is uniform.

Basis. With an open (clamped) knot vector only the first and last function are non-zero at x = 0
and x = L, so dropping them leaves exactly the splines with w(0) = w(L) = 0: the pinned-pinned
trial space. w'' = 0 at the ends is the natural condition of the weak form and needs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEGREE = 3


@dataclass(frozen=True)
class Mesh:
    """Break points of the elements and the open knot vector on them."""

    breakpoints_m: np.ndarray  # (n_elements + 1,) strictly increasing
    knots: np.ndarray          # open knot vector, patch edges doubled
    length_m: float

    @property
    def n_elements(self) -> int:
        return self.breakpoints_m.size - 1

    @property
    def n_basis(self) -> int:
        """Functions of the full (unconstrained) basis."""
        return self.knots.size - DEGREE - 1

    def element_of(self, x_m) -> np.ndarray:
        """Element containing each x (the right-most element owns x = L)."""
        e = np.searchsorted(self.breakpoints_m, np.asarray(x_m, dtype=float), side="right") - 1
        return np.clip(e, 0, self.n_elements - 1)

    def span_of_element(self, element) -> np.ndarray:
        """Knot-vector index i with t[i] <= x < t[i+1] on the element; basis i-3..i are non-zero."""
        left = self.breakpoints_m[np.asarray(element, dtype=int)]
        return np.searchsorted(self.knots, left, side="right") - 1


#: slope of the grading map at a patch edge: the element beside the edge is GRADING_SLOPE * l / m.
#: Pure quadratic grading (slope 0) makes sub-micron elements at 1024 elements, whose stiffness
#: ~EI/h^4 ruins the conditioning; 0.05 keeps them >= 10 um while resolving the ~70 um layer.
GRADING_SLOPE = 0.05


def _graded(start: float, stop: float, n: int, toward_stop: bool, toward_start: bool) -> np.ndarray:
    """n elements on [start, stop], refined toward the flagged end by a fixed quadratic map."""
    s = np.linspace(0.0, 1.0, n + 1)

    def fine_at_zero(u):
        return GRADING_SLOPE * u + (1.0 - GRADING_SLOPE) * u ** 2

    if toward_stop:
        g = 1.0 - fine_at_zero(1.0 - s)
    elif toward_start:
        g = fine_at_zero(s)
    else:
        g = s
    return start + (stop - start) * g


def build_mesh(length_m: float, n_elements: int, breaks_m: tuple[float, ...] = ()) -> Mesh:
    """Mesh of ``n_elements`` with double knots and grading at the patch edges ``breaks_m``.

    With a patch the elements are shared 1/8 left of it, 1/8 on it and 3/4 right of it (the long
    bare span carries the most wavelengths); element counts that are multiples of 8 nest exactly.
    """
    n_elements = int(n_elements)
    if not breaks_m:
        points = np.linspace(0.0, length_m, n_elements + 1)
        doubled: list[float] = []
    else:
        xa, xb = sorted(breaks_m)
        n_left = max(1, int(round(n_elements / 8)))
        n_patch = max(1, int(round(n_elements / 8)))
        n_right = n_elements - n_left - n_patch
        if n_right < 1:
            raise ValueError(f"need at least 3 elements with a patch, got {n_elements}")
        pieces = []
        if xa > 0:
            pieces.append(_graded(0.0, xa, n_left, toward_stop=True, toward_start=False))
        pieces.append(_graded(xa, xb, n_patch, False, False))
        if xb < length_m:
            pieces.append(_graded(xb, length_m, n_right, toward_stop=False, toward_start=True))
        points = np.unique(np.concatenate(pieces))
        doubled = [x for x in (xa, xb) if 0.0 < x < length_m]
    knots = np.sort(np.concatenate([[0.0] * DEGREE, points, [length_m] * DEGREE, doubled]))
    return Mesh(breakpoints_m=points, knots=knots, length_m=float(length_m))


def basis_derivatives(x_m: np.ndarray, span: np.ndarray, knots: np.ndarray,
                      n_derivatives: int = 2) -> np.ndarray:
    """Values and derivatives of the four cubic B-splines non-zero on each point's knot span.

    Parameters
    ----------
    x_m : (n_points,) evaluation points [m]
    span : (n_points,) knot index i with knots[i] <= x < knots[i+1] (see Mesh.span_of_element)
    knots : the open knot vector
    n_derivatives : highest derivative wanted (0..3)

    Returns
    -------
    (n_derivatives + 1, n_points, 4) array; ``[d, p, a]`` is the d-th derivative [1/m^d] of the
    full-basis function ``span[p] - 3 + a`` at ``x_m[p]`` (Cox-de Boor, vectorised over points;
    The NURBS Book, algorithm A2.3).
    """
    x = np.asarray(x_m, dtype=float)
    span = np.asarray(span, dtype=int)
    p = DEGREE
    n_pts = x.size
    ndu = np.zeros((p + 1, p + 1, n_pts))
    ndu[0, 0] = 1.0
    left = np.zeros((p + 1, n_pts))
    right = np.zeros((p + 1, n_pts))
    for j in range(1, p + 1):
        left[j] = x - knots[span + 1 - j]
        right[j] = knots[span + j] - x
        saved = np.zeros(n_pts)
        for r in range(j):
            ndu[j, r] = right[r + 1] + left[j - r]
            temp = ndu[r, j - 1] / ndu[j, r]
            ndu[r, j] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        ndu[j, j] = saved
    ders = np.zeros((n_derivatives + 1, n_pts, p + 1))
    for r in range(p + 1):
        ders[0, :, r] = ndu[r, p]
    for r in range(p + 1):
        s1, s2 = 0, 1
        a = np.zeros((2, p + 1, n_pts))
        a[0, 0] = 1.0
        for k in range(1, n_derivatives + 1):
            d = np.zeros(n_pts)
            rk, pk = r - k, p - k
            if r >= k:
                a[s2, 0] = a[s1, 0] / ndu[pk + 1, rk]
                d = a[s2, 0] * ndu[rk, pk]
            j1 = 1 if rk >= -1 else -rk
            j2 = k - 1 if r - 1 <= pk else p - r
            for j in range(j1, j2 + 1):
                a[s2, j] = (a[s1, j] - a[s1, j - 1]) / ndu[pk + 1, rk + j]
                d = d + a[s2, j] * ndu[rk + j, pk]
            if r <= pk:
                a[s2, k] = -a[s1, k - 1] / ndu[pk + 1, r]
                d = d + a[s2, k] * ndu[r, pk]
            ders[k, :, r] = d
            s1, s2 = s2, s1
    factor = float(p)
    for k in range(1, n_derivatives + 1):
        ders[k] *= factor
        factor *= p - k
    return ders
