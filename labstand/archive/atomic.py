"""Crash-safe file replacement: a kill at any instant leaves the old state or the complete new file.

The recipe: write a temporary file in the destination directory, flush and fsync it, ``os.replace``
it onto the final name (atomic on POSIX and Windows within one file system), then fsync the directory
so the rename itself survives a power cut. Temporary names start with ``.`` and end with
:data:`TMP_SUFFIX`, so readers skip them and :func:`remove_stale_tmp` can clean them on resume.
"""

from __future__ import annotations

import contextlib
import logging
import os
import uuid
from pathlib import Path
from typing import Callable, Iterator

log = logging.getLogger(__name__)

TMP_SUFFIX = ".tmp"


def tmp_path_for(final: Path) -> Path:
    """A fresh temporary path beside ``final`` (same directory, hence same file system)."""
    return final.with_name(f".{final.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}{TMP_SUFFIX}")


def is_tmp(path: Path) -> bool:
    return path.name.startswith(".") and path.name.endswith(TMP_SUFFIX)


def fsync_file(path: Path) -> None:
    """Flush a closed file's data to the disk."""
    # Windows' fsync (_commit) needs a writable handle; POSIX is happy with read-only.
    fd = os.open(path, os.O_RDWR if os.name == "nt" else os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(directory: Path) -> None:
    """Make renames and creations in ``directory`` durable (no-op where directories cannot be opened)."""
    if os.name != "posix":
        return  # Windows cannot open a directory for fsync; NTFS journals the rename itself.
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(final: Path, writer: Callable[[Path], None]) -> None:
    """Create ``final`` atomically: ``writer(tmp_path)`` writes and closes the file, then it is swapped in.

    On any exception (including KeyboardInterrupt) the temporary file is removed and ``final`` is
    left as it was. A kill -9 may leave the temporary file behind, never a partial ``final``.
    """
    final = Path(final)
    tmp = tmp_path_for(final)
    try:
        writer(tmp)
        fsync_file(tmp)
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    fsync_dir(final.parent)


def write_bytes_atomic(final: Path, data: bytes) -> None:
    """Atomically create or replace ``final`` with ``data``."""
    def writer(tmp: Path) -> None:
        with open(tmp, "xb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    write_atomic(final, writer)


def stale_tmp_files(directory: Path) -> Iterator[Path]:
    """Temporary files left under ``directory`` (recursively) by a writer that was killed."""
    for path in sorted(Path(directory).rglob(f"*{TMP_SUFFIX}")):
        if path.is_file() and is_tmp(path):
            yield path


def remove_stale_tmp(directory: Path) -> list[Path]:
    """Delete leftover temporary files; returns what was removed. Only call while holding the write lock."""
    removed = []
    for path in stale_tmp_files(directory):
        log.info("removing half-written temporary file %s left by an interrupted writer", path)
        path.unlink()
        removed.append(path)
    if removed:
        for parent in {p.parent for p in removed}:
            fsync_dir(parent)
    return removed


class LockHeldError(OSError):
    """Another process holds the lock."""


class ExclusiveLock:
    """An exclusive advisory lock on the file ``path`` (created if missing); the OS drops it when the
    process dies, so a kill never leaves a stale lock. Raises :class:`LockHeldError` when it is held."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._fh = open(self.path, "a+b")
        try:
            if os.name == "posix":
                import fcntl

                fcntl.flock(self._fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            else:  # pragma: no cover - exercised on Windows lab PCs only
                import msvcrt

                self._fh.seek(0)
                msvcrt.locking(self._fh.fileno(), msvcrt.LK_NBLCK, 1)
        except OSError:
            self._fh.close()
            raise LockHeldError(f"{self.path} is locked by another process") from None

    def release(self) -> None:
        if not self._fh.closed:
            self._fh.close()  # closing the descriptor releases flock/msvcrt locks

