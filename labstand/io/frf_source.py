"""Any source a user names -> FRF sets: the one entry point of ``identify``, ``fit``, ``report`` and
``reprocess``.

=========================  ===============================================================  ==============
source                     what is read                                                     kind
=========================  ===============================================================  ==============
archive directory          every block's archived FRFs (``session.json`` inside)            ``archive``
``.uff`` / ``.unv``        dataset 58 FRFs (function type 4) ...                            ``uff-frf``
                           ... or time histories (type 1), reprocessed into FRFs            ``uff-time``
``.csv``                   FRFs (a frequency column, :mod:`labstand.io.csv_frf`) ...        ``csv-frf``
                           ... or time records (a ``time`` column), reprocessed             ``csv-time``
``.npz``                   FRFs written by ``labstand reprocess --out``                     ``npz``
``.npy`` file or folder    time records (row 0 time, row 1 drive), reprocessed              ``npy``
=========================  ===============================================================  ==============

Time data is turned into FRFs by :func:`labstand.signals.reprocess.reprocess_time_data` with its
defaults (one continuous record: Welch segments with overlap and a Hann window; several records:
one average each); what was chosen is in :attr:`FrfSource.notes`, and a 1-average estimate has no
coherence (it would be 1 by construction).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labstand.errors import ConfigError, DataFormatError
from labstand.io.frfset import FrfDof, FrfSet, quantity_from_unit
from labstand.io.sources import PathLike

logger = logging.getLogger(__name__)

FRF_KINDS = ("archive", "uff-frf", "csv-frf", "npz")
TIME_KINDS = ("uff-time", "csv-time", "npy")
SOURCE_KINDS = FRF_KINDS + TIME_KINDS
_CSV_TIME_NAMES = ("time", "t", "t_s", "time_s")


@dataclass(frozen=True)
class TimeOptions:
    """How time data becomes FRFs (the ``reprocess`` options; None = the defaults)."""

    estimator: str = "H1"
    window: str | None = None
    averages: int | None = None
    drive_channel: int | None = None
    nperseg: int | None = None


@dataclass(frozen=True)
class FrfSource:
    """What :func:`read_frf_source` read.

    Attributes
    ----------
    path : Path
    kind : str
        One of :data:`SOURCE_KINDS`.
    sets : tuple of FrfSet
        One per archive block / UFF load case; one for other files.
    notes : tuple of str
        Choices made while reading, to show the user (averaging, repairs, band, missing coherence).
    estimates : tuple
        The :class:`labstand.signals.frf.FRFEstimate` behind each set, for time data (else empty).
    """

    path: Path
    kind: str
    sets: tuple[FrfSet, ...]
    notes: tuple[str, ...] = ()
    estimates: tuple[Any, ...] = field(default_factory=tuple)

    def as_dict(self) -> dict[str, Any]:
        return {"source": str(self.path), "kind": self.kind, "notes": list(self.notes),
                "sets": [s.summary() for s in self.sets]}


def _csv_first_columns(path: Path) -> list[str]:
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as fh:
            for line in fh:
                if line.strip() and not line.startswith("#"):
                    return [c.strip().split("[")[0].strip().lower() for c in line.split(",")]
    except OSError as exc:
        raise DataFormatError(f"{path}: cannot read: {exc}") from exc
    raise DataFormatError(f"{path}: expected a CSV header line, found an empty file")


def source_kind(source: PathLike) -> str:
    """Which reader a source needs (one of :data:`SOURCE_KINDS`); see the module docstring.

    Raises
    ------
    DataFormatError
        If the path does not exist or is of no known kind.
    """
    p = Path(source)
    if p.is_dir():
        if (p / "session.json").is_file():
            return "archive"
        suffixes = {q.suffix.lower() for q in p.iterdir() if q.is_file()}
        if ".npy" in suffixes:
            return "npy"
        if ".csv" in suffixes:
            return "csv-time"
        raise DataFormatError(f"{p}: expected a session archive (session.json) or a folder of .npy or .csv time "
                              "records, found neither")
    if not p.exists():
        raise DataFormatError(f"{p}: no such file or folder")
    suffix = p.suffix.lower()
    if suffix in (".uff", ".unv"):
        from labstand.io.uff_frf import FUNC_TIME, uff_function_types

        _, funcs = uff_function_types(p)
        return "uff-time" if funcs and FUNC_TIME in funcs and 4 not in funcs else "uff-frf"
    if suffix in (".csv", ".txt"):
        return "csv-time" if _csv_first_columns(p)[0] in _CSV_TIME_NAMES else "csv-frf"
    if suffix == ".npz":
        return "npz"
    if suffix == ".npy":
        return "npy"
    raise DataFormatError(f"{p}: unknown data format '{suffix}'; expected a session archive folder, .uff/.unv, "
                          ".csv, .npz (FRFs) or .npy (time records)")


def frf_set_from_estimate(est: Any, *, source: Sequence[PathLike] = (), name: str = "",
                          x_m: Sequence[float] | None = None, labels: Sequence[str] | None = None) -> FrfSet:
    """An :class:`FrfSet` from a :class:`labstand.signals.frf.FRFEstimate` (coherence dropped at 1 average)."""
    names = labels or est.channel_names or tuple(f"response{i + 1}" for i in range(est.n_channels))
    band = excitation_band_Hz(est.f_Hz, est.G_ff)
    unit = est.response_units[0] if est.response_units and len(set(est.response_units)) == 1 else ""
    return FrfSet(f_Hz=est.f_Hz, H=est.H, coherence=est.coherence if est.n_averages > 1 else None,
                  quantity=quantity_from_unit(unit), response_unit=unit, reference_unit=est.drive_unit,
                  responses=tuple(FrfDof(n) for n in names), references=(FrfDof("drive"),), x_m=x_m, name=name,
                  estimator=est.estimator, source=tuple(Path(p) for p in source),
                  metadata={"format": "time data", "n_averages": est.n_averages, "window": est.window.text,
                            "df_Hz": est.df_Hz, "added_decay_rate_1_per_s": est.added_decay_rate_1_per_s,
                            "default_band_Hz": band})


#: The band time data is analysed in by default: where the drive spectrum is within this of its peak.
EXCITATION_RANGE_DB = 20.0


def excitation_band_Hz(f_Hz: np.ndarray, G_ff: np.ndarray) -> tuple[float, float] | None:
    """From the first line above 0 Hz to where the drive's auto spectrum (smoothed over 1 % of the lines)
    first falls EXCITATION_RANGE_DB below its peak: the band an impact or a chirp actually excited."""
    f = np.asarray(f_Hz, dtype=float)
    G = np.asarray(G_ff, dtype=float)
    width = max(3, f.size // 100) | 1
    smooth = np.convolve(np.pad(G, width // 2, mode="edge"), np.ones(width) / width, mode="valid")
    valid = f > 0
    if not np.any(valid & (smooth > 0)):
        return None
    peak = int(np.argmax(np.where(valid, smooth, -np.inf)))
    low = smooth < smooth[peak] * 10 ** (-EXCITATION_RANGE_DB / 10)
    above = np.flatnonzero(low & (np.arange(f.size) > peak))
    below = np.flatnonzero(low[:peak] & valid[:peak])
    lo = float(f[below[-1] + 1]) if below.size else float(f[valid][0])
    hi = float(f[above[0] - 1]) if above.size else float(f[-1])
    return (lo, hi) if hi > lo else None


def _from_time(path: Path, kind: str, options: TimeOptions) -> FrfSource:
    from labstand.io import read_csv_records, read_npy_records, read_uff_time
    from labstand.signals.reprocess import averaging_text, reprocess_time_data

    data = {"npy": read_npy_records, "csv-time": read_csv_records, "uff-time": read_uff_time}[kind](path)
    est = reprocess_time_data(data, estimator=options.estimator, window=options.window,  # type: ignore[arg-type]
                              averages=options.averages, drive_channel=options.drive_channel, nperseg=options.nperseg)
    notes = [f"time data reprocessed ({est.estimator}): {averaging_text(est)}"]
    notes += [f"repaired: {r}" for r in data.metadata.get("repairs", ())]
    if est.added_decay_rate_1_per_s:
        notes.append(f"the exponential window adds a decay rate of {est.added_decay_rate_1_per_s:.4g} 1/s to every "
                     "pole (damping ratios are reported with it removed)")
    return FrfSource(path=path, kind=kind, sets=(frf_set_from_estimate(est, source=data.source, name=path.stem),),
                     notes=tuple(notes), estimates=(est,))


def read_frf_source(source: PathLike, *, blocks: Sequence[str] | None = None, estimator: str = "H1",
                    include_failed: bool = False, geometry: PathLike | None = None,
                    time: TimeOptions | None = None) -> FrfSource:
    """Read ``source`` as FRF sets, whatever it is (see the module docstring).

    Parameters
    ----------
    blocks
        Archive blocks to read (default every block with points).
    estimator
        ``'H1'`` or ``'H2'`` for archives, npz files and time data.
    include_failed
        Archives: also points whose status is 'failed'.
    geometry
        A UFF file with the nodes of a UFF FRF file that has none.
    time
        How time data becomes FRFs.

    Raises
    ------
    DataFormatError, ConfigError
        Naming the file (and block, dataset, column) and what is wrong.
    """
    path = Path(source)
    kind = source_kind(path)
    options = time or TimeOptions(estimator=estimator)
    if kind in TIME_KINDS:
        return _from_time(path, kind, options)
    if options.drive_channel is not None or options.nperseg is not None or options.averages is not None:
        raise ConfigError(f"{path} holds FRFs, not time data: there is nothing to reprocess",
                          key="--drive-channel/--nperseg/--averages", allowed="time data (.npy, a CSV with a time "
                                                                              "column, UFF time histories)")
    if kind == "archive":
        from labstand.archive import SessionArchive
        from labstand.archive.frames import default_band_Hz

        archive = SessionArchive.open(path)
        wanted = tuple(blocks) if blocks else tuple(b for b in archive.blocks() if archive.completed_points(b))
        for b in wanted:
            if b not in archive.blocks():
                raise ConfigError("no such block in the archive", key="--block", value=b,
                                  allowed=", ".join(archive.blocks()))
        if not wanted:
            raise DataFormatError(f"{path}: the archive has no finished point")
        sets = tuple(archive.frf_set(b, estimator=estimator, include_failed=include_failed) for b in wanted)
        band = default_band_Hz(archive)
        notes = (f"archived FRFs ({estimator}); default band {band[0]:g}-{band[1]:g} Hz: the session's quality-gate "
                 "band within the anti-alias low-pass",) if band else ()
        return FrfSource(path=path, kind=kind, sets=sets, notes=notes)
    if kind == "uff-frf":
        from labstand.io.uff_frf import read_uff_frfs

        sets = read_uff_frfs(path, geometry=geometry)
        notes = tuple(f"repaired: {r}" for r in sets[0].metadata.get("repairs", ())[:1])
    elif kind == "csv-frf":
        from labstand.io.csv_frf import read_csv_frfs

        sets, notes = (read_csv_frfs(path),), ()
    else:
        from labstand.io.npz_frf import read_npz_frfs

        sets, notes = (read_npz_frfs(path, estimator=estimator if estimator != "H1" else None),), ()
    if any(s.coherence is None for s in sets):
        notes += ("the file has no coherence: FRF lines are weighted equally",)
    return FrfSource(path=path, kind=kind, sets=tuple(sets), notes=tuple(notes))


def usable_band_Hz(frf_set: FrfSet, *, min_coherence: float = 0.5) -> tuple[float, float]:
    """The default analysis band of a set: its ``default_band_Hz`` metadata if it has one (archives: the
    gate band within the anti-alias low-pass), else every line above 0 Hz, trimmed at both ends to where
    the running median of the coherence (over 1 % of the lines) reaches ``min_coherence``."""
    given = frf_set.metadata.get("default_band_Hz")
    if given:
        return float(given[0]), float(given[1])
    f = frf_set.f_Hz
    finite = np.all(np.isfinite(frf_set.H), axis=(0, 1)) & (f > 0)
    if not finite.any():
        raise DataFormatError(f"{frf_set.where}: no frequency line above 0 Hz has a finite FRF value")
    idx = np.flatnonzero(finite)
    lo, hi = int(idx[0]), int(idx[-1])
    if frf_set.coherence is not None:
        coh = np.nanmean(frf_set.coherence, axis=(0, 1))
        width = max(3, f.size // 100) | 1
        pad = np.pad(coh, width // 2, mode="edge")
        running = np.median(np.lib.stride_tricks.sliding_window_view(pad, width), axis=1)
        good = np.flatnonzero((running >= min_coherence) & finite)
        if good.size >= 8:
            lo, hi = int(good[0]), int(good[-1])
    return float(f[lo]), float(f[hi])
