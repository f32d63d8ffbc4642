"""Small SVG line charts written as text, for the live page.

Why not matplotlib here: the live page is redrawn after every attempt, and a matplotlib figure costs
0.1-1 s of CPU to build and rasterise (tick objects, text layout, PNG encoding) against a few
milliseconds for these charts (``bench/bench_live.py`` prints both). The browser draws the SVG; the
session report keeps matplotlib's figures. Coordinates are written as integers in tenths of a pixel
(vectorised with numpy), so a chart of twenty 1300-line FRFs is a few hundred kilobytes.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence

import numpy as np

#: matplotlib's tab10, for up to ten curves.
TAB10 = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
         "#17becf")
#: viridis at nine points, interpolated for more curves.
_VIRIDIS = ((68, 1, 84), (71, 44, 122), (59, 81, 139), (44, 113, 142), (33, 144, 141), (39, 173, 129),
            (92, 200, 99), (170, 220, 50), (253, 231, 37))
_Q = 10  # coordinates in tenths of a pixel


def colors(n: int) -> list[str]:
    """``n`` distinguishable colours: tab10 up to ten, else viridis from violet to yellow."""
    if n <= len(TAB10):
        return list(TAB10[:n])
    out = []
    for t in np.linspace(0.0, 1.0, n):
        pos = t * (len(_VIRIDIS) - 1)
        i = min(int(pos), len(_VIRIDIS) - 2)
        w = pos - i
        rgb = [round((1 - w) * a + w * b) for a, b in zip(_VIRIDIS[i], _VIRIDIS[i + 1])]
        out.append("#%02x%02x%02x" % tuple(rgb))
    return out


def nice_ticks(lo: float, hi: float, target: int = 6) -> list[float]:
    """Round tick values (1, 2, 2.5, 5 x 10^k steps) covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    raw = (hi - lo) / max(target - 1, 1)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * power >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    ticks = []
    value = first
    while value <= hi + 1e-9 * step:
        ticks.append(round(value, 10))
        value += step
    return ticks


def _tick_text(value: float) -> str:
    return f"{value:g}"


def db(H: np.ndarray) -> np.ndarray:
    """20 log10 |H| [dB re 1 unit], NaN where |H| is 0 or not finite."""
    mag = np.abs(np.asarray(H))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(mag > 0, 20.0 * np.log10(mag), np.nan)


def db_limits(levels: Sequence[np.ndarray], span_dB: float = 100.0) -> tuple[float, float]:
    """A dB axis from the highest level down at most ``span_dB`` (a velocity FRF falls to -inf at 0 Hz)."""
    finite = np.concatenate([np.asarray(v)[np.isfinite(v)] for v in levels]) if levels else np.array([])
    if finite.size == 0:
        return -1.0, 1.0
    top = float(finite.max())
    return max(float(finite.min()), top - span_dB) - 3.0, top + 5.0


def _envelope(px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Indices of the points that draw the same polyline at this resolution: in each pixel column its
    first, lowest, highest and last point, in order. A 16 k-line FRF across a 600-pixel panel becomes
    at most 2 400 points, and the page's size and drawing time scale with the panel, not the data."""
    if px.size <= 4 * (abs(float(px[-1]) - float(px[0])) + 2):
        return np.arange(px.size)
    column = np.floor(px).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, column[1:] != column[:-1]])
    ends = np.r_[starts[1:], px.size] - 1
    lowest = np.minimum.reduceat(py, starts)
    highest = np.maximum.reduceat(py, starts)
    # the first index in each column reaching its lowest / highest value
    order = np.arange(px.size)
    at_low = np.where(py == np.repeat(lowest, np.diff(np.r_[starts, px.size])), order, px.size)
    at_high = np.where(py == np.repeat(highest, np.diff(np.r_[starts, px.size])), order, px.size)
    low_index = np.minimum.reduceat(at_low, starts)
    high_index = np.minimum.reduceat(at_high, starts)
    return np.unique(np.concatenate([starts, ends, low_index, high_index]))


