"""The session archive: one directory per session, crash-safe, readable by anyone with h5py and json.

Layout (``labstand-archive/1``, documented in docs/ARCHIVE.md)::

    <session dir>/
        session.json            written once at creation: configs, versions, seed, identities, plan
        events.jsonl            append-only journal (session_start, point_done, interruption, resume, session_end …)
        blocks/<block>/point_<iii>.h5   one HDF5 file per point and tension block (see pointfile.py)
        .lock                   held (flock) by the one process writing the archive

Truth about which points are finished is the set of point files: each is written atomically, so a
kill -9 at any instant loses at most the point in progress. The journal tells the story around them.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, NamedTuple, Sequence

import numpy as np

from labstand import __version__
from labstand.archive import atomic
from labstand.archive.atomic import ExclusiveLock, LockHeldError
from labstand.archive.errors import ArchiveError, ArchiveLockedError
from labstand.archive.journal import EVENT_KINDS, Journal, read_events
from labstand.archive.pointfile import point_filename, read_point_file, read_point_frf, read_point_summary, \
    write_point_file
from labstand.archive.provenance import host_info, software_versions, to_jsonable
from labstand.archive.records import ArchivePlan, FrfData, PointRecord, utc_now
from labstand.errors import DataFormatError

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd
    import xarray as xr

    from labstand.io.frfset import FrfSet

log = logging.getLogger(__name__)

ARCHIVE_FORMAT = "labstand-archive/1"
SESSION_FILE = "session.json"
EVENTS_FILE = "events.jsonl"
BLOCKS_DIR = "blocks"
LOCK_FILE = ".lock"

#: Statuses :meth:`SessionArchive.close` accepts. 'incomplete' = stopped cleanly with points left.
END_STATUSES: tuple[str, ...] = ("complete", "incomplete", "interrupted", "failed")


@dataclass(frozen=True)
class SessionMetadata:
    """What ``session.json`` holds, typed.

    Attributes
    ----------
    format : str
        ``'labstand-archive/1'``.
    created_utc : datetime
        Session start (timezone-aware UTC).
    labstand_version : str
    seed : int or None
        Seed of the session's one ``numpy.random.Generator`` (None when nothing random was drawn).
    simulated : bool
        True for the simulated rig.
    identities : dict of str to str
        Instrument identity per role (``*IDN?`` replies, serial numbers …).
    plan : ArchivePlan
    session_config, rig_config : dict
        The resolved configurations, whole.
    software : dict
        ``{'python', 'implementation', 'distributions': {name: version or None}, 'hdf5'}``.
    host : dict
        ``{'hostname', 'platform', 'machine', 'pid'}``.
    """

    format: str
    created_utc: _dt.datetime
    labstand_version: str
    seed: int | None
    simulated: bool
    identities: dict[str, str]
    plan: ArchivePlan
    session_config: dict[str, Any]
    rig_config: dict[str, Any]
    software: dict[str, Any]
    host: dict[str, Any]


class FrfMatrix(NamedTuple):
    """FRFs of one block stacked by point, sorted by point index.

    Attributes
    ----------
    f_Hz : ndarray, shape (n_f,)
    x_m : ndarray, shape (n_points,)
        Recorded laser-spot positions [m].
    H : ndarray of complex, shape (n_points, n_f)
        H1 or H2 [(m/s)/V].
    coherence : ndarray, shape (n_points, n_f)
    """

    f_Hz: np.ndarray
    x_m: np.ndarray
    H: np.ndarray
    coherence: np.ndarray


def stack_frfs(pairs: Sequence[tuple[Mapping[str, Any], FrfData]], *, estimator: str = "H1") -> FrfMatrix:
    """Stack (point attributes, FRF) pairs, as :meth:`SessionArchive.point_frfs` returns, into an FrfMatrix."""
    if estimator not in ("H1", "H2"):
        raise ArchiveError(f"estimator {estimator!r} not allowed; allowed: H1, H2")
    if not pairs:
        raise ArchiveError("no FRF to stack")
    f_Hz = pairs[0][1].f_Hz
    for attrs, frf in pairs[1:]:
        if frf.f_Hz.shape != f_Hz.shape or not np.allclose(frf.f_Hz, f_Hz, rtol=1e-12, atol=0.0):
            raise DataFormatError(f"{attrs.get('file', 'point ' + str(attrs.get('point_index')))}: frequency axis "
                                  f"differs from the block's other points ({frf.f_Hz.size} lines vs {f_Hz.size}); "
                                  f"reprocess them alike first")
    return FrfMatrix(f_Hz=f_Hz.copy(), x_m=np.asarray([float(a["x_m"]) for a, _ in pairs]),
                     H=np.vstack([getattr(frf, estimator) for _, frf in pairs]),
                     coherence=np.vstack([frf.coherence for _, frf in pairs]))


class _WriteLock(ExclusiveLock):
    """An exclusive advisory lock on ``<dir>/.lock``; the OS drops it when the process dies."""

    def __init__(self, directory: Path) -> None:
        try:
            super().__init__(directory / LOCK_FILE)
        except LockHeldError:
            raise ArchiveLockedError(f"{directory}: another process is writing this archive (lock "
                                     f"{directory / LOCK_FILE} is held); stop it first or open the archive "
                                     "read-only") from None


def _parse_time(text: str, where: str) -> _dt.datetime:
    try:
        return _dt.datetime.fromisoformat(text)
    except (TypeError, ValueError):
        raise DataFormatError(f"{where}: not an ISO 8601 time: {text!r}") from None


def _metadata_from_json(path: Path, data: Any) -> SessionMetadata:
    if not isinstance(data, dict):
        raise DataFormatError(f"{path}: expected a JSON object, found {type(data).__name__}")
    if data.get("format") != ARCHIVE_FORMAT:
        raise DataFormatError(f"{path}: key 'format' is {data.get('format')!r}, expected {ARCHIVE_FORMAT!r}")
    try:
        plan_data = data["plan"]
        plan = ArchivePlan(x_m=tuple(plan_data["x_m"]), tensions_N=tuple(plan_data["tensions_N"]),
                           details=plan_data.get("details", {}))
        return SessionMetadata(
            format=data["format"], created_utc=_parse_time(data["created_utc"], f"{path}: key 'created_utc'"),
            labstand_version=data["labstand_version"], seed=data["seed"], simulated=bool(data["simulated"]),
            identities=dict(data["identities"]), plan=plan, session_config=dict(data["session_config"]),
            rig_config=dict(data["rig_config"]), software=dict(data["software"]), host=dict(data["host"]))
    except KeyError as exc:
        raise DataFormatError(f"{path}: missing key {exc.args[0]!r}; expected a {ARCHIVE_FORMAT} session file") from None
    except (TypeError, ValueError) as exc:
        raise DataFormatError(f"{path}: malformed content: {exc}") from exc


def _block_dir_names(directory: Path) -> list[str]:
    blocks = directory / BLOCKS_DIR
    return sorted(p.name for p in blocks.iterdir() if p.is_dir()) if blocks.is_dir() else []


class SessionArchive:
    """A session archive directory, open for reading or (one process at a time) for writing.

    Make one with :meth:`create`, continue one with :meth:`resume`, read one with :meth:`open`.
    Use as a context manager to be sure the lock and journal are released; leaving the ``with``
    block through an exception records an ``interruption`` and closes with status ``'interrupted'``.
    """

    def __init__(self, directory: Path, metadata: SessionMetadata, *, writable: bool) -> None:
        """Internal: use :meth:`create`, :meth:`open` or :meth:`resume`."""
        self.directory = Path(directory)
        self._metadata = metadata
        self._writable = writable
        self._journal: Journal | None = None
        self._lock: _WriteLock | None = None
        self._closed = False
        self._summaries: dict[Path, tuple[tuple[int, int], dict[str, Any]]] = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, directory: str | os.PathLike[str], *, session_config: Mapping[str, Any],
               rig_config: Mapping[str, Any], seed: int | None, simulated: bool,
               identities: Mapping[str, str], plan: ArchivePlan) -> "SessionArchive":
        """Create a new archive in ``directory`` (which must not exist or be empty) and open it for writing.

        Parameters
        ----------
        directory : path
            The session directory to create.
        session_config, rig_config : mapping
            The resolved configurations, whole (JSON-able: dicts, lists, numbers, strings, paths,
            dataclasses, numpy scalars/arrays). Non-finite numbers are refused with a ConfigError.
        seed : int or None
            Seed of the session's random generator.
        simulated : bool
            True when the instruments are the simulated rig.
        identities : mapping of str to str
            Identity string of each instrument role, as read during preflight.
        plan : ArchivePlan
            Scan point positions and tension blocks.

        Raises
        ------
        ArchiveError
            If ``directory`` already holds files (use :meth:`resume` to continue an archive).
        ConfigError
            If a configuration value cannot be stored faithfully (the key path is named).
        """
        directory = Path(directory)
        if not isinstance(plan, ArchivePlan):
            raise TypeError(f"plan must be an ArchivePlan, got {type(plan).__name__}")
        if directory.exists() and any(directory.iterdir()):
            raise ArchiveError(f"{directory} already exists and is not empty; choose a new --out directory, "
                               f"or continue that session with --resume")
        created = utc_now()
        document = {
            "format": ARCHIVE_FORMAT,
            "created_utc": created.isoformat(),
            "labstand_version": __version__,
            "seed": to_jsonable(seed, key="seed"),
            "simulated": bool(simulated),
            "identities": to_jsonable(dict(identities), key="identities"),
            "plan": {"x_m": list(plan.x_m), "tensions_N": list(plan.tensions_N),
                     "blocks": list(plan.block_names), "details": to_jsonable(plan.details, key="plan.details")},
            "session_config": to_jsonable(session_config, key="session_config"),
            "rig_config": to_jsonable(rig_config, key="rig_config"),
            "software": software_versions(),
            "host": host_info(),
        }
        payload = json.dumps(document, indent=2, allow_nan=False).encode("utf-8") + b"\n"
        directory.mkdir(parents=True, exist_ok=True)
        atomic.fsync_dir(directory.parent)
        archive = cls(directory, _metadata_from_json(directory / SESSION_FILE, document), writable=True)
        archive._lock = _WriteLock(directory)
        try:
            (directory / BLOCKS_DIR).mkdir()
            atomic.write_bytes_atomic(directory / SESSION_FILE, payload)
            archive._journal = Journal(directory / EVENTS_FILE)
            archive.record_event("session_start", simulated=bool(simulated), seed=seed,
                                 blocks=list(plan.block_names), n_points=len(plan.x_m))
        except BaseException:
            archive._release()
            raise
        log.info("created session archive %s (%d points x %d blocks)", directory, len(plan.x_m),
                 len(plan.tensions_N))
        return archive

    @classmethod
    def open(cls, directory: str | os.PathLike[str]) -> "SessionArchive":
        """Open an archive read-only (it may still be written by another process).

        Every point file is checked for readability; nothing is ever deleted or changed.

        Raises
        ------
        DataFormatError
            Naming the file that is missing or unreadable.
        """
        directory = Path(directory)
        path = directory / SESSION_FILE
        try:
            data = json.loads(path.read_bytes())
        except FileNotFoundError:
            raise DataFormatError(f"{path}: not found; {directory} is not a labstand session archive") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DataFormatError(f"{path}: not valid JSON ({exc})") from exc
        archive = cls(directory, _metadata_from_json(path, data), writable=False)
        archive._check_contents()
        return archive

    @classmethod
    def resume(cls, directory: str | os.PathLike[str], **fields: Any) -> "SessionArchive":
        """Reopen an archive for writing to continue it; records a ``resume`` event.

        Half-written temporary files left by a killed writer are deleted (they never held a finished
        point); a truncated last journal line is dropped. ``fields`` are added to the resume event.

        Raises
        ------
        ArchiveLockedError
            If another process is writing the archive.
        DataFormatError
            If a file is unreadable (nothing is deleted then).
        """
        archive = cls.open(directory)
        archive._lock = _WriteLock(archive.directory)
        try:
            previous = archive.status
            removed = atomic.remove_stale_tmp(archive.directory)
            archive._writable = True
            archive._journal = Journal(archive.directory / EVENTS_FILE)
            journaled = {(e.get("block"), e.get("point_index")) for e in archive.events()
                         if e.get("kind") == "point_done"}
            unjournaled = [f"{block}/{index}" for block in archive.blocks()
                           for index in sorted(archive.completed_points(block)) if (block, index) not in journaled]
            archive.record_event("resume", previous_status=previous,
                                 completed={b: len(archive.completed_points(b)) for b in archive.blocks()},
                                 removed_tmp_files=[str(p.relative_to(archive.directory)) for p in removed],
                                 points_without_journal_entry=unjournaled, **fields)
        except BaseException:
            archive._release()
            raise
        log.info("resuming session archive %s (previous status %s)", archive.directory, previous)
        return archive

    def _check_contents(self) -> None:
        plan_blocks = set(self.plan.block_names)
        for name in _block_dir_names(self.directory):
            if name not in plan_blocks:
                raise DataFormatError(f"{self.directory / BLOCKS_DIR / name}: block not in the plan "
                                      f"({', '.join(self.plan.block_names)})")
            for index, path in self._point_paths(name).items():
                summary = read_point_summary(path)
                if summary.get("block") != name or summary.get("point_index") != index:
                    raise DataFormatError(f"{path}: says block {summary.get('block')!r} point "
                                          f"{summary.get('point_index')!r}, but its name says {name!r} point {index}")
        read_events(self.directory / EVENTS_FILE)

    # ------------------------------------------------------------------ writing
    def _require_writable(self) -> None:
        if not self._writable:
            raise ArchiveError(f"{self.directory} is open read-only; use SessionArchive.resume() to write")
        if self._closed:
            raise ArchiveError(f"{self.directory}: the archive is closed")

    def write_point(self, record: PointRecord) -> Path:
        """Store one finished point atomically and journal it. Returns the point file's path.

        Raises
        ------
        ArchiveError
            If the point was already written (data is never overwritten), the block or index is not
            in the plan, or the nominal tension disagrees with the plan's.
        """
        self._require_writable()
        plan = self.plan
        if record.block not in plan.block_names:
            raise ArchiveError(f"point block {record.block!r} is not in the plan; blocks: {', '.join(plan.block_names)}")
        planned = plan.tension_of(record.block)
        if not math.isclose(record.tension_nominal_N, planned, abs_tol=0.005):
            raise ArchiveError(f"point tension_nominal_N {record.tension_nominal_N} N disagrees with block "
                               f"{record.block} ({planned} N)")
        if record.point_index >= len(plan.x_m):
            raise ArchiveError(f"point_index {record.point_index} out of range: the plan has {len(plan.x_m)} points "
                               f"(0..{len(plan.x_m) - 1})")
        block_dir = self.directory / BLOCKS_DIR / record.block
        if not block_dir.is_dir():
            block_dir.mkdir(parents=True)
            atomic.fsync_dir(block_dir.parent)
        path = block_dir / point_filename(record.point_index)
        if path.exists():
            raise ArchiveError(f"{path} already exists; a finished point is never overwritten")
        write_point_file(path, record)
        self.record_event("point_done", block=record.block, point_index=record.point_index, x_m=record.x_m,
                          status=record.status, reason=record.reason, retries=record.retries,
                          min_coherence=record.min_coherence, tension_before_N=record.tension_before_N,
                          tension_after_N=record.tension_after_N,
                          file=str(path.relative_to(self.directory).as_posix()))
        log.debug("wrote %s (%s)", path, record.status)
        return path

    def record_event(self, kind: str, **fields: Any) -> None:
        """Append an event to the journal (durable on return). ``kind`` must be one of EVENT_KINDS.

        Fields must be JSON-able; NaN/inf become null. ``kind`` and ``time_utc`` are reserved.
        """
        self._require_writable()
        if kind not in EVENT_KINDS:
            raise ArchiveError(f"unknown event kind {kind!r}; allowed: {', '.join(EVENT_KINDS)}")
        for reserved in ("kind", "time_utc"):
            if reserved in fields:
                raise ArchiveError(f"event field {reserved!r} is set by the archive")
        event = {"kind": kind, "time_utc": utc_now().isoformat()}
        event.update(to_jsonable(fields, key=f"event {kind}", nonfinite_as_null=True))
        assert self._journal is not None
        self._journal.append(event)

    def close(self, status: str | None = None, **fields: Any) -> None:
        """Record ``session_end`` and release the archive.

        Parameters
        ----------
        status : str, optional
            One of END_STATUSES; by default ``'complete'`` if every planned point of every block is
            written, else ``'incomplete'``.
        """
        if self._closed:
            return
        if not self._writable:
            self._closed = True
            return
        if status is None:
            status = "complete" if self.is_complete() else "incomplete"
        if status not in END_STATUSES:
            raise ArchiveError(f"close status {status!r} not allowed; allowed: {', '.join(END_STATUSES)}")
        try:
            self.record_event("session_end", status=status,
                              completed={b: len(self.completed_points(b)) for b in self.blocks()}, **fields)
        finally:
            self._release()

    def _release(self) -> None:
        self._closed = True
        if self._journal is not None:
            self._journal.close()
        if self._lock is not None:
            self._lock.release()

    def __enter__(self) -> "SessionArchive":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        if self._closed:
            return
        if exc is not None and self._writable:
            cause = "ctrl-c" if isinstance(exc, KeyboardInterrupt) else "error"
            try:
                self.record_event("interruption", cause=cause, error=type(exc).__name__, message=str(exc))
            finally:
                self.close("interrupted")
        else:
            self.close()

    # ------------------------------------------------------------------ reading
    @property
    def metadata(self) -> SessionMetadata:
        return self._metadata

    @property
    def plan(self) -> ArchivePlan:
        return self._metadata.plan

    @property
    def writable(self) -> bool:
        return self._writable and not self._closed

    def blocks(self) -> tuple[str, ...]:
        """Block names of the plan, in measuring order (some may have no points yet)."""
        return self.plan.block_names

    def _point_paths(self, block: str) -> dict[int, Path]:
        block_dir = self.directory / BLOCKS_DIR / block
        paths: dict[int, Path] = {}
        if not block_dir.is_dir():
            return paths
        for path in block_dir.iterdir():
            if atomic.is_tmp(path):
                continue  # a writer's unfinished file: never a finished point
            name = path.name
            if name.startswith("point_") and name.endswith(".h5") and name[6:-3].isdigit():
                paths[int(name[6:-3])] = path
        return dict(sorted(paths.items()))

    def _check_block(self, block: str) -> None:
        if block not in self.plan.block_names:
            raise ArchiveError(f"no block {block!r} in {self.directory}; blocks: {', '.join(self.plan.block_names)}")

    def completed_points(self, block: str) -> set[int]:
        """Indices of the points of ``block`` that are finished (any status, including 'failed')."""
        self._check_block(block)
        return set(self._point_paths(block))

    def is_complete(self) -> bool:
        """Whether every planned point of every block is written."""
        n = len(self.plan.x_m)
        return all(len(self.completed_points(b)) == n for b in self.blocks())

    def point(self, block: str, point_index: int) -> PointRecord:
        """One point, fully loaded (every attempt's raw bursts included)."""
        self._check_block(block)
        path = self._point_paths(block).get(point_index)
        if path is None:
            raise ArchiveError(f"{self.directory}: block {block} has no point {point_index}; "
                               f"finished: {sorted(self.completed_points(block))}")
        return read_point_file(path)

    def points(self, block: str) -> list[PointRecord]:
        """Every finished point of ``block``, fully loaded, sorted by point index."""
        self._check_block(block)
        return [read_point_file(path) for path in self._point_paths(block).values()]

    def point_summaries(self, block: str) -> list[dict[str, Any]]:
        """Root attributes of each finished point of ``block`` (no data read), sorted by point index.

        Kept per file while its size and modification time stay the same (a report asks several times,
        and opening an HDF5 file costs far more than a stat)."""
        self._check_block(block)
        out = []
        for path in self._point_paths(block).values():
            st = path.stat()
            key = (st.st_size, st.st_mtime_ns)
            cached = self._summaries.get(path)
            if cached is None or cached[0] != key:
                cached = (key, read_point_summary(path))
                self._summaries[path] = cached
            out.append(dict(cached[1]))
        return out

    def point_frfs(self, block: str, *, include_failed: bool = False) -> list[tuple[dict[str, Any], FrfData]]:
        """(root attributes, selected FRF) of each finished point of ``block`` that has an FRF, by index.

        Reads only attributes and FRF datasets, never the raw bursts. Failed points are left out
        unless ``include_failed``.
        """
        self._check_block(block)
        pairs = []
        for path in self._point_paths(block).values():
            attrs, frf = read_point_frf(path)
            if frf is not None and (include_failed or attrs["status"] != "failed"):
                attrs["file"] = str(path)
                pairs.append((attrs, frf))
        return pairs

    def frf_matrix(self, block: str, *, estimator: str = "H1", include_failed: bool = False) -> FrfMatrix:
        """The FRFs of a block as one matrix (reads only the FRF datasets, not the raw bursts).

        Parameters
        ----------
        estimator : {'H1', 'H2'}
        include_failed : bool
            Include points whose status is 'failed' (when their selected attempt has an FRF).

        Raises
        ------
        ArchiveError
            If the block has no usable point.
        DataFormatError
            If points disagree on the frequency axis.
        """
        pairs = self.point_frfs(block, include_failed=include_failed)
        if not pairs:
            raise ArchiveError(f"{self.directory}: block {block} has no point with an FRF"
                               f"{'' if include_failed else ' (failed points excluded)'}")
        return stack_frfs(pairs, estimator=estimator)

    def frf_set(self, block: str, *, estimator: str = "H1", include_failed: bool = False) -> "FrfSet":
        """One block's FRFs as the :class:`labstand.io.FrfSet` every analysis takes (see
        :func:`labstand.archive.frames.archive_frf_set`)."""
        from labstand.archive.frames import archive_frf_set

        self._check_block(block)
        return archive_frf_set(self, block, estimator=estimator, include_failed=include_failed)

    def to_xarray(self) -> "xr.Dataset":
        """Every block's H1, H2 and coherence as one ``xarray.Dataset`` over (block, point, frequency), with
        coordinates ``f_Hz``, ``x_m`` (both indexed: ``ds.sel(x_m=0.084, f_Hz=72.5, method="nearest")``) and
        ``tension_N``; see :func:`labstand.archive.frames.archive_to_xarray`."""
        from labstand.archive.frames import archive_to_xarray

        return archive_to_xarray(self)

    def to_dataframe(self) -> "pd.DataFrame":
        """One row per finished point: block, point (1-based), x, status, reason, retries, tensions and the
        quality gate's own coherence metric; see :func:`labstand.archive.frames.archive_to_dataframe`."""
        from labstand.archive.frames import archive_to_dataframe

        return archive_to_dataframe(self)

    def events(self) -> list[dict[str, Any]]:
        """Every journal event, oldest first (a truncated last line is ignored)."""
        return read_events(self.directory / EVENTS_FILE)

    @property
    def status(self) -> str:
        """'open' while this object writes; else the last session_end status, or 'unfinished'
        if the last start/resume was never closed (e.g. the writer was killed)."""
        if self.writable:
            return "open"
        status = "unfinished"
        for event in self.events():
            if event["kind"] in ("session_start", "resume"):
                status = "unfinished"
            elif event["kind"] == "session_end":
                status = str(event.get("status", "unfinished"))
        return status
