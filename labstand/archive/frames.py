"""An archive as the rest of the ecosystem wants it: FRF sets, an xarray Dataset, a pandas table.

- :func:`archive_frf_set`: one block as the :class:`labstand.io.FrfSet` every analysis takes;
- :func:`archive_to_xarray`: every block's FRFs in one ``xarray.Dataset`` with dims
  ``(block, point, frequency)`` and coordinates ``f_Hz``, ``x_m``, ``tension_N`` (indexed, so
  ``ds.sel(x_m=0.084, f_Hz=72.5, method="nearest")`` works);
- :func:`archive_to_dataframe`: one row per finished point with status, reason, retries, tensions and
  the quality gate's own metric.

Points are numbered from 1 for people (``point``) and keep their 0-based ``point_index`` beside it.
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from labstand.archive.errors import ArchiveError
from labstand.errors import DataFormatError
from labstand.io.frfset import FrfDof, FrfSet

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd
    import xarray as xr

    from labstand.archive.session import SessionArchive

#: UFF direction code of the vibrometer's measurement direction (normal to the strip).
DIRECTION_PLUS_Z = 3


def default_band_Hz(archive: "SessionArchive") -> tuple[float, float] | None:
    """The band an analysis of this session defaults to: the quality gate's band, capped at the anti-alias
    low-pass of the rig's ``[conditioning]`` (above it the FRFs are filter and noise); None if the archive
    records no gate band."""
    quality = archive.plan.details.get("quality")
    band = quality.get("band_Hz") if isinstance(quality, Mapping) else None
    if not (isinstance(band, (list, tuple)) and len(band) == 2 and all(isinstance(v, (int, float)) for v in band)):
        return None
    lo, hi = float(band[0]), float(band[1])
    conditioning = archive.metadata.rig_config.get("conditioning")
    cutoff = conditioning.get("low_pass_cutoff_Hz") if isinstance(conditioning, Mapping) else None
    if isinstance(cutoff, (int, float)) and 0 < cutoff < hi:
        hi = float(cutoff)
    return (lo, hi) if lo < hi else None


def plan_averages(details: Mapping[str, Any]) -> int | None:
    """Averages behind each FRF, from the plan details (top level or its ``acquisition`` table)."""
    acquisition = details.get("acquisition")
    for where in (details, acquisition if isinstance(acquisition, Mapping) else {}):
        for key in ("n_averages", "averages", "n_bursts", "bursts"):
            value = where.get(key)
            if isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 1:
                return int(value)
    return None


#: Floor on the noise of a point's mean reading [N] (a meter's display resolution).
MIN_READING_STD_N = 1e-3


def point_tension_N(attrs: Mapping[str, Any]) -> float:
    """Mean of the load-cell readings around the bursts of the point's FRF (its selected attempt's, when
    the attributes have them) [N]; NaN if none."""
    values = [attrs.get(f"selected_{k}", attrs.get(k)) for k in ("tension_before_N", "tension_after_N")]
    values = [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    return float(np.mean(values)) if values else math.nan


def reading_noise_N(attrs_list) -> float:
    """Noise of a point's mean of two readings [N], from the scatter of after - before (robust: MAD)."""
    diffs = []
    for attrs in attrs_list:
        before = attrs.get("selected_tension_before_N", attrs.get("tension_before_N"))
        after = attrs.get("selected_tension_after_N", attrs.get("tension_after_N"))
        if all(isinstance(v, (int, float)) and math.isfinite(v) for v in (before, after)):
            diffs.append(float(after) - float(before))
    if len(diffs) < 3:
        return MIN_READING_STD_N
    d = np.asarray(diffs)
    # one reading has sigma = 1.4826 MAD(d) / sqrt(2); the mean of two, half of 1.4826 MAD(d)
    return max(0.5 * 1.4826 * float(np.median(np.abs(d - np.median(d)))), MIN_READING_STD_N)


def scan_flag(attrs: Mapping[str, Any]) -> str | None:
    """The reason the scan flagged a point it kept (block consistency), or None."""
    try:
        quality = json.loads(attrs.get("quality_json") or "{}")
    except (TypeError, ValueError):
        return None
    if quality.get("tension_consistent") is False:
        return str(attrs.get("reason") or "tension departs from the block's running median")
    return None


def measurement_order(attrs_list) -> np.ndarray:
    """Rank of each point in measuring order (by start time, then index)."""
    keys = [str(a.get("started_utc", "")) + f"{int(a['point_index']):06d}" for a in attrs_list]
    return np.argsort(np.argsort(keys)).astype(float)


