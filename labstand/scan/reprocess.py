"""Offline FRFs: recompute H1/H2/coherence from an archive's raw bursts or from external time data.

Sources: a session archive directory (``session.json`` inside; every finished point's selected attempt,
drive = amplifier monitor scaled back to amplifier-input volts exactly as during the run), a ``.npy``
file or directory (labstand.io.read_npy_records: row 0 time, row 1 drive, then responses), a ``.csv``
file or directory (labstand.io.read_csv_records) or a UFF 58 file (labstand.io.read_uff_time; pick the
drive with ``drive_channel``).
"""

from __future__ import annotations

import csv
import logging
import math
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from labstand import progress
from labstand.errors import ConfigError, DataFormatError
from labstand.io import TimeData, read_csv_records, read_npy_records, read_uff_time
from labstand.signals.frf import FRFEstimate
from labstand.signals.reprocess import FRFPeak, find_frf_peaks, reprocess_time_data

log = logging.getLogger(__name__)

SOURCE_KINDS: tuple[str, ...] = ("archive", "npy", "csv", "uff")


@dataclass(frozen=True)
class ReprocessedFrf:
    """One recomputed FRF (one archive point, or one response channel of external data).

    Attributes
    ----------
    label : str
        ``'T10p50N/point 8'`` for archive points (1-based, as the archive's FRF sets label them: the eighth
        point), the channel name otherwise.
    estimate : FRFEstimate
        The estimate (one response channel).
    block : str or None
    point_index : int or None
    x_m : float or None
        Scan position, m (archive points only).
    status : str or None
        The point's status in the archive.
    """

    label: str
    estimate: FRFEstimate
    block: str | None = None
    point_index: int | None = None
    x_m: float | None = None
    status: str | None = None


def source_kind(source: str | Path) -> str:
    """Which reader a time-data source needs: ``'archive'``, ``'npy'``, ``'csv'`` or ``'uff'``.

    Raises
    ------
    DataFormatError
        If the source holds FRFs (nothing to recompute them from) or is of no known kind.
    """
    from labstand.io.frf_source import source_kind as any_kind

    kind = any_kind(source)
    kinds = {"archive": "archive", "npy": "npy", "csv-time": "csv", "uff-time": "uff"}
    if kind not in kinds:
        raise DataFormatError(f"{source}: holds FRFs ({kind}), not time data: there is nothing to recompute them "
                              "from; they are read as they are")
    return kinds[kind]


def archive_point_time_data(archive: Any, block: str, point_index: int) -> tuple[TimeData, dict[str, Any]]:
    """The selected attempt of one archive point as TimeData (drive in amplifier-input volts, velocity m/s)."""
    record = archive.point(block, point_index)
    attempt = record.selected
    scale = attempt.quality.get("drive_input_V_per_monitor_V")
    if not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale <= 0:
        amp = archive.metadata.rig_config.get("amplifier", {})
        try:
            scale = 1.0 / (float(amp["monitor_ratio"]) * float(amp["gain"]))
        except (KeyError, TypeError, ZeroDivisionError):
            raise DataFormatError(f"{archive.directory}: point {block}/{point_index} does not say how the monitor "
                                  "scales to amplifier-input volts (quality 'drive_input_V_per_monitor_V', or "
                                  "rig_config amplifier gain and monitor_ratio)") from None
    bursts = attempt.bursts
    data = TimeData(fs_Hz=bursts.fs_Hz, drive=bursts.drive_monitor_V * float(scale),
                    responses=bursts.velocity_m_s[:, np.newaxis, :], drive_unit="V", response_units=("m/s",),
                    drive_name="drive_monitor (amplifier input)", channel_names=("velocity",),
                    source=(Path(archive.directory),))
    return data, {"x_m": record.x_m, "status": record.status}


