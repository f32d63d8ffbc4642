"""Small SVG charts written as text, for the live page and the session report.

Why not matplotlib here: the live page is redrawn after every attempt, and a matplotlib figure costs
0.1-1 s of CPU to build and rasterise (tick objects, text layout, PNG encoding) against a few
milliseconds for these charts (``bench/bench_live.py`` prints both); the dry run's report spent
5 s of its 8 s rasterising twelve figures. The browser draws the SVG, sharp at any zoom. Coordinates
are written as integers in tenths of a pixel (vectorised with numpy), and a line keeps only the points
that draw it at this resolution, so a chart of twenty 16 k-line FRFs is a few hundred kilobytes.

A chart is :class:`Panel` s (axes in pixel boxes, data coordinates inside, optionally a logarithmic
or a second y axis) joined by :func:`chart` into one ``<svg>`` element.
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


def decade_ticks(lo: float, hi: float) -> list[float]:
    """Powers of ten within [lo, hi] (both > 0), thinned to at most seven."""
    if not (lo > 0 and hi > lo and math.isfinite(hi)):
        return []
    first, last = math.ceil(math.log10(lo) - 1e-9), math.floor(math.log10(hi) + 1e-9)
    step = max(1, math.ceil((last - first + 1) / 7))
    return [10.0 ** k for k in range(first, last + 1, step)]


def _log_tick_text(value: float) -> str:
    return f"1e{round(math.log10(value))}"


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


def _four_digit_table() -> tuple[np.ndarray, np.ndarray]:
    n = np.arange(10000)
    digits = (n[:, None] // np.array([1000, 100, 10, 1])) % 10 + ord("0")
    significant = n[:, None] >= np.array([1000, 100, 10, 1])
    significant[:, 3] = True                            # 0 is written as "0"
    return digits.astype(np.uint8), significant


_FOUR_DIGITS, _SIGNIFICANT = _four_digit_table()


def int_text(values: np.ndarray) -> str:
    """Integers as decimal text separated by spaces: the same text as ``" ".join(map(str, values))``,
    assembled by numpy from a table of four-digit groups (two integer divisions per number, where
    ``str`` pays a Python call), for the hundreds of thousands of coordinates of a page."""
    v = np.asarray(values, dtype=np.int64).ravel()
    if v.size == 0:
        return ""
    magnitude = np.abs(v)
    if magnitude.max() >= 10 ** 8:
        return " ".join(map(str, v.tolist()))
    high, low = np.divmod(magnitude, 10000)
    cells = np.empty((v.size, 10), dtype=np.uint8)
    mask = np.empty((v.size, 10), dtype=bool)
    cells[:, 0], mask[:, 0] = ord("-"), v < 0
    cells[:, 1:5], mask[:, 1:5] = _FOUR_DIGITS[high], _SIGNIFICANT[high] & (high > 0)[:, None]
    cells[:, 5:9], mask[:, 5:9] = _FOUR_DIGITS[low], _SIGNIFICANT[low] | (high > 0)[:, None]
    cells[:, 9], mask[:, 9] = ord(" "), True
    return cells[mask].tobytes()[:-1].decode("ascii")


def _envelope(px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Indices of the points that draw the same polyline at this resolution: in each pixel column its
    first, lowest, highest and last point, in order; a column the line crosses within one pixel keeps
    its first point only. A 16 k-line FRF across a 600-pixel panel becomes at most 2 400 points, and the
    page's size and drawing time scale with the panel, not the data."""
    if px.size <= 4 * (abs(float(px[-1]) - float(px[0])) + 2):
        return np.arange(px.size)
    column = np.floor(px).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, column[1:] != column[:-1]])
    counts = np.diff(np.r_[starts, px.size])
    ends = starts + counts - 1
    lowest = np.minimum.reduceat(py, starts)
    highest = np.maximum.reduceat(py, starts)
    # the first index in each column reaching its lowest / highest value
    order = np.arange(px.size)
    low_index = np.minimum.reduceat(np.where(py == np.repeat(lowest, counts), order, px.size), starts)
    high_index = np.minimum.reduceat(np.where(py == np.repeat(highest, counts), order, px.size), starts)
    # per column: first, the extremes in the order they come, last (each within [first, last], so the
    # rows are in order and one pass removes repeats; no sort)
    rows = np.column_stack([starts, np.minimum(low_index, high_index), np.maximum(low_index, high_index), ends])
    flat = highest - lowest < 1.0
    rows[flat, 1:] = starts[flat, None]
    rows[-1, 3] = px.size - 1
    keep = rows.ravel()
    return keep[np.r_[True, keep[1:] != keep[:-1]]]


