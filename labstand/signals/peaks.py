"""Local maxima of a sampled curve and their topographic prominence, as ``scipy.signal.find_peaks``
defines them (``prominence=``, no window), in numpy.

Why not scipy.signal: importing it costs 1.5-2 s on a small machine (its array-API layer parses
hundreds of docstrings), more than the report or the fit of a dry run spends on everything else
besides; these functions are all the report, the fit and the live view need from it. The tests compare
them with scipy.signal on random and plateau-rich curves (``tests/test_signals_peaks.py``).
"""

from __future__ import annotations

import numpy as np


def local_maxima(x: np.ndarray) -> np.ndarray:
    """Indices of the local maxima of ``x`` (1-D): samples higher than both neighbours; a flat top
    counts once, at its middle sample (rounded down), if the samples around the flat run are lower.
    The first and last samples are never maxima."""
    x = np.asarray(x, dtype=float)
    if x.size < 3:
        return np.zeros(0, dtype=np.intp)
    # runs of equal values: compare each run with the runs before and after it
    starts = np.flatnonzero(np.r_[True, x[1:] != x[:-1]])
    ends = np.r_[starts[1:], x.size] - 1
    values = x[starts]
    inner = np.arange(1, values.size - 1)
    peak_runs = inner[(values[inner] > values[inner - 1]) & (values[inner] > values[inner + 1])]
    return (starts[peak_runs] + ends[peak_runs]) // 2


def _nearest_higher_peak(x: np.ndarray, peaks: np.ndarray, step: int) -> np.ndarray:
    """For each peak, the nearest of the peaks and the two end samples, in the direction ``step`` (-1:
    left, +1: right), that is strictly higher than it, or the end sample if none is.

    The lowest point between a peak and the nearest strictly higher *sample* is also the lowest
    between the peak and this candidate: every sample strictly higher than the peak lies on the
    flank of a higher hill, whose top is a local maximum or an end sample, and between that top and
    the first higher sample nothing is lower than the peak. So one pass over the peaks (a stack of
    those not yet overtaken) replaces a pass over every sample."""
    candidates = np.unique(np.r_[0, peaks, x.size - 1])
    if step > 0:
        candidates = candidates[::-1]
    values = x[candidates].tolist()
    index = candidates.tolist()
    out = np.empty(candidates.size, dtype=np.intp)
    stack: list[int] = []      # positions in candidates, their values strictly decreasing
    for k, v in enumerate(values):
        while stack and values[stack[-1]] <= v:
            stack.pop()
        out[k] = index[stack[-1]] if stack else index[0]
        stack.append(k)
    # the answer for each peak (the two ends were candidates only)
    return out[np.searchsorted(candidates, peaks)] if step < 0 else \
        out[::-1][np.searchsorted(candidates[::-1], peaks)]


def peak_prominences(x: np.ndarray, peaks: np.ndarray) -> np.ndarray:
    """Prominence of each peak: its height above the higher of the two lowest points between it and the
    nearest strictly higher sample on each side (or the curve's end), as scipy.signal.peak_prominences."""
    x = np.asarray(x, dtype=float)
    peaks = np.asarray(peaks, dtype=np.intp)
    if peaks.size == 0:
        return np.zeros(0)
    left = _nearest_higher_peak(x, peaks, -1)     # the lowest point is searched in [left, peak] ...
    right = _nearest_higher_peak(x, peaks, +1)    # ... and in [peak, right]
    lowest = _RangeMin(x)
    return x[peaks] - np.maximum(lowest(left, peaks), lowest(peaks, right))


class _RangeMin:
    """Minimum of x over inclusive index ranges [lo, hi], many at once: a sparse table of the minima of
    every power-of-two window, so that each query is the smaller of two overlapping windows."""

    def __init__(self, x: np.ndarray) -> None:
        self.levels = [x]
        width = 1
        while 2 * width <= x.size:
            previous = self.levels[-1]
            self.levels.append(np.minimum(previous[:-width], previous[width:]))
            width *= 2

    def __call__(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        length = hi - lo + 1
        k = np.floor(np.log2(length)).astype(np.intp)
        out = np.empty(lo.size)
        for level in np.unique(k):
            sel = k == level
            table = self.levels[level]
            out[sel] = np.minimum(table[lo[sel]], table[hi[sel] - (1 << level) + 1])
        return out


def find_peaks(x: np.ndarray, *, prominence: float) -> tuple[np.ndarray, np.ndarray]:
    """Local maxima of ``x`` with prominence >= ``prominence``: (indices, prominences), in index order."""
    peaks = local_maxima(x)
    prominences = peak_prominences(x, peaks)
    keep = prominences >= prominence
    return peaks[keep], prominences[keep]
