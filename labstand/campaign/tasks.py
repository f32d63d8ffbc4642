"""The per-source functions a campaign maps: fit, identify, reprocess. Each returns one row per block.

A task is a small frozen object (picklable, so Dask ships it to the workers once per source) with a
``name``, its ``options()`` as plain JSON data (recorded in every row, so a resumed campaign can check it
runs the same analysis) and ``__call__(source) -> list[dict]``: one flat row per block of the source (an
archive's tension blocks; one row for external data). A block that fails is a row with ``status =
'failed'`` and its ``error``; a source that cannot be read at all raises, and the engine turns that into
one failed row. Rows hold numbers, strings, booleans and ``None`` only; lists (the modes, the peaks) are
JSON text, so the same row fits Parquet and CSV.

Each task calls the function its command calls, with the same options and defaults: ``fit`` is
:func:`labstand.fit.fit_archive` (archives) or :func:`labstand.fit.archive_fit.fit_frf_set` (FRF files),
its row :func:`fit_row` of the fit's ``as_dict()``, so ``labstand fit SOURCE --json`` and a campaign give the
same numbers; ``identify`` is :func:`labstand.fit.identify.identify_source`; ``reprocess`` is
:func:`labstand.scan.reprocess.reprocess_source`.
"""

from __future__ import annotations

import hashlib
import json
import math
import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, Protocol

from labstand.errors import ConfigError, DataFormatError

#: Normal quantile of a two-sided 95 % interval.
Z95 = 1.959963984540054
#: Keys under which a fit's parameter may carry its own 95 % interval ([low, high]); else value +- 1.96 std.
INTERVAL_KEYS: tuple[str, ...] = ("interval_95",)   # the bootstrap interval of `labstand fit --json`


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
            low, high = _finite(given[0]), _finite(given[1])
            if math.isfinite(low) and math.isfinite(high):   # a fit without bootstrap gives [null, null]
                return low, high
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
                    f"{name}_low95": low, f"{name}_high95": high, f"{name}_at_bound": bool(p.get("at_bound")),
                    f"{name}_std_model_form": _finite(p.get("std_model_form")),
                    f"{name}_identifiable": bool(p.get("identifiable", True))})
    residual = document.get("residual", {})
    row.update({"residual_rms_initial": _finite(residual.get("rms_initial")),
                "residual_rms": _finite(residual.get("rms")), "sigma": _finite(residual.get("sigma")),
                "n_lines": residual.get("n_lines"), "polarity_flipped": bool(document.get("polarity_flipped")),
                "fit_elapsed_s": _finite(document.get("elapsed_s"))})
    skipped = [d["point"] for d in document.get("skipped_points", [])]   # damaged point files left out, 1-based
    row.update({"n_skipped_points": len(skipped), "skipped_points": _json_list(skipped)})
    row.update(_mode_columns(document.get("modes", []), FIT_MODE_KEYS))
    return row


class _TaskOptions:
    """``options()`` of a task dataclass: its fields as JSON data (tuples as lists)."""

    def options(self) -> dict[str, Any]:
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
                for f in fields(self)}  # type: ignore[arg-type]

    def _coerce(self, *names: str) -> None:
        """Optional sequences of numbers as tuples of floats (so options and pickles are canonical)."""
        for name in names:
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(float(v) for v in value))

    def _check_estimator(self) -> None:
        if getattr(self, "estimator") not in ("H1", "H2"):
            raise ConfigError("unknown estimator", key="estimator", value=getattr(self, "estimator"),
                              allowed="H1, H2")


def _per_block(names: Sequence[str], work) -> list[dict[str, Any]]:
    """``work(name) -> row`` for every block (set) name; a block that raises is a failed row."""
    rows = []
    for name in names:
        row: dict[str, Any] = {"block": name}
        try:
            row.update(work(name))
        except Exception as exc:  # noqa: BLE001 - one bad block is a row with its error, never the campaign's end
            row.update(failure(exc))
        rows.append(row)
    return rows