class Panel:
    """One plot area of a chart: axes, ticks, grid and what is drawn in it (data coordinates).

    ``xticks``/``yticks`` are values, or (value, label) pairs for categorical axes; ``ylog`` makes the
    y axis logarithmic (``ylim`` in data units, > 0). ``y2lim`` adds a second y axis on the right,
    for items drawn with ``right=True`` (``y2log``: logarithmic).
    """

    def __init__(self, x: float, y: float, width: float, height: float, xlim: tuple[float, float],
                 ylim: tuple[float, float], *, ylabel: str = "", xlabel: str = "", title: str = "",
                 yticks: Sequence[float] | Sequence[tuple[float, str]] | None = None, xtick_labels: bool = True,
                 xticks: Sequence[tuple[float, str]] | None = None, ylog: bool = False,
                 y2lim: tuple[float, float] | None = None, y2log: bool = False, y2label: str = "",
                 grid: bool = True) -> None:
        self.x, self.y, self.width, self.height = x, y, width, height
        self.xlim = (float(xlim[0]), float(xlim[1]) if xlim[1] > xlim[0] else float(xlim[0]) + 1.0)
        self.ylog = ylog
        self.ylim = _limits(ylim, ylog)
        self.ylabel, self.xlabel, self.title = ylabel, xlabel, title
        if yticks is None:
            yticks = decade_ticks(*self.ylim) if ylog else nice_ticks(*self.ylim, target=5)
        self.yticks = [t if isinstance(t, tuple) else (float(t), (_log_tick_text if ylog else _tick_text)(float(t)))
                       for t in yticks]
        self.xticks = list(xticks) if xticks is not None else \
            [(v, _tick_text(v)) for v in nice_ticks(*self.xlim, target=8)]
        self.xtick_labels = xtick_labels
        self.y2log, self.y2label = y2log, y2label
        self.y2lim = _limits(y2lim, y2log) if y2lim is not None else None
        self.grid = grid
        self._items: list[str] = []
        self._legend: list[tuple[str, str, str, str]] = []
        self._legend_corner = "upper right"

    def _py(self, ys: np.ndarray, right: bool = False) -> np.ndarray:
        log, (y0, y1) = (self.y2log, self.y2lim) if right and self.y2lim is not None else (self.ylog, self.ylim)
        ys = np.asarray(ys, dtype=float)
        if log:
            with np.errstate(divide="ignore", invalid="ignore"):
                ys = np.where(ys > 0, np.log10(np.where(ys > 0, ys, 1.0)), np.nan)
            y0, y1 = math.log10(y0), math.log10(y1)
        return self.y + self.height - (ys - y0) / (y1 - y0) * self.height

    def _px(self, xs: np.ndarray, ys: np.ndarray, right: bool = False) -> tuple[np.ndarray, np.ndarray]:
        x0, x1 = self.xlim
        px = self.x + (np.asarray(xs, dtype=float) - x0) / (x1 - x0) * self.width
        return px, self._py(ys, right)

    def line(self, xs: np.ndarray, ys: np.ndarray, color: str, *, width: float = 1.0, dash: str = "",
             label: str = "", right: bool = False) -> None:
        """A polyline; NaN values break it into pieces."""
        px, py = self._px(xs, ys, right)
        ok = np.isfinite(px) & np.isfinite(py)
        # keep far-off values finite for the renderer; the clip path hides them
        py = np.clip(py, self.y - 10 * self.height, self.y + 11 * self.height)
        pieces = np.split(np.arange(px.size), np.flatnonzero(np.diff(ok.astype(np.int8)) != 0) + 1)
        attrs = f'fill="none" stroke="{color}" stroke-width="{width * _Q:g}"' + \
            (f' stroke-dasharray="{_dash(dash)}"' if dash else "")
        tip = f"<title>{html.escape(label)}</title>" if label else ""
        for piece in pieces:
            if piece.size < 2 or not ok[piece[0]]:
                continue
            keep = piece[_envelope(px[piece], py[piece])]
            coords = np.column_stack([px[keep], py[keep]]) * _Q
            text = int_text(np.rint(coords))
            self._items.append(f'<polyline {attrs} points="{text}">{tip}</polyline>')

    def markers(self, xs: np.ndarray, ys: np.ndarray, color: str, *, radius: float = 3.0, label: str = "",
                hollow: bool = False, shape: str = "circle", right: bool = False) -> None:
        """Markers at (xs, ys): ``shape`` 'circle', 'square', 'plus' or 'dot' (a small filled circle)."""
        px, py = self._px(xs, ys, right)
        ok = np.isfinite(px) & np.isfinite(py)
        tip = f"<title>{html.escape(label)}</title>" if label else ""
        path = _marker_path(px[ok] * _Q, py[ok] * _Q, radius * _Q, color, shape=shape, hollow=hollow, tip=tip)
        if path:
            self._items.append(path)

    def bars(self, xs: np.ndarray, heights: np.ndarray, width: float, colors: Sequence[str] | str, *,
             label: str = "") -> None:
        """Vertical bars centred on ``xs``, ``width`` in data units, from 0 (or the axis bottom) up."""
        xs, heights = np.asarray(xs, dtype=float), np.asarray(heights, dtype=float)
        fills = [colors] * xs.size if isinstance(colors, str) else list(colors)
        base = self._py(np.array([max(0.0, self.ylim[0]) if not self.ylog else self.ylim[0]]))[0]
        for x, h, fill in zip(xs, heights, fills):
            if not (math.isfinite(x) and math.isfinite(h)):
                continue
            left, right = self._px(np.array([x - width / 2, x + width / 2]), np.zeros(2))[0]
            top = float(self._py(np.array([h]))[0])
            y0, y1 = sorted((top, base))
            tip = f"<title>{html.escape(label or f'{h:g}')}</title>"
            self._items.append(f'<rect x="{left * _Q:.0f}" y="{y0 * _Q:.0f}" width="{max(right - left, 0.5) * _Q:.0f}" '
                               f'height="{max(y1 - y0, 0.0) * _Q:.0f}" fill="{fill}">{tip}</rect>')

    def hline(self, value: float, color: str, *, dash: str = "", width: float = 1.0, x_range: tuple[float, float]
              | None = None) -> None:
        """A horizontal line at ``value`` across the panel (or over ``x_range``)."""
        lo, hi = x_range if x_range is not None else self.xlim
        self.line(np.array([lo, hi]), np.array([value, value]), color, dash=dash, width=width)

    def vline(self, value: float, color: str, *, dash: str = "", width: float = 1.0) -> None:
        px = self._px(np.array([value]), np.zeros(1))[0][0]
        if math.isfinite(px):
            self._items.append(f'<line x1="{px * _Q:.0f}" y1="{self.y * _Q:.0f}" x2="{px * _Q:.0f}" '
                               f'y2="{(self.y + self.height) * _Q:.0f}" stroke="{color}" stroke-width="{width * _Q:g}"'
                               + (f' stroke-dasharray="{_dash(dash)}"' if dash else "") + "/>")

    def text(self, x_fraction: float, y_fraction: float, text: str, *, anchor: str = "start") -> None:
        """Text at a position given as fractions of the panel (0, 0 = lower left)."""
        tx, ty = self.x + x_fraction * self.width, self.y + (1.0 - y_fraction) * self.height
        self._items.append(f'<text x="{tx * _Q:.0f}" y="{ty * _Q:.0f}" text-anchor="{anchor}">{html.escape(text)}</text>')

    def cells(self, values: np.ndarray, *, vmin: float = 0.0, vmax: float = 1.0, digits: int = 2) -> None:
        """A matrix as coloured cells with their values written in (row 0 at the top; white to blue).

        The panel's limits should be (-0.5, n_cols - 0.5) and (n_rows - 0.5, -0.5) flipped: use
        :func:`matrix_panel`."""
        for (i, j), value in np.ndenumerate(np.asarray(values, dtype=float)):
            t = 0.0 if not math.isfinite(value) else min(max((value - vmin) / (vmax - vmin), 0.0), 1.0)
            rgb = tuple(round(a + t * (b - a)) for a, b in zip((247, 251, 255), (8, 48, 107)))
            (x0, x1), (y0, y1) = self._px(np.array([j - 0.5, j + 0.5]), np.array([i - 0.5, i + 0.5]))
            ya, yb = sorted((y0, y1))
            self._items.append(f'<rect x="{x0 * _Q:.0f}" y="{ya * _Q:.0f}" width="{(x1 - x0) * _Q:.0f}" '
                               f'height="{(yb - ya) * _Q:.0f}" fill="#%02x%02x%02x"/>' % rgb)
            ink = "#fff" if t > 0.6 else "#000"
            self._items.append(f'<text x="{(x0 + x1) / 2 * _Q:.0f}" y="{((ya + yb) / 2 + 4) * _Q:.0f}" '
                               f'text-anchor="middle" fill="{ink}">{value:.{digits}f}</text>')

    def legend(self, rows: Sequence[tuple[str, str, str] | tuple[str, str, str, str]], *,
               corner: str = "upper right") -> None:
        """Legend rows (colour, dash, text[, kind]); kind 'line' (default), 'circle' (filled), 'ring' (a hollow
        circle), 'square' (hollow), 'plus', 'bar'."""
        self._legend = [(r[0], r[1], r[2], r[3] if len(r) > 3 else "line") for r in rows]  # type: ignore[misc]
        self._legend_corner = corner

    def _render_legend(self) -> str:
        if not self._legend:
            return ""
        q = _Q
        longest = max(len(text) for _, _, text, _ in self._legend)
        box_w = min(max(60.0, 6.2 * longest + 32.0), self.width - 8.0)
        box_h = 14.0 * len(self._legend) + 4.0
        left = self.x + self.width - 6.0 - box_w if "right" in self._legend_corner else self.x + 6.0
        top = self.y + 6.0 if "upper" in self._legend_corner else self.y + self.height - 6.0 - box_h
        out = [f'<rect x="{left * q:.0f}" y="{top * q:.0f}" width="{box_w * q:.0f}" height="{box_h * q:.0f}" '
               f'fill="#fff" fill-opacity="0.85" stroke="#bbb" stroke-width="{q}"/>']
        for i, (color, dash, text, kind) in enumerate(self._legend):
            yy = (top + 2.0 + i * 14.0 + 7.0) * q
            x0 = (left + 5.0) * q
            if kind == "line":
                dash_attr = f' stroke-dasharray="{_dash(dash)}"' if dash else ""
                out.append(f'<line x1="{x0:.0f}" y1="{yy:.0f}" x2="{x0 + 20 * q:.0f}" y2="{yy:.0f}" stroke="{color}" '
                           f'stroke-width="{2 * q}"{dash_attr}/>')
            elif kind == "bar":
                out.append(f'<rect x="{x0 + 4 * q:.0f}" y="{yy - 5 * q:.0f}" width="{12 * q}" height="{10 * q}" '
                           f'fill="{color}"/>')
            else:
                shape = "circle" if kind == "ring" else kind
                out.append(_marker_path(np.array([x0 + 10 * q]), np.array([yy]), 3.0 * q, color, shape=shape,
                                        hollow=kind != "circle"))
            out.append(f'<text x="{x0 + 25 * q:.0f}" y="{yy + 4 * q:.0f}">{html.escape(text)}</text>')
        return "".join(out)

    def render(self, clip_id: str) -> str:
        q = _Q
        x, y, w, h = self.x * q, self.y * q, self.width * q, self.height * q
        out = [f'<clipPath id="{clip_id}"><rect x="{x:.0f}" y="{y:.0f}" width="{w:.0f}" height="{h:.0f}"/></clipPath>',
               f'<rect x="{x:.0f}" y="{y:.0f}" width="{w:.0f}" height="{h:.0f}" fill="#fff" stroke="#444" '
               f'stroke-width="{q}"/>']
        for value, label in self.xticks:
            px = self._px(np.array([value]), np.array([1.0]))[0][0] * q
            if not x - 1 <= px <= x + w + 1:
                continue
            if self.grid:
                out.append(f'<line x1="{px:.0f}" y1="{y:.0f}" x2="{px:.0f}" y2="{y + h:.0f}" stroke="#ddd" '
                           f'stroke-width="{q}"/>')
            if self.xtick_labels:
                out.append(f'<text x="{px:.0f}" y="{y + h + 13 * q:.0f}" text-anchor="middle">{html.escape(label)}</text>')
        for value, label in self.yticks:
            py = float(self._py(np.array([value]))[0]) * q
            if not (math.isfinite(py) and y - 1 <= py <= y + h + 1):
                continue
            if self.grid:
                out.append(f'<line x1="{x:.0f}" y1="{py:.0f}" x2="{x + w:.0f}" y2="{py:.0f}" stroke="#ddd" '
                           f'stroke-width="{q}"/>')
            out.append(f'<text x="{x - 4 * q:.0f}" y="{py + 4 * q:.0f}" text-anchor="end">{html.escape(label)}</text>')
        if self.y2lim is not None:
            ticks = decade_ticks(*self.y2lim) if self.y2log else nice_ticks(*self.y2lim, target=5)
            for value in ticks:
                py = float(self._py(np.array([value]), right=True)[0]) * q
                if math.isfinite(py) and y - 1 <= py <= y + h + 1:
                    text = (_log_tick_text if self.y2log else _tick_text)(value)
                    out.append(f'<text x="{x + w + 4 * q:.0f}" y="{py + 4 * q:.0f}">{text}</text>')
        out.append(f'<g clip-path="url(#{clip_id})">' + "".join(self._items) + "</g>")
        if self.ylabel:
            cx, cy = x - 42 * q, y + h / 2
            out.append(f'<text x="{cx:.0f}" y="{cy:.0f}" text-anchor="middle" transform="rotate(-90 {cx:.0f} '
                       f'{cy:.0f})">{html.escape(self.ylabel)}</text>')
        if self.y2label:
            cx, cy = x + w + 46 * q, y + h / 2
            out.append(f'<text x="{cx:.0f}" y="{cy:.0f}" text-anchor="middle" transform="rotate(90 {cx:.0f} '
                       f'{cy:.0f})">{html.escape(self.y2label)}</text>')
        if self.xlabel:
            out.append(f'<text x="{x + w / 2:.0f}" y="{y + h + 28 * q:.0f}" text-anchor="middle">'
                       f"{html.escape(self.xlabel)}</text>")
        if self.title:
            out.append(f'<text x="{x + w / 2:.0f}" y="{y - 6 * q:.0f}" text-anchor="middle" font-weight="bold">'
                       f"{html.escape(self.title)}</text>")
        out.append(self._render_legend())
        return "".join(out)


