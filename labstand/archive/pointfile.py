"""One point of one tension block as one HDF5 file (``blocks/<block>/point_<iii>.h5``).

Layout (format ``labstand-point/1``; every dataset carries a ``units`` attribute)::

    /                      attrs: format, block, tension_nominal_N, point_index, x_m, status, reason,
                           retries, n_attempts, selected_attempt, min_coherence, tension_before_N,
                           tension_after_N, vibrometer_range_m_s_per_V, started_utc, finished_utc,
                           quality_json, labstand_version
    /attempts/000 …        one group per attempt, in order; attrs: passed, reason, min_coherence,
                           tension_before_N, tension_after_N, vibrometer_range_m_s_per_V, fs_Hz,
                           started_utc, finished_utc, quality_json, has_frf
        drive_command_V    (n_bursts, n_samples) float64, V
        drive_monitor_V    (n_bursts, n_samples) float64, V
        velocity_m_s       (n_bursts, n_samples) float64, m/s
        overrange          (n_bursts,) bool            (only when known)
        burst, t_s         dimension scales of the raw datasets: burst number (1-based), time in the record [s]
        frf/               (only when has_frf) f_Hz (Hz, the dimension scale of the others), H1, H2
                           (complex128, (m/s)/V), coherence (1); attr reference
        linearity/         (only with stepped sines) the same raw datasets and scales, one row per line
                           (quality key linearity_lines_Hz); attr fs_Hz
    /frf                   soft link to the selected attempt's frf group (absent when it has none)

The file is written with :func:`labstand.archive.atomic.write_atomic`, so it exists complete or not at all.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from labstand import __version__
from labstand.archive.atomic import write_atomic
from labstand.archive.records import POINT_STATUSES, Attempt, BurstData, FrfData, PointRecord
from labstand.errors import DataFormatError
from labstand.filedigest import file_sha256

POINT_FORMAT = "labstand-point/1"

#: What h5py (and the HDF5 library under it) raises on a damaged file: flipped bytes surface as any of these.
_DAMAGE = (OSError, RuntimeError, ValueError, TypeError, KeyError, IndexError, OverflowError, UnicodeDecodeError,
           json.JSONDecodeError)
#: Root attributes every reader relies on, with the check each value must pass.
_REQUIRED_ROOT: dict[str, tuple[str, Any]] = {
    "block": ("a block name", lambda v: isinstance(v, str) and v != ""),
    "point_index": ("an integer >= 0", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0),
    "x_m": ("a finite position in m", lambda v: isinstance(v, (int, float)) and math.isfinite(v)),
    "status": (" or ".join(POINT_STATUSES), lambda v: v in POINT_STATUSES),
    "reason": ("a string", lambda v: isinstance(v, str)),
    "retries": ("an integer >= 0", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0),
    "min_coherence": ("a number", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)),
    "tension_before_N": ("a number", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)),
    "tension_after_N": ("a number", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)),
}

_RAW_UNITS = {"drive_command_V": "V", "drive_monitor_V": "V", "velocity_m_s": "m/s"}
_FRF_UNITS = {"f_Hz": "Hz", "H1": "(m/s)/V", "H2": "(m/s)/V", "coherence": "1"}


def point_filename(point_index: int) -> str:
    return f"point_{point_index:03d}.h5"


def _iso(value: _dt.datetime) -> str:
    return value.astimezone(_dt.timezone.utc).isoformat()


def _float_attr(value: float) -> float:
    return float(value) if value is not None else math.nan


def _write_frf(group: h5py.Group, frf: FrfData) -> None:
    for name, unit in _FRF_UNITS.items():
        dataset = group.create_dataset(name, data=getattr(frf, name))
        dataset.attrs["units"] = unit
    # f_Hz is the dimension scale of the others, so netCDF readers (xarray, h5netcdf) see it as a coordinate
    group["f_Hz"].make_scale("f_Hz")
    for name in ("H1", "H2", "coherence"):
        group[name].dims[0].attach_scale(group["f_Hz"])
    group.attrs["reference"] = frf.reference


def _write_raw_scales(group: h5py.Group, bursts: BurstData) -> None:
    """Dimension scales ``burst`` (1-based burst number) and ``t_s`` (time in the record [s]) of the raw
    datasets, so that ``xarray.open_dataset(..., engine='h5netcdf', group='attempts/000')`` names their axes."""
    burst = group.create_dataset("burst", data=np.arange(1, bursts.n_bursts + 1, dtype=np.int32))
    burst.attrs["units"] = "1"
    t_s = group.create_dataset("t_s", data=np.arange(bursts.n_samples) / float(bursts.fs_Hz))
    t_s.attrs["units"] = "s"
    burst.make_scale("burst")
    t_s.make_scale("t_s")
    for name in (*_RAW_UNITS, "overrange"):
        if name in group:
            group[name].dims[0].attach_scale(burst)
            if group[name].ndim == 2:
                group[name].dims[1].attach_scale(t_s)


def _write_bursts(group: h5py.Group, bursts: BurstData) -> None:
    for name, unit in _RAW_UNITS.items():
        dataset = group.create_dataset(name, data=np.asarray(getattr(bursts, name), dtype=np.float64))
        dataset.attrs["units"] = unit
        dataset.attrs["fs_Hz"] = float(bursts.fs_Hz)
        dataset.attrs["dims"] = "burst, sample"
    if bursts.overrange:
        group.create_dataset("overrange", data=np.asarray(bursts.overrange, dtype=bool))
    _write_raw_scales(group, bursts)


def _write_attempt(group: h5py.Group, attempt: Attempt) -> None:
    bursts = attempt.bursts
    _write_bursts(group, bursts)
    if attempt.linearity is not None:
        linearity = group.create_group("linearity")
        linearity.attrs["fs_Hz"] = float(attempt.linearity.fs_Hz)
        _write_bursts(linearity, attempt.linearity)
    attrs = group.attrs
    attrs["passed"] = bool(attempt.passed)
    attrs["reason"] = attempt.reason
    attrs["min_coherence"] = _float_attr(attempt.min_coherence)
    attrs["tension_before_N"] = _float_attr(attempt.tension_before_N)
    attrs["tension_after_N"] = _float_attr(attempt.tension_after_N)
    attrs["vibrometer_range_m_s_per_V"] = _float_attr(attempt.vibrometer_range_m_s_per_V)
    attrs["fs_Hz"] = float(bursts.fs_Hz)
    attrs["started_utc"] = _iso(attempt.started_utc)
    attrs["finished_utc"] = _iso(attempt.finished_utc)
    attrs["quality_json"] = json.dumps(attempt.quality, sort_keys=True)
    attrs["has_frf"] = attempt.frf is not None
    if attempt.frf is not None:
        _write_frf(group.create_group("frf"), attempt.frf)


def write_point_file(path: Path, record: PointRecord) -> str:
    """Write ``record`` to ``path`` atomically (never leaves a partial file under that name).

    Returns
    -------
    str
        SHA-256 of the file as written (hex): the archive journals it, and readers check it before the
        HDF5 library sees the file, which may hang or crash on damaged bytes.
    """
    digest: list[str] = []

    def writer(tmp: Path) -> None:
        write_hdf5(tmp)
        digest.append(file_sha256(tmp))

    def write_hdf5(tmp: Path) -> None:
        with h5py.File(tmp, "w-") as f:
            attrs = f.attrs
            attrs["format"] = POINT_FORMAT
            attrs["labstand_version"] = __version__
            attrs["block"] = record.block
            attrs["tension_nominal_N"] = float(record.tension_nominal_N)
            attrs["point_index"] = record.point_index
            attrs["x_m"] = float(record.x_m)
            attrs["status"] = record.status
            attrs["reason"] = record.reason
            attrs["retries"] = record.retries
            attrs["n_attempts"] = len(record.attempts)
            attrs["selected_attempt"] = record.selected_attempt
            attrs["min_coherence"] = _float_attr(record.min_coherence)
            attrs["tension_before_N"] = _float_attr(record.tension_before_N)
            attrs["tension_after_N"] = _float_attr(record.tension_after_N)
            attrs["vibrometer_range_m_s_per_V"] = _float_attr(record.selected.vibrometer_range_m_s_per_V)
            attrs["started_utc"] = _iso(record.started_utc)
            attrs["finished_utc"] = _iso(record.finished_utc)
            attrs["quality_json"] = json.dumps(record.selected.quality, sort_keys=True)
            attempts = f.create_group("attempts")
            for number, attempt in enumerate(record.attempts):
                _write_attempt(attempts.create_group(f"{number:03d}"), attempt)
            if record.frf is not None:
                f["frf"] = h5py.SoftLink(f"/attempts/{record.selected_attempt:03d}/frf")

    write_atomic(path, writer)
    return digest[0]


def _attr(path: Path, obj: h5py.HLObject, name: str) -> Any:
    try:
        value = obj.attrs[name]
    except KeyError:
        raise DataFormatError(f"{path}: {obj.name} has no attribute {name!r}; expected a {POINT_FORMAT} "
                              f"file written by labstand") from None
    return _decoded(value)


def _decoded(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.generic):
        return value.item()
    return value


def _all_attrs(obj: h5py.HLObject) -> dict[str, Any]:
    """Every attribute of an object, decoded (one pass: about half the cost of reading them by name)."""
    return {name: _decoded(value) for name, value in obj.attrs.items()}


def _dataset(path: Path, group: h5py.Group, name: str) -> np.ndarray:
    try:
        dataset = group[name]
    except KeyError:
        raise DataFormatError(f"{path}: {group.name} has no dataset {name!r}; expected a {POINT_FORMAT} file") from None
    if not isinstance(dataset, h5py.Dataset):
        raise DataFormatError(f"{path}: {dataset.name} is not a dataset; expected a {POINT_FORMAT} file")
    # A flipped byte in a dataspace can claim terabytes: check the claim against the file before allocating.
    # labstand writes contiguous, uncompressed datasets, so their data cannot be larger than the file.
    limit = path.stat().st_size if dataset.compression is None else 1000 * path.stat().st_size
    if dataset.size * dataset.dtype.itemsize > limit:
        raise DataFormatError(f"{path}: {dataset.name} claims {dataset.size} values "
                              f"({dataset.size * dataset.dtype.itemsize} bytes) in a file of "
                              f"{path.stat().st_size} bytes: the file is damaged")
    return dataset[()]


def _time(path: Path, obj: h5py.HLObject, name: str) -> _dt.datetime:
    text = _attr(path, obj, name)
    try:
        return _dt.datetime.fromisoformat(text)
    except (TypeError, ValueError):
        raise DataFormatError(f"{path}: {obj.name} attribute {name!r} is not an ISO 8601 time: {text!r}") from None


def _read_bursts(path: Path, group: h5py.Group) -> BurstData:
    overrange = tuple(bool(v) for v in _dataset(path, group, "overrange")) if "overrange" in group else ()
    return BurstData(fs_Hz=float(_attr(path, group, "fs_Hz")),
                     drive_command_V=_dataset(path, group, "drive_command_V"),
                     drive_monitor_V=_dataset(path, group, "drive_monitor_V"),
                     velocity_m_s=_dataset(path, group, "velocity_m_s"),
                     overrange=overrange)


def _read_attempt(path: Path, group: h5py.Group) -> Attempt:
    bursts = _read_bursts(path, group)
    linearity = _read_bursts(path, group["linearity"]) if "linearity" in group else None
    frf = None
    if _attr(path, group, "has_frf"):
        frf_group = group["frf"]
        frf = FrfData(**{name: _dataset(path, frf_group, name) for name in _FRF_UNITS},
                      reference=_attr(path, frf_group, "reference"))
    return Attempt(
        bursts=bursts, frf=frf, passed=bool(_attr(path, group, "passed")), reason=_attr(path, group, "reason"),
        min_coherence=float(_attr(path, group, "min_coherence")),
        tension_before_N=float(_attr(path, group, "tension_before_N")),
        tension_after_N=float(_attr(path, group, "tension_after_N")),
        vibrometer_range_m_s_per_V=float(_attr(path, group, "vibrometer_range_m_s_per_V")),
        started_utc=_time(path, group, "started_utc"), finished_utc=_time(path, group, "finished_utc"),
        quality=json.loads(_attr(path, group, "quality_json")), linearity=linearity)


@contextlib.contextmanager
def _reading(path: Path) -> Iterator[h5py.File]:
    """The open point file; any error the damaged file raises inside the block is a DataFormatError naming it."""
    try:
        f = h5py.File(path, "r")
    except _DAMAGE as exc:
        raise DataFormatError(f"{path}: cannot be opened as HDF5 ({exc}); the file is left untouched — "
                              f"move it aside to resume without it") from exc
    try:
        with f:
            yield f
    except DataFormatError:
        raise
    except _DAMAGE as exc:
        raise DataFormatError(f"{path}: damaged point file ({type(exc).__name__}: {exc}); the file is left "
                              f"untouched — move it aside to resume without it") from exc


def _root(path: Path, f: h5py.File) -> dict[str, Any]:
    """The root attributes, checked: the format tag and every attribute readers rely on."""
    fmt = _attr(path, f, "format")
    if fmt != POINT_FORMAT:
        raise DataFormatError(f"{path}: format {fmt!r}, expected {POINT_FORMAT!r}")
    attrs = _all_attrs(f)
    for name, (allowed, ok) in _REQUIRED_ROOT.items():
        if name not in attrs:
            raise DataFormatError(f"{path}: has no root attribute {name!r}; expected a {POINT_FORMAT} file "
                                  f"written by labstand")
        if not ok(attrs[name]):
            raise DataFormatError(f"{path}: root attribute {name!r} is {attrs[name]!r}, expected {allowed}")
    return attrs


def read_point_summary(path: Path) -> dict[str, Any]:
    """The root attributes of a point file (cheap: no data read); checks the format tag and that every
    attribute readers rely on is there and sensible (DataFormatError naming the file otherwise)."""
    with _reading(Path(path)) as f:
        return _root(Path(path), f)


def read_point_file(path: Path) -> PointRecord:
    """Read a whole point file back into a :class:`PointRecord`."""
    path = Path(path)
    with _reading(path) as f:
        _root(path, f)
        try:
            groups = f["attempts"]
        except KeyError:
            raise DataFormatError(f"{path}: no /attempts group; expected a {POINT_FORMAT} file") from None
        n_attempts = int(_attr(path, f, "n_attempts"))
        names = sorted(groups)
        if len(names) != n_attempts:
            raise DataFormatError(f"{path}: n_attempts says {n_attempts} but /attempts holds {len(names)} groups")
        try:
            attempts = [_read_attempt(path, groups[name]) for name in names]
            return PointRecord(block=_attr(path, f, "block"),
                               tension_nominal_N=float(_attr(path, f, "tension_nominal_N")),
                               point_index=int(_attr(path, f, "point_index")), x_m=float(_attr(path, f, "x_m")),
                               status=_attr(path, f, "status"), reason=_attr(path, f, "reason"),
                               attempts=attempts, selected_attempt=int(_attr(path, f, "selected_attempt")))
        except ValueError as exc:
            if isinstance(exc, DataFormatError):
                raise
            raise DataFormatError(f"{path}: inconsistent contents: {exc}") from exc


def read_point_frf(path: Path, root_attrs: dict[str, Any] | None = None) -> tuple[dict[str, Any], FrfData | None]:
    """The root attributes and the selected FRF of a point file, without reading any raw burst.

    ``root_attrs`` are the root attributes if already read (:func:`read_point_summary`), to skip that.
    """
    path = Path(path)
    with _reading(path) as f:
        attrs = _root(path, f) if root_attrs is None else dict(root_attrs)
        selected = _selected_attempt(f, attrs)
        if selected is not None:
            # the readings around the bursts the FRF was computed from (the root ones span all attempts)
            for name in ("tension_before_N", "tension_after_N", "started_utc"):
                attrs[f"selected_{name}"] = _attr(path, selected, name)
        if "frf" not in f:
            return attrs, None
        group = f["frf"]
        try:
            frf = FrfData(**{name: _dataset(path, group, name) for name in _FRF_UNITS},
                          reference=_attr(path, group, "reference"))
        except ValueError as exc:
            if isinstance(exc, DataFormatError):
                raise
            raise DataFormatError(f"{path}: inconsistent FRF: {exc}") from exc
        return attrs, frf


def _selected_attempt(f: h5py.File, attrs: dict[str, Any]) -> h5py.Group | None:
    name = f"{int(attrs.get('selected_attempt', -1)):03d}"
    attempts = f.get("attempts")
    return attempts[name] if attempts is not None and name in attempts else None


def read_selected_bursts(path: Path) -> tuple[BurstData | None, dict[str, Any]]:
    """The raw bursts and the quality metrics of the selected attempt of a point file."""
    path = Path(path)
    with _reading(path) as f:
        group = _selected_attempt(f, {"selected_attempt": _attr(path, f, "selected_attempt")})
        if group is None:
            return None, {}
        bursts = BurstData(fs_Hz=float(_attr(path, group, "fs_Hz")),
                           drive_command_V=_dataset(path, group, "drive_command_V"),
                           drive_monitor_V=_dataset(path, group, "drive_monitor_V"),
                           velocity_m_s=_dataset(path, group, "velocity_m_s"))
        return bursts, json.loads(_attr(path, group, "quality_json"))
