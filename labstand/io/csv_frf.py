"""FRFs in CSV files: one frequency column, then each response as real/imaginary or magnitude/phase.

Layout (one header line; lines starting with ``#`` before it are comments)::

    # quantity: accelerance            <- optional "# key: value" lines (see below)
    # response_unit: m/s^2
    # reference_unit: N
    # x_mm: 10.4, 20.8, 31.1
    f_Hz,p1_re,p1_im,p1_coherence,p2_mag,p2_phase_deg,p3
    1.0,0.12,-0.03,0.998,0.2,-45.0,(0.1-0.2j)
    ...

Columns
-------
- **frequency**: the column named ``f_Hz``, ``f``, ``freq``, ``frequency`` or ``frequency_Hz``
  (any case, an optional ``[Hz]`` suffix), else the first column; in Hz.
- **a response** ``NAME`` is either a pair ``NAME_re`` + ``NAME_im`` (also ``_real``/``_imag``, or
  ``Re(NAME)``/``Im(NAME)``), or a pair ``NAME_mag`` + ``NAME_phase_deg`` / ``NAME_phase_rad``
  (also ``_abs``/``_amplitude``; a phase without unit is taken as degrees if any value exceeds pi,
  else radians, and a warning says so), or one column ``NAME`` of complex numbers written as text
  (``(1+2j)``, ``1+2j``: what pandas and numpy write);
- **its coherence** ``NAME_coherence`` (or ``NAME_coh``), optional; all responses or none;
- the separator before the part may be ``_``, ``.``, ``-`` or a space; text after the part is a unit:
  ``[unit]`` at the end of the header, or labstand's ``_m_per_s_per_V`` (``m/s`` per ``V``);
- an estimator token ending ``NAME`` (``point_8_H1_re``) is kept as the estimator and dropped from the name,
  so ``point_8_coherence`` belongs to it; pandas' unnamed index column is ignored.

The ``# key: value`` lines may give ``quantity`` (receptance, mobility, accelerance),
``response_unit``, ``reference_unit``, ``estimator`` and the response positions ``x_mm`` or ``x_m``
(comma-separated, one per response in column order). Without them the units come from the column
names; the quantity from the response unit. A file named ``frf_<block>.csv`` next to the
``points.csv`` that ``labstand export --csv`` writes takes the positions from it.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from labstand.errors import DataFormatError
from labstand.io.frfset import QUANTITIES, UNKNOWN_QUANTITY, FrfDof, FrfSet, quantity_from_unit
from labstand.io.sources import PathLike

logger = logging.getLogger(__name__)

FREQUENCY_NAMES = ("f_hz", "f", "freq", "frequency", "frequency_hz")
_PARTS = {"re": "re", "real": "re", "im": "im", "imag": "im", "mag": "mag", "abs": "mag", "amplitude": "mag",
          "phase": "phase", "phase_deg": "phase_deg", "phase_rad": "phase_rad", "coh": "coh", "coherence": "coh"}
_PART_RE = re.compile(r"^(?P<name>.+?)[_. \-](?P<part>real|re|imag|im|mag|abs|amplitude|phase_deg|phase_rad|phase|"
                      r"coherence|coh)(?:[_ ](?P<tail>[A-Za-z0-9_^]+))?$", re.IGNORECASE)
_FUNC_RE = re.compile(r"^(?P<part>re|im|real|imag)\((?P<name>.+)\)$", re.IGNORECASE)
_UNIT_RE = re.compile(r"^\s*(?P<name>.*?)\s*\[(?P<unit>[^\]]*)\]\s*$")
_ESTIMATORS = ("H1", "H2", "Hv", "H")
_META_KEYS = ("quantity", "response_unit", "reference_unit", "estimator", "x_mm", "x_m")


def _split_unit(header: str) -> tuple[str, str]:
    m = _UNIT_RE.match(header)
    return (m.group("name"), m.group("unit").strip()) if m else (header.strip(), "")


def _tail_unit(tail: str | None) -> str:
    """labstand's ``m_per_s_per_V`` -> ``(m/s)/V``; ``deg``/``rad`` pass through."""
    if not tail:
        return ""
    parts = tail.split("_per_")
    if len(parts) >= 2:
        resp = "/".join(parts[:-1])
        return f"({resp})/{parts[-1]}" if "/" in resp else f"{resp}/{parts[-1]}"
    return tail