def _marker_path(px: np.ndarray, py: np.ndarray, r: float, color: str, *, shape: str, hollow: bool,
                 tip: str = "") -> str:
    """One ``<path>`` of markers centred on (px, py), radius ``r`` (all in tenths of a pixel); '' for none.
    ``shape`` 'circle', 'square', 'plus' or 'dot' (a small filled circle)."""
    if shape == "plus":
        d = "".join(f"M{cx - r:.0f} {cy:.0f}h{2 * r:.0f}M{cx:.0f} {cy - r:.0f}v{2 * r:.0f}" for cx, cy in zip(px, py))
        return f'<path d="{d}" stroke="{color}" stroke-width="{_Q:g}" fill="none">{tip}</path>' if d else ""
    if shape == "square":
        d = "".join(f"M{cx - r:.0f} {cy - r:.0f}h{2 * r:.0f}v{2 * r:.0f}h{-2 * r:.0f}z" for cx, cy in zip(px, py))
    else:
        rr = 0.5 * r if shape == "dot" else r
        d = "".join(f"M{cx - rr:.0f} {cy:.0f}a{rr:.0f} {rr:.0f} 0 1 0 {2 * rr:.0f} 0a{rr:.0f} {rr:.0f} 0 1 0 "
                    f"{-2 * rr:.0f} 0" for cx, cy in zip(px, py))
    fill = "none" if hollow else color
    return f'<path d="{d}" fill="{fill}" stroke="{color}" stroke-width="{_Q:g}">{tip}</path>' if d else ""


