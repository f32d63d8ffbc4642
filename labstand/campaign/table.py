"""The campaign's product: one table, one row per source x block, kept crash-safe while the campaign runs.

On disk, beside the table ``TABLE`` (``.parquet`` when pyarrow is installed, or ``.csv``):

- ``TABLE.journal.jsonl``: one fsynced JSON line per finished source (its rows), appended as results
  arrive, so a kill loses at most the sources in flight;
- ``TABLE`` itself, rewritten atomically (temporary file, fsync, rename) every :data:`CHECKPOINT_S`
  seconds and at the end, after which the journal is emptied (a kill between the two leaves a row in both,
  and the journal's copy wins: it is the same row);
- ``.TABLE.lock``, held while a campaign writes the table, so two campaigns cannot interleave.

Reopening the same ``TABLE`` reads both, and the sources found there are finished: a re-run computes only
the rest. Every row records its task and options (JSON), and a table is only ever continued with the same
ones. CSV floats are written with 17 significant digits and read back with ``float_precision='round_trip'``,
so a CSV table holds the same numbers as a Parquet one.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from labstand.errors import ConfigError, DataFormatError

log = logging.getLogger(__name__)

#: What a row is about, first in every table.
KEY_COLUMNS: tuple[str, ...] = ("source", "block", "task", "status", "error", "error_type", "tension_nominal_N")
#: How a row was computed rather than what it says: they differ between two runs of the same analysis.
RUN_COLUMNS: tuple[str, ...] = ("elapsed_s", "fit_elapsed_s", "worker", "finished_utc", "labstand_version",
                                "task_options")
TEXT_COLUMNS: tuple[str, ...] = ("source", "block", "task", "status", "error", "error_type", "worker",
                                 "finished_utc", "labstand_version", "task_options")
TABLE_SUFFIXES: dict[str, str] = {".parquet": "parquet", ".pq": "parquet", ".csv": "csv"}
CHECKPOINT_S = 10.0
JOURNAL_KIND = "source_done"


def have_pyarrow() -> bool:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def table_format(path: Path) -> str:
    """``'parquet'`` or ``'csv'`` from the table's suffix; ConfigError for another one or missing pyarrow."""
    kind = TABLE_SUFFIXES.get(Path(path).suffix.lower())
    if kind is None:
        raise ConfigError("unknown table format", key="--out", value=str(path),
                          allowed="a .parquet (needs pyarrow) or .csv file name")
    if kind == "parquet" and not have_pyarrow():
        raise ConfigError("writing Parquet needs pyarrow (pip install pyarrow)", key="--out", value=str(path),
                          allowed="a .csv file name, or install pyarrow")
    return kind


def default_table(task: str, directory: Path | None = None, *, prefix: str = "campaign") -> Path:
    """``<prefix>_<task>.parquet`` (``.csv`` without pyarrow) in ``directory`` (default: the current one)."""
    return (directory or Path.cwd()) / f"{prefix}_{task}.{'parquet' if have_pyarrow() else 'csv'}"


def frame(rows: Iterable[Mapping[str, Any]]):
    """Rows as a pandas DataFrame: key columns first, run columns last, sorted by source and block."""
    import pandas as pd

    records = [dict(r) for r in rows]
    seen: dict[str, None] = {}
    for record in records:
        seen.update(dict.fromkeys(record))
    middle = [c for c in seen if c not in KEY_COLUMNS and c not in RUN_COLUMNS]
    columns = [c for c in KEY_COLUMNS if c in seen] + middle + [c for c in RUN_COLUMNS if c in seen]
    df = pd.DataFrame.from_records(records, columns=columns)
    for column in df.columns:
        if column in TEXT_COLUMNS:
            df[column] = df[column].map(lambda v: "" if _missing(v) else str(v)).astype(object)
        elif df[column].dtype == object and all(_missing(v) or (isinstance(v, (int, float)) and not isinstance(v, bool))
                                                for v in df[column]):
            # numbers with gaps, or nothing at all (a column only failed rows have): one float dtype, so a
            # table read back from Parquet or CSV is the table that was written
            df[column] = df[column].map(lambda v: math.nan if _missing(v) else float(v)).astype(float)
    if len(df) and "source" in df:
        df = df.sort_values(["source", "block"] if "block" in df else ["source"], kind="stable",
                            ignore_index=True)
    return df


def _missing(value: Any) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def write_table(path: Path, df) -> None:
    """Write ``df`` to ``path`` atomically (Parquet or CSV by the suffix)."""
    from labstand.archive.atomic import write_atomic

    kind = table_format(path)

    def writer(tmp: Path) -> None:
        if kind == "parquet":
            df.to_parquet(tmp, index=False)
        else:
            df.to_csv(tmp, index=False, float_format="%.17g")

    write_atomic(Path(path), writer)


