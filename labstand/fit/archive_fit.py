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

import logging
import math
import os
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from labstand import progress
from labstand.archive import FRF_REFERENCES, ArchiveError, SessionArchive
from labstand.archive.frames import MIN_READING_STD_N
from labstand.blas import helper_threads
from labstand.errors import ConfigError, DataFormatError
from labstand.fit.update import (DEFAULT_BAND_HZ, DEFAULT_FREE, BurstSpectra, TensionPrior, UpdateResult,
                                 fit_frfs)
from labstand.io.frfset import FrfSet
from labstand.modal_view import input_scale_for  # noqa: F401  (the fit's drive scale; also exported here)
from labstand.model.design import StripDesign

log = logging.getLogger(__name__)

#: Floor on the load-cell prior's sigma [N]: the readings' scatter understates calibration error.
MIN_PRIOR_STD_N = 0.05
TENSION_MODELS: tuple[str, ...] = ("loadcell", "readings", "drift", "block")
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
    skipped_points : damaged point files of the block left out of the fit (``DamagedPoint.as_dict()``)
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
    skipped_points: tuple[dict[str, Any], ...] = ()

    def as_dict(self) -> dict:
        out = self.result.as_dict()
        out.update({"archive": self.directory, "block": self.block, "tension_nominal_N": self.tension_nominal_N,
                    "reference": self.reference, "input_scale_V_per_V": self.input_scale,
                    "n_averages": self.n_averages, "n_points": int(self.result.point_rms.size),
                    "tension": self.tension_summary(),
                    "flagged_points": [{"number": n, "reason": why} for n, why in self.flagged_points],
                    "skipped_points": [dict(d) for d in self.skipped_points],
                    "fit_elapsed_s": self.result.elapsed_s,
                    "elapsed_s": self.elapsed_s if math.isfinite(self.elapsed_s) else self.result.elapsed_s})
        return out


def _window(details: Mapping[str, Any]) -> str:
    acquisition = details.get("acquisition")
    window = acquisition.get("window") if isinstance(acquisition, Mapping) else None
    return str(window or details.get("window") or "rectangular")


