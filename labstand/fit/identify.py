"""Modal identification of any FRF source: LSCF poles with a stabilization chart, LSFD residues, a table.

:func:`identify_source` is what ``labstand identify SOURCE`` runs (and what a campaign maps over
paths): read the source as FRF sets (:func:`labstand.io.frf_source.read_frf_source`: an archive, a
UFF/CSV/npz of FRFs, or time data reprocessed first), then per set :func:`identify_frf_set`.

Pole selection for a table of modes: clusters of poles that are stable in frequency (1 %) and in
their participation over the outputs across at least ``min_count`` model orders. Stability of the
damping is *not* required: the damping of a mode whose half-power bandwidth ``2 zeta f`` is narrower
than the line spacing wanders from order to order, while its frequency is certain.

Whether the data resolve the damping: the half-power bandwidth ``2 zeta f`` of a mode must span at
least one line spacing ``df``. A mode below that gets ``damping_resolved = False`` and the bound the
data allow, ``zeta < df / (2 f)``, instead of a number that may be many times off.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labstand import progress
from labstand.errors import ConfigError, DataFormatError
from labstand.fit.modal_id import (DEFAULT_RESIDUAL_POWERS, ModalIdentification, StabilityCriteria, identify_with_poles,
                                   peak_pick, select_poles, stabilization_chart)
from labstand.io.frf_source import FrfSource, TimeOptions, read_frf_source, usable_band_Hz
from labstand.io.frfset import FrfSet
from labstand.signals.reprocess import find_frf_peaks

log = logging.getLogger(__name__)

#: Default model orders: 2, 4, ... up to max(DEFAULT_MAX_ORDER, 6 x peaks in the band + 20), at most MAX_ORDER.
DEFAULT_MAX_ORDER = 40
MAX_ORDER = 160
#: A cluster of poles is a mode when it is stable at this many model orders.
MIN_STABLE_ORDERS = 4
CLUSTER_REL = 0.005
#: A mode needs a peak of at least this prominence near it in some response (see _backed_by_peaks).
PEAK_PROMINENCE_DB = 3.0
#: ... and stand within this many dB of the mode indicator's maximum in the band (see _above_floor).
MIN_LEVEL_DB = -40.0


@dataclass(frozen=True)
class IdentifiedMode:
    """One identified mode.

    Attributes
    ----------
    frequency_Hz : undamped natural frequency |lambda| / 2 pi [Hz]
    damping_ratio_lscf : the LSCF pole's damping ratio (window damping removed) [-]
    damping_resolved : whether the half-power bandwidth 2 zeta f spans at least one line spacing
    damping_upper_bound : df / (2 f) [-]: what unresolved data allow (zeta below it)
    complexity : 1 - |sum r^2| / sum |r|^2 of the residues over the responses (0: a real mode) [-]
    shape : real mode shape over the responses (max |.| = 1), empty for one response
    indicator : mode indicator (RMS |H| over the responses) at the nearest line [FRF unit]
    """

    frequency_Hz: float
    damping_ratio_lscf: float
    damping_resolved: bool
    damping_upper_bound: float
    complexity: float
    shape: tuple[float, ...] = ()
    indicator: float = math.nan

    @property
    def damping_ratio(self) -> float | None:
        """The damping ratio when the data resolve it, else None."""
        return self.damping_ratio_lscf if self.damping_resolved else None

    def as_dict(self) -> dict[str, Any]:
        return {"frequency_Hz": self.frequency_Hz, "damping_ratio": self.damping_ratio,
                "damping_resolved": self.damping_resolved, "damping_ratio_lscf": self.damping_ratio_lscf,
                "damping_ratio_upper_bound": None if self.damping_resolved else self.damping_upper_bound,
                "complexity": self.complexity, "shape": list(self.shape) if self.shape else None}

    def damping_text(self) -> str:
        if self.damping_resolved:
            return f"{100 * self.damping_ratio_lscf:.3f}"
        return f"< {100 * self.damping_upper_bound:.3g} (not resolved)"


@dataclass(frozen=True)
class SetIdentification:
    """The modes of one FRF set.

    Attributes
    ----------
    frf_set : the set identified
    band_Hz : band fitted [Hz]
    order : highest LSCF model order
    modes : identified modes, lowest first
    identification : the underlying LSCF/LSFD result (chart, residues, synthesized FRFs)
    reference : index of the reference used for the shapes
    """

    frf_set: FrfSet
    band_Hz: tuple[float, float]
    order: int
    modes: tuple[IdentifiedMode, ...]
    identification: ModalIdentification
    reference: int = 0

    @property
    def frequencies_Hz(self) -> np.ndarray:
        return np.array([m.frequency_Hz for m in self.modes])

    def as_dict(self) -> dict[str, Any]:
        x = self.frf_set.x_m
        return {"set": self.frf_set.name, "band_Hz": list(self.band_Hz), "order": self.order,
                "df_Hz": self.frf_set.df_Hz, "n_responses": self.frf_set.n_responses,
                "responses": self.frf_set.response_labels(),
                "x_m": None if x is None else [None if math.isnan(v) else float(v) for v in x],
                "x_mm": None if x is None else [None if math.isnan(v) else 1e3 * v for v in x],
                "frf": f"{self.frf_set.quantity} [{self.frf_set.unit_text}]",
                "modes": [m.as_dict() for m in self.modes]}


@dataclass(frozen=True)
class SourceIdentification:
    """:func:`identify_source`'s result: the source as read and the modes of each of its sets."""

    source: FrfSource
    sets: tuple[SetIdentification, ...] = field(default_factory=tuple)

    def as_dict(self) -> dict[str, Any]:
        first = self.sets[0].as_dict()
        out = {"source": str(self.source.path), "kind": self.source.kind, "notes": list(self.source.notes),
               "modes": first["modes"], "band_Hz": first["band_Hz"], "order": first["order"],
               "df_Hz": first["df_Hz"], "set": first["set"], "responses": first["responses"],
               "x_m": first["x_m"], "x_mm": first["x_mm"], "frf": first["frf"], "sets": [s.as_dict() for s in self.sets]}
        return out


