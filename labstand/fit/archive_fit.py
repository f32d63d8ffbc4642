"""Fit one block of a session archive: read its FRFs, build the nominal model, run the update.

The nominal model is :class:`~labstand.model.StripDesign` with its defaults at the block's
nominal tension. What the FRFs are per volt of is each FRF's ``reference``
(labstand.archive.FRF_REFERENCES): ``labstand run`` writes ``amplifier_input_V`` (the monitor
converted to amplifier-input volts: PZT volts = ``gain`` x that), as is ``drive_command_V``; an FRF
per raw monitor volt (``drive_monitor_V``) has monitor volts = ``monitor_ratio`` x PZT volts. Both
factors come from the archived rig configuration.

Tension of each point (``tension_model``). A point's reading is the mean of the load-cell
readings before and after the bursts of its FRF, in newtons through the load cell's calibration
in the rig file; its offset is that minus the block's mean reading. In every model the fitted
``tension_N`` is the block's mean true tension and ``mean reading - tension_N`` the load cell's
offset (its calibration error).

``'loadcell'`` (default)
    each point's tension offset is fitted, its reading offset as a Gaussian prior with the
    readings' own noise (from the scatter of after - before, ``1.4826 MAD / 2`` for a mean of two
    readings). The FRF of a point pins its tension to ~1e-4 N while the sim's load cell reads with
    14 mN of noise, so a block that crept or slipped is modelled as it was and the noise of the
    readings does not enter the FRFs; a point where the FRF says little keeps its reading.
``'readings'``
    the reading offsets are used as they are (noise included).
``'drift'``
    one tension plus a fitted linear drift in measurement order, readings unused.
``'block'``
    one tension for every point.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from labstand.archive import FRF_REFERENCES, SessionArchive
from labstand.archive.session import stack_frfs
from labstand.errors import ConfigError, DataFormatError
from labstand.fit.update import (DEFAULT_BAND_HZ, DEFAULT_FREE, BurstSpectra, TensionPrior, UpdateResult,
                                 fit_frfs)
from labstand.model.design import StripDesign

log = logging.getLogger(__name__)

DEFAULT_MONITOR_RATIO = 0.01
DEFAULT_AMPLIFIER_GAIN = 50.0
#: Floor on the load-cell prior's sigma [N]: the readings' scatter understates calibration error.
MIN_PRIOR_STD_N = 0.05
TENSION_MODELS: tuple[str, ...] = ("loadcell", "readings", "drift", "block")
#: Floor on the noise of a point's mean reading [N] (a meter's display resolution).
MIN_READING_STD_N = 1e-3
DEFAULT_TENSION_MODEL = "loadcell"
#: Burst resampling is used only when the FRF recomputed from the raw bursts matches the archived one
#: this well (relative, median over lines): else the archived FRF came from other processing.
BURST_CONSISTENCY = 1e-6


@dataclass(frozen=True)
class ArchiveFit:
    """An archive block's fit.

    Attributes
    ----------
    directory : archive path
    block : block name
    tension_nominal_N : the block's nominal tension [N]
    reference : what the FRFs are per volt of (one of labstand.archive.FRF_REFERENCES)
    input_scale : PZT volts per FRF reference volt used for the model [V/V]
    tension_readings_N : load-cell readings of the block's points (before and after each) [N]
    n_averages : averages per FRF used for the coherence weights (None: unknown, weights relative)
    result : the update result
    tension_model : how each point's tension was modelled (see the module docstring)
    point_tensions_N : each fitted point's load-cell tension (mean of its FRF's readings) [N]
    flagged_points : points the scan flagged (1-based number and the reason)
    elapsed_s : wall time of the whole call: reading, fit and bootstrap [s]
    """

    directory: str
    block: str
    tension_nominal_N: float
    reference: str
    input_scale: float
    tension_readings_N: tuple[float, ...]
    n_averages: int | None
    result: UpdateResult
    tension_model: str = DEFAULT_TENSION_MODEL
    point_tensions_N: tuple[float, ...] = ()
    flagged_points: tuple[tuple[int, str], ...] = ()
    elapsed_s: float = math.nan

    def tension_summary(self) -> dict[str, Any]:
        """The block tension, the load cell's offset against it and the drift the fit used."""
        r = self.result
        try:
            tension = r.parameter("tension_N").value
        except KeyError:
            tension = r.design.tension_N
        mean_reading = float(np.mean(self.point_tensions_N)) if self.point_tensions_N else math.nan
        return {"model": self.tension_model, "block_tension_N": tension,
                "loadcell_mean_N": mean_reading if math.isfinite(mean_reading) else None,
                "loadcell_offset_N": mean_reading - tension if math.isfinite(mean_reading) else None,
                "drift_N_per_point": None if r.drift is None else r.drift.value,
                "point_offsets_N": {str(p.number): p.tension_offset_N for p in r.points}}

    def as_dict(self) -> dict:
        out = self.result.as_dict()
        out.update({"archive": self.directory, "block": self.block, "tension_nominal_N": self.tension_nominal_N,
                    "reference": self.reference, "input_scale_V_per_V": self.input_scale,
                    "n_averages": self.n_averages, "n_points": int(self.result.point_rms.size),
                    "tension": self.tension_summary(),
                    "flagged_points": [{"number": n, "reason": why} for n, why in self.flagged_points],
                    "fit_elapsed_s": self.result.elapsed_s,
                    "elapsed_s": self.elapsed_s if math.isfinite(self.elapsed_s) else self.result.elapsed_s})
        return out