def archive_frf_set(archive: "SessionArchive", block: str, *, estimator: str = "H1",
                    include_failed: bool = False) -> FrfSet:
    """The FRFs of one block (velocity per volt of the FRF's reference) as an :class:`FrfSet`.

    ``metadata`` carries what a fit needs: ``block``, ``tension_nominal_N``, ``reference`` (one of
    ``labstand.archive.FRF_REFERENCES``), ``rig_config``, ``tension_readings_N``, ``n_averages``,
    ``point_indices`` and ``statuses``; per point ``point_tensions_N`` (its own load-cell tension),
    ``point_order`` (measuring order) and ``scan_flags`` (the scan's flag or None), and ``reading_noise_N``;
    and what an analysis should say of an archive that stopped early: ``planned_points``, ``missing_points``
    (1-based numbers of the planned points not finished) and ``archive_status``.

    Raises
    ------
    ArchiveError
        If the block has no point with an FRF.
    DataFormatError
        If its points disagree on the frequency axis or on what the FRFs are per volt of.
    """
    from labstand.archive.session import stack_frfs

    pairs = archive.point_frfs(block, include_failed=include_failed)
    if not pairs:
        raise ArchiveError(f"{archive.directory}: block {block} has no point with an FRF"
                           f"{'' if include_failed else ' (failed points excluded)'}")
    references = sorted({frf.reference for _, frf in pairs})
    if len(references) != 1:
        raise DataFormatError(f"{archive.directory}: block {block} mixes FRF references {references}; "
                              "reprocess the points against one drive record")
    matrix = stack_frfs(pairs, estimator=estimator)
    indices = [int(a["point_index"]) for a, _ in pairs]
    done = archive.completed_points(block)
    missing = tuple(i + 1 for i in range(len(archive.plan.x_m)) if i not in done)
    readings = tuple(float(v) for a, _ in pairs for v in (a.get("tension_before_N"), a.get("tension_after_N"))
                     if isinstance(v, (int, float)) and math.isfinite(v))
    return FrfSet(
        f_Hz=matrix.f_Hz, H=matrix.H, coherence=matrix.coherence, quantity="mobility", response_unit="m/s",
        reference_unit="V",
        responses=tuple(FrfDof(f"point {i + 1}", node=i + 1, direction=DIRECTION_PLUS_Z) for i in indices),
        references=(FrfDof(references[0]),), x_m=matrix.x_m, name=block, estimator=estimator,
        source=(archive.directory,),
        metadata={"format": "archive", "block": block, "tension_nominal_N": archive.plan.tension_of(block),
                  "reference": references[0], "rig_config": archive.metadata.rig_config,
                  "tension_readings_N": readings, "n_averages": plan_averages(archive.plan.details),
                  "default_band_Hz": default_band_Hz(archive),
                  "point_indices": tuple(indices), "statuses": tuple(str(a["status"]) for a, _ in pairs),
                  "point_tensions_N": tuple(point_tension_N(a) for a, _ in pairs),
                  "point_order": tuple(measurement_order([a for a, _ in pairs])),
                  "scan_flags": tuple(scan_flag(a) for a, _ in pairs),
                  "reading_noise_N": reading_noise_N([a for a, _ in pairs]),
                  "planned_points": len(archive.plan.x_m), "missing_points": missing, "archive_status": archive.status,
                  "simulated": archive.metadata.simulated})


def _quality(summary: Mapping[str, Any]) -> dict[str, Any]:
    raw = summary.get("quality_json")
    try:
        quality = json.loads(raw) if isinstance(raw, str) and raw else {}
    except json.JSONDecodeError:
        return {}
    return quality if isinstance(quality, dict) else {}


def gate_metric(summary: Mapping[str, Any]) -> float:
    """The coherence the quality gate held to its threshold for this point (its quantile over the band, or
    the minimum when the gate used the minimum); NaN when the archive does not record it."""
    quality = _quality(summary)
    value = quality.get("coherence_gate_value", summary.get("min_coherence"))
    return float(value) if isinstance(value, (int, float)) and value is not None else math.nan


def gate_threshold(archive: "SessionArchive") -> tuple[float | None, float | None]:
    """(min_coherence, coherence_quantile) of the session's gate, from the plan details (None if absent)."""
    quality = archive.plan.details.get("quality")
    quality = quality if isinstance(quality, Mapping) else {}
    value, q = quality.get("min_coherence"), quality.get("coherence_quantile")
    return (float(value) if isinstance(value, (int, float)) else None,
            float(q) if isinstance(q, (int, float)) else None)