def default_order(f_Hz: np.ndarray, H: np.ndarray, band_Hz: tuple[float, float]) -> int:
    """Highest model order: room for 6 poles per visible peak plus 20 for noise and out-of-band modes."""
    peaks = peak_pick(f_Hz, H, band_Hz=band_Hz, prominence_dB=6.0, min_rel_level_dB=-30.0)
    return int(min(MAX_ORDER, max(DEFAULT_MAX_ORDER, 2 * ((6 * len(peaks) + 20 + 1) // 2))))


def identify_frf_set(frf_set: FrfSet, *, band_Hz: tuple[float, float] | None = None, order: int | None = None,
                     n_modes: int | None = None, reference: int = 0, min_count: int = MIN_STABLE_ORDERS,
                     criteria: StabilityCriteria = StabilityCriteria()) -> SetIdentification:
    """LSCF + LSFD modes of one FRF set, with damping checked against the line spacing.

    Parameters
    ----------
    band_Hz : band to fit [Hz]; default :func:`labstand.io.frf_source.usable_band_Hz`
    order : highest LSCF model order (even; the chart runs 2, 4, ... order); default :func:`default_order`
    n_modes : keep the ``n_modes`` modes that stand highest in the mode indicator (by increasing frequency)
    reference : which reference's FRFs to use
    min_count : stable model orders a cluster needs to be a mode

    Raises
    ------
    ConfigError
        For a band outside the data or holding too few lines, or a bad order.
    """
    H, coh = frf_set.matrix(reference)
    band = band_Hz or usable_band_Hz(frf_set)
    if not (band[0] < band[1]) or band[1] < frf_set.f_Hz[0] or band[0] > frf_set.f_Hz[-1]:
        raise ConfigError("band outside the data", key="--band", value=f"{band[0]:g} {band[1]:g}",
                          allowed=f"inside {frf_set.f_Hz[0]:g} .. {frf_set.f_Hz[-1]:g} Hz")
    in_band = (frf_set.f_Hz >= band[0]) & (frf_set.f_Hz <= band[1]) & (frf_set.f_Hz > 0)
    in_band &= np.any(np.isfinite(H), axis=0)   # a line no response has (0 Hz of a mean-removed record) is no data
    rows = np.all(np.isfinite(H[:, in_band]), axis=1)
    if not rows.any():
        raise DataFormatError(f"{frf_set.where}: no response has finite FRF values over {band[0]:g}-{band[1]:g} Hz")
    if not rows.all():
        log.warning("%s: %d response(s) with NaN lines in the band left out of the identification",
                    frf_set.where, int((~rows).sum()))
    Hr, cr = H[rows], None if coh is None else coh[rows]
    top = order or default_order(frf_set.f_Hz, Hr, band)
    if top < 2 or top > 400:
        raise ConfigError("model order out of range", key="--order", value=top, allowed="2 .. 400")
    chart = stabilization_chart(frf_set.f_Hz, Hr, band_Hz=band, orders=range(2, top + 1, 2), coherence=cr,
                                criteria=criteria)
    n_orders = int(chart.orders.size)
    poles = select_poles(chart, window_rel=CLUSTER_REL, min_count=max(min_count, n_orders // 4),
                         require_damping=False)
    poles = poles[_backed_by_peaks(frf_set.f_Hz, Hr, poles, band, frf_set.df_Hz)
                  & _above_floor(frf_set.f_Hz, Hr, poles, in_band)]
    poles = _merge_close(poles, frf_set.df_Hz)
    result = identify_with_poles(frf_set.f_Hz, Hr, poles, x_m=None if frf_set.x_m is None else frf_set.x_m[rows],
                                 band_Hz=band, coherence=cr, residual_powers=DEFAULT_RESIDUAL_POWERS)
    from dataclasses import replace

    result = replace(result, chart=chart)
    modes = _modes(frf_set, Hr, result, rows)
    if n_modes is not None:
        if n_modes < 1:
            raise ConfigError("number of modes must be positive", key="--modes", value=n_modes)
        keep = sorted(np.argsort([-m.indicator for m in modes])[:n_modes])
        modes = [modes[k] for k in keep]
    log.info("%s: %d mode(s) in %g-%g Hz (orders up to %d)", frf_set.where, len(modes), band[0], band[1], top)
    return SetIdentification(frf_set=frf_set, band_Hz=(float(band[0]), float(band[1])), order=int(top),
                             modes=tuple(modes), identification=result, reference=reference)


def _backed_by_peaks(f_Hz: np.ndarray, H: np.ndarray, poles: np.ndarray, band: tuple[float, float],
                     df_Hz: float) -> np.ndarray:
    """Which poles have a resonance peak (>= PEAK_PROMINENCE_DB) in some response or in the mode indicator
    within max(1.5 line spacings, zeta f) of their frequency: LSCF models noise and leakage with poles
    too, stable over orders, that no peak in the data backs."""
    curves = list(H) + ([np.sqrt(np.mean(np.abs(H) ** 2, axis=0))] if H.shape[0] > 1 else [])
    peaks = np.array([p.f_Hz for c in curves for p in find_frf_peaks(
        f_Hz, c, prominence_dB=PEAK_PROMINENCE_DB, min_rel_level_dB=-40.0, f_min_Hz=band[0], f_max_Hz=band[1])])
    fn = np.abs(poles) / (2 * np.pi)
    zeta = -poles.real / np.where(np.abs(poles) > 0, np.abs(poles), 1.0)
    window = np.maximum(1.5 * df_Hz, zeta * fn)
    if peaks.size == 0:
        return np.zeros(poles.size, bool)
    return np.min(np.abs(fn[:, None] - peaks[None, :]), axis=1) <= window


def _merge_close(poles: np.ndarray, df_Hz: float) -> np.ndarray:
    """One pole per mode: of poles closer than max(one line, 0.1 %) keep the least damped (clusters
    across orders can split one mode in two)."""
    out: list[complex] = []
    for lam in poles[np.argsort(np.abs(poles))]:
        if out and abs(abs(lam) - abs(out[-1])) / (2 * np.pi) < max(df_Hz, 1e-3 * abs(lam) / (2 * np.pi)):
            if -lam.real / abs(lam) < -out[-1].real / abs(out[-1]):
                out[-1] = lam
            continue
        out.append(complex(lam))
    return np.array(out, dtype=complex)


def _above_floor(f_Hz: np.ndarray, H: np.ndarray, poles: np.ndarray, in_band: np.ndarray) -> np.ndarray:
    """Which poles sit where the mode indicator is within MIN_LEVEL_DB of its maximum in the band (a pole
    far below it models an anti-resonance or the noise floor, not a mode anyone can see)."""
    indicator = np.sqrt(np.mean(np.abs(H) ** 2, axis=0))
    top = np.nanmax(indicator[in_band])
    fn = np.abs(poles) / (2 * np.pi)
    at = indicator[np.argmin(np.abs(f_Hz[None, :] - fn[:, None]), axis=1)] if fn.size else np.zeros(0)
    return at >= top * 10 ** (MIN_LEVEL_DB / 20)


def _modes(frf_set: FrfSet, H: np.ndarray, result: ModalIdentification, rows: np.ndarray) -> list[IdentifiedMode]:
    df = frf_set.df_Hz
    decay = float(frf_set.metadata.get("added_decay_rate_1_per_s", 0.0) or 0.0)
    f = frf_set.f_Hz
    indicator = np.sqrt(np.mean(np.abs(H) ** 2, axis=0))
    out = []
    for k in range(result.n_modes):
        fn = float(result.frequencies_Hz[k])
        zeta = float(result.damping_ratios[k]) - decay / (2 * np.pi * fn)
        shape: tuple[float, ...] = ()
        if rows.size > 1:
            full = np.full(rows.size, np.nan)
            full[rows] = result.shapes[:, k]
            shape = tuple(float(v) for v in full)
        out.append(IdentifiedMode(frequency_Hz=fn, damping_ratio_lscf=zeta, damping_resolved=bool(2 * zeta * fn >= df),
                                  damping_upper_bound=df / (2 * fn), complexity=float(result.complexity[k]),
                                  shape=shape, indicator=float(indicator[int(np.argmin(np.abs(f - fn)))])))
    return out


def identify_source(source: str | Path, *, band_Hz: tuple[float, float] | None = None, order: int | None = None,
                    n_modes: int | None = None, blocks: Sequence[str] | None = None, estimator: str = "H1",
                    geometry: str | Path | None = None, time: TimeOptions | None = None,
                    x_m: Sequence[float] | None = None) -> SourceIdentification:
    """Identify the modes of every FRF set of ``source`` (see the module docstring).

    Parameters
    ----------
    source : an archive directory, a UFF/CSV/npz file of FRFs, or time data (.npy, CSV, UFF time histories)
    band_Hz, order, n_modes : as in :func:`identify_frf_set`
    blocks, estimator, geometry, time : as in :func:`labstand.io.frf_source.read_frf_source`
    x_m : response positions [m] when the source has none

    Returns
    -------
    SourceIdentification
        ``as_dict()`` is the ``labstand identify --json`` document.
    """
    read = read_frf_source(source, blocks=blocks, estimator=estimator, geometry=geometry, time=time)
    sets = tuple(s.with_positions(x_m) if x_m is not None else s for s in read.sets)
    identified = []
    with progress.bar(total=len(sets), desc="identify", unit="set") as meter:
        for s in sets:
            meter.set_postfix_str(s.name)
            identified.append(identify_frf_set(s, band_Hz=band_Hz, order=order, n_modes=n_modes))
            meter.update()
    return SourceIdentification(source=read, sets=tuple(identified))