def _amplifier_config(rig: Mapping[str, Any]) -> Mapping[str, Any]:
    amp = rig.get("amplifier") if isinstance(rig, Mapping) else None
    return amp if isinstance(amp, Mapping) else {}


def input_scale_for(reference: str, rig_config: Mapping[str, Any]) -> float:
    """PZT volts per volt of the FRF's reference (labstand.archive.FRF_REFERENCES), from the archived
    rig configuration: 1/monitor_ratio for monitor volts, the gain for amplifier-input volts."""
    amp = _amplifier_config(rig_config)
    if reference == "drive_monitor_V":
        ratio = float(amp.get("monitor_ratio", DEFAULT_MONITOR_RATIO))
        if "monitor_ratio" not in amp:
            log.warning("rig configuration has no amplifier.monitor_ratio; assuming %g", ratio)
        if not ratio > 0:
            raise ConfigError("monitor ratio must be positive", key="rig_config.amplifier.monitor_ratio",
                              value=ratio, allowed="> 0 V/V")
        return 1.0 / ratio
    if reference in ("drive_command_V", "amplifier_input_V"):
        gain = float(amp.get("gain", DEFAULT_AMPLIFIER_GAIN))
        if "gain" not in amp:
            log.warning("rig configuration has no amplifier.gain; assuming %g", gain)
        return gain
    raise DataFormatError(f"unknown FRF reference {reference!r}; expected one of {', '.join(FRF_REFERENCES)}")


def _n_averages(details: Mapping[str, Any]) -> int | None:
    """Averages per FRF from the plan details (top level or its ``acquisition`` table)."""
    acquisition = details.get("acquisition")
    for where in (details, acquisition if isinstance(acquisition, Mapping) else {}):
        for key in ("n_averages", "averages", "n_bursts", "bursts"):
            value = where.get(key)
            if isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 1:
                return int(value)
    return None


def _window(details: Mapping[str, Any]) -> str:
    acquisition = details.get("acquisition")
    window = acquisition.get("window") if isinstance(acquisition, Mapping) else None
    return str(window or details.get("window") or "rectangular")


def _point_tension(attrs: Mapping[str, Any]) -> float:
    """Mean of the load-cell readings around the bursts of the point's FRF [N] (NaN if none)."""
    values = [attrs.get(f"selected_{k}", attrs.get(k)) for k in ("tension_before_N", "tension_after_N")]
    values = [float(v) for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(values)) if values else math.nan


def reading_noise_N(attrs_list: Sequence[Mapping[str, Any]]) -> float:
    """Noise of a point's mean of two readings [N], from the scatter of after - before (robust: MAD)."""
    diffs = []
    for attrs in attrs_list:
        before = attrs.get("selected_tension_before_N", attrs.get("tension_before_N"))
        after = attrs.get("selected_tension_after_N", attrs.get("tension_after_N"))
        if before is not None and after is not None and np.isfinite(before) and np.isfinite(after):
            diffs.append(float(after) - float(before))
    if len(diffs) < 3:
        return MIN_READING_STD_N
    d = np.asarray(diffs)
    # one reading has sigma = 1.4826 MAD(d) / sqrt(2); the mean of two, half of 1.4826 MAD(d)
    return max(0.5 * 1.4826 * float(np.median(np.abs(d - np.median(d)))), MIN_READING_STD_N)