def _burst_spectra(archive: SessionArchive, block: str, frf_set: FrfSet, estimator: str, window: str,
                   kept: np.ndarray, band_Hz: tuple[float, float]) -> BurstSpectra | None:
    """Per-burst spectra of the kept points in the fit band, if their archived FRFs are the plain
    H1/H2 of the raw bursts."""
    from labstand.signals.frf import record_spectra  # only the bootstrap over bursts needs the FFTs
    from labstand.signals.periodic import kept_periods

    reference = str(frf_set.metadata.get("reference"))
    indices = [int(i) for i, k in zip(frf_set.metadata["point_indices"], kept) if k]
    band = (frf_set.f_Hz >= band_Hz[0]) & (frf_set.f_Hz <= band_Hz[1])
    line_index = np.flatnonzero(band)
    if line_index.size == 0:
        return None
    archived_rows = frf_set.H[kept, 0][:, line_index]
    rows = []
    for (bursts, quality), index, archived in zip(archive.selected_bursts(block, indices), indices, archived_rows):
        if bursts is None:
            return None
        if reference == "amplifier_input_V":
            drive = bursts.drive_monitor_V * float(quality.get("drive_input_V_per_monitor_V", 1.0))
        elif reference == "drive_monitor_V":
            drive = bursts.drive_monitor_V
        else:
            drive = bursts.drive_command_V
        velocity = bursts.velocity_m_s
        if quality.get("period_samples"):
            # a periodic excitation: the FRF averaged every kept period of every burst, so do the records here
            N, first, count = (int(quality[k]) for k in ("period_samples", "transient_periods", "periods"))
            drive = kept_periods(drive, N, first, count).reshape(-1, N)
            velocity = kept_periods(velocity, N, first, count).reshape(-1, N)
        if drive.shape[0] < 2:
            return None
        spec = record_spectra(drive, velocity, bursts.fs_Hz, window=window, band_Hz=band_Hz)
        if spec.f_Hz.shape != line_index.shape or not np.allclose(spec.f_Hz, frf_set.f_Hz[line_index]):
            return None
        S_fx, S_xx = spec.S_fx[:, 0], spec.S_xx[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            again = (S_fx.sum(0) / spec.S_ff.sum(0)) if estimator == "H1" else (S_xx.sum(0) / S_fx.sum(0).conj())
            mismatch = np.nanmedian(np.abs(again / archived - 1.0))
        if not mismatch <= BURST_CONSISTENCY:
            log.info("%s: the FRF of point %d is not the plain %s of its bursts (median mismatch %.2g); "
                     "the bootstrap resamples points only", archive.directory, index + 1, estimator, mismatch)
            return None
        rows.append((S_fx, spec.S_ff if estimator == "H1" else S_xx, drive.shape[0]))
    n_max = max(r[2] for r in rows)
    n_f = rows[0][0].shape[1]
    S_num = np.zeros((len(rows), n_max, n_f), complex)
    S_den = np.zeros((len(rows), n_max, n_f), float if estimator == "H1" else complex)
    for i, (fx, den, n) in enumerate(rows):
        S_num[i, :n], S_den[i, :n] = (fx, den) if estimator == "H1" else (den, fx.conj())
    return BurstSpectra(S_fx=S_num, S_ff=S_den, n_bursts=np.array([r[2] for r in rows]), line_index=line_index)


def _ranges(numbers: Sequence[int]) -> str:
    """``[1, 2, 3, 7]`` -> ``'1-3, 7'``."""
    runs: list[list[int]] = []
    for n in numbers:
        if runs and n == runs[-1][-1] + 1:
            runs[-1].append(n)
        else:
            runs.append([n])
    return ", ".join(f"{r[0]}" if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in runs)


def _warn_missing_points(frf_set: FrfSet) -> None:
    """An archive block that stopped early (Ctrl-C, a fault, a kill) is fitted on what it has, but says so."""
    meta = frf_set.metadata
    missing = meta.get("missing_points") or ()
    if missing:
        planned = meta.get("planned_points")
        archive = ", ".join(str(p) for p in frf_set.source)
        log.warning("%s block %s: %d of %s points missing (archive status %s): points %s; the fit uses the others "
                    "(continue the measurement with: labstand run --resume %s)", archive, frf_set.name,
                    len(missing), planned, meta.get("archive_status"), _ranges(missing), archive)


#: The fit's progress stages: FRFs read, modes identified, modal-data stage, FRF stage.
FIT_STAGES = 4


@progress.stages("fit", total=FIT_STAGES)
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
    tension_model : 'loadcell', 'readings', 'drift' or 'block' (see the module docstring)
    exclude_points : 1-based point numbers (point index + 1, as ``labstand run`` prints them) to
        leave out
    resample_bursts : let the bootstrap resample each point's raw bursts too (when they reproduce the
        archived FRFs). In theory the second stage counts each point's noise twice (it is in the point's
        residual already: Davison and Hinkley 1997, sec. 3.8), but with 20 points the first stage
        alone under-covers (bench_fit_acceptance.py: truth in the 95 % interval for 20-21 of 24
        parameters), the two stages cover 23 and 24 of 24. False: points only, and the raw data is not read
        (0.4 s less on the dry run)
    kwargs : passed to :func:`fit_frfs` (``loss``, ``bootstrap``, ``identifiability``, ...)

    Returns
    -------
    ArchiveFit
    """
    t0 = time.perf_counter()
    archive = SessionArchive.open(directory)
    blocks = archive.blocks()
    if block is None:
        with_points = [b for b in blocks if archive.completed_points(b)]
        if not with_points:
            raise DataFormatError(f"{directory}: no block has any finished point")
        block = with_points[0]
    elif block not in blocks:
        raise ConfigError("no such block in the archive", key="block", value=block, allowed=", ".join(blocks))
    try:
        frf_set = archive.frf_set(block, estimator=estimator)
    except ArchiveError as exc:
        raise DataFormatError(f"{directory}: block {block} has no point with a usable FRF ({exc})") from None
    spectra = None
    future: Future | None = None
    if resample_bursts and kwargs.get("bootstrap", 1):
        numbers = _point_numbers(frf_set)
        kept = ~np.isin(numbers, [int(v) for v in exclude_points if not isinstance(v, bool) and float(v).is_integer()])
        if kept.sum() >= 3:
            args = (archive, block, frf_set, estimator, _window(archive.plan.details), kept, band_Hz)
            if helper_threads() > 1:
                # read and transformed on a thread while the fit runs here (numpy's FFT leaves the GIL for
                # much of it); the bootstrap at the end of the fit waits for them
                pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="labstand-bursts")
                future = pool.submit(_burst_spectra, *args)
                pool.shutdown(wait=False)
                spectra = future.result
            else:
                spectra = _burst_spectra(*args)
    try:
        # undecorated: its stages tick this function's bar
        fit = fit_frf_set.__wrapped__(frf_set, free=free, band_Hz=band_Hz,  # type: ignore[attr-defined]
                                      tension_prior=tension_prior, design=design, n_averages=n_averages,
                                      tension_model=tension_model, exclude_points=exclude_points,
                                      burst_spectra=spectra, **kwargs)
    finally:
        if future is not None:
            wait([future])  # a fit without a bootstrap never asked: the thread is done with the archive here
    # a damaged point file was left out of the block's FRFs with a warning: the result lists it
    skipped = tuple(d.as_dict() for d in archive.damaged_points() if d.block == block)
    return replace(fit, directory=str(directory), skipped_points=skipped, elapsed_s=time.perf_counter() - t0)


def _point_numbers(frf_set: FrfSet) -> np.ndarray:
    """1-based point numbers of the rows: the archive's point index + 1, else the row number."""
    indices = frf_set.metadata.get("point_indices")
    if indices is not None and len(indices) == frf_set.H.shape[0]:
        return np.array([int(i) + 1 for i in indices])
    return np.arange(1, frf_set.H.shape[0] + 1)


