"""matplotlib figures for the PNG files some commands write beside the report (``labstand burst --png``,
``labstand study``): a file to attach to a log or a paper. The session report itself draws SVG
(:mod:`labstand.report.plots`). matplotlib is imported here, only by the modules that draw PNGs.
"""

from __future__ import annotations

import io

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from labstand.svgchart import db_limits


def agg_figure(width_in: float = 9.0, height_in: float = 5.0) -> Figure:
    """A Figure on the Agg canvas (no pyplot, no display) with fixed margins in inches."""
    # fixed margins, not constrained layout: the layout engine costs a second full draw per figure
    fig = Figure(figsize=(width_in, height_in), dpi=90)
    fig.subplots_adjust(left=0.95 / width_in, right=1 - 0.25 / width_in, top=1 - 0.4 / height_in,
                        bottom=0.6 / height_in, hspace=0.25)
    FigureCanvasAgg(fig)
    return fig


def clip_db(ax, level_dB: np.ndarray, span_dB: float = 100.0) -> None:
    """Keep the dB axis to ``span_dB`` below the highest level: a velocity FRF falls to -inf dB at 0 Hz
    and would otherwise squeeze the resonances into the top of the panel."""
    if np.isfinite(level_dB).any():
        ax.set_ylim(*db_limits([level_dB], span_dB))


def png_bytes(fig: Figure) -> bytes:
    """A matplotlib Figure as PNG (fast zlib level: these figures are mostly lines)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", pil_kwargs={"compress_level": 3})
    return buffer.getvalue()
