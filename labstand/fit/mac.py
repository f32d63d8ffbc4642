"""Modal assurance criterion between two sets of mode shapes."""

from __future__ import annotations

from itertools import permutations

import numpy as np

from labstand.modal_view import mac_matrix  # noqa: F401  (one MAC for the fit and the views; labstand.fit exports it)

#: Up to this many columns on the shorter side the assignment is found by enumeration (exact, and
#: scipy.optimize, which takes longer to import than a fit runs, stays unloaded).
_ENUMERATE_UP_TO = 6


def pair_modes(mac: np.ndarray, freq_a_Hz: np.ndarray | None = None, freq_b_Hz: np.ndarray | None = None,
               freq_weight: float = 0.0) -> list[tuple[int, int]]:
    """Pairs (i, j) of columns matched one to one by greatest MAC (optionally penalising frequency distance).

    ``freq_weight`` subtracts ``freq_weight * |ln(f_a / f_b)|`` from the MAC before assignment, so
    among similar shapes the closer frequency wins.
    """
    score = np.array(mac, dtype=float)
    if freq_weight and freq_a_Hz is not None and freq_b_Hz is not None:
        score = score - freq_weight * np.abs(np.log(np.outer(freq_a_Hz, 1.0 / np.asarray(freq_b_Hz))))
    rows, cols = _best_assignment(score)
    return sorted(zip(rows, cols))


def _best_assignment(score: np.ndarray) -> tuple[list[int], list[int]]:
    """Rows and columns of the one-to-one matching with the greatest total score."""
    n_a, n_b = score.shape
    if min(n_a, n_b) > _ENUMERATE_UP_TO:
        from scipy.optimize import linear_sum_assignment

        rows, cols = linear_sum_assignment(-score)
        return rows.tolist(), cols.tolist()
    if n_a <= n_b:
        best = max(permutations(range(n_b), n_a), key=lambda cols: sum(score[i, c] for i, c in enumerate(cols)))
        return list(range(n_a)), list(best)
    best = max(permutations(range(n_a), n_b), key=lambda rows: sum(score[r, j] for j, r in enumerate(rows)))
    order = sorted(range(n_b), key=lambda j: best[j])
    return [best[j] for j in order], order
