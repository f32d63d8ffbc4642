"""The session archive: one directory per session, crash-safe, readable by anyone with h5py and json.

Layout (``labstand-archive/1``, documented in docs/ARCHIVE.md)::

    <session dir>/
        session.json            written once at creation: configs, versions, seed, identities, plan
        events.jsonl            append-only journal (session_start, point_done, interruption, resume, session_end …)
        blocks/<block>/point_<iii>.h5   one HDF5 file per point and tension block (see pointfile.py)
        control/<block>/controller.h5, test_<iii>.h5   a closed-loop session's controller and tests (loopfile.py)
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

from labstand import __version__, filedigest
from labstand.archive import atomic
from labstand.archive.atomic import ExclusiveLock, LockHeldError
from labstand.archive.errors import ArchiveError, ArchiveLockedError
from labstand.archive.journal import EVENT_KINDS, Journal, read_events
from labstand.archive.loopfile import (CONTROL_DIR, CONTROLLER_FILE, LoopTestRecord, loop_test_filename,
                                       read_controller_file, read_loop_test_file, write_controller_file,
                                       write_loop_test_file)
from labstand.archive.pointfile import point_filename, read_point_file, read_point_frf, read_point_summary, \
    read_selected_bursts, write_point_file
from labstand.archive.provenance import host_info, software_versions, to_jsonable
from labstand.archive.records import ArchivePlan, BurstData, FrfData, PointRecord, utc_now
from labstand.errors import DataFormatError

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd
    import xarray as xr

    from labstand.io.frfset import FrfSet

log = logging.getLogger(__name__)

ARCHIVE_FORMAT = "labstand-archive/1"
#: session.json is a few tens of kB; anything past this is not one (and is not read into memory whole).
MAX_SESSION_FILE_BYTES = 64 * 1024 * 1024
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
    simulated : bool or str
        True for the simulated rig, False for real instruments, ``"mixed"`` when some roles are simulated.
    simulated_roles : tuple of str
        The roles that were simulated (all of them when ``simulated`` is True, none when False).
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
    simulated: bool | str
    identities: dict[str, str]
    plan: ArchivePlan
    session_config: dict[str, Any]
    rig_config: dict[str, Any]
    software: dict[str, Any]
    host: dict[str, Any]
    simulated_roles: tuple[str, ...] = ()


def _is_simulated_value(value: object) -> bool:
    """Whether ``value`` is one of session.json's ``simulated`` values: true, false or "mixed"."""
    return value is True or value is False or value == "mixed"


@dataclass(frozen=True)
class DamagedPoint:
    """A point file that exists but cannot be read: skipped by fit, report and export, named by them.

    Attributes
    ----------
    block : str
    point_index : int
    path : Path
    reason : str
        The DataFormatError's message.
    """

    block: str
    point_index: int
    path: Path
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {"block": self.block, "point": self.point_index + 1, "point_index": self.point_index,
                "file": str(self.path), "reason": self.reason}


class HalfCreatedArchiveError(DataFormatError):
    """A folder the archive was being created in when the run was killed: no session.json, no point.

    ``labstand run SESSION --resume DIR`` (or ``--out DIR``) starts the session in it again.
    """


def _is_creation_residue(path: Path) -> bool:
    """What a run leaves in the folder before session.json exists: its lock, the empty blocks folder and
    the temporary session.json that had not been renamed yet."""
    if path.name == LOCK_FILE and path.is_file():
        return True
    if path.name == BLOCKS_DIR and path.is_dir():
        return not any(path.iterdir())
    return path.is_file() and atomic.is_tmp(path) and path.name.startswith(f".{SESSION_FILE}.")