def _split_frf_unit(unit: str) -> tuple[str, str]:
    """``'(m/s)/V'`` -> ``('m/s', 'V')``; ``'m/s/N'`` -> ``('m/s', 'N')``; a unit without '/' -> (unit, '')."""
    unit = unit.strip()
    if "/" not in unit:
        return unit, ""
    resp, ref = unit.rsplit("/", 1)
    return resp.strip().strip("()").strip(), ref.strip()


def _header_and_meta(path: Path) -> tuple[dict[str, str], int]:
    meta: dict[str, str] = {}
    skip = 0
    try:
        with open(path, encoding="utf-8-sig") as fh:
            for line in fh:
                if not line.startswith("#"):
                    break
                skip += 1
                key, sep, value = line[1:].partition(":")
                if sep and key.strip().lower() in _META_KEYS:
                    meta[key.strip().lower()] = value.strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFormatError(f"{path}: cannot read as a text CSV file: {exc}") from exc
    return meta, skip


def _numbers(path: Path, frame: pd.DataFrame, column: str) -> np.ndarray:
    values = pd.to_numeric(frame[column], errors="coerce").to_numpy(dtype=float)
    # 'nan' written on purpose (a line without a value, as labstand writes the 0 Hz line) stays NaN
    written_nan = frame[column].astype(str).str.strip().str.lower().isin(("nan", "-nan")).to_numpy()
    bad = np.flatnonzero(np.isnan(values) & frame[column].notna().to_numpy() & ~written_nan)
    if bad.size:
        raise DataFormatError(f"{path}: expected a number in column '{column}' at data row {bad[0] + 1}, found "
                              f"{frame[column].iloc[bad[0]]!r}")
    empty = np.flatnonzero(np.isnan(values) & ~written_nan)
    if empty.size:
        raise DataFormatError(f"{path}: column '{column}' has an empty cell at data row {empty[0] + 1}")
    return values


def _complex_column(path: Path, frame: pd.DataFrame, column: str) -> np.ndarray | None:
    texts = frame[column].astype(str).str.strip().str.replace(" ", "", regex=False)
    if not texts.str.contains("j", regex=False).any():
        return None
    out = np.empty(len(texts), complex)
    for k, text in enumerate(texts):
        try:
            out[k] = complex(text.replace("i", "j") if "j" not in text else text)
        except ValueError:
            raise DataFormatError(f"{path}: expected a complex number in column '{column}' at data row {k + 1}, "
                                  f"found {text!r}") from None
    return out