def _nominal_tension(frf_set) -> float:
    return _finite(frf_set.metadata.get("tension_nominal_N"))


@dataclass(frozen=True)
class FitTask(_TaskOptions):
    """FE model updating of every block of a source, as ``labstand fit SOURCE`` does it for one block:
    an archive block by :func:`labstand.fit.fit_archive`; FRFs from a file (UFF/CSV/npz, or time data), or
    an archive with ``x_m``/``tension_N`` given, by :func:`labstand.fit.archive_fit.fit_frf_set`.

    Attributes
    ----------
    free : parameter names or aliases (labstand.fit.parameters); None: the fit's default
    band_Hz : fit band [Hz]; None: the fit's default
    estimator : 'H1' or 'H2'
    tension_prior : None, 'loadcell' or (mean_N, std_N)
    n_elements : model elements while fitting; None: the fit's default
    method : model FRFs: 'direct' (the only method; kept for old scripts, as ``labstand fit --method``)
    bootstrap : bootstrap replicates for the 95 % intervals (0: none, intervals from the std); None: the
        fit's default, as ``labstand fit``
    x_m : response positions [m] for files without geometry (the same for every source; ``--x-mm``)
    tension_N : nominal tension the fit starts from [N] (default: each source's own)
    exclude_points : 1-based point numbers left out of every source's fit (``--exclude-points``; a source
        without such a point is a failed row)
    tension_model : each point's tension: 'loadcell', 'readings', 'drift' or 'block' (``--tension-model``)
    loss, loss_scale : robust loss on each point's RMS residual ('huber', 'soft_l1', 'linear') and the
        multiple of the median point's residual where it starts to down-weight (``--loss``, ``--loss-scale``)
    identifiability : hold at their start the parameters the data cannot pin down (False:
        ``--no-identifiability``)
    jacobian : 'analytic' or 'fd' model sensitivities (``--jacobian``)
    chain_response : also fit the measurement chain's response common to every point (False:
        ``--no-chain-response``)
    resample_bursts : archives: the bootstrap resamples each point's raw bursts too (False:
        ``--bootstrap-points-only``)
    """

    free: tuple[str, ...] | str | None = None
    band_Hz: tuple[float, float] | None = None
    estimator: str = "H1"
    tension_prior: str | tuple[float, float] | None = None
    n_elements: int | None = None
    method: str = "direct"
    x_m: tuple[float, ...] | None = None
    tension_N: float | None = None
    bootstrap: int | None = None
    exclude_points: tuple[int, ...] = ()
    tension_model: str = "loadcell"
    loss: str = "huber"
    loss_scale: float = 3.0
    identifiability: bool = True
    jacobian: str = "analytic"
    chain_response: bool = True
    resample_bursts: bool = True
    name: ClassVar[str] = "fit"

    def __post_init__(self) -> None:
        from labstand.fit.archive_fit import TENSION_MODELS
        from labstand.fit.parameters import parse_free
        from labstand.fit.update import DEFAULT_BAND_HZ, DEFAULT_ELEMENTS, DEFAULT_FREE, JACOBIANS, LOSSES

        object.__setattr__(self, "free", parse_free(self.free or DEFAULT_FREE))
        object.__setattr__(self, "band_Hz", tuple(float(f) for f in (self.band_Hz or DEFAULT_BAND_HZ)))
        object.__setattr__(self, "n_elements", int(self.n_elements or DEFAULT_ELEMENTS))
        self._coerce("x_m")
        self._check_estimator()
        if self.method != "direct":
            raise ConfigError("unknown model FRF method", key="method", value=self.method, allowed="direct")
        if self.bootstrap is not None:
            if int(self.bootstrap) != self.bootstrap or self.bootstrap < 0:
                raise ConfigError("bootstrap replicates must be a whole number >= 0", key="bootstrap",
                                  value=self.bootstrap, allowed="0, 1, 2, ...")
            object.__setattr__(self, "bootstrap", int(self.bootstrap))
        try:
            given = tuple(self.exclude_points)
            points = tuple(operator.index(n) for n in given if not isinstance(n, bool))
        except TypeError:
            given, points = (self.exclude_points,), ()
        if len(points) != len(given) or min(points, default=1) < 1:
            raise ConfigError("points to leave out are 1-based point numbers", key="exclude_points",
                              value=self.exclude_points, allowed="whole numbers >= 1, e.g. (12, 17)")
        object.__setattr__(self, "exclude_points", tuple(sorted(set(points))))
        for key, what, allowed in (("tension_model", "tension model", TENSION_MODELS), ("loss", "robust loss", LOSSES),
                                   ("jacobian", "Jacobian", JACOBIANS)):
            if getattr(self, key) not in allowed:
                raise ConfigError(f"unknown {what}", key=key, value=getattr(self, key), allowed=", ".join(allowed))
        if not (isinstance(self.loss_scale, (int, float)) and math.isfinite(self.loss_scale) and self.loss_scale > 0):
            raise ConfigError("robust loss scale must be positive", key="loss_scale", value=self.loss_scale,
                              allowed="> 0 (median point RMS residuals)")
        object.__setattr__(self, "loss_scale", float(self.loss_scale))
        for key in ("identifiability", "chain_response", "resample_bursts"):
            if not isinstance(getattr(self, key), bool):
                raise ConfigError(f"{key} is True or False", key=key, value=getattr(self, key), allowed="True, False")
        prior = self.tension_prior
        if prior is not None and prior != "loadcell":
            mean, std = (float(v) for v in prior)  # type: ignore[union-attr]
            if not (math.isfinite(mean) and math.isfinite(std) and std > 0):
                raise ConfigError("tension prior must be a finite mean and a positive std [N]", key="tension_prior",
                                  value=prior)
            object.__setattr__(self, "tension_prior", (mean, std))

    def _fit_options(self) -> dict[str, Any]:
        from labstand.fit.update import TensionPrior

        prior = TensionPrior(*self.tension_prior) if isinstance(self.tension_prior, tuple) else self.tension_prior
        bootstrap = {} if self.bootstrap is None else {"bootstrap": self.bootstrap}
        return dict(free=self.free, band_Hz=self.band_Hz, tension_prior=prior, n_elements=self.n_elements,
                    method=self.method, exclude_points=self.exclude_points, tension_model=self.tension_model,
                    loss=self.loss, loss_scale=self.loss_scale, identifiability=self.identifiability,
                    jacobian=self.jacobian, chain_response=self.chain_response, **bootstrap)

    @staticmethod
    def _row(fit) -> dict[str, Any]:
        readings = fit.tension_readings_N
        return {"status": "ok", "tension_nominal_N": float(fit.tension_nominal_N), **fit_row(fit.as_dict()),
                "tension_loadcell_N": sum(readings) / len(readings) if readings else math.nan}

    def __call__(self, source: str) -> list[dict[str, Any]]:
        from labstand.fit.archive_fit import fit_archive, fit_frf_set
        from labstand.io.frf_source import read_frf_source, source_kind

        if source_kind(source) == "archive" and self.x_m is None and self.tension_N is None:
            from labstand.archive import SessionArchive

            archive = SessionArchive.open(source)
            blocks = [b for b in archive.blocks() if archive.completed_points(b)]
            if not blocks:
                raise DataFormatError(f"{source}: no block has any finished point")
            return _per_block(blocks, lambda block: self._row(fit_archive(
                source, block=block, estimator=self.estimator, resample_bursts=self.resample_bursts,
                **self._fit_options())))
        sets = {s.name: s for s in read_frf_source(source, estimator=self.estimator).sets}

        def work(name: str) -> dict[str, Any]:
            frf_set = sets[name] if self.x_m is None else sets[name].with_positions(self.x_m)
            return self._row(fit_frf_set(frf_set, tension_N=self.tension_N, **self._fit_options()))

        return _per_block(list(sets), work)