def _scan_flag(attrs: Mapping[str, Any]) -> str | None:
    """The scan's tension-consistency flag of a point, if it carries one."""
    try:
        quality = json.loads(attrs.get("quality_json") or "{}")
    except (TypeError, ValueError):
        return None
    if quality.get("tension_consistent") is False:
        return str(attrs.get("reason") or "tension departs from the block's running median")
    return None


def _burst_spectra(archive: SessionArchive, block: str, pairs, reference: str, estimator: str,
                   window: str, kept: np.ndarray) -> BurstSpectra | None:
    """Per-burst spectra of the kept points, if the archived FRFs can be recomputed from the raw bursts."""
    from labstand.signals.frf import record_spectra  # only the bootstrap over bursts needs the FFTs

    indices = [int(a["point_index"]) for (a, _), k in zip(pairs, kept) if k]
    rows = []
    for (bursts, quality), (attrs, frf) in zip(archive.selected_bursts(block, indices),
                                                [p for p, k in zip(pairs, kept) if k]):
        if bursts is None or bursts.n_bursts < 2:
            return None
        if reference == "amplifier_input_V":
            drive = bursts.drive_monitor_V * float(quality.get("drive_input_V_per_monitor_V", 1.0))
        elif reference == "drive_monitor_V":
            drive = bursts.drive_monitor_V
        else:
            drive = bursts.drive_command_V
        spec = record_spectra(drive, bursts.velocity_m_s, bursts.fs_Hz, window=window)
        if spec.f_Hz.shape != frf.f_Hz.shape or not np.allclose(spec.f_Hz, frf.f_Hz):
            return None
        S_fx, S_xx = spec.S_fx[:, 0], spec.S_xx[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            again = (S_fx.sum(0) / spec.S_ff.sum(0)) if estimator == "H1" else (S_xx.sum(0) / S_fx.sum(0).conj())
            archived = getattr(frf, estimator)
            mismatch = np.nanmedian(np.abs(again / archived - 1.0))
        if not mismatch <= BURST_CONSISTENCY:
            log.info("%s: the FRF of point %s is not the plain %s of its bursts (median mismatch %.2g); "
                     "the bootstrap resamples points only", archive.directory, attrs.get("point_index"),
                     estimator, mismatch)
            return None
        rows.append((S_fx, spec.S_ff if estimator == "H1" else S_xx, bursts.n_bursts))
    n_max = max(r[2] for r in rows)
    n_f = rows[0][0].shape[1]
    S_num = np.zeros((len(rows), n_max, n_f), complex)
    S_den = np.zeros((len(rows), n_max, n_f), float if estimator == "H1" else complex)
    for i, (fx, den, n) in enumerate(rows):
        S_num[i, :n], S_den[i, :n] = (fx, den) if estimator == "H1" else (den, fx.conj())
    return BurstSpectra(S_fx=S_num, S_ff=S_den, n_bursts=np.array([r[2] for r in rows]))


def fit_archive(directory: str | os.PathLike[str], *, block: str | None = None,
                free: Sequence[str] | str = DEFAULT_FREE, band_Hz: tuple[float, float] = DEFAULT_BAND_HZ,
                estimator: str = "H1", tension_prior: TensionPrior | str | None = None,
                design: StripDesign | None = None, n_averages: int | None = None,
                tension_model: str = DEFAULT_TENSION_MODEL, exclude_points: Sequence[int] = (),
                resample_bursts: bool = True, **kwargs: Any) -> ArchiveFit:
    """Fit the FE model to one block of a session archive.

    Parameters
    ----------
    directory : the session archive
    block : block name (default: the first block with points)
    free, band_Hz : as in :func:`labstand.fit.update.fit_frfs`
    estimator : 'H1' or 'H2'
    tension_prior : a TensionPrior, ``'loadcell'`` (mean of the block's load-cell readings, sigma
        their standard deviation floored at 0.05 N) or None
    design : nominal design (default StripDesign() at the block's nominal tension)
    n_averages : averages per FRF (default from the plan details, else unweighted scale)
    tension_model : 'loadcell', 'loadcell+drift', 'drift' or 'block' (see the module docstring)
    exclude_points : 1-based point numbers (point index + 1, as ``labstand run`` prints them) to
        leave out
    resample_bursts : let the bootstrap resample each point's raw bursts (when they reproduce the
        archived FRFs); False: points only, and the raw data is not read
    kwargs : passed to :func:`fit_frfs` (``loss``, ``bootstrap``, ``identifiability``, ...)

    Returns
    -------
    ArchiveFit
    """
    t0 = time.perf_counter()
    if tension_model not in TENSION_MODELS:
        raise ConfigError("unknown tension model", key="tension_model", value=tension_model,
                          allowed=", ".join(TENSION_MODELS))
    archive = SessionArchive.open(directory)
    blocks = archive.blocks()
    if block is None:
        with_points = [b for b in blocks if archive.completed_points(b)]
        if not with_points:
            raise DataFormatError(f"{directory}: no block has any finished point")
        block = with_points[0]
    elif block not in blocks:
        raise ConfigError("no such block in the archive", key="block", value=block, allowed=", ".join(blocks))
    tension = archive.plan.tension_of(block)
    pairs = archive.point_frfs(block)
    if not pairs:
        raise DataFormatError(f"{directory}: block {block} has no point with a usable FRF")
    references = {frf.reference for _, frf in pairs}
    if len(references) != 1:
        raise DataFormatError(f"{directory}: block {block} mixes FRF references {sorted(references)}; "
                              "reprocess the points against one drive record")
    reference = references.pop()
    scale = input_scale_for(reference, archive.metadata.rig_config)
    mat = stack_frfs(pairs, estimator=estimator)
    readings = tuple(float(v) for a, _ in pairs for v in (a.get("tension_before_N"), a.get("tension_after_N"))
                     if v is not None and np.isfinite(v))
    numbers = np.array([int(a["point_index"]) + 1 for a, _ in pairs])
    point_T = np.array([_point_tension(a) for a, _ in pairs])
    if isinstance(tension_prior, str):
        if tension_prior != "loadcell":
            raise ConfigError("unknown tension prior", key="tension_prior", value=tension_prior,
                              allowed="'loadcell', MEAN,STD or none")
        if not readings:
            raise DataFormatError(f"{directory}: block {block} has no load-cell readings for a tension prior")
        tension_prior = TensionPrior(float(np.mean(readings)),
                                     max(float(np.std(readings)), MIN_PRIOR_STD_N))
    offsets, offset_std = None, None
    if tension_model in ("loadcell", "readings"):
        if not np.all(np.isfinite(point_T)):
            missing = numbers[~np.isfinite(point_T)].tolist()
            raise DataFormatError(f"{directory}: block {block} points {missing} have no load-cell reading; "
                                  "fit with tension_model='block' or 'drift'")
        offsets = point_T - np.mean(point_T)
        if tension_model == "loadcell":
            offset_std = reading_noise_N([a for a, _ in pairs])
    order = np.argsort(np.argsort([str(a.get("started_utc", "")) + f"{int(a['point_index']):06d}" for a, _ in pairs]))
    flagged = tuple((int(n), why) for (a, _), n in zip(pairs, numbers) if (why := _scan_flag(a)) is not None)
    if flagged:
        log.warning("the scan flagged points %s: %s", [n for n, _ in flagged], "; ".join(w for _, w in flagged))
    nominal = design or StripDesign().with_tension(tension)
    n_avg = n_averages or _n_averages(archive.plan.details)
    kept = ~np.isin(numbers, [int(v) for v in exclude_points if not isinstance(v, bool) and float(v).is_integer()])
    spectra = None
    if resample_bursts and kwargs.get("bootstrap", 1) and kept.sum() >= 3:
        spectra = _burst_spectra(archive, block, pairs, reference, estimator, _window(archive.plan.details), kept)
    log.info("fitting %s block %s: %d points, reference %s (x%g), n_averages %s, tension model %s", directory,
             block, mat.x_m.size, reference, scale, n_avg, tension_model)
    result = fit_frfs(mat.f_Hz, mat.x_m, mat.H, coherence=mat.coherence, design=nominal, free=free,
                      band_Hz=band_Hz, drive="amplifier", amplifier_gain=scale, n_averages=n_avg,
                      tension_prior=tension_prior, tension_offsets_N=offsets, tension_offset_std_N=offset_std,
                      fit_drift=tension_model == "drift", point_order=order,
                      exclude_points=exclude_points, point_numbers=numbers, burst_spectra=spectra, **kwargs)
    return ArchiveFit(directory=str(directory), block=block, tension_nominal_N=float(tension),
                      reference=reference, input_scale=scale, tension_readings_N=readings, n_averages=n_avg,
                      result=result, tension_model=tension_model,
                      point_tensions_N=tuple(float(t) for t, k in zip(point_T, kept) if k),
                      flagged_points=flagged, elapsed_s=time.perf_counter() - t0)
