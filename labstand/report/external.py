"""``build_frf_report``: the report page of FRFs reprocessed from external time data.

No archive, no model: what was estimated and how (window, averages, resolution, units, source
files), the FRFs with coherence, and the resonance peaks with their coherence.
"""

from __future__ import annotations

import datetime as _dt
import logging
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from labstand.report import plots
from labstand.report.page import Page, Table
from labstand.signals.frf import FRFEstimate
from labstand.signals.reprocess import find_frf_peaks

log = logging.getLogger(__name__)


def build_frf_report(estimate: FRFEstimate, out_dir: str | os.PathLike[str], title: str, *,
                     sources: Sequence[str | os.PathLike[str]] = (), f_max_Hz: float | None = None,
                     prominence_dB: float = 10.0) -> Path:
    """Write an HTML page (``index.html`` + PNG figures) for an FRF estimate.

    Parameters
    ----------
    estimate : FRFEstimate
        E.g. from :func:`labstand.signals.reprocess_time_data`; every response channel is shown.
    out_dir : path
        Directory for the page and figures (created).
    title : str
        Page title (say what the data is).
    sources : paths, optional
        The files the records came from, listed in the header.
    f_max_Hz : float, optional
        Upper end of the plotted band and of the peak search [Hz]; default the whole axis.
    prominence_dB : float
        Minimum prominence of a listed peak [dB].

    Returns
    -------
    Path
        The written ``index.html``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    page = Page(title=title)
    f = np.asarray(estimate.f_Hz)
    top = float(f[-1]) if f_max_Hz is None else min(float(f_max_Hz), float(f[-1]))
    drive_unit = estimate.drive_unit or "drive unit"
    units = estimate.response_units or ("response unit",) * estimate.n_channels
    names = estimate.channel_names or tuple(f"channel {i}" for i in range(estimate.n_channels))
    page.heading("Data and processing")
    page.definitions([
        ("sources", ", ".join(str(s) for s in sources) or "not given"),
        ("channels", ", ".join(f"{n} [{u}]" for n, u in zip(names, units))),
        ("drive unit", drive_unit),
        ("sample rate", f"{estimate.fs_Hz:g} Hz"),
        ("records / averages", f"{estimate.n_records} / {estimate.n_averages}"),
        ("FFT length, segment, overlap", f"{estimate.n_fft}, {estimate.nperseg}, {estimate.noverlap} samples"),
        ("resolution", f"{estimate.df_Hz:g} Hz"),
        ("window", estimate.window.text),
        ("detrend", estimate.detrend),
        ("estimator shown", estimate.estimator),
        ("window-added decay rate", f"{estimate.added_decay_rate_1_per_s:g} 1/s"),
        ("report written (UTC)", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")),
    ])
    unit_label = units[0] if len(set(units)) == 1 else "response unit"
    name = plots.save(plots.frf_overlay(f, np.asarray(estimate.H), np.asarray(estimate.coherence), list(names),
                                        f"{estimate.estimator} of {estimate.n_channels} channel(s) "
                                        f"[({unit_label})/{drive_unit}] with coherence",
                                        response_unit=unit_label, drive_unit=drive_unit, f_max_Hz=top),
                      out, "frf.png")
    page.figure(name, f"{estimate.estimator} magnitude (dB re 1 ({unit_label})/{drive_unit}), phase (deg) and "
                      f"ordinary coherence of every channel.")
    page.heading("Resonance peaks")
    for i, channel in enumerate(names):
        peaks = find_frf_peaks(f, np.asarray(estimate.H)[i], prominence_dB=prominence_dB, f_max_Hz=top,
                               coherence=np.asarray(estimate.coherence)[i])
        if not peaks:
            page.note(f"{channel}: no peak with prominence >= {prominence_dB:g} dB below {top:g} Hz.")
            continue
        page.table(Table(headers=("channel", "f [Hz]", f"|H| [({units[i]})/{drive_unit}]", "prominence [dB]",
                                  "coherence [1]"),
                         rows=tuple((channel, f"{p.f_Hz:.2f}", f"{p.magnitude:.4g}", f"{p.prominence_dB:.1f}",
                                     "—" if p.coherence is None else f"{p.coherence:.4f}") for p in peaks)))
    return page.write(out / "index.html")
