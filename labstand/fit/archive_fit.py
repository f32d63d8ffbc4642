"""Fit one block of a session archive: read its FRFs, build the nominal model, run the update.

The nominal model is :class:`~labstand.model.StripDesign` with its defaults at the block's
nominal tension. What the FRFs are per volt of is each FRF's ``reference``
(labstand.archive.FRF_REFERENCES): ``labstand run`` writes ``amplifier_input_V`` (the monitor
converted to amplifier-input volts: PZT volts = ``gain`` x that), as is ``drive_command_V``; an FRF
per raw monitor volt (``drive_monitor_V``) has monitor volts = ``monitor_ratio`` x PZT volts. Both
factors come from the archived rig configuration.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from labstand import progress
from labstand.archive import FRF_REFERENCES, ArchiveError, SessionArchive
from labstand.errors import ConfigError, DataFormatError
from labstand.io.frfset import FrfSet
from labstand.fit.update import DEFAULT_BAND_HZ, DEFAULT_FREE, TensionPrior, UpdateResult, fit_frfs
from labstand.model.design import StripDesign

log = logging.getLogger(__name__)

DEFAULT_MONITOR_RATIO = 0.01
DEFAULT_AMPLIFIER_GAIN = 50.0
#: Floor on the load-cell prior's sigma [N]: the readings' scatter understates calibration error.
MIN_PRIOR_STD_N = 0.05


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
    skipped_points: tuple[dict[str, Any], ...] = ()

    def as_dict(self) -> dict:
        out = self.result.as_dict()
        out.update({"archive": self.directory, "block": self.block, "tension_nominal_N": self.tension_nominal_N,
                    "reference": self.reference, "input_scale_V_per_V": self.input_scale,
                    "n_averages": self.n_averages, "n_points": int(self.result.point_rms.size),
                    "skipped_points": [dict(d) for d in self.skipped_points]})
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
                **kwargs: Any) -> ArchiveFit:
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
    kwargs : passed to :func:`fit_frfs`

    Returns
    -------
    ArchiveFit
    """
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
    # undecorated: its stages tick this function's bar
    fit = fit_frf_set.__wrapped__(frf_set, free=free, band_Hz=band_Hz,  # type: ignore[attr-defined]
                                  tension_prior=tension_prior, design=design, n_averages=n_averages, **kwargs)
    # a damaged point file was left out of the block's FRFs with a warning: the result lists it
    skipped = tuple(d.as_dict() for d in archive.damaged_points() if d.block == block)
    return dataclasses.replace(fit, skipped_points=skipped)


@progress.stages("fit", total=FIT_STAGES)
def fit_frf_set(frf_set: FrfSet, *, free: Sequence[str] | str = DEFAULT_FREE,
                band_Hz: tuple[float, float] = DEFAULT_BAND_HZ, tension_prior: TensionPrior | str | None = None,
                design: StripDesign | None = None, n_averages: int | None = None, tension_N: float | None = None,
                input_scale: float | None = None, **kwargs: Any) -> ArchiveFit:
    """Fit the FE model to FRFs of this strip from any source (archive block, UFF, CSV, npz, time data).

    The FRFs must be velocity (or displacement / acceleration, converted) per drive volt at known positions
    (``frf_set.x_m``, from the file's geometry or :meth:`FrfSet.with_positions`). What a volt is comes
    from ``metadata['reference']`` (an archive, or a labstand UFF export's ID line), else amplifier-input
    volts; PZT volts per FRF volt from ``metadata['rig_config']`` or ``input_scale``.

    Parameters
    ----------
    tension_N : nominal tension of the start design [N]; default ``metadata['tension_nominal_N']``
    input_scale : PZT volts per FRF volt [V/V]; default from the reference and rig configuration
    Others as :func:`fit_archive`.

    Raises
    ------
    DataFormatError, ConfigError
        If the FRFs are not per volt, have no positions, or say nothing of their response quantity.
    """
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
    nominal = design or StripDesign().with_tension(tension)
    n_avg = n_averages or meta.get("n_averages")
    H, coherence = mobility.matrix(0)
    log.info("fitting %s: %d points, reference %s (x%g), n_averages %s", where, H.shape[0], reference, scale, n_avg)
    progress.advance("identifying modes")
    result = fit_frfs(mobility.f_Hz, mobility.x_m, H, coherence=coherence, design=nominal, free=free,
                      band_Hz=band_Hz, drive="amplifier", amplifier_gain=scale, n_averages=n_avg,
                      tension_prior=tension_prior, **kwargs)
    source = ", ".join(str(p) for p in frf_set.source)
    return ArchiveFit(directory=source, block=frf_set.name, tension_nominal_N=tension, reference=reference,
                      input_scale=scale, tension_readings_N=readings, n_averages=n_avg, result=result)