@progress.stages("fit", total=FIT_STAGES)
def fit_frf_set(frf_set: FrfSet, *, free: Sequence[str] | str = DEFAULT_FREE,
                band_Hz: tuple[float, float] = DEFAULT_BAND_HZ, tension_prior: TensionPrior | str | None = None,
                design: StripDesign | None = None, n_averages: int | None = None, tension_N: float | None = None,
                input_scale: float | None = None, tension_model: str = DEFAULT_TENSION_MODEL,
                exclude_points: Sequence[int] = (), **kwargs: Any) -> ArchiveFit:
    """Fit the FE model to FRFs of this strip from any source (archive block, UFF, CSV, npz, time data).

    The FRFs must be velocity (or displacement / acceleration, converted) per drive volt at known positions
    (``frf_set.x_m``, from the file's geometry or :meth:`FrfSet.with_positions`). What a volt is comes
    from ``metadata['reference']`` (an archive, or a labstand UFF export's ID line), else amplifier-input
    volts; PZT volts per FRF volt from ``metadata['rig_config']`` or ``input_scale``. Each point's own
    tension needs ``metadata['point_tensions_N']`` (an archive has it); without, the tension model falls
    back to one tension for the block.

    Parameters
    ----------
    tension_N : nominal tension of the start design [N]; default ``metadata['tension_nominal_N']``
    input_scale : PZT volts per FRF volt [V/V]; default from the reference and rig configuration
    tension_model, exclude_points : as :func:`fit_archive` (point numbers as ``metadata['point_indices']``
        + 1, else 1-based rows)
    Others as :func:`fit_archive`.

    Raises
    ------
    DataFormatError, ConfigError
        If the FRFs are not per volt, have no positions, or say nothing of their response quantity.
    """
    t0 = time.perf_counter()
    if tension_model not in TENSION_MODELS:
        raise ConfigError("unknown tension model", key="tension_model", value=tension_model,
                          allowed=", ".join(TENSION_MODELS))
    where = frf_set.where
    _warn_missing_points(frf_set)
    if frf_set.x_m is None or not np.all(np.isfinite(frf_set.x_m)):
        raise ConfigError(f"{where}: the FRFs have no position for every response; give them from the file's "
                          "geometry (UFF 15/2411), '# x_mm:' in a CSV, or --x-mm", key="--x-mm")
    if frf_set.reference_unit not in ("V", ""):
        raise DataFormatError(f"{where}: FRFs per {frf_set.reference_unit}; the strip model is driven in volts at the "
                              "PZT, so the fit needs FRFs per volt")
    if frf_set.quantity == "unknown":
        log.warning("%s: the FRFs do not say what their response is; taken as velocity (mobility)", where)
        frf_set = replace(frf_set, quantity="mobility")
    mobility = frf_set.as_quantity("mobility")
    meta = frf_set.metadata
    reference = str(meta.get("reference") or "amplifier_input_V")
    if reference not in FRF_REFERENCES:
        log.warning("%s: unknown FRF reference %r; taken as amplifier-input volts", where, reference)
        reference = "amplifier_input_V"
    scale = float(input_scale) if input_scale is not None else \
        input_scale_for(reference, meta.get("rig_config") or {})
    tension = float(tension_N if tension_N is not None else meta.get("tension_nominal_N") or StripDesign().tension_N)
    if tension_N is None and meta.get("tension_nominal_N") is None:
        log.warning("%s: no nominal tension known; the fit starts from %g N", where, tension)
    readings = tuple(float(v) for v in meta.get("tension_readings_N", ()))
    if isinstance(tension_prior, str):
        if tension_prior != "loadcell":
            raise ConfigError("unknown tension prior", key="tension_prior", value=tension_prior,
                              allowed="'loadcell', MEAN,STD or none")
        if not readings:
            raise DataFormatError(f"{where}: no load-cell readings for a tension prior")
        tension_prior = TensionPrior(float(np.mean(readings)), max(float(np.std(readings)), MIN_PRIOR_STD_N))
    numbers = _point_numbers(frf_set)
    point_T = np.asarray(meta.get("point_tensions_N", [math.nan] * numbers.size), dtype=float)
    offsets, offset_std = None, None
    if tension_model in ("loadcell", "readings"):
        if point_T.shape != numbers.shape or not np.all(np.isfinite(point_T)):
            if tension_model == "readings" or meta.get("format") == "archive":
                missing = numbers[~np.isfinite(point_T)].tolist() if point_T.shape == numbers.shape else "all"
                raise DataFormatError(f"{where}: points {missing} have no load-cell reading; fit with "
                                      "tension_model='block' or 'drift'")
            log.info("%s: no load-cell reading per point: one tension for the block", where)
            tension_model = "block"
        else:
            offsets = point_T - np.mean(point_T)
            if tension_model == "loadcell":
                offset_std = max(float(meta.get("reading_noise_N") or MIN_READING_STD_N), MIN_READING_STD_N)
    order = np.asarray(meta.get("point_order", np.arange(numbers.size)), dtype=float)
    flags = meta.get("scan_flags") or [None] * numbers.size
    flagged = tuple((int(n), str(why)) for n, why in zip(numbers, flags) if why)
    if flagged:
        log.warning("the scan flagged points %s: %s", [n for n, _ in flagged], "; ".join(w for _, w in flagged))
    nominal = design or StripDesign().with_tension(tension)
    n_avg = n_averages or meta.get("n_averages")
    H, coherence = mobility.matrix(0)
    log.info("fitting %s: %d points, reference %s (x%g), n_averages %s, tension model %s", where, H.shape[0],
             reference, scale, n_avg, tension_model)
    progress.advance("identifying modes")
    result = fit_frfs(mobility.f_Hz, mobility.x_m, H, coherence=coherence, design=nominal, free=free,
                      band_Hz=band_Hz, drive="amplifier", amplifier_gain=scale, n_averages=n_avg,
                      tension_prior=tension_prior, tension_offsets_N=offsets, tension_offset_std_N=offset_std,
                      fit_drift=tension_model == "drift", point_order=order, exclude_points=exclude_points,
                      point_numbers=numbers, **kwargs)
    kept = ~np.isin(numbers, result.excluded_points)
    source = ", ".join(str(p) for p in frf_set.source)
    return ArchiveFit(directory=source, block=frf_set.name, tension_nominal_N=tension, reference=reference,
                      input_scale=scale, tension_readings_N=readings, n_averages=n_avg, result=result,
                      tension_model=tension_model,
                      point_tensions_N=tuple(float(t) for t, k in zip(point_T, kept) if k and math.isfinite(t)),
                      flagged_points=flagged, elapsed_s=time.perf_counter() - t0)
