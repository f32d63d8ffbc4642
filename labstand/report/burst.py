"""The commissioning burst's figure: the drive monitor and velocity of the first burst against their
input ranges, and |H1| with the coherence of the whole measurement.

A PNG file drawn with matplotlib (``labstand burst --png``), to be looked at beside the rig or
attached to a log; the session report's figures are SVG (:mod:`labstand.report.plots`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from labstand.report.raster import agg_figure, clip_db
from labstand.svgchart import db

if TYPE_CHECKING:
    from labstand.scan.burst import BurstResult


def burst_figure(result: "BurstResult", path: Path) -> Path:
    """Draw ``result`` (time traces, FRF, coherence) into the PNG file ``path``. The traces are in DAQ
    volts, scaled to the signal; their titles give the peak against the input range."""
    attempt = result.attempt
    bursts, frf = attempt.bursts, attempt.frf
    t = np.arange(bursts.drive_monitor_V.shape[1]) / bursts.fs_Hz
    levels = {level.name: level for level in result.levels}
    fig = agg_figure(10.0, 9.0)
    ax_mon, ax_vel, ax_frf, ax_coh = fig.subplots(4, 1)
    fig.subplots_adjust(hspace=0.6, top=1 - 0.75 / 9.0)
    for ax, name, y, unit in ((ax_mon, "drive_monitor", bursts.drive_monitor_V[0], "V"),
                              (ax_vel, "velocity", bursts.velocity_m_s[0] / result.sensitivity_m_s_per_V, "V")):
        ax.plot(t, y, lw=0.7)
        level = levels.get(name)
        if level is not None:
            if level.fraction > 0.5:       # the input range in view only when the signal comes near it
                for sign in (-1, 1):
                    ax.axhline(sign * level.full_scale, color="#c62828", lw=0.8, ls="--")
            ax.set_title(f"{name} (first burst): peak {level.peak:.3g} {unit} of +-{level.full_scale:g} {unit} "
                         f"({100 * level.fraction:.1f} %)" + (", CLIPPED" if level.clipped else ""), fontsize=9)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(True, alpha=0.3)
    band = result.plan.quality.band_Hz
    keep = frf.f_Hz <= 1.2 * result.plan.excitation.f_stop_Hz
    level_dB = db(frf.H1[keep])
    ax_frf.plot(frf.f_Hz[keep], level_dB, lw=0.8)
    clip_db(ax_frf, level_dB)
    ax_frf.set_ylabel("|H1| [dB re 1 (m/s)/V]")
    ax_frf.set_title(f"H1 at x = {result.x_m * 1e3:.1f} mm, {bursts.drive_monitor_V.shape[0]} burst(s), "
                     f"gate: {'passed' if attempt.passed else 'failed'}", fontsize=9)
    ax_coh.plot(frf.f_Hz[keep], frf.coherence[keep], lw=0.8)
    ax_coh.axhline(result.plan.quality.min_coherence, color="#c62828", lw=0.8, ls="--")
    ax_coh.set_ylim(0, 1.05)
    ax_coh.set_ylabel("coherence")
    for ax in (ax_frf, ax_coh):
        ax.axvspan(*band, color="#1a7f37", alpha=0.07)
        ax.set_xlabel("frequency [Hz]")
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"commissioning burst: {result.archive.name}", fontsize=10)
    path = Path(path)
    fig.savefig(path, format="png")
    return path