def is_half_created(directory: str | os.PathLike[str]) -> bool:
    """Whether ``directory`` holds only what a run killed while creating the archive leaves (and no
    session.json): it can be started again in place, nothing in it is data."""
    directory = Path(directory)
    try:
        if not directory.is_dir() or (directory / SESSION_FILE).exists():
            return False
        return all(_is_creation_residue(p) for p in directory.iterdir())
    except OSError:
        return False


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
    simulated = data.get("simulated")
    if not _is_simulated_value(simulated):
        raise DataFormatError(f"{path}: key 'simulated' is {simulated!r}, expected true, false or \"mixed\"")
    roles = data.get("simulated_roles", [])
    if not isinstance(roles, list) or not all(isinstance(r, str) for r in roles):
        raise DataFormatError(f"{path}: key 'simulated_roles' is {roles!r}, expected a list of role names")
    try:
        plan_data = data["plan"]
        plan = ArchivePlan(x_m=tuple(plan_data["x_m"]), tensions_N=tuple(plan_data["tensions_N"]),
                           details=plan_data.get("details", {}))
        return SessionMetadata(
            format=data["format"], created_utc=_parse_time(data["created_utc"], f"{path}: key 'created_utc'"),
            labstand_version=str(data["labstand_version"]), seed=data["seed"], simulated=simulated,
            identities=dict(data["identities"]), plan=plan, session_config=dict(data["session_config"]),
            rig_config=dict(data["rig_config"]), software=dict(data["software"]), host=dict(data["host"]),
            simulated_roles=tuple(roles))
    except KeyError as exc:
        raise DataFormatError(f"{path}: missing key {exc.args[0]!r}; expected a {ARCHIVE_FORMAT} session file") from None
    except (TypeError, ValueError, AttributeError, OverflowError) as exc:
        if isinstance(exc, DataFormatError):
            raise
        raise DataFormatError(f"{path}: malformed content: {type(exc).__name__}: {exc}") from exc


def _journalled_digests(events: Sequence[Mapping[str, Any]]) -> dict[tuple[str, int], str]:
    """The SHA-256 of each point file as the journal recorded it: ``point_done`` events, and ``resume``
    events for points whose own line a kill cut off."""
    digests: dict[tuple[str, int], str] = {}
    for event in events:
        if event.get("kind") == "point_done" and isinstance(event.get("sha256"), str) \
                and isinstance(event.get("point_index"), int):
            digests[(str(event.get("block")), event["point_index"])] = event["sha256"]
        elif event.get("kind") == "resume" and isinstance(event.get("sha256"), dict):
            for key, digest in event["sha256"].items():
                block, _, index = str(key).rpartition("/")
                if index.isdigit() and isinstance(digest, str):
                    digests[(block, int(index))] = digest
    return digests