def reprocess(source: str | Path, *, estimator: str = "H1", window: str | None = None,
              averages: int | None = None, drive_channel: int | None = None, nperseg: int | None = None,
              blocks: tuple[str, ...] | None = None) -> tuple[str, list[ReprocessedFrf]]:
    """Recompute the FRFs of ``source``. Returns (source kind, FRFs in order).

    Parameters
    ----------
    source : path
        Archive directory, .npy file/dir, .csv file/dir, or UFF file.
    estimator : {'H1', 'H2'}
    window : str, optional
        :class:`labstand.signals.WindowSpec` text form (default: rectangular for bursts and records, Hann
        for one continuous record cut into Welch segments).
    averages : int, optional
        Use only the first ``averages`` bursts/records.
    drive_channel : int, optional
        For data without a drive (UFF): the response channel to use as drive.
    nperseg : int, optional
        Welch segments for continuous records.
    blocks : tuple of str, optional
        Archive blocks to use (default all).
    """
    kind = source_kind(source)
    options = dict(estimator=estimator, window=window, averages=averages, nperseg=nperseg)
    out: list[ReprocessedFrf] = []
    if kind == "archive":
        from labstand.archive import SessionArchive  # h5py only when an archive is read

        archive = SessionArchive.open(source)
        wanted = archive.blocks() if not blocks else tuple(blocks)
        for block in wanted:
            if block not in archive.blocks():
                raise ConfigError("no such block in the archive", key="--block", value=block,
                                  allowed=", ".join(archive.blocks()))
        todo = [(block, index) for block in wanted for index in archive.usable_points(block)]
        with progress.bar(total=len(todo), desc="reprocess", unit="point") as meter:
            for block, index in todo:
                try:
                    data, info = archive_point_time_data(archive, block, index)
                except DataFormatError as exc:  # a damaged point file: said and skipped, the others go on
                    log.warning("skipping damaged point %d of %s: %s", index + 1, block, exc)
                    meter.update()
                    continue
                est = reprocess_time_data(data, **options)  # type: ignore[arg-type]
                out.append(ReprocessedFrf(label=f"{block}/point {index + 1}", estimate=est, block=block,
                                          point_index=index, x_m=info["x_m"], status=info["status"]))
                meter.update()
        if not out:
            raise DataFormatError(f"{source}: the archive has no finished point to reprocess")
        return kind, out
    data = {"npy": read_npy_records, "csv": read_csv_records, "uff": read_uff_time}[kind](source)
    est = reprocess_time_data(data, drive_channel=drive_channel, **options)  # type: ignore[arg-type]
    for i, name in enumerate(est.channel_names or tuple(f"response{i + 1}" for i in range(est.H1.shape[0]))):
        single = replace(est, H1=est.H1[i:i + 1], H2=est.H2[i:i + 1], coherence=est.coherence[i:i + 1],
                         G_xx=est.G_xx[i:i + 1], channel_names=(name,),
                         response_units=est.response_units[i:i + 1] if est.response_units else ())
        out.append(ReprocessedFrf(label=name, estimate=single))
    return kind, out


def peaks_of(frf: ReprocessedFrf, *, band_Hz: tuple[float, float] | None = None, prominence_dB: float = 6.0,
             min_rel_level_dB: float | None = -20.0) -> tuple[FRFPeak, ...]:
    """Resonance peaks of one recomputed FRF (with the coherence at each)."""
    est = frf.estimate
    lo, hi = band_Hz if band_Hz is not None else (None, None)
    return find_frf_peaks(est.f_Hz, est.H[0], prominence_dB=prominence_dB, min_rel_level_dB=min_rel_level_dB,
                          f_min_Hz=lo, f_max_Hz=hi, coherence=est.coherence[0])


def write_frfs(path: str | Path, frfs: list[ReprocessedFrf]) -> Path:
    """Write the recomputed FRFs: ``.npz`` (f_Hz, labels, x_m, H1, H2, coherence stacked by FRF) or ``.csv``
    (f_Hz then ``<label>_<est>_re``, ``_im``, ``_coherence`` columns)."""
    p = Path(path)
    f_Hz = frfs[0].estimate.f_Hz
    for frf in frfs[1:]:
        if frf.estimate.f_Hz.shape != f_Hz.shape or not np.allclose(frf.estimate.f_Hz, f_Hz):
            raise DataFormatError(f"{frf.label}: frequency axis differs from {frfs[0].label}; write them apart")
    H1 = np.vstack([f.estimate.H1[0] for f in frfs])
    H2 = np.vstack([f.estimate.H2[0] for f in frfs])
    coh = np.vstack([f.estimate.coherence[0] for f in frfs])
    labels = [f.label for f in frfs]
    try:
        return _write(p, f_Hz, H1, H2, coh, labels, frfs)
    except OSError as exc:
        raise ConfigError(f"cannot write the FRFs: {exc.strerror or exc}", key="--out", value=str(p),
                          allowed="a .npz or .csv file in an existing, writable folder") from exc


