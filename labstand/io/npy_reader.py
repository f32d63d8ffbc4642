"""Reader for records stored as numpy ``.npy`` arrays.

Layout: one record per file, a 2-D array of rows (channels) x samples. By default row 0 is the
time [s], row 1 the drive and every other row a response channel - the layout of the
impact-hammer measurements ``measurements_*.npy`` (time, force [N], acceleration [m/s^2]).
A 3-D file (n_records, n_rows, n_samples) holds several records in the same row layout.
"""

from __future__ import annotations

import logging
import math
import tokenize
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from labstand.errors import DataFormatError
from labstand.io.sources import PathLike, resolve_files
from labstand.io.timedata import TimeData, sample_rate_from_time

logger = logging.getLogger(__name__)


#: Longest .npy header read, bytes (numpy's own default limit; a real header is about 128 bytes).
MAX_HEADER_BYTES = 10_000
#: What numpy's header parser raises on a damaged header (it evaluates the header text as a literal).
_HEADER_ERRORS = (ValueError, SyntaxError, TypeError, KeyError, EOFError, OSError, OverflowError, RecursionError,
                  MemoryError, tokenize.TokenError)


def check_npy_header(path: Path) -> tuple[tuple[int, ...], np.dtype]:
    """Read and check a .npy header before any data is loaded: a readable header of a real numeric array
    whose data the file actually holds. A damaged header cannot make the reader allocate more than the
    file's size, or raise anything but DataFormatError.

    Returns
    -------
    (shape, dtype)
    """
    try:
        with open(path, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(fh, max_header_size=MAX_HEADER_BYTES)
            elif version == (2, 0):
                shape, _, dtype = np.lib.format.read_array_header_2_0(fh, max_header_size=MAX_HEADER_BYTES)
            else:
                raise DataFormatError(f"{path}: expected a .npy file of format version 1.0 or 2.0, found "
                                      f"{version[0]}.{version[1]}")
            offset = fh.tell()
        size = path.stat().st_size
    except DataFormatError:
        raise
    except _HEADER_ERRORS as exc:
        raise DataFormatError(f"{path}: expected a numpy .npy array, its header cannot be read: "
                              f"{type(exc).__name__}: {exc}") from None
    if dtype.hasobject or dtype.kind not in "fiu" or dtype.fields is not None or dtype.subdtype is not None:
        raise DataFormatError(f"{path}: expected a real numeric array, found dtype {dtype}")
    if not all(isinstance(n, int) and n >= 0 for n in shape):
        raise DataFormatError(f"{path}: the header's shape {shape!r} is not a shape")
    claimed = math.prod(shape) * dtype.itemsize
    if claimed > size - offset:
        raise DataFormatError(f"{path}: the header declares shape {shape} ({claimed} bytes of data) but the file "
                              f"holds {max(size - offset, 0)} bytes after its header: truncated or damaged")
    return tuple(shape), dtype


def _load(path: Path) -> np.ndarray:
    check_npy_header(path)
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise DataFormatError(f"{path}: expected a numpy .npy array, could not read it: {exc}") from exc
    if not isinstance(arr, np.ndarray):
        raise DataFormatError(f"{path}: expected a single .npy array, found {type(arr).__name__}")
    if arr.dtype.kind not in "fiu":
        raise DataFormatError(f"{path}: expected a real numeric array, found dtype {arr.dtype}")
    if arr.ndim == 2:
        arr = arr[np.newaxis]
    if arr.ndim != 3:
        raise DataFormatError(f"{path}: expected shape (n_rows, n_samples) or (n_records, n_rows, "
                              f"n_samples), found {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DataFormatError(f"{path}: expected finite samples, found NaN or inf")
    return arr.astype(float, copy=False)


def read_npy_records(source: PathLike | Sequence[PathLike], *,
                     time_row: int | None = 0,
                     drive_row: int | None = 1,
                     fs_Hz: float | None = None,
                     drive_unit: str = "",
                     response_units: Sequence[str] = (),
                     drive_name: str = "drive",
                     channel_names: Sequence[str] = ()) -> TimeData:
    """Read records from ``.npy`` files.

    Parameters
    ----------
    source
        A ``.npy`` file, a directory of them (natural name order) or a sequence of files.
    time_row
        Row holding the time [s] (the sample rate is derived from it and checked for uniform
        sampling), or None if there is none - then ``fs_Hz`` is required.
    drive_row
        Row holding the drive, or None for output-only data.
    fs_Hz
        Sample rate [Hz]; if given together with a time row, both must agree (1e-6 relative).
    drive_unit, response_units, drive_name, channel_names
        Labels carried into the result (units per response row, in row order).

    Returns
    -------
    TimeData
        Records from all files in order; ``responses`` holds every row that is neither time nor drive.

    Raises
    ------
    DataFormatError
        Naming the file: unreadable, wrong shape, non-uniform time, or files that disagree on
        shape or sample rate.
    """
    files = resolve_files(source, (".npy",))
    records: list[np.ndarray] = []
    rate: float | None = None
    first: Path | None = None
    for path in files:
        arr = _load(path)
        n_rows = arr.shape[1]
        for name, row in (("time_row", time_row), ("drive_row", drive_row)):
            if row is not None and not 0 <= row < n_rows:
                raise DataFormatError(f"{path}: {name} {row} not present: expected rows 0..{n_rows - 1}")
        if time_row is not None:
            file_rate = sample_rate_from_time(arr[0, time_row], f"{path} (row {time_row}, time)")
            for k in range(1, arr.shape[0]):
                sample_rate_from_time(arr[k, time_row], f"{path} (record {k}, row {time_row}, time)")
        elif fs_Hz is None:
            raise DataFormatError(f"{path}: no time row and no fs_Hz given: expected one of them")
        else:
            file_rate = float(fs_Hz)
        if fs_Hz is not None and abs(file_rate - fs_Hz) > 1e-6 * fs_Hz:
            raise DataFormatError(f"{path}: sample rate from the time row is {file_rate:.9g} Hz, "
                                  f"expected fs_Hz = {fs_Hz:g} Hz")
        if rate is None:
            rate, first = file_rate, path
        elif abs(file_rate - rate) > 1e-6 * rate:
            raise DataFormatError(f"{path}: sample rate {file_rate:.9g} Hz, expected {rate:.9g} Hz "
                                  f"as in {first}")
        if records and arr.shape[1:] != records[0].shape[1:]:
            raise DataFormatError(f"{path}: expected {records[0].shape[1]} rows x "
                                  f"{records[0].shape[2]} samples as in {first}, found "
                                  f"{arr.shape[1]} x {arr.shape[2]}")
        records.append(arr)
    data = np.concatenate(records, axis=0)
    resp_rows = [r for r in range(data.shape[1]) if r not in (time_row, drive_row)]
    if not resp_rows:
        raise DataFormatError(f"{files[0]}: expected at least one response row besides time and drive, "
                              f"found {data.shape[1]} rows")
    assert rate is not None
    logger.info("read %d records x %d responses x %d samples at %g Hz from %d .npy files",
                data.shape[0], len(resp_rows), data.shape[2], rate, len(files))
    return TimeData(
        fs_Hz=rate, drive=None if drive_row is None else data[:, drive_row, :],
        responses=data[:, resp_rows, :], drive_unit=drive_unit if drive_row is not None else "",
        response_units=tuple(response_units), drive_name=drive_name if drive_row is not None else "",
        channel_names=tuple(channel_names) or tuple(f"row{r}" for r in resp_rows),
        source=tuple(files),
        metadata={"format": "npy", "time_row": time_row, "drive_row": drive_row,
                  "response_rows": tuple(resp_rows)})
