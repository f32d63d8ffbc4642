"""SHA-256 of files: each unchanged file hashed once per process, and ahead of need on threads.

An archive's point files are checked against the digests its journal recorded before HDF5 reads them
(see :mod:`labstand.archive.session`). A dry run's 141 MB take ~0.1 s to hash on one core, and a report
opens the archive several times, so a digest is kept while the file's stat stamp (device, inode,
size, mtime, ctime) is the same: any write changes the ctime. :func:`hash_ahead` starts the hashing
on threads (hashlib releases the GIL), so that it runs beside whatever the process does next: the
command line's imports (:func:`hash_archive_ahead`), or reading the first files while the later ones
are hashed.

Standard library only (and labstand.blas), on purpose: the command line calls this before it imports
numpy or h5py.
"""

from __future__ import annotations

import hashlib
import os
import queue
import threading
from collections.abc import Iterable
from concurrent.futures import Future
from pathlib import Path

from labstand.blas import helper_threads

Stamp = tuple[int, int, int, int, int]

#: Files read per hashing step [bytes].
CHUNK_BYTES = 1 << 20
#: Hashing threads at most (hashing is bound by memory bandwidth beyond a few).
MAX_THREADS = 4

_lock = threading.Lock()
_digests: dict[Stamp, str] = {}
_pending: dict[Stamp, Future] = {}


def _reset_after_fork() -> None:
    # the threads that would finish the pending digests do not exist in a forked child
    global _lock
    _lock = threading.Lock()
    _pending.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_reset_after_fork)


def stamp(path: Path) -> Stamp:
    st = Path(path).stat()
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes, hex, read now (no cache)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(CHUNK_BYTES), b""):
            digest.update(chunk)
    return digest.hexdigest()


def sha256(path: Path) -> str:
    """The file's SHA-256: from this process's cache while the file is unchanged, from a thread of
    :func:`hash_ahead` that is hashing it (waited for), else hashed now.

    Raises OSError if the file cannot be read.
    """
    key = stamp(path)
    with _lock:
        known = _digests.get(key)
        if known is not None:
            return known
        future = _pending.get(key)
        owner = future is None
        if owner:
            future = _pending[key] = Future()
    if not owner:
        return future.result()
    try:
        digest = file_sha256(path)
    except BaseException as exc:
        with _lock:
            _pending.pop(key, None)
        future.set_exception(exc)
        raise
    with _lock:
        _digests[key] = digest
        _pending.pop(key, None)
    future.set_result(digest)
    return digest


def remember(path: Path, digest: str) -> None:
    """Record the digest of a file this process has just written (it need not be hashed again)."""
    with _lock:
        _digests[stamp(path)] = digest


def hash_ahead(paths: Iterable[Path], *, spare_one_core: bool = False) -> None:
    """Start hashing ``paths`` into the cache on background threads, in order, and return at once.

    A later :func:`sha256` of one of them takes its digest or waits for it. Files that cannot be
    read are left for that call to report. The threads are daemons: a command that ends first does
    not wait for them. ``spare_one_core``: one thread fewer than the cores (at least one), for when
    this thread has work of its own meanwhile. Threads: :func:`labstand.blas.helper_threads`; with one
    (a campaign task), the files are hashed when asked for instead.
    """
    if helper_threads() < 2 and not spare_one_core:
        return
    todo: queue.SimpleQueue[Path] = queue.SimpleQueue()
    count = 0
    for path in paths:
        todo.put(Path(path))
        count += 1
    if not count:
        return

    def work() -> None:
        while True:
            try:
                path = todo.get_nowait()
            except queue.Empty:
                return
            try:
                sha256(path)
            except Exception:  # noqa: BLE001 - the caller's own check reports an unreadable file
                pass

    cores = helper_threads()
    for _ in range(max(1, min(count, cores - 1 if spare_one_core else cores, MAX_THREADS))):
        threading.Thread(target=work, name="labstand-sha256", daemon=True).start()


def hash_archive_ahead(directory: str | os.PathLike[str]) -> None:
    """Start hashing the point files of a session archive (``blocks/*/*.h5``), if ``directory`` is
    one; anything else is ignored (the command itself says what is wrong with it)."""
    blocks = Path(directory) / "blocks"
    try:
        if not blocks.is_dir():
            return
        files = sorted(p for block in sorted(blocks.iterdir()) if block.is_dir() for p in block.glob("*.h5"))
    except OSError:
        return
    hash_ahead(files, spare_one_core=True)   # the caller imports meanwhile