def read_csv_frfs(source: PathLike) -> FrfSet:
    """Read FRFs from a CSV file in the layout of the module docstring.

    Raises
    ------
    DataFormatError
        Naming the file and the column: no frequency column, a response with half of its pair, a value
        that is not a number, an axis that does not increase, coherence outside 0..1.
    """
    path = Path(source)
    if not path.is_file():
        raise DataFormatError(f"{path}: no such file")
    meta, skip = _header_and_meta(path)
    try:
        frame = pd.read_csv(path, skiprows=skip, skipinitialspace=True, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as exc:
        raise DataFormatError(f"{path}: expected a CSV table with one header line, could not parse it: {exc}") from exc
    columns = [str(c).strip() for c in frame.columns]
    frame.columns = columns
    columns = [c for c in columns if not c.startswith("Unnamed")]
    if len(columns) < 2 or frame.shape[0] < 2:
        raise DataFormatError(f"{path}: expected a frequency column and FRF columns with at least 2 rows, found "
                              f"columns {columns} and {frame.shape[0]} rows")
    f_col = next((c for c in columns if _split_unit(c)[0].lower() in FREQUENCY_NAMES), columns[0])
    f_Hz = _numbers(path, frame, f_col)
    if np.any(np.diff(f_Hz) <= 0) or not np.all(np.isfinite(f_Hz)):
        raise DataFormatError(f"{path}: frequency column '{f_col}' must increase strictly (finite values, Hz)")

    channels: dict[str, dict[str, tuple[str, str]]] = {}  # name -> part -> (column, unit)
    estimators: set[str] = set()
    for col in columns:
        if col == f_col:
            continue
        head, bracket_unit = _split_unit(col)
        m = _FUNC_RE.match(head)
        if m:
            name, part, unit = m.group("name"), _PARTS[m.group("part").lower()], bracket_unit
        else:
            m = _PART_RE.match(head)
            if m:
                name, part = m.group("name"), _PARTS[m.group("part").lower()]
                unit = bracket_unit or _tail_unit(m.group("tail"))
            else:
                name, part, unit = head, "complex", bracket_unit
        tokens = re.split(r"[_. \-]", name)
        if len(tokens) > 1 and tokens[-1] in _ESTIMATORS:
            estimators.add(tokens[-1])
            name = name[:-len(tokens[-1]) - 1]
        if part in channels.setdefault(name, {}):
            raise DataFormatError(f"{path}: columns '{channels[name][part][0]}' and '{col}' are both the {part} of "
                                  f"response '{name}'")
        channels[name][part] = (col, unit)

    names, H_rows, coh_rows, units = [], [], [], set()
    for name, parts in channels.items():
        keys = set(parts) - {"coh"}
        if keys == {"re", "im"}:
            H = _numbers(path, frame, parts["re"][0]) + 1j * _numbers(path, frame, parts["im"][0])
            unit = parts["re"][1] or parts["im"][1]
        elif keys in ({"mag", "phase"}, {"mag", "phase_deg"}, {"mag", "phase_rad"}):
            phase_key = next(k for k in keys if k.startswith("phase"))
            phase = _numbers(path, frame, parts[phase_key][0])
            pu = parts[phase_key][1].lower()
            degrees = phase_key == "phase_deg" or pu in ("deg", "degree", "degrees", "°")
            if phase_key == "phase" and pu not in ("deg", "degree", "degrees", "°", "rad"):
                degrees = bool(np.max(np.abs(phase)) > math.pi + 1e-9)
                logger.warning("%s: phase column '%s' has no unit; taken as %s", path, parts[phase_key][0],
                               "degrees (values beyond pi)" if degrees else "radians (all values within pi)")
            H = _numbers(path, frame, parts["mag"][0]) * np.exp(1j * (np.radians(phase) if degrees else phase))
            unit = parts["mag"][1]
        elif keys == {"complex"}:
            H = _complex_column(path, frame, parts["complex"][0])
            if H is None:
                raise DataFormatError(f"{path}: column '{parts['complex'][0]}' is neither a complex number column "
                                      "nor part of a re/im or mag/phase pair (see labstand.io.csv_frf for the naming)")
            unit = parts["complex"][1]
        elif keys:
            raise DataFormatError(f"{path}: response '{name}' has columns {sorted(c for c, _ in parts.values())}: "
                                  "expected a re/im pair, a mag/phase pair, or one complex column")
        else:
            raise DataFormatError(f"{path}: coherence column '{parts['coh'][0]}' has no FRF columns named "
                                  f"'{name}_re'/'{name}_im' (or mag/phase) beside it")
        names.append(name)
        H_rows.append(H)
        coh_rows.append(_numbers(path, frame, parts["coh"][0]) if "coh" in parts else None)
        if unit:
            units.add(unit)
    if len(units) > 1:
        raise DataFormatError(f"{path}: responses in different units {sorted(units)}; one file holds one kind of FRF")
    coherence = None
    if any(c is not None for c in coh_rows):
        if all(c is not None for c in coh_rows):
            coherence = np.vstack(coh_rows)
            if np.any((coherence < -1e-9) | (coherence > 1 + 1e-9)):
                raise DataFormatError(f"{path}: coherence values outside 0..1")
        else:
            logger.warning("%s: coherence given for some responses only; left out", path)
    resp_unit, ref_unit = _split_frf_unit(units.pop()) if units else ("", "")
    resp_unit = meta.get("response_unit", resp_unit)
    ref_unit = meta.get("reference_unit", ref_unit)
    quantity = meta.get("quantity", "").lower() or quantity_from_unit(resp_unit)
    if quantity not in QUANTITIES and quantity != UNKNOWN_QUANTITY:
        raise DataFormatError(f"{path}: '# quantity: {quantity}' is not one of {', '.join(QUANTITIES)}")
    x_m = _positions(path, meta, names)
    estimator = meta.get("estimator", estimators.pop() if len(estimators) == 1 else "")
    logger.info("read %s: %d FRFs, %d lines", path, len(names), f_Hz.size)
    return FrfSet(f_Hz=f_Hz, H=np.vstack(H_rows), coherence=coherence, quantity=quantity, response_unit=resp_unit,
                  reference_unit=ref_unit, responses=tuple(FrfDof(n) for n in names), references=(FrfDof("reference"),),
                  x_m=x_m, name=_block_of(path) or path.stem, estimator=estimator if estimator in ("H1", "H2") else "",
                  source=(path,), metadata={"format": "csv", "frequency_column": f_col, **meta})


def _block_of(path: Path) -> str | None:
    return path.stem[4:] if path.stem.startswith("frf_") else None


def _positions(path: Path, meta: dict[str, str], names: Sequence[str]) -> np.ndarray | None:
    for key, scale in (("x_mm", 1e-3), ("x_m", 1.0)):
        if key in meta:
            try:
                values = [float(v) * scale for v in meta[key].replace(";", ",").split(",") if v.strip()]
            except ValueError:
                raise DataFormatError(f"{path}: '# {key}:' must be comma-separated numbers, found "
                                      f"{meta[key]!r}") from None
            if len(values) != len(names):
                raise DataFormatError(f"{path}: '# {key}:' gives {len(values)} positions for {len(names)} responses")
            return np.array(values)
    points = path.with_name("points.csv")
    block = _block_of(path)
    if block is None or not points.is_file():
        return None
    try:
        table = pd.read_csv(points)
        rows = table[table["block"] == block]
        by_index = {}
        for i, x in zip(rows["point_index"], rows["x_m"]):
            # point_8: the 1-based column names; p007: the 0-based ones of exports before them
            by_index[f"point_{int(i) + 1}"] = by_index[f"p{int(i):03d}"] = float(x)
    except (KeyError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        logger.warning("%s: positions not taken from %s: %s", path, points, exc)
        return None
    if not all(n in by_index for n in names):
        return None
    logger.info("%s: positions from %s", path, points)
    return np.array([by_index[n] for n in names])


def write_csv_frfs(path: PathLike, frf_set: FrfSet, *, reference: int = 0) -> Path:
    """Write one reference of an FRF set in the layout above (re/im, coherence, ``# key: value`` metadata)."""
    from labstand.archive.atomic import write_bytes_atomic

    H, coh = frf_set.matrix(reference)
    buffer = io.StringIO()
    buffer.write(f"# quantity: {frf_set.quantity}\n# response_unit: {frf_set.response_unit}\n"
                 f"# reference_unit: {frf_set.reference_unit}\n")
    if frf_set.estimator:
        buffer.write(f"# estimator: {frf_set.estimator}\n")
    if frf_set.x_m is not None:
        buffer.write("# x_m: " + ", ".join(repr(float(x)) for x in frf_set.x_m) + "\n")
    writer = csv.writer(buffer, lineterminator="\n")
    header = ["f_Hz"]
    labels = [re.sub(r"[^A-Za-z0-9]+", "_", r.label).strip("_") or f"r{i + 1}" for i, r in enumerate(frf_set.responses)]
    for label in labels:
        header += [f"{label}_re", f"{label}_im"] + ([f"{label}_coherence"] if coh is not None else [])
    writer.writerow(header)
    for k in range(frf_set.n_f):
        row: list[Any] = [repr(float(frf_set.f_Hz[k]))]
        for i in range(frf_set.n_responses):
            row += [repr(float(H[i, k].real)), repr(float(H[i, k].imag))]
            if coh is not None:
                row.append(repr(float(coh[i, k])))
        writer.writerow(row)
    path = Path(path)
    write_bytes_atomic(path, buffer.getvalue().encode("utf-8"))
    return path
