"""Reader for time histories in Universal File Format dataset 58 / 58b, through pyuff.

Every dataset 58 in the file that is a time history (function type 1, or an abscissa of type
17 = time) becomes one response channel of a single record; all must share length and sample
rate. Other datasets (geometry 15/82, units 164 ...) are skipped and listed in the metadata.
The file has no notion of "drive": use ``TimeData.with_drive_channel`` (or ``drive_channel`` of
:func:`labstand.signals.reprocess.reprocess_time_data`) to take a force channel as the drive.

Before trusting pyuff, the binary (58b) blocks are checked against their own headers: each block
must hold exactly the number of bytes the header declares, followed by the ``    -1`` end tag.
Some acquisition systems write a line break between the binary data and the end tag (the
"malformed header" files of pyuff issue 61); that is repaired - the break is ignored and noted in
``metadata['repairs']``. Anything else after the declared bytes is rejected with a
:class:`DataFormatError` naming the file and the dataset.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any

import numpy as np
import pyuff

from labstand.errors import DataFormatError
from labstand.io.sources import PathLike
from labstand.io.timedata import TimeData, sample_rate_from_time

logger = logging.getLogger(__name__)

_HEADER_58B = re.compile(rb"(?m)^ {4}-1\r?\n {0,4}58b([^\r\n]*)\r?\n")
_BYTES_PER_VALUE = {2: 4, 4: 8, 5: 8, 6: 16}  # ordinate data type -> bytes per sample (real/complex)
_END_TAG = b"    -1"


def check_58b_blocks(path: Path, raw: bytes) -> list[str]:
    """Check every binary 58b block of ``raw`` against its header; return repairs made.

    Raises
    ------
    DataFormatError
        If a block is truncated or followed by anything but an optional line break and the end tag.
    """
    repairs: list[str] = []
    for k, match in enumerate(_HEADER_58B.finditer(raw)):
        fields = match.group(1).split()
        try:
            n_ascii = int(fields[2])
            n_bytes = int(fields[3])
        except (IndexError, ValueError):
            raise DataFormatError(f"{path}: 58b dataset #{k + 1} at byte {match.start()}: expected the "
                                  "binary header fields (byte order, format, ascii lines, bytes), found "
                                  f"{match.group(1)!r}") from None
        pos = match.end()
        lines: list[bytes] = []
        for _ in range(n_ascii):
            nl = raw.find(b"\n", pos)
            if nl < 0:
                raise DataFormatError(f"{path}: 58b dataset #{k + 1}: expected {n_ascii} header lines, "
                                      "found the end of the file")
            lines.append(raw[pos:nl])
            pos = nl + 1
        expected = _declared_data_bytes(lines)
        if expected is not None and n_bytes * 2 == expected and raw[pos + expected:pos + expected + 16].lstrip(
                b"\r\n").startswith(_END_TAG):
            # pyuff (up to 2.5 at least) writes complex 58b blocks with half their byte count
            repairs.append(f"58b dataset #{k + 1}: header declares {n_bytes} bytes for {expected} bytes of complex "
                           "data (as pyuff writes them); read the full block")
            n_bytes = expected
        end = pos + n_bytes
        if end > len(raw):
            raise DataFormatError(f"{path}: 58b dataset #{k + 1}: header declares {n_bytes} data bytes, "
                                  f"found only {len(raw) - pos} before the end of the file")
        tail = raw[end:end + 16]
        gap = len(tail) - len(tail.lstrip(b"\r\n"))
        if not tail[gap:].startswith(_END_TAG):
            raise DataFormatError(f"{path}: 58b dataset #{k + 1}: expected the end tag '    -1' right after "
                                  f"the {n_bytes} data bytes the header declares, found {tail!r}")
        if gap:
            repairs.append(f"58b dataset #{k + 1}: ignored {tail[:gap]!r} between the binary data and "
                           "the end tag")
    return repairs


def read_uff_datasets(path: Path, *, expected: str, only_types: tuple[int, ...] | None = None
                      ) -> tuple[list[int], list[dict[str, Any]], list[str]]:
    """Every dataset type of a Universal File, its datasets (of ``only_types``, or all) and the 58b repairs
    made: the one place a UFF is opened, its binary blocks checked and pyuff's errors typed.

    Raises
    ------
    DataFormatError
        Naming the file: missing, unreadable, a 58b block that does not match its header, or content pyuff
        cannot read (the message says the file was ``expected`` to be).
    """
    if not path.is_file():
        raise DataFormatError(f"{path}: no such file")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataFormatError(f"{path}: cannot read: {exc}") from exc
    repairs = check_58b_blocks(path, raw)
    try:
        uff = pyuff.UFF(str(path))
        types = [int(t) for t in uff.get_set_types()]
        if only_types is None:
            dsets = uff.read_sets() if types else []
        else:
            wanted = [i for i, t in enumerate(types) if t in only_types]
            dsets = uff.read_sets(wanted) if wanted else []
    # pyuff raises bare Exception (and IndexError, ValueError ...) for every kind of malformed content
    except Exception as exc:  # noqa: BLE001
        raise DataFormatError(f"{path}: expected {expected}, pyuff could not read it: {exc}") from exc
    return types, [dsets] if isinstance(dsets, dict) else list(dsets), repairs


def _declared_data_bytes(lines: list[bytes]) -> int | None:
    """Bytes of data that record 7 (ordinate data type, number of values) implies, if it can be read."""
    try:
        fields = lines[6].split()
        return int(fields[1]) * _BYTES_PER_VALUE[int(fields[0])]
    except (IndexError, ValueError, KeyError):
        return None


def _is_time_history(dset: dict[str, Any]) -> bool:
    return dset.get("func_type") == 1 or dset.get("abscissa_spec_data_type") == 17


def _label(value: object) -> str:
    text = str(value).strip() if value is not None else ""
    return "" if text.upper() == "NONE" else text


def read_uff_time(source: PathLike) -> TimeData:
    """Read all dataset-58 time histories of one UFF file as channels of one record.

    Parameters
    ----------
    source
        Path of a ``.uff`` / ``.unv`` file.

    Returns
    -------
    TimeData
        ``drive`` is None; ``responses`` has shape (1, n_channels, n_samples); channel names are
        the response entity names (e.g. ``'1+Z'``) or the first ID line; units from the ordinate
        unit label.

    Raises
    ------
    DataFormatError
        Naming the file: unreadable, no time history, complex or non-uniform data, channels that
        disagree on length or sample rate, or binary blocks that do not match their headers.
    """
    path = Path(source)
    types, dsets, repairs = read_uff_datasets(path, expected="a Universal File with dataset 58 time histories",
                                              only_types=(58,))
    series = [d for d in dsets if _is_time_history(d)]
    if not series:
        raise DataFormatError(f"{path}: expected at least one dataset 58 time history (function type 1), "
                              f"found dataset types {types}")
    channels: list[np.ndarray] = []
    names: list[str] = []
    units: list[str] = []
    info: list[dict[str, Any]] = []
    rate = None
    for k, d in enumerate(series):
        where = f"{path}: time history #{k + 1} ('{_label(d.get('id1'))}')"
        data = np.asarray(d["data"])
        if np.iscomplexobj(data) or d.get("ord_data_type") in (5, 6):
            raise DataFormatError(f"{where}: expected real samples, found complex ordinate data")
        if data.size != int(d["num_pts"]):
            raise DataFormatError(f"{where}: header declares {d['num_pts']} samples, found {data.size}")
        if d.get("binary") and "n_bytes" in d:
            expected = int(d["num_pts"]) * _BYTES_PER_VALUE.get(int(d["ord_data_type"]), 0)
            if expected != int(d["n_bytes"]):
                raise DataFormatError(f"{where}: header declares {d['n_bytes']} bytes, expected "
                                      f"{expected} for {d['num_pts']} samples of data type {d['ord_data_type']}")
        if not np.all(np.isfinite(data)):
            raise DataFormatError(f"{where}: expected finite samples, found NaN or inf")
        if int(d.get("abscissa_spacing", 1)) == 1:
            inc = float(d["abscissa_inc"])
            if not inc > 0:
                raise DataFormatError(f"{where}: expected a positive abscissa increment, found {inc!r}")
            fs = float(f"{1.0 / inc:.10g}")
        else:
            fs = sample_rate_from_time(np.asarray(d["x"]), f"{where} (uneven abscissa)")
        if rate is None:
            rate, n_samples = fs, data.size
        elif abs(fs - rate) > 1e-9 * rate or data.size != n_samples:
            raise DataFormatError(f"{where}: expected {n_samples} samples at {rate:g} Hz like the first "
                                  f"channel, found {data.size} samples at {fs:g} Hz")
        channels.append(data.astype(float))
        names.append(_label(d.get("rsp_ent_name")) or _label(d.get("id1")) or f"channel{k + 1}")
        units.append(_label(d.get("ordinate_axis_units_lab")))
        info.append({key: d.get(key) for key in ("id1", "id2", "id3", "rsp_node", "rsp_dir",
                                                 "ordinate_spec_data_type", "ordinate_axis_lab",
                                                 "binary")})
    for r in repairs:
        logger.warning("%s: %s", path, r)
    assert rate is not None
    return TimeData(fs_Hz=rate, drive=None, responses=np.stack(channels)[np.newaxis],
                    response_units=tuple(units), channel_names=tuple(names), source=(path,),
                    metadata={"format": "uff58", "dataset_types": tuple(types), "channels": tuple(info),
                              "repairs": tuple(repairs)})
