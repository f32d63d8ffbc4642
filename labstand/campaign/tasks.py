"""The per-source functions a campaign maps: fit, identify, reprocess. Each returns one row per block.

A task is a small frozen object (picklable, so Dask ships it to the workers once per source) with a
``name``, its ``options()`` as plain JSON data (recorded in every row, so a resumed campaign can check it
runs the same analysis) and ``__call__(source) -> list[dict]``: one flat row per block of the source (an
archive's tension blocks; one row for external data). A block that fails is a row with ``status =
'failed'`` and its ``error``; a source that cannot be read at all raises, and the engine turns that into
one failed row. Rows hold numbers, strings, booleans and ``None`` only; lists (the modes, the peaks) are
JSON text, so the same row fits Parquet and CSV.

The fit is :func:`labstand.fit.fit_archive` with the options of ``labstand fit`` (same defaults), and its
row is :func:`fit_row` of the fit's ``as_dict()``: ``labstand fit ARCHIVE --json`` and a campaign give the
same numbers. Identification is LSCF/LSFD (:func:`labstand.fit.identify_modes`) on an archive block's FRFs,
or on the FRFs of external time data (:func:`labstand.scan.reprocess.reprocess`).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol

from labstand.errors import ConfigError, DataFormatError

#: Normal quantile of a two-sided 95 % interval.
Z95 = 1.959963984540054
#: Keys under which a fit's parameter may carry its own 95 % interval ([low, high]); else value +- 1.96 std.
INTERVAL_KEYS: tuple[str, ...] = ("interval_95", "ci_95", "interval95", "ci95")


class Task(Protocol):
    """What :func:`labstand.campaign.run` maps over sources."""

    name: str

    def options(self) -> dict[str, Any]: ...

    def __call__(self, source: str) -> list[dict[str, Any]]: ...


def failure(exc: BaseException) -> dict[str, Any]:
    """The columns of a failed row: status, error (one line), error_type."""
    text = "; ".join(part.strip() for part in (str(exc) or type(exc).__name__).splitlines() if part.strip())
    return {"status": "failed", "error": text, "error_type": type(exc).__name__}


def _finite(value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        return math.nan
    return out if math.isfinite(out) else math.nan


def _json_list(items: Sequence[Any]) -> str:
    from labstand.archive.provenance import to_jsonable

    return json.dumps(to_jsonable(list(items), nonfinite_as_null=True), separators=(",", ":"))


def _mode_columns(modes: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> dict[str, Any]:
    """``mode<k>_<key>`` columns (k 1-based) plus ``n_modes`` and all of them as JSON in ``modes``."""
    row: dict[str, Any] = {"n_modes": len(modes), "modes": _json_list(modes)}
    for k, mode in enumerate(modes, start=1):
        for key in keys:
            row[f"mode{k}_{key}"] = _finite(mode.get(key))
    return row


def parameter_interval(name: str, parameter: Mapping[str, Any]) -> tuple[float, float]:
    """The 95 % interval of a fitted parameter: its own (INTERVAL_KEYS) when the fit gives one, else from
    the std: value +- 1.96 std for linear parameters, value x exp(+-1.96 std/value) for the parameters the
    fit searches in log (scales, damping), which is how their uncertainty was propagated."""
    for key in INTERVAL_KEYS:
        given = parameter.get(key)
        if isinstance(given, Sequence) and not isinstance(given, str) and len(given) == 2:
            return _finite(given[0]), _finite(given[1])
    from labstand.fit.parameters import PARAMETERS

    value, std = _finite(parameter.get("value")), _finite(parameter.get("std"))
    spec = PARAMETERS.get(name)
    if spec is not None and spec.log and value > 0:
        factor = math.exp(Z95 * std / value)
        return value / factor, value * factor
    return value - Z95 * std, value + Z95 * std


FIT_MODE_KEYS = ("frequency_Hz", "damping_ratio", "model_frequency_Hz", "model_damping_ratio", "mac")


def fit_row(document: Mapping[str, Any]) -> dict[str, Any]:
    """One flat row of a fit's ``as_dict()`` (what ``labstand fit --json`` prints): per parameter ``<name>``,
    ``<name>_std``, ``<name>_low95``, ``<name>_high95``, ``<name>_at_bound``; the residual; the modes."""
    row: dict[str, Any] = {"n_points": document.get("n_points"), "reference": document.get("reference"),
                           "input_scale_V_per_V": _finite(document.get("input_scale_V_per_V")),
                           "n_averages": document.get("n_averages")}
    for name, p in document.get("parameters", {}).items():
        low, high = parameter_interval(name, p)
        row.update({name: _finite(p.get("value")), f"{name}_std": _finite(p.get("std")),
                    f"{name}_low95": low, f"{name}_high95": high, f"{name}_at_bound": bool(p.get("at_bound"))})
    residual = document.get("residual", {})
    row.update({"residual_rms_initial": _finite(residual.get("rms_initial")),
                "residual_rms": _finite(residual.get("rms")), "sigma": _finite(residual.get("sigma")),
                "n_lines": residual.get("n_lines"), "polarity_flipped": bool(document.get("polarity_flipped")),
                "fit_elapsed_s": _finite(document.get("elapsed_s"))})
    row.update(_mode_columns(document.get("modes", []), FIT_MODE_KEYS))
    return row


def _open_archive(source: str, what: str):
    from labstand.archive import SessionArchive
    from labstand.campaign.sources import is_archive

    if not is_archive(Path(source)):
        raise DataFormatError(f"{source}: {what} needs a session archive (a folder with session.json)")
    return SessionArchive.open(source)


def _blocks_with_points(archive, source: str) -> list[str]:
    blocks = [b for b in archive.blocks() if archive.completed_points(b)]
    if not blocks:
        raise DataFormatError(f"{source}: no block has any finished point")
    return blocks


def _per_block(archive, source: str, work) -> list[dict[str, Any]]:
    """``work(block) -> row`` for every block with points; a block that raises is a failed row."""
    rows = []
    for block in _blocks_with_points(archive, source):
        row: dict[str, Any] = {"block": block, "tension_nominal_N": float(archive.plan.tension_of(block))}
        try:
            row.update(work(block))
        except Exception as exc:  # noqa: BLE001 - one bad block is a row with its error, never the campaign's end
            row.update(failure(exc))
        rows.append(row)
    return rows


@dataclass(frozen=True)
class FitTask:
    """FE model updating of every block of an archive (``labstand fit``'s options and defaults).

    Attributes
    ----------
    free : parameter names or aliases (labstand.fit.parameters); None: the fit's default
    band_Hz : fit band [Hz]; None: the fit's default
    estimator : 'H1' or 'H2'
    tension_prior : None, 'loadcell' or (mean_N, std_N)
    n_elements : model elements while fitting; None: the fit's default
    method : 'direct' or 'modal' model FRFs
    """

    free: tuple[str, ...] | str | None = None
    band_Hz: tuple[float, float] | None = None
    estimator: str = "H1"
    tension_prior: str | tuple[float, float] | None = None
    n_elements: int | None = None
    method: str = "direct"
    name: ClassVar[str] = "fit"

    def __post_init__(self) -> None:
        from labstand.fit.parameters import parse_free
        from labstand.fit.update import DEFAULT_BAND_HZ, DEFAULT_ELEMENTS, DEFAULT_FREE

        object.__setattr__(self, "free", parse_free(self.free or DEFAULT_FREE))
        object.__setattr__(self, "band_Hz", tuple(float(f) for f in (self.band_Hz or DEFAULT_BAND_HZ)))
        object.__setattr__(self, "n_elements", int(self.n_elements or DEFAULT_ELEMENTS))
        if self.estimator not in ("H1", "H2"):
            raise ConfigError("unknown estimator", key="estimator", value=self.estimator, allowed="H1, H2")
        if self.method not in ("direct", "modal"):
            raise ConfigError("unknown model FRF method", key="method", value=self.method, allowed="direct, modal")
        prior = self.tension_prior
        if prior is not None and prior != "loadcell":
            mean, std = (float(v) for v in prior)  # type: ignore[union-attr]
            if not (math.isfinite(mean) and math.isfinite(std) and std > 0):
                raise ConfigError("tension prior must be a finite mean and a positive std [N]", key="tension_prior",
                                  value=prior)
            object.__setattr__(self, "tension_prior", (mean, std))

    def options(self) -> dict[str, Any]:
        return {"free": list(self.free), "band_Hz": list(self.band_Hz), "estimator": self.estimator,
                "tension_prior": list(self.tension_prior) if isinstance(self.tension_prior, tuple)
                else self.tension_prior, "n_elements": self.n_elements, "method": self.method}

    def fit(self, source: str, block: str | None = None):
        """The :class:`labstand.fit.ArchiveFit` of one block, exactly as ``labstand fit`` computes it."""
        from labstand.fit.archive_fit import fit_archive
        from labstand.fit.update import TensionPrior

        prior = TensionPrior(*self.tension_prior) if isinstance(self.tension_prior, tuple) else self.tension_prior
        return fit_archive(source, block=block, free=self.free, band_Hz=self.band_Hz, estimator=self.estimator,
                           tension_prior=prior, n_elements=self.n_elements, method=self.method)

    def __call__(self, source: str) -> list[dict[str, Any]]:
        archive = _open_archive(source, "a fit")

        def work(block: str) -> dict[str, Any]:
            fit = self.fit(source, block)
            readings = fit.tension_readings_N
            return {"status": "ok", **fit_row(fit.as_dict()),
                    "tension_loadcell_N": sum(readings) / len(readings) if readings else math.nan}

        return _per_block(archive, source, work)


IDENTIFY_MODE_KEYS = ("frequency_Hz", "damping_ratio", "complexity")


def _modes_of(ident) -> list[dict[str, Any]]:
    return [{"mode": k + 1, "frequency_Hz": float(f), "damping_ratio": float(z), "complexity": float(c)}
            for k, (f, z, c) in enumerate(zip(ident.frequencies_Hz, ident.damping_ratios, ident.complexity))]


@dataclass(frozen=True)
class IdentifyTask:
    """Modal identification (LSCF poles, LSFD residues) of every block of an archive, or of external time data.

    Attributes
    ----------
    band_Hz : band [Hz]; default the fit's band for an archive, the whole axis above 0 Hz for time data
    estimator : 'H1' or 'H2' (archive FRFs and recomputed time data alike)
    max_order : highest LSCF model order of the stabilization chart
    window, averages, drive_channel : how time data are turned into FRFs (as ``labstand reprocess``)
    """

    band_Hz: tuple[float, float] | None = None
    estimator: str = "H1"
    max_order: int = 40
    window: str = "rectangular"
    averages: int | None = None
    drive_channel: int | None = None
    name: ClassVar[str] = "identify"

    def __post_init__(self) -> None:
        if self.band_Hz is not None:
            object.__setattr__(self, "band_Hz", tuple(float(f) for f in self.band_Hz))
        if self.estimator not in ("H1", "H2"):
            raise ConfigError("unknown estimator", key="estimator", value=self.estimator, allowed="H1, H2")
        if int(self.max_order) < 2:
            raise ConfigError("LSCF model order too low", key="max_order", value=self.max_order, allowed=">= 2")

    def options(self) -> dict[str, Any]:
        return {"band_Hz": None if self.band_Hz is None else list(self.band_Hz), "estimator": self.estimator,
                "max_order": int(self.max_order), "window": self.window, "averages": self.averages,
                "drive_channel": self.drive_channel}

    def _identify(self, f_Hz, H, x_m, coherence, band_Hz) -> dict[str, Any]:
        from labstand.fit.modal_id import identify_modes

        ident = identify_modes(f_Hz, H, x_m=x_m, band_Hz=band_Hz, coherence=coherence, max_order=int(self.max_order))
        return {"status": "ok", "n_points": int(H.shape[0]), "band_low_Hz": float(band_Hz[0]),
                "band_high_Hz": float(band_Hz[1]), **_mode_columns(_modes_of(ident), IDENTIFY_MODE_KEYS)}

    def __call__(self, source: str) -> list[dict[str, Any]]:
        import numpy as np

        from labstand.campaign.sources import is_archive

        if is_archive(Path(source)):
            from labstand.archive import SessionArchive
            from labstand.fit.update import DEFAULT_BAND_HZ

            archive = SessionArchive.open(source)

            def work(block: str) -> dict[str, Any]:
                m = archive.frf_matrix(block, estimator=self.estimator)
                return self._identify(m.f_Hz, m.H, m.x_m, m.coherence, self.band_Hz or DEFAULT_BAND_HZ)

            return _per_block(archive, source, work)
        from labstand.scan.reprocess import reprocess

        _, frfs = reprocess(source, estimator=self.estimator, window=self.window, averages=self.averages,
                            drive_channel=self.drive_channel)
        f = frfs[0].estimate.f_Hz
        H = np.vstack([frf.estimate.H[0] for frf in frfs])
        coherence = np.vstack([frf.estimate.coherence[0] for frf in frfs])
        band = self.band_Hz or (float(f[f > 0][0]), float(f[-1]))
        return [{"block": "", "tension_nominal_N": math.nan, **self._identify(f, H, None, coherence, band)}]


def frf_file_name(source: str, block: str) -> str:
    """A file name for the FRFs of ``source``'s ``block`` that two sources of the same name cannot share."""
    digest = hashlib.sha1(str(Path(source).resolve()).encode("utf-8")).hexdigest()[:8]
    return f"{Path(source).name}-{digest}{'-' + block if block else ''}.npz"


@dataclass(frozen=True)
class ReprocessTask:
    """FRFs again from raw time data (``labstand reprocess``): per block the FRF count, line spacing,
    coherence over the band and the resonance peaks of the RMS FRF; optionally the FRFs as ``.npz`` files.

    Attributes
    ----------
    estimator, window, averages, drive_channel, nperseg : as ``labstand reprocess``
    band_Hz : band of the coherence summary and the peaks [Hz] (default the whole axis)
    prominence_dB, min_rel_level_dB : peak criteria
    frf_dir : folder (shared by the workers) where each block's FRFs are written; None writes nothing
    """

    estimator: str = "H1"
    window: str = "rectangular"
    averages: int | None = None
    drive_channel: int | None = None
    nperseg: int | None = None
    band_Hz: tuple[float, float] | None = None
    prominence_dB: float = 6.0
    min_rel_level_dB: float = -20.0
    frf_dir: str | None = None
    name: ClassVar[str] = "reprocess"

    def __post_init__(self) -> None:
        if self.band_Hz is not None:
            object.__setattr__(self, "band_Hz", tuple(float(f) for f in self.band_Hz))
        if self.frf_dir is not None:
            object.__setattr__(self, "frf_dir", str(Path(self.frf_dir).resolve()))

    def options(self) -> dict[str, Any]:
        return {"estimator": self.estimator, "window": self.window, "averages": self.averages,
                "drive_channel": self.drive_channel, "nperseg": self.nperseg,
                "band_Hz": None if self.band_Hz is None else list(self.band_Hz),
                "prominence_dB": self.prominence_dB, "min_rel_level_dB": self.min_rel_level_dB,
                "frf_dir": self.frf_dir}

    def _summary(self, source: str, block: str, frfs: list) -> dict[str, Any]:
        import numpy as np

        from labstand.archive.atomic import write_atomic
        from labstand.scan.reprocess import write_frfs
        from labstand.signals.reprocess import find_frf_peaks

        est = frfs[0].estimate
        f = est.f_Hz
        H = np.vstack([frf.estimate.H[0] for frf in frfs])
        coherence = np.vstack([frf.estimate.coherence[0] for frf in frfs])
        lo, hi = self.band_Hz or (float(f[0]), float(f[-1]))
        band = (f >= lo) & (f <= hi) & np.all(np.isfinite(H), axis=0)
        with np.errstate(invalid="ignore"):
            rms = np.sqrt(np.nanmean(np.abs(H) ** 2, axis=0))
        peaks = find_frf_peaks(f, rms, prominence_dB=self.prominence_dB, min_rel_level_dB=self.min_rel_level_dB,
                               f_min_Hz=lo, f_max_Hz=hi, coherence=coherence.mean(axis=0))
        row = {"status": "ok", "n_frfs": len(frfs), "n_averages": int(est.n_averages), "df_Hz": float(est.df_Hz),
               "f_max_Hz": float(f[-1]), "estimator": est.estimator, "window": est.window.text,
               "coherence_median": float(np.median(coherence[:, band])) if band.any() else math.nan,
               "coherence_min": float(np.min(coherence[:, band])) if band.any() else math.nan,
               "n_peaks": len(peaks), "peaks_Hz": _json_list([p.f_Hz for p in peaks]), "frf_file": ""}
        if self.frf_dir is not None:
            target = Path(self.frf_dir) / frf_file_name(source, block)

            def writer(tmp: Path) -> None:
                # numpy appends .npz to any other name, so write beside the temporary name and move it there
                write_frfs(tmp.with_suffix(".npz"), frfs).rename(tmp)

            write_atomic(target, writer)
            row["frf_file"] = str(target)
        return row

    def __call__(self, source: str) -> list[dict[str, Any]]:
        from labstand.scan.reprocess import reprocess

        kind, frfs = reprocess(source, estimator=self.estimator, window=self.window, averages=self.averages,
                               drive_channel=self.drive_channel, nperseg=self.nperseg)
        if kind != "archive":
            return [{"block": "", "tension_nominal_N": math.nan, **self._summary(source, "", frfs)}]
        from labstand.archive import SessionArchive

        archive = SessionArchive.open(source)
        by_block: dict[str, list] = {}
        for frf in frfs:
            by_block.setdefault(frf.block, []).append(frf)
        return [{"block": block, "tension_nominal_N": float(archive.plan.tension_of(block)),
                 **self._summary(source, block, group)} for block, group in by_block.items()]


TASKS: dict[str, type] = {"fit": FitTask, "identify": IdentifyTask, "reprocess": ReprocessTask}


def task_named(name: str, **options: Any) -> Task:
    """A task by its name (``'fit'``, ``'identify'``, ``'reprocess'``) with options (its attributes)."""
    try:
        cls = TASKS[name]
    except KeyError:
        raise ConfigError("unknown campaign task", key="--do", value=name, allowed=", ".join(TASKS)) from None
    return cls(**options)