IDENTIFY_MODE_KEYS = ("frequency_Hz", "damping_ratio", "damping_resolved", "damping_ratio_upper_bound", "complexity")


@dataclass(frozen=True)
class IdentifyTask(_TaskOptions):
    """Modal identification of every FRF set of a source, as ``labstand identify SOURCE``
    (:func:`labstand.fit.identify.identify_source`: LSCF poles, LSFD residues, damping checked against the
    line spacing).

    Attributes
    ----------
    band_Hz, order, n_modes : as ``labstand identify`` (--band, --order, --modes); None: its defaults
    estimator : 'H1' or 'H2'
    x_m : response positions [m] for sources without geometry (``--x-mm``)
    window, averages, drive_channel, nperseg : how time data become FRFs (None: the defaults)
    """

    band_Hz: tuple[float, float] | None = None
    order: int | None = None
    n_modes: int | None = None
    estimator: str = "H1"
    x_m: tuple[float, ...] | None = None
    window: str | None = None
    averages: int | None = None
    drive_channel: int | None = None
    nperseg: int | None = None
    name: ClassVar[str] = "identify"

    def __post_init__(self) -> None:
        self._coerce("band_Hz", "x_m")
        self._check_estimator()

    def __call__(self, source: str) -> list[dict[str, Any]]:
        from labstand.fit.identify import identify_source
        from labstand.io.frf_source import TimeOptions

        time = TimeOptions(estimator=self.estimator, window=self.window, averages=self.averages,
                           drive_channel=self.drive_channel, nperseg=self.nperseg)
        result = identify_source(source, band_Hz=self.band_Hz, order=self.order, n_modes=self.n_modes,
                                 estimator=self.estimator, time=time, x_m=self.x_m)
        notes = "; ".join(result.source.notes)
        rows = []
        for ident in result.sets:
            doc = ident.as_dict()
            modes = [{k: v for k, v in m.items() if k != "shape"} for m in doc["modes"]]
            rows.append({"block": ident.frf_set.name, "status": "ok", "tension_nominal_N": _nominal_tension(ident.frf_set),
                         "kind": result.source.kind, "n_points": ident.frf_set.n_responses,
                         "band_low_Hz": float(ident.band_Hz[0]), "band_high_Hz": float(ident.band_Hz[1]),
                         "order": int(ident.order), "df_Hz": _finite(doc["df_Hz"]), "frf": doc["frf"],
                         "notes": notes, **_mode_columns(modes, IDENTIFY_MODE_KEYS)})
        return rows