def _write(p: Path, f_Hz: np.ndarray, H1: np.ndarray, H2: np.ndarray, coh: np.ndarray, labels: list[str],
           frfs: list[ReprocessedFrf]) -> Path:
    if p.suffix.lower() == ".npz":
        from labstand.io.frfset import FrfDof, FrfSet, quantity_from_unit
        from labstand.io.npz_frf import write_npz_frfs

        est = frfs[0].estimate
        unit = est.response_units[0] if est.response_units else ""
        frf_set = FrfSet(f_Hz=f_Hz, H=H1 if est.estimator == "H1" else H2, coherence=coh,
                         quantity=quantity_from_unit(unit), response_unit=unit, reference_unit=est.drive_unit,
                         responses=tuple(FrfDof(label) for label in labels), estimator=est.estimator, name=p.stem,
                         x_m=[np.nan if f.x_m is None else f.x_m for f in frfs])
        write_npz_frfs(p, frf_set, other_estimates={"H2" if est.estimator == "H1" else "H1":
                                                    H2 if est.estimator == "H1" else H1},
                       window=est.window.text, n_averages=np.array([f.estimate.n_averages for f in frfs]))
    elif p.suffix.lower() == ".csv":
        est_name = frfs[0].estimate.estimator
        H = H1 if est_name == "H1" else H2
        with open(p, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            header = ["f_Hz"]
            for label in labels:
                safe = re.sub(r"[^A-Za-z0-9]+", "_", label).strip("_")
                header += [f"{safe}_{est_name}_re", f"{safe}_{est_name}_im", f"{safe}_coherence"]
            writer.writerow(header)
            for k in range(f_Hz.size):
                row = [repr(float(f_Hz[k]))]
                for i in range(len(labels)):
                    row += [repr(float(H[i, k].real)), repr(float(H[i, k].imag)), repr(float(coh[i, k]))]
                writer.writerow(row)
    else:
        raise ConfigError("unknown output format", key="--out", value=str(p), allowed="a .npz or .csv file name")
    return p


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


@dataclass(frozen=True)
class ReprocessResult:
    """What :func:`reprocess_source` did: one row per FRF (label, block, point, x, averages, coherence, peaks).

    ``as_dict()`` is the ``labstand reprocess --json`` document (without the envelope).
    """

    source: Path
    kind: str
    estimator: str | None
    window: str | None
    band_Hz: tuple[float, float] | None
    notes: tuple[str, ...]
    rows: tuple[dict[str, Any], ...]
    df_Hz: float
    frfs: tuple[ReprocessedFrf, ...] = ()
    out: Path | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"source": str(self.source), "kind": self.kind, "estimator": self.estimator, "window": self.window,
                "band_Hz": None if self.band_Hz is None else list(self.band_Hz), "notes": list(self.notes),
                "df_Hz": self.df_Hz, "out": None if self.out is None else str(self.out), "frfs": list(self.rows)}


def _row(label: str, f: np.ndarray, H: np.ndarray, coh: np.ndarray | None, band: tuple[float, float] | None, *,
         prominence_dB: float, min_rel_level_dB: float, **fields: Any) -> dict[str, Any]:
    sel = (np.ones_like(f, dtype=bool) if band is None else (f >= band[0]) & (f <= band[1])) & np.isfinite(H)
    lo, hi = band if band is not None else (None, None)
    peaks = find_frf_peaks(f, H, prominence_dB=prominence_dB, min_rel_level_dB=min_rel_level_dB, f_min_Hz=lo,
                           f_max_Hz=hi, coherence=coh)
    return {"label": label, **fields,
            "min_coherence": None if coh is None or not np.any(sel) else _finite(float(np.min(coh[sel]))),
            "peaks": [{"frequency_Hz": p.f_Hz, "magnitude": p.magnitude, "coherence": p.coherence,
                       "prominence_dB": p.prominence_dB} for p in peaks]}