class Panel:
    """One plot area of a chart: axes, ticks, grid and the curves drawn in it (data coordinates)."""

    def __init__(self, x: float, y: float, width: float, height: float, xlim: tuple[float, float],
                 ylim: tuple[float, float], *, ylabel: str = "", xlabel: str = "", title: str = "",
                 yticks: Sequence[float] | None = None, xtick_labels: bool = True) -> None:
        self.x, self.y, self.width, self.height = x, y, width, height
        self.xlim = (float(xlim[0]), float(xlim[1]) if xlim[1] > xlim[0] else float(xlim[0]) + 1.0)
        self.ylim = (float(ylim[0]), float(ylim[1]) if ylim[1] > ylim[0] else float(ylim[0]) + 1.0)
        self.ylabel, self.xlabel, self.title = ylabel, xlabel, title
        self.yticks = list(yticks) if yticks is not None else nice_ticks(*self.ylim, target=5)
        self.xtick_labels = xtick_labels
        self._items: list[str] = []

    def _px(self, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        (x0, x1), (y0, y1) = self.xlim, self.ylim
        px = self.x + (np.asarray(xs, dtype=float) - x0) / (x1 - x0) * self.width
        py = self.y + self.height - (np.asarray(ys, dtype=float) - y0) / (y1 - y0) * self.height
        return px, py

    def line(self, xs: np.ndarray, ys: np.ndarray, color: str, *, width: float = 1.0, dash: str = "",
             label: str = "") -> None:
        """A polyline; NaN values break it into pieces."""
        px, py = self._px(xs, ys)
        ok = np.isfinite(px) & np.isfinite(py)
        # keep far-off values finite for the renderer; the clip path hides them
        py = np.clip(py, self.y - 10 * self.height, self.y + 11 * self.height)
        pieces = np.split(np.arange(px.size), np.flatnonzero(np.diff(ok.astype(np.int8)) != 0) + 1)
        attrs = f'fill="none" stroke="{color}" stroke-width="{width * _Q:g}"' + \
            (f' stroke-dasharray="{dash}"' if dash else "")
        tip = f"<title>{html.escape(label)}</title>" if label else ""
        for piece in pieces:
            if piece.size < 2 or not ok[piece[0]]:
                continue
            keep = piece[_envelope(px[piece], py[piece])]
            coords = np.column_stack([px[keep], py[keep]]) * _Q
            text = " ".join(map(str, np.rint(coords).astype(np.int64).ravel().tolist()))
            self._items.append(f'<polyline {attrs} points="{text}">{tip}</polyline>')

    def markers(self, xs: np.ndarray, ys: np.ndarray, color: str, *, radius: float = 3.0, label: str = "",
                hollow: bool = False) -> None:
        px, py = self._px(xs, ys)
        fill = "none" if hollow else color
        tip = f"<title>{html.escape(label)}</title>" if label else ""
        for cx, cy in zip(px, py):
            if math.isfinite(cx) and math.isfinite(cy):
                self._items.append(f'<circle cx="{cx * _Q:.0f}" cy="{cy * _Q:.0f}" r="{radius * _Q:g}" '
                                   f'fill="{fill}" stroke="{color}" stroke-width="{_Q:g}">{tip}</circle>')

    def render(self, clip_id: str) -> str:
        q = _Q
        x, y, w, h = self.x * q, self.y * q, self.width * q, self.height * q
        out = [f'<clipPath id="{clip_id}"><rect x="{x:.0f}" y="{y:.0f}" width="{w:.0f}" height="{h:.0f}"/></clipPath>',
               f'<rect x="{x:.0f}" y="{y:.0f}" width="{w:.0f}" height="{h:.0f}" fill="#fff" stroke="#444" '
               f'stroke-width="{q}"/>']
        for value in nice_ticks(*self.xlim, target=8):
            px = self._px(np.array([value]), np.array([self.ylim[0]]))[0][0] * q
            out.append(f'<line x1="{px:.0f}" y1="{y:.0f}" x2="{px:.0f}" y2="{y + h:.0f}" stroke="#ddd" '
                       f'stroke-width="{q}"/>')
            if self.xtick_labels:
                out.append(f'<text x="{px:.0f}" y="{y + h + 13 * q:.0f}" text-anchor="middle">{_tick_text(value)}</text>')
        for value in self.yticks:
            if not self.ylim[0] - 1e-9 <= value <= self.ylim[1] + 1e-9:
                continue
            py = self._px(np.array([self.xlim[0]]), np.array([value]))[1][0] * q
            out.append(f'<line x1="{x:.0f}" y1="{py:.0f}" x2="{x + w:.0f}" y2="{py:.0f}" stroke="#ddd" '
                       f'stroke-width="{q}"/>')
            out.append(f'<text x="{x - 4 * q:.0f}" y="{py + 4 * q:.0f}" text-anchor="end">{_tick_text(value)}</text>')
        out.append(f'<g clip-path="url(#{clip_id})">' + "".join(self._items) + "</g>")
        if self.ylabel:
            cx, cy = x - 42 * q, y + h / 2
            out.append(f'<text x="{cx:.0f}" y="{cy:.0f}" text-anchor="middle" transform="rotate(-90 {cx:.0f} '
                       f'{cy:.0f})">{html.escape(self.ylabel)}</text>')
        if self.xlabel:
            out.append(f'<text x="{x + w / 2:.0f}" y="{y + h + 28 * q:.0f}" text-anchor="middle">'
                       f"{html.escape(self.xlabel)}</text>")
        if self.title:
            out.append(f'<text x="{x + w / 2:.0f}" y="{y - 6 * q:.0f}" text-anchor="middle" font-weight="bold">'
                       f"{html.escape(self.title)}</text>")
        return "".join(out)


def chart(panels: Sequence[Panel], width: float, height: float, *, element_id: str,
          legend: Sequence[tuple[str, str, str]] = (), label: str = "") -> str:
    """The ``<svg>`` of ``panels``; ``legend`` rows are (colour, dash, text), drawn at the top right."""
    q = _Q
    body = [panel.render(f"{element_id}-clip{i}") for i, panel in enumerate(panels)]
    if legend and panels:
        first = panels[0]
        lx, ly = (first.x + first.width - 8) * q, (first.y + 8) * q
        rows = []
        for i, (color, dash, text) in enumerate(legend):
            yy = ly + (i * 14 + 6) * q
            dash_attr = f' stroke-dasharray="{dash}"' if dash else ""
            rows.append(f'<line x1="{lx - 215 * q:.0f}" y1="{yy:.0f}" x2="{lx - 195 * q:.0f}" y2="{yy:.0f}" '
                        f'stroke="{color}" stroke-width="{2 * q}"{dash_attr}/>'
                        f'<text x="{lx - 190 * q:.0f}" y="{yy + 4 * q:.0f}">{html.escape(text)}</text>')
        box = (f'<rect x="{lx - 220 * q:.0f}" y="{ly - 2 * q:.0f}" width="{220 * q}" height="{(14 * len(legend) + 4) * q}" '
               f'fill="#fff" fill-opacity="0.85" stroke="#bbb" stroke-width="{q}"/>')
        body.append(box + "".join(rows))
    return (f'<svg id="{html.escape(element_id)}" viewBox="0 0 {width * q:.0f} {height * q:.0f}" width="100%" '
            f'style="max-width:{width:.0f}px" font-family="sans-serif" font-size="{11 * q}" role="img" '
            f'aria-label="{html.escape(label)}">' + "".join(body) + "</svg>")