def _check_sha256(path: Path, expected: str) -> None:
    """Raise DataFormatError unless the file's SHA-256 is ``expected`` (hashed once per process while the
    file is unchanged)."""
    try:
        actual = filedigest.sha256(path)
    except OSError as exc:
        raise DataFormatError(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    if actual != expected:
        raise DataFormatError(f"{path}: damaged: its SHA-256 is {actual[:16]}…, the journal recorded "
                              f"{expected[:16]}… when it was written")


def _journalled_file_digests(events: Sequence[Mapping[str, Any]]) -> dict[str, str]:
    """The SHA-256 of each closed-loop file (controller, test) as the journal recorded it, by the file's
    path relative to the archive."""
    return {str(e["file"]): e["sha256"] for e in events
            if e.get("kind") in ("control_design", "control_test") and isinstance(e.get("file"), str)
            and isinstance(e.get("sha256"), str)}


def _point_paths_in(block_dir: Path) -> dict[int, Path]:
    """{point index: path} of the finished point files in a block directory, by index (names only)."""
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


def blocks_with_point_files(directory: str | os.PathLike[str]) -> list[str]:
    """Names of the block directories of an archive that hold a finished point file, from the file
    system alone (nothing opened or checked: :meth:`SessionArchive.open` does that); [] if none or
    unreadable."""
    directory = Path(directory)
    try:
        return [name for name in _block_dir_names(directory) if _point_paths_in(directory / BLOCKS_DIR / name)]
    except OSError:
        return []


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
        self._damaged: dict[tuple[str, int], DamagedPoint] = {}
        self._digests: dict[tuple[str, int], str] = {}   # SHA-256 the journal recorded for each point file
        self._verified: set[tuple[str, int]] = set()
        self._file_digests: dict[str, str] = {}          # ... and for each closed-loop file, by relative path
        self._damaged_tests: list[DamagedPoint] = []     # closed-loop tests found damaged (point_index: test)
        self._summaries: dict[Path, tuple[tuple[int, int], dict[str, Any]]] = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, directory: str | os.PathLike[str], *, session_config: Mapping[str, Any],
               rig_config: Mapping[str, Any], seed: int | None, simulated: bool | str,
               identities: Mapping[str, str], plan: ArchivePlan,
               simulated_roles: tuple[str, ...] | list[str] = ()) -> "SessionArchive":
        """Create a new archive in ``directory`` (which must not exist, be empty, or be left half-created by a
        run killed while creating it) and open it for writing.

        Parameters
        ----------
        directory : path
            The session directory to create.
        session_config, rig_config : mapping
            The resolved configurations, whole (JSON-able: dicts, lists, numbers, strings, paths,
            dataclasses, numpy scalars/arrays). Non-finite numbers are refused with a ConfigError.
        seed : int or None
            Seed of the session's random generator.
        simulated : bool or "mixed"
            True when the instruments are the simulated rig, "mixed" when only some are.
        identities : mapping of str to str
            Identity string of each instrument role, as read during preflight.
        plan : ArchivePlan
            Scan point positions and tension blocks.
        simulated_roles : sequence of str
            Which roles were simulated (recorded as they are).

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
        if not _is_simulated_value(simulated):
            raise ArchiveError(f"simulated must be True, False or 'mixed', got {simulated!r}")
        try:
            exists = directory.exists()
            half_created = is_half_created(directory)
            if exists and not half_created and any(directory.iterdir()):
                raise ArchiveError(f"{directory} already exists and is not empty; choose a new --out directory, "
                                   f"or continue that session with --resume")
        except OSError as exc:
            raise ArchiveError(f"{directory}: cannot be used as the archive folder: {exc.strerror or exc}") from exc
        created = utc_now()
        document = {
            "format": ARCHIVE_FORMAT,
            "created_utc": created.isoformat(),
            "labstand_version": __version__,
            "seed": to_jsonable(seed, key="seed"),
            "simulated": simulated,
            "simulated_roles": [str(r) for r in simulated_roles],
            "identities": to_jsonable(dict(identities), key="identities"),
            "plan": {"x_m": list(plan.x_m), "tensions_N": list(plan.tensions_N),
                     "blocks": list(plan.block_names), "details": to_jsonable(plan.details, key="plan.details")},
            "session_config": to_jsonable(session_config, key="session_config"),
            "rig_config": to_jsonable(rig_config, key="rig_config"),
            "software": software_versions(),
            "host": host_info(),
        }
        payload = json.dumps(document, indent=2, allow_nan=False).encode("utf-8") + b"\n"
        try:
            directory.mkdir(parents=True, exist_ok=True)
            atomic.fsync_dir(directory.parent)
        except OSError as exc:  # a parent that is a file, no permission, a name too long …
            raise ArchiveError(f"{directory}: cannot create the archive folder: {exc.strerror or exc}") from exc
        archive = cls(directory, _metadata_from_json(directory / SESSION_FILE, document), writable=True)
        archive._lock = _WriteLock(directory)
        try:
            if half_created:  # a killed run's residue, under our lock now: nothing in it is data
                removed = [p.name for p in directory.iterdir() if p.name != LOCK_FILE]
                for leftover in directory.iterdir():
                    if leftover.name == BLOCKS_DIR:
                        leftover.rmdir()
                    elif leftover.name != LOCK_FILE:
                        leftover.unlink()
                log.warning("%s: reusing a folder left half-created by a killed run (removed %s)", directory,
                            ", ".join(removed) or "nothing")
            # session.json first: from here on the folder is an archive a --resume can continue
            atomic.write_bytes_atomic(directory / SESSION_FILE, payload)
            (directory / BLOCKS_DIR).mkdir()
            atomic.fsync_dir(directory)
            archive._journal = Journal(directory / EVENTS_FILE)
            archive.record_event("session_start", simulated=simulated, seed=seed,
                                 blocks=list(plan.block_names), n_points=len(plan.x_m),
                                 **({"repaired_half_created_folder": True} if half_created else {}))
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
            size = path.stat().st_size
            raw = path.read_bytes() if size <= MAX_SESSION_FILE_BYTES else b""
        except FileNotFoundError:
            if is_half_created(directory):
                raise HalfCreatedArchiveError(
                    f"{directory}: the run that created this folder was killed before the archive was written "
                    f"(no session.json, nothing measured); start the session in it again with: labstand run "
                    f"SESSION --resume {directory}") from None
            raise DataFormatError(f"{path}: not found; {directory} is not a labstand session archive") from None
        except (OSError, ValueError) as exc:  # a folder named session.json, a name too long, a NUL …
            raise DataFormatError(f"{path}: cannot be read ({exc})") from exc
        if size > MAX_SESSION_FILE_BYTES:
            raise DataFormatError(f"{path}: {size} bytes, more than any session.json labstand writes "
                                  f"({MAX_SESSION_FILE_BYTES} bytes)")
        try:
            data = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
            raise DataFormatError(f"{path}: not valid JSON ({type(exc).__name__}: {exc})") from None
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
        for block in archive.blocks():
            control_dir = archive.directory / CONTROL_DIR / block
            for path in ([control_dir / CONTROLLER_FILE] if (control_dir / CONTROLLER_FILE).exists() else []) + \
                    list(archive._loop_test_paths(block).values()):
                try:
                    archive._verify_control_file(path)
                except DataFormatError as exc:
                    raise DataFormatError(f"{exc}; resuming would run or count it as if intact. Move it aside "
                                          f"(mv {path} {path}.damaged) and resume: it is designed or run "
                                          f"again") from None
        if archive._damaged:
            first = next(iter(archive._damaged.values()))
            raise DataFormatError(f"{first.reason}; resuming would leave it in the archive as if finished. Move "
                                  f"it aside (mv {first.path} {first.path}.damaged) and resume: that point is "
                                  f"measured again" + (f" ({len(archive._damaged)} damaged point files)"
                                                       if len(archive._damaged) > 1 else ""))
        archive._lock = _WriteLock(archive.directory)
        try:
            previous = archive.status
            removed = atomic.remove_stale_tmp(archive.directory)
            archive._writable = True
            archive._journal = Journal(archive.directory / EVENTS_FILE)
            journaled = {(str(e.get("block")), e.get("point_index")) for e in archive.events()
                         if e.get("kind") == "point_done" and isinstance(e.get("point_index"), int)}
            unjournaled = {f"{block}/{index}": filedigest.sha256(path) for block in archive.blocks()
                           for index, path in archive._point_paths(block).items() if (block, index) not in journaled}
            archive.record_event("resume", previous_status=previous,
                                 completed={b: len(archive.completed_points(b)) for b in archive.blocks()},
                                 removed_tmp_files=[str(p.relative_to(archive.directory)) for p in removed],
                                 points_without_journal_entry=list(unjournaled), sha256=unjournaled, **fields)
            # a point whose journal line a kill cut off was written completely (atomic rename): certify it now
            for key, digest in unjournaled.items():
                block, index = key.rsplit("/", 1)
                archive._digests[(block, int(index))] = digest
        except BaseException:
            archive._release()
            raise
        log.info("resuming session archive %s (previous status %s)", archive.directory, previous)
        return archive

    def _check_contents(self) -> None:
        """Every point file readable, unchanged since it was written and where its name says; a damaged
        one is recorded, not fatal."""
        events = self.events()
        self._digests = _journalled_digests(events)
        self._file_digests = _journalled_file_digests(events)
        plan_blocks = set(self.plan.block_names)
        try:
            names = _block_dir_names(self.directory)
        except OSError as exc:
            raise DataFormatError(f"{self.directory / BLOCKS_DIR}: cannot be listed ({exc})") from exc
        for name in names:
            if name not in plan_blocks:
                raise DataFormatError(f"{self.directory / BLOCKS_DIR / name}: block not in the plan "
                                      f"({', '.join(self.plan.block_names)})")
            paths = self._point_paths(name)
            # hashed on threads while the summaries of the first files are read here
            filedigest.hash_ahead(p for i, p in paths.items()
                                  if (name, i) in self._digests and p not in self._summaries)
            for index, path in paths.items():
                self._summary(name, index, path)

    def _summary(self, block: str, index: int, path: Path) -> dict[str, Any] | None:
        """The point's root attributes, or None (recorded and warned about) if the file is damaged."""
        if (block, index) in self._damaged:
            return None
        try:
            cached = self._cached_summary(path)
            if cached is not None:
                return cached
            st = path.stat()
            self._verify(block, index, path)
            summary = read_point_summary(path)
            if summary["block"] != block or summary["point_index"] != index:
                raise DataFormatError(f"{path}: says block {summary['block']!r} point {summary['point_index']!r}, "
                                      f"but its name says {block!r} point {index}")
        except OSError as exc:
            exc = DataFormatError(f"{path}: cannot be read ({exc.strerror or exc})")
            self._damaged[(block, index)] = DamagedPoint(block, index, path, str(exc))
            log.warning("skipping damaged point %d of %s: %s", index + 1, block, exc)
            return None
        except DataFormatError as exc:
            self._damaged[(block, index)] = DamagedPoint(block, index, path, str(exc))
            log.warning("skipping damaged point %d of %s: %s", index + 1, block, exc)
            return None
        self._summaries[path] = ((st.st_size, st.st_mtime_ns), summary)
        return summary

    def _verify(self, block: str, index: int, path: Path) -> None:
        """Check a point file against the SHA-256 the journal recorded when it was written, before the HDF5
        library reads it: HDF5 may hang or crash on damaged bytes, and flipped data bytes would pass as data."""
        expected = self._digests.get((block, index))
        if expected is None or (block, index) in self._verified:
            return
        _check_sha256(path, expected)
        self._verified.add((block, index))

    def damaged_points(self) -> list[DamagedPoint]:
        """Point files found damaged so far (every file is checked on open), in block and point order."""
        return sorted(self._damaged.values(), key=lambda d: (self.plan.block_names.index(d.block), d.point_index))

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
        digest = write_point_file(path, record)
        filedigest.remember(path, digest)   # a report opening the archive in this process need not hash it
        self.record_event("point_done", block=record.block, point_index=record.point_index, x_m=record.x_m,
                          status=record.status, reason=record.reason, retries=record.retries,
                          min_coherence=record.min_coherence, tension_before_N=record.tension_before_N,
                          tension_after_N=record.tension_after_N,
                          file=str(path.relative_to(self.directory).as_posix()), sha256=digest)
        self._digests[(record.block, record.point_index)] = digest
        self._verified.add((record.block, record.point_index))
        log.debug("wrote %s (%s)", path, record.status)
        return path

    # ------------------------------------------------------------------ closed-loop sessions
    def _control_block_dir(self, block: str, *, create: bool = False) -> Path:
        self._check_block(block)
        path = self.directory / CONTROL_DIR / block
        if create and not path.is_dir():
            path.mkdir(parents=True)
            atomic.fsync_dir(path.parent)
            atomic.fsync_dir(path.parent.parent)
        return path

    def write_controller(self, block: str, *, tension_N: float, fs_Hz: float, arrays: Mapping[str, np.ndarray],
                         design: Mapping[str, Any]) -> Path:
        """Store the controller a closed-loop block runs (never overwritten) and journal it."""
        self._require_writable()
        path = self._control_block_dir(block, create=True) / CONTROLLER_FILE
        if path.exists():
            raise ArchiveError(f"{path} already exists; a block's controller is never overwritten")
        write_controller_file(path, block=block, tension_N=tension_N, fs_Hz=fs_Hz, arrays=arrays, design=design)
        relative, digest = str(path.relative_to(self.directory).as_posix()), filedigest.sha256(path)
        self.record_event("control_design", block=block, tension_N=tension_N, fs_Hz=fs_Hz,
                          verdict=design.get("verdict"), file=relative, sha256=digest)
        self._file_digests[relative] = digest
        return path

    def controller(self, block: str) -> tuple[dict[str, np.ndarray], dict[str, Any]] | None:
        """(matrices, attributes) of the block's stored controller, or None.

        Raises
        ------
        DataFormatError
            If the file's bytes differ from those the journal certified: a resumed session runs this law
            on the stand, so a damaged controller is never skipped or guessed at.
        """
        path = self._control_block_dir(block) / CONTROLLER_FILE
        if not path.exists():
            return None
        self._verify_control_file(path)
        return read_controller_file(path)

    def _verify_control_file(self, path: Path) -> None:
        expected = self._file_digests.get(str(path.relative_to(self.directory).as_posix()))
        if expected is not None:
            _check_sha256(path, expected)

    def write_loop_test(self, record: LoopTestRecord) -> Path:
        """Store one closed-loop test atomically (never overwritten) and journal it."""
        self._require_writable()
        path = self._control_block_dir(record.block, create=True) / loop_test_filename(record.index)
        if path.exists():
            raise ArchiveError(f"{path} already exists; a finished test is never overwritten")
        write_loop_test_file(path, record)
        relative, digest = str(path.relative_to(self.directory).as_posix()), filedigest.sha256(path)
        self.record_event("control_test", block=record.block, test_index=record.index,
                          label=record.test.get("label"), status=record.status, stop=record.stop,
                          file=relative, sha256=digest)
        self._file_digests[relative] = digest
        return path

    def _loop_test_paths(self, block: str) -> dict[int, Path]:
        directory = self._control_block_dir(block)
        if not directory.is_dir():
            return {}
        paths = {}
        for path in directory.iterdir():
            name = path.name
            if not atomic.is_tmp(path) and name.startswith("test_") and name.endswith(".h5") and name[5:-3].isdigit():
                paths[int(name[5:-3])] = path
        return dict(sorted(paths.items()))

    def completed_tests(self, block: str) -> set[int]:
        """Indices of the closed-loop tests of ``block`` that are on disk (stopped ones too)."""
        return set(self._loop_test_paths(block))

    def loop_tests(self, block: str) -> list[LoopTestRecord]:
        """Every readable closed-loop test of ``block``, raw samples included, by index. A test file that is
        damaged (bytes not those journalled, or unreadable) is skipped, warned about and listed by
        :meth:`damaged_loop_tests`."""
        records = []
        for index, path in self._loop_test_paths(block).items():
            try:
                self._verify_control_file(path)
                records.append(read_loop_test_file(path))
            except DataFormatError as exc:
                if not any(d.path == path for d in self._damaged_tests):
                    self._damaged_tests.append(DamagedPoint(block, index, path, str(exc)))
                log.warning("skipping damaged closed-loop test %d of %s: %s", index + 1, block, exc)
        return records

    def damaged_loop_tests(self) -> list[DamagedPoint]:
        """Closed-loop test files found damaged so far by :meth:`loop_tests` (``point_index``: the test's)."""
        return list(self._damaged_tests)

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
        tests = {b: len(self.completed_tests(b)) for b in self.blocks()}
        if any(tests.values()):  # a closed-loop session's tests
            fields.setdefault("completed_tests", tests)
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
        return _point_paths_in(self.directory / BLOCKS_DIR / block)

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
        """One point, fully loaded (every attempt's raw bursts included).

        Raises
        ------
        DataFormatError
            If its file is damaged (naming it).
        """
        self._check_block(block)
        path = self._point_paths(block).get(point_index)
        if path is None:
            raise ArchiveError(f"{self.directory}: block {block} has no point {point_index}; "
                               f"finished: {sorted(self.completed_points(block))}")
        if (block, point_index) in self._damaged:
            raise DataFormatError(self._damaged[(block, point_index)].reason)
        try:
            self._verify(block, point_index, path)
            return read_point_file(path)
        except DataFormatError as exc:
            self._damaged[(block, point_index)] = DamagedPoint(block, point_index, path, str(exc))
            raise

    def usable_points(self, block: str) -> list[int]:
        """Indices of the finished points of ``block`` whose files are not known to be damaged."""
        return [i for i in sorted(self.completed_points(block)) if (block, i) not in self._damaged]

    def points(self, block: str) -> list[PointRecord]:
        """Every finished point of ``block``, fully loaded, sorted by point index; a damaged file is
        skipped with a warning and listed in :meth:`damaged_points`."""
        out = []
        for index in self.usable_points(block):
            try:
                out.append(self.point(block, index))
            except DataFormatError as exc:
                log.warning("skipping damaged point %d of %s: %s", index + 1, block, exc)
        return out

    def _cached_summary(self, path: Path) -> dict[str, Any] | None:
        """The root attributes read before, if the file has not changed since."""
        cached = self._summaries.get(path)
        if cached is None:
            return None
        try:
            st = path.stat()
        except OSError:  # the reader that follows names the file
            return None
        return cached[1] if cached[0] == (st.st_size, st.st_mtime_ns) else None

    def point_summaries(self, block: str) -> list[dict[str, Any]]:
        """Root attributes of each finished point of ``block`` (no data read), sorted by point index; a
        damaged file is skipped with a warning and listed in :meth:`damaged_points`. Kept per file while
        its size and modification time stay the same (a report asks several times, and opening an HDF5
        file costs far more than a stat)."""
        self._check_block(block)
        summaries = (self._summary(block, i, path) for i, path in self._point_paths(block).items())
        return [dict(s) for s in summaries if s is not None]

    def point_frfs(self, block: str, *, include_failed: bool = False) -> list[tuple[dict[str, Any], FrfData]]:
        """(root attributes, selected FRF) of each finished point of ``block`` that has an FRF, by index.

        Reads only attributes and FRF datasets, never the raw bursts. Failed points are left out
        unless ``include_failed``.
        """
        self._check_block(block)
        pairs = []
        for index, path in self._point_paths(block).items():
            if (block, index) in self._damaged:
                continue
            try:
                self._verify(block, index, path)
                attrs, frf = read_point_frf(path, root_attrs=self._cached_summary(path))
            except DataFormatError as exc:
                self._damaged[(block, index)] = DamagedPoint(block, index, path, str(exc))
                log.warning("skipping damaged point %d of %s: %s", index + 1, block, exc)
                continue
            if frf is not None and (include_failed or attrs["status"] != "failed"):
                attrs["file"] = str(path)
                pairs.append((attrs, frf))
        return pairs

    def selected_bursts(self, block: str, point_indices: Sequence[int]) -> list[tuple[BurstData | None, dict[str, Any]]]:
        """(raw bursts, quality metrics) of the selected attempt of each given point (reads no FRF)."""
        self._check_block(block)
        paths = self._point_paths(block)
        missing = [i for i in point_indices if i not in paths]
        if missing:
            raise ArchiveError(f"{self.directory}: block {block} has no finished point {missing}")
        for i in point_indices:
            self._verify(block, i, paths[i])
        return [read_selected_bursts(paths[i]) for i in point_indices]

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
        """Every journal event, oldest first (a truncated last line is ignored). A journal that was never
        created (the run was killed right after writing session.json) reads as no events."""
        path = self.directory / EVENTS_FILE
        if not path.exists() and (self.directory / SESSION_FILE).is_file():
            return []
        return read_events(path)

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
