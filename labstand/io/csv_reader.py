"""Reader for time records in CSV files.

Layout (one header line, then one line per sample; lines starting with ``#`` are comments)::

    # any comment lines
    time [s],record,drive [V],velocity_p1 [m/s],velocity_p2 [m/s]
    0.000000,0,0.0,1.2e-6,-3.0e-7
    ...

- a **time column** in seconds (default: the column whose name is ``time``);
- optionally a **record column** of integer record numbers (default: the column ``record`` if
  there is one); without it each file is one record;
- a **drive column** (default: the first column that is neither time nor record; ``None`` for
  output-only data);
- **response columns**: all the others, in file order (or the list you give).

A column is found by its full header text or by its name without the ``[unit]`` suffix; units are
taken from the ``[unit]`` suffix. All records (within and across files) must have the same
length and sample rate.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from labstand.errors import DataFormatError
from labstand.io.sources import PathLike, resolve_files
from labstand.io.timedata import TimeData, sample_rate_from_time

logger = logging.getLogger(__name__)

_UNIT_RE = re.compile(r"^\s*(?P<name>.*?)\s*\[(?P<unit>[^\]]*)\]\s*$")
class _FirstFreeColumn:
    """Default of ``drive_column``: the first column that is neither time nor record."""

    def __repr__(self) -> str:
        return "<first free column>"


_FIRST = _FirstFreeColumn()


def split_name_unit(header: str) -> tuple[str, str]:
    """``'drive [V]'`` -> ``('drive', 'V')``; a header without brackets has unit ''."""
    m = _UNIT_RE.match(header)
    return (m.group("name"), m.group("unit").strip()) if m else (header.strip(), "")


def _find(columns: list[str], wanted: str, path: Path, role: str) -> str:
    for col in columns:
        if col == wanted or split_name_unit(col)[0] == wanted:
            return col
    raise DataFormatError(f"{path}: expected a {role} column '{wanted}', found columns {columns}")


def _read_one(path: Path, *, time_column: str, record_column: str | None, drive_column: object,
              response_columns: Sequence[str] | None, delimiter: str
              ) -> tuple[float, np.ndarray | None, np.ndarray, str | None, list[str]]:
    try:
        # every number exactly as written: pandas < 3 parses the last bit loosely unless asked (and pandas 3
        # does it by default, deprecating the option)
        exact = {"float_precision": "round_trip"} if int(pd.__version__.split(".")[0]) < 3 else {}
        frame = pd.read_csv(path, comment="#", sep=delimiter, skipinitialspace=True, **exact)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as exc:
        raise DataFormatError(f"{path}: expected a CSV table with one header line, could not parse "
                              f"it: {exc}") from exc
    columns = [str(c).strip() for c in frame.columns]
    frame.columns = columns
    t_col = _find(columns, time_column, path, "time")
    rec_col: str | None = None
    if record_column is not None:
        rec_col = _find(columns, record_column, path, "record")
    elif any(split_name_unit(c)[0] == "record" for c in columns):
        rec_col = _find(columns, "record", path, "record")
    free = [c for c in columns if c not in (t_col, rec_col)]
    if drive_column is _FIRST:
        if not free:
            raise DataFormatError(f"{path}: expected a drive column after time/record, found columns {columns}")
        d_col: str | None = free[0]
    elif drive_column is None:
        d_col = None
    else:
        d_col = _find(columns, str(drive_column), path, "drive")
    if response_columns is None:
        r_cols = [c for c in free if c != d_col]
    else:
        r_cols = [_find(columns, c, path, "response") for c in response_columns]
    if not r_cols:
        raise DataFormatError(f"{path}: expected at least one response column, found columns {columns}")
    used = [t_col] + ([rec_col] if rec_col else []) + ([d_col] if d_col else []) + r_cols
    values = frame[used].apply(pd.to_numeric, errors="coerce")
    bad = values.isna().to_numpy()
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise DataFormatError(f"{path}: expected a number in column '{used[col]}' at data row {row + 1}, "
                              f"found {frame[used[col]].iloc[row]!r}")
    if rec_col is None:
        groups = [values]
    else:
        rec = values[rec_col].to_numpy()
        if np.any(rec != np.round(rec)):
            raise DataFormatError(f"{path}: expected integer record numbers in column '{rec_col}'")
        groups = [g for _, g in values.groupby(rec_col, sort=True)]
    lengths = {len(g) for g in groups}
    if len(lengths) != 1:
        raise DataFormatError(f"{path}: expected records of equal length, found lengths {sorted(lengths)}")
    rates = [sample_rate_from_time(g[t_col].to_numpy(), f"{path} (column '{t_col}')") for g in groups]
    if max(rates) - min(rates) > 1e-6 * max(rates):
        raise DataFormatError(f"{path}: expected one sample rate for all records, found "
                              f"{min(rates):.9g} .. {max(rates):.9g} Hz")
    drive = None if d_col is None else np.stack([g[d_col].to_numpy(float) for g in groups])
    resp = np.stack([g[r_cols].to_numpy(float).T for g in groups])
    return rates[0], drive, resp, d_col, r_cols


def read_csv_records(source: PathLike | Sequence[PathLike], *,
                     time_column: str = "time",
                     drive_column: str | None = _FIRST,  # type: ignore[assignment]
                     response_columns: Sequence[str] | None = None,
                     record_column: str | None = None,
                     delimiter: str = ",") -> TimeData:
    """Read records from CSV files in the layout of the module docstring.

    Parameters
    ----------
    source
        A ``.csv`` file, a directory of them (natural name order) or a sequence of files.
    time_column
        Name of the time column [s].
    drive_column
        Name of the drive column; default the first column that is neither time nor record;
        None for output-only data.
    response_columns
        Names of the response columns; default every remaining column.
    record_column
        Name of the integer record-number column; default ``record`` if present.
    delimiter
        Field separator.

    Returns
    -------
    TimeData

    Raises
    ------
    DataFormatError
        Naming the file and what was expected vs found (missing column, non-numeric value,
        non-uniform time, unequal records, files that disagree).
    """
    files = resolve_files(source, (".csv", ".txt"))
    drives: list[np.ndarray] = []
    resps: list[np.ndarray] = []
    rate = None
    layout: tuple[str | None, list[str]] | None = None
    for path in files:
        fs, drive, resp, d_col, r_cols = _read_one(
            path, time_column=time_column, record_column=record_column, drive_column=drive_column,
            response_columns=response_columns, delimiter=delimiter)
        if layout is None:
            rate, layout = fs, (d_col, r_cols)
        else:
            if (d_col, r_cols) != layout:
                raise DataFormatError(f"{path}: expected drive {layout[0]!r} and responses {layout[1]} as in "
                                      f"{files[0]}, found drive {d_col!r} and responses {r_cols}")
            assert rate is not None
            if abs(fs - rate) > 1e-6 * rate:
                raise DataFormatError(f"{path}: sample rate {fs:.9g} Hz, expected {rate:.9g} Hz as in {files[0]}")
            if resp.shape[2] != resps[0].shape[2]:
                raise DataFormatError(f"{path}: records of {resp.shape[2]} samples, expected "
                                      f"{resps[0].shape[2]} as in {files[0]}")
        resps.append(resp)
        if drive is not None:
            drives.append(drive)
    assert layout is not None and rate is not None
    d_col, r_cols = layout
    names_units = [split_name_unit(c) for c in r_cols]
    logger.info("read %d CSV files at %g Hz", len(files), rate)
    return TimeData(
        fs_Hz=rate, drive=np.concatenate(drives) if d_col is not None else None,
        responses=np.concatenate(resps), drive_unit=split_name_unit(d_col)[1] if d_col else "",
        response_units=tuple(u for _, u in names_units), drive_name=split_name_unit(d_col)[0] if d_col else "",
        channel_names=tuple(n for n, _ in names_units), source=tuple(files),
        metadata={"format": "csv", "drive_column": d_col, "response_columns": tuple(r_cols)})