def _limits(lim: tuple[float, float], log: bool) -> tuple[float, float]:
    """Axis limits that can be drawn: a reversed pair stays reversed (a matrix's rows run down)."""
    lo, hi = float(lim[0]), float(lim[1])
    if log:
        lo = lo if lo > 0 and math.isfinite(lo) else 1e-12
        hi = hi if hi > lo and math.isfinite(hi) else lo * 10.0
        return lo, hi
    return lo, hi if math.isfinite(hi) and hi != lo else lo + 1.0


def _dash(dash: str) -> str:
    """matplotlib's line styles as SVG dash arrays (in tenths of a pixel); anything else is used as given."""
    return {"--": "50 30", ":": "10 25", "-.": "50 20 10 20"}.get(dash, dash)


def matrix_panel(x: float, y: float, size: float, shape: tuple[int, int], *, title: str = "", xlabel: str = "",
                 ylabel: str = "") -> Panel:
    """A panel for :meth:`Panel.cells`: one cell per matrix entry, labelled 1…n (row 1 at the top)."""
    rows, cols = shape
    return Panel(x, y, size * cols / max(rows, cols), size * rows / max(rows, cols), (-0.5, cols - 0.5),
                 (rows - 0.5, -0.5), title=title, xlabel=xlabel, ylabel=ylabel, grid=False,
                 xticks=[(j, str(j + 1)) for j in range(cols)], yticks=[(i, str(i + 1)) for i in range(rows)])


def chart(panels: Sequence[Panel], width: float, height: float, *, element_id: str,
          legend: Sequence[tuple[str, str, str]] = (), label: str = "") -> str:
    """The ``<svg>`` of ``panels`` (``width`` x ``height`` pixels); ``legend`` rows (colour, dash, text) go to
    the first panel's upper right."""
    if legend and panels:
        panels[0].legend(legend)
    q = _Q
    body = [panel.render(f"{element_id}-clip{k}") for k, panel in enumerate(panels)]
    return (f'<svg id="{html.escape(element_id)}" viewBox="0 0 {width * q:.0f} {height * q:.0f}" width="100%" '
            f'style="max-width:{width:.0f}px" font-family="sans-serif" font-size="{11 * q}" role="img" '
            f'aria-label="{html.escape(label)}">' + "".join(body) + "</svg>")