def read_table(path: str | Path):
    """A campaign table (Parquet or CSV) as a DataFrame, with the text columns as strings."""
    import pandas as pd

    path = Path(path)
    kind = table_format(path)
    try:
        if kind == "parquet":
            df = pd.read_parquet(path)
        else:
            # pandas < 3 parses floats fast but not always exactly unless asked (3.0 is exact and deprecates it)
            exact = {"float_precision": "round_trip"} if int(pd.__version__.split(".")[0]) < 3 else {}
            df = pd.read_csv(path, keep_default_na=False, na_values=[""], low_memory=False, **exact)
    except (OSError, ValueError) as exc:
        raise DataFormatError(f"{path}: not a readable {kind} table ({exc})") from exc
    if "source" not in df:
        raise DataFormatError(f"{path}: not a campaign table (no 'source' column)")
    return frame(df.to_dict("records"))


def _clean(value: Any) -> Any:
    """A table cell as a plain Python value (NaN -> None), for the journal and JSON."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def clean_records(df) -> list[dict[str, Any]]:
    """The table's rows as JSON-ready dicts (NaN -> None)."""
    return [{k: _clean(v) for k, v in record.items()} for record in df.to_dict("records")]


class ResultStore:
    """The table of one campaign while it runs (see the module docstring).

    Parameters
    ----------
    path : the table
    task, options : the task's name and options (JSON text); rows of another task or options refuse
    checkpoint_s : rewrite the table at most this often [s] while results arrive

    Raises
    ------
    ConfigError
        The table is being written by another campaign, or holds another task's results.
    """

    def __init__(self, path: str | Path, *, task: str, options: str, checkpoint_s: float = CHECKPOINT_S) -> None:
        from labstand.archive.atomic import ExclusiveLock, LockHeldError
        from labstand.archive.journal import Journal

        self.path = Path(path)
        table_format(self.path)
        self.task, self.options = task, options
        self.checkpoint_s = float(checkpoint_s)
        self.journal_path = self.path.with_name(self.path.name + ".journal.jsonl")
        try:
            self._lock = ExclusiveLock(self.path.with_name(f".{self.path.name}.lock"))
        except LockHeldError:
            raise ConfigError("another campaign is writing this table; wait for it or choose another --out",
                              key="--out", value=str(self.path)) from None
        try:
            self._rows: dict[str, list[dict[str, Any]]] = {}
            if self.path.exists():
                for record in clean_records(read_table(self.path)):
                    self._rows.setdefault(record["source"], []).append(record)
            self._dirty = self._read_journal()
            self._check_task()
            self._journal = Journal(self.journal_path)
        except BaseException:
            self._lock.release()
            raise
        self._last_write = time.monotonic()

    def _read_journal(self) -> bool:
        from labstand.archive.journal import read_events

        if not self.journal_path.exists():
            return False
        found = False
        for event in read_events(self.journal_path):
            if event.get("kind") == JOURNAL_KIND and isinstance(event.get("rows"), list):
                self._rows[str(event["source"])] = [dict(r) for r in event["rows"]]
                found = True
        return found

    def _check_task(self) -> None:
        for rows in self._rows.values():
            for row in rows:
                task, options = row.get("task"), row.get("task_options")
                if task != self.task or options != self.options:
                    raise ConfigError(f"the table holds results of another analysis ({task} with {options}); "
                                      f"this campaign is {self.task} with {self.options}: choose another --out, "
                                      "or the same options to continue it", key="--out", value=str(self.path))

    def finished(self, *, retry_failed: bool = False) -> set[str]:
        """Sources with rows already (with ``retry_failed``: only those whose every row is ok)."""
        if not retry_failed:
            return set(self._rows)
        return {s for s, rows in self._rows.items() if all(r.get("status") == "ok" for r in rows)}

    def add(self, source: str, rows: Sequence[Mapping[str, Any]]) -> None:
        """Record a finished source: durable in the journal when this returns."""
        from labstand.archive.provenance import to_jsonable

        clean = [{k: _clean(v) for k, v in row.items()} for row in rows]
        self._journal.append({"kind": JOURNAL_KIND, "source": source,
                              "rows": to_jsonable(clean, nonfinite_as_null=True)})
        self._rows[source] = clean
        self._dirty = True
        if time.monotonic() - self._last_write >= self.checkpoint_s:
            self.write()

    def frame(self):
        return frame(row for rows in self._rows.values() for row in rows)

    def write(self) -> None:
        """Rewrite the table with every row so far, then empty the journal."""
        if self._dirty or not self.path.exists():
            write_table(self.path, self.frame())
            self._journal.truncate()
            self._dirty = False
        self._last_write = time.monotonic()

    def close(self) -> None:
        """Write the table, remove the (empty) journal, release the lock."""
        try:
            self.write()
            self._journal.close()
            self.journal_path.unlink(missing_ok=True)
        finally:
            self._journal.close()
            self._lock.release()

    def __enter__(self) -> "ResultStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def options_text(options: Mapping[str, Any]) -> str:
    """A task's options as canonical JSON text (sorted keys), as stored in the ``task_options`` column."""
    return json.dumps(options, sort_keys=True, separators=(",", ":"))