def reprocess_source(source: str | Path, *, estimator: str = "H1", window: str | None = None,
                     averages: int | None = None, drive_channel: int | None = None, nperseg: int | None = None,
                     blocks: tuple[str, ...] | None = None, band_Hz: tuple[float, float] | None = None,
                     prominence_dB: float = 6.0, min_rel_level_dB: float | None = -20.0,
                     out: str | Path | None = None) -> ReprocessResult:
    """FRFs of any source, with peaks and a coherence summary per FRF: what ``labstand reprocess`` prints.

    Time data and archives are reprocessed from their raw records (see :func:`reprocess`); a file of FRFs
    (UFF 58 type 4, CSV, npz) is read as it is. The band defaults to the session's gate band within the
    anti-alias low-pass (archives) or the lines with a value and coherence (FRF files); ``out`` writes the
    recomputed FRFs (.npz or .csv).
    """
    from labstand.io.frf_source import FRF_KINDS, read_frf_source, usable_band_Hz
    from labstand.io.frf_source import source_kind as any_kind
    from labstand.signals.reprocess import ONE_AVERAGE_NOTE, averaging_text

    path = Path(source)
    kind = any_kind(path)
    notes: list[str] = []
    band = band_Hz
    options = dict(prominence_dB=prominence_dB, min_rel_level_dB=min_rel_level_dB)
    if kind in FRF_KINDS and kind != "archive":
        if out is not None:
            raise ConfigError(f"{path} holds FRFs already: nothing is recomputed, so there is nothing new to write",
                              key="--out", value=str(out))
        read = read_frf_source(path, estimator=estimator)
        notes = ["FRFs read as they are: the file holds no time data to recompute them from", *read.notes]
        if band is None:
            band = usable_band_Hz(read.sets[0])
            notes.append(f"band {band[0]:g}-{band[1]:g} Hz: the lines with a value"
                         + (" and coherence >= 0.5" if read.sets[0].coherence is not None else "")
                         + " (--band to change)")
        rows = []
        for s in read.sets:
            for i, dof in enumerate(s.responses):
                x = None if s.x_m is None else float(s.x_m[i])
                rows.append(_row(f"{s.name}/{dof.label}", s.f_Hz, s.H[i, 0],
                                 None if s.coherence is None else s.coherence[i, 0], band, block=s.name, point=None,
                                 x_m=None if x is None or not math.isfinite(x) else x,
                                 x_mm=None if x is None or not math.isfinite(x) else 1e3 * x, status=None,
                                 n_averages=None, df_Hz=s.df_Hz,
                                 coherence_note=None if s.coherence is not None else "the file has no coherence",
                                 **options))
        return ReprocessResult(source=path, kind=kind, estimator=read.sets[0].estimator or None, window=None,
                               band_Hz=band, notes=tuple(notes), rows=tuple(rows), df_Hz=read.sets[0].df_Hz)
    if kind == "archive" and band is None:
        from labstand.archive import SessionArchive
        from labstand.archive.frames import default_band_Hz

        band = default_band_Hz(SessionArchive.open(path))
        if band is not None:
            notes.append(f"band {band[0]:g}-{band[1]:g} Hz: the session's quality-gate band within the anti-alias "
                         "low-pass (--band to change)")
    kind, frfs = reprocess(path, estimator=estimator, window=window, averages=averages, drive_channel=drive_channel,
                           nperseg=nperseg, blocks=blocks)
    notes.insert(0, averaging_text(frfs[0].estimate))
    written = write_frfs(out, frfs) if out is not None else None
    rows = []
    for frf in frfs:
        est = frf.estimate
        one = est.n_averages == 1
        row = _row(frf.label, est.f_Hz, est.H[0], None if one else est.coherence[0], band, block=frf.block,
                   point=None if frf.point_index is None else frf.point_index + 1,
                   x_m=frf.x_m, x_mm=None if frf.x_m is None else 1e3 * frf.x_m, status=frf.status,
                   n_averages=est.n_averages,
                   df_Hz=est.df_Hz, coherence_note=ONE_AVERAGE_NOTE if one else None, **options)
        rows.append(row)
    return ReprocessResult(source=path, kind=kind, estimator=estimator, window=frfs[0].estimate.window.text,
                           band_Hz=band, notes=tuple(notes), rows=tuple(rows), df_Hz=frfs[0].estimate.df_Hz,
                           frfs=tuple(frfs), out=written)