def frf_file_name(source: str) -> str:
    """A file name for the FRFs of ``source`` that two sources of the same name cannot share."""
    digest = hashlib.sha1(str(Path(source).resolve()).encode("utf-8")).hexdigest()[:8]
    return f"{Path(source).name}-{digest}.npz"


def consensus_peaks(peak_lists: Sequence[Sequence[float]], *, tolerance_Hz: float) -> list[float]:
    """Resonance frequencies seen in at least half of the FRFs: peaks of all FRFs are clustered (gaps wider
    than ``tolerance_Hz`` separate clusters) and each cluster holding peaks of >= half the FRFs gives its
    median frequency [Hz]."""
    tagged = sorted((f, i) for i, peaks in enumerate(peak_lists) for f in peaks)
    clusters: list[list[tuple[float, int]]] = []
    for f, i in tagged:
        if clusters and f - clusters[-1][-1][0] <= tolerance_Hz:
            clusters[-1].append((f, i))
        else:
            clusters.append([(f, i)])
    need = max(1, math.ceil(len(peak_lists) / 2))
    out = []
    for cluster in clusters:
        if len({i for _, i in cluster}) >= need:
            freqs = sorted(f for f, _ in cluster)
            n = len(freqs)
            out.append(freqs[n // 2] if n % 2 else 0.5 * (freqs[n // 2 - 1] + freqs[n // 2]))
    return out


@dataclass(frozen=True)
class ReprocessTask(_TaskOptions):
    """FRFs again from raw time data, as ``labstand reprocess SOURCE``
    (:func:`labstand.scan.reprocess.reprocess_source`), summarised per block: the FRF count, line spacing,
    lowest coherence over the band, and the resonance peaks that at least half of the block's FRFs show.

    Attributes
    ----------
    estimator, window, averages, drive_channel, nperseg, band_Hz, prominence_dB, min_rel_level_dB :
        as ``labstand reprocess`` (None: its defaults; the band: the session's gate band on archives)
    frf_dir : folder (shared by the workers) where each source's recomputed FRFs are written (.npz, one file
        per source); None writes nothing
    """

    estimator: str = "H1"
    window: str | None = None
    averages: int | None = None
    drive_channel: int | None = None
    nperseg: int | None = None
    band_Hz: tuple[float, float] | None = None
    prominence_dB: float = 6.0
    min_rel_level_dB: float = -20.0
    frf_dir: str | None = None
    name: ClassVar[str] = "reprocess"

    def __post_init__(self) -> None:
        self._coerce("band_Hz")
        self._check_estimator()
        if self.frf_dir is not None:
            object.__setattr__(self, "frf_dir", str(Path(self.frf_dir).resolve()))

    def _write(self, source: str, frfs: Sequence[Any]) -> str:
        from labstand.archive.atomic import write_atomic
        from labstand.scan.reprocess import write_frfs

        target = Path(self.frf_dir) / frf_file_name(source)  # type: ignore[arg-type]

        def writer(tmp: Path) -> None:
            # numpy appends .npz to any other name, so write beside the temporary name and move it there
            write_frfs(tmp.with_suffix(".npz"), list(frfs)).rename(tmp)

        write_atomic(target, writer)
        return str(target)

    def __call__(self, source: str) -> list[dict[str, Any]]:
        from labstand.scan.reprocess import reprocess_source

        result = reprocess_source(source, estimator=self.estimator, window=self.window, averages=self.averages,
                                  drive_channel=self.drive_channel, nperseg=self.nperseg, band_Hz=self.band_Hz,
                                  prominence_dB=self.prominence_dB, min_rel_level_dB=self.min_rel_level_dB)
        frf_file = self._write(source, result.frfs) if self.frf_dir is not None and result.frfs else ""
        by_block: dict[str, list[dict[str, Any]]] = {}
        for row in result.rows:
            by_block.setdefault(row.get("block") or "", []).append(row)
        tension = {}
        if result.kind == "archive":
            from labstand.archive import SessionArchive

            plan = SessionArchive.open(source).plan
            tension = {b: float(plan.tension_of(b)) for b in by_block}
        band = result.band_Hz
        out = []
        for block, rows in by_block.items():
            coherences = [r["min_coherence"] for r in rows if r.get("min_coherence") is not None]
            averages = [r["n_averages"] for r in rows if r.get("n_averages") is not None]
            peaks = consensus_peaks([[p["frequency_Hz"] for p in r["peaks"]] for r in rows], tolerance_Hz=2 * result.df_Hz)
            out.append({"block": block, "status": "ok", "tension_nominal_N": tension.get(block, math.nan),
                        "kind": result.kind, "n_frfs": len(rows), "n_averages": min(averages) if averages else None,
                        "df_Hz": float(result.df_Hz), "estimator": result.estimator or "", "window": result.window or "",
                        "band_low_Hz": math.nan if band is None else float(band[0]),
                        "band_high_Hz": math.nan if band is None else float(band[1]),
                        "coherence_min": min(coherences) if coherences else math.nan,
                        "n_peaks": len(peaks), "peaks_Hz": _json_list(peaks), "frf_file": frf_file,
                        "notes": "; ".join(result.notes)})
        return out


TASKS: dict[str, type] = {"fit": FitTask, "identify": IdentifyTask, "reprocess": ReprocessTask}


def task_named(name: str, **options: Any) -> Task:
    """A task by its name (``'fit'``, ``'identify'``, ``'reprocess'``) with options (its attributes)."""
    try:
        cls = TASKS[name]
    except KeyError:
        raise ConfigError("unknown campaign task", key="--do", value=name, allowed=", ".join(TASKS)) from None
    return cls(**options)