def archive_to_dataframe(archive: "SessionArchive") -> "pd.DataFrame":
    """One row per finished point of every block (attributes only; no data read)."""
    import pandas as pd

    threshold, quantile = gate_threshold(archive)
    rows = []
    for block in archive.blocks():
        for s in archive.point_summaries(block):
            index = int(s["point_index"])
            rows.append({
                "block": block, "point": index + 1, "point_index": index, "x_m": float(s["x_m"]),
                "x_mm": 1e3 * float(s["x_m"]), "status": str(s["status"]), "reason": str(s.get("reason", "")),
                "retries": int(s.get("retries", 0)), "tension_nominal_N": float(s["tension_nominal_N"]),
                "tension_before_N": float(s.get("tension_before_N", math.nan)),
                "tension_after_N": float(s.get("tension_after_N", math.nan)),
                "gate_coherence": gate_metric(s), "gate_min_coherence": threshold,
                "gate_coherence_quantile": quantile, "min_coherence": float(s.get("min_coherence", math.nan)),
                "vibrometer_range_m_s_per_V": float(s.get("vibrometer_range_m_s_per_V", math.nan)),
                "started_utc": pd.Timestamp(s["started_utc"]), "finished_utc": pd.Timestamp(s["finished_utc"])})
    return pd.DataFrame(rows)


def archive_to_xarray(archive: "SessionArchive", *, estimator: str = "H1") -> "xr.Dataset":
    """Every block's FRFs as one Dataset: H1, H2, coherence over (block, point, frequency).

    Points without an FRF (not measured, or failed before one was computed) are NaN. ``status``
    (block, point) is '' there.

    Raises
    ------
    ArchiveError
        If no block has an FRF; DataFormatError if blocks differ in frequency axis.
    """
    import xarray as xr

    blocks = [b for b in archive.blocks() if archive.completed_points(b)]
    x_plan = np.asarray(archive.plan.x_m, dtype=float)
    f_Hz: np.ndarray | None = None
    n_p = x_plan.size
    data: dict[str, np.ndarray] = {}
    status = np.full((len(blocks), n_p), "", dtype=object)
    tension_mean = np.full(len(blocks), np.nan)
    for b, block in enumerate(blocks):
        pairs = archive.point_frfs(block, include_failed=True)
        for attrs, frf in pairs:
            if f_Hz is None:
                f_Hz = frf.f_Hz
                for name in ("H1", "H2"):
                    data[name] = np.full((len(blocks), n_p, f_Hz.size), np.nan + 0j)
                data["coherence"] = np.full((len(blocks), n_p, f_Hz.size), np.nan)
            elif frf.f_Hz.shape != f_Hz.shape or not np.allclose(frf.f_Hz, f_Hz, rtol=1e-12, atol=0.0):
                raise DataFormatError(f"{attrs['file']}: frequency axis differs from the session's first FRF")
            i = int(attrs["point_index"])
            data["H1"][b, i], data["H2"][b, i], data["coherence"][b, i] = frf.H1, frf.H2, frf.coherence
        summaries = archive.point_summaries(block)
        for s in summaries:
            status[b, int(s["point_index"])] = str(s["status"])
        readings = [float(s[k]) for s in summaries for k in ("tension_before_N", "tension_after_N")
                    if isinstance(s.get(k), (int, float)) and math.isfinite(float(s[k]))]
        tension_mean[b] = np.mean(readings) if readings else np.nan
    if f_Hz is None:
        raise ArchiveError(f"{archive.directory}: no block has a point with an FRF")
    dims = ("block", "point", "frequency")
    ds = xr.Dataset(
        {"H1": (dims, data["H1"], {"units": "(m/s)/V", "long_name": "H1 velocity per drive volt"}),
         "H2": (dims, data["H2"], {"units": "(m/s)/V", "long_name": "H2 velocity per drive volt"}),
         "coherence": (dims, data["coherence"], {"units": "1", "long_name": "ordinary coherence"}),
         "status": (("block", "point"), status.astype(str))},
        coords={"block": list(blocks), "point": np.arange(1, n_p + 1),
                "point_index": ("point", np.arange(n_p)),
                "x_m": ("point", x_plan, {"units": "m", "long_name": "planned position from the left grip"}),
                "f_Hz": ("frequency", f_Hz, {"units": "Hz"}),
                "tension_N": ("block", [archive.plan.tension_of(b) for b in blocks], {"units": "N",
                                                                                       "long_name": "nominal tension"}),
                "tension_mean_N": ("block", tension_mean, {"units": "N", "long_name": "mean load-cell reading"})},
        attrs={"archive": str(archive.directory), "simulated": int(archive.metadata.simulated),
               "estimator_default": estimator, "created_utc": archive.metadata.created_utc.isoformat()})
    return ds.set_xindex("x_m").set_xindex("f_Hz")
